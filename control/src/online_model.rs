//! Online identification of what SERD misses, from what the DOB compensates.
//!
//! The DOB makes an unknown payload harmless while the arm accelerates, but the look-ahead
//! braking plan is made in advance on SERD: with a payload the arm needs more torque to brake
//! than planned and overshoots. Along a path the DOB's estimate is explained by
//!
//! ```text
//!   δ̂ ≈ m Jᵀ p̈ + c (q̈₂, q̈₁) + f_c sgn(q̇) + b q̇        (per joint: Coulomb f_c,i, viscous b_i)
//! ```
//!
//! a point mass `m` at the tip (the payload), the inertial coupling `c = M₁₂` that a per-joint
//! DOB leaves to itself, and friction, with `q̇`, `q̈` and `p̈ = J q̈ + J̇ q̇` through the DOB's own
//! `Q` so that they lag as `δ̂` does ([`crate::dob::FilteredMotion`]). Least squares over the
//! samples of the motion so far gives the [`SerdCorrection`] a braking plan is made with.
//!
//! The DOB's `q̈_Q` is a derivative of quantised positions and noisy, and `δ̂` contains the
//! same noise times `−M̂`: regressed on each other unfiltered, the noise alone pulls the
//! estimate towards `−M̂`. Both sides of every equation therefore pass through one more
//! low-pass ([`IDENTIFICATION_BANDWIDTH_RAD_S`], at the PD rate), which keeps the relation
//! (it is linear in the unknowns) and drops the noise.
//!
//! Friction must be among the unknowns although the plan leaves it out (it only helps
//! braking): at constant acceleration Coulomb friction and inertia resist alike, and only a
//! change of acceleration tells them apart. Until then the standard error of `m` stays large
//! and no estimate is reported.

use crate::dob::FilteredMotion;
use crate::kinematics::TwoLink;
use crate::time_scaling::SerdCorrection;
use crate::{JointMatrix, JointVector};
use nalgebra::{SMatrix, SVector};

/// Unknowns: tip mass (kg), coupling (kg m²), Coulomb friction per joint (N m), viscous
/// friction per joint (N m s/rad).
const UNKNOWNS: usize = 6;

/// Joint speed below which the sign of the velocity is not trusted for Coulomb friction
/// (rad/s): at rest the friction is whatever holds the arm, not `±f_c`.
const MOVING_RAD_S: f64 = 0.05;

/// Cut-off of the low-pass on both sides of the regression (rad/s): well below the DOB's `Q`,
/// where the quantisation noise of `q̈_Q` lives, well above the changes of a path's
/// acceleration (tens of milliseconds).
pub const IDENTIFICATION_BANDWIDTH_RAD_S: f64 = 100.0;

/// Samples before an estimate is reported at all: the residual variance needs degrees of
/// freedom (at the 1 kHz modifier rate, 30 ms of motion).
const MIN_SAMPLES: u32 = 30;

/// The identified correction and how well the data determine it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrectionEstimate {
    /// The estimate.
    pub correction: SerdCorrection,
    /// One standard error of each part.
    pub std_error: SerdCorrection,
    /// Coulomb friction per joint (N m).
    pub coulomb_nm: JointVector<2>,
    /// Viscous friction per joint (N m s/rad).
    pub viscous_nms_per_rad: JointVector<2>,
}

/// Least squares of the model above: the equations low-passed at every PD sample
/// ([`CorrectionEstimator::filter`]) and accumulated into the normal equations at the samples
/// asked for ([`CorrectionEstimator::observe`]); fixed-size, so nothing here allocates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrectionEstimator {
    pole: f64,
    /// The equations of the current sample, one row per joint, and their right-hand sides,
    /// low-passed.
    rows: SMatrix<f64, 2, UNKNOWNS>,
    targets: JointVector<2>,
    normal: SMatrix<f64, UNKNOWNS, UNKNOWNS>,
    rhs: SVector<f64, UNKNOWNS>,
    /// `Σ δ̂²`, for the residual.
    target_sq: f64,
    /// Scalar equations so far (two per sample).
    equations: u32,
}

impl CorrectionEstimator {
    /// An estimator fed every `period_s` (the PD period), from rest.
    pub fn new(period_s: f64) -> Self {
        CorrectionEstimator {
            pole: (-IDENTIFICATION_BANDWIDTH_RAD_S * period_s).exp(),
            rows: SMatrix::zeros(),
            targets: JointVector::zeros(),
            normal: SMatrix::zeros(),
            rhs: SVector::zeros(),
            target_sq: 0.0,
            equations: 0,
        }
    }

