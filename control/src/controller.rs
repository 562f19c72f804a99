//! The 2-link arm's controller: DOB + PD on SERD in the paper's three modes, the project's
//! look-ahead time scaling, and time-optimal feed-forward for comparison. One
//! [`Controller::step`] is one PD/DOB sample: the joint servo (`servo`, the same in every
//! mode) senses the arm, the reference of the motion being followed (`reference`) gives the
//! setpoint, and the servo acts on it; the modifier (or the time scaling) chooses every
//! `pd_rate / modifier_rate` samples.

use crate::config::{ConfigError, ControllerConfig};
use crate::motion::{Brake, Jog, Motion, MotionKind};
use crate::online_model::CorrectionEstimate;
use crate::path_motion::{Braking, BrakingReplan};
use crate::pd::JointSetpoint;
use crate::reference::{identification_sample, Clock, JogReference, JointStop, PathReference, Reference, Sample};
use crate::servo::JointServo;
use crate::task::{Modification, TaskSample};
use crate::time_scaling::{SerdCorrection, SpeedTable};
use crate::JointVector;

/// What one step computed: the command and everything worth recording about it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// Torque command for the amplifiers, inside `±τ_lim` (N m).
    pub torque_nm: JointVector<2>,
    /// PD output after its bound `τ_max = τ_lim − δ̂` (N m); in `topp`, the feedback part.
    pub pd_torque_nm: JointVector<2>,
    /// Disturbance estimate `δ̂` (N m; zero without a DOB).
    pub disturbance_nm: JointVector<2>,
    /// The state estimator's joint positions (rad).
    pub position_rad: JointVector<2>,
    /// The state estimator's joint velocities (rad/s).
    pub velocity_rad_s: JointVector<2>,
    /// Joints holding still inside their window, their DOB estimate held.
    pub holding: [bool; 2],
    /// The joint setpoint the PD tracked.
    pub setpoint: JointSetpoint<2>,
    /// The nominal reference `p_r(t)`.
    pub reference: TaskSample<2>,
    /// The reference the setpoint came from: `p_m` in `proposed`, the time-scaled path in
    /// `lookahead` and `topp`, `p_r` otherwise.
    pub modified: TaskSample<2>,
    /// What the modifier or the time scaling did this period (`Nominal` otherwise).
    pub modification: Modification,
    /// Joints whose command sits at `±τ_lim`.
    pub at_limit: [bool; 2],
    /// The reference left the reachable, non-singular region; the setpoint was held.
    pub reference_unreachable: bool,
    /// What the controller is doing after this step.
    pub motion: MotionKind,
    /// What the controller has identified of the arm beyond SERD on the current `lookahead`
    /// path so far, with its standard errors (from the 30th modifier period of the path on).
    pub serd_correction: Option<CorrectionEstimate>,
    /// An identification ended this step because its joint left where it may be.
    pub guard_stop: bool,
}

/// What became of a re-planned braking limit handed to [`Controller::install_braking`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BrakingInstall {
    /// Not for the motion being followed (it ended, or another started): ignored.
    Stale,
    /// The path brakes on it from now on.
    Installed,
    /// The path cannot be braked on with the model it was planned for: it stops along itself.
    Unbrakeable,
}

/// The controller's state. Construct with [`Controller::new`], call [`Controller::step`] once
/// per PD period with the measured joint positions.
#[derive(Debug, Clone)]
pub struct Controller {
    config: ControllerConfig,
    clock: Clock,
    /// PD samples since the start.
    samples: u64,
    servo: JointServo,
    reference: Reference,
    /// Time since the reference started (s).
    motion_time_s: f64,
    /// What the last modifier period on a path chose, reported until the next one chooses
    /// (into a new path that starts between two).
    modification: Modification,
    /// Numbers the motions, so that a braking limit planned outside the loop reaches the
    /// motion it was planned for.
    motion_serial: u32,
    /// The correction the last braking limit was planned with: a payload stays on between
    /// paths, so the next path asks for a plan with it at once.
    identified_before: SerdCorrection,
    /// What the last step sensed: a controlled stop brakes from there.
    last_sensed: Sensed,
}

/// The measured state of a step, as a stop needs it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Sensed {
    position: JointVector<2>,
    velocity_rad_s: JointVector<2>,
    disturbance_nm: JointVector<2>,
}

