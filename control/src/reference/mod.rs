//! The reference generator: what the joint servo is to track at each sample. Each kind of
//! motion is a variant that carries its own state (a jog its velocity, a path its timing and
//! progress), so a state exists only where it means something. A reference gives the nominal
//! tip reference `p_r`, the one the setpoint came from (modified or time-scaled), and the joint
//! setpoint; it sees the arm through the servo's [`crate::servo::Measurement`].

mod jog;
mod nominal;
mod path;
mod replan;
mod sample;
mod scaled;
mod stop;

pub use jog::JogReference;
pub use path::{PathReference, PathStop};
pub use sample::{Clock, Followed, Sample};
pub use stop::JointStop;

use crate::identify::Identification;
use crate::motion::{Brake, JointMove, MotionKind};
use crate::online_model::CorrectionEstimate;
use crate::pd::JointSetpoint;
use crate::servo::OpenLoopJoint;
use crate::task::TaskSample;

/// What the controller is following, with the state of following it.
// A path carries its speed table inline (a few kB): boxing it would make the real-time loop
// free memory when a motion ends.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Reference {
    /// Standing still at the last setpoint.
    Hold,
    /// A joint-space point-to-point move.
    Joint(JointMove),
    /// Braking in joint space.
    JointBrake(Brake),
    /// A jog.
    Jog(JogReference),
    /// Identifying one joint's inertia: it is excited, the other holds.
    Identify(Identification),
    /// A path, timed as its mode planned.
    Path(PathReference),
    /// A controlled stop along a path.
    PathStop(PathStop),
    /// A category-1 stop in joint space, from where the arm is.
    JointStop(JointStop),
}

impl Reference {
    /// What the controller is doing, for status and telemetry.
    pub fn kind(&self) -> MotionKind {
        match self {
            Reference::Hold => MotionKind::Hold,
            Reference::Joint(_) => MotionKind::Joint,
            Reference::JointBrake(_) | Reference::PathStop(_) | Reference::JointStop(_) => MotionKind::Stopping,
            Reference::Jog(_) => MotionKind::Jog,
            Reference::Identify(_) => MotionKind::Identify,
            Reference::Path(_) => MotionKind::Path,
        }
    }

    /// The reference at `sample`.
    pub fn follow(&mut self, sample: &Sample<'_>) -> Followed {
        let kinematics = &sample.config.kinematics;
        let t = sample.time_s;
        match self {
            Reference::Hold => Followed::joint(kinematics, JointSetpoint::hold(sample.servo.setpoint().position)),
            Reference::Joint(m) => Followed::joint(kinematics, m.sample(t)),
            Reference::JointBrake(brake) => {
                let (position, velocity, acceleration) = brake.sample(t);
                Followed::joint(kinematics, JointSetpoint { position, velocity, acceleration })
            }
            Reference::Identify(id) => {
                let (j, measured) = (id.joint, sample.measured);
                // The tested joint's setpoint follows it, so that holding it where it is at the
                // end is no step.
                let mut position = id.start;
                position[j] = measured.position[j];
                // The tested joint gets the excitation and the weak loop only: its DOB would
                // make it the nominal inertia.
                let k = identification_sample(t, sample.config.pd_rate_hz);
                let inertia = sample.servo.nominal_inertia()[j];
                let torque_nm = id.torque_nm(k, inertia, measured.position[j], measured.velocity_rad_s[j]);
                let open_loop = Some(OpenLoopJoint { joint: j, torque_nm });
                Followed { open_loop, ..Followed::joint(kinematics, JointSetpoint::hold(position)) }
            }
            Reference::Jog(jog) => jog.follow(kinematics, sample.servo.setpoint(), sample.period_s),
            Reference::Path(path) => path.follow(sample),
            Reference::PathStop(stop) => stop.follow(sample),
            Reference::JointStop(stop) => stop.follow(sample),
        }
    }

    /// Moves on by one PD period `period_s` whatever integrates its own state (a path's
    /// progress or modified trajectory).
    pub fn advance(&mut self, period_s: f64) {
        match self {
            Reference::Path(path) => path.advance(period_s),
            Reference::PathStop(stop) => stop.advance(period_s),
            Reference::Hold
            | Reference::Joint(_)
            | Reference::JointBrake(_)
            | Reference::Jog(_)
            | Reference::Identify(_)
            | Reference::JointStop(_) => {}
        }
    }

    /// Whether the motion has come to rest at `time_s` after it started, `modified` being the
    /// reference of its last sample.
    pub fn is_done(&self, time_s: f64, modified: &TaskSample<2>) -> bool {
        match self {
            Reference::Hold => false,
            Reference::Joint(m) => time_s >= m.duration_s(),
            Reference::JointBrake(b) => time_s >= b.duration_s(),
            Reference::Jog(jog) => jog.is_at_rest(),
            // Ended at the start of a step, where the joint's position is known.
            Reference::Identify(_) => false,
            Reference::Path(path) => path.is_done(time_s, modified),
            Reference::PathStop(stop) => stop.is_done(),
            Reference::JointStop(stop) => stop.is_done(),
        }
    }

    /// Whether this is a path or its stop.
    pub fn is_on_path(&self) -> bool {
        matches!(self, Reference::Path(_) | Reference::PathStop(_))
    }

    /// What the current path has identified of the arm beyond SERD so far.
    pub fn identified(&self) -> Option<CorrectionEstimate> {
        match self {
            Reference::Path(path) => path.identified(),
            Reference::PathStop(stop) => stop.identified(),
            _ => None,
        }
    }
}