    /// Every PD sample: the arm's kinematics, the joint positions (rad) and the Jacobian there,
    /// the motion through the DOB's `Q`, and the DOB's estimate `δ̂` (N m).
    pub fn filter(
        &mut self,
        kinematics: &TwoLink,
        q: &JointVector<2>,
        jacobian: &JointMatrix<2>,
        motion: &FilteredMotion<2>,
        disturbance: &JointVector<2>,
    ) {
        let tip_accel = jacobian * motion.acceleration + kinematics.jdot_qdot(q, &motion.velocity);
        let tip_force = jacobian.transpose() * tip_accel;
        let mut rows = SMatrix::<f64, 2, UNKNOWNS>::zeros();
        for joint in 0..2 {
            let speed = motion.velocity[joint];
            rows[(joint, 0)] = tip_force[joint];
            rows[(joint, 1)] = motion.acceleration[1 - joint];
            rows[(joint, 2 + joint)] = if speed.abs() > MOVING_RAD_S { speed.signum() } else { 0.0 };
            rows[(joint, 4 + joint)] = speed;
        }
        let a = self.pole;
        self.rows = self.rows * a + rows * (1.0 - a);
        self.targets = self.targets * a + disturbance * (1.0 - a);
    }

    /// Adds the filtered equations of the last sample to the regression.
    pub fn observe(&mut self) {
        for joint in 0..2 {
            let row = self.rows.row(joint).transpose();
            let target = self.targets[joint];
            self.normal += row * row.transpose();
            self.rhs += row * target;
            self.target_sq += target * target;
            self.equations += 1;
        }
    }

