//! `scarad --config FILE`: the daemon's configuration (TOML). Every key is checked; a wrong,
//! unknown or missing key is an error naming the key and the file, and nothing starts.

pub use scarad_config::FileError as ConfigError;
use scarad_config::{check, positive, BadKey, ControllerSection, Rates, Validated};
use scarad_control::{ControllerConfig, JointVector, TwoLink};
use scarad_drivers::canopen::NodeId;
use scarad_drivers::cia402::{Direction, DriveConfig, MasterHeartbeat, PositionScale, RpdoTransmission, TorqueScale};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::Duration;
#[cfg(feature = "sim")]
use vcan_sim::sim_config::SimConfig;
/// Without the simulator, `bus.sim` is only read to be refused.
#[cfg(not(feature = "sim"))]
type SimConfig = toml::Table;

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Which bus the drives are on.
    pub bus: BusSection,
    /// Node ids and scaling of the drives.
    pub drives: DrivesSection,
    /// The bus cycle.
    pub cycle: CycleSection,
    /// Real-time settings of the control thread.
    pub realtime: RealtimeSection,
    /// The controller.
    pub controller: ControllerSection,
    /// Motion limits.
    pub limits: LimitsSection,
    /// What a fault does.
    pub faults: FaultsSection,
    /// The control socket.
    pub socket: SocketSection,
    /// Telemetry recordings.
    pub recording: RecordingSection,
}

/// `[bus]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusSection {
    /// `socketcan` (a real interface) or `sim` (the embedded simulated arm, in-process).
    pub kind: BusKind,
    /// The SocketCAN interface (`kind = "socketcan"`).
    #[serde(default)]
    pub interface: Option<String>,
    /// Bit rate of the bus, for the bus-load figures (bit/s).
    #[serde(default = "default_bitrate")]
    pub bitrate: u32,
    /// The embedded arm's parameters (`kind = "sim"`; vcan-sim's configuration format).
    #[serde(default)]
    pub sim: Option<SimConfig>,
    /// Fault injection into the embedded arm on this Unix socket (`kind = "sim"`; the
    /// protocol of `vcan-sim --control-socket`).
    #[serde(default)]
    pub sim_control_socket: Option<PathBuf>,
}

fn default_bitrate() -> u32 {
    1_000_000
}

/// Which bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BusKind {
    /// A SocketCAN interface.
    Socketcan,
    /// The embedded simulated arm on the in-memory bus.
    Sim,
}

/// `[drives]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DrivesSection {
    /// The master's own node id (its heartbeat is 0x700 + it).
    pub master_node: u8,
    /// Node ids of the joint 1 and joint 2 drives.
    pub nodes: [u8; 2],
    /// Encoder counts per joint revolution.
    pub counts_per_rev: [u32; 2],
    /// Encoder count at joint angle zero.
    pub offset_counts: [i32; 2],
    /// Whether counts increase with the joint angle.
    pub direction: [DirectionName; 2],
    /// Rated torque 0x6076 (N m): the unit of the ‰ torque objects.
    pub rated_torque_nm: [f64; 2],
    /// Max torque 0x6072 (N m): the drives' own clip.
    pub max_torque_nm: [f64; 2],
    /// `synchronous` (applied at the next SYNC, both axes together) or `asynchronous`.
    pub rpdo: RpdoName,
    /// Drive heartbeat period (ms).
    pub heartbeat_ms: u64,
    /// A drive whose heartbeat is missing this long is lost (ms).
    pub heartbeat_timeout_ms: u64,
    /// The drives go torque-off if the master's heartbeat is missing this long (ms).
    pub master_heartbeat_timeout_ms: u64,
}

/// Encoder direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DirectionName {
    /// Counts increase with the angle.
    Normal,
    /// Counts decrease.
    Reversed,
}

/// RPDO transmission type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RpdoName {
    /// Type 1.
    Synchronous,
    /// Type 255.
    Asynchronous,
}

/// `[cycle]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CycleSection {
    /// Bus cycle rate: SYNC, TPDOs, controller, RPDOs (Hz).
    pub rate_hz: f64,
    /// `clock`: SYNC on absolute deadlines; `lockstep`: the next SYNC as soon as the cycle
    /// is complete (simulation only, with the simulator in lockstep).
    pub pacing: Pacing,
    /// TPDOs must arrive within this time after SYNC (µs).
    pub tpdo_deadline_us: u64,
    /// Fault after this many consecutive cycles with a TPDO missing.
    pub missing_tpdo_fault_cycles: u32,
}

/// How SYNCs are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pacing {
    /// Absolute-deadline sleeps.
    Clock,
    /// As fast as the simulated drives answer.
    Lockstep,
}

