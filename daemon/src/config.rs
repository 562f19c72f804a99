//! `scarad --config FILE`: the daemon's configuration (TOML). Every key is checked; a wrong,
//! unknown or missing key is an error naming the key and the file, and nothing starts.

pub use scarad_config::FileError as ConfigError;
use scarad_config::{check, in_range, positive, positive_at_most, BadKey, ControllerSection, Rates, Validated};
use scarad_control::{ControllerConfig, JointVector, Mode, TwoLink};
use scarad_drivers::canopen::eds::{DataType, Eds};
use scarad_drivers::canopen::sdo::ObjectAddr;
use scarad_drivers::canopen::NodeId;
use scarad_drivers::cia402::{
    encoder_resolution_is_the_drives, Direction, DriveConfig, DriveStop, HoldingBrake, Homing, HomingSpec, Identity,
    MasterHeartbeat, PositionScale, RpdoTransmission, ScaleError, SdoWrite, StartupSdos, TorqueScale, MAX_GEAR_RATIO,
    MAX_STARTUP_SDOS,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;
#[cfg(feature = "sim")]
use vcan_sim::sim_config::SimConfig;
/// Without the simulator, `bus.sim` is only read to be refused.
#[cfg(not(feature = "sim"))]
type SimConfig = toml::Table;

/// The controller modes the daemon runs: `topp` needs a full rigid-body model of the arm,
/// which scarad does not have (it is for the offline comparison).
pub const DAEMON_MODES: [Mode; 4] = [Mode::Pd, Mode::PdDob, Mode::Proposed, Mode::Lookahead];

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
    /// Where scarad keeps what it learns on the arm (taught zeros); without it, nothing is kept.
    #[serde(default)]
    pub state: Option<StateSection>,
}

/// The shortest heartbeat consumer times on the embedded simulated arm: its drives and the
/// master share the PC, and a PC that stalls (a virtual machine whose CPU the host takes
/// away for a few hundred milliseconds) silences both without either being lost.
pub const SIM_STALL_ALLOWANCE: Duration = Duration::from_secs(1);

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
    /// Encoder counts per motor revolution (per joint revolution on a direct drive).
    pub counts_per_rev: [u32; 2],
    /// Motor revolutions per joint revolution (1: a direct drive). A joint's counts are the
    /// motor's times it, a joint's torque the motor's times it.
    #[serde(default = "direct_drive")]
    pub gear_ratio: [f64; 2],
    /// Encoder count at joint angle zero.
    pub offset_counts: [i32; 2],
    /// Whether counts increase with the joint angle.
    pub direction: [DirectionName; 2],
    /// Rated motor torque 0x6076 (N m), the unit of the ‰ torque objects, written to the
    /// drives. Omitted, each drive's own is read at bring-up (where a data sheet has 0x6076
    /// read-only, it must be omitted).
    #[serde(default)]
    pub rated_torque_nm: Option<[f64; 2]>,
    /// The drives' own clip at the joint (N m): max torque 0x6072, in ‰ of the rated torque
    /// times the gear ratio.
    pub max_torque_nm: [f64; 2],
    /// `synchronous` (applied at the next SYNC, both axes together) or `asynchronous`.
    pub rpdo: RpdoName,
    /// Drive heartbeat period (ms).
    pub heartbeat_ms: u64,
    /// A drive whose heartbeat is missing this long is lost (ms).
    pub heartbeat_timeout_ms: u64,
    /// The drives go torque-off if the master's heartbeat is missing this long (ms).
    pub master_heartbeat_timeout_ms: u64,
    /// How long bring-up waits for each SDO response (ms).
    #[serde(default = "default_sdo_timeout_ms")]
    pub sdo_timeout_ms: u64,
    /// How many times bring-up sends an SDO request again after its response timed out.
    #[serde(default = "default_sdo_retries")]
    pub sdo_retries: u8,
    /// Which joints have a holding brake (the drive's brake output); none by default.
    #[serde(default)]
    pub brake: [bool; 2],
    /// How long each brake takes to grip once released power is cut (ms); required with a
    /// brake.
    #[serde(default)]
    pub brake_engage_ms: Option<[u32; 2]>,
    /// How long each brake takes to open once powered (ms); required with a brake.
    #[serde(default)]
    pub brake_release_ms: Option<[u32; 2]>,
    /// Each drive's electronic data sheet (CiA 306 EDS; relative paths from this file's
    /// directory). Given, scarad refuses to start where a drive lacks what the master writes,
    /// maps or reads, and at bring-up a drive whose vendor-ID and product code are not its
    /// data sheet's.
    #[serde(default)]
    pub eds: Option<[PathBuf; 2]>,
    /// With `eds`: the drives' revision numbers must be their data sheets' too.
    #[serde(default)]
    pub eds_revision: bool,
    /// The data sheets `eds` names, read when the file is.
    #[serde(skip)]
    pub datasheets: Option<[Eds; 2]>,
    /// Extra SDO writes of the drives' commissioning (`[[drives.startup]]`), written after the
    /// master's own at bring-up, in order, each read back.
    #[serde(default)]
    pub startup: Vec<StartupSdo>,
    /// Map each drive's velocity actual 0x606C into TPDO2 (one more frame per drive and cycle):
    /// its speed, as the drive measures it, in the telemetry.
    #[serde(default)]
    pub velocity_tpdo: [bool; 2],
    /// Joints homed by their drive (`[[drives.homing]]`: incremental encoders): `scaractl home`
    /// runs it, and until then the arm is not enabled.
    #[serde(default)]
    pub homing: Vec<HomingSection>,
}

/// One `[[drives.homing]]`: CiA 402 homing of one joint by its drive.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomingSection {
    /// The joint (1 or 2).
    pub joint: u8,
    /// The homing method 0x6098 (e.g. 3 or 4: positive home switch and index pulse; 33 or 34:
    /// the next index pulse; 37: the current position).
    pub method: i8,
    /// Joint speed while searching for the home switch (°/s).
    pub switch_speed_deg_s: f64,
    /// Joint speed while searching for the index pulse (°/s).
    pub zero_speed_deg_s: f64,
    /// Joint acceleration while homing (°/s²).
    pub acceleration_deg_s2: f64,
    /// The joint angle at the home position (°), inside the soft limits.
    pub home_deg: f64,
    /// How long the homing may take, the mode changes and the brake included (s).
    pub timeout_s: f64,
}

/// The longest a homing may be given (s).
pub const MAX_HOMING_TIMEOUT_S: f64 = 600.0;

impl DrivesSection {
    /// Joint `j`'s encoder counts ↔ joint angle: counts per motor revolution, gear, zero and
    /// direction.
    pub fn position_scale(&self, j: usize) -> Result<PositionScale, ScaleError> {
        let direction = match self.direction[j] {
            DirectionName::Normal => Direction::Normal,
            DirectionName::Reversed => Direction::Reversed,
        };
        PositionScale::geared(self.counts_per_rev[j], self.gear_ratio[j], self.offset_counts[j], direction)
    }

