//! What a reference is asked for at one sample, and what it gives: the tip references and the
//! joint setpoint, in joint or Cartesian terms.

use crate::config::ControllerConfig;
use crate::kinematics::{Elbow, TwoLink};
use crate::pd::JointSetpoint;
use crate::servo::{JointServo, Measurement, OpenLoopJoint};
use crate::task::{Modification, TaskSample};

/// The PD period and how many of them make a modifier period: fixed by the configuration, so
/// worked out once rather than at every sample (two divisions cost the step ~10 %).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clock {
    /// The PD period (s).
    pub period_s: f64,
    /// PD periods per modifier period.
    pub modifier_every: u64,
}

impl Clock {
    /// The clock of a validated configuration.
    pub fn of(config: &ControllerConfig) -> Clock {
        Clock { period_s: config.pd_period_s(), modifier_every: config.pd_periods_per_modifier_period() }
    }
}

/// What a reference is asked for at one sample.
pub struct Sample<'a> {
    /// The controller's configuration.
    pub config: &'a ControllerConfig,
    /// The servo, before it acts on this sample.
    pub servo: &'a JointServo,
    /// What the servo measured at this sample.
    pub measured: &'a Measurement,
    /// The PD period (s).
    pub period_s: f64,
    /// Time since the reference started (s).
    pub time_s: f64,
    /// This sample starts a modifier period: the modifier and the time scaling choose anew.
    pub modifier_tick: bool,
    /// The modifier period (s).
    pub modifier_period_s: f64,
}

/// What a reference gives at one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Followed {
    /// The nominal reference `p_r(t)`.
    pub reference: TaskSample<2>,
    /// The reference the setpoint came from (`p_r` unless modified or time-scaled).
    pub modified: TaskSample<2>,
    /// The joint setpoint; `None` where `modified` is unreachable or singular.
    pub setpoint: Option<JointSetpoint<2>>,
    /// What the modifier or the time scaling chose, where it chose this sample.
    pub modification: Option<Modification>,
    /// A joint that gets its own command rather than the servo's.
    pub open_loop: Option<OpenLoopJoint>,
}

impl<'a> Sample<'a> {
    /// The `pd_sample`-th PD sample since the controller started (the modifier runs at every
    /// `clock.modifier_every`-th), `time_s` after the reference started.
    pub fn new(
        config: &'a ControllerConfig,
        clock: Clock,
        servo: &'a JointServo,
        measured: &'a Measurement,
        time_s: f64,
        pd_sample: u64,
    ) -> Self {
        let Clock { period_s, modifier_every } = clock;
        Sample {
            config,
            servo,
            measured,
            period_s,
            time_s,
            modifier_tick: pd_sample % modifier_every == 0,
            modifier_period_s: period_s * modifier_every as f64,
        }
    }
}

impl Followed {
    /// A joint setpoint with its Cartesian image for telemetry.
    pub fn joint(kinematics: &TwoLink, setpoint: JointSetpoint<2>) -> Followed {
        let sample = tip_sample(kinematics, &setpoint);
        Followed { reference: sample, modified: sample, setpoint: Some(setpoint), modification: None, open_loop: None }
    }
}

/// The tip's sample of a joint setpoint.
fn tip_sample(kinematics: &TwoLink, setpoint: &JointSetpoint<2>) -> TaskSample<2> {
    let j = kinematics.jacobian(&setpoint.position);
    TaskSample {
        position: kinematics.forward(&setpoint.position),
        velocity: j * setpoint.velocity,
        acceleration: j * setpoint.acceleration + kinematics.jdot_qdot(&setpoint.position, &setpoint.velocity),
    }
}

/// The joint setpoint for a Cartesian sample on `elbow`; `None` where the sample is
/// unreachable or singular.
pub fn joint_setpoint(kinematics: &TwoLink, sample: &TaskSample<2>, elbow: Elbow) -> Option<JointSetpoint<2>> {
    let (position, velocity, acceleration) =
        kinematics.inverse_motion(&sample.position, &sample.velocity, &sample.acceleration, elbow)?;
    Some(JointSetpoint { position, velocity, acceleration })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::reference_config;
    use crate::config::Mode;
    use crate::{Cartesian, JointVector};

    const ARM: TwoLink = TwoLink { l1: 0.45, l2: 0.45 };

    fn moving() -> JointSetpoint<2> {
        JointSetpoint {
            position: JointVector::<2>::new(0.3, 1.2),
            velocity: JointVector::<2>::new(0.5, -0.8),
            acceleration: JointVector::<2>::new(2.0, 3.0),
        }
    }

    #[test]
    fn a_joint_setpoint_is_seen_at_the_tip_by_differentiating_the_kinematics() {
        let s = moving();
        let followed = Followed::joint(&ARM, s);
        assert_eq!((followed.setpoint, followed.modified), (Some(s), followed.reference));
        // Central differences of the tip along the joint trajectory through `s`.
        let h = 1e-4;
        let tip = |t: f64| ARM.forward(&(s.position + s.velocity * t + s.acceleration * (0.5 * t * t)));
        let velocity = (tip(h) - tip(-h)) / (2.0 * h);
        let acceleration = (tip(h) - tip(0.0) * 2.0 + tip(-h)) / (h * h);
        assert!((followed.reference.position - tip(0.0)).norm() < 1e-15);
        assert!((followed.reference.velocity - velocity).norm() < 1e-7, "{velocity}");
        assert!((followed.reference.acceleration - acceleration).norm() < 1e-4, "{acceleration}");
    }

    #[test]
    fn the_joint_setpoint_of_a_tip_sample_is_its_inverse_where_the_tip_can_be() {
        let s = moving();
        let back = joint_setpoint(&ARM, &tip_sample(&ARM, &s), Elbow::of(&s.position)).unwrap();
        assert!((back.position - s.position).norm() < 1e-12 && (back.velocity - s.velocity).norm() < 1e-12);
        assert!((back.acceleration - s.acceleration).norm() < 1e-9, "{back:?}");
        assert_eq!(
            joint_setpoint(&ARM, &TaskSample::at_rest(Cartesian::new(1.0, 0.0)), Elbow::Up),
            None,
            "out of reach"
        );
    }

    #[test]
    fn the_modifier_ticks_every_pd_rate_over_modifier_rate_samples() {
        let config = reference_config(Mode::Proposed);
        let servo = JointServo::new(&config, JointVector::zeros()).unwrap();
        let mut servo_for_measuring = servo.clone();
        let measured = servo_for_measuring.sense(&JointVector::zeros());
        let ticks: Vec<u64> = (0..35)
            .filter(|k| Sample::new(&config, Clock::of(&config), &servo, &measured, 0.0, *k).modifier_tick)
            .collect();
        assert_eq!(ticks, [0, 10, 20, 30]);
        let sample = Sample::new(&config, Clock::of(&config), &servo, &measured, 0.25, 3);
        assert_eq!((sample.period_s, sample.modifier_period_s, sample.time_s), (1e-4, 1e-3, 0.25));
    }
}
