//! Scenario files (TOML): the true arm, the encoders, the path and its profile, the
//! controller's gains and nominal model, and the rates. Unknown keys, wrong types and invalid
//! values are errors that name the file and the key.

use crate::controller::{ControllerSection, Rates};
use crate::{non_negative, positive, BadKey, FileError, Validated};
use scarad_control::{
    time_optimal, ArmModel, Controller, ControllerConfig, JointVector, LinkParams, Mode, PathMotion, PathSpec,
};
use serde::Deserialize;
use std::path::Path;

/// A scenario as written in its file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name used in reports and file names.
    pub name: String,
    /// The true arm (DESIGN.md §2 by default).
    #[serde(default)]
    pub arm: ArmSection,
    /// The encoders.
    #[serde(default)]
    pub encoder: EncoderSection,
    /// The amplifiers' current loop and torque resolution (ideal by default).
    #[serde(default)]
    pub amplifier: AmplifierSection,
    /// The geometric path (`kind` = line, arc or polyline) and its elbow.
    pub path: PathSpec,
    /// The speed profile along it.
    pub profile: ProfileSection,
    /// The controller under test.
    pub controller: ControllerSection,
    /// Sampling and integration rates.
    pub rates: RatesSection,
    /// How long to simulate.
    pub run: RunSection,
}

/// `[arm]`: the true plant, which the controller does not see.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmSection {
    /// Shoulder link.
    pub link1: LinkParams,
    /// Elbow link.
    pub link2: LinkParams,
    /// Point payload at the tip (kg).
    pub payload_kg: f64,
    /// Coulomb friction smoothing velocity (rad/s).
    pub coulomb_smoothing_rad_s: f64,
    /// The amplifiers' clip (N m).
    pub amplifier_limit_nm: [f64; 2],
    /// Amplitude of each joint's cogging / torque ripple `a sin(n q)` (N m, ≥ 0, at most the
    /// amplifier limit); 0 (the default): none.
    pub ripple_nm: [f64; 2],
    /// Ripple periods per joint revolution `n` (1..=10000; 50 by default, used only where
    /// `ripple_nm` is not 0).
    pub ripple_periods_per_rev: [u32; 2],
    /// Each joint's breakaway (static friction) torque `F_s` (N m): 0 (the default) for none,
    /// else at least the link's `coulomb_nm` and at most the amplifier limit. Friction then
    /// falls from `F_s` to the Coulomb level along a Stribeck curve, smoothed at zero speed by
    /// the same `tanh(q̇ / coulomb_smoothing_rad_s)` as the Coulomb term.
    pub stiction_nm: [f64; 2],
    /// Stribeck velocity `v_st` of `(F_s − F_c) exp(−(q̇/v_st)²)` (rad/s, at least 10 ×
    /// `coulomb_smoothing_rad_s` and at most 10 rad/s; 0.02 by default, used only where
    /// `stiction_nm` is not 0).
    pub stribeck_velocity_rad_s: f64,
}

impl Default for ArmSection {
    fn default() -> Self {
        let arm = ArmModel::cicese();
        ArmSection {
            link1: arm.links[0],
            link2: arm.links[1],
            payload_kg: arm.payload_kg,
            coulomb_smoothing_rad_s: arm.coulomb_smoothing_rad_s,
            amplifier_limit_nm: [115.0, 15.0],
            ripple_nm: [0.0; 2],
            ripple_periods_per_rev: [50; 2],
            stiction_nm: [0.0; 2],
            stribeck_velocity_rad_s: 0.02,
        }
    }
}

/// `[encoder]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EncoderSection {
    /// Counts per joint revolution.
    pub counts_per_rev: u32,
    /// Standard deviation of the zero-mean Gaussian noise on each reading (counts); 0 reads
    /// exactly.
    pub noise_counts: f64,
    /// Half-width of the uniform jitter of the instant each drive latches its position
    /// around the SYNC (µs, 0..=500; in a scenario also at most half the PD period): each
    /// joint's reading is the position at `t + δ`, `δ` uniform on ±this, drawn per joint and
    /// sample from the noise's seed, while the controller assumes the nominal period. 0 (the
    /// default): latched exactly at the SYNC.
    pub latch_jitter_us: f64,
}