    /// Joint `j`'s homing, if its drive homes it.
    pub fn homing_of(&self, j: usize) -> Option<&HomingSection> {
        self.homing.iter().find(|h| usize::from(h.joint) == j + 1)
    }
}

/// One `[[drives.startup]]`: a typed SDO write to one joint's drive.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartupSdo {
    /// The joint whose drive it goes to (1 or 2).
    pub joint: u8,
    /// The object's index (e.g. 0x2010); not in 0x1000–0x1FFF, nor one the master configures.
    pub index: u16,
    /// Its sub-index.
    #[serde(default)]
    pub sub: u8,
    /// Its type.
    #[serde(rename = "type")]
    pub data_type: SdoType,
    /// The value, in the type's range.
    pub value: i64,
}

/// The integer types a start-up SDO writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SdoType {
    /// UNSIGNED8.
    U8,
    /// INTEGER8.
    I8,
    /// UNSIGNED16.
    U16,
    /// INTEGER16.
    I16,
    /// UNSIGNED32.
    U32,
    /// INTEGER32.
    I32,
}

impl SdoType {
    /// The type that writes an object of data sheet type `t`; `None` for one scarad does not
    /// write (floating point, strings, 64-bit and odd widths).
    pub fn of(t: DataType) -> Option<SdoType> {
        Some(match t {
            DataType::Boolean | DataType::Unsigned(8) => SdoType::U8,
            DataType::Integer(8) => SdoType::I8,
            DataType::Unsigned(16) => SdoType::U16,
            DataType::Integer(16) => SdoType::I16,
            DataType::Unsigned(32) => SdoType::U32,
            DataType::Integer(32) => SdoType::I32,
            _ => return None,
        })
    }

    /// `value`'s little-endian bytes in this type, or why it does not fit.
    pub fn encode(self, value: i64) -> Result<Vec<u8>, String> {
        let out_of_range = || format!("{value} does not fit {}", self.name());
        Ok(match self {
            SdoType::U8 => u8::try_from(value).map_err(|_| out_of_range())?.to_le_bytes().to_vec(),
            SdoType::I8 => i8::try_from(value).map_err(|_| out_of_range())?.to_le_bytes().to_vec(),
            SdoType::U16 => u16::try_from(value).map_err(|_| out_of_range())?.to_le_bytes().to_vec(),
            SdoType::I16 => i16::try_from(value).map_err(|_| out_of_range())?.to_le_bytes().to_vec(),
            SdoType::U32 => u32::try_from(value).map_err(|_| out_of_range())?.to_le_bytes().to_vec(),
            SdoType::I32 => i32::try_from(value).map_err(|_| out_of_range())?.to_le_bytes().to_vec(),
        })
    }

    /// The name a configuration and a request give it: `u8`, `i16`, …
    pub fn name(self) -> &'static str {
        match self {
            SdoType::U8 => "u8",
            SdoType::I8 => "i8",
            SdoType::U16 => "u16",
            SdoType::I16 => "i16",
            SdoType::U32 => "u32",
            SdoType::I32 => "i32",
        }
    }
}

impl StartupSdo {
    /// The write, or why its value does not fit its type.
    fn write(&self) -> Result<SdoWrite, String> {
        let bytes = self.data_type.encode(self.value)?;
        Ok(SdoWrite::new(ObjectAddr::new(self.index, self.sub), &bytes).expect("1 to 4 bytes"))
    }
}

fn direct_drive() -> [f64; 2] {
    [1.0; 2]
}

fn default_sdo_timeout_ms() -> u64 {
    100
}

fn default_sdo_retries() -> u8 {
    2
}

/// The longest SDO response timeout the configuration takes (ms): bring-up waits up to this
/// times the retries for each object.
const MAX_SDO_TIMEOUT_MS: u64 = 5000;
/// The most SDO retries the configuration takes.
const MAX_SDO_RETRIES: u8 = 10;

/// Encoder direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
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
    /// CPU the control thread is pinned to (none: not pinned; with the embedded simulated arm
    /// on the wall clock, the last CPU, shared with its drives).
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
    /// A motion not in position this long after its planned end is stopped and faulted (s).
    pub settle_timeout_s: f64,
}

/// `[faults]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultsSection {
    /// What the drives do by themselves when they lose the master or fault (written to them
    /// at bring-up): `quick-stop` (brake, then disable) or `torque-off`.
    pub drive_stop: DriveStopName,
    /// What the master's controlled stop after a fault ends in: `hold` (position held,
    /// drives enabled) or `disable`.
    pub after_stop: AfterStop,
    /// Treat the CAN controller's error-passive state as a fault (bus-off always is).
    pub error_passive_is_fault: bool,
}

/// What a drive does by itself on a fault or when the master falls silent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DriveStopName {
    /// Disable voltage: torque off at once.
    TorqueOff,
    /// The drives' quick stop.
    QuickStop,
}

/// What a controlled stop after a fault ends in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AfterStop {
    /// Keep the drives enabled, holding where the arm stopped (latched until `reset`).
    Hold,
    /// Close the brakes, then take the torque off.
    Disable,
}

/// `[socket]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SocketSection {
    /// Path of the Unix control socket (created with mode 0660).
    pub path: PathBuf,
}

/// `[state]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateSection {
    /// scarad's state directory (`zero.toml`: the taught zeros).
    pub directory: PathBuf,
}

/// `[recording]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingSection {
    /// Where `record start` writes its CSV files.
    pub directory: PathBuf,
}

impl Config {
    /// Reads and checks a configuration file, with the drives' data sheets it names.
    pub fn load(file: &Path) -> Result<Config, ConfigError> {
        scarad_config::load(file).and_then(|config: Config| config.with_datasheets(file))
    }

    /// Parses and checks configuration text; `file` names it in errors, and relative data
    /// sheet paths are from its directory.
    pub fn parse(text: &str, file: &Path) -> Result<Config, ConfigError> {
        scarad_config::parse(text, file).and_then(|config: Config| config.with_datasheets(file))
    }

