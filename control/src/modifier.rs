//! The paper's Cartesian acceleration modifier (eq. 13–24), for N joints and an N-dimensional
//! task space.
//!
//! Under SERD the task acceleration is affine in the joint torque, `p̈ = c + D τ` with
//! `c = J̇(q,q̇) q̇` and `D = J(q) M̂⁻¹` (eq. 13, 16, 17). For a requested acceleration along a
//! direction `u`, the torque `τ(α) = D⁻¹(α u − c)` is affine in the scalar α, so each joint's
//! bound `τ_min,i ≤ τ_i(α) ≤ τ_max,i` is an interval of α and the admissible α are their
//! intersection. The largest admissible α ≤ 1 is the paper's eq. 18–22 solved for the binding
//! joint (for the square case both give the same α; the interval form also tells when no α
//! works at all).

use crate::bounds::TorqueBounds;
use crate::task::{Inadmissible, Modification, TaskSample};
use crate::{JointMatrix, JointVector};
use nalgebra::{Const, DimMin};

/// Below this norm a requested acceleration has no usable direction (m/s²).
const DIRECTION_EPS: f64 = 1e-9;

/// The admissible scale factors `α ∈ [lower, upper]` for a direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlphaInterval {
    /// Smallest admissible α (may be −∞).
    pub lower: f64,
    /// Largest admissible α (may be +∞).
    pub upper: f64,
    /// The joint (0-based) whose bound sets `upper`, if any.
    pub upper_binding_joint: Option<usize>,
}

/// All α with `bounds.lower ≤ D⁻¹(α direction − c) ≤ bounds.upper`.
pub fn alpha_interval<const N: usize>(
    c: &JointVector<N>,
    d: &JointMatrix<N>,
    direction: &JointVector<N>,
    bounds: &TorqueBounds<N>,
) -> Result<AlphaInterval, Inadmissible>
where
    Const<N>: DimMin<Const<N>, Output = Const<N>>,
{
    let lu = d.lu();
    let slope = lu.solve(direction).ok_or(Inadmissible::SingularMap)?;
    let offset = -lu.solve(c).ok_or(Inadmissible::SingularMap)?;
    affine_interval(&slope, &offset, bounds)
}

/// All x with `bounds.lower ≤ slope x + offset ≤ bounds.upper`: the torque of each joint is
/// affine in one scalar (the modifier's α, or the path acceleration `s̈` of a time scaling),
/// so its bound is an interval of x, and the admissible x are their intersection.
pub fn affine_interval<const N: usize>(
    slope: &JointVector<N>,
    offset: &JointVector<N>,
    bounds: &TorqueBounds<N>,
) -> Result<AlphaInterval, Inadmissible> {
    let mut interval = AlphaInterval { lower: f64::NEG_INFINITY, upper: f64::INFINITY, upper_binding_joint: None };
    for i in 0..N {
        let (lo, hi) = (bounds.lower[i] - offset[i], bounds.upper[i] - offset[i]);
        if slope[i].abs() < f64::EPSILON * (1.0 + offset[i].abs()) {
            // This joint's torque does not depend on x.
            if lo > 0.0 || hi < 0.0 {
                return Err(Inadmissible::Empty);
            }
            continue;
        }
        let (a, b) = if slope[i] > 0.0 { (lo / slope[i], hi / slope[i]) } else { (hi / slope[i], lo / slope[i]) };
        interval.lower = interval.lower.max(a);
        if b < interval.upper {
            interval.upper = b;
            interval.upper_binding_joint = Some(i);
        }
    }
    if interval.lower > interval.upper {
        return Err(Inadmissible::Empty);
    }
    Ok(interval)
}

/// Gains of the recovery of lost progress outside saturation (eq. 23–24).
///
/// Eq. 24 as printed, `p̈_c = K ∫(p̈_r − p̈_m) dt` with `p̈_m = p̈_r − p̈_c`, makes the velocity
/// deficit `Δv = ∫(p̈_r − p̈_m)` obey `Δv̇ = K Δv`: it *grows* for K > 0. Here the sign is taken
/// so that the deficit shrinks, `p̈_m = p̈_r + K_v Δv + K_p Δp`, with `Δp = p_r − p_m`. The
/// paper's recovery is `K_p = 0`; it restores the speed but leaves the distance lost during
/// saturation, so the arm stops short. `K_p > 0` recovers the position too.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecoveryGains {
    /// Gain on the velocity deficit (1/s).
    pub kv_per_s: f64,
    /// Gain on the position deficit (1/s²).
    pub kp_per_s2: f64,
}