/// `[realtime]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeSection {
    /// SCHED_FIFO priority of the control thread (1..=99).
    pub priority: i32,
    /// CPU the control thread is pinned to (none: not pinned).
    #[serde(default)]
    pub cpu: Option<usize>,
    /// mlockall the process and pre-fault the stack.
    pub lock_memory: bool,
    /// Refuse to start without SCHED_FIFO and locked memory.
    pub required: bool,
}

/// `[limits]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsSection {
    /// Lower joint soft limits (degrees).
    pub joint_min_deg: [f64; 2],
    /// Upper joint soft limits (degrees).
    pub joint_max_deg: [f64; 2],
    /// Joint speed limits (rad/s).
    pub joint_speed_rad_s: [f64; 2],
    /// Joint acceleration limits (rad/s²).
    pub joint_accel_rad_s2: [f64; 2],
    /// Tip speed limit (m/s).
    pub tip_speed_m_s: f64,
    /// Tip acceleration limit (m/s²).
    pub tip_accel_m_s2: f64,
    /// Following error limit per joint (rad).
    pub following_error_rad: [f64; 2],
    /// A motion has ended when every joint is this close to its final setpoint (rad).
    pub in_position_rad: [f64; 2],
    /// Keep the elbow this far from 0° and ±180° (degrees).
    pub singularity_margin_deg: f64,
}

/// `[faults]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultsSection {
    /// `torque-off` (disable the drives at once) or `quick-stop` (the drives brake, then
    /// disable).
    pub reaction: FaultReaction,
    /// Treat the CAN controller's error-passive state as a fault (bus-off always is).
    pub error_passive_is_fault: bool,
}

/// What a fault does to the drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultReaction {
    /// Disable voltage: torque off at once.
    TorqueOff,
    /// The drives' quick stop.
    QuickStop,
}

/// `[socket]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SocketSection {
    /// Path of the Unix control socket (created with mode 0660).
    pub path: PathBuf,
}

/// `[recording]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingSection {
    /// Where `record start` writes its CSV files.
    pub directory: PathBuf,
}

impl Config {
    /// Reads and checks a configuration file.
    pub fn load(file: &Path) -> Result<Config, ConfigError> {
        scarad_config::load(file)
    }

    /// Parses and checks configuration text; `file` names it in errors.
    pub fn parse(text: &str, file: &Path) -> Result<Config, ConfigError> {
        scarad_config::parse(text, file)
    }

    /// The arm's link lengths.
    pub fn kinematics(&self) -> TwoLink {
        let [l1, l2] = self.controller.link_lengths_m.expect("validated");
        TwoLink { l1, l2 }
    }

    /// The controller's configuration, at the bus cycle rate.
    pub fn controller_config(&self) -> ControllerConfig {
        let k = &self.controller;
        let rates = Rates {
            pd_hz: self.cycle.rate_hz,
            modifier_hz: self.cycle.rate_hz,
            actuation_delay_cycles: match self.drives.rpdo {
                RpdoName::Synchronous => 1,
                RpdoName::Asynchronous => 0,
            },
        };
        // The daemon knows M̂, not a full rigid-body model: `topp` is for offline comparison.
        k.controller_config(k.mode(), self.kinematics(), rates, None)
    }

    /// The CiA 402 configuration of joint `j`'s drive.
    pub fn drive_config(&self, j: usize, master_timeout: Duration) -> Result<DriveConfig, String> {
        let d = &self.drives;
        let node = NodeId::new(d.nodes[j]).map_err(|e| e.to_string())?;
        let direction = match d.direction[j] {
            DirectionName::Normal => Direction::Normal,
            DirectionName::Reversed => Direction::Reversed,
        };
        let position =
            PositionScale::new(d.counts_per_rev[j], d.offset_counts[j], direction).map_err(|e| e.to_string())?;
        let rated_mnm = (d.rated_torque_nm[j] * 1e3).round() as u32;
        let max_permille = (d.max_torque_nm[j] / d.rated_torque_nm[j] * 1e3).floor() as u16;
        let torque = TorqueScale::new(rated_mnm, max_permille).map_err(|e| e.to_string())?;
        let mut config = DriveConfig::new(node, position, torque);
        config.rpdo_transmission = match d.rpdo {
            RpdoName::Synchronous => RpdoTransmission::Synchronous,
            RpdoName::Asynchronous => RpdoTransmission::Asynchronous,
        };
        config.heartbeat_period = Duration::from_millis(d.heartbeat_ms);
        config.heartbeat_timeout = Duration::from_millis(d.heartbeat_timeout_ms);
        config.master_heartbeat = Some(MasterHeartbeat {
            master: NodeId::new(d.master_node).map_err(|e| e.to_string())?,
            timeout: master_timeout,
        });
        config.sdo_writes().map_err(|e| e.to_string())?;
        Ok(config)
    }

    /// The cycle period.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.cycle.rate_hz)
    }
}