    /// This configuration of `file` with the data sheets `drives.eds` names, each drive's
    /// configuration checked against its sheet.
    fn with_datasheets(mut self, file: &Path) -> Result<Config, ConfigError> {
        #[cfg(feature = "sim")]
        if let Some(sim) = self.bus.sim.take() {
            self.bus.sim = Some(sim.with_datasheets(file, "bus.sim.drives.eds")?);
        }
        let Some(paths) = &self.drives.eds else { return Ok(self) };
        let bad = |message: String| ConfigError::invalid(file, ("drives.eds", message));
        let directory = file.parent().unwrap_or(Path::new(""));
        let sheets = paths.each_ref().map(|path| Eds::load(&directory.join(path)));
        let [Ok(first), Ok(second)] = sheets else {
            let why = sheets.into_iter().find_map(Result::err).expect("one failed");
            return Err(bad(why));
        };
        self.drives.datasheets = Some([first, second]);
        for (j, path) in paths.iter().enumerate() {
            let drive = self.drive_config(j).map_err(&bad)?;
            let sheet = &self.drives.datasheets.as_ref().expect("just read")[j];
            drive.check_datasheet(sheet).map_err(|e| bad(format!("[{j}] {}: {e}", path.display())))?;
            if drive.identity.is_none() {
                return Err(bad(format!("[{j}] {}: gives no VendorNumber and ProductNumber", path.display())));
            }
        }
        Ok(self)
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
            encoder_resolution_rad: std::array::from_fn(|j| {
                let scale = self.drives.position_scale(j).expect("validated");
                std::f64::consts::TAU / scale.counts_per_joint_rev()
            }),
        };
        // The daemon knows M̂, not a full rigid-body model: `topp` is for offline comparison.
        k.controller_config(k.mode(), self.kinematics(), rates, None)
    }

    /// The CiA 402 configuration of joint `j`'s drive.
    pub fn drive_config(&self, j: usize) -> Result<DriveConfig, String> {
        let d = &self.drives;
        let node = NodeId::new(d.nodes[j]).map_err(|e| e.to_string())?;
        let gear = d.gear_ratio[j];
        let position = d.position_scale(j).map_err(|e| e.to_string())?;
        // Read from the drive, the rated torque is replaced at bring-up; until then the limit is
        // 1000 ‰ of a provisional one.
        let rated_mnm = match d.rated_torque_nm {
            Some(rated) => (rated[j] * 1e3).round() as u32,
            None => ((d.max_torque_nm[j] * 1e3 / gear).round() as u32).max(1),
        };
        let torque = TorqueScale::for_joint_limit(rated_mnm, gear, d.max_torque_nm[j]).map_err(|e| e.to_string())?;
        let mut config = DriveConfig::new(node, position, torque);
        config.rated_torque_from_drive = d.rated_torque_nm.is_none();
        config.rpdo_transmission = match d.rpdo {
            RpdoName::Synchronous => RpdoTransmission::Synchronous,
            RpdoName::Asynchronous => RpdoTransmission::Asynchronous,
        };
        config.heartbeat_period = Duration::from_millis(d.heartbeat_ms);
        config.heartbeat_timeout = self.drive_heartbeat_timeout();
        config.master_heartbeat = Some(MasterHeartbeat {
            master: NodeId::new(d.master_node).map_err(|e| e.to_string())?,
            timeout: self.master_heartbeat_timeout(),
        });
        config.stop = Some(match self.faults.drive_stop {
            // The drive's own stop brakes at what the controller's would.
            DriveStopName::QuickStop => DriveStop::QuickStop { deceleration_rad_s2: self.admissible_decel_rad_s2()[j] },
            DriveStopName::TorqueOff => DriveStop::TorqueOff,
        });
        config.brake = self.holding_brakes()[j];
        config.identity = d.datasheets.as_ref().and_then(|sheets| Identity::of(&sheets[j], d.eds_revision));
        let resolution_is_the_drives = d.datasheets.as_ref().is_some_and(|s| encoder_resolution_is_the_drives(&s[j]));
        config.encoder_resolution = resolution_is_the_drives.then_some(d.counts_per_rev[j]);
        config.velocity_tpdo = d.velocity_tpdo[j];
        let writes = d.startup.iter().filter(|sdo| usize::from(sdo.joint) == j + 1).map(StartupSdo::write);
        let writes = writes.collect::<Result<Vec<_>, _>>()?;
        config.startup = StartupSdos::new(&writes)
            .ok_or_else(|| format!("{} start-up SDOs, at most {MAX_STARTUP_SDOS} per drive", writes.len()))?;
        if let Some(h) = d.homing_of(j) {
            let spec = HomingSpec {
                method: h.method,
                switch_speed_rad_s: h.switch_speed_deg_s.to_radians(),
                zero_speed_rad_s: h.zero_speed_deg_s.to_radians(),
                acceleration_rad_s2: h.acceleration_deg_s2.to_radians(),
                home_rad: h.home_deg.to_radians(),
            };
            config.homing = Some(Homing::new(&spec, &position).map_err(|e| format!("homing: {e}"))?);
        }
        config.sdo_writes().map_err(|e| e.to_string())?;
        Ok(config)
    }

    /// How long the drives wait for the master's heartbeat before they stop the arm
    /// (`drives.master_heartbeat_timeout_ms`, written to their 0x1016; at least
    /// [`SIM_STALL_ALLOWANCE`] on the embedded arm).
    pub fn master_heartbeat_timeout(&self) -> Duration {
        self.allowing_sim_stalls(self.drives.master_heartbeat_timeout_ms)
    }

    /// How long the master waits for a drive's heartbeat before it takes the drive for lost
    /// (`drives.heartbeat_timeout_ms`; at least [`SIM_STALL_ALLOWANCE`] on the embedded arm).
    pub fn drive_heartbeat_timeout(&self) -> Duration {
        self.allowing_sim_stalls(self.drives.heartbeat_timeout_ms)
    }

    fn allowing_sim_stalls(&self, ms: u64) -> Duration {
        let configured = Duration::from_millis(ms);
        match self.bus.kind {
            BusKind::Sim => configured.max(SIM_STALL_ALLOWANCE),
            BusKind::Socketcan => configured,
        }
    }

    /// The cycle period.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.cycle.rate_hz)
    }

    /// The acceleration, and the deceleration, each joint's torque delivers on the nominal
    /// model with the `controller.brake_margin` reserve kept for what SERD leaves to the DOB
    /// (friction, coupling, model error): `(1 − brake_margin) τ_lim / M̂_jj` (rad/s²). Joint
    /// moves and jogs are planned within it; a controlled stop brakes with it.
    pub fn admissible_decel_rad_s2(&self) -> JointVector<2> {
        self.controller_config().admissible_decel(&JointVector::zeros(), &JointVector::zeros())
    }

    /// How long past its planned end a motion may take to come into position.
    pub fn settle_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.limits.settle_timeout_s)
    }

    /// Each joint's holding brake, if it has one.
    pub fn holding_brakes(&self) -> [Option<HoldingBrake>; 2] {
        let d = &self.drives;
        let ms = |times: Option<[u32; 2]>, j: usize| Duration::from_millis(times.expect("validated")[j].into());
        [0, 1].map(|j| {
            d.brake[j].then(|| HoldingBrake { engage: ms(d.brake_engage_ms, j), release: ms(d.brake_release_ms, j) })
        })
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

/// The longest a heartbeat or brake may take (ms): beyond a second a lost drive or master
/// goes unnoticed while the arm can cross its whole range.
const MAX_TIMEOUT_MS: u64 = 1000;
/// The longest the control loop may dead-reckon a joint on missing TPDOs (s).
const MAX_DEAD_RECKONING_S: f64 = 0.1;
/// ... and never more cycles than this, whatever the rate.
const MAX_MISSING_TPDO_CYCLES: u32 = 100;
/// A following error beyond a quarter turn is no longer a lag but a runaway: the supervisor
/// must trip before the arm has swept a quadrant (rad).
const MAX_FOLLOWING_ERROR_RAD: f64 = std::f64::consts::FRAC_PI_2;
/// Soft limits beyond a full turn either way mean nothing on a revolute joint (°).
const MAX_SOFT_LIMIT_DEG: f64 = 360.0;
/// Below 1° of elbow the Jacobian's inverse is over 57 times the link's; above 45° a Cartesian
/// motion loses half the elbow's range (°).
const SINGULARITY_MARGIN_DEG: std::ops::RangeInclusive<f64> = 1.0..=45.0;
/// The settle timeout (s): at least a few servo time constants, at most a minute.
const SETTLE_TIMEOUT_S: std::ops::RangeInclusive<f64> = 0.05..=60.0;
/// The bus cycle (Hz): fast enough for a servo with poles at tens of rad/s under a cycle of
/// delay, within what a 1 Mbit/s bus carries for two axes.
const RATE_HZ: std::ops::RangeInclusive<f64> = 100.0..=4000.0;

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
        self.validate_cycle()?;
        self.validate_drives()?;
        check((1..=99).contains(&self.realtime.priority), "realtime.priority", || "must be in 1..=99".into())?;
        let limit = crate::realtime::CPU_LIMIT;
        check(self.realtime.cpu.is_none_or(|cpu| cpu < limit), "realtime.cpu", || {
            format!("must be a CPU number, below {limit}")
        })?;
        self.validate_controller()?;
        self.validate_drive_configs()?;
        self.validate_limits()?;
        check(!self.socket.path.as_os_str().is_empty(), "socket.path", || "must not be empty".into())?;
        Ok(())
    }
}