impl Controller {
    /// A controller holding the arm at `q_hold` (rad).
    pub fn new(config: ControllerConfig, q_hold: JointVector<2>) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Controller {
            servo: JointServo::new(&config, q_hold)?,
            clock: Clock::of(&config),
            config,
            samples: 0,
            reference: Reference::Hold,
            motion_time_s: 0.0,
            modification: Modification::Nominal,
            motion_serial: 0,
            identified_before: SerdCorrection::default(),
            last_sensed: Sensed { position: q_hold, ..Sensed::default() },
        })
    }

    /// Forgets all state and holds at `q_hold` (rad): for enabling the drives, when the arm
    /// may have been moved by hand.
    pub fn reset(&mut self, q_hold: JointVector<2>) {
        *self = Controller::new(self.config, q_hold).expect("the configuration was accepted before");
    }

    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// What the controller is doing.
    pub fn motion_kind(&self) -> MotionKind {
        self.reference.kind()
    }

    /// The jog being followed, if the controller is jogging.
    pub fn jog(&self) -> Option<&Jog> {
        match &self.reference {
            Reference::Jog(jog) => Some(jog.jog()),
            _ => None,
        }
    }

    /// The speed limit a `lookahead` path brakes on now: as planned, or as re-planned with
    /// what was identified ([`Controller::install_braking`]).
    pub fn braking_limit(&self) -> Option<&SpeedTable> {
        match &self.reference {
            Reference::Path(path) => path.braking_limit(),
            _ => None,
        }
    }

    /// The joint setpoint of the last step.
    pub fn setpoint(&self) -> &JointSetpoint<2> {
        self.servo.setpoint()
    }

    /// Starts `motion` from its beginning on the next step. The caller has validated it
    /// (limits, workspace) and that it starts where the setpoint is. A path planned for
    /// another mode than this controller's is refused (`false`): the controller goes on with
    /// what it was doing.
    pub fn start(&mut self, motion: Motion) -> bool {
        let reference = match motion {
            Motion::Hold => Reference::Hold,
            Motion::Path(path) => match PathReference::start(&path, &self.config, self.identified_before) {
                Some(path) => Reference::Path(path),
                None => return false,
            },
            Motion::Joint(m) => Reference::Joint(m),
            Motion::Jog(jog) => Reference::Jog(JogReference::new(jog, &self.config.kinematics, self.servo.setpoint())),
            Motion::JointBrake(brake) => Reference::JointBrake(brake),
            Motion::Identify(id) => Reference::Identify(id),
        };
        self.motion_serial = self.motion_serial.wrapping_add(1);
        self.follow(reference);
        true
    }

    /// Follows `reference` from its start.
    fn follow(&mut self, reference: Reference) {
        self.reference = reference;
        self.motion_time_s = 0.0;
    }

    /// Sets a jog's target velocity (zero brings it to rest, then to Hold); no effect on
    /// other motions.
    pub fn set_jog_target(&mut self, target: JointVector<2>) {
        if let Reference::Jog(jog) = &mut self.reference {
            jog.set_target(target);
        }
    }

    /// The number of the current motion (each [`Controller::start`] counts one).
    pub fn motion_serial(&self) -> u32 {
        self.motion_serial
    }

    /// The re-plan of the current path's braking limit that the identified model calls for,
    /// once: plan it outside the real-time loop ([`BrakingReplan::plan`]) and hand the result
    /// to [`Controller::install_braking`].
    pub fn take_braking_replan(&mut self) -> Option<BrakingReplan> {
        let Reference::Path(path) = &mut self.reference else { return None };
        path.take_braking_replan(self.motion_serial)
    }

    /// Installs a re-planned braking limit, if it is for the path being followed (else it is
    /// stale and ignored). Where the path cannot be braked on with the identified model, the
    /// controller stops along the path, and says so.
    pub fn install_braking(&mut self, braking: &Braking) -> BrakingInstall {
        let Reference::Path(path) = &mut self.reference else { return BrakingInstall::Stale };
        if braking.motion_serial != self.motion_serial {
            return BrakingInstall::Stale;
        }
        match path.install_braking(braking) {
            None => BrakingInstall::Stale,
            Some(Ok(())) => {
                self.identified_before = braking.correction;
                BrakingInstall::Installed
            }
            Some(Err(_)) => {
                self.stop();
                BrakingInstall::Unbrakeable
            }
        }
    }

    /// A controlled stop at the motion's own deceleration: along the path for a path, in
    /// joint space for a joint move.
    pub fn stop(&mut self) {
        match &mut self.reference {
            Reference::Hold | Reference::JointBrake(_) | Reference::PathStop(_) | Reference::JointStop(_) => {}
            Reference::Jog(jog) => jog.set_target(JointVector::zeros()),
            // The nominal reference runs on in time while the path brakes.
            Reference::Path(path) => self.reference = Reference::PathStop(path.stop(self.motion_time_s)),
            Reference::Joint(m) => {
                let setpoint = self.servo.setpoint();
                let brake = Brake::new(setpoint.position, setpoint.velocity, &m.decel());
                self.follow(Reference::JointBrake(brake));
            }
            // Past its end: the next step holds the joint where it is.
            Reference::Identify(_) => self.motion_time_s = f64::INFINITY,
        }
    }

    /// A category-1 stop: the largest deceleration each joint has within its torque limit
    /// ([`Controller::admissible_decel`]). A path (if `along_path`) brakes along itself at its
    /// braking limit; anything else (or a path the arm is off) brakes each joint from where the
    /// arm is, as the encoders saw it in the last step, not from where the setpoint had got to,
    /// at its measured velocity (no faster than the setpoint's), and comes to rest where the
    /// torque allows (`reference::JointStop`).
    pub fn controlled_stop(&mut self, along_path: bool) {
        if along_path && matches!(self.reference, Reference::Path(_) | Reference::PathStop(_)) {
            self.stop();
            return;
        }
        let Sensed { position, velocity_rad_s, .. } = self.last_sensed;
        // Between rest and the setpoint's velocity: an encoder glitch (a jump that made the
        // following error) reads as a huge velocity that braking from would chase. An arm
        // faster than its setpoint brakes at the torque limit either way.
        let commanded = self.servo.setpoint().velocity;
        let velocity = velocity_rad_s.zip_map(&commanded, |v, c| v.clamp(c.min(0.0), c.max(0.0)));
        let decel = self.admissible_decel();
        self.servo.rebase(position, velocity);
        self.motion_serial = self.motion_serial.wrapping_add(1);
        self.follow(Reference::JointStop(JointStop::new(velocity, decel)));
    }

    /// The deceleration (rad/s²) each joint can brake at from the last step's velocity with
    /// the DOB's last estimate ([`ControllerConfig::admissible_decel`]).
    pub fn admissible_decel(&self) -> JointVector<2> {
        self.config.admissible_decel(&self.last_sensed.velocity_rad_s, &self.last_sensed.disturbance_nm)
    }

    /// Ends an identification that has run its course, was stopped, or whose joint left where
    /// it may be (returned): both joints then hold where the setpoint is, the tested one where
    /// it was (back to its start at the stiff gains would kick it).
    fn end_identification_if_due(&mut self, q: &JointVector<2>) -> bool {
        let Reference::Identify(id) = &self.reference else { return false };
        let outside = !id.within_allowed(q[id.joint]);
        if outside || identification_sample(self.motion_time_s, self.config.pd_rate_hz) >= id.samples() {
            self.follow(Reference::Hold);
        }
        outside
    }

    /// One PD/DOB sample with the measured joint positions `q` (rad).
    pub fn step(&mut self, q: &JointVector<2>) -> StepOutput {
        let measured = self.servo.sense(q);
        self.last_sensed =
            Sensed { position: *q, velocity_rad_s: measured.velocity_rad_s, disturbance_nm: measured.disturbance_nm };
        let guard_stop = self.end_identification_if_due(q);
        let sample = Sample::new(&self.config, self.clock, &self.servo, &measured, self.motion_time_s, self.samples);
        let period_s = sample.period_s;
        let followed = self.reference.follow(&sample);
        if let Some(modification) = followed.modification {
            self.modification = modification;
        }
        if let (Reference::JointStop(_), Some(s)) = (&self.reference, &followed.setpoint) {
            // The stop's setpoint may jump to the arm: the servo tracks its velocity as given,
            // not the jump's difference.
            self.servo.rebase(s.position - s.velocity * period_s, s.velocity);
        }
        let actuation = self.servo.actuate(&measured, followed.setpoint, followed.open_loop);

        let on_path = self.reference.is_on_path();
        let serd_correction = self.reference.identified();
        self.reference.advance(period_s);
        self.motion_time_s += period_s;
        self.samples += 1;
        if self.reference.is_done(self.motion_time_s, &followed.modified) {
            self.follow(Reference::Hold);
        }

        StepOutput {
            torque_nm: actuation.torque_nm,
            pd_torque_nm: actuation.pd_torque_nm,
            disturbance_nm: actuation.disturbance_nm,
            position_rad: measured.position,
            velocity_rad_s: measured.velocity_rad_s,
            holding: measured.holding,
            setpoint: *self.servo.setpoint(),
            reference: followed.reference,
            modified: followed.modified,
            modification: if on_path { self.modification } else { Modification::Nominal },
            at_limit: actuation.at_limit,
            reference_unreachable: followed.setpoint.is_none(),
            motion: self.motion_kind(),
            serd_correction,
            guard_stop,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::reference_config;
    use crate::config::Mode;
    use crate::kinematics::Elbow;
    use crate::motion::{JogSpace, JointMove};
    use crate::path::Path;
    use crate::path_motion::PathMotion;
    use crate::Cartesian;

    fn controller(mode: Mode) -> Controller {
        let config = reference_config(mode);
        Controller::new(config, config.kinematics.inverse(&Cartesian::new(0.4, 0.4), Elbow::Up).unwrap()).unwrap()
    }

    fn paper_line(config: &ControllerConfig) -> Motion {
        let line = Path::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8).unwrap();
        Motion::Path(PathMotion::plan(config, line, Elbow::Up, 2.0, 82.0).unwrap())
    }

    /// One step with the arm on the setpoint.
    fn step(controller: &mut Controller) -> StepOutput {
        let q = controller.setpoint().position;
        controller.step(&q)
    }

    /// Steps until the controller holds; the kinds it went through.
    fn until_hold(controller: &mut Controller) -> Vec<MotionKind> {
        let mut kinds: Vec<MotionKind> = Vec::new();
        for _ in 0..100_000 {
            let kind = step(controller).motion;
            if kinds.last() != Some(&kind) {
                kinds.push(kind);
            }
            if kind == MotionKind::Hold {
                break;
            }
        }
        kinds
    }

    #[test]
    fn a_path_planned_for_another_mode_is_refused() {
        let mut c = controller(Mode::PdDob);
        let for_lookahead = paper_line(&reference_config(Mode::Lookahead));
        assert!(!c.start(for_lookahead));
        assert_eq!((c.motion_kind(), c.motion_serial()), (MotionKind::Hold, 0));
        assert!(c.start(paper_line(&reference_config(Mode::Proposed))), "nominal timing serves every paper mode");
        assert_eq!((c.motion_kind(), c.motion_serial()), (MotionKind::Path, 1));
        assert_eq!(c.braking_limit(), None);
    }

    #[test]
    fn every_motion_stops_under_control_and_then_holds() {
        let mut c = controller(Mode::Lookahead);
        let q = c.setpoint().position;
        c.start(paper_line(c.config()));
        for _ in 0..1_000 {
            step(&mut c);
        }
        assert!(c.braking_limit().is_some());
        c.stop();
        assert_eq!((c.motion_kind(), c.braking_limit()), (MotionKind::Stopping, None));
        assert_eq!(until_hold(&mut c), [MotionKind::Stopping, MotionKind::Hold]);

        let m = JointMove::new(
            q,
            q + JointVector::<2>::new(0.2, 0.1),
            &JointVector::repeat(1.0),
            &JointVector::repeat(5.0),
        );
        c.start(Motion::Joint(m.unwrap()));
        for _ in 0..2_000 {
            step(&mut c);
        }
        c.stop();
        assert_eq!(until_hold(&mut c), [MotionKind::Stopping, MotionKind::Hold]);

        let jog = Jog {
            space: JogSpace::Joint,
            target: JointVector::<2>::new(0.1, 0.0),
            accel: JointVector::repeat(1.0),
            limits: crate::motion::JogLimits {
                min_rad: JointVector::repeat(-3.0),
                max_rad: JointVector::repeat(3.0),
                decel_rad_s2: JointVector::repeat(5.0),
            },
        };
        c.start(Motion::Jog(jog));
        c.set_jog_target(JointVector::<2>::new(0.0, -0.1));
        assert_eq!(c.jog().map(|j| j.target), Some(JointVector::<2>::new(0.0, -0.1)));
        for _ in 0..2_000 {
            step(&mut c);
        }
        c.stop();
        assert_eq!(c.jog().map(|j| j.target), Some(JointVector::zeros()), "a jog stops by ramping to rest");
        assert_eq!(until_hold(&mut c), [MotionKind::Jog, MotionKind::Hold]);
        assert_eq!(c.jog(), None);
    }

    #[test]
    fn what_a_path_chose_is_reported_on_it_only() {
        let mut c = controller(Mode::Proposed);
        c.start(paper_line(c.config()));
        assert!(step(&mut c).modification.is_saturated(), "the line starts saturated");
        c.start(Motion::Hold);
        assert_eq!(step(&mut c).modification, Modification::Nominal);
    }
}