impl Default for EncoderSection {
    fn default() -> Self {
        EncoderSection { counts_per_rev: 1 << 20, noise_counts: 0.0, latch_jitter_us: 0.0 }
    }
}

/// `[amplifier]`: what the amplifiers do between the command and the motor's torque. Ideal by
/// default (the torque is the clipped command, at once and continuous).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AmplifierSection {
    /// Bandwidth of the current (torque) loop, a first-order lag `τ̇ = ω (u − τ)` with
    /// `ω = 2π ×` this (Hz, 10..=100000); 0 (the default): ideal, the torque is the command.
    pub current_bandwidth_hz: f64,
    /// Resolution of the torque command (‰ of the rated torque, here the amplifier limit;
    /// (0, 100]): the command is rounded to the nearest multiple, as the RPDO's target torque
    /// 0x6071 in ‰ is. 0 (the default): continuous (offline; on the bus the RPDO's 1 ‰ still
    /// applies).
    pub torque_quantum_permille: f64,
}

impl Default for AmplifierSection {
    fn default() -> Self {
        AmplifierSection { current_bandwidth_hz: 0.0, torque_quantum_permille: 0.0 }
    }
}

impl AmplifierSection {
    /// Checks the values; on failure, the dotted key and what is wrong.
    pub fn validate(&self) -> Result<(), BadKey> {
        let bw = self.current_bandwidth_hz;
        if !(bw == 0.0 || (10.0..=100_000.0).contains(&bw)) {
            return Err((
                "amplifier.current_bandwidth_hz",
                format!("= {bw} Hz, outside the allowed 0 (ideal) or [10, 100000] Hz"),
            ));
        }
        let q = self.torque_quantum_permille;
        if !(q == 0.0 || (q > 0.0 && q <= 100.0)) {
            return Err((
                "amplifier.torque_quantum_permille",
                format!("= {q} ‰, outside the allowed 0 (continuous) or (0, 100] ‰"),
            ));
        }
        Ok(())
    }

    /// The current loop's bandwidth (rad/s), `None` when ideal.
    pub fn current_bandwidth_rad_s(&self) -> Option<f64> {
        (self.current_bandwidth_hz > 0.0).then_some(std::f64::consts::TAU * self.current_bandwidth_hz)
    }
}

impl EncoderSection {
    /// Checks the values for positions sampled at `sample_hz` (`sample` names that period in
    /// the message): the latch jitter stays within half of it. On failure, the dotted key and
    /// what is wrong.
    pub fn validate(&self, sample_hz: f64, sample: &str) -> Result<(), BadKey> {
        if self.counts_per_rev == 0 {
            return Err(("encoder.counts_per_rev", "must be at least 1".into()));
        }
        non_negative("encoder.noise_counts", self.noise_counts)?;
        let j = self.latch_jitter_us;
        if !(0.0..=500.0).contains(&j) {
            return Err(("encoder.latch_jitter_us", format!("= {j} µs, outside the allowed [0, 500] µs")));
        }
        let half_period_us = 0.5e6 / sample_hz;
        if j > half_period_us {
            return Err((
                "encoder.latch_jitter_us",
                format!("= {j} µs, outside the allowed [0, {half_period_us}] µs (half the {sample})"),
            ));
        }
        Ok(())
    }
}

/// `[profile]`: trapezoidal speed profile.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileSection {
    /// Cruise speed (m/s).
    pub speed_m_s: f64,
    /// Acceleration and deceleration (m/s²).
    pub accel_m_s2: f64,
}

