//! The 2-link arm's controller: DOB + PD on SERD, with the acceleration modifier, in the
//! three modes of the paper's study. One [`Controller::step`] is one PD/DOB sample; the
//! modifier runs every `pd_rate / modifier_rate` samples.

use crate::bounds::TorqueBounds;
use crate::dob::{DisturbanceObserver, DobConfig, DobError};
use crate::kinematics::{Elbow, TwoLink};
use crate::lowpass;
use crate::modifier::{AccelerationModifier, Modification, RecoveryGains, TaskSample};
use crate::pd::{pd_torque, JointSetpoint, PdGains};
use crate::trajectory::LineTrajectory;
use crate::{JointMatrix, JointVector};
use serde::Deserialize;

/// Which parts of the scheme run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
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
    trajectory: Option<LineTrajectory>,
    /// Time since the trajectory started (s).
    move_time_s: f64,
    setpoint: JointSetpoint<2>,
    previous_position: Option<JointVector<2>>,
    velocity_pole: JointVector<2>,
    filtered_velocity: JointVector<2>,
}

impl Controller {
    /// A controller holding the arm at `q_hold` (rad).
    pub fn new(config: ControllerConfig, q_hold: JointVector<2>) -> Result<Self, ConfigError> {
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
            trajectory: None,
            move_time_s: 0.0,
            setpoint: JointSetpoint::hold(q_hold),
            previous_position: None,
            velocity_pole: lowpass::pole(&config.velocity_filter_rad_s, period_s),
            filtered_velocity: JointVector::zeros(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// Starts following `trajectory` from its beginning on the next step.
    pub fn start(&mut self, trajectory: LineTrajectory) {
        self.modifier.restart(trajectory.sample(0.0));
        self.trajectory = Some(trajectory);
        self.move_time_s = 0.0;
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

        let hold = TaskSample::at_rest(self.config.kinematics.forward(&self.setpoint.position));
        let reference = self.trajectory.map_or(hold, |t| t.sample(self.move_time_s));
        let modified = if self.config.mode == Mode::Proposed {
            if self.samples % self.modifier_every == 0 {
                let request = self.period_reference(&reference);
                self.modification = self.modify(&request, q, &velocity, &pd_bounds);
            }
            *self.modifier.modified()
        } else {
            reference
        };

        let reference_unreachable = if self.trajectory.is_some() {
            match self.joint_setpoint(&modified) {
                Some(setpoint) => {
                    self.setpoint = setpoint;
                    false
                }
                None => {
                    self.setpoint = JointSetpoint::hold(self.setpoint.position);
                    true
                }
            }
        } else {
            false
        };

        let nominal_inertia = *self.dob.nominal_inertia();
        let pd = pd_bounds.clip(&pd_torque(&self.config.gains, &nominal_inertia, &self.setpoint, q, &velocity));
        let limit = TorqueBounds::symmetric(&self.config.torque_limit_nm);
        let torque = limit.clip(&(pd + disturbance));

        if self.config.mode.uses_dob() {
            self.dob.advance(&raw_velocity, &torque);
        }
        if self.config.mode == Mode::Proposed {
            self.modifier.advance(self.period_s);
        }
        if self.trajectory.is_some() {
            self.move_time_s += self.period_s;
        }
        self.samples += 1;

        StepOutput {
            torque_nm: torque,
            pd_torque_nm: pd,
            disturbance_nm: disturbance,
            velocity_rad_s: velocity,
            setpoint: self.setpoint,
            reference,
            modified,
            modification: if self.config.mode == Mode::Proposed { self.modification } else { Modification::Nominal },
            at_limit: limit.at_bound(&torque, 1e-9),
            reference_unreachable,
        }
    }

    /// The reference for one modifier period, with `p̈_r` replaced by its mean over the period,
    /// `(ṗ_r(t+T_m) − ṗ_r(t)) / T_m`. The modifier holds its acceleration for the period; with
    /// the instantaneous `p̈_r` a profile corner inside the period would leave a velocity
    /// deficit that a velocity-only recovery turns into a permanent position error.
    fn period_reference(&self, reference: &TaskSample<2>) -> TaskSample<2> {
        let Some(trajectory) = self.trajectory else { return *reference };
        let modifier_period = self.period_s * self.modifier_every as f64;
        let next = trajectory.sample(self.move_time_s + modifier_period);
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
