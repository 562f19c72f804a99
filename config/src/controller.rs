//! `[controller]`: what the controller believes and how it is tuned. One section, read the same
//! way by scarad's configuration and by a scenario; each says which of the keys that only one
//! of them takes may appear ([`ControllerSection::validate_for_daemon`],
//! [`ControllerSection::validate_for_scenario`]).

use crate::{check, non_negative, positive, BadKey};
use scarad_control::{
    ArmModel, ControllerConfig, DobConfig, EstimatorConfig, JointVector, LookaheadConfig, Mode, PdGains, RecoveryGains,
    TwoLink, VelocitySensing, DEFAULT_SPEED_RATIO, MAX_BANDWIDTH_PERIODS,
};
use serde::Deserialize;

/// The `[controller]` section.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSection {
    /// scarad only: `lookahead` (the default), `proposed`, `pd-dob` or `pd` (`topp` needs a
    /// full arm model, which the daemon does not have). A scenario runs every mode.
    #[serde(default)]
    pub mode: Option<Mode>,
    /// scarad only: link lengths (m). A scenario's are its `[arm]`'s.
    #[serde(default)]
    pub link_lengths_m: Option<[f64; 2]>,
    /// Nominal inertias `M̂_ii` (kg m²).
    pub nominal_inertia_kgm2: [f64; 2],
    /// The torque limit the controller works to, `τ_lim` (N m).
    pub torque_limit_nm: [f64; 2],
    /// PD position gains (1/s²).
    pub kp_per_s2: [f64; 2],
    /// PD velocity gains (1/s).
    pub kd_per_s: [f64; 2],
    /// DOB Q-filter cut-offs (rad/s).
    pub dob_bandwidth_rad_s: [f64; 2],
    /// Binomial order of Q.
    #[serde(default = "default_dob_order")]
    pub dob_order: usize,
    /// The cut-off of a low-pass on the encoder difference (rad/s): given, the PD and the
    /// references see the low-passed difference instead of the state estimator's estimate, and
    /// the estimator's keys may not be given.
    #[serde(default)]
    pub velocity_filter_rad_s: Option<[f64; 2]>,
    /// The state estimator's bandwidth while moving (rad/s); by default
    /// [`DEFAULT_SPEED_RATIO`] times the DOB's, at most the PD rate in rad/s.
    #[serde(default)]
    pub estimator_bandwidth_rad_s: Option<[f64; 2]>,
    /// The state estimator's bandwidth while a joint holds still (rad/s); by default
    /// 3 times the PD's natural frequency `√kp` (`HOLDING_BANDWIDTH_PER_PD_POLE`).
    #[serde(default)]
    pub estimator_holding_bandwidth_rad_s: Option<[f64; 2]>,
    /// The bandwidth of the PD's own estimate while moving (rad/s), at most the estimator's;
    /// by default 15 times `√kp` (`FEEDBACK_BANDWIDTH_PER_PD_POLE`).
    #[serde(default)]
    pub estimator_feedback_bandwidth_rad_s: Option<[f64; 2]>,
    /// Half-width of the window around a setpoint at rest in which a stopped joint holds
    /// still (encoder counts).
    #[serde(default)]
    pub hold_window_counts: Option<f64>,
    /// The reading noise the DOB's bandwidth is made for (counts, a standard deviation): noisier
    /// readings, measured as the arm runs, lower the DOB's and the estimator's bandwidths by the
    /// square root of the ratio; by default 1 count (`DEFAULT_REFERENCE_NOISE_COUNTS`).
    #[serde(default)]
    pub estimator_reference_noise_counts: Option<f64>,
    /// Recovery gain on the velocity deficit (1/s).
    pub recovery_kv_per_s: f64,
    /// Recovery gain on the position deficit (1/s²); 0 is the paper's eq. 24.
    pub recovery_kp_per_s2: f64,
    /// `lookahead`: fraction of the torque limit its backward pass keeps in reserve.
    #[serde(default = "LookaheadConfig::default_brake_margin")]
    pub brake_margin: f64,
    /// `lookahead`: bandwidth of the recovery of lost progress (rad/s).
    #[serde(default = "LookaheadConfig::default_progress_bandwidth")]
    pub progress_bandwidth_rad_s: f64,
    /// `lookahead`: fraction of the torque limit the time scaling leaves to the PD.
    #[serde(default = "LookaheadConfig::default_feedback_headroom")]
    pub feedback_headroom: f64,
    /// Scenarios only: relative error of the controller's inertias: `M̂` and the inertias and
    /// masses of the `topp` model are `(1 + e)` times their true values.
    #[serde(default)]
    pub model_inertia_error: Option<f64>,
    /// Scenarios only: relative error of the `topp` model's friction.
    #[serde(default)]
    pub model_friction_error: Option<f64>,
}