    /// The least-squares estimate, or `None` before `MIN_SAMPLES` (30) modifier periods or
    /// where the data leave it undetermined.
    pub fn estimate(&self) -> Option<CorrectionEstimate> {
        if self.equations < 2 * MIN_SAMPLES {
            return None;
        }
        // A joint that never moved leaves its friction columns empty: pin those unknowns to
        // zero (a unit diagonal) rather than give up on the rest.
        let mut normal = self.normal;
        for k in 2..UNKNOWNS {
            if normal[(k, k)] == 0.0 {
                normal[(k, k)] = 1.0;
            }
        }
        let cholesky = normal.cholesky()?;
        let theta = cholesky.solve(&self.rhs);
        let residual_sq = (self.target_sq - theta.dot(&self.rhs)).max(0.0);
        let variance = residual_sq / f64::from(self.equations - UNKNOWNS as u32);
        let std_error = |k: usize| {
            let unit = SVector::<f64, UNKNOWNS>::from_fn(|i, _| if i == k { 1.0 } else { 0.0 });
            (variance * cholesky.solve(&unit)[k]).sqrt()
        };
        Some(CorrectionEstimate {
            correction: SerdCorrection { tip_mass_kg: theta[0], coupling_kgm2: theta[1] },
            std_error: SerdCorrection { tip_mass_kg: std_error(0), coupling_kgm2: std_error(1) },
            coulomb_nm: JointVector::<2>::new(theta[2], theta[3]),
            viscous_nms_per_rad: JointVector::<2>::new(theta[4], theta[5]),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::ArmModel;
    use proptest::prelude::*;

    /// Samples of a motion away from zero speed (where the model's smoothed Coulomb friction
    /// is ±f_c), with changing accelerations.
    fn sample(t: f64) -> (JointVector<2>, FilteredMotion<2>) {
        let q = JointVector::<2>::new(0.3 * t.sin(), 1.5 + 0.4 * (1.3 * t).cos());
        let velocity = JointVector::<2>::new(0.8 + 0.5 * t.cos(), -1.0 - 0.6 * (1.3 * t).sin());
        let acceleration = JointVector::<2>::new(-20.0 * (2.1 * t).sin(), 35.0 * (1.7 * t).cos());
        (q, FilteredMotion { velocity, acceleration })
    }

    /// What a perfect DOB reports on an arm whose torque is `M̂ q̈ + c (q̈₂, q̈₁) + m Jᵀ p̈ +
    /// friction`, computed independently through the full model: a payload `m` on an arm
    /// whose own inertia is SERD's plus the coupling (`ArmModel` with its payload, less the
    /// bare arm's rigid-body torque, plus the SERD-with-coupling torque).
    fn disturbance(payload_kg: f64, coupling: f64, q: &JointVector<2>, motion: &FilteredMotion<2>) -> JointVector<2> {
        let (qd, qdd) = (&motion.velocity, &motion.acceleration);
        let bare = ArmModel::cicese();
        let loaded = ArmModel { payload_kg, ..bare };
        let payload_and_friction =
            loaded.inverse_dynamics(q, qd, qdd) - bare.mass_matrix(q) * qdd - bare.coriolis(q, qd);
        payload_and_friction + JointVector::<2>::new(coupling * qdd[1], coupling * qdd[0])
    }

    /// One sample through an estimator whose period is 1 s: its low-pass (pole e^−100) passes
    /// the sample through unchanged.
    fn held(
        e: &mut CorrectionEstimator,
        kinematics: &TwoLink,
        q: &JointVector<2>,
        motion: &FilteredMotion<2>,
        d: &JointVector<2>,
    ) {
        e.filter(kinematics, q, &kinematics.jacobian(q), motion, d);
        e.observe();
    }

    proptest! {
        /// On samples of the exact model, the estimate is the model.
        #[test]
        fn recovers_payload_coupling_and_friction(payload in 0.0f64..4.0, coupling in -0.1f64..0.2, seed in 0u64..1000) {
            let arm = ArmModel::cicese();
            let kinematics = arm.kinematics();
            // Fed at one sample per period, the filter settles to its input: held samples.
            let mut estimator = CorrectionEstimator::new(1.0);
            for k in 0..200 {
                let (q, motion) = sample(k as f64 * 1e-2 + seed as f64);
                held(&mut estimator, &kinematics, &q, &motion, &disturbance(payload, coupling, &q, &motion));
            }
            let e = estimator.estimate().expect("an exact model is determined");
            prop_assert!((e.correction.tip_mass_kg - payload).abs() < 1e-6, "{:?}", e.correction);
            prop_assert!((e.correction.coupling_kgm2 - coupling).abs() < 1e-6, "{:?}", e.correction);
            prop_assert!(e.std_error.tip_mass_kg < 1e-6);
            for (j, link) in arm.links.iter().enumerate() {
                prop_assert!((e.coulomb_nm[j] - link.coulomb_nm).abs() < 1e-6 * link.coulomb_nm);
                prop_assert!((e.viscous_nms_per_rad[j] - link.viscous_nms_per_rad).abs() < 1e-6 * link.viscous_nms_per_rad);
            }
        }
    }

    #[test]
    fn acceleration_noise_does_not_bias_the_estimate() {
        // At 10 kHz, q̈_Q carries white noise n of ±40 rad/s² (a quantised encoder differenced
        // twice) and δ̂ = δ − M̂ n carries it too; the motion itself changes over ~0.1 s.
        let arm = ArmModel::cicese();
        let m_hat = JointVector::<2>::new(2.28, 0.1);
        let dt = 1e-4;
        let mut estimator = CorrectionEstimator::new(dt);
        let mut seed = 12345u64;
        let mut noise = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 80.0
        };
        for k in 0..5000 {
            let (q, truth) = sample(k as f64 * dt * 20.0);
            let n = JointVector::<2>::new(noise(), noise());
            let measured = FilteredMotion { acceleration: truth.acceleration + n, ..truth };
            let d = disturbance(2.0, 0.07, &q, &truth) - m_hat.component_mul(&n);
            let kinematics = arm.kinematics();
            estimator.filter(&kinematics, &q, &kinematics.jacobian(&q), &measured, &d);
            if k % 10 == 0 {
                estimator.observe();
            }
        }
        let e = estimator.estimate().unwrap();
        assert!((e.correction.tip_mass_kg - 2.0).abs() < 0.1, "{:?}", e);
        assert!((e.correction.coupling_kgm2 - 0.07).abs() < 0.025, "{:?}", e);
    }

    #[test]
    fn constant_acceleration_cannot_tell_mass_from_friction() {
        // A steady acceleration at one configuration: Coulomb friction and the payload resist
        // alike; the estimate must not claim to know the mass.
        let arm = ArmModel::cicese();
        let mut estimator = CorrectionEstimator::new(1.0);
        let q = JointVector::<2>::new(0.1, 1.8);
        for k in 0..200 {
            let t = k as f64 * 1e-3;
            let motion = FilteredMotion {
                velocity: JointVector::<2>::new(0.5 + 10.0 * t, -0.5 - 20.0 * t),
                acceleration: JointVector::<2>::new(10.0, -20.0),
            };
            let noise = JointVector::<2>::new((12.9898 * t).sin(), (78.233 * t).cos()) * 0.5;
            held(&mut estimator, &arm.kinematics(), &q, &motion, &(disturbance(2.0, 0.07, &q, &motion) + noise));
        }
        assert!(estimator.estimate().is_none_or(|e| e.std_error.tip_mass_kg > 0.5), "{:?}", estimator.estimate());
    }
}
