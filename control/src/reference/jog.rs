//! A jog as it is followed: its velocity ramps towards the target, and in Cartesian space the
//! tip's setpoint moves on the elbow the jog started on.

use super::{joint_setpoint, Followed};
use crate::kinematics::{Elbow, TwoLink};
use crate::motion::{Jog, JogSpace};
use crate::pd::JointSetpoint;
use crate::task::TaskSample;
use crate::{Cartesian, JointVector};

/// A jog with its current velocity, tip setpoint and elbow.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JogReference {
    jog: Jog,
    /// Velocity now (rad/s or m/s per component).
    velocity: JointVector<2>,
    /// The tip's setpoint of a Cartesian jog (m).
    tip: Cartesian,
    elbow: Elbow,
}

impl JogReference {
    /// `jog` from rest at `setpoint`.
    pub fn new(jog: Jog, kinematics: &TwoLink, setpoint: &JointSetpoint<2>) -> Self {
        debug_assert!(jog.accel.iter().all(|a| *a > 0.0));
        JogReference {
            jog,
            velocity: JointVector::zeros(),
            tip: kinematics.forward(&setpoint.position),
            elbow: Elbow::of(&setpoint.position),
        }
    }

    /// The jog asked for.
    pub fn jog(&self) -> &Jog {
        &self.jog
    }

    /// Sets the velocity to ramp to (zero brings the jog to rest).
    pub fn set_target(&mut self, target: JointVector<2>) {
        self.jog.target = target;
    }

    /// At rest with nothing more asked.
    pub fn is_at_rest(&self) -> bool {
        self.jog.target.iter().all(|v| *v == 0.0) && self.velocity.iter().all(|v| *v == 0.0)
    }

    /// One PD period `period_s` on from the last `setpoint`: the velocity ramps one step
    /// towards the target and the position moves by the step's mean velocity. A Cartesian jog
    /// that would leave the reachable region stops there.
    pub fn follow(&mut self, kinematics: &TwoLink, setpoint: &JointSetpoint<2>, period_s: f64) -> Followed {
        let jog = self.jog;
        let previous = self.velocity;
        let max_step = jog.accel * period_s;
        self.velocity =
            JointVector::from_fn(|i, _| previous[i] + (jog.target[i] - previous[i]).clamp(-max_step[i], max_step[i]));
        let acceleration = (self.velocity - previous) / period_s;
        let step = (previous + self.velocity) * (0.5 * period_s);
        match jog.space {
            JogSpace::Joint => Followed::joint(
                kinematics,
                JointSetpoint { position: setpoint.position + step, velocity: self.velocity, acceleration },
            ),
            JogSpace::Cartesian => {
                let sample = TaskSample { position: self.tip + step, velocity: self.velocity, acceleration };
                let setpoint = joint_setpoint(kinematics, &sample, self.elbow);
                if setpoint.is_some() {
                    self.tip = sample.position;
                } else {
                    self.velocity = JointVector::zeros();
                }
                Followed { reference: sample, modified: sample, setpoint, modification: None, open_loop: None }
            }
        }
    }
}
