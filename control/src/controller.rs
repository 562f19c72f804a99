//! The 2-link arm's controller: DOB + PD on SERD in the paper's three modes, the project's
//! look-ahead time scaling, and time-optimal feed-forward for comparison. One
//! [`Controller::step`] is one PD/DOB sample; the modifier (or the time scaling) runs every
//! `pd_rate / modifier_rate` samples.

use crate::bounds::TorqueBounds;
use crate::config::{ConfigError, ControllerConfig, Mode};
use crate::dob::DisturbanceObserver;
use crate::kinematics::Elbow;
use crate::lowpass;
use crate::modifier::AccelerationModifier;
use crate::motion::{Brake, JogSpace, Motion, MotionKind};
use crate::online_model::{CorrectionEstimate, CorrectionEstimator};
use crate::path_motion::{task_sample, Braking, BrakingReplan, PathMotion, Timing};
use crate::pd::{pd_torque, JointSetpoint};
use crate::progress::Progress;
use crate::task::{Inadmissible, Modification, TaskSample};
use crate::time_scaling::{accel_interval, JointPathPoint, Serd, SerdCorrection};
use crate::{Cartesian, JointMatrix, JointVector};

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

/// What the DOB had to go on this sample, and what it made of it.
struct DobView {
    /// The encoder-difference velocity it was given (rad/s).
    raw_velocity: JointVector<2>,
    /// Its estimate `δ̂` (N m).
    disturbance: JointVector<2>,
}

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

/// What one step computed: the command and everything worth recording about it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// Torque command for the amplifiers, inside `±τ_lim` (N m).
    pub torque_nm: JointVector<2>,
    /// PD output after its bound `τ_max = τ_lim − δ̂` (N m); in `topp`, the feedback part.
    pub pd_torque_nm: JointVector<2>,
    /// Disturbance estimate `δ̂` (N m; zero without a DOB).
    pub disturbance_nm: JointVector<2>,
    /// Filtered joint velocity estimate from the encoder positions (rad/s).
    pub velocity_rad_s: JointVector<2>,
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

/// The controller's state. Construct with [`Controller::new`], call [`Controller::step`] once
/// per PD period with the measured joint positions.
#[derive(Debug, Clone)]
pub struct Controller {
    config: ControllerConfig,
    period_s: f64,
    modifier_every: u64,
    samples: u64,
    dob: DisturbanceObserver<2>,
    modifier: AccelerationModifier<2>,
    modification: Modification,
    motion: Motion,
    /// Time since the motion started (s).
    motion_time_s: f64,
    /// Progress along a path (time-scaled modes, and every mode while stopping on one).
    progress: Progress,
    /// A path motion is braking to rest along its path.
    stopping: bool,
    setpoint: JointSetpoint<2>,
    /// A jog's current velocity (rad/s or m/s), its tip setpoint and elbow in Cartesian space.
    jog_velocity: JointVector<2>,
    jog_tip: Cartesian,
    jog_elbow: Elbow,
    previous_position: Option<JointVector<2>>,
    velocity_pole: JointVector<2>,
    filtered_velocity: JointVector<2>,
    /// The setpoint's position difference through the velocity filter (rad/s).
    filtered_setpoint_velocity: JointVector<2>,
    /// The last command, for a one-period actuation delay.
    previous_command: JointVector<2>,
    /// Numbers the motions, so that a braking limit planned outside the loop reaches the
    /// motion it was planned for.
    motion_serial: u32,
    /// What SERD misses, identified on the current path from what the DOB compensates.
    correction: CorrectionEstimator,
    correction_estimate: Option<CorrectionEstimate>,
    /// The correction the current path's braking limit is planned with.
    braking_correction: SerdCorrection,
    /// The correction the last braking limit was planned with: a payload stays on between
    /// paths, so the next path asks for a plan with it at once.
    identified_before: SerdCorrection,
    replan: Replan,
}