impl Config {
    fn validate_cycle(&self) -> Result<(), BadKey> {
        let c = &self.cycle;
        in_range("cycle.rate_hz", &[c.rate_hz], RATE_HZ, "Hz")?;
        let period_us = 1e6 / c.rate_hz;
        check(c.tpdo_deadline_us > 0 && (c.tpdo_deadline_us as f64) < period_us, "cycle.tpdo_deadline_us", || {
            format!("= {} µs, outside the allowed (0, {period_us:.0}) µs (shorter than the cycle)", c.tpdo_deadline_us)
        })?;
        // The loop carries a joint on at its last velocity while its TPDO is missing: bounded
        // in time, since that is how far the arm moves unseen.
        let most = MAX_MISSING_TPDO_CYCLES.min((MAX_DEAD_RECKONING_S * c.rate_hz) as u32);
        in_range("cycle.missing_tpdo_fault_cycles", &[c.missing_tpdo_fault_cycles], 1..=most, "cycles")?;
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
        Ok(())
    }

    /// After [`Config::validate_cycle`]: the timeouts are counted in cycles.
    fn validate_drives(&self) -> Result<(), BadKey> {
        let d = &self.drives;
        let nodes_ok = d.nodes.iter().chain([&d.master_node]).all(|n| (1..=127).contains(n))
            && d.nodes[0] != d.nodes[1]
            && !d.nodes.contains(&d.master_node);
        check(nodes_ok, "drives.nodes", || {
            format!("drives {:?} and master {} must be distinct node ids in 1..=127", d.nodes, d.master_node)
        })?;
        let period_ms = (1e3 / self.cycle.rate_hz).ceil() as u64;
        in_range("drives.heartbeat_ms", &[d.heartbeat_ms], 1..=MAX_TIMEOUT_MS / 2, "ms")?;
        // A drive is lost after missing more than one heartbeat, seen by a cycle.
        let lost_after = d.heartbeat_ms.max(period_ms) + 1;
        in_range("drives.heartbeat_timeout_ms", &[d.heartbeat_timeout_ms], lost_after..=MAX_TIMEOUT_MS, "ms")?;
        // The master beats at a third of the drives' timeout, at most once a cycle.
        let master_lost_after = 3 * period_ms.max(1);
        in_range(
            "drives.master_heartbeat_timeout_ms",
            &[d.master_heartbeat_timeout_ms],
            master_lost_after..=MAX_TIMEOUT_MS,
            "ms",
        )?;
        in_range("drives.sdo_timeout_ms", &[d.sdo_timeout_ms], 1..=MAX_SDO_TIMEOUT_MS, "ms")?;
        in_range("drives.sdo_retries", &[d.sdo_retries], 0..=MAX_SDO_RETRIES, "retries")?;
        in_range("drives.counts_per_rev", &d.counts_per_rev, 1..=u32::MAX, "counts per motor revolution")?;
        positive_at_most("drives.gear_ratio", &d.gear_ratio, MAX_GEAR_RATIO, "motor revolutions per joint revolution")?;
        for (n, h) in d.homing.iter().enumerate() {
            let key = "drives.homing";
            check(matches!(h.joint, 1 | 2), key, || format!("[{n}]: joint {} is not 1 or 2", h.joint))?;
            check(d.homing_of(usize::from(h.joint - 1)).is_some_and(|first| std::ptr::eq(first, h)), key, || {
                format!("[{n}]: joint {} is homed twice", h.joint)
            })?;
            for (what, v) in [
                ("switch_speed_deg_s", h.switch_speed_deg_s),
                ("zero_speed_deg_s", h.zero_speed_deg_s),
                ("acceleration_deg_s2", h.acceleration_deg_s2),
            ] {
                check(v.is_finite() && v > 0.0, key, || format!("[{n}] {what} = {v} must be positive"))?;
            }
            let (min, max) = (
                self.limits.joint_min_deg[usize::from(h.joint - 1)],
                self.limits.joint_max_deg[usize::from(h.joint - 1)],
            );
            check((min..=max).contains(&h.home_deg), key, || {
                format!("[{n}] home_deg = {} is outside joint {}'s soft limits [{min}, {max}]°", h.home_deg, h.joint)
            })?;
            check(h.timeout_s.is_finite() && h.timeout_s > 0.0 && h.timeout_s <= MAX_HOMING_TIMEOUT_S, key, || {
                format!("[{n}] timeout_s = {} is outside (0, {MAX_HOMING_TIMEOUT_S}] s", h.timeout_s)
            })?;
        }
        for (n, sdo) in d.startup.iter().enumerate() {
            check(matches!(sdo.joint, 1 | 2), "drives.startup", || {
                format!("[{n}]: joint {} is not 1 or 2", sdo.joint)
            })?;
            sdo.write()
                .map_err(|why| ("drives.startup", format!("[{n}] {:#06x}:{:02x}: {why}", sdo.index, sdo.sub)))?;
        }
        match d.rated_torque_nm {
            Some(rated) => {
                // 0x6076 is a u32 of mN m.
                positive_at_most("drives.rated_torque_nm", &rated, f64::from(u32::MAX) / 1e3, "N m")?;
                for (j, (rated, gear)) in rated.iter().zip(d.gear_ratio).enumerate() {
                    // 0x6072 in whole ‰, at most what the i16 target torque can reach.
                    let at_joint = rated * gear;
                    let (least, most) = (at_joint * 1e-3, at_joint * f64::from(i16::MAX) * 1e-3);
                    let limit = d.max_torque_nm[j];
                    check((least..=most).contains(&limit), "drives.max_torque_nm", || {
                        format!(
                            "[{j}] = {limit} N m, outside the allowed [{least}, {most}] N m (1 to 32767 ‰ of the \
                             rated torque times the gear ratio)"
                        )
                    })?;
                }
            }
            None => positive_at_most("drives.max_torque_nm", &d.max_torque_nm, f64::from(u32::MAX) / 1e3, "N m")?,
        }
        for (key, times) in
            [("drives.brake_engage_ms", d.brake_engage_ms), ("drives.brake_release_ms", d.brake_release_ms)]
        {
            check(times.is_some() || !d.brake.contains(&true), key, || {
                format!("is required with a holding brake (drives.brake = {:?})", d.brake)
            })?;
            in_range(key, &times.unwrap_or([1; 2]), 1..=MAX_TIMEOUT_MS as u32, "ms")?;
        }
        Ok(())
    }

