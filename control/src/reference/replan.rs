//! What a `lookahead` path identifies of the arm beyond SERD from what the DOB compensates
//! ([`crate::online_model`]), and the re-plan of its braking limit that this calls for once the
//! estimate is determined and differs from what the limit was planned with.

use super::sample::Sample;
use crate::online_model::{CorrectionEstimate, CorrectionEstimator};
use crate::time_scaling::{Serd, SerdCorrection};
use crate::{JointMatrix, JointVector};

/// The identified correction is used once one standard error of its effect on the inertia
/// (at the arm's configuration) is below this fraction of the identified inertia on each
/// joint.
const DETERMINED_FRACTION: f64 = 0.1;

/// Standard errors added to the identified tip mass for the braking plan: a heavier tip only
/// brakes earlier.
const TIP_MASS_SAFETY_SIGMAS: f64 = 2.0;

/// A new braking plan is asked for when the identified inertia at the arm's configuration
/// differs from the one the plan was made with by more than this fraction on a joint.
const REPLAN_FRACTION: f64 = 0.05;

/// Where a re-plan of the braking limit stands.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Replan {
    /// The limit fits the estimate, or there is none.
    Idle,
    /// A plan with this correction is wanted and not yet asked for.
    Wanted(SerdCorrection),
    /// Asked for, not yet installed.
    Pending,
}

/// The identification along one path and the re-plan it asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OnlineCorrection {
    estimator: CorrectionEstimator,
    estimate: Option<CorrectionEstimate>,
    /// The correction the path's braking limit is planned with.
    planned_with: SerdCorrection,
    replan: Replan,
}

impl OnlineCorrection {
    /// At the start of a path planned on SERD alone, fed every PD period `period_s`: a plan
    /// with `carried`, what earlier paths identified, is wanted at once (a payload stays on
    /// between paths).
    pub fn new(period_s: f64, carried: SerdCorrection) -> Self {
        OnlineCorrection {
            estimator: CorrectionEstimator::new(period_s),
            estimate: None,
            planned_with: SerdCorrection::default(),
            replan: if carried != SerdCorrection::default() { Replan::Wanted(carried) } else { Replan::Idle },
        }
    }

    /// Feeds the estimator at every PD sample, and at a modifier tick updates the estimate and
    /// asks for a braking plan with it where it is determined and differs from the plan's.
    pub fn identify(&mut self, sample: &Sample<'_>) {
        let Some(motion) = sample.servo.observed_motion(sample.measured) else { return };
        let (kinematics, q) = (&sample.config.kinematics, &sample.measured.position);
        let jacobian = kinematics.jacobian(q);
        self.estimator.filter(kinematics, q, &jacobian, &motion, &sample.measured.disturbance_nm);
        if !sample.modifier_tick {
            return;
        }
        self.estimator.observe();
        self.estimate = self.estimator.estimate();
        let (Some(estimate), Replan::Idle) = (self.estimate, self.replan) else { return };
        if let Some(wanted) =
            braking_correction(&estimate, self.planned_with, sample.servo.nominal_inertia(), &jacobian)
        {
            self.replan = Replan::Wanted(wanted);
        }
    }

    /// The estimate so far (from the 30th modifier period of the path on).
    pub fn estimate(&self) -> Option<CorrectionEstimate> {
        self.estimate
    }

    /// The correction a plan is wanted with, once: then it is pending.
    pub fn take_replan(&mut self) -> Option<SerdCorrection> {
        let Replan::Wanted(correction) = self.replan else { return None };
        self.replan = Replan::Pending;
        Some(correction)
    }

    /// The pending plan came back, `installed` with this correction, or not (the path cannot
    /// be braked on with it).
    pub fn answered(&mut self, installed: Option<SerdCorrection>) {
        self.replan = Replan::Idle;
        if let Some(correction) = installed {
            self.planned_with = correction;
        }
    }
}

