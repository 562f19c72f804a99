//! What the controller is configured with: its mode, nominal models, gains and rates, and the
//! checks a configuration must pass before a controller (or a planner) uses it.

use crate::dob::{DobConfig, DobError};
use crate::dynamics::ArmModel;
use crate::estimator::{EstimatorConfig, EstimatorError};
use crate::kinematics::TwoLink;
use crate::modifier::RecoveryGains;
use crate::pd::PdGains;
use crate::JointVector;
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
    /// PD plus DOB with online time scaling along the path: the admissible path acceleration
    /// from `τ_max = τ_lim − δ̂`, braking on a backward pass of SERD (the project's default).
    Lookahead,
    /// Time-optimal trajectory of the nominal full model with computed-torque feed-forward
    /// and PD, no DOB: the method the paper argues against (its Fig. 11).
    Topp,
}

impl Mode {
    /// Every mode, in the paper's order.
    pub const ALL: [Mode; 5] = [Mode::Pd, Mode::PdDob, Mode::Proposed, Mode::Lookahead, Mode::Topp];

    /// The name used in files and on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            Mode::Pd => "pd",
            Mode::PdDob => "pd-dob",
            Mode::Proposed => "proposed",
            Mode::Lookahead => "lookahead",
            Mode::Topp => "topp",
        }
    }

    /// Whether the DOB runs (it does not in `pd` and `topp`).
    pub fn uses_dob(&self) -> bool {
        !matches!(self, Mode::Pd | Mode::Topp)
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Mode::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("unknown controller mode `{s}` (expected pd, pd-dob, proposed, lookahead or topp)"))
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The look-ahead mode's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LookaheadConfig {
    /// Fraction of `τ_lim` the backward pass leaves unused (0 ≤ m < 1): the braking it plans
    /// must still be possible after the DOB has taken its share `δ̂`, which is not known in
    /// advance.
    pub brake_margin: f64,
    /// Bandwidth of the recovery of lost progress (rad/s): the progress deficit against the
    /// nominal profile is driven to zero with both poles at `−ω` (`K_v = 2ω`, `K_p = ω²`).
    pub progress_bandwidth_rad_s: f64,
    /// Fraction of `τ_lim` (0 ≤ h < 1) the admissible `s̈` leaves to the PD: under saturation
    /// the PD must still have torque to correct the error that the DOB's lag lets through,
    /// or the tip drifts off the path while a joint sits at its limit.
    pub feedback_headroom: f64,
}

impl LookaheadConfig {
    /// The default `brake_margin` (also of configuration files).
    pub fn default_brake_margin() -> f64 {
        0.1
    }

    /// The default `progress_bandwidth_rad_s` (also of configuration files).
    pub fn default_progress_bandwidth() -> f64 {
        100.0
    }

    /// The default `feedback_headroom` (also of configuration files).
    pub fn default_feedback_headroom() -> f64 {
        0.02
    }
}

impl Default for LookaheadConfig {
    fn default() -> Self {
        LookaheadConfig {
            brake_margin: Self::default_brake_margin(),
            progress_bandwidth_rad_s: Self::default_progress_bandwidth(),
            feedback_headroom: Self::default_feedback_headroom(),
        }
    }
}

/// How the servo senses the joints' velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VelocitySensing {
    /// The encoder difference through a first-order low-pass of this cut-off per joint
    /// (rad/s) for the PD and the references, the raw difference for the DOB; the PD's velocity
    /// error compares it with the setpoint's own difference through the same filter, so the
    /// filter's lag is on both sides and leaves no bias.
    LowPass {
        /// The cut-off (rad/s).
        cutoff_rad_s: JointVector<2>,
    },
    /// The state estimator ([`crate::StateEstimator`]), and the holding still at rest it allows.
    Estimator {
        /// Its bandwidths.
        estimator: EstimatorConfig<2>,
        /// Half-width of the window around a setpoint at rest inside which a joint that has
        /// stopped holds still, its DOB estimate held (rad; a few encoder counts).
        hold_window_rad: JointVector<2>,
        /// The reading noise the DOB's bandwidth is made for (rad, a standard deviation): the
        /// servo measures the noise as it runs, and where it is larger lowers the DOB's and the
        /// estimator's bandwidths by `√(σ_0/σ_n)`. `None`: the bandwidths stay as configured.
        reference_noise_rad: Option<JointVector<2>>,
    },
}

impl VelocitySensing {
    fn validate(&self, period_s: f64) -> Result<(), ConfigError> {
        for j in 0..2 {
            let (what, value) = match self {
                VelocitySensing::LowPass { cutoff_rad_s } => ("velocity filter cut-off (rad/s)", cutoff_rad_s[j]),
                VelocitySensing::Estimator { hold_window_rad, reference_noise_rad, .. } => {
                    if let Some(noise) = reference_noise_rad.filter(|n| !(n[j].is_finite() && n[j] > 0.0)) {
                        return Err(ConfigError::NotPositive {
                            what: "reference noise (rad)",
                            joint: j + 1,
                            value: noise[j],
                        });
                    }
                    ("holding window (rad)", hold_window_rad[j])
                }
            };
            if !(value.is_finite() && value > 0.0) {
                return Err(ConfigError::NotPositive { what, joint: j + 1, value });
            }
        }
        match self {
            VelocitySensing::LowPass { .. } => Ok(()),
            VelocitySensing::Estimator { estimator, .. } => Ok(estimator.validate(period_s)?),
        }
    }
}