    /// The drives' CiA 402 configuration as the master will write it: after the controller's
    /// keys, since the drives' own quick stop brakes at the controller's admissible
    /// deceleration.
    fn validate_drive_configs(&self) -> Result<(), BadKey> {
        for j in 0..2 {
            self.drive_config(j).map_err(|e| ("drives", format!("joint {}: {e}", j + 1)))?;
        }
        Ok(())
    }

    fn validate_controller(&self) -> Result<(), BadKey> {
        let (k, d) = (&self.controller, &self.drives);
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
        Ok(())
    }

    /// After [`Config::validate_controller`]: the motion limits are what its torque delivers.
    fn validate_limits(&self) -> Result<(), BadKey> {
        let (l, k) = (&self.limits, &self.controller);
        let degrees = -MAX_SOFT_LIMIT_DEG..=MAX_SOFT_LIMIT_DEG;
        in_range("limits.joint_min_deg", &l.joint_min_deg, degrees.clone(), "°")?;
        in_range("limits.joint_max_deg", &l.joint_max_deg, degrees, "°")?;
        for j in 0..2 {
            check(l.joint_min_deg[j] < l.joint_max_deg[j], "limits.joint_min_deg", || {
                format!(
                    "[{j}] = {}° must be below limits.joint_max_deg[{j}] = {}°",
                    l.joint_min_deg[j], l.joint_max_deg[j]
                )
            })?;
        }
        let admissible = self.admissible_decel_rad_s2();
        positive("limits.joint_accel_rad_s2", &l.joint_accel_rad_s2)?;
        for j in 0..2 {
            let (a, inertia, torque) = (l.joint_accel_rad_s2[j], k.nominal_inertia_kgm2[j], k.torque_limit_nm[j]);
            check(a <= admissible[j], "limits.joint_accel_rad_s2", || {
                format!(
                    "[{j}] = {a:?} rad/s² needs {:.1} N m on joint {} (M̂{} = {inertia} kg m²), but \
                     controller.torque_limit_nm[{j}] = {torque} N m allows at most {:.1} rad/s² with the \
                     controller.brake_margin reserve of {:.0} %",
                    a * inertia,
                    j + 1,
                    ["₁₁", "₂₂"][j],
                    admissible[j],
                    100.0 * k.brake_margin
                )
            })?;
        }
        for j in 0..2 {
            // The fastest a joint gets accelerating over half its range and braking over the
            // other half: a higher limit could never be reached, and never stopped from.
            let range_rad = (l.joint_max_deg[j] - l.joint_min_deg[j]).to_radians();
            let (v, most) = (l.joint_speed_rad_s[j], (l.joint_accel_rad_s2[j] * range_rad).sqrt());
            check(v > 0.0 && v <= most, "limits.joint_speed_rad_s", || {
                format!(
                    "[{j}] = {v:?} rad/s, outside the allowed (0, {most:.2}] rad/s: joint {} cannot reach more at \
                     limits.joint_accel_rad_s2[{j}] within its soft limits",
                    j + 1
                )
            })?;
        }
        // The tip moves at most as fast as both links turning at their limits add up to,
        // |ṗ| ≤ l₁|q̇₁| + l₂|q̇₁ + q̇₂|, and accelerates (from rest) at most as the torque turns
        // them. Paths may ask more than the joint limits: the time scaling keeps to the torque.
        let [l1, l2] = k.link_lengths_m.expect("validated");
        let tip = |[v1, v2]: [f64; 2]| (l1 + l2) * v1 + l2 * v2;
        positive_at_most("limits.tip_speed_m_s", &[l.tip_speed_m_s], tip(l.joint_speed_rad_s), "m/s")?;
        positive_at_most("limits.tip_accel_m_s2", &[l.tip_accel_m_s2], tip(admissible.into()), "m/s²")?;
        positive_at_most("limits.following_error_rad", &l.following_error_rad, MAX_FOLLOWING_ERROR_RAD, "rad")?;
        positive("limits.in_position_rad", &l.in_position_rad)?;
        for j in 0..2 {
            check(l.in_position_rad[j] < l.following_error_rad[j], "limits.in_position_rad", || {
                format!(
                    "[{j}] = {} rad must be below limits.following_error_rad[{j}] = {} rad",
                    l.in_position_rad[j], l.following_error_rad[j]
                )
            })?;
        }
        in_range("limits.singularity_margin_deg", &[l.singularity_margin_deg], SINGULARITY_MARGIN_DEG, "°")?;
        in_range("limits.settle_timeout_s", &[l.settle_timeout_s], SETTLE_TIMEOUT_S, "s")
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
        assert_eq!(config.controller.mode(), Mode::Lookahead);
    }

