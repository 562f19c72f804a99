//! A category-1 stop in joint space: each joint's velocity setpoint ramps to zero at its
//! admissible deceleration, starting from where the arm is. Where the arm runs ahead of the
//! ramp (it carries more than the nominal model: it cannot brake as hard as planned), the
//! position setpoint moves with the arm instead of pulling it back, so that the servo brakes on
//! the velocity error alone, at its torque limit, and the arm comes to rest where it can rather
//! than swinging back and forth about a setpoint it overran.

use super::sample::{Followed, Sample};
use crate::pd::JointSetpoint;
use crate::JointVector;

/// The stop's state: the velocity setpoint and the deceleration it ramps down at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointStop {
    velocity: JointVector<2>,
    decel: JointVector<2>,
    /// No joint was ahead of its setpoint in the last sample and the ramp is at zero.
    at_rest: bool,
}

impl JointStop {
    /// From `velocity` (rad/s) at `decel` (rad/s², positive).
    pub fn new(velocity: JointVector<2>, decel: JointVector<2>) -> Self {
        debug_assert!(decel.iter().all(|a| *a > 0.0));
        JointStop { velocity, decel, at_rest: false }
    }

    /// One PD period on from the servo's last setpoint.
    pub fn follow(&mut self, sample: &Sample<'_>) -> Followed {
        let dt = sample.period_s;
        let previous = self.velocity;
        let step = self.decel * dt;
        self.velocity = JointVector::from_fn(|j, _| previous[j] - previous[j].clamp(-step[j], step[j]));
        let acceleration = (self.velocity - previous) / dt;
        let last = sample.servo.setpoint().position;
        let mut position = last + (previous + self.velocity) * (0.5 * dt);
        let (q, v) = (&sample.measured.position, &sample.measured.velocity_rad_s);
        let mut ahead = false;
        for j in 0..2 {
            // Moving away from the setpoint, faster than a period's braking takes off: the
            // setpoint goes with the arm.
            if (q[j] - position[j]) * v[j] > 0.0 && v[j].abs() > step[j] {
                position[j] = q[j];
                ahead = true;
            }
        }
        self.at_rest = !ahead && self.velocity.iter().all(|v| *v == 0.0);
        Followed::joint(&sample.config.kinematics, JointSetpoint { position, velocity: self.velocity, acceleration })
    }

    /// The ramp is at zero and the arm no longer runs ahead of it.
    pub fn is_done(&self) -> bool {
        self.at_rest
    }
}