impl Controller {
    /// A controller holding the arm at `q_hold` (rad).
    pub fn new(config: ControllerConfig, q_hold: JointVector<2>) -> Result<Self, ConfigError> {
        config.validate()?;
        let period_s = config.pd_period_s();
        let start = config.kinematics.forward(&q_hold);
        Ok(Controller {
            dob: DisturbanceObserver::new(&config.dob, period_s)?,
            modifier: AccelerationModifier::new(config.recovery, start),
            modification: Modification::Nominal,
            config,
            period_s,
            modifier_every: config.pd_periods_per_modifier_period(),
            samples: 0,
            motion: Motion::Hold,
            motion_time_s: 0.0,
            progress: Progress::default(),
            stopping: false,
            setpoint: JointSetpoint::hold(q_hold),
            jog_velocity: JointVector::zeros(),
            jog_tip: start,
            jog_elbow: Elbow::of(&q_hold),
            previous_position: None,
            velocity_pole: lowpass::pole(&config.velocity_filter_rad_s, period_s),
            filtered_velocity: JointVector::zeros(),
            filtered_setpoint_velocity: JointVector::zeros(),
            previous_command: JointVector::zeros(),
            motion_serial: 0,
            correction: CorrectionEstimator::new(period_s),
            correction_estimate: None,
            braking_correction: SerdCorrection::default(),
            identified_before: SerdCorrection::default(),
            replan: Replan::Idle,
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

    /// What the controller is following.
    pub fn motion(&self) -> &Motion {
        &self.motion
    }

    /// What the controller is doing.
    pub fn motion_kind(&self) -> MotionKind {
        match self.motion {
            Motion::Hold => MotionKind::Hold,
            Motion::Path(_) if self.stopping => MotionKind::Stopping,
            Motion::Path(_) => MotionKind::Path,
            Motion::Joint(_) => MotionKind::Joint,
            Motion::Jog(_) => MotionKind::Jog,
            Motion::JointBrake(_) => MotionKind::Stopping,
            Motion::Identify(_) => MotionKind::Identify,
        }
    }

    /// The joint setpoint of the last step.
    pub fn setpoint(&self) -> &JointSetpoint<2> {
        &self.setpoint
    }

    /// Starts `motion` from its beginning on the next step. The caller has validated it
    /// (limits, workspace), that it starts where the setpoint is, and planned a path motion
    /// for this controller's mode.
    pub fn start(&mut self, motion: Motion) {
        if let Motion::Path(path) = &motion {
            self.modifier.restart(path.nominal(0.0));
            self.progress = Progress::default();
            self.stopping = false;
            self.correction = CorrectionEstimator::new(self.period_s);
            self.correction_estimate = None;
            self.braking_correction = SerdCorrection::default();
            let carried =
                matches!(path.timing, Timing::Lookahead(_)) && self.identified_before != SerdCorrection::default();
            self.replan = if carried { Replan::Wanted(self.identified_before) } else { Replan::Idle };
        }
        self.motion_serial = self.motion_serial.wrapping_add(1);
        if let Motion::Jog(jog) = &motion {
            self.jog_velocity = JointVector::zeros();
            self.jog_tip = self.config.kinematics.forward(&self.setpoint.position);
            self.jog_elbow = Elbow::of(&self.setpoint.position);
            debug_assert!(jog.accel.iter().all(|a| *a > 0.0));
        }
        self.motion = motion;
        self.motion_time_s = 0.0;
    }

    /// Sets a jog's target velocity (zero brings it to rest, then to Hold); no effect on
    /// other motions.
    pub fn set_jog_target(&mut self, target: JointVector<2>) {
        if let Motion::Jog(jog) = &mut self.motion {
            jog.target = target;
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
        let (Replan::Wanted(correction), Motion::Path(motion)) = (self.replan, &self.motion) else { return None };
        self.replan = Replan::Pending;
        Some(BrakingReplan {
            motion_serial: self.motion_serial,
            path: motion.path,
            elbow: motion.elbow,
            speed_cap_m_s: motion.speed_cap_m_s,
            correction,
        })
    }

    /// Installs a re-planned braking limit, if it is for the path being followed (else it is
    /// stale and ignored: `false`). Where the path cannot be braked on with the identified
    /// model, the controller stops along the path.
    pub fn install_braking(&mut self, braking: &Braking) -> bool {
        let current = braking.motion_serial == self.motion_serial && !self.stopping;
        let Motion::Path(PathMotion { timing: Timing::Lookahead(limit), .. }) = &mut self.motion else { return false };
        if !current {
            return false;
        }
        self.replan = Replan::Idle;
        match braking.limit {
            Ok(table) => {
                *limit = table;
                self.braking_correction = braking.correction;
                self.identified_before = braking.correction;
            }
            Err(_) => self.stop(),
        }
        true
    }

    /// A controlled stop at the motion's own deceleration: along the path for a path, in
    /// joint space for a joint move.
    pub fn stop(&mut self) {
        match &self.motion {
            Motion::Hold | Motion::JointBrake(_) => {}
            Motion::Jog(_) => self.set_jog_target(JointVector::zeros()),
            Motion::Path(path) => {
                if !self.stopping && matches!(path.timing, Timing::Nominal) {
                    // Time-indexed modes: start braking from where the reference is.
                    let now = if self.config.mode == Mode::Proposed {
                        *self.modifier.modified()
                    } else {
                        path.nominal(self.motion_time_s)
                    };
                    let s = path.path.nearest(&now.position);
                    let sdot = now.velocity.dot(&path.path.at(s).tangent).max(0.0);
                    self.progress = Progress { s, sdot, sddot: 0.0 };
                }
                self.stopping = true;
            }
            Motion::Joint(m) => {
                self.motion =
                    Motion::JointBrake(Brake::new(self.setpoint.position, self.setpoint.velocity, &m.decel()));
                self.motion_time_s = 0.0;
            }
            // Past its end: the next step holds the joint where it is.
            Motion::Identify(_) => self.motion_time_s = f64::INFINITY,
        }
    }

    /// The sample of the current motion (an identification counts its excitation in them).
    fn motion_sample(&self) -> u64 {
        // A saturating cast: infinity (a stop) is past any end.
        (self.motion_time_s * self.config.pd_rate_hz).round() as u64
    }

    /// Ends an identification that has run its course, was stopped, or whose joint left where
    /// it may be (returned): both joints then hold where the setpoint is, the tested one where
    /// it was (back to its start at the stiff gains would kick it).
    fn end_identification_if_due(&mut self, q: &JointVector<2>) -> bool {
        let Motion::Identify(id) = &self.motion else { return false };
        let outside = !id.within_allowed(q[id.joint]);
        if outside || self.motion_sample() >= id.samples() {
            self.motion = Motion::Hold;
            self.motion_time_s = 0.0;
        }
        outside
    }

    /// One PD/DOB sample with the measured joint positions `q` (rad).
    pub fn step(&mut self, q: &JointVector<2>) -> StepOutput {
        let raw_velocity = self.previous_position.map_or(JointVector::zeros(), |prev| (q - prev) / self.period_s);
        self.previous_position = Some(*q);
        self.filtered_velocity = lowpass::step(&self.filtered_velocity, &raw_velocity, &self.velocity_pole);
        let velocity = self.filtered_velocity;
        let guard_stop = self.end_identification_if_due(q);

        let mut disturbance =
            if self.config.mode.uses_dob() { self.dob.estimate(&raw_velocity) } else { JointVector::zeros() };
        let pd_bounds = TorqueBounds::after_disturbance(&self.config.torque_limit_nm, &disturbance);

        let modifier_period = self.samples % self.modifier_every == 0;
        let seen = DobView { raw_velocity, disturbance };
        let (reference, modified, setpoint) = self.follow(q, &velocity, &seen, &pd_bounds, modifier_period);
        let reference_unreachable = setpoint.is_none();
        let previous_setpoint = self.setpoint.position;
        self.setpoint = setpoint.unwrap_or_else(|| JointSetpoint::hold(self.setpoint.position));
        let setpoint_rate = (self.setpoint.position - previous_setpoint) / self.period_s;
        self.filtered_setpoint_velocity =
            lowpass::step(&self.filtered_setpoint_velocity, &setpoint_rate, &self.velocity_pole);
        // What the PD tracks: the setpoint, its velocity seen through the measurement's filter.
        let tracked = JointSetpoint { velocity: self.filtered_setpoint_velocity, ..self.setpoint };

        let nominal_inertia = *self.dob.nominal_inertia();
        let limit = TorqueBounds::symmetric(&self.config.torque_limit_nm);
        let (mut pd, mut torque) = match self.config.nominal_model.filter(|_| self.config.mode == Mode::Topp) {
            Some(model) => {
                // Computed torque of the nominal model along the setpoint, PD on the error.
                let s = &self.setpoint;
                let feedback = JointSetpoint { acceleration: JointVector::zeros(), ..tracked };
                let pd = pd_torque(&self.config.gains, &nominal_inertia, &feedback, q, &velocity);
                (pd, limit.clip(&(model.inverse_dynamics(&s.position, &s.velocity, &s.acceleration) + pd)))
            }
            None => {
                let pd = pd_bounds.clip(&pd_torque(&self.config.gains, &nominal_inertia, &tracked, q, &velocity));
                (pd, limit.clip(&(pd + disturbance)))
            }
        };

        if let Motion::Identify(id) = &self.motion {
            // The tested joint gets the excitation and the weak loop only: its DOB would make
            // it the nominal inertia (the observer still runs on the torque applied, so it takes
            // over without a jump when the identification ends).
            let j = id.joint;
            pd[j] = id.torque_nm(self.motion_sample(), nominal_inertia[j], q[j], velocity[j]);
            let limit_j = self.config.torque_limit_nm[j];
            torque[j] = pd[j].clamp(-limit_j, limit_j);
            disturbance[j] = 0.0;
        }

        let applied = if self.config.actuation_delay_cycles == 0 { torque } else { self.previous_command };
        self.previous_command = torque;
        if self.config.mode.uses_dob() {
            self.dob.advance(&raw_velocity, &applied);
        }
        let on_path = matches!(self.motion, Motion::Path(_));
        if on_path {
            if self.time_scaled() {
                self.progress.advance(self.period_s);
            } else if self.config.mode == Mode::Proposed {
                self.modifier.advance(self.period_s);
            }
        }
        self.motion_time_s += self.period_s;
        self.samples += 1;
        self.finish_motion_if_done(&modified);

        StepOutput {
            torque_nm: torque,
            pd_torque_nm: pd,
            disturbance_nm: disturbance,
            velocity_rad_s: velocity,
            setpoint: self.setpoint,
            reference,
            modified,
            modification: if on_path { self.modification } else { Modification::Nominal },
            at_limit: limit.at_bound(&torque, 1e-9),
            reference_unreachable,
            motion: self.motion_kind(),
            serd_correction: self.correction_estimate.filter(|_| on_path),
            guard_stop,
        }
    }

    /// Whether progress along the current path comes from [`Progress`] rather than the clock.
    fn time_scaled(&self) -> bool {
        match &self.motion {
            Motion::Path(path) => self.stopping || !matches!(path.timing, Timing::Nominal),
            _ => false,
        }
    }

    /// The reference of the current motion at this sample, and the joint setpoint it gives
    /// (`None` where it is unreachable or singular).
    fn follow(
        &mut self,
        q: &JointVector<2>,
        velocity: &JointVector<2>,
        seen: &DobView,
        pd_bounds: &TorqueBounds<2>,
        modifier_period: bool,
    ) -> (TaskSample<2>, TaskSample<2>, Option<JointSetpoint<2>>) {
        let t = self.motion_time_s;
        match &self.motion {
            Motion::Hold => {
                let hold = JointSetpoint::hold(self.setpoint.position);
                let sample = self.task_sample(&hold);
                (sample, sample, Some(hold))
            }
            Motion::Path(_) => self.follow_path(q, velocity, seen, pd_bounds, modifier_period),
            Motion::Joint(m) => self.joint_reference(m.sample(t)),
            Motion::JointBrake(brake) => {
                let (position, velocity, acceleration) = brake.sample(t);
                self.joint_reference(JointSetpoint { position, velocity, acceleration })
            }
            Motion::Identify(id) => {
                // The tested joint's setpoint follows it, so that holding it where it is at the
                // end is no step.
                let mut position = id.start;
                position[id.joint] = q[id.joint];
                self.joint_reference(JointSetpoint::hold(position))
            }
            Motion::Jog(jog) => {
                let jog = *jog;
                let previous = self.jog_velocity;
                let max_step = jog.accel * self.period_s;
                self.jog_velocity = JointVector::from_fn(|i, _| {
                    previous[i] + (jog.target[i] - previous[i]).clamp(-max_step[i], max_step[i])
                });
                let acceleration = (self.jog_velocity - previous) / self.period_s;
                let step = (previous + self.jog_velocity) * (0.5 * self.period_s);
                match jog.space {
                    JogSpace::Joint => self.joint_reference(JointSetpoint {
                        position: self.setpoint.position + step,
                        velocity: self.jog_velocity,
                        acceleration,
                    }),
                    JogSpace::Cartesian => {
                        let sample =
                            TaskSample { position: self.jog_tip + step, velocity: self.jog_velocity, acceleration };
                        let setpoint = self.joint_setpoint(&sample, self.jog_elbow);
                        if setpoint.is_some() {
                            self.jog_tip = sample.position;
                        } else {
                            self.jog_velocity = JointVector::zeros();
                        }
                        (sample, sample, setpoint)
                    }
                }
            }
        }
    }

    /// A path motion's step: the nominal reference, the modified or time-scaled one, and the
    /// setpoint.
    fn follow_path(
        &mut self,
        q: &JointVector<2>,
        velocity: &JointVector<2>,
        seen: &DobView,
        pd_bounds: &TorqueBounds<2>,
        modifier_period: bool,
    ) -> (TaskSample<2>, TaskSample<2>, Option<JointSetpoint<2>>) {
        if !self.stopping && matches!(&self.motion, Motion::Path(PathMotion { timing: Timing::Lookahead(_), .. })) {
            self.identify(q, seen, modifier_period);
        }
        let Motion::Path(motion) = &self.motion else { unreachable!("follow_path on a path motion") };
        let t = self.motion_time_s;
        let reference = motion.nominal(t);
        let modifier_period_s = self.period_s * self.modifier_every as f64;
        if !self.time_scaled() {
            let modified = if self.config.mode == Mode::Proposed {
                if modifier_period {
                    // The modifier holds its acceleration for the period: ask for the period's
                    // mean `p̈_r`, or a profile corner inside it would leave a velocity deficit
                    // that a velocity-only recovery turns into a permanent position error.
                    let next = motion.nominal(t + modifier_period_s);
                    let request = TaskSample {
                        acceleration: (next.velocity - reference.velocity) / modifier_period_s,
                        ..reference
                    };
                    self.modification = modify(&self.config, &mut self.modifier, &request, q, velocity, pd_bounds);
                }
                *self.modifier.modified()
            } else {
                reference
            };
            return (reference, modified, self.joint_setpoint(&modified, motion.elbow));
        }

        // Progress moves on in `step`, after this: the point now serves the period's choice of
        // s̈ and the setpoint alike.
        let point = motion.path.at(self.progress.s);
        let here = JointPathPoint::of(&self.config.kinematics, motion.elbow, &point);
        if modifier_period {
            // Without a DOB the PD has the whole range.
            let bounds = if self.config.mode.uses_dob() {
                // Leave the PD room to correct what the time scaling cannot foresee (δ̂ lags
                // the disturbance it estimates).
                let headroom = self.config.torque_limit_nm * self.config.lookahead.feedback_headroom;
                TorqueBounds { lower: pd_bounds.lower + headroom, upper: pd_bounds.upper - headroom }
            } else {
                TorqueBounds::symmetric(&self.config.torque_limit_nm)
            };
            let serd = Serd::nominal(*self.dob.nominal_inertia());
            let interval = here
                .map(|point| accel_interval(&serd, &point, self.progress.sdot, &bounds))
                .unwrap_or(Err(Inadmissible::SingularMap));
            let decel = motion.profile.accel();
            self.modification = match (self.stopping, &motion.timing) {
                (true, _) => {
                    self.progress.brake(decel, interval);
                    Modification::Braking
                }
                (false, Timing::Lookahead(limit)) => {
                    let wanted = if t >= motion.profile.duration_s() {
                        // The nominal is at rest at the end: get there as fast as the limits
                        // allow; the backward pass stops the tip on the end point.
                        f64::INFINITY
                    } else {
                        let next = motion.profile.sample(t + modifier_period_s);
                        let now = motion.profile.sample(t);
                        let w = self.config.lookahead.progress_bandwidth_rad_s;
                        let speed = now.speed + catch_up_speed(now.s - self.progress.s, decel, w);
                        (next.speed - now.speed) / modifier_period_s + 2.0 * w * (speed - self.progress.sdot)
                    };
                    self.progress.scale(wanted, interval, limit, decel, modifier_period_s)
                }
                (false, Timing::Optimal(profile)) => {
                    self.progress.ride(profile, modifier_period_s);
                    Modification::Nominal
                }
                (false, Timing::Nominal) => unreachable!("a nominal path is time-scaled only while stopping"),
            };
        }
        let Progress { sdot, sddot, .. } = self.progress;
        let modified = task_sample(&point, sdot, sddot);
        let setpoint = here.map(|p| JointSetpoint {
            position: p.q,
            velocity: p.velocity(sdot),
            acceleration: p.acceleration(sdot, sddot),
        });
        (reference, modified, setpoint)
    }

    /// Identifies what SERD misses from what the DOB compensates, and asks for a braking plan
    /// with it once it is determined and differs from what the plan was made with.
    fn identify(&mut self, q: &JointVector<2>, seen: &DobView, modifier_period: bool) {
        let jacobian = self.config.kinematics.jacobian(q);
        let motion = self.dob.filtered_motion(&seen.raw_velocity);
        self.correction.filter(&self.config.kinematics, q, &jacobian, &motion, &seen.disturbance);
        if !modifier_period {
            return;
        }
        self.correction.observe();
        self.correction_estimate = self.correction.estimate();
        let (Some(estimate), Replan::Idle) = (self.correction_estimate, self.replan) else { return };
        let nominal = *self.dob.nominal_inertia();
        let inertia = |correction| Serd { inertia_kgm2: nominal, correction }.mass_matrix(&jacobian);
        // A row sum of |ΔM|: the torque on a joint per unit joint acceleration.
        let effect = |m: JointMatrix<2>, j: usize| m[(j, 0)].abs() + m[(j, 1)].abs();
        let identified = inertia(estimate.correction);
        let uncertainty = inertia(estimate.std_error) - inertia(SerdCorrection::default());
        if !(0..2).all(|j| effect(uncertainty, j) < DETERMINED_FRACTION * effect(identified, j)) {
            return;
        }
        let SerdCorrection { coupling_kgm2, tip_mass_kg } = estimate.correction;
        let wanted = SerdCorrection {
            coupling_kgm2,
            tip_mass_kg: (tip_mass_kg + TIP_MASS_SAFETY_SIGMAS * estimate.std_error.tip_mass_kg).max(0.0),
        };
        let planned = inertia(self.braking_correction);
        if (0..2).any(|j| effect(inertia(wanted) - planned, j) > REPLAN_FRACTION * effect(planned, j)) {
            self.replan = Replan::Wanted(wanted);
        }
    }

    /// A joint-space setpoint with its Cartesian image for telemetry.
    fn joint_reference(&self, setpoint: JointSetpoint<2>) -> (TaskSample<2>, TaskSample<2>, Option<JointSetpoint<2>>) {
        let sample = self.task_sample(&setpoint);
        (sample, sample, Some(setpoint))
    }

    fn task_sample(&self, setpoint: &JointSetpoint<2>) -> TaskSample<2> {
        let kin = &self.config.kinematics;
        let j = kin.jacobian(&setpoint.position);
        TaskSample {
            position: kin.forward(&setpoint.position),
            velocity: j * setpoint.velocity,
            acceleration: j * setpoint.acceleration + kin.jdot_qdot(&setpoint.position, &setpoint.velocity),
        }
    }

    /// Back to Hold when the motion has come to rest.
    fn finish_motion_if_done(&mut self, reference: &TaskSample<2>) {
        let t = self.motion_time_s;
        let done = match &self.motion {
            Motion::Hold => false,
            Motion::Path(path) if self.stopping => self.progress.sdot == 0.0,
            Motion::Path(path) => match path.timing {
                Timing::Nominal => t >= path.profile.duration_s() && reference.velocity.norm() < 1e-5,
                Timing::Lookahead(_) | Timing::Optimal(_) => {
                    self.progress.sdot == 0.0 && self.progress.s >= path.path.length_m() - 1e-9
                }
            },
            Motion::Joint(m) => t >= m.duration_s(),
            Motion::JointBrake(b) => t >= b.duration_s(),
            Motion::Jog(jog) => jog.target.iter().all(|v| *v == 0.0) && self.jog_velocity.iter().all(|v| *v == 0.0),
            // Ended at the start of a step, where the joint's position is known.
            Motion::Identify(_) => false,
        };
        if done {
            self.motion = Motion::Hold;
            self.motion_time_s = 0.0;
            self.stopping = false;
        }
    }

    /// The joint setpoint for a Cartesian sample on `elbow`; `None` where the sample is
    /// unreachable or singular.
    fn joint_setpoint(&self, sample: &TaskSample<2>, elbow: Elbow) -> Option<JointSetpoint<2>> {
        let (position, velocity, acceleration) =
            self.config.kinematics.inverse_motion(&sample.position, &sample.velocity, &sample.acceleration, elbow)?;
        Some(JointSetpoint { position, velocity, acceleration })
    }
}

/// The speed to add to the nominal's to close a progress deficit `e` (m; negative when ahead):
/// `ω e` near zero, and `√(2 a |e|)`-like beyond `a/ω²` (the speed from which decelerating at
/// the profile's `a` closes the gap), joined with a continuous slope. A linear law alone would
/// crawl over the last of a large deficit.
fn catch_up_speed(e: f64, accel: f64, bandwidth_rad_s: f64) -> f64 {
    let linear_up_to = accel / (bandwidth_rad_s * bandwidth_rad_s);
    let magnitude = if e.abs() <= linear_up_to {
        bandwidth_rad_s * e.abs()
    } else {
        (2.0 * accel * e.abs() - accel * linear_up_to).sqrt()
    };
    magnitude.copysign(e)
}

/// Eq. 13–24 at the arm's measured state: `c = J̇(q,q̇)q̇`, `D = J(q) M̂⁻¹`.
fn modify(
    config: &ControllerConfig,
    modifier: &mut AccelerationModifier<2>,
    reference: &TaskSample<2>,
    q: &JointVector<2>,
    velocity: &JointVector<2>,
    bounds: &TorqueBounds<2>,
) -> Modification {
    let kin = &config.kinematics;
    let inverse_inertia = JointMatrix::<2>::from_diagonal(&config.dob.nominal_inertia_kgm2.map(|m| 1.0 / m));
    let c = kin.jdot_qdot(q, velocity);
    let d = kin.jacobian(q) * inverse_inertia;
    modifier.update(reference, &c, &d, bounds)
}
