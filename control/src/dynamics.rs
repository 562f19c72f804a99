//! The full rigid-body model of the horizontal 2-link arm (no gravity): inertia matrix,
//! Coriolis/centrifugal torques, viscous and Coulomb friction and a point payload at the tip.
//!
//! This is the *true* arm for the simulator and the model a planner may use. The SERD-based
//! controller never uses it: it knows only the nominal diagonal inertias `M̂_ii`.

use crate::kinematics::TwoLink;
use crate::{JointMatrix, JointVector};
use serde::Deserialize;

/// Mass properties and friction of one link and its joint.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkParams {
    /// Joint axis to next joint axis (or to the tip) (m).
    pub length_m: f64,
    /// Joint axis to the link's centre of mass (m).
    pub com_m: f64,
    /// Link mass (kg).
    pub mass_kg: f64,
    /// Moment of inertia about the centre of mass (kg m²).
    pub inertia_kgm2: f64,
    /// Viscous friction coefficient of the joint (N m s/rad).
    pub viscous_nms_per_rad: f64,
    /// Coulomb friction level of the joint (N m).
    pub coulomb_nm: f64,
}

/// The arm: two links, a point payload at the tip, and how sharply Coulomb friction switches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmModel {
    /// Link 1 (shoulder) and link 2 (elbow).
    pub links: [LinkParams; 2],
    /// Point mass at the tip of link 2 (kg).
    pub payload_kg: f64,
    /// Coulomb friction is `F_c tanh(q̇ / v_s)`: a smooth stand-in for `F_c sign(q̇)` that an
    /// ODE integrator can step through (rad/s). Smaller is sharper and stiffer.
    pub coulomb_smoothing_rad_s: f64,
}

/// The constants of the inertia matrix: `M11 = a + 2b cos q2`, `M12 = d + b cos q2`, `M22 = d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InertiaConstants {
    /// kg m².
    pub a: f64,
    /// kg m².
    pub b: f64,
    /// kg m².
    pub d: f64,
}

impl ArmModel {
    /// The CICESE direct-drive arm of DESIGN.md §2 (Reyes & Kelly, 2001), no payload.
    pub fn cicese() -> Self {
        ArmModel {
            links: [
                LinkParams {
                    length_m: 0.45,
                    com_m: 0.091,
                    mass_kg: 23.902,
                    inertia_kgm2: 1.266,
                    viscous_nms_per_rad: 2.288,
                    coulomb_nm: 7.17,
                },
                LinkParams {
                    length_m: 0.45,
                    com_m: 0.048,
                    mass_kg: 3.880,
                    inertia_kgm2: 0.093,
                    viscous_nms_per_rad: 0.175,
                    coulomb_nm: 1.734,
                },
            ],
            payload_kg: 0.0,
            coulomb_smoothing_rad_s: 1e-3,
        }
    }

    /// The arm's kinematics (link lengths).
    pub fn kinematics(&self) -> TwoLink {
        TwoLink { l1: self.links[0].length_m, l2: self.links[1].length_m }
    }

    /// `a`, `b`, `d` of the closed form, with the payload as a point mass at distance `l2`.
    pub fn inertia_constants(&self) -> InertiaConstants {
        let [k1, k2] = &self.links;
        let (l1, l2, mp) = (k1.length_m, k2.length_m, self.payload_kg);
        InertiaConstants {
            a: k1.inertia_kgm2
                + k1.mass_kg * k1.com_m.powi(2)
                + k2.inertia_kgm2
                + k2.mass_kg * (l1 * l1 + k2.com_m.powi(2))
                + mp * (l1 * l1 + l2 * l2),
            b: k2.mass_kg * l1 * k2.com_m + mp * l1 * l2,
            d: k2.inertia_kgm2 + k2.mass_kg * k2.com_m.powi(2) + mp * l2 * l2,
        }
    }

    /// Inertia matrix `M(q)`.
    pub fn mass_matrix(&self, q: &JointVector<2>) -> JointMatrix<2> {
        let InertiaConstants { a, b, d } = self.inertia_constants();
        let c2 = q[1].cos();
        let m12 = d + b * c2;
        JointMatrix::<2>::new(a + 2.0 * b * c2, m12, m12, d)
    }

