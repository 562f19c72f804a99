//! The 2-link arm's controller: DOB + PD on SERD, with the acceleration modifier, in the
//! three modes of the paper's study. One [`Controller::step`] is one PD/DOB sample; the
//! modifier runs every `pd_rate / modifier_rate` samples.

use crate::bounds::TorqueBounds;
use crate::dob::{DisturbanceObserver, DobConfig, DobError};
use crate::kinematics::{Elbow, TwoLink};
use crate::lowpass;
use crate::modifier::{AccelerationModifier, Modification, RecoveryGains, TaskSample};
use crate::motion::{cartesian_brake_sample, Brake, JogSpace, Motion};
use crate::pd::{pd_torque, JointSetpoint, PdGains};
use crate::{Cartesian, JointMatrix, JointVector};
use serde::{Deserialize, Serialize};

/// Which parts of the scheme run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// PD on SERD with acceleration feed-forward, no DOB (the paper's Fig. 7).
    Pd,
    /// PD plus DOB (Fig. 8): the DOB cannot keep SERD while a joint saturates.
    PdDob,
    /// PD plus DOB plus the Cartesian acceleration modifier (Fig. 9).
    Proposed,
}

impl Mode {
    /// Every mode, in the paper's order.
    pub const ALL: [Mode; 3] = [Mode::Pd, Mode::PdDob, Mode::Proposed];

    /// The name used in files and on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            Mode::Pd => "pd",
            Mode::PdDob => "pd-dob",
            Mode::Proposed => "proposed",
        }
    }

    fn uses_dob(&self) -> bool {
        !matches!(self, Mode::Pd)
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Mode::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("unknown controller mode `{s}` (expected pd, pd-dob or proposed)"))
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Everything the controller needs to know; nothing about the true arm beyond its link
/// lengths.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    /// Which parts run.
    pub mode: Mode,
    /// Link lengths (the controller's kinematic model).
    pub kinematics: TwoLink,
    /// Which IK solution the Cartesian reference is followed on.
    pub elbow: Elbow,
    /// Amplifier torque limit `τ_lim` per joint (N m); the final command is clipped to it, so
    /// it must not exceed the amplifier's own clip for the DOB to see the applied torque.
    pub torque_limit_nm: JointVector<2>,
    /// Nominal inertias, DOB bandwidths and Q order.
    pub dob: DobConfig<2>,
    /// PD gains on SERD.
    pub gains: PdGains<2>,
    /// Cut-off of the first-order low-pass on the encoder-difference velocity that the PD and
    /// the modifier use (rad/s). A 2^20-count encoder differenced at 10 kHz has a 0.06 rad/s
    /// velocity quantum; unfiltered, `M̂ K_d` turns it into torque spikes of tens of N m. The
    /// DOB takes the raw difference: its own Q filters it.
    pub velocity_filter_rad_s: JointVector<2>,
    /// Recovery of lost progress after saturation.
    pub recovery: RecoveryGains,
    /// Rate of the PD/DOB loop, i.e. of [`Controller::step`] (Hz).
    pub pd_rate_hz: f64,
    /// Rate of the acceleration modifier (Hz); must divide `pd_rate_hz`.
    pub modifier_rate_hz: f64,
    /// PD periods between a command and the amplifier applying it: 0 when it acts at once
    /// (asynchronous RPDO, or the offline loop), 1 for a synchronous RPDO, which the drive
    /// applies at the next SYNC. The DOB is fed the torque in force over each period.
    pub actuation_delay_cycles: usize,
}

/// Why a controller configuration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The rates are not positive, or the modifier rate does not divide the PD rate.
    #[error("the modifier rate ({modifier_hz} Hz) must be positive and divide the PD rate ({pd_hz} Hz)")]
    Rates {
        /// PD/DOB rate (Hz).
        pd_hz: f64,
        /// Modifier rate (Hz).
        modifier_hz: f64,
    },
    /// A gain or limit that must be positive is not.
    #[error("{what} of joint {joint} must be positive, got {value}")]
    NotPositive {
        /// Which quantity.
        what: &'static str,
        /// 1-based joint number.
        joint: usize,
        /// The value given.
        value: f64,
    },
    /// The DOB's settings.
    #[error(transparent)]
    Dob(#[from] DobError),
    /// More actuation delay than modelled.
    #[error("an actuation delay of {0} cycles is not supported (0 or 1)")]
    Delay(usize),
}

