//! A jog as it is followed: its velocity ramps towards the target, and in Cartesian space the
//! tip's setpoint moves on the elbow the jog started on.

use super::sample::{joint_setpoint, Followed};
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

#[cfg(test)]
mod tests {
    use super::super::bench::{Bench, START};
    use super::super::Reference;
    use super::*;
    use crate::config::Mode;

    fn jog(space: JogSpace, target: JointVector<2>) -> Jog {
        Jog { space, target, accel: JointVector::<2>::new(2.0, 4.0) }
    }

    #[test]
    fn a_joint_jog_ramps_to_its_target_and_back_to_rest() {
        let mut bench = Bench::at_start(Mode::PdDob);
        let start = *bench.servo.setpoint();
        let target = JointVector::<2>::new(0.1, -0.2);
        let mut reference =
            Reference::Jog(JogReference::new(jog(JogSpace::Joint, target), &bench.config.kinematics, &start));
        // 0.05 s at 2 and 4 rad/s² reach 0.1 and 0.2 rad/s.
        let samples = bench.run(&mut reference, 1_000);
        assert_eq!(samples.len(), 1_000, "a jog runs until its target is zero");
        let ramp = samples[499].setpoint.unwrap();
        assert!(
            (ramp.velocity - target).norm() < 1e-12
                && (ramp.acceleration - JointVector::<2>::new(2.0, -4.0)).norm() < 1e-9,
            "{ramp:?}"
        );
        let cruise = samples[999].setpoint.unwrap();
        assert_eq!((cruise.velocity, cruise.acceleration), (target, JointVector::zeros()));
        // The position is the integral of the ramp: 0.05 s up, then 0.05 s at the target.
        let travelled = cruise.position - start.position;
        assert!((travelled - target * (0.1 - 0.025)).norm() < 1e-9, "{travelled}");

        let Reference::Jog(j) = &mut reference else { panic!("a jog") };
        j.set_target(JointVector::zeros());
        let samples = bench.run(&mut reference, 1_000);
        assert!(samples.len().abs_diff(500) <= 1, "down in 0.05 s: {}", samples.len());
        assert!(reference.is_done(0.0, &samples[0].modified));
    }

    #[test]
    fn a_cartesian_jog_moves_the_tip_on_its_elbow_and_stops_at_the_edge_of_reach() {
        let mut bench = Bench::at_start(Mode::PdDob);
        let start = *bench.servo.setpoint();
        let outwards = Cartesian::new(0.5, 0.5) * 2.0f64.sqrt().recip();
        let mut reference = JogReference::new(jog(JogSpace::Cartesian, outwards), &bench.config.kinematics, &start);
        let mut last = TaskSample::at_rest(START);
        for _ in 0..40_000 {
            let followed = bench
                .step(|sample| reference.follow(&sample.config.kinematics, sample.servo.setpoint(), sample.period_s));
            let Some(setpoint) = followed.setpoint else {
                // At the edge of reach (0.9 m): no setpoint, the jog's velocity is zero.
                assert!((last.position.norm() - 0.9).abs() < 1e-3, "{last:?}");
                assert!(reference.velocity == JointVector::<2>::zeros() && !reference.is_at_rest());
                return;
            };
            assert_eq!(Elbow::of(&setpoint.position), Elbow::Up);
            assert!((bench.config.kinematics.forward(&setpoint.position) - followed.reference.position).norm() < 1e-9);
            last = followed.reference;
        }
        panic!("the jog never reached the edge: {last:?}");
    }
}