/// The sample of an identification at `time_s` after its start, at `rate_hz` (it counts its
/// excitation in them); a saturating cast: infinity (a stop) is past any end.
pub fn identification_sample(time_s: f64, rate_hz: f64) -> u64 {
    (time_s * rate_hz).round() as u64
}

#[cfg(test)]
pub(crate) mod bench;

#[cfg(test)]
mod tests {
    use super::bench::Bench;
    use super::*;
    use crate::config::Mode;
    use crate::identify::IdentifySpec;
    use crate::JointVector;

    #[test]
    fn hold_stays_at_the_setpoint_and_shows_it_at_the_tip() {
        let mut bench = Bench::at_start(Mode::PdDob);
        let held = bench.servo.setpoint().position;
        let samples = bench.run(&mut Reference::Hold, 50);
        assert_eq!(samples.len(), 50, "a hold never ends by itself");
        for followed in samples {
            assert_eq!(followed.setpoint, Some(JointSetpoint::hold(held)));
            assert!((followed.reference.position - bench::START).norm() < 1e-12);
            assert_eq!(
                (followed.reference, followed.modification, followed.open_loop),
                (followed.modified, None, None)
            );
        }
    }

    #[test]
    fn a_joint_move_and_its_brake_end_on_their_own_clock() {
        let mut bench = Bench::at_start(Mode::Pd);
        let start = bench.servo.setpoint().position;
        let m = JointMove::new(
            start,
            start + JointVector::<2>::new(0.2, -0.1),
            &JointVector::repeat(1.0),
            &JointVector::repeat(10.0),
        )
        .unwrap();
        let mut reference = Reference::Joint(m);
        let samples = bench.run(&mut reference, 100_000);
        // Done at the first sample whose clock reaches the duration.
        let expected = (m.duration_s() / bench.period_s()).ceil() as usize;
        assert!(samples.len().abs_diff(expected) <= 1, "{} samples for {} s", samples.len(), m.duration_s());
        let (followed, expected) = (samples[10].setpoint.unwrap(), m.sample(10.0 * bench.period_s()));
        assert!((followed.velocity - expected.velocity).norm() < 1e-12, "{followed:?} vs {expected:?}");
        let last = samples.last().unwrap().setpoint.unwrap();
        assert!((last.position - m.end()).norm() < 1e-9 && last.velocity.norm() < 1e-6, "{last:?}");

        let brake = Brake::new(start, JointVector::<2>::new(0.5, -0.2), &JointVector::repeat(5.0));
        bench.time_s = 0.0;
        let samples = bench.run(&mut Reference::JointBrake(brake), 100_000);
        assert!(samples.len().abs_diff(1_000) <= 1, "0.5 rad/s at 5 rad/s² is 0.1 s: {}", samples.len());
        assert_eq!(Reference::JointBrake(brake).kind(), MotionKind::Stopping);
    }

    #[test]
    fn an_identification_excites_its_joint_open_loop_and_holds_the_other() {
        let mut bench = Bench::new(Mode::PdDob, JointVector::<2>::new(0.3, 1.2));
        let start = bench.servo.setpoint().position;
        let id = Identification::new(&IdentifySpec {
            joint: 1,
            start,
            band_hz: [5.0, 40.0],
            peak_torque_nm: 3.0,
            duration_s: 1.0,
            sample_rate_hz: bench.config.pd_rate_hz,
            inertia_guess_kgm2: 0.1,
            torque_limit_nm: 15.0,
            allowed_rad: [start[1] - 1.0, start[1] + 1.0],
        })
        .unwrap();
        let mut reference = Reference::Identify(id);
        let moved = JointVector::<2>::new(0.31, 1.25);
        for k in 0..20u64 {
            let measured = bench.servo.sense(&moved);
            let followed = reference.follow(&Sample::new(
                &bench.config,
                Clock::of(&bench.config),
                &bench.servo,
                &measured,
                k as f64 * 1e-4,
                k,
            ));
            // The tested joint's setpoint is where it is; the other holds the start.
            assert_eq!(followed.setpoint.unwrap().position, JointVector::<2>::new(start[0], moved[1]));
            let expected = id.torque_nm(k, 0.1, moved[1], measured.velocity_rad_s[1]);
            assert_eq!(followed.open_loop, Some(OpenLoopJoint { joint: 1, torque_nm: expected }));
            bench.servo.actuate(&measured, followed.setpoint, followed.open_loop);
        }
        assert!(!reference.is_done(f64::INFINITY, &TaskSample::at_rest(bench::START)), "ended by the controller");
        assert_eq!(identification_sample(0.25, 1e4), 2_500);
        assert_eq!(identification_sample(f64::INFINITY, 1e4), u64::MAX, "a stop is past any end");
    }

    #[test]
    fn only_a_path_and_its_stop_are_on_the_path() {
        let m = JointMove::new(
            JointVector::zeros(),
            JointVector::repeat(1.0),
            &JointVector::repeat(1.0),
            &JointVector::repeat(1.0),
        )
        .unwrap();
        for (reference, kind) in [
            (Reference::Hold, MotionKind::Hold),
            (Reference::Joint(m), MotionKind::Joint),
            (
                Reference::JointBrake(Brake::new(
                    JointVector::zeros(),
                    JointVector::zeros(),
                    &JointVector::repeat(1.0),
                )),
                MotionKind::Stopping,
            ),
        ] {
            assert_eq!((reference.kind(), reference.is_on_path(), reference.identified()), (kind, false, None));
        }
    }
}