    #[cfg(not(feature = "sim"))]
    #[test]
    fn without_the_simulator_a_sim_bus_is_refused_by_its_key() {
        let e = Config::parse(SIM, Path::new("scarad-sim.toml")).unwrap_err().to_string();
        assert!(e.contains("`bus.kind`") && e.contains("without the embedded simulated arm"), "{e}");
    }

    /// The embedded arm's drives and master forgive each other a stalled PC; a real bus keeps
    /// the configured heartbeat times.
    #[cfg(feature = "sim")]
    #[test]
    fn heartbeat_times_are_at_least_the_stall_allowance_on_the_embedded_arm_only() {
        let sim = Config::parse(SIM, Path::new("scarad-sim.toml")).unwrap();
        assert_eq!((sim.drives.heartbeat_timeout_ms, sim.drives.master_heartbeat_timeout_ms), (300, 300));
        let drive = sim.drive_config(0).unwrap();
        assert_eq!(drive.heartbeat_timeout, SIM_STALL_ALLOWANCE);
        assert_eq!(drive.master_heartbeat.unwrap().timeout, SIM_STALL_ALLOWANCE);
        let real = Config::parse(REAL_ARM, Path::new("systemd/scarad.toml")).unwrap();
        let drive = real.drive_config(0).unwrap();
        assert_eq!(drive.heartbeat_timeout, Duration::from_millis(real.drives.heartbeat_timeout_ms));
        assert_eq!(drive.master_heartbeat.unwrap().timeout, Duration::from_millis(150));
    }

    /// The refusal of the real-arm configuration with `key = value` in place of its line.
    fn refusal(line_start: &str, replacement: &str) -> String {
        let line = REAL_ARM.lines().find(|l| l.starts_with(line_start)).unwrap_or_else(|| panic!("{line_start}"));
        let text = REAL_ARM.replace(line, replacement);
        Config::parse(&text, Path::new("scarad.toml")).expect_err(replacement).to_string()
    }

    #[test]
    fn every_safety_value_is_bounded_and_its_refusal_names_the_key_the_value_and_the_range() {
        for (line, replacement, expected) in [
            (
                "joint_min_deg",
                "joint_min_deg = [-inf, -150.0]",
                "`limits.joint_min_deg`: [0] = -inf °, outside the allowed [-360.0, 360.0] °",
            ),
            (
                "joint_max_deg",
                "joint_max_deg = [170.0, 400.0]",
                "`limits.joint_max_deg`: [1] = 400.0 °, outside the allowed [-360.0, 360.0] °",
            ),
            (
                "joint_max_deg",
                "joint_max_deg = [-175.0, 150.0]",
                "`limits.joint_min_deg`: [0] = -170° must be below limits.joint_max_deg[0] = -175°",
            ),
            (
                "following_error_rad",
                "following_error_rad = [1e9, 0.1]",
                "`limits.following_error_rad`: [0] = 1000000000.0 rad, outside the allowed (0, 1.5707963267948966] rad",
            ),
            (
                "in_position_rad",
                "in_position_rad = [0.2, 0.00003]",
                "`limits.in_position_rad`: [0] = 0.2 rad must be below limits.following_error_rad[0] = 0.1 rad",
            ),
            (
                "missing_tpdo_fault_cycles",
                "missing_tpdo_fault_cycles = 4000000000",
                "`cycle.missing_tpdo_fault_cycles`: = 4000000000 cycles, outside the allowed [1, 100] cycles",
            ),
            (
                "missing_tpdo_fault_cycles",
                "missing_tpdo_fault_cycles = 0",
                "`cycle.missing_tpdo_fault_cycles`: = 0 cycles, outside the allowed [1, 100] cycles",
            ),
            (
                "tpdo_deadline_us",
                "tpdo_deadline_us = 1000",
                "`cycle.tpdo_deadline_us`: = 1000 µs, outside the allowed (0, 1000) µs",
            ),
            (
                "heartbeat_timeout_ms",
                "heartbeat_timeout_ms = 100000000",
                "`drives.heartbeat_timeout_ms`: = 100000000 ms, outside the allowed [101, 1000] ms",
            ),
            ("heartbeat_ms", "heartbeat_ms = 0", "`drives.heartbeat_ms`: = 0 ms, outside the allowed [1, 500] ms"),
            (
                "sdo_timeout_ms",
                "sdo_timeout_ms = 0",
                "`drives.sdo_timeout_ms`: = 0 ms, outside the allowed [1, 5000] ms",
            ),
            (
                "sdo_retries",
                "sdo_retries = 11",
                "`drives.sdo_retries`: = 11 retries, outside the allowed [0, 10] retries",
            ),
            (
                "master_heartbeat_timeout_ms",
                "master_heartbeat_timeout_ms = 2",
                "`drives.master_heartbeat_timeout_ms`: = 2 ms, outside the allowed [3, 1000] ms",
            ),
            (
                "joint_speed_rad_s",
                "joint_speed_rad_s = [1e300, 12.0]",
                "`limits.joint_speed_rad_s`: [0] = 1e300 rad/s, outside the allowed (0, 14.41] rad/s",
            ),
            (
                "tip_speed_m_s",
                "tip_speed_m_s = 1e300",
                "`limits.tip_speed_m_s`: = 1e300 m/s, outside the allowed (0, 12.600000000000001] m/s",
            ),
            ("tip_accel_m_s2", "tip_accel_m_s2 = inf", "`limits.tip_accel_m_s2`: = inf m/s², outside the allowed"),
            (
                "singularity_margin_deg",
                "singularity_margin_deg = 0.1",
                "`limits.singularity_margin_deg`: = 0.1 °, outside the allowed [1.0, 45.0] °",
            ),
            (
                "settle_timeout_s",
                "settle_timeout_s = 0.0",
                "`limits.settle_timeout_s`: = 0.0 s, outside the allowed [0.05, 60.0] s",
            ),
            (
                "rated_torque_nm",
                "rated_torque_nm = [nan, 15.0]",
                "`drives.rated_torque_nm`: [0] = NaN N m, outside the allowed (0, 4294967.295] N m",
            ),
            ("rate_hz", "rate_hz = 10.0", "`cycle.rate_hz`: = 10.0 Hz, outside the allowed [100.0, 4000.0] Hz"),
            (
                "brake = ",
                "brake = [false, true]",
                "`drives.brake_engage_ms`: is required with a holding brake (drives.brake = [false, true])",
            ),
            (
                "# brake_engage_ms",
                "brake_engage_ms = [50, 5000]",
                "`drives.brake_engage_ms`: [1] = 5000 ms, outside the allowed [1, 1000] ms",
            ),
        ] {
            let e = refusal(line, replacement);
            assert!(e.contains(expected), "{replacement}: {e}");
        }
    }

    #[test]
    fn a_cpu_number_past_the_kernels_cpu_set_is_refused() {
        assert!(refusal("cpu = 1", "cpu = 5000").ends_with("`realtime.cpu`: must be a CPU number, below 1024"));
    }