/// `[rates]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RatesSection {
    /// PD/DOB rate (Hz).
    pub pd_hz: f64,
    /// Modifier rate (Hz).
    pub modifier_hz: f64,
    /// Longest plant integration step (s).
    #[serde(default = "default_substep")]
    pub plant_substep_s: f64,
    /// PD periods before the amplifier applies a command: 0 here, 1 like a synchronous
    /// RPDO on the bus.
    #[serde(default)]
    pub actuation_delay_cycles: usize,
}

fn default_substep() -> f64 {
    1e-5
}

/// `[run]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// Simulated time from motion start (s).
    pub duration_s: f64,
    /// Every point of the path must keep the elbow this far from 0° and ±180° (degrees).
    #[serde(default = "default_singularity_margin_deg")]
    pub singularity_margin_deg: f64,
}

fn default_singularity_margin_deg() -> f64 {
    5.0
}

impl ArmSection {
    /// The arm model this section describes.
    pub fn model(&self) -> ArmModel {
        ArmModel {
            links: [self.link1, self.link2],
            payload_kg: self.payload_kg,
            coulomb_smoothing_rad_s: self.coulomb_smoothing_rad_s,
        }
    }

    /// Checks the values; on failure, the dotted key and what is wrong.
    pub fn validate(&self) -> Result<(), BadKey> {
        for (name, link) in [("arm.link1", &self.link1), ("arm.link2", &self.link2)] {
            positive(name, &[link.length_m, link.mass_kg, link.inertia_kgm2])
                .map_err(|(_, m)| (name, format!("length_m, mass_kg and inertia_kgm2 {m}")))?;
            for v in [link.com_m, link.viscous_nms_per_rad, link.coulomb_nm] {
                non_negative(name, v)
                    .map_err(|(_, m)| (name, format!("com_m, viscous_nms_per_rad and coulomb_nm {m}")))?;
            }
        }
        non_negative("arm.payload_kg", self.payload_kg)?;
        positive("arm.coulomb_smoothing_rad_s", &[self.coulomb_smoothing_rad_s])?;
        positive("arm.amplifier_limit_nm", &self.amplifier_limit_nm)?;
        let limit = self.amplifier_limit_nm;
        for j in 0..2 {
            let a = self.ripple_nm[j];
            if !(0.0..=limit[j]).contains(&a) {
                return Err(("arm.ripple_nm", format!("[{j}] = {a} N m, outside the allowed [0, {}] N m", limit[j])));
            }
            let n = self.ripple_periods_per_rev[j];
            if !(1..=10_000).contains(&n) {
                return Err(("arm.ripple_periods_per_rev", format!("[{j}] = {n}, outside the allowed [1, 10000]")));
            }
            let (s, c) = (self.stiction_nm[j], [self.link1, self.link2][j].coulomb_nm);
            if !(s == 0.0 || (c..=limit[j]).contains(&s)) {
                return Err((
                    "arm.stiction_nm",
                    format!("[{j}] = {s} N m, outside the allowed 0 (none) or [{c}, {}] N m (Coulomb to the amplifier limit)", limit[j]),
                ));
            }
        }
        let (v, min) = (self.stribeck_velocity_rad_s, 10.0 * self.coulomb_smoothing_rad_s);
        let used = self.stiction_nm.iter().any(|s| *s > 0.0);
        if !(v.is_finite() && v > 0.0) || used && !(min..=10.0).contains(&v) {
            return Err((
                "arm.stribeck_velocity_rad_s",
                format!("= {v} rad/s, outside the allowed [{min}, 10] rad/s (from 10 × coulomb_smoothing_rad_s)"),
            ));
        }
        Ok(())
    }
}

impl Scenario {
    /// Reads, parses and validates a scenario file.
    pub fn load(file: &Path) -> Result<Scenario, FileError> {
        crate::load(file)
    }

    /// Parses and validates scenario text; `file` names it in errors.
    pub fn parse(text: &str, file: &Path) -> Result<Scenario, FileError> {
        crate::parse(text, file)
    }