/// Everything the controller needs to know: its nominal models, gains and rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    /// Which parts run.
    pub mode: Mode,
    /// Link lengths (the controller's kinematic model).
    pub kinematics: TwoLink,
    /// Amplifier torque limit `τ_lim` per joint (N m); the final command is clipped to it, so
    /// it must not exceed the amplifier's own clip for the DOB to see the applied torque.
    pub torque_limit_nm: JointVector<2>,
    /// Nominal inertias, DOB bandwidths and Q order.
    pub dob: DobConfig<2>,
    /// PD gains on SERD.
    pub gains: PdGains<2>,
    /// How the servo senses the joints' velocity.
    pub velocity: VelocitySensing,
    /// Recovery of lost progress after saturation (`proposed`).
    pub recovery: RecoveryGains,
    /// The look-ahead time scaling (`lookahead`).
    pub lookahead: LookaheadConfig,
    /// The full rigid-body model the controller believes, for `topp`'s plan and
    /// feed-forward; `None` where only `M̂` is known (then `topp` is refused).
    pub nominal_model: Option<ArmModel>,
    /// Rate of the PD/DOB loop, i.e. of [`crate::controller::Controller::step`] (Hz).
    pub pd_rate_hz: f64,
    /// Rate of the acceleration modifier (Hz); must divide `pd_rate_hz`.
    pub modifier_rate_hz: f64,
    /// PD periods between a command and the amplifier applying it: 0 when it acts at once
    /// (asynchronous RPDO, or the offline loop), 1 for a synchronous RPDO, which the drive
    /// applies at the next SYNC. The DOB is fed the torque in force over each period.
    pub actuation_delay_cycles: usize,
}

impl ControllerConfig {
    /// Refuses a configuration that no controller can run: rates that are not positive or do
    /// not divide, an unsupported actuation delay, gains and limits that are not positive,
    /// look-ahead fractions outside [0, 1), `topp` without a model, and the DOB's settings.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.actuation_delay_cycles > 1 {
            return Err(ConfigError::Delay(self.actuation_delay_cycles));
        }
        let ratio = self.pd_rate_hz / self.modifier_rate_hz;
        if !(self.pd_rate_hz > 0.0 && self.modifier_rate_hz > 0.0 && ratio >= 1.0)
            || (ratio - ratio.round()).abs() > 1e-9
        {
            return Err(ConfigError::Rates { pd_hz: self.pd_rate_hz, modifier_hz: self.modifier_rate_hz });
        }
        for j in 0..2 {
            for (what, value) in [
                ("torque limit (N m)", self.torque_limit_nm[j]),
                ("position gain kp (1/s²)", self.gains.kp_per_s2[j]),
                ("velocity gain kd (1/s)", self.gains.kd_per_s[j]),
                ("progress recovery bandwidth (rad/s)", self.lookahead.progress_bandwidth_rad_s),
            ] {
                if !(value.is_finite() && value > 0.0) {
                    return Err(ConfigError::NotPositive { what, joint: j + 1, value });
                }
            }
        }
        for (what, value) in
            [("brake margin", self.lookahead.brake_margin), ("feedback headroom", self.lookahead.feedback_headroom)]
        {
            if !(0.0..1.0).contains(&value) {
                return Err(ConfigError::Fraction { what, value });
            }
        }
        if self.mode == Mode::Topp && self.nominal_model.is_none() {
            return Err(ConfigError::NoModel);
        }
        self.velocity.validate(self.pd_period_s())?;
        Ok(self.dob.validate(self.pd_period_s())?)
    }

    /// The deceleration (rad/s²) each joint can brake at on SERD, moving at `velocity` with the
    /// DOB's estimate `disturbance`: `(1 − brake_margin) · (τ_lim ± δ̂) / M̂_ii`, with `δ̂` taken
    /// where it helps the braking (friction does) and where it works against it (a payload
    /// pushing on), and never less than the margin's share of `τ_lim / M̂_ii`. At rest with no
    /// disturbance, `(1 − brake_margin) τ_lim / M̂_ii`: what joint moves and jogs may be planned
    /// with.
    pub fn admissible_decel(&self, velocity: &JointVector<2>, disturbance_nm: &JointVector<2>) -> JointVector<2> {
        let keep = 1.0 - self.lookahead.brake_margin;
        JointVector::from_fn(|j, _| {
            let limit = self.torque_limit_nm[j];
            // The servo commands τ = τ_pd + δ̂ within ±τ_lim: braking a joint moving at v > 0
            // (τ_pd < 0) it has τ_lim + δ̂ of PD torque.
            let available = (limit + velocity[j].signum() * disturbance_nm[j])
                .clamp(self.lookahead.brake_margin * limit, 2.0 * limit);
            keep * available / self.dob.nominal_inertia_kgm2[j]
        })
    }

    /// The PD/DOB period (s).
    pub fn pd_period_s(&self) -> f64 {
        1.0 / self.pd_rate_hz
    }

    /// PD periods per modifier period (of a validated configuration).
    pub fn pd_periods_per_modifier_period(&self) -> u64 {
        (self.pd_rate_hz / self.modifier_rate_hz).round() as u64
    }
}