    #[test]
    fn an_acceleration_the_torque_cannot_deliver_is_refused_with_the_numbers() {
        let e = refusal("joint_accel_rad_s2", "joint_accel_rad_s2 = [150.0, 100.0]");
        assert!(
            e.ends_with(
                "`limits.joint_accel_rad_s2`: [0] = 150.0 rad/s² needs 342.0 N m on joint 1 (M̂₁₁ = 2.28 kg m²), but \
                 controller.torque_limit_nm[0] = 115 N m allows at most 45.4 rad/s² with the controller.brake_margin \
                 reserve of 10 %"
            ),
            "{e}"
        );
        assert!(refusal("joint_accel_rad_s2", "joint_accel_rad_s2 = [35.0, 136.0]").contains("at most 135.0 rad/s²"));
        let config = Config::parse(REAL_ARM, Path::new("scarad.toml")).unwrap();
        let admissible = config.admissible_decel_rad_s2();
        assert!((admissible[0] - 0.9 * 115.0 / 2.28).abs() < 1e-12 && (admissible[1] - 135.0).abs() < 1e-12);
    }

    #[test]
    fn the_new_keys_are_typed() {
        let config = Config::parse(REAL_ARM, Path::new("scarad.toml")).unwrap();
        assert_eq!(
            (config.faults.drive_stop, config.faults.after_stop),
            (DriveStopName::QuickStop, AfterStop::Disable)
        );
        assert_eq!(config.settle_timeout(), Duration::from_secs(1));
        assert_eq!(config.holding_brakes(), [None, None]);
        let text = REAL_ARM
            .replace("brake = [false, false]", "brake = [true, false]")
            .replace("# brake_engage_ms", "brake_engage_ms")
            .replace("# brake_release_ms", "brake_release_ms");
        let braked = Config::parse(&text, Path::new("scarad.toml")).unwrap();
        let brake = HoldingBrake { engage: Duration::from_millis(50), release: Duration::from_millis(80) };
        assert_eq!(braked.holding_brakes(), [Some(brake), None]);
        let old = refusal("drive_stop", "reaction = \"torque-off\"");
        assert!(old.contains("reaction"), "the old key is unknown: {old}");
    }

    /// The real arm's file in `dir`, naming the data sheets `eds` (relative to `dir`), with
    /// the simulated drive's data sheet there as `sim.eds`, edited by `edit`.
    fn with_datasheets(dir: &Path, eds: &str, edit: impl Fn(&str) -> String) -> Result<Config, String> {
        let sheet = include_str!("../../examples/eds/vcan-sim-drive.eds");
        std::fs::write(dir.join("sim.eds"), edit(sheet)).unwrap();
        let text = REAL_ARM.replacen("[drives]\n", &format!("[drives]\neds = {eds}\n"), 1);
        let file = dir.join("scarad.toml");
        std::fs::write(&file, text).unwrap();
        Config::load(&file).map_err(|e| e.to_string())
    }