/// Sets joint `joint`'s (0-based) `controller.nominal_inertia_kgm2` in the configuration
/// `file` to `value` (kg m², to five significant digits), keeping the file's comments, layout
/// and other keys. Nothing is written unless the result is a
/// valid configuration. Returns the old value and the new one as written.
pub fn write_nominal_inertia(file: &Path, joint: usize, value: f64) -> anyhow::Result<(f64, f64)> {
    use anyhow::Context;
    let text = std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let mut doc: toml_edit::DocumentMut = text.parse().with_context(|| format!("{} is not TOML", file.display()))?;
    let key = "controller.nominal_inertia_kgm2";
    let array = doc
        .get_mut("controller")
        .and_then(|c| c.get_mut("nominal_inertia_kgm2"))
        .and_then(|v| v.as_array_mut())
        .filter(|a| a.len() == 2)
        .with_context(|| format!("{}: {key} is not an array of two numbers", file.display()))?;
    let old = array
        .get(joint)
        .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        .with_context(|| format!("{}: {key}[{joint}] is not a number", file.display()))?;
    let digits = 4 - value.abs().log10().floor() as i32;
    let rounded = (value * 10f64.powi(digits)).round() / 10f64.powi(digits);
    array.replace(joint, rounded);
    let new_text = doc.to_string();
    Config::parse(&new_text, file).with_context(|| format!("{} would not be a valid configuration", file.display()))?;
    std::fs::write(file, new_text).with_context(|| format!("writing {}", file.display()))?;
    Ok((old, rounded))
}

impl Config {
    /// The embedded arm's own section.
    #[cfg(feature = "sim")]
    fn validate_sim(&self) -> Result<(), BadKey> {
        if let Some(sim) = &self.bus.sim {
            sim.validate().map_err(|(key, message)| ("bus.sim", format!("{key}: {message}")))?;
            check(sim.drives.nodes == self.drives.nodes, "bus.sim.drives.nodes", || {
                format!("{:?} must equal drives.nodes {:?}", sim.drives.nodes, self.drives.nodes)
            })?;
        }
        Ok(())
    }

    /// A daemon built without the simulator has no embedded arm to run.
    #[cfg(not(feature = "sim"))]
    fn validate_sim(&self) -> Result<(), BadKey> {
        Err(("bus.kind", "this scarad was built without the embedded simulated arm (cargo feature `sim`)".into()))
    }
}