fn default_dob_order() -> usize {
    1
}

/// The holding window by default (counts): wider than a good encoder's read noise of a count,
/// narrow enough that a held joint is where it was sent.
pub const DEFAULT_HOLD_WINDOW_COUNTS: f64 = 2.0;

/// The reading noise the DOB's configured bandwidth is made for by default (counts).
pub const DEFAULT_REFERENCE_NOISE_COUNTS: f64 = 1.0;

/// The estimator's holding bandwidth by default, per unit of the PD's natural frequency: fast
/// enough not to slow the PD, slow enough that a count's flip moves the torque by hundredths
/// of a N m.
pub const HOLDING_BANDWIDTH_PER_PD_POLE: f64 = 3.0;

/// The bandwidth of the PD's own estimate by default, per unit of the PD's natural frequency:
/// fifteen times its poles, so that the estimate's lag costs the loop a few degrees of phase,
/// while the estimate the DOB is built on runs three times faster than the DOB.
pub const FEEDBACK_BANDWIDTH_PER_PD_POLE: f64 = 15.0;

/// What a controller is told from outside its section: the rates it runs at (the bus cycle,
/// or a scenario's `[rates]`) and its encoders' resolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    /// PD/DOB rate (Hz).
    pub pd_hz: f64,
    /// Modifier rate (Hz).
    pub modifier_hz: f64,
    /// PD periods before the amplifier applies a command.
    pub actuation_delay_cycles: usize,
    /// The quantum of a joint position reading (rad).
    pub encoder_resolution_rad: [f64; 2],
}

impl ControllerSection {
    /// The mode scarad runs: the configured one, `lookahead` by default.
    pub fn mode(&self) -> Mode {
        self.mode.unwrap_or(Mode::Lookahead)
    }

    /// The relative error of the controller's inertias (0 unless a scenario sets it).
    pub fn inertia_error(&self) -> f64 {
        self.model_inertia_error.unwrap_or(0.0)
    }

    /// The estimator's bandwidths at the PD rate `pd_hz`: as configured, else the defaults,
    /// which never ask for more than the rate gives.
    pub fn estimator(&self, pd_hz: f64) -> EstimatorConfig<2> {
        let fastest = MAX_BANDWIDTH_PERIODS * pd_hz;
        let default = |bandwidth: f64| bandwidth.min(fastest);
        let bandwidth = self
            .estimator_bandwidth_rad_s
            .unwrap_or(self.dob_bandwidth_rad_s.map(|g| default(DEFAULT_SPEED_RATIO * g)));
        let pd_poles = self.kp_per_s2.map(f64::sqrt);
        EstimatorConfig {
            bandwidth_rad_s: JointVector::from(bandwidth),
            holding_bandwidth_rad_s: JointVector::from(
                self.estimator_holding_bandwidth_rad_s
                    .unwrap_or(pd_poles.map(|w| default(HOLDING_BANDWIDTH_PER_PD_POLE * w))),
            ),
            feedback_bandwidth_rad_s: JointVector::from(self.estimator_feedback_bandwidth_rad_s.unwrap_or_else(|| {
                std::array::from_fn(|j| default(FEEDBACK_BANDWIDTH_PER_PD_POLE * pd_poles[j]).min(bandwidth[j]))
            })),
        }
    }

    /// The relative error of the `topp` model's friction (0 unless a scenario sets it).
    pub fn friction_error(&self) -> f64 {
        self.model_friction_error.unwrap_or(0.0)
    }