    /// The same scenario at other rates (`None` keeps the file's), validated again. Errors
    /// name the keys as if they were in the file.
    pub fn with_rates(
        mut self,
        pd_hz: Option<f64>,
        modifier_hz: Option<f64>,
        actuation_delay_cycles: Option<usize>,
    ) -> Result<Scenario, FileError> {
        self.rates.actuation_delay_cycles = actuation_delay_cycles.unwrap_or(self.rates.actuation_delay_cycles);
        self.rates.pd_hz = pd_hz.unwrap_or(self.rates.pd_hz);
        self.rates.modifier_hz = modifier_hz.unwrap_or(self.rates.modifier_hz);
        self.rates.plant_substep_s = self.rates.plant_substep_s.min(0.1 / self.rates.pd_hz);
        self.validate().map_err(|bad| FileError::invalid(Path::new("(command line)"), bad))?;
        Ok(self)
    }

    /// The true arm.
    pub fn arm_model(&self) -> ArmModel {
        self.arm.model()
    }

    /// The geometric path.
    pub fn path(&self) -> scarad_control::Path {
        self.path.build().expect("validated when loaded")
    }

    /// The path motion as `mode` plans it.
    pub fn plan(&self, mode: Mode) -> PathMotion {
        self.try_plan(mode).expect("validated when loaded")
    }

    fn try_plan(&self, mode: Mode) -> Result<PathMotion, String> {
        let path = self.path.build().map_err(|e| e.to_string())?;
        PathMotion::plan(
            &self.controller_config(mode),
            path,
            self.path.elbow,
            self.profile.speed_m_s,
            self.profile.accel_m_s2,
        )
        .map_err(|e| e.to_string())
    }

    /// The physical limit: the time-optimal traversal of the path by the true arm within the
    /// amplifier limits at the profile's cruise speed, with no friction in the bound
    /// (DESIGN.md §2) (s).
    pub fn t_opt_s(&self) -> f64 {
        let model = self.arm_model().without_friction();
        time_optimal(
            &self.path(),
            &model,
            self.path.elbow,
            &JointVector::from(self.arm.amplifier_limit_nm),
            self.profile.speed_m_s,
        )
        .expect("validated when loaded")
        .duration_s
    }

    /// The full model the controller believes: the `[arm]` links without the payload, with
    /// the configured model errors.
    pub fn nominal_model(&self) -> ArmModel {
        let (inertia_error, friction_error) = (self.controller.inertia_error(), self.controller.friction_error());
        let mut model = ArmModel { payload_kg: 0.0, ..self.arm_model() };
        for link in &mut model.links {
            link.mass_kg *= 1.0 + inertia_error;
            link.inertia_kgm2 *= 1.0 + inertia_error;
            link.viscous_nms_per_rad *= 1.0 + friction_error;
            link.coulomb_nm *= 1.0 + friction_error;
        }
        model
    }

    /// The controller configuration for `mode`.
    pub fn controller_config(&self, mode: Mode) -> ControllerConfig {
        let rates = Rates {
            pd_hz: self.rates.pd_hz,
            modifier_hz: self.rates.modifier_hz,
            actuation_delay_cycles: self.rates.actuation_delay_cycles,
            encoder_resolution_rad: [std::f64::consts::TAU / f64::from(self.encoder.counts_per_rev); 2],
        };
        self.controller.controller_config(mode, self.arm_model().kinematics(), rates, Some(self.nominal_model()))
    }

    /// The joint configuration at the path's start (rad).
    pub fn start_configuration(&self) -> JointVector<2> {
        self.arm_model().kinematics().inverse(&self.path().start(), self.path.elbow).expect("validated when loaded")
    }

    /// Every millimetre of the path must be reachable on the chosen elbow and keep clear of
    /// the singularities.
    fn check_path_reachable(&self, path: &scarad_control::Path) -> Result<(), BadKey> {
        let kin = self.arm_model().kinematics();
        let margin = self.run.singularity_margin_deg.to_radians();
        let steps = (path.length_m() / 1e-3).ceil() as usize;
        for k in 0..=steps {
            let s = path.length_m() * k as f64 / steps as f64;
            kin.inverse(&path.at(s).position, self.path.elbow)
                .and_then(|q| kin.check_away_from_singularity(&q, margin))
                .map_err(|e| ("path", format!("at {s:.3} m along the path: {e}")))?;
        }
        Ok(())
    }
}