impl Validated for Config {
    fn validate(&self) -> Result<(), BadKey> {
        match self.bus.kind {
            BusKind::Socketcan => {
                check(self.bus.interface.as_deref().is_some_and(|i| !i.is_empty()), "bus.interface", || {
                    "is required for kind = \"socketcan\"".into()
                })?;
                check(self.bus.sim.is_none(), "bus.sim", || "only applies to kind = \"sim\"".into())?;
                check(self.bus.sim_control_socket.is_none(), "bus.sim_control_socket", || {
                    "only applies to kind = \"sim\"".into()
                })?;
            }
            BusKind::Sim => {
                check(self.bus.interface.is_none(), "bus.interface", || "only applies to kind = \"socketcan\"".into())?;
                self.validate_sim()?;
            }
        }
        check(self.bus.bitrate > 0, "bus.bitrate", || "must be positive".into())?;
        let d = &self.drives;
        let nodes_ok = d.nodes.iter().chain([&d.master_node]).all(|n| (1..=127).contains(n))
            && d.nodes[0] != d.nodes[1]
            && !d.nodes.contains(&d.master_node);
        check(nodes_ok, "drives.nodes", || {
            format!("drives {:?} and master {} must be distinct node ids in 1..=127", d.nodes, d.master_node)
        })?;
        check(d.heartbeat_timeout_ms > d.heartbeat_ms && d.heartbeat_ms > 0, "drives.heartbeat_timeout_ms", || {
            "must exceed drives.heartbeat_ms, which must be positive".into()
        })?;
        check(d.master_heartbeat_timeout_ms > 0, "drives.master_heartbeat_timeout_ms", || "must be positive".into())?;
        positive("drives.rated_torque_nm", &d.rated_torque_nm)?;
        check(
            (0..2).all(|j| d.max_torque_nm[j] > 0.0 && d.max_torque_nm[j] <= 65.535 * d.rated_torque_nm[j]),
            "drives.max_torque_nm",
            || "must be positive and at most 65535 ‰ of the rated torque".into(),
        )?;
        for j in 0..2 {
            self.drive_config(j, Duration::from_millis(d.master_heartbeat_timeout_ms))
                .map_err(|e| ("drives", format!("joint {}: {e}", j + 1)))?;
        }
        let c = &self.cycle;
        check(c.rate_hz.is_finite() && c.rate_hz > 0.0 && c.rate_hz <= 4000.0, "cycle.rate_hz", || {
            format!("must be in (0, 4000] Hz, got {}", c.rate_hz)
        })?;
        check(
            c.tpdo_deadline_us > 0 && (c.tpdo_deadline_us as f64) < 1e6 / c.rate_hz,
            "cycle.tpdo_deadline_us",
            || format!("must be positive and shorter than the cycle ({:.0} µs)", 1e6 / c.rate_hz),
        )?;
        check(c.missing_tpdo_fault_cycles >= 1, "cycle.missing_tpdo_fault_cycles", || "must be at least 1".into())?;
        if c.pacing == Pacing::Lockstep {
            // Lockstep sends SYNCs as fast as the drives answer: right for a simulated arm in
            // lockstep, dangerous for a real one, whose physics keeps the wall clock.
            let simulated =
                self.bus.kind == BusKind::Sim || self.bus.interface.as_deref().is_some_and(|i| i.starts_with("vcan"));
            check(simulated, "cycle.pacing", || {
                "lockstep pacing is for a simulated arm only (bus kind sim, or vcan-sim --lockstep on a vcan \
                 interface); a real arm needs `clock`"
                    .into()
            })?;
        }
        check((1..=99).contains(&self.realtime.priority), "realtime.priority", || "must be in 1..=99".into())?;
        let k = &self.controller;
        k.validate_for_daemon()?;
        check(
            (0..2).all(|j| k.torque_limit_nm[j] > 0.0 && k.torque_limit_nm[j] <= d.max_torque_nm[j]),
            "controller.torque_limit_nm",
            || {
                format!(
                    "{:?} must be positive and at most drives.max_torque_nm {:?}",
                    k.torque_limit_nm, d.max_torque_nm
                )
            },
        )?;
        scarad_control::Controller::new(self.controller_config(), JointVector::<2>::new(0.0, 1.0))
            .map_err(|e| ("controller", e.to_string()))?;
        let l = &self.limits;
        check((0..2).all(|j| l.joint_min_deg[j] < l.joint_max_deg[j]), "limits.joint_min_deg", || {
            "each lower soft limit must be below its upper one".into()
        })?;
        positive("limits.joint_speed_rad_s", &l.joint_speed_rad_s)?;
        positive("limits.joint_accel_rad_s2", &l.joint_accel_rad_s2)?;
        positive("limits.tip_speed_m_s", &[l.tip_speed_m_s])?;
        positive("limits.tip_accel_m_s2", &[l.tip_accel_m_s2])?;
        positive("limits.following_error_rad", &l.following_error_rad)?;
        positive("limits.in_position_rad", &l.in_position_rad)?;
        check((0..2).all(|j| l.in_position_rad[j] < l.following_error_rad[j]), "limits.in_position_rad", || {
            "must be below the following error limit".into()
        })?;
        check(
            l.singularity_margin_deg > 0.0 && l.singularity_margin_deg < 90.0,
            "limits.singularity_margin_deg",
            || "must be in (0, 90)".into(),
        )?;
        check(!self.socket.path.as_os_str().is_empty(), "socket.path", || "must not be empty".into())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIM: &str = include_str!("../../examples/scarad-sim.toml");
    const REAL_ARM: &str = include_str!("../../systemd/scarad.toml");

    #[test]
    fn the_shipped_real_arm_configuration_loads_with_or_without_the_simulator() {
        let config = Config::parse(REAL_ARM, Path::new("systemd/scarad.toml")).unwrap();
        assert_eq!(config.bus.kind, BusKind::Socketcan);
        assert_eq!(config.controller.mode(), scarad_control::Mode::Lookahead);
    }

    #[cfg(not(feature = "sim"))]
    #[test]
    fn without_the_simulator_a_sim_bus_is_refused_by_its_key() {
        let e = Config::parse(SIM, Path::new("scarad-sim.toml")).unwrap_err().to_string();
        assert!(e.contains("`bus.kind`") && e.contains("without the embedded simulated arm"), "{e}");
    }

    #[cfg(feature = "sim")]
    #[test]
    fn writing_a_nominal_inertia_keeps_the_comments_and_the_other_keys() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("scarad.toml");
        std::fs::write(&file, SIM).unwrap();
        assert_eq!(write_nominal_inertia(&file, 1, 0.1021572).unwrap(), (0.1, 0.10216));
        let text = std::fs::read_to_string(&file).unwrap();
        assert_eq!(text, SIM.replace("nominal_inertia_kgm2 = [2.28, 0.1]", "nominal_inertia_kgm2 = [2.28, 0.10216]"));
        // A value the configuration cannot take changes nothing.
        assert!(write_nominal_inertia(&file, 0, -1.0).unwrap_err().to_string().contains("would not be a valid"));
        assert_eq!(std::fs::read_to_string(&file).unwrap(), text);
    }
}
