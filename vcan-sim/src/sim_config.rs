//! `vcan-sim --config FILE`: the simulated arm and its drives (TOML). Every key has a default
//! (DESIGN.md §2's arm at paper-line's start, drives 1 and 2); unknown keys and unusable values
//! are errors naming the file and the key.

use crate::drive::od::DriveDescription;
use scarad_config::{AmplifierSection, ArmSection, BadKey, EncoderSection, FileError, Validated};
use scarad_control::Elbow;
use scarad_drivers::canopen::eds::Eds;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// The true arm and its amplifiers' hardware clip.
    pub arm: ArmSection,
    /// The joint encoders (with `latch_jitter_us`, each drive latches its position off the SYNC).
    pub encoder: EncoderSection,
    /// The amplifiers' current loop and torque resolution (ideal by default; the RPDO's 1 ‰
    /// target torque applies in any case).
    pub amplifier: AmplifierSection,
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
            amplifier: AmplifierSection::default(),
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
    /// Fault if no RPDO for this long while enabled (ms, wall clock; in lockstep at least
    /// `sim::LOCKSTEP_MIN_RPDO_TIMEOUT_MS`, a backstop beside the SYNC count).
    pub rpdo_timeout_ms: u64,
    /// Fault if this many SYNCs pass without an RPDO while enabled.
    pub rpdo_timeout_syncs: u32,
    /// Gain of each drive's velocity loop, which stops the joint on a quick stop or a fault
    /// reaction (N m s/rad).
    pub quick_stop_damping_nms: [f64; 2],
    /// Each drive's quick stop deceleration 0x6085 at power-on (rad/s²; the master may write
    /// another).
    pub quick_stop_deceleration_rad_s2: [f64; 2],
    /// Holding torque of each joint's brake (N m); 0: no brake.
    pub brake_torque_nm: [f64; 2],
    /// Each brake's mechanical delay from the command to engage until it grips (ms).
    pub brake_engage_ms: [u64; 2],
    /// Each brake's mechanical delay from the command to release until the joint is free (ms).
    pub brake_release_ms: [u64; 2],
    /// Each drive's electronic data sheet (CiA 306 EDS), which its object dictionary is built
    /// from (relative paths from the configuration file's directory); by default vcan-sim's own
    /// drive, `examples/eds/vcan-sim-drive.eds`.
    pub eds: Option<[PathBuf; 2]>,
    /// The drives the data sheets describe, read with the file.
    #[serde(skip)]
    pub descriptions: Option<[Arc<DriveDescription>; 2]>,
    /// Motor revolutions per joint revolution behind each drive (1: a direct drive). The
    /// motor encoder's counts per revolution are `encoder.counts_per_rev` divided by it, so
    /// that a joint revolution counts as the plant's encoder does; a drive's torque in ‰ is of
    /// its motor's rated torque, times this at the joint.
    pub gear_ratio: [f64; 2],
    /// Each motor's rated torque 0x6076 at power-on (N m, at the motor); by default the
    /// amplifier's limit at the joint divided by the gear ratio. A drive whose data sheet has
    /// 0x6076 read-only keeps it: the master must read it.
    pub motor_rated_torque_nm: Option<[f64; 2]>,
    /// Incremental encoders: each drive's position actual 0x6064 at power-on and after an NMT
    /// reset of the node (counts), whatever the joint's angle, until homing references it. By
    /// default absolute encoders, reading the joint's counts.
    pub power_on_counts: Option<[i32; 2]>,
    /// With `power_on_counts`: which joints' encoders are incremental (the others stay
    /// absolute). By default both.
    pub incremental: [bool; 2],
    /// Each joint's home switch, a positive one: active at joint angles at and above this
    /// (rad), read by the drive's homing methods 3 and 4 and in 0x60FD bit 2. By default none.
    pub home_switch_rad: Option<[f64; 2]>,
    /// Where each motor encoder's index pulse is, once a motor revolution: at the joint counts
    /// congruent to this modulo the counts of a motor revolution (`encoder.counts_per_rev /
    /// gear_ratio`), which it must be below.
    pub index_phase_counts: [u32; 2],
    /// Stiffness of each drive's position loop in homing mode (N m/rad at the joint), damped by
    /// its velocity loop (`quick_stop_damping_nms`). Stiff enough to push the joint through
    /// its friction onto the index pulse's count.
    pub homing_stiffness_nm_per_rad: [f64; 2],
}