/// What one step computed: the command and everything worth recording about it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// Torque command for the amplifiers, inside `±τ_lim` (N m).
    pub torque_nm: JointVector<2>,
    /// PD output after its bound `τ_max = τ_lim − δ̂` (N m).
    pub pd_torque_nm: JointVector<2>,
    /// Disturbance estimate `δ̂` (N m; zero in `pd` mode).
    pub disturbance_nm: JointVector<2>,
    /// Filtered joint velocity estimate from the encoder positions (rad/s).
    pub velocity_rad_s: JointVector<2>,
    /// The joint setpoint the PD tracked.
    pub setpoint: JointSetpoint<2>,
    /// The nominal reference `p_r(t)`.
    pub reference: TaskSample<2>,
    /// The (modified) reference the setpoint came from: `p_m` in `proposed`, `p_r` otherwise.
    pub modified: TaskSample<2>,
    /// What the modifier did this period (`Nominal` outside `proposed`).
    pub modification: Modification,
    /// Joints whose command sits at `±τ_lim`.
    pub at_limit: [bool; 2],
    /// The reference left the reachable, non-singular region; the setpoint was held.
    pub reference_unreachable: bool,
    /// What the controller is following after this step.
    pub motion: Motion,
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
    setpoint: JointSetpoint<2>,
    /// A jog's current velocity (rad/s or m/s) and, in Cartesian space, its tip setpoint.
    jog_velocity: JointVector<2>,
    jog_tip: Cartesian,
    previous_position: Option<JointVector<2>>,
    velocity_pole: JointVector<2>,
    filtered_velocity: JointVector<2>,
    /// The last command, for a one-period actuation delay.
    previous_command: JointVector<2>,
}