    /// The controller's configuration: `mode` on an arm of `kinematics`, at `rates`, with the
    /// full model it believes where it has one (`topp` needs it). Values are as validated;
    /// [`scarad_control::Controller::new`] checks what is left.
    pub fn controller_config(
        &self,
        mode: Mode,
        kinematics: TwoLink,
        rates: Rates,
        nominal_model: Option<ArmModel>,
    ) -> ControllerConfig {
        ControllerConfig {
            mode,
            kinematics,
            torque_limit_nm: JointVector::from(self.torque_limit_nm),
            dob: DobConfig {
                nominal_inertia_kgm2: JointVector::from(self.nominal_inertia_kgm2) * (1.0 + self.inertia_error()),
                bandwidth_rad_s: JointVector::from(self.dob_bandwidth_rad_s),
                order: self.dob_order,
            },
            gains: PdGains { kp_per_s2: JointVector::from(self.kp_per_s2), kd_per_s: JointVector::from(self.kd_per_s) },
            velocity: match self.velocity_filter_rad_s {
                Some(cutoff) => VelocitySensing::LowPass { cutoff_rad_s: JointVector::from(cutoff) },
                None => VelocitySensing::Estimator {
                    estimator: self.estimator(rates.pd_hz),
                    hold_window_rad: JointVector::from(rates.encoder_resolution_rad)
                        * self.hold_window_counts.unwrap_or(DEFAULT_HOLD_WINDOW_COUNTS),
                    reference_noise_rad: Some(
                        JointVector::from(rates.encoder_resolution_rad)
                            * self.estimator_reference_noise_counts.unwrap_or(DEFAULT_REFERENCE_NOISE_COUNTS),
                    ),
                },
            },
            recovery: RecoveryGains { kv_per_s: self.recovery_kv_per_s, kp_per_s2: self.recovery_kp_per_s2 },
            lookahead: LookaheadConfig {
                brake_margin: self.brake_margin,
                progress_bandwidth_rad_s: self.progress_bandwidth_rad_s,
                feedback_headroom: self.feedback_headroom,
            },
            nominal_model,
            pd_rate_hz: rates.pd_hz,
            modifier_rate_hz: rates.modifier_hz,
            actuation_delay_cycles: rates.actuation_delay_cycles,
        }
    }

    /// The checks of the keys both files take; the controller's own (rates, DOB, look-ahead
    /// fractions) follow when the caller builds it.
    fn validate_tuning(&self) -> Result<(), BadKey> {
        positive("controller.nominal_inertia_kgm2", &self.nominal_inertia_kgm2)?;
        positive("controller.torque_limit_nm", &self.torque_limit_nm)?;
        positive("controller.kp_per_s2", &self.kp_per_s2)?;
        positive("controller.kd_per_s", &self.kd_per_s)?;
        if let Some(window) = self.hold_window_counts {
            positive("controller.hold_window_counts", &[window])?;
        }
        if let Some(noise) = self.estimator_reference_noise_counts {
            positive("controller.estimator_reference_noise_counts", &[noise])?;
        }
        if let Some(cutoff) = &self.velocity_filter_rad_s {
            positive("controller.velocity_filter_rad_s", cutoff)?;
            for (key, given) in [
                ("controller.estimator_bandwidth_rad_s", self.estimator_bandwidth_rad_s.is_some()),
                ("controller.estimator_holding_bandwidth_rad_s", self.estimator_holding_bandwidth_rad_s.is_some()),
                ("controller.estimator_feedback_bandwidth_rad_s", self.estimator_feedback_bandwidth_rad_s.is_some()),
                ("controller.hold_window_counts", self.hold_window_counts.is_some()),
                ("controller.estimator_reference_noise_counts", self.estimator_reference_noise_counts.is_some()),
            ] {
                check(!given, key, || "is the state estimator's: velocity_filter_rad_s replaces it".into())?;
            }
        }
        for (key, bandwidth) in [
            ("controller.estimator_bandwidth_rad_s", &self.estimator_bandwidth_rad_s),
            ("controller.estimator_holding_bandwidth_rad_s", &self.estimator_holding_bandwidth_rad_s),
            ("controller.estimator_feedback_bandwidth_rad_s", &self.estimator_feedback_bandwidth_rad_s),
        ] {
            if let Some(bandwidth) = bandwidth {
                positive(key, bandwidth)?;
            }
        }
        non_negative("controller.recovery_kv_per_s", self.recovery_kv_per_s)?;
        non_negative("controller.recovery_kp_per_s2", self.recovery_kp_per_s2)
    }

