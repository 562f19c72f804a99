//! Kinematics of the planar 2-link arm: forward kinematics, Jacobian, `J̇(q,q̇)q̇`, inverse
//! kinematics with an explicit elbow choice, and workspace / singularity checks.

use crate::{Cartesian, JointMatrix, JointVector};
use serde::{Deserialize, Serialize};

/// Which of the two inverse-kinematics solutions to take.
///
/// `Up` is the solution with `sin q2 > 0` (DESIGN.md §2: paper-line starts elbow up at
/// q ≈ (−6°, 102°)); `Down` has `sin q2 < 0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Elbow {
    /// `q2 ∈ (0, π)`.
    Up,
    /// `q2 ∈ (−π, 0)`.
    Down,
}

impl Elbow {
    /// The elbow a joint configuration is in (`Up` for `sin q2 ≥ 0`).
    pub fn of(q: &JointVector<2>) -> Elbow {
        if q[1].sin() >= 0.0 {
            Elbow::Up
        } else {
            Elbow::Down
        }
    }
}

/// Why a Cartesian point or joint configuration is not usable.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum KinematicsError {
    /// The point is farther from the base than the arm reaches, or closer than it can fold.
    #[error("point ({x:.4}, {y:.4}) m is outside the workspace: its distance {radius_m:.4} m from the base is not within [{min_m:.4}, {max_m:.4}] m")]
    OutsideWorkspace {
        /// x of the point (m).
        x: f64,
        /// y of the point (m).
        y: f64,
        /// Its distance from the base (m).
        radius_m: f64,
        /// Smallest reachable distance |l1 − l2| (m).
        min_m: f64,
        /// Largest reachable distance l1 + l2 (m).
        max_m: f64,
    },
    /// The elbow is (nearly) straight or folded: the Jacobian loses rank there.
    #[error("elbow angle q2 = {q2_deg:.3}° is within {margin_deg:.3}° of a singularity (0° or ±180°)")]
    NearSingularity {
        /// The elbow angle (degrees).
        q2_deg: f64,
        /// The required distance from a singularity (degrees).
        margin_deg: f64,
    },
}

/// Link lengths of the planar 2-link arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoLink {
    /// Length of link 1 (m).
    pub l1: f64,
    /// Length of link 2 (m).
    pub l2: f64,
}

impl TwoLink {
    /// Tip position `p = k(q)`.
    pub fn forward(&self, q: &JointVector<2>) -> Cartesian {
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        Cartesian::new(self.l1 * c1 + self.l2 * c12, self.l1 * s1 + self.l2 * s12)
    }

    /// Jacobian `J(q) = ∂p/∂q`.
    pub fn jacobian(&self, q: &JointVector<2>) -> JointMatrix<2> {
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        JointMatrix::<2>::new(
            -self.l1 * s1 - self.l2 * s12,
            -self.l2 * s12,
            self.l1 * c1 + self.l2 * c12,
            self.l2 * c12,
        )
    }

    /// The velocity-product term of the tip acceleration, `J̇(q,q̇) q̇`, so that
    /// `p̈ = J(q) q̈ + J̇(q,q̇) q̇`.
    pub fn jdot_qdot(&self, q: &JointVector<2>, qd: &JointVector<2>) -> Cartesian {
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        let w1 = qd[0];
        let w12 = qd[0] + qd[1];
        Cartesian::new(
            -self.l1 * c1 * w1 * w1 - self.l2 * c12 * w12 * w12,
            -self.l1 * s1 * w1 * w1 - self.l2 * s12 * w12 * w12,
        )
    }

    /// Smallest and largest reachable distance of the tip from the base (m).
    pub fn reach(&self) -> (f64, f64) {
        ((self.l1 - self.l2).abs(), self.l1 + self.l2)
    }

    /// Inverse kinematics: the joint angles that put the tip at `p`, on the given elbow.
    ///
    /// `q1` is returned in (−π, π]; `q2` in (0, π) for `Up` and (−π, 0) for `Down`.
    pub fn inverse(&self, p: &Cartesian, elbow: Elbow) -> Result<JointVector<2>, KinematicsError> {
        let r2 = p.norm_squared();
        let (min_m, max_m) = self.reach();
        let c2 = (r2 - self.l1 * self.l1 - self.l2 * self.l2) / (2.0 * self.l1 * self.l2);
        if !(-1.0..=1.0).contains(&c2) {
            return Err(KinematicsError::OutsideWorkspace { x: p.x, y: p.y, radius_m: r2.sqrt(), min_m, max_m });
        }
        let s2_abs = (1.0 - c2 * c2).sqrt();
        let s2 = match elbow {
            Elbow::Up => s2_abs,
            Elbow::Down => -s2_abs,
        };
        let q2 = s2.atan2(c2);
        let q1 = p.y.atan2(p.x) - (self.l2 * s2).atan2(self.l1 + self.l2 * c2);
        Ok(JointVector::<2>::new(wrap_angle(q1), q2))
    }

    /// The joint motion for a tip motion on `elbow`: `q = IK(p)`, `q̇ = J⁻¹ ṗ`,
    /// `q̈ = J⁻¹ (p̈ − J̇(q, q̇) q̇)`, as `(q, q̇, q̈)`; `None` where `p` is out of reach or the
    /// Jacobian is singular. With arc length in place of time it gives `q`, `q'`, `q''` along a
    /// path from `p`, `p'`, `p''`.
    pub fn inverse_motion(
        &self,
        p: &Cartesian,
        pd: &Cartesian,
        pdd: &Cartesian,
        elbow: Elbow,
    ) -> Option<(JointVector<2>, JointVector<2>, JointVector<2>)> {
        let q = self.inverse(p, elbow).ok()?;
        let j_inv = self.jacobian(&q).try_inverse()?;
        let qd = j_inv * pd;
        let qdd = j_inv * (pdd - self.jdot_qdot(&q, &qd));
        Some((q, qd, qdd))
    }