/// The modified trajectory `p_m` and the rule that steers it.
#[derive(Debug, Clone)]
pub struct AccelerationModifier<const N: usize> {
    recovery: RecoveryGains,
    modified: TaskSample<N>,
}

impl<const N: usize> AccelerationModifier<N>
where
    Const<N>: DimMin<Const<N>, Output = Const<N>>,
{
    /// A modifier whose modified trajectory starts at rest at `start`.
    pub fn new(recovery: RecoveryGains, start: JointVector<N>) -> Self {
        AccelerationModifier { recovery, modified: TaskSample::at_rest(start) }
    }

    /// Restarts the modified trajectory at `sample`.
    pub fn restart(&mut self, sample: TaskSample<N>) {
        self.modified = sample;
    }

    /// The modified trajectory now (`p_m`, `ṗ_m`, `p̈_m`).
    pub fn modified(&self) -> &TaskSample<N> {
        &self.modified
    }

    /// One modifier period: chooses `p̈_m` for the reference sample `reference` given the
    /// SERD map at the arm's current state (`c`, `D`) and the PD's torque bounds
    /// `τ_max = τ_lim − δ̂`. The recovery term is part of the request, so the α limit applies
    /// to it as well; on a straight line this is exactly eq. 24's switch (in saturation the
    /// request and `p̈_r` point the same way and scale to the same `p̈_max`).
    pub fn update(
        &mut self,
        reference: &TaskSample<N>,
        c: &JointVector<N>,
        d: &JointMatrix<N>,
        bounds: &TorqueBounds<N>,
    ) -> Modification {
        let request = reference.acceleration
            + (reference.velocity - self.modified.velocity) * self.recovery.kv_per_s
            + (reference.position - self.modified.position) * self.recovery.kp_per_s2;
        let (acceleration, modification) = if request.norm() < DIRECTION_EPS {
            (request, Modification::NoDirection)
        } else {
            match alpha_interval(c, d, &request, bounds) {
                Ok(iv) if iv.lower <= 1.0 && 1.0 <= iv.upper => (request, Modification::Nominal),
                Ok(iv) => {
                    // α ≤ 1 closest to 1; if even the smallest admissible α exceeds 1 (the
                    // velocity terms demand more), take that smallest one.
                    let alpha = iv.upper.min(1.0).max(iv.lower);
                    let binding_joint = if alpha == iv.upper { iv.upper_binding_joint } else { None };
                    (request * alpha, Modification::Scaled { alpha, binding_joint })
                }
                Err(why) => (JointVector::zeros(), Modification::Inadmissible(why)),
            }
        };
        self.modified.acceleration = acceleration;
        modification
    }

    /// Integrates the modified trajectory over `dt_s` at the acceleration chosen last.
    pub fn advance(&mut self, dt_s: f64) {
        let m = &mut self.modified;
        m.position += m.velocity * dt_s + m.acceleration * (0.5 * dt_s * dt_s);
        m.velocity += m.acceleration * dt_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::ArmModel;
    use crate::kinematics::{Elbow, TwoLink};
    use crate::Cartesian;
    use proptest::prelude::*;

    const ARM: TwoLink = TwoLink { l1: 0.45, l2: 0.45 };

    fn serd_map(q: &JointVector<2>, qd: &JointVector<2>, m_hat: &JointVector<2>) -> (Cartesian, JointMatrix<2>) {
        let d = ARM.jacobian(q) * JointMatrix::<2>::from_diagonal(&m_hat.map(|m| 1.0 / m));
        (ARM.jdot_qdot(q, qd), d)
    }

    fn feasible(alpha: f64, c: &Cartesian, d: &JointMatrix<2>, dir: &Cartesian, b: &TorqueBounds<2>) -> bool {
        let tau = d.try_inverse().unwrap() * (dir * alpha - c);
        (0..2).all(|i| tau[i] >= b.lower[i] - 1e-9 && tau[i] <= b.upper[i] + 1e-9)
    }

    proptest! {
        #[test]
        fn largest_alpha_matches_bisection(
            q1 in -3.0f64..3.0, q2 in 0.3f64..2.8,
            w1 in -4.0f64..4.0, w2 in -4.0f64..4.0,
            ax in -100.0f64..100.0, ay in -100.0f64..100.0,
            d1 in -40.0f64..40.0, d2 in -5.0f64..5.0,
        ) {
            let q = JointVector::<2>::new(q1, q2);
            let qd = JointVector::<2>::new(w1, w2);
            let m_hat = JointVector::<2>::new(2.28, 0.1);
            let (c, d) = serd_map(&q, &qd, &m_hat);
            let dir = Cartesian::new(ax, ay);
            prop_assume!(dir.norm() > 1.0);
            let bounds = TorqueBounds::after_disturbance(&JointVector::<2>::new(115.0, 15.0), &JointVector::<2>::new(d1, d2));
            match alpha_interval(&c, &d, &dir, &bounds) {
                Ok(iv) => {
                    prop_assert!(iv.upper.is_finite() && iv.lower.is_finite());
                    prop_assert!(feasible(iv.upper, &c, &d, &dir, &bounds));
                    prop_assert!(feasible(iv.lower, &c, &d, &dir, &bounds));
                    // Bisection from a feasible point up to an infeasible one.
                    let (mut lo, mut hi) = (iv.lower, iv.upper.abs() * 4.0 + 1e3);
                    prop_assert!(!feasible(hi, &c, &d, &dir, &bounds));
                    for _ in 0..200 {
                        let mid = 0.5 * (lo + hi);
                        if feasible(mid, &c, &d, &dir, &bounds) { lo = mid } else { hi = mid }
                    }
                    prop_assert!((lo - iv.upper).abs() < 1e-6 * (1.0 + iv.upper.abs()), "bisection {lo} vs {}", iv.upper);
                }
                Err(Inadmissible::Empty) => {
                    // No α on a fine grid over a wide range works either.
                    for k in -20_000..=20_000 {
                        prop_assert!(!feasible(k as f64 * 0.01, &c, &d, &dir, &bounds));
                    }
                }
                Err(Inadmissible::SingularMap) => prop_assert!(false, "D is regular for q2 in (0.3, 2.8)"),
            }
        }
    }

    #[test]
    fn paper_line_start_under_the_true_model_gives_the_independent_value() {
        // With the true inertia matrix in place of M̂ (and c = 0 at rest) the admissible start
        // acceleration is DESIGN.md §2's independently computed (4.95, −22.0) m/s².
        let q = ARM.inverse(&Cartesian::new(0.4, 0.4), Elbow::Up).unwrap();
        let m = ArmModel::cicese().mass_matrix(&q);
        let d = ARM.jacobian(&q) * m.try_inverse().unwrap();
        let bounds = TorqueBounds::symmetric(&JointVector::<2>::new(115.0, 15.0));
        let iv = alpha_interval(&Cartesian::zeros(), &d, &Cartesian::new(18.0, -80.0), &bounds).unwrap();
        let p_max = Cartesian::new(18.0, -80.0) * iv.upper;
        assert_eq!(iv.upper_binding_joint, Some(0));
        assert!((p_max.x - 4.949).abs() < 5e-3 && (p_max.y + 21.996).abs() < 5e-3, "{p_max}");
    }

    #[test]
    fn saturated_request_is_scaled_and_the_deficit_is_recovered_with_the_right_sign() {
        let m_hat = JointVector::<2>::new(2.28, 0.1);
        let q = ARM.inverse(&Cartesian::new(0.4, 0.4), Elbow::Up).unwrap();
        let (c, d) = serd_map(&q, &JointVector::zeros(), &m_hat);
        let bounds = TorqueBounds::symmetric(&JointVector::<2>::new(115.0, 15.0));
        let gains = RecoveryGains { kv_per_s: 30.0, kp_per_s2: 225.0 };
        let mut modifier = AccelerationModifier::new(gains, Cartesian::new(0.4, 0.4));
        let reference = TaskSample {
            position: Cartesian::new(0.4, 0.4),
            velocity: Cartesian::zeros(),
            acceleration: Cartesian::new(18.0, -80.0),
        };
        let m = modifier.update(&reference, &c, &d, &bounds);
        let Modification::Scaled { alpha, binding_joint } = m else { panic!("{m:?}") };
        assert!(alpha > 0.2 && alpha < 0.3 && binding_joint == Some(0), "{alpha}");
        // Behind the reference and not saturated: the modified trajectory speeds up towards it.
        modifier.restart(TaskSample::at_rest(Cartesian::new(0.4, 0.4)));
        let ahead = TaskSample {
            position: Cartesian::new(0.401, 0.396),
            velocity: Cartesian::new(0.05, -0.2),
            acceleration: Cartesian::zeros(),
        };
        assert_eq!(modifier.update(&ahead, &c, &d, &bounds), Modification::Nominal);
        let a = modifier.modified().acceleration;
        assert!(a.dot(&(ahead.velocity)) > 0.0, "recovery must push towards the reference: {a}");
    }
}