    /// Checks the section as scarad's: its link lengths are given, no model error is.
    pub fn validate_for_daemon(&self) -> Result<(), BadKey> {
        for (key, value) in [
            ("controller.model_inertia_error", self.model_inertia_error),
            ("controller.model_friction_error", self.model_friction_error),
        ] {
            check(value.is_none(), key, || {
                "is a scenario's key: scarad's controller has no true arm to err from".into()
            })?;
        }
        let lengths = self.link_lengths_m.ok_or(("controller.link_lengths_m", "is required".to_string()))?;
        positive("controller.link_lengths_m", &lengths)?;
        self.validate_tuning()
    }

    /// Checks the section as a scenario's: it names no mode (a scenario runs every one; pick
    /// them with `--controller`) and no link lengths (they are `[arm]`'s).
    pub fn validate_for_scenario(&self) -> Result<(), BadKey> {
        check(self.mode.is_none(), "controller.mode", || {
            "is scarad's key: a scenario runs every controller mode (choose with --controller)".into()
        })?;
        check(self.link_lengths_m.is_none(), "controller.link_lengths_m", || {
            "is scarad's key: a scenario's link lengths are its [arm]'s".into()
        })?;
        self.validate_tuning()?;
        for (key, e) in [
            ("controller.model_inertia_error", self.inertia_error()),
            ("controller.model_friction_error", self.friction_error()),
        ] {
            check(e.is_finite() && e > -1.0, key, || format!("must be a relative error above -1, got {e}"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SECTION: &str = "nominal_inertia_kgm2 = [2.28, 0.1]
torque_limit_nm = [115.0, 15.0]
kp_per_s2 = [3600.0, 3600.0]
kd_per_s = [120.0, 120.0]
dob_bandwidth_rad_s = [1000.0, 1000.0]
velocity_filter_rad_s = [2000.0, 2000.0]
recovery_kv_per_s = 40.0
recovery_kp_per_s2 = 0.0
";

    fn section(extra: &str) -> ControllerSection {
        toml::from_str(&format!("{SECTION}{extra}")).unwrap()
    }

    const RATES: Rates =
        Rates { pd_hz: 1000.0, modifier_hz: 1000.0, actuation_delay_cycles: 1, encoder_resolution_rad: [6e-6, 6e-6] };

    #[test]
    fn the_section_maps_key_for_key_onto_the_controllers_configuration() {
        let s = section("dob_order = 2\nbrake_margin = 0.2");
        let kin = TwoLink { l1: 0.45, l2: 0.45 };
        let c = s.controller_config(Mode::Proposed, kin, RATES, None);
        assert_eq!(c.mode, Mode::Proposed);
        assert_eq!(c.kinematics, kin);
        assert_eq!(c.dob.nominal_inertia_kgm2, JointVector::<2>::new(2.28, 0.1));
        assert_eq!(c.dob.order, 2);
        assert_eq!(c.gains.kd_per_s, JointVector::<2>::new(120.0, 120.0));
        assert_eq!(c.lookahead.brake_margin, 0.2);
        assert_eq!(c.lookahead.feedback_headroom, LookaheadConfig::default_feedback_headroom());
        assert_eq!((c.pd_rate_hz, c.modifier_rate_hz, c.actuation_delay_cycles), (1000.0, 1000.0, 1));
        assert!(c.nominal_model.is_none());
    }

    #[test]
    fn the_estimators_defaults_follow_the_dob_the_pd_and_the_rate() {
        let estimating = |extra: &str| -> ControllerSection {
            toml::from_str(&format!("{}{extra}", SECTION.replace("velocity_filter_rad_s = [2000.0, 2000.0]\n", "")))
                .unwrap()
        };
        // At 10 kHz: 3 × the DOB's 1000 rad/s; the PD's own at 15 √kp = 900; holding 3 √kp.
        let e = estimating("").estimator(10_000.0);
        assert_eq!(e.bandwidth_rad_s, JointVector::<2>::repeat(3000.0));
        assert_eq!(e.feedback_bandwidth_rad_s, JointVector::<2>::repeat(900.0));
        assert_eq!(e.holding_bandwidth_rad_s, JointVector::<2>::repeat(180.0));
        // At 1 kHz the estimator takes what the rate gives, and the PD's own never more.
        let stiff = estimating("").estimator(1000.0);
        assert_eq!(stiff.bandwidth_rad_s, JointVector::<2>::repeat(1000.0));
        assert_eq!(stiff.feedback_bandwidth_rad_s, JointVector::<2>::repeat(900.0));
        let e = estimating("estimator_bandwidth_rad_s = [400.0, 2000.0]").estimator(10_000.0);
        assert_eq!(e.feedback_bandwidth_rad_s, JointVector::<2>::new(400.0, 900.0));
        // Given, it is taken as it is, and the controller refuses it above the estimator's.
        let given = estimating("estimator_feedback_bandwidth_rad_s = [3500.0, 100.0]");
        assert!(given.validate_for_scenario().is_ok());
        let c = given.controller_config(Mode::Lookahead, TwoLink { l1: 0.45, l2: 0.45 }, RATES_10K, None);
        assert!(matches!(
            c.validate(),
            Err(scarad_control::ConfigError::Estimator(scarad_control::EstimatorError::FeedbackAboveEstimator {
                joint: 1,
                ..
            }))
        ));
        let refused = estimating("estimator_feedback_bandwidth_rad_s = [-1.0, 100.0]").validate_for_scenario();
        assert_eq!(refused.unwrap_err().0, "controller.estimator_feedback_bandwidth_rad_s");
    }

    const RATES_10K: Rates = Rates { pd_hz: 10_000.0, modifier_hz: 1000.0, actuation_delay_cycles: 0, ..RATES };

    #[test]
    fn a_scenarios_inertia_error_scales_the_nominal_inertias() {
        let s = section("model_inertia_error = 0.5");
        let c = s.controller_config(Mode::Pd, TwoLink { l1: 0.45, l2: 0.45 }, RATES, None);
        assert_eq!(c.dob.nominal_inertia_kgm2, JointVector::<2>::new(2.28 * 1.5, 0.1 * 1.5));
    }

    #[test]
    fn each_file_refuses_the_keys_of_the_other() {
        let daemon = section("link_lengths_m = [0.45, 0.45]\nmode = \"pd\"");
        assert!(daemon.validate_for_daemon().is_ok());
        assert_eq!(daemon.mode(), Mode::Pd);
        assert_eq!(daemon.validate_for_scenario().unwrap_err().0, "controller.mode");
        let with_error = section("link_lengths_m = [0.45, 0.45]\nmodel_friction_error = 0.1");
        assert_eq!(with_error.validate_for_daemon().unwrap_err().0, "controller.model_friction_error");
        assert_eq!(section("").validate_for_daemon().unwrap_err().0, "controller.link_lengths_m");
        assert_eq!(section("").mode(), Mode::Lookahead);
        let scenario = section("model_inertia_error = -0.3");
        assert!(scenario.validate_for_scenario().is_ok());
        assert_eq!(
            section("link_lengths_m = [1.0, 1.0]").validate_for_scenario().unwrap_err().0,
            "controller.link_lengths_m"
        );
    }

    #[test]
    fn unusable_tuning_names_its_key() {
        let bad = section("").clone();
        for (key, edit) in [
            ("controller.kp_per_s2", (|s: &mut ControllerSection| s.kp_per_s2[1] = 0.0) as fn(&mut ControllerSection)),
            ("controller.torque_limit_nm", |s| s.torque_limit_nm[0] = f64::INFINITY),
            ("controller.recovery_kv_per_s", |s| s.recovery_kv_per_s = -1.0),
            ("controller.model_inertia_error", |s| s.model_inertia_error = Some(-1.0)),
        ] {
            let mut s = bad.clone();
            edit(&mut s);
            assert_eq!(s.validate_for_scenario().unwrap_err().0, key);
        }
    }
}