impl Validated for Scenario {
    fn validate(&self) -> Result<(), BadKey> {
        self.arm.validate()?;
        self.encoder.validate(self.rates.pd_hz, "PD period")?;
        self.amplifier.validate()?;
        let c = &self.controller;
        c.validate_for_scenario()?;
        if (0..2).any(|j| c.torque_limit_nm[j] > self.arm.amplifier_limit_nm[j]) {
            return Err((
                "controller.torque_limit_nm",
                format!(
                    "{:?} exceeds the amplifier limit {:?}: the DOB would no longer see the applied torque",
                    c.torque_limit_nm, self.arm.amplifier_limit_nm
                ),
            ));
        }
        positive("rates.plant_substep_s", &[self.rates.plant_substep_s])?;
        if self.rates.plant_substep_s > 0.1 / self.rates.pd_hz {
            return Err(("rates.plant_substep_s", "must be at most a tenth of the PD period".into()));
        }
        positive("run.duration_s", &[self.run.duration_s])?;
        // Rates, gains, DOB: the controller's own checks, reported against [controller]/[rates].
        Controller::new(self.controller_config(Mode::Proposed), JointVector::<2>::new(0.0, 1.0)).map_err(|e| {
            let key = match e {
                scarad_control::ConfigError::Rates { .. } => "rates",
                _ => "controller",
            };
            (key, e.to_string())
        })?;
        let path = self.path.build().map_err(|e| ("path", e.to_string()))?;
        positive("run.singularity_margin_deg", &[self.run.singularity_margin_deg])?;
        self.check_path_reachable(&path)?;
        for mode in Mode::ALL {
            self.try_plan(mode).map_err(|e| ("profile", format!("{mode}: {e}")))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_line() -> String {
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/paper-line.toml")).unwrap()
    }

    fn error_of(text: &str) -> String {
        Scenario::parse(text, Path::new("bad.toml")).unwrap_err().to_string()
    }

    #[test]
    fn the_shipped_scenario_loads() {
        let s = Scenario::parse(&paper_line(), Path::new("paper-line.toml")).unwrap();
        assert_eq!(s.name, "paper-line");
        assert!((s.path().end() - scarad_control::Cartesian::new(0.5756, -0.3805)).norm() < 1e-3);
    }

    #[test]
    fn an_unknown_key_is_named() {
        let text = paper_line().replace("[profile]", "[profile]\nsped_m_s = 3.0");
        let e = error_of(&text);
        assert!(e.contains("bad.toml") && e.contains("sped_m_s"), "{e}");
    }

    #[test]
    fn a_missing_key_is_named() {
        let text: String = paper_line().lines().filter(|l| !l.starts_with("accel_m_s2")).collect::<Vec<_>>().join("\n");
        let e = error_of(&text);
        assert!(e.contains("accel_m_s2"), "{e}");
    }

    #[test]
    fn a_wrong_type_is_named() {
        let text = paper_line().replace("elbow = \"up\"", "elbow = \"sideways\"");
        let e = error_of(&text);
        assert!(e.contains("sideways") && e.contains("elbow"), "{e}");
    }

    #[test]
    fn invalid_values_name_their_key() {
        let cases = [
            ("length_m = 0.8", "length_m = 1.8", "path"),
            ("pd_hz = 10000.0", "pd_hz = 9500.0", "rates"),
            ("kd_per_s = [", "kd_per_s = [-1.0, ", "controller.kd_per_s"),
            ("torque_limit_nm = [115.0, 15.0]", "torque_limit_nm = [150.0, 15.0]", "controller.torque_limit_nm"),
            ("duration_s = 1.0", "duration_s = -1.0", "run.duration_s"),
            ("ripple_nm = [0.0, 0.0]", "ripple_nm = [-0.1, 0.0]", "arm.ripple_nm"),
            ("ripple_nm = [0.0, 0.0]", "ripple_nm = [0.0, 16.0]", "arm.ripple_nm"),
            ("ripple_periods_per_rev = [50, 50]", "ripple_periods_per_rev = [0, 50]", "arm.ripple_periods_per_rev"),
            ("stiction_nm = [0.0, 0.0]", "stiction_nm = [7.0, 0.0]", "arm.stiction_nm"),
            ("stiction_nm = [0.0, 0.0]", "stiction_nm = [0.0, 16.0]", "arm.stiction_nm"),
            ("latch_jitter_us = 0.0", "latch_jitter_us = -1.0", "encoder.latch_jitter_us"),
            ("latch_jitter_us = 0.0", "latch_jitter_us = 60.0", "encoder.latch_jitter_us"),
            ("current_bandwidth_hz = 0.0", "current_bandwidth_hz = 5.0", "amplifier.current_bandwidth_hz"),
            ("torque_quantum_permille = 0.0", "torque_quantum_permille = 101.0", "amplifier.torque_quantum_permille"),
        ];
        for (from, to, key) in cases {
            let text = paper_line();
            assert!(text.contains(from), "fixture lacks {from}");
            let e = error_of(&text.replacen(from, to, 1));
            assert!(e.contains(&format!("`{key}`")), "{to}: {e}");
            if key.starts_with("arm.r") || key.starts_with("arm.s") || key.contains("latch") || key.starts_with("amp") {
                assert!(e.contains("outside the allowed"), "{to}: the range is named: {e}");
            }
        }
    }

    #[test]
    fn the_stribeck_velocity_is_checked_where_there_is_stiction() {
        let text = paper_line().replace("stribeck_velocity_rad_s = 0.02", "stribeck_velocity_rad_s = 0.005");
        assert!(Scenario::parse(&text, Path::new("ok.toml")).is_ok(), "unused without stiction");
        let e = error_of(&text.replace("stiction_nm = [0.0, 0.0]", "stiction_nm = [8.0, 2.0]"));
        assert!(e.contains("`arm.stribeck_velocity_rad_s`") && e.contains("[0.01, 10] rad/s"), "{e}");
        let e = error_of(&paper_line().replace("stribeck_velocity_rad_s = 0.02", "stribeck_velocity_rad_s = -1.0"));
        assert!(e.contains("`arm.stribeck_velocity_rad_s`"), "{e}");
    }

    #[test]
    fn the_realism_options_are_off_by_default_and_on_in_paper_line_real() {
        let s = Scenario::parse(&paper_line(), Path::new("paper-line.toml")).unwrap();
        assert_eq!((s.arm.ripple_nm, s.arm.stiction_nm), ([0.0; 2], [0.0; 2]));
        assert_eq!((s.encoder.latch_jitter_us, s.amplifier.current_bandwidth_rad_s()), (0.0, None));
        let real =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/paper-line-real.toml")).unwrap();
        let r = Scenario::parse(&real, Path::new("paper-line-real.toml")).unwrap();
        assert!(r.arm.ripple_nm[0] > 0.0 && r.arm.stiction_nm[1] > r.arm.link2.coulomb_nm);
        assert!(r.encoder.latch_jitter_us > 0.0 && r.encoder.noise_counts > 0.0);
        assert!(r.amplifier.current_bandwidth_hz > 0.0 && r.amplifier.torque_quantum_permille > 0.0);
        assert_eq!((r.rates.pd_hz, r.rates.actuation_delay_cycles), (1000.0, 1));
    }

    #[test]
    fn a_path_outside_the_workspace_says_where() {
        let e = error_of(&paper_line().replacen("start_m = [0.4, 0.4]", "start_m = [0.9, 0.4]", 1));
        assert!(e.contains("outside the workspace") && e.contains("m along the path"), "{e}");
    }
}