impl Controller {
    /// A controller holding the arm at `q_hold` (rad).
    pub fn new(config: ControllerConfig, q_hold: JointVector<2>) -> Result<Self, ConfigError> {
        if config.actuation_delay_cycles > 1 {
            return Err(ConfigError::Delay(config.actuation_delay_cycles));
        }
        let ratio = config.pd_rate_hz / config.modifier_rate_hz;
        if !(config.pd_rate_hz > 0.0 && config.modifier_rate_hz > 0.0 && ratio >= 1.0)
            || (ratio - ratio.round()).abs() > 1e-9
        {
            return Err(ConfigError::Rates { pd_hz: config.pd_rate_hz, modifier_hz: config.modifier_rate_hz });
        }
        for j in 0..2 {
            for (what, value) in [
                ("torque limit (N m)", config.torque_limit_nm[j]),
                ("position gain kp (1/s²)", config.gains.kp_per_s2[j]),
                ("velocity gain kd (1/s)", config.gains.kd_per_s[j]),
                ("velocity filter cut-off (rad/s)", config.velocity_filter_rad_s[j]),
            ] {
                if !(value.is_finite() && value > 0.0) {
                    return Err(ConfigError::NotPositive { what, joint: j + 1, value });
                }
            }
        }
        let period_s = 1.0 / config.pd_rate_hz;
        let start = config.kinematics.forward(&q_hold);
        Ok(Controller {
            dob: DisturbanceObserver::new(&config.dob, period_s)?,
            modifier: AccelerationModifier::new(config.recovery, start),
            modification: Modification::Nominal,
            config,
            period_s,
            modifier_every: ratio.round() as u64,
            samples: 0,
            motion: Motion::Hold,
            motion_time_s: 0.0,
            setpoint: JointSetpoint::hold(q_hold),
            jog_velocity: JointVector::zeros(),
            jog_tip: start,
            previous_position: None,
            velocity_pole: lowpass::pole(&config.velocity_filter_rad_s, period_s),
            filtered_velocity: JointVector::zeros(),
            previous_command: JointVector::zeros(),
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

    /// The joint setpoint of the last step.
    pub fn setpoint(&self) -> &JointSetpoint<2> {
        &self.setpoint
    }

    /// Starts `motion` from its beginning on the next step. The caller has validated it
    /// (limits, workspace) and that it starts where the setpoint is.
    pub fn start(&mut self, motion: Motion) {
        if let Motion::Line(trajectory) = motion {
            self.modifier.restart(trajectory.sample(0.0));
        }
        if let Motion::Jog(jog) = motion {
            self.jog_velocity = JointVector::zeros();
            self.jog_tip = self.config.kinematics.forward(&self.setpoint.position);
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

    /// A controlled stop: brake from the current reference velocity at the motion's own
    /// deceleration, along the path for a line.
    pub fn stop(&mut self) {
        let brake = match self.motion {
            Motion::Hold | Motion::JointBrake(_) | Motion::CartesianBrake(_) => return,
            Motion::Jog(_) => return self.set_jog_target(JointVector::zeros()),
            Motion::Line(trajectory) => {
                let now = self.cartesian_reference(&trajectory);
                let decel = trajectory.line.direction().abs() * trajectory.profile.accel();
                Motion::CartesianBrake(Brake::new(now.position, now.velocity, &decel))
            }
            Motion::Joint(m) => {
                Motion::JointBrake(Brake::new(self.setpoint.position, self.setpoint.velocity, &m.decel()))
            }
        };
        self.motion = brake;
        self.motion_time_s = 0.0;
    }

    /// The Cartesian reference the setpoint of a line comes from now: `p_m` in `proposed`,
    /// `p_r` otherwise.
    fn cartesian_reference(&self, trajectory: &crate::trajectory::LineTrajectory) -> TaskSample<2> {
        if self.config.mode == Mode::Proposed {
            *self.modifier.modified()
        } else {
            trajectory.sample(self.motion_time_s)
        }
    }

    /// One PD/DOB sample with the measured joint positions `q` (rad).
    pub fn step(&mut self, q: &JointVector<2>) -> StepOutput {
        let raw_velocity = self.previous_position.map_or(JointVector::zeros(), |prev| (q - prev) / self.period_s);
        self.previous_position = Some(*q);
        self.filtered_velocity = lowpass::step(&self.filtered_velocity, &raw_velocity, &self.velocity_pole);
        let velocity = self.filtered_velocity;

        let disturbance =
            if self.config.mode.uses_dob() { self.dob.estimate(&raw_velocity) } else { JointVector::zeros() };
        let pd_bounds = TorqueBounds::after_disturbance(&self.config.torque_limit_nm, &disturbance);

        let (reference, modified, setpoint) = self.follow(q, &velocity, &pd_bounds);
        let reference_unreachable = setpoint.is_none();
        self.setpoint = setpoint.unwrap_or_else(|| JointSetpoint::hold(self.setpoint.position));

        let nominal_inertia = *self.dob.nominal_inertia();
        let pd = pd_bounds.clip(&pd_torque(&self.config.gains, &nominal_inertia, &self.setpoint, q, &velocity));
        let limit = TorqueBounds::symmetric(&self.config.torque_limit_nm);
        let torque = limit.clip(&(pd + disturbance));

        let applied = if self.config.actuation_delay_cycles == 0 { torque } else { self.previous_command };
        self.previous_command = torque;
        if self.config.mode.uses_dob() {
            self.dob.advance(&raw_velocity, &applied);
        }
        if self.config.mode == Mode::Proposed && matches!(self.motion, Motion::Line(_)) {
            self.modifier.advance(self.period_s);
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
            modification: if self.config.mode == Mode::Proposed && matches!(self.motion, Motion::Line(_)) {
                self.modification
            } else {
                Modification::Nominal
            },
            at_limit: limit.at_bound(&torque, 1e-9),
            reference_unreachable,
            motion: self.motion,
        }
    }

    /// The reference of the current motion at this sample, and the joint setpoint it gives
    /// (`None` where it is unreachable or singular).
    fn follow(
        &mut self,
        q: &JointVector<2>,
        velocity: &JointVector<2>,
        pd_bounds: &TorqueBounds<2>,
    ) -> (TaskSample<2>, TaskSample<2>, Option<JointSetpoint<2>>) {
        let t = self.motion_time_s;
        match self.motion {
            Motion::Hold => {
                let hold = JointSetpoint::hold(self.setpoint.position);
                let sample = self.task_sample(&hold);
                (sample, sample, Some(hold))
            }
            Motion::Line(trajectory) => {
                let reference = trajectory.sample(t);
                let modified = if self.config.mode == Mode::Proposed {
                    if self.samples % self.modifier_every == 0 {
                        let request = self.period_reference(&trajectory, &reference);
                        self.modification = self.modify(&request, q, velocity, pd_bounds);
                    }
                    *self.modifier.modified()
                } else {
                    reference
                };
                (reference, modified, self.joint_setpoint(&modified))
            }
            Motion::CartesianBrake(brake) => {
                let sample = cartesian_brake_sample(&brake, t);
                (sample, sample, self.joint_setpoint(&sample))
            }
            Motion::Joint(m) => self.joint_reference(m.sample(t)),
            Motion::JointBrake(brake) => {
                let (position, velocity, acceleration) = brake.sample(t);
                self.joint_reference(JointSetpoint { position, velocity, acceleration })
            }
            Motion::Jog(jog) => {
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
                        let setpoint = self.joint_setpoint(&sample);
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
        let done = match self.motion {
            Motion::Hold => false,
            Motion::Line(trajectory) => t >= trajectory.duration_s() && reference.velocity.norm() < 1e-5,
            Motion::Joint(m) => t >= m.duration_s(),
            Motion::JointBrake(b) | Motion::CartesianBrake(b) => t >= b.duration_s(),
            Motion::Jog(jog) => jog.target.iter().all(|v| *v == 0.0) && self.jog_velocity.iter().all(|v| *v == 0.0),
        };
        if done {
            self.motion = Motion::Hold;
            self.motion_time_s = 0.0;
        }
    }

    /// The reference for one modifier period, with `p̈_r` replaced by its mean over the period,
    /// `(ṗ_r(t+T_m) − ṗ_r(t)) / T_m`. The modifier holds its acceleration for the period; with
    /// the instantaneous `p̈_r` a profile corner inside the period would leave a velocity
    /// deficit that a velocity-only recovery turns into a permanent position error.
    fn period_reference(
        &self,
        trajectory: &crate::trajectory::LineTrajectory,
        reference: &TaskSample<2>,
    ) -> TaskSample<2> {
        let modifier_period = self.period_s * self.modifier_every as f64;
        let next = trajectory.sample(self.motion_time_s + modifier_period);
        TaskSample { acceleration: (next.velocity - reference.velocity) / modifier_period, ..*reference }
    }

    /// Eq. 13–24 at the arm's measured state: `c = J̇(q,q̇)q̇`, `D = J(q) M̂⁻¹`.
    fn modify(
        &mut self,
        reference: &TaskSample<2>,
        q: &JointVector<2>,
        velocity: &JointVector<2>,
        bounds: &TorqueBounds<2>,
    ) -> Modification {
        let kin = &self.config.kinematics;
        let inverse_inertia = JointMatrix::<2>::from_diagonal(&self.dob.nominal_inertia().map(|m| 1.0 / m));
        let c = kin.jdot_qdot(q, velocity);
        let d = kin.jacobian(q) * inverse_inertia;
        self.modifier.update(reference, &c, &d, bounds)
    }

    /// The joint setpoint for a Cartesian sample: `q_d = IK(p)`, `q̇_d = J⁻¹ ṗ`,
    /// `q̈_d = J⁻¹ (p̈ − J̇(q_d, q̇_d) q̇_d)`; `None` where the sample is unreachable or singular.
    fn joint_setpoint(&self, sample: &TaskSample<2>) -> Option<JointSetpoint<2>> {
        let kin = &self.config.kinematics;
        let position = kin.inverse(&sample.position, self.config.elbow).ok()?;
        let j_inv = kin.jacobian(&position).try_inverse()?;
        let velocity = j_inv * sample.velocity;
        let acceleration = j_inv * (sample.acceleration - kin.jdot_qdot(&position, &velocity));
        Some(JointSetpoint { position, velocity, acceleration })
    }
}