    /// Coriolis and centrifugal torques `C(q,q̇) q̇`.
    pub fn coriolis(&self, q: &JointVector<2>, qd: &JointVector<2>) -> JointVector<2> {
        let h = self.inertia_constants().b * q[1].sin();
        JointVector::<2>::new(-h * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]), h * qd[0] * qd[0])
    }

    /// Joint friction torques (opposing motion): viscous plus smoothed Coulomb.
    pub fn friction(&self, qd: &JointVector<2>) -> JointVector<2> {
        JointVector::<2>::from_fn(|i, _| {
            let link = &self.links[i];
            link.viscous_nms_per_rad * qd[i] + link.coulomb_nm * (qd[i] / self.coulomb_smoothing_rad_s).tanh()
        })
    }

    /// Joint accelerations for applied joint torques: `q̈ = M⁻¹ (τ − C q̇ − f(q̇))`.
    pub fn forward_dynamics(&self, q: &JointVector<2>, qd: &JointVector<2>, tau: &JointVector<2>) -> JointVector<2> {
        let rhs = tau - self.coriolis(q, qd) - self.friction(qd);
        // M is SPD everywhere (tested), so its Cholesky factor always exists.
        self.mass_matrix(q).cholesky().expect("the inertia matrix is positive definite").solve(&rhs)
    }

    /// Joint torques that produce `q̈` at `(q, q̇)`: `τ = M q̈ + C q̇ + f(q̇)`.
    pub fn inverse_dynamics(&self, q: &JointVector<2>, qd: &JointVector<2>, qdd: &JointVector<2>) -> JointVector<2> {
        self.mass_matrix(q) * qdd + self.coriolis(q, qd) + self.friction(qd)
    }

    /// Kinetic energy `½ q̇ᵀ M(q) q̇` (J); the arm is horizontal, so this is all its energy.
    pub fn kinetic_energy(&self, q: &JointVector<2>, qd: &JointVector<2>) -> f64 {
        0.5 * qd.dot(&(self.mass_matrix(q) * qd))
    }

    /// The same arm without friction (for energy checks and friction-free bounds).
    pub fn without_friction(mut self) -> Self {
        for link in &mut self.links {
            link.viscous_nms_per_rad = 0.0;
            link.coulomb_nm = 0.0;
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn closed_form_constants_match_design() {
        let k = ArmModel::cicese().inertia_constants();
        assert!((k.a - 2.351572).abs() < 1e-6, "{}", k.a);
        assert!((k.b - 0.083808).abs() < 1e-6, "{}", k.b);
        assert!((k.d - 0.1019395).abs() < 1e-6, "{}", k.d);
    }

    #[test]
    fn payload_matches_a_point_mass_added_to_link_2() {
        // A point mass mp at the tip is the same as link 2 with mass m2 + mp, its COM moved to
        // the combined centre, and the parallel-axis inertia about that centre.
        let mp = 2.0;
        let mut with_payload = ArmModel::cicese();
        with_payload.payload_kg = mp;
        let mut lumped = ArmModel::cicese();
        let l2 = lumped.links[1];
        let m = l2.mass_kg + mp;
        let com = (l2.mass_kg * l2.com_m + mp * l2.length_m) / m;
        lumped.links[1].mass_kg = m;
        lumped.links[1].com_m = com;
        lumped.links[1].inertia_kgm2 =
            l2.inertia_kgm2 + l2.mass_kg * (l2.com_m - com).powi(2) + mp * (l2.length_m - com).powi(2);
        let (x, y) = (with_payload.inertia_constants(), lumped.inertia_constants());
        assert!((x.a - y.a).abs() < 1e-12 && (x.b - y.b).abs() < 1e-12 && (x.d - y.d).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn mass_matrix_is_symmetric_positive_definite(q1 in -7.0f64..7.0, q2 in -7.0f64..7.0, mp in 0.0f64..5.0) {
            let mut arm = ArmModel::cicese();
            arm.payload_kg = mp;
            let m = arm.mass_matrix(&JointVector::<2>::new(q1, q2));
            prop_assert_eq!(m[(0, 1)], m[(1, 0)]);
            let eig = m.symmetric_eigenvalues();
            prop_assert!(eig.min() > 0.0, "eigenvalues {eig}");
        }

        #[test]
        fn coriolis_is_consistent_with_the_energy_rate(q2 in -3.1f64..3.1, w1 in -5.0f64..5.0, w2 in -5.0f64..5.0, t1 in -50.0f64..50.0, t2 in -10.0f64..10.0) {
            // Without friction dE/dt = q̇ᵀ τ for any torque: checks C against M's derivative.
            let arm = ArmModel::cicese().without_friction();
            let q = JointVector::<2>::new(0.2, q2);
            let qd = JointVector::<2>::new(w1, w2);
            let tau = JointVector::<2>::new(t1, t2);
            let qdd = arm.forward_dynamics(&q, &qd, &tau);
            let h = 1e-6;
            let e = |s: f64| arm.kinetic_energy(&(q + qd * s + qdd * (0.5 * s * s)), &(qd + qdd * s));
            let de_dt = (e(h) - e(-h)) / (2.0 * h);
            prop_assert!((de_dt - qd.dot(&tau)).abs() < 1e-5 * (1.0 + de_dt.abs()), "{de_dt} vs {}", qd.dot(&tau));
        }

        #[test]
        fn inverse_dynamics_inverts_forward_dynamics(q2 in -3.1f64..3.1, w1 in -5.0f64..5.0, w2 in -5.0f64..5.0, t1 in -100.0f64..100.0, t2 in -15.0f64..15.0) {
            let arm = ArmModel::cicese();
            let q = JointVector::<2>::new(-0.1, q2);
            let qd = JointVector::<2>::new(w1, w2);
            let tau = JointVector::<2>::new(t1, t2);
            let back = arm.inverse_dynamics(&q, &qd, &arm.forward_dynamics(&q, &qd, &tau));
            prop_assert!((back - tau).norm() < 1e-9 * (1.0 + tau.norm()));
        }
    }

    #[test]
    fn friction_opposes_motion() {
        let arm = ArmModel::cicese();
        let f = arm.friction(&JointVector::<2>::new(1.0, -1.0));
        assert!((f[0] - (2.288 + 7.17 * (1000f64).tanh())).abs() < 1e-9);
        assert!((f[1] + (0.175 + 1.734)).abs() < 1e-9);
        assert_eq!(arm.friction(&JointVector::<2>::zeros()), JointVector::<2>::zeros());
    }
}
