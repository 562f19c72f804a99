//! A jog as it is followed: its velocity ramps towards the target, each joint slowing down in
//! time to stop exactly at its limit, and in Cartesian space the tip's setpoint moves on the
//! elbow the jog started on.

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
    /// The joints a limit slowed down or held in the last period.
    held: [bool; 2],
}

impl JogReference {
    /// `jog` from rest at `setpoint`.
    pub fn new(jog: Jog, kinematics: &TwoLink, setpoint: &JointSetpoint<2>) -> Self {
        debug_assert!(jog.accel.iter().chain(jog.limits.decel_rad_s2.iter()).all(|a| *a > 0.0));
        JogReference {
            jog,
            velocity: JointVector::zeros(),
            tip: kinematics.forward(&setpoint.position),
            elbow: Elbow::of(&setpoint.position),
            held: [false; 2],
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

    /// The joints whose limit slowed the jog down or held it in the last period: braking to
    /// stop at the limit, or standing on it with the target still pushing out.
    pub fn held_at_limit(&self) -> [bool; 2] {
        self.held
    }

    /// One PD period `period_s` on from the last `setpoint`: the velocity ramps one step
    /// towards the target, no faster than each joint's limit allows, and the position moves
    /// by the step's mean velocity. A Cartesian jog that would leave the reachable region
    /// stops there.
    pub fn follow(&mut self, kinematics: &TwoLink, setpoint: &JointSetpoint<2>, period_s: f64) -> Followed {
        let previous = self.velocity;
        let max_step = self.jog.accel * period_s;
        let ramped = JointVector::from_fn(|i, _| {
            previous[i] + (self.jog.target[i] - previous[i]).clamp(-max_step[i], max_step[i])
        });
        match self.jog.space {
            JogSpace::Joint => self.follow_joints(kinematics, setpoint, ramped, period_s),
            JogSpace::Cartesian => self.follow_tip(kinematics, setpoint, ramped, period_s),
        }
    }

    fn follow_joints(
        &mut self,
        kinematics: &TwoLink,
        setpoint: &JointSetpoint<2>,
        ramped: JointVector<2>,
        period_s: f64,
    ) -> Followed {
        let (limits, previous, q) = (self.jog.limits, self.velocity, setpoint.position);
        let mut velocity = ramped;
        self.held = [false; 2];
        for j in 0..2 {
            let bound = limits.speed_towards(j, q[j], previous[j], ramped[j], period_s);
            if ramped[j].abs() > bound {
                velocity[j] = bound.copysign(ramped[j]);
                self.held[j] = true;
            }
        }
        let mut position = q + (previous + velocity) * (0.5 * period_s);
        for j in 0..2 {
            let inside = limits.clamp(j, position[j]);
            if inside != position[j] {
                (position[j], velocity[j], self.held[j]) = (inside, 0.0, true);
            }
        }
        self.velocity = velocity;
        let acceleration = (velocity - previous) / period_s;
        Followed::joint(kinematics, JointSetpoint { position, velocity, acceleration })
    }

    /// The tip velocity is scaled, its direction kept, so that the joint rates it implies
    /// (`q̇ = J⁻¹ v`) change by at most each joint's acceleration and stay within each
    /// joint's speed towards its limit.
    fn follow_tip(
        &mut self,
        kinematics: &TwoLink,
        setpoint: &JointSetpoint<2>,
        ramped: JointVector<2>,
        period_s: f64,
    ) -> Followed {
        let (limits, previous, q) = (self.jog.limits, self.velocity, setpoint.position);
        self.held = [false; 2];
        let Some(j_inv) = kinematics.jacobian(&q).try_inverse() else {
            return self.stop_tip(kinematics, setpoint);
        };
        let change = j_inv * (ramped - previous);
        let within_accel = (0..2).map(|j| limits.decel_rad_s2[j] * period_s / change[j].abs()).fold(1.0, f64::min);
        let mut velocity = previous + (ramped - previous) * within_accel;
        let rates = j_inv * velocity;
        let mut scale: f64 = 1.0;
        for j in 0..2 {
            let bound = limits.speed_towards(j, q[j], setpoint.velocity[j], rates[j], period_s);
            if rates[j].abs() > bound {
                scale = scale.min(bound / rates[j].abs());
                self.held[j] = true;
            }
        }
        velocity *= scale;
        let acceleration = (velocity - previous) / period_s;
        let sample =
            TaskSample { position: self.tip + (previous + velocity) * (0.5 * period_s), velocity, acceleration };
        match joint_setpoint(kinematics, &sample, self.elbow) {
            Some(next) if (0..2).all(|j| limits.clamp(j, next.position[j]) == next.position[j]) => {
                (self.tip, self.velocity) = (sample.position, velocity);
                Followed {
                    reference: sample,
                    modified: sample,
                    setpoint: Some(next),
                    modification: None,
                    open_loop: None,
                }
            }
            // The step's curvature in joint space would carry a joint past its limit (the
            // last partial step of a stop), or the tip out of reach: it stops where it is.
            Some(next) => {
                for j in 0..2 {
                    self.held[j] |= limits.clamp(j, next.position[j]) != next.position[j];
                }
                self.stop_tip(kinematics, setpoint)
            }
            None => {
                self.velocity = JointVector::zeros();
                Followed { reference: sample, modified: sample, setpoint: None, modification: None, open_loop: None }
            }
        }
    }

    /// The tip at rest where the last setpoint put it.
    fn stop_tip(&mut self, kinematics: &TwoLink, setpoint: &JointSetpoint<2>) -> Followed {
        self.velocity = JointVector::zeros();
        Followed::joint(kinematics, JointSetpoint::hold(setpoint.position))
    }
}

#[cfg(test)]
mod tests {
    use super::super::bench::{Bench, START};
    use super::super::Reference;
    use super::*;
    use crate::config::Mode;
    use crate::motion::JogLimits;
    use std::f64::consts::PI;

    /// The reference arm's admissible accelerations with a 10 % reserve (0.9 τ_lim / M̂).
    const DECEL: [f64; 2] = [0.9 * 115.0 / 2.28, 0.9 * 15.0 / 0.1];

    fn jog(space: JogSpace, target: JointVector<2>, min: JointVector<2>, max: JointVector<2>) -> Jog {
        let limits = JogLimits { min_rad: min, max_rad: max, decel_rad_s2: JointVector::from(DECEL) };
        Jog { space, target, accel: JointVector::<2>::new(2.0, 4.0), limits }
    }

    fn unbounded(space: JogSpace, target: JointVector<2>) -> Jog {
        jog(space, target, JointVector::repeat(-PI), JointVector::repeat(PI))
    }

    #[test]
    fn a_joint_jog_ramps_to_its_target_and_back_to_rest() {
        let mut bench = Bench::at_start(Mode::PdDob);
        let start = *bench.servo.setpoint();
        let target = JointVector::<2>::new(0.1, -0.2);
        let mut reference =
            Reference::Jog(JogReference::new(unbounded(JogSpace::Joint, target), &bench.config.kinematics, &start));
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
        assert_eq!(j.held_at_limit(), [false; 2]);
        j.set_target(JointVector::zeros());
        let samples = bench.run(&mut reference, 1_000);
        assert!(samples.len().abs_diff(500) <= 1, "down in 0.05 s: {}", samples.len());
        assert!(reference.is_done(0.0, &samples[0].modified));
    }

    /// Where a jog at `speed` of joint 1 towards its upper limit 2 rad ahead ends: the
    /// setpoint's and the bench arm's furthest positions past the limit (rad), each period
    /// checked against the limit's braking rate.
    fn jog_joint_1_into_its_limit(speed: f64) -> (f64, f64) {
        let mut bench = Bench::at_start(Mode::PdDob);
        let start = *bench.servo.setpoint();
        let max = start.position + JointVector::<2>::new(2.0, PI);
        let mut jog = jog(JogSpace::Joint, JointVector::<2>::new(speed, 0.0), JointVector::repeat(-PI), max);
        jog.accel = JointVector::from(DECEL);
        let mut reference = JogReference::new(jog, &bench.config.kinematics, &start);
        let (mut setpoint_past, mut arm_past) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        let mut cruised = false;
        for _ in 0..20_000 {
            let mut arm = 0.0;
            let followed = bench.step(|sample| {
                arm = sample.measured.position[0];
                reference.follow(&sample.config.kinematics, sample.servo.setpoint(), sample.period_s)
            });
            let setpoint = followed.setpoint.unwrap();
            assert!(setpoint.acceleration[0].abs() <= DECEL[0] * (1.0 + 1e-9), "{setpoint:?}");
            cruised |= setpoint.velocity[0] == speed;
            setpoint_past = setpoint_past.max(setpoint.position[0] - max[0]);
            arm_past = arm_past.max(arm - max[0]);
        }
        let last = *bench.servo.setpoint();
        assert!(cruised, "reached {speed} rad/s before braking");
        assert_eq!(last.velocity[0], 0.0);
        assert!((last.position[0] - max[0]).abs() < 1e-9, "stopped {:e} rad from the limit", last.position[0] - max[0]);
        assert_eq!(reference.held_at_limit(), [true, false], "held there: the target still pushes out");
        assert!(!reference.is_at_rest());
        (setpoint_past, arm_past)
    }

    #[test]
    fn a_joint_jog_at_2_rad_s_stops_exactly_at_its_limit() {
        let (setpoint_past, arm_past) = jog_joint_1_into_its_limit(2.0);
        eprintln!("2 rad/s: setpoint {setpoint_past:e} rad, arm {:e}° past the limit", arm_past.to_degrees());
        assert!(setpoint_past <= 0.0 && arm_past < 0.1f64.to_radians(), "{setpoint_past:e}, {arm_past:e}");
    }

    #[test]
    fn a_joint_jog_at_the_8_rad_s_speed_limit_stops_exactly_at_its_limit() {
        let (setpoint_past, arm_past) = jog_joint_1_into_its_limit(8.0);
        eprintln!("8 rad/s: setpoint {setpoint_past:e} rad, arm {:e}° past the limit", arm_past.to_degrees());
        assert!(setpoint_past <= 0.0 && arm_past < 0.1f64.to_radians(), "{setpoint_past:e}, {arm_past:e}");
    }

    #[test]
    fn a_joint_jog_away_from_a_limit_it_stands_on_is_free() {
        let mut bench = Bench::at_start(Mode::PdDob);
        let start = *bench.servo.setpoint();
        let jog = jog(JogSpace::Joint, JointVector::<2>::new(-0.5, 0.0), JointVector::repeat(-PI), start.position);
        let mut reference = JogReference::new(jog, &bench.config.kinematics, &start);
        let followed =
            bench.step(|sample| reference.follow(&sample.config.kinematics, sample.servo.setpoint(), sample.period_s));
        assert!(followed.setpoint.unwrap().velocity[0] < 0.0 && reference.held_at_limit() == [false; 2]);
    }

    /// A Cartesian jog at `velocity` (m/s) from the start into the joint limits `min`, `max`:
    /// the furthest the setpoint and the bench arm went past them (rad), and the last setpoint.
    fn cartesian_jog_into(
        velocity: Cartesian,
        min: JointVector<2>,
        max: JointVector<2>,
    ) -> (JointVector<2>, JointVector<2>, JointSetpoint<2>, [bool; 2]) {
        let mut bench = Bench::at_start(Mode::PdDob);
        let start = *bench.servo.setpoint();
        let mut jog = jog(JogSpace::Cartesian, velocity, min, max);
        jog.accel = JointVector::repeat(20.0);
        let mut reference = JogReference::new(jog, &bench.config.kinematics, &start);
        let past = |q: &JointVector<2>| -> JointVector<2> { (q - max).sup(&(min - q)) };
        let (mut setpoint_past, mut arm_past): (JointVector<2>, JointVector<2>) =
            (JointVector::repeat(f64::NEG_INFINITY), past(&start.position));
        for _ in 0..20_000 {
            let mut arm = JointVector::zeros();
            let followed = bench.step(|sample| {
                arm = sample.measured.position;
                reference.follow(&sample.config.kinematics, sample.servo.setpoint(), sample.period_s)
            });
            let setpoint = followed.setpoint.expect("kept inside its limits, the tip stays reachable");
            assert_eq!(Elbow::of(&setpoint.position), Elbow::Up);
            setpoint_past = setpoint_past.sup(&past(&setpoint.position));
            arm_past = arm_past.sup(&past(&arm));
        }
        (setpoint_past, arm_past, *bench.servo.setpoint(), reference.held_at_limit())
    }

    #[test]
    fn a_cartesian_jog_stops_where_a_joint_reaches_its_limit() {
        // Along the tip's motion under joint 1 alone, into joint 1's limit 20° ahead.
        let bench = Bench::at_start(Mode::PdDob);
        let q0 = bench.servo.setpoint().position;
        let along = bench.config.kinematics.jacobian(&q0) * JointVector::<2>::new(1.0, 0.0);
        let max = JointVector::<2>::new(q0[0] + 20f64.to_radians(), PI - 0.1);
        let (setpoint_past, arm_past, last, held) =
            cartesian_jog_into(along / along.norm(), JointVector::<2>::new(-PI, 0.1), max);
        eprintln!(
            "Cartesian into joint 1's limit: setpoint {:e} rad, arm {:e}° past, stopped {:e} rad before it",
            setpoint_past[0],
            arm_past[0].to_degrees(),
            max[0] - last.position[0]
        );
        assert!(setpoint_past.iter().all(|p| *p <= 0.0), "{setpoint_past}");
        assert!(arm_past.iter().all(|p| *p < 0.1f64.to_radians()), "{arm_past}");
        assert!(max[0] - last.position[0] < 1e-6 && last.velocity.norm() < 1e-3, "{last:?}");
        assert!(held[0], "{held:?}");
    }

    #[test]
    fn a_cartesian_jog_outwards_stops_at_the_elbows_limit_before_the_edge_of_reach() {
        // Straight out the elbow opens towards 0° (the edge of reach, singular): its limit
        // at 5° keeps the tip short of it.
        let margin = 5f64.to_radians();
        let outwards = START * (0.5 / START.norm());
        let (setpoint_past, arm_past, last, held) =
            cartesian_jog_into(outwards, JointVector::<2>::new(-PI, margin), JointVector::<2>::new(PI, PI - margin));
        eprintln!(
            "Cartesian into the elbow's limit: setpoint {:e} rad, arm {:e}° past, stopped {:e} rad before it",
            setpoint_past[1],
            arm_past[1].to_degrees(),
            last.position[1] - margin
        );
        assert!(setpoint_past.iter().all(|p| *p <= 0.0), "{setpoint_past}");
        assert!(arm_past.iter().all(|p| *p < 0.1f64.to_radians()), "{arm_past}");
        assert!(last.position[1] - margin < 1e-6 && last.velocity.norm() < 1e-3, "{last:?}");
        assert!(held[1], "{held:?}");
    }
}