/// The correction to plan the braking with for `estimate` at the configuration with Jacobian
/// `jacobian` on SERD with inertias `nominal`: `None` while one standard error of its effect
/// is too large, or where it is close to `planned`, what the limit was planned with.
fn braking_correction(
    estimate: &CorrectionEstimate,
    planned: SerdCorrection,
    nominal: &JointVector<2>,
    jacobian: &JointMatrix<2>,
) -> Option<SerdCorrection> {
    let inertia = |correction| Serd { inertia_kgm2: *nominal, correction }.mass_matrix(jacobian);
    // A row sum of |ΔM|: the torque on a joint per unit joint acceleration.
    let effect = |m: JointMatrix<2>, j: usize| m[(j, 0)].abs() + m[(j, 1)].abs();
    let identified = inertia(estimate.correction);
    let uncertainty = inertia(estimate.std_error) - inertia(SerdCorrection::default());
    if !(0..2).all(|j| effect(uncertainty, j) < DETERMINED_FRACTION * effect(identified, j)) {
        return None;
    }
    let SerdCorrection { coupling_kgm2, tip_mass_kg } = estimate.correction;
    let wanted = SerdCorrection {
        coupling_kgm2,
        tip_mass_kg: (tip_mass_kg + TIP_MASS_SAFETY_SIGMAS * estimate.std_error.tip_mass_kg).max(0.0),
    };
    let planned = inertia(planned);
    (0..2).any(|j| effect(inertia(wanted) - planned, j) > REPLAN_FRACTION * effect(planned, j)).then_some(wanted)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::TwoLink;

    const M_HAT: JointVector<2> = JointVector::<2>::new(2.28, 0.1);

    fn jacobian() -> JointMatrix<2> {
        TwoLink { l1: 0.45, l2: 0.45 }.jacobian(&JointVector::<2>::new(0.3, 1.2))
    }

    fn estimate(tip_mass_kg: f64, tip_mass_std_kg: f64) -> CorrectionEstimate {
        CorrectionEstimate {
            correction: SerdCorrection { coupling_kgm2: 0.07, tip_mass_kg },
            std_error: SerdCorrection { coupling_kgm2: 0.001, tip_mass_kg: tip_mass_std_kg },
            coulomb_nm: JointVector::zeros(),
            viscous_nms_per_rad: JointVector::zeros(),
        }
    }

    #[test]
    fn a_determined_payload_is_planned_for_with_its_safety_margin() {
        let wanted = braking_correction(&estimate(2.0, 0.01), SerdCorrection::default(), &M_HAT, &jacobian());
        assert_eq!(wanted, Some(SerdCorrection { coupling_kgm2: 0.07, tip_mass_kg: 2.0 + 2.0 * 0.01 }));
        // A slightly negative mass is none.
        let light = braking_correction(&estimate(-0.05, 0.01), SerdCorrection::default(), &M_HAT, &jacobian());
        assert_eq!(light.map(|c| c.tip_mass_kg), Some(0.0));
    }

    #[test]
    fn an_undetermined_or_already_planned_correction_asks_for_nothing() {
        assert_eq!(braking_correction(&estimate(2.0, 1.0), SerdCorrection::default(), &M_HAT, &jacobian()), None);
        let planned = SerdCorrection { coupling_kgm2: 0.07, tip_mass_kg: 2.0 };
        assert_eq!(braking_correction(&estimate(2.0, 0.01), planned, &M_HAT, &jacobian()), None, "within 5 %");
        let lighter = SerdCorrection { tip_mass_kg: 1.0, ..planned };
        assert!(braking_correction(&estimate(2.0, 0.01), lighter, &M_HAT, &jacobian()).is_some());
    }

    #[test]
    fn a_re_plan_is_handed_out_once_and_its_answer_sets_what_was_planned() {
        assert_eq!(OnlineCorrection::new(1e-4, SerdCorrection::default()).take_replan(), None);
        let carried = SerdCorrection { coupling_kgm2: 0.07, tip_mass_kg: 2.0 };
        let mut online = OnlineCorrection::new(1e-4, carried);
        assert_eq!(online.take_replan(), Some(carried));
        assert_eq!((online.take_replan(), online.replan), (None, Replan::Pending));
        online.answered(None);
        assert_eq!((online.replan, online.planned_with), (Replan::Idle, SerdCorrection::default()));
        online.answered(Some(carried));
        assert_eq!(online.planned_with, carried);
        assert_eq!(online.estimate(), None, "nothing observed");
    }
}
