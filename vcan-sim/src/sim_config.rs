//! `vcan-sim --config FILE`: the simulated arm and its drives (TOML). Every key has a default
//! (DESIGN.md §2's arm at paper-line's start, drives 1 and 2); unknown keys and unusable values
//! are errors naming the file and the key.

use scarad_config::{ArmSection, BadKey, EncoderSection, FileError, Validated};
use scarad_control::Elbow;
use serde::Deserialize;
use std::path::Path;

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// The true arm and its amplifiers' hardware clip.
    pub arm: ArmSection,
    /// The joint encoders.
    pub encoder: EncoderSection,
    /// The two drives.
    pub drives: DrivesSection,
    /// Where the arm stands at power-on.
    pub start: StartSection,
    /// Time base.
    pub time: TimeSection,
    /// Seed of the random drops and delays of fault injection, and of the encoder noise.
    pub seed: u64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            arm: ArmSection::default(),
            encoder: EncoderSection::default(),
            drives: DrivesSection::default(),
            start: StartSection::default(),
            time: TimeSection::default(),
            seed: 1,
        }
    }
}

/// `[drives]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DrivesSection {
    /// Node ids of the joint 1 and joint 2 drives.
    pub nodes: [u8; 2],
    /// Fault if no RPDO for this long while enabled (ms, wall clock).
    pub rpdo_timeout_ms: u64,
    /// Fault if this many SYNCs pass without an RPDO while enabled.
    pub rpdo_timeout_syncs: u32,
    /// Velocity damping of each drive's quick-stop brake (N m s/rad).
    pub quick_stop_damping_nms: [f64; 2],
}

impl Default for DrivesSection {
    fn default() -> Self {
        DrivesSection {
            nodes: [1, 2],
            rpdo_timeout_ms: 100,
            rpdo_timeout_syncs: 10,
            quick_stop_damping_nms: [60.0, 4.0],
        }
    }
}

/// `[start]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StartSection {
    /// Tip position at power-on (m).
    pub position_m: [f64; 2],
    /// Elbow at power-on.
    pub elbow: Elbow,
}

impl Default for StartSection {
    fn default() -> Self {
        StartSection { position_m: [0.4, 0.4], elbow: Elbow::Up }
    }
}

/// `[time]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimeSection {
    /// In lockstep, the plant advances one cycle of this rate per SYNC (Hz).
    pub cycle_hz: f64,
    /// Longest plant integration step (s).
    pub plant_substep_s: f64,
}

impl Default for TimeSection {
    fn default() -> Self {
        TimeSection { cycle_hz: 1000.0, plant_substep_s: 1e-5 }
    }
}

impl SimConfig {
    /// Reads and checks a configuration file.
    pub fn load(file: &Path) -> Result<SimConfig, FileError> {
        scarad_config::load(file)
    }
}

impl Validated for SimConfig {
    fn validate(&self) -> Result<(), BadKey> {
        if self.drives.nodes.iter().any(|&n| !(1..=127).contains(&n)) || self.drives.nodes[0] == self.drives.nodes[1] {
            return Err((
                "drives.nodes",
                format!("must be two different node ids in 1..=127, got {:?}", self.drives.nodes),
            ));
        }
        if self.drives.rpdo_timeout_ms == 0 || self.drives.rpdo_timeout_syncs == 0 {
            return Err(("drives", "rpdo_timeout_ms and rpdo_timeout_syncs must be positive".into()));
        }
        if !self.drives.quick_stop_damping_nms.iter().all(|d| d.is_finite() && *d > 0.0) {
            return Err(("drives.quick_stop_damping_nms", "must be positive".into()));
        }
        if !(self.time.cycle_hz.is_finite() && self.time.cycle_hz > 0.0) {
            return Err(("time.cycle_hz", format!("must be positive, got {}", self.time.cycle_hz)));
        }
        if !(self.time.plant_substep_s > 0.0 && self.time.plant_substep_s <= 0.1 / self.time.cycle_hz) {
            return Err(("time.plant_substep_s", "must be positive and at most a tenth of the cycle".into()));
        }
        self.arm.validate()?;
        self.encoder.validate()?;
        self.arm
            .model()
            .kinematics()
            .inverse(&scarad_control::Cartesian::from(self.start.position_m), self.start.elbow)
            .map_err(|e| ("start.position_m", e.to_string()))?;
        Ok(())
    }
}