    #[test]
    fn the_drives_data_sheets_are_read_checked_and_give_the_identity() {
        let dir = tempfile::tempdir().unwrap();
        let config = with_datasheets(dir.path(), r#"["sim.eds", "sim.eds"]"#, str::to_string).unwrap();
        let drive = config.drive_config(1).unwrap();
        assert_eq!(drive.identity, Some(Identity { vendor_id: 0, product_code: 0x5343_4152, revision: None }));
        // A syntax error names the data sheet and its line; a missing one its path.
        let broken = |t: &str| t.replacen("[6071]", "[6071", 1);
        let e = with_datasheets(dir.path(), r#"["sim.eds", "sim.eds"]"#, broken).unwrap_err();
        assert!(e.contains("`drives.eds`") && e.contains("sim.eds: line "), "{e}");
        let e = with_datasheets(dir.path(), r#"["sim.eds", "none.eds"]"#, str::to_string).unwrap_err();
        assert!(e.contains("none.eds"), "{e}");
        // A drive that cannot take the master's mapping is refused naming the object.
        let unmappable = |t: &str| {
            t.replacen(
                "AccessType=rww\nDefaultValue=0\nPDOMapping=1\n\n[6072]",
                "AccessType=rww\nDefaultValue=0\nPDOMapping=0\n\n[6072]",
                1,
            )
        };
        let e = with_datasheets(dir.path(), r#"["sim.eds", "sim.eds"]"#, unmappable).unwrap_err();
        assert!(e.contains("[0] sim.eds: node 1: object 0x6071:00 cannot be mapped into an RPDO"), "{e}");
        // A data sheet with the rated torque read-only: configured, it is refused; omitted, it
        // is read from the drive.
        let rated = "AccessType=rw\nDefaultValue=115000";
        let read_only = |t: &str| t.replacen(rated, "AccessType=ro\nDefaultValue=115000", 1);
        let e = with_datasheets(dir.path(), r#"["sim.eds", "sim.eds"]"#, read_only).unwrap_err();
        assert!(e.contains("object 0x6076:00 is ReadOnly, and the master writes it at start-up"), "{e}");
        let text = REAL_ARM.replacen("rated_torque_nm = [115.0, 15.0]", "", 1);
        assert_ne!(text, REAL_ARM);
        std::fs::write(dir.path().join("sim.eds"), read_only(include_str!("../../examples/eds/vcan-sim-drive.eds")))
            .unwrap();
        let file = dir.path().join("scarad.toml");
        std::fs::write(&file, text.replacen("[drives]\n", "[drives]\neds = [\"sim.eds\", \"sim.eds\"]\n", 1)).unwrap();
        let config = Config::load(&file).unwrap();
        let drive = config.drive_config(0).unwrap();
        assert!(drive.rated_torque_from_drive && (drive.torque.limit_nm() - 115.0).abs() < 1e-9, "{drive:?}");
    }

    #[test]
    fn start_up_sdos_are_typed_per_joint_and_never_the_masters() {
        let with = |entries: &str| REAL_ARM.to_string() + entries;
        let entry = |joint: u8, index: &str, sub: u8, ty: &str, value: &str| {
            format!("\n[[drives.startup]]\njoint = {joint}\nindex = {index}\nsub = {sub}\ntype = \"{ty}\"\nvalue = {value}\n")
        };
        let parse = |text: &str| Config::parse(text, Path::new("scarad.toml"));
        let text = with(
            &(entry(2, "0x2010", 1, "u16", "1200")
                + &entry(2, "0x2011", 1, "i32", "-5")
                + &entry(1, "0x2012", 1, "u8", "7")),
        );
        let config = parse(&text).unwrap();
        let drive = config.drive_config(1).unwrap();
        let writes: Vec<_> = drive.startup.iter().map(|w| (w.addr, w.value().to_vec())).collect();
        assert_eq!(
            writes,
            [
                (ObjectAddr::new(0x2010, 1), 1200u16.to_le_bytes().to_vec()),
                (ObjectAddr::new(0x2011, 1), (-5i32).to_le_bytes().to_vec())
            ]
        );
        assert_eq!(config.drive_config(0).unwrap().startup.iter().count(), 1);
        for (entries, says) in [
            (entry(3, "0x2010", 1, "u16", "1"), "`drives.startup`: [0]: joint 3 is not 1 or 2"),
            (entry(1, "0x2010", 1, "u16", "70000"), "`drives.startup`: [0] 0x2010:01: 70000 does not fit u16"),
            (entry(1, "0x2010", 1, "i8", "-129"), "`drives.startup`: [0] 0x2010:01: -129 does not fit i8"),
            (
                entry(1, "0x1017", 0, "u16", "100"),
                "start-up SDO to 0x1017:00 would write an object the master configures",
            ),
            (
                entry(2, "0x6071", 0, "i16", "0"),
                "start-up SDO to 0x6071:00 would write an object the master configures",
            ),
        ] {
            let e = parse(&with(&entries)).unwrap_err().to_string();
            assert!(e.contains(says), "{entries}: {e}");
        }
        let e = parse(&with(&entry(1, "0x2010", 0, "f32", "1"))).unwrap_err().to_string();
        assert!(e.contains("unknown variant `f32`"), "{e}");
        let many: String = (0..17).map(|i| entry(1, &format!("{:#06x}", 0x2100 + i), 0, "u8", "1")).collect();
        let e = parse(&with(&many)).unwrap_err().to_string();
        assert!(e.contains("17 start-up SDOs, at most 16 per drive"), "{e}");
    }

    #[test]
    fn a_homing_is_written_in_the_drives_counts_and_bad_ones_are_refused_naming_them() {
        let table = |joint: u8, edit: &str| {
            let table = format!(
                "\n[[drives.homing]]\njoint = {joint}\nmethod = 34\nswitch_speed_deg_s = 10.0\nzero_speed_deg_s = 1.0\n\
                 acceleration_deg_s2 = 100.0\nhome_deg = 90.0\ntimeout_s = 30.0\n"
            );
            edit.split_once('=').map_or(table.clone(), |(key, _)| {
                let line = table.lines().find(|l| l.starts_with(key)).expect("a key of the table");
                table.replacen(line, edit, 1)
            })
        };
        let with = |tables: &str| REAL_ARM.replacen("\n[cycle]", &format!("{tables}\n[cycle]"), 1);
        let homing = |joint: u8, edit: &str| with(&table(joint, edit));
        let config = Config::parse(&homing(2, ""), Path::new("scarad.toml")).unwrap();
        let drive = config.drive_config(1).unwrap();
        let h = drive.homing.expect("joint 2 is homed by its drive");
        // 2^20 counts per revolution: 90° is 2^18, 10°/s 29 127 counts/s.
        assert_eq!((h.method, h.home_offset_counts, h.switch_speed_counts_s), (34, 262_144, 29_127));
        assert!(config.drive_config(0).unwrap().homing.is_none());
        let owned = ObjectAddr::new(0x607C, 0);
        assert!(drive.is_masters(owned), "the home offset is the master's");
        for (joint, edit, says) in [
            (3, "", "`drives.homing`: [0]: joint 3 is not 1 or 2"),
            (2, "zero_speed_deg_s = 0.0", "`drives.homing`: [0] zero_speed_deg_s = 0 must be positive"),
            (2, "acceleration_deg_s2 = nan", "[0] acceleration_deg_s2 = NaN must be positive"),
            (2, "home_deg = 151.0", "[0] home_deg = 151 is outside joint 2's soft limits [-150, 150]°"),
            (2, "timeout_s = 0.0", "[0] timeout_s = 0 is outside (0, 600] s"),
            (2, "method = 300", "method"),
        ] {
            let e = Config::parse(&homing(joint, edit), Path::new("scarad.toml")).unwrap_err().to_string();
            assert!(e.contains(says), "{edit}: {e}");
        }
        let twice = with(&(table(1, "") + &table(1, "")));
        let e = Config::parse(&twice, Path::new("scarad.toml")).unwrap_err().to_string();
        assert!(e.contains("[1]: joint 1 is homed twice"), "{e}");
    }

    #[test]
    fn a_geared_joint_scales_its_counts_and_torques_by_the_gear() {
        // Joint 2 on a 10 000-count motor encoder behind 50:1, its motor rated 0.3 N m.
        let text = REAL_ARM
            .replacen("counts_per_rev = [1048576, 1048576]", "counts_per_rev = [1048576, 10000]", 1)
            .replacen("gear_ratio = [1.0, 1.0]", "gear_ratio = [1.0, 50.0]", 1)
            .replacen("rated_torque_nm = [115.0, 15.0]", "rated_torque_nm = [115.0, 0.3]", 1);
        let config = Config::parse(&text, Path::new("scarad.toml")).unwrap();
        let drive = config.drive_config(1).unwrap();
        assert_eq!(drive.position.counts_per_joint_rev(), 500_000.0);
        assert!(!drive.rated_torque_from_drive);
        assert_eq!((drive.torque.rated_mnm(), drive.torque.max_permille()), (300, 1000));
        // The servo's holding window is 2 of the joint's counts.
        let scarad_control::VelocitySensing::Estimator { hold_window_rad, .. } = config.controller_config().velocity
        else {
            panic!("the daemon senses through the estimator")
        };
        assert!((hold_window_rad[1] - 2.0 * std::f64::consts::TAU / 500_000.0).abs() < 1e-15, "{hold_window_rad:?}");
        // A joint limit the rated torque cannot express in the drive's ‰, and gears that are none.
        let e = Config::parse(
            &text.replacen("rated_torque_nm = [115.0, 0.3]", "rated_torque_nm = [115.0, 0.0003]", 1),
            Path::new("scarad.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`drives.max_torque_nm`: [1] = 15 N m, outside the allowed"), "{e}");
        let e = Config::parse(
            &text.replacen("counts_per_rev = [1048576, 10000]", "counts_per_rev = [1048576, 0]", 1),
            Path::new("scarad.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`drives.counts_per_rev`: [1] = 0 counts per motor revolution, outside the allowed"), "{e}");
        for bad in ["0.0", "-50.0", "nan", "1e6"] {
            let e = Config::parse(
                &text.replacen("gear_ratio = [1.0, 50.0]", &format!("gear_ratio = [1.0, {bad}]"), 1),
                Path::new("scarad.toml"),
            )
            .unwrap_err()
            .to_string();
            assert!(e.contains("`drives.gear_ratio`: [1]"), "{bad}: {e}");
        }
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