    /// Checks that the elbow angle is at least `margin_rad` away from 0 and ±π, where the
    /// Jacobian (det J = l1 l2 sin q2) loses rank and Cartesian motion is not controllable.
    pub fn check_away_from_singularity(&self, q: &JointVector<2>, margin_rad: f64) -> Result<(), KinematicsError> {
        // Distance of q2 from the nearest multiple of π.
        let folded = wrap_angle(q[1]).abs();
        let distance = folded.min(std::f64::consts::PI - folded);
        if distance < margin_rad {
            return Err(KinematicsError::NearSingularity {
                q2_deg: q[1].to_degrees(),
                margin_deg: margin_rad.to_degrees(),
            });
        }
        Ok(())
    }
}

/// Wraps an angle into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const ARM: TwoLink = TwoLink { l1: 0.45, l2: 0.45 };

    fn q_strategy() -> impl Strategy<Value = JointVector<2>> {
        (-3.1f64..3.1, -3.1f64..3.1).prop_map(|(a, b)| JointVector::<2>::new(a, b))
    }

    proptest! {
        #[test]
        fn jacobian_matches_finite_differences(q in q_strategy()) {
            let h = 1e-6;
            let j = ARM.jacobian(&q);
            for col in 0..2 {
                let mut dq = JointVector::<2>::zeros();
                dq[col] = h;
                let fd = (ARM.forward(&(q + dq)) - ARM.forward(&(q - dq))) / (2.0 * h);
                prop_assert!((j.column(col) - fd).norm() < 1e-8, "column {col}: {} vs {}", j.column(col), fd);
            }
        }

        #[test]
        fn jdot_qdot_matches_finite_differences(q in q_strategy(), w1 in -10.0f64..10.0, w2 in -10.0f64..10.0) {
            // d/dt (J(q(t)) q̇) along q(t) = q + q̇ t with q̈ = 0 is exactly J̇ q̇.
            let qd = JointVector::<2>::new(w1, w2);
            let h = 1e-6;
            let fd = (ARM.jacobian(&(q + qd * h)) * qd - ARM.jacobian(&(q - qd * h)) * qd) / (2.0 * h);
            let exact = ARM.jdot_qdot(&q, &qd);
            prop_assert!((exact - fd).norm() < 1e-5 * (1.0 + exact.norm()), "{exact} vs {fd}");
        }

        #[test]
        fn ik_inverts_fk_on_both_elbows(q1 in -3.1f64..3.1, q2 in 0.05f64..3.09, up in any::<bool>()) {
            let q = if up { JointVector::<2>::new(q1, q2) } else { JointVector::<2>::new(q1, -q2) };
            let elbow = Elbow::of(&q);
            prop_assert_eq!(elbow, if up { Elbow::Up } else { Elbow::Down });
            let back = ARM.inverse(&ARM.forward(&q), elbow).unwrap();
            prop_assert!((wrap_angle(back[0] - q[0])).abs() < 1e-7 && (back[1] - q[1]).abs() < 1e-7,
                "{q} -> {back}");
        }

        #[test]
        fn fk_of_ik_is_the_point(r in 0.01f64..0.899, theta in -std::f64::consts::PI..std::f64::consts::PI, up in any::<bool>()) {
            let p = Cartesian::new(r * theta.cos(), r * theta.sin());
            let elbow = if up { Elbow::Up } else { Elbow::Down };
            let q = ARM.inverse(&p, elbow).unwrap();
            prop_assert!((ARM.forward(&q) - p).norm() < 1e-10);
        }
    }

    #[test]
    fn paper_line_start_is_elbow_up_at_minus_6_and_102_degrees() {
        let q = ARM.inverse(&Cartesian::new(0.4, 0.4), Elbow::Up).unwrap();
        assert!((q[0].to_degrees() + 6.058).abs() < 1e-2, "{}", q[0].to_degrees());
        assert!((q[1].to_degrees() - 102.115).abs() < 1e-2, "{}", q[1].to_degrees());
    }

    #[test]
    fn points_out_of_reach_are_rejected_with_the_radius() {
        let err = ARM.inverse(&Cartesian::new(0.8, 0.5), Elbow::Up).unwrap_err();
        match err {
            KinematicsError::OutsideWorkspace { radius_m, max_m, .. } => {
                assert!((radius_m - 0.8f64.hypot(0.5)).abs() < 1e-12);
                assert_eq!(max_m, 0.9);
            }
            other => panic!("unexpected {other:?}"),
        }
        assert!(err.to_string().contains("outside the workspace"));
    }

    #[test]
    fn singularity_margin_is_measured_from_zero_and_pi() {
        let margin = 5f64.to_radians();
        for q2_deg in [0.0, 4.9, -4.9, 175.1, -175.1, 180.0] {
            let q = JointVector::<2>::new(0.3, f64::to_radians(q2_deg));
            assert!(ARM.check_away_from_singularity(&q, margin).is_err(), "{q2_deg}");
        }
        for q2_deg in [5.1, -5.1, 90.0, 174.9, -174.9] {
            let q = JointVector::<2>::new(0.3, f64::to_radians(q2_deg));
            assert!(ARM.check_away_from_singularity(&q, margin).is_ok(), "{q2_deg}");
        }
    }

    #[test]
    fn wrap_angle_stays_in_half_open_interval() {
        use std::f64::consts::PI;
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
    }
}