/// Why a controller configuration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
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
    /// The state estimator's settings.
    #[error(transparent)]
    Estimator(#[from] EstimatorError),
    /// More actuation delay than modelled.
    #[error("an actuation delay of {0} cycles is not supported (0 or 1)")]
    Delay(usize),
    /// A look-ahead fraction of the torque limit is not in [0, 1).
    #[error("the look-ahead {what} must be in [0, 1), got {value}")]
    Fraction {
        /// Which setting.
        what: &'static str,
        /// The value given.
        value: f64,
    },
    /// `topp` without a model.
    #[error("the topp mode needs a nominal arm model")]
    NoModel,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::reference_config;

    #[test]
    fn the_reference_configuration_is_valid_in_every_mode_and_derives_its_periods() {
        for mode in Mode::ALL {
            let config = reference_config(mode);
            assert_eq!(config.validate(), Ok(()), "{mode}");
            assert_eq!(config.pd_period_s(), 1e-4);
            assert_eq!(config.pd_periods_per_modifier_period(), 10);
        }
    }

    #[test]
    fn each_check_refuses_what_it_guards() {
        let ok = reference_config(Mode::Lookahead);
        let refused = |change: &dyn Fn(&mut ControllerConfig)| {
            let mut config = ok;
            change(&mut config);
            config.validate().unwrap_err()
        };
        assert_eq!(refused(&|c| c.actuation_delay_cycles = 2), ConfigError::Delay(2));
        assert_eq!(
            refused(&|c| c.modifier_rate_hz = 3_000.0),
            ConfigError::Rates { pd_hz: 10_000.0, modifier_hz: 3_000.0 }
        );
        assert!(matches!(refused(&|c| c.modifier_rate_hz = 20_000.0), ConfigError::Rates { .. }));
        assert_eq!(
            refused(&|c| c.gains.kd_per_s[1] = 0.0),
            ConfigError::NotPositive { what: "velocity gain kd (1/s)", joint: 2, value: 0.0 }
        );
        assert!(matches!(
            refused(&|c| c.velocity = VelocitySensing::LowPass { cutoff_rad_s: JointVector::<2>::new(f64::NAN, 1.0) }),
            ConfigError::NotPositive { joint: 1, .. }
        ));
        let estimator = EstimatorConfig {
            bandwidth_rad_s: JointVector::<2>::new(3000.0, 3000.0),
            holding_bandwidth_rad_s: JointVector::<2>::new(300.0, 0.0),
            feedback_bandwidth_rad_s: JointVector::<2>::new(1200.0, 1200.0),
        };
        let window = JointVector::<2>::repeat(1e-5);
        assert!(matches!(
            refused(&|c| c.velocity =
                VelocitySensing::Estimator { estimator, hold_window_rad: window, reference_noise_rad: None }),
            ConfigError::Estimator(EstimatorError::Bandwidth { joint: 2, .. })
        ));
        assert!(matches!(
            refused(&|c| c.velocity = VelocitySensing::Estimator {
                estimator: EstimatorConfig { holding_bandwidth_rad_s: JointVector::<2>::repeat(300.0), ..estimator },
                hold_window_rad: JointVector::<2>::new(1e-5, -1.0),
                reference_noise_rad: None,
            }),
            ConfigError::NotPositive { what: "holding window (rad)", joint: 2, .. }
        ));
        assert_eq!(
            refused(&|c| c.lookahead.brake_margin = 1.0),
            ConfigError::Fraction { what: "brake margin", value: 1.0 }
        );
        assert!(matches!(refused(&|c| c.dob.bandwidth_rad_s[0] = 1e5), ConfigError::Dob(DobError::Bandwidth { .. })));
        // Only `topp` needs the full model.
        assert_eq!(ControllerConfig { nominal_model: None, ..ok }.validate(), Ok(()));
        let topp = ControllerConfig { mode: Mode::Topp, nominal_model: None, ..ok };
        assert_eq!(topp.validate(), Err(ConfigError::NoModel));
    }

    #[test]
    fn modes_are_named_as_on_the_command_line() {
        for mode in Mode::ALL {
            assert_eq!(mode.to_string().parse::<Mode>(), Ok(mode));
        }
        assert_eq!("pd-dob".parse::<Mode>(), Ok(Mode::PdDob));
        assert!("dob".parse::<Mode>().unwrap_err().contains("unknown controller mode `dob`"));
        let with_dob: Vec<Mode> = Mode::ALL.into_iter().filter(Mode::uses_dob).collect();
        assert_eq!(with_dob, [Mode::PdDob, Mode::Proposed, Mode::Lookahead]);
    }
}