impl Default for DrivesSection {
    fn default() -> Self {
        DrivesSection {
            nodes: [1, 2],
            rpdo_timeout_ms: 100,
            rpdo_timeout_syncs: 10,
            quick_stop_damping_nms: [60.0, 4.0],
            quick_stop_deceleration_rad_s2: [200.0, 200.0],
            brake_torque_nm: [0.0, 0.0],
            brake_engage_ms: [25, 25],
            brake_release_ms: [50, 50],
            eds: None,
            descriptions: None,
            gear_ratio: [1.0, 1.0],
            motor_rated_torque_nm: None,
            power_on_counts: None,
            incremental: [true, true],
            home_switch_rad: None,
            index_phase_counts: [0, 0],
            homing_stiffness_nm_per_rad: [1e5, 2e4],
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
    /// Reads and checks a configuration file, with the data sheets it names.
    pub fn load(file: &Path) -> Result<SimConfig, FileError> {
        let config: SimConfig = scarad_config::load(file)?;
        config.with_datasheets(file, "drives.eds")
    }

    /// This configuration of `file` with the data sheets `drives.eds` names (errors name
    /// `key`, where the file names them), each checked to describe a drive vcan-sim emulates.
    pub fn with_datasheets(mut self, file: &Path, key: &'static str) -> Result<SimConfig, FileError> {
        let Some(paths) = &self.drives.eds else { return Ok(self) };
        let directory = file.parent().unwrap_or(Path::new(""));
        let mut descriptions = Vec::with_capacity(2);
        for (j, path) in paths.iter().enumerate() {
            let path = directory.join(path);
            let description = Eds::load(&path)
                .and_then(|eds| DriveDescription::new(eds).map_err(|why| format!("{}: {why}", path.display())))
                .map_err(|why| FileError::invalid(file, (key, format!("[{j}] {why}"))))?;
            descriptions.push(Arc::new(description));
        }
        let [first, second] = <[_; 2]>::try_from(descriptions).expect("two drives");
        self.drives.descriptions = Some([first, second]);
        Ok(self)
    }

    /// Each drive's description: its data sheet's, or vcan-sim's own drive.
    pub fn drive_descriptions(&self) -> [Arc<DriveDescription>; 2] {
        self.drives.descriptions.clone().unwrap_or_else(|| {
            let builtin = Arc::new(DriveDescription::builtin());
            [builtin.clone(), builtin]
        })
    }

    /// Each motor's rated torque (N m at the motor): as configured, or the amplifier's limit
    /// at the joint through the gear.
    pub fn motor_rated_torque_nm(&self) -> [f64; 2] {
        let limit = self.arm.amplifier_limit_nm;
        self.drives.motor_rated_torque_nm.unwrap_or(std::array::from_fn(|j| limit[j] / self.drives.gear_ratio[j]))
    }
}

impl SimConfig {
    // The homing keys of `[drives]` (after the gear ratio, which the index phase depends on).
    fn validate_homing(&self) -> Result<(), BadKey> {
        let d = &self.drives;
        if let Some(edge) = d.home_switch_rad {
            if !edge.iter().all(|e| e.is_finite()) {
                return Err(("drives.home_switch_rad", format!("{edge:?} must be finite joint angles")));
            }
        }
        for (j, (phase, gear)) in d.index_phase_counts.iter().zip(d.gear_ratio).enumerate() {
            let motor_counts = f64::from(self.encoder.counts_per_rev) / gear;
            if f64::from(*phase) >= motor_counts {
                return Err((
                    "drives.index_phase_counts",
                    format!("[{j}] = {phase} must be below the {motor_counts} counts of a motor revolution"),
                ));
            }
        }
        if !d.homing_stiffness_nm_per_rad.iter().all(|k| k.is_finite() && *k > 0.0) {
            return Err(("drives.homing_stiffness_nm_per_rad", "must be positive".into()));
        }
        Ok(())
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
        if !self.drives.quick_stop_deceleration_rad_s2.iter().all(|a| a.is_finite() && *a > 0.0) {
            return Err(("drives.quick_stop_deceleration_rad_s2", "must be positive".into()));
        }
        if !self.drives.brake_torque_nm.iter().all(|t| t.is_finite() && *t >= 0.0) {
            return Err(("drives.brake_torque_nm", "must be zero (no brake) or positive".into()));
        }
        for (j, gear) in self.drives.gear_ratio.iter().enumerate() {
            let motor_counts = f64::from(self.encoder.counts_per_rev) / gear;
            if !(gear.is_finite() && *gear >= 1.0 && motor_counts.fract() == 0.0) {
                return Err((
                    "drives.gear_ratio",
                    format!(
                        "[{j}] = {gear} must be at least 1 and divide encoder.counts_per_rev = {} (the motor \
                         encoder's counts per revolution)",
                        self.encoder.counts_per_rev
                    ),
                ));
            }
        }
        if let Some(rated) = self.drives.motor_rated_torque_nm {
            if !rated.iter().all(|t| t.is_finite() && *t >= 1e-3 && *t <= f64::from(u32::MAX) * 1e-3) {
                return Err(("drives.motor_rated_torque_nm", format!("{rated:?} must be in [0.001, 4294967.295] N m")));
            }
        }
        self.validate_homing()?;
        if !(self.time.cycle_hz.is_finite() && self.time.cycle_hz > 0.0) {
            return Err(("time.cycle_hz", format!("must be positive, got {}", self.time.cycle_hz)));
        }
        if !(self.time.plant_substep_s > 0.0 && self.time.plant_substep_s <= 0.1 / self.time.cycle_hz) {
            return Err(("time.plant_substep_s", "must be positive and at most a tenth of the cycle".into()));
        }
        self.arm.validate()?;
        self.encoder.validate(self.time.cycle_hz, "cycle")?;
        self.amplifier.validate()?;
        self.arm
            .model()
            .kinematics()
            .inverse(&scarad_control::Cartesian::from(self.start.position_m), self.start.elbow)
            .map_err(|e| ("start.position_m", e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SimConfig, FileError> {
        scarad_config::parse(text, Path::new("sim.toml"))
    }

    #[test]
    fn the_plant_options_are_off_by_default_and_checked() {
        let c = parse("").unwrap();
        assert_eq!(c.encoder.latch_jitter_us, 0.0);
        assert_eq!(c.amplifier.current_bandwidth_rad_s(), None);
        assert_eq!(c.arm.stiction_nm, [0.0; 2]);
        let c = parse("[encoder]\nlatch_jitter_us = 20.0\n[amplifier]\ncurrent_bandwidth_hz = 1500.0\ntorque_quantum_permille = 1.0\n[arm]\nripple_nm = [0.3, 0.04]\nstiction_nm = [8.6, 2.08]\n").unwrap();
        assert_eq!(c.amplifier.torque_quantum_permille, 1.0);
        for (text, key) in [
            ("[encoder]\nlatch_jitter_us = 600.0", "encoder.latch_jitter_us"),
            (
                "[time]\ncycle_hz = 10000.0\nplant_substep_s = 1e-5\n[encoder]\nlatch_jitter_us = 60.0",
                "encoder.latch_jitter_us",
            ),
            ("[amplifier]\ncurrent_bandwidth_hz = 1.0", "amplifier.current_bandwidth_hz"),
            ("[amplifier]\ntorque_quantum_permille = -1.0", "amplifier.torque_quantum_permille"),
            ("[arm]\nstiction_nm = [1.0, 0.0]", "arm.stiction_nm"),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(&format!("`{key}`")) && e.contains("outside the allowed"), "{text}: {e}");
        }
    }

    #[test]
    fn the_homing_keys_are_off_by_default_and_bad_values_are_refused_naming_the_key() {
        let c = parse("").unwrap();
        assert_eq!((c.drives.power_on_counts, c.drives.home_switch_rad), (None, None));
        assert_eq!(c.drives.index_phase_counts, [0, 0]);
        let c =
            parse("[drives]\npower_on_counts = [-5, 7]\nhome_switch_rad = [0.5, -1.0]\nindex_phase_counts = [3, 4]\n")
                .unwrap();
        assert_eq!((c.drives.power_on_counts, c.drives.home_switch_rad), (Some([-5, 7]), Some([0.5, -1.0])));
        assert_eq!(c.drives.incremental, [true, true], "both, unless said");
        let c = parse("[drives]\npower_on_counts = [0, 7]\nincremental = [false, true]\n").unwrap();
        assert_eq!(c.drives.incremental, [false, true]);
        for (drives, key, why) in [
            ("home_switch_rad = [nan, 0.0]", "drives.home_switch_rad", "finite"),
            ("home_switch_rad = [0.0, inf]", "drives.home_switch_rad", "finite"),
            ("index_phase_counts = [0, 1048576]", "drives.index_phase_counts", "[1] = 1048576 must be below"),
            ("gear_ratio = [8.0, 1.0]\nindex_phase_counts = [131072, 0]", "drives.index_phase_counts", "[0]"),
            ("homing_stiffness_nm_per_rad = [0.0, 1.0]", "drives.homing_stiffness_nm_per_rad", "positive"),
        ] {
            let e = parse(&format!("[drives]\n{drives}\n")).unwrap_err().to_string();
            assert!(e.contains(&format!("`{key}`")) && e.contains(why), "{drives}: {e}");
        }
        let e = parse("[drives]\npower_on_counts = [0, 2147483648]\n").unwrap_err().to_string();
        assert!(e.contains("power_on_counts"), "{e}");
    }

    #[test]
    fn each_drive_may_be_built_from_its_own_data_sheet_behind_its_own_gear() {
        let dir = tempfile::tempdir().unwrap();
        let eds = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/eds");
        for name in ["vcan-sim-drive.eds", "example-geared-cst-drive.eds"] {
            std::fs::copy(eds.join(name), dir.path().join(name)).unwrap();
        }
        let file = dir.path().join("sim.toml");
        let write = |drives: &str| std::fs::write(&file, format!("[drives]\n{drives}\n")).unwrap();
        write("eds = [\"vcan-sim-drive.eds\", \"example-geared-cst-drive.eds\"]\ngear_ratio = [1.0, 8.0]");
        let c = SimConfig::load(&file).unwrap();
        let [first, second] = c.drive_descriptions();
        assert!(!Arc::ptr_eq(&first, &second));
        assert_eq!(c.motor_rated_torque_nm(), [115.0, 15.0 / 8.0]);
        // Refused, naming the key: a data sheet that is not there or is not a drive vcan-sim
        // emulates, a gear that is none or does not divide the encoder's counts.
        std::fs::write(dir.path().join("broken.eds"), "[1000]\nParameterName=Device type\n").unwrap();
        for (drives, key, why) in [
            ("eds = [\"vcan-sim-drive.eds\", \"none.eds\"]", "drives.eds", "[1] "),
            ("eds = [\"broken.eds\", \"vcan-sim-drive.eds\"]", "drives.eds", "[0] "),
            ("gear_ratio = [1.0, 0.5]", "drives.gear_ratio", "[1] = 0.5 must be at least 1"),
            ("gear_ratio = [3.0, 1.0]", "drives.gear_ratio", "divide encoder.counts_per_rev"),
            ("gear_ratio = [1.0, nan]", "drives.gear_ratio", "[1] = NaN"),
            ("motor_rated_torque_nm = [0.0, 1.0]", "drives.motor_rated_torque_nm", "must be in"),
        ] {
            write(drives);
            let e = SimConfig::load(&file).unwrap_err().to_string();
            assert!(e.contains(&format!("`{key}`: ")) && e.contains(why), "{drives}: {e}");
        }
    }
}
