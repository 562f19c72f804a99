//! Start-up configuration of one drive, written by SDO in pre-operational.

use std::time::Duration;

use thiserror::Error;

use super::homing::{Homing, HOME_OFFSET, HOMING_ACCELERATION, HOMING_METHOD, HOMING_SPEEDS};
use super::scaling::{PositionScale, ScaleError, TorqueScale};
use crate::canopen::pdo::{mapped_object, mapping_entry, PDO_INVALID};
use crate::canopen::sdo::ObjectAddr;
use crate::canopen::{Cob, NodeId};

/// Position encoder resolution 0x608F:01: encoder increments ...
pub const ENCODER_INCREMENTS: ObjectAddr = ObjectAddr::new(0x608F, 1);
/// ... per 0x608F:02 motor revolutions.
pub const ENCODER_MOTOR_REVOLUTIONS: ObjectAddr = ObjectAddr::new(0x608F, 2);
/// Rated torque 0x6076 (mN m): the unit of the ‰ torque objects.
pub const RATED_TORQUE: ObjectAddr = ObjectAddr::new(0x6076, 0);

/// Modes of operation 0x6060 / display 0x6061: cyclic synchronous torque.
pub const MODE_CST: i8 = 10;
/// Modes of operation (written).
pub const MODES_OF_OPERATION: ObjectAddr = ObjectAddr::new(0x6060, 0);
/// Modes of operation display (read back to verify).
pub const MODES_OF_OPERATION_DISPLAY: ObjectAddr = ObjectAddr::new(0x6061, 0);

/// How the drive applies RPDO1 (0x1400:02 transmission type).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum RpdoTransmission {
    /// Type 1: latched and applied at the next SYNC, so both axes act together (CST default).
    #[default]
    Synchronous,
    /// Type 255: applied on reception.
    Asynchronous,
}

impl RpdoTransmission {
    const fn type_code(self) -> u8 {
        match self {
            RpdoTransmission::Synchronous => 1,
            RpdoTransmission::Asynchronous => 255,
        }
    }
}

/// The drive consumes the master's heartbeat and goes torque-off when it stops (0x1016:01).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MasterHeartbeat {
    /// The master's node id.
    pub master: NodeId,
    /// The drive's consumer time (ms resolution, at most 65535 ms).
    pub timeout: Duration,
}

/// How a drive stops by itself: when it loses the master (abort connection option code
/// 0x6007: heartbeat consumer 0x1016 or RPDO timeout), on its own faults (fault reaction option
/// code 0x605E), and on the master's quick stop command (quick stop option code 0x605A).
///
/// A CST drive has no target velocity to ramp: it stops with its own velocity loop, following a
/// velocity ramp to zero at the quick stop deceleration 0x6085, its torque limited by max torque
/// 0x6072. (Torque slope 0x6087 belongs to profile torque mode: it ramps the torque demand, and
/// a torque ramped to zero does not stop a moving joint.)
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DriveStop {
    /// Brake to rest, then switch the power stage off: 0x6007 = 3 (execute the quick stop
    /// command), 0x605A = 2 (slow down on the quick stop ramp, then Switch on disabled),
    /// 0x605E = 2 (slow down on the quick stop ramp, then Fault), 0x6085 = the deceleration.
    QuickStop {
        /// The quick stop ramp (rad/s², > 0), written to 0x6085 in counts/s². Beyond what max
        /// torque allows for the joint's inertia, the drive brakes at max torque.
        deceleration_rad_s2: f64,
    },
    /// Take the torque off at once; the joint coasts (onto its holding brake, if any):
    /// 0x6007 = 2 (execute the disable voltage command), 0x605A = 0 and 0x605E = 0 (disable
    /// the drive function). A quick stop command then coasts too.
    TorqueOff,
}

/// The quick stop ramp of [`DriveConfig::new`]: above what max torque allows for either joint
/// of the reference arm (about 50 and 150 rad/s²), so its drives brake as hard as they can.
pub const DEFAULT_QUICK_STOP_DECELERATION_RAD_S2: f64 = 200.0;

impl DriveStop {
    // (0x6007, 0x605A, 0x605E) as CiA 402 numbers them.
    const fn option_codes(self) -> [i16; 3] {
        match self {
            DriveStop::QuickStop { .. } => [3, 2, 2],
            DriveStop::TorqueOff => [2, 0, 0],
        }
    }
}

/// A spring-applied holding brake on the joint, switched by the drive's digital output
/// "set brake" (0x60FE:01 bit 0), which the master carries in RPDO1 and so commands with the
/// torque of the same cycle ([`Master::set_brake`](crate::Master::set_brake)).
///
/// The master only passes the command on. Its user sequences the delays, which are the
/// brake's: to stop, engage the brake while the drive still holds torque, wait `engage`, then
/// disable; to move, enable with the brake engaged, release it, wait `release`, then move. The
/// drive also closes the brake by itself whenever its power stage is off (Switch on disabled,
/// Fault, the master lost), and the master engages it at bring-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HoldingBrake {
    /// From the command to engage until the brake holds.
    pub engage: Duration,
    /// From the command to release until the joint is free.
    pub release: Duration,
}

/// Digital outputs 0x60FE:01 (and the enable mask 0x60FE:02) bit 0: set brake (CiA 402).
pub const DIGITAL_OUTPUT_BRAKE: u32 = 1;

/// Everything the master configures on one drive, plus its scaling.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveConfig {
    /// The drive's node id.
    pub node: NodeId,
    /// Counts ↔ rad.
    pub position: PositionScale,
    /// ‰ ↔ N m at the joint; max torque 0x6072 is written, rated torque 0x6076 too unless
    /// `rated_torque_from_drive`.
    pub torque: TorqueScale,
    /// The drive's rated torque is its own (from its motor data; many drives have 0x6076
    /// read-only): read at bring-up, and `torque` re-made with it for the same joint limit.
    pub rated_torque_from_drive: bool,
    /// RPDO1 transmission type.
    pub rpdo_transmission: RpdoTransmission,
    /// Map TPDO2 (velocity actual 0x606C) and expect it every SYNC.
    pub velocity_tpdo: bool,
    /// The drive's heartbeat producer time 0x1017 (ms resolution, 1..=65535 ms).
    pub heartbeat_period: Duration,
    /// How long the master tolerates the drive's heartbeat missing.
    pub heartbeat_timeout: Duration,
    /// The drive's consumer of the master's heartbeat, if any.
    pub master_heartbeat: Option<MasterHeartbeat>,
    /// How the drive stops by itself; `None` leaves 0x6007, 0x605A, 0x605E and 0x6085 as
    /// commissioned in the drive.
    pub stop: Option<DriveStop>,
    /// The joint's holding brake, if the drive switches one: RPDO1 then also carries 0x60FE:01.
    pub brake: Option<HoldingBrake>,
    /// The identity 0x1018 the drive must report at bring-up; `None` takes any (the device
    /// type 0x1000 is checked for CiA 402 always).
    pub identity: Option<super::datasheet::Identity>,
    /// Extra start-up writes of the drive's commissioning, after the master's own, each read
    /// back; none of them may touch an object the master configures ([`DriveConfig::sdo_writes`]).
    pub startup: StartupSdos,
    /// The drive's encoder resolution 0x608F, read-only in it, is checked at bring-up to be this
    /// many counts per motor revolution (the position scale's).
    pub encoder_resolution: Option<u32>,
    /// Homing by the drive (an incremental encoder): its method, speeds, acceleration and home
    /// offset are written at bring-up, the run is [`Master::start_homing`](crate::Master::start_homing).
    pub homing: Option<Homing>,
}

/// A configuration that cannot be written to a drive.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A time does not fit the object's 16-bit milliseconds.
    #[error("{node}: {what} of {ms} ms is outside 1..=65535 ms")]
    TimeRange {
        /// The drive.
        node: NodeId,
        /// Which time.
        what: &'static str,
        /// The value.
        ms: u128,
    },
    /// The quick stop deceleration cannot be written to 0x6085.
    #[error("{node}: quick stop deceleration: {source}")]
    QuickStopDeceleration {
        /// The drive.
        node: NodeId,
        /// Why.
        source: ScaleError,
    },
    /// A start-up SDO that would write an object the master configures.
    #[error("{node}: the start-up SDO to {addr} would write an object the master configures itself")]
    StartupSdoOnMastersObject {
        /// The drive.
        node: NodeId,
        /// The object.
        addr: ObjectAddr,
    },
    /// Two drives share a node id.
    #[error("{0} is configured twice")]
    DuplicateNode(NodeId),
    /// The master would declare the drive lost before its next heartbeat is due.
    #[error("{node}: heartbeat timeout must exceed the heartbeat period")]
    TimeoutBelowPeriod {
        /// The drive.
        node: NodeId,
    },
}

/// One SDO write of the start-up sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SdoWrite {
    /// The object.
    pub addr: ObjectAddr,
    /// Little-endian value bytes (`len` of them).
    bytes: [u8; 4],
    len: u8,
}

impl SdoWrite {
    fn u8(index: u16, sub: u8, v: u8) -> Self {
        Self { addr: ObjectAddr::new(index, sub), bytes: [v, 0, 0, 0], len: 1 }
    }
    fn u16(index: u16, sub: u8, v: u16) -> Self {
        let [a, b] = v.to_le_bytes();
        Self { addr: ObjectAddr::new(index, sub), bytes: [a, b, 0, 0], len: 2 }
    }
    fn i16(index: u16, sub: u8, v: i16) -> Self {
        let [a, b] = v.to_le_bytes();
        Self { addr: ObjectAddr::new(index, sub), bytes: [a, b, 0, 0], len: 2 }
    }
    fn u32(index: u16, sub: u8, v: u32) -> Self {
        Self { addr: ObjectAddr::new(index, sub), bytes: v.to_le_bytes(), len: 4 }
    }

    /// A write of `value` (1 to 4 little-endian bytes) to `addr`; `None` for another length.
    pub fn new(addr: ObjectAddr, value: &[u8]) -> Option<Self> {
        let len = u8::try_from(value.len()).ok().filter(|len| (1..=4).contains(len))?;
        let mut bytes = [0; 4];
        bytes[..value.len()].copy_from_slice(value);
        Some(Self { addr, bytes, len })
    }

    /// The value's bytes, as sent.
    pub fn value(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }
}

/// The most start-up SDOs a drive takes beside the master's own ([`StartupSdos`]).
pub const MAX_STARTUP_SDOS: usize = 16;

/// The extra SDO writes a drive's commissioning needs (a vendor's current-loop gains, an
/// encoder type, a motor's data), applied after the master's own writes at bring-up, in
/// order, each read back and compared; fixed-size, so the configuration stays `Copy`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct StartupSdos {
    writes: [Option<SdoWrite>; MAX_STARTUP_SDOS],
}

impl StartupSdos {
    /// `writes`, in order; `None` beyond [`MAX_STARTUP_SDOS`].
    pub fn new(writes: &[SdoWrite]) -> Option<Self> {
        if writes.len() > MAX_STARTUP_SDOS {
            return None;
        }
        let mut all = [None; MAX_STARTUP_SDOS];
        for (slot, write) in all.iter_mut().zip(writes) {
            *slot = Some(*write);
        }
        Some(Self { writes: all })
    }

    /// The writes, in order.
    pub fn iter(&self) -> impl Iterator<Item = &SdoWrite> {
        self.writes.iter().map_while(Option::as_ref)
    }
}

const TPDO1_MAP: [u32; 3] = [mapping_entry(0x6041, 0, 16), mapping_entry(0x6064, 0, 32), mapping_entry(0x6077, 0, 16)];
const RPDO1_MAP: [u32; 2] = [mapping_entry(0x6040, 0, 16), mapping_entry(0x6071, 0, 16)];
// With a brake, the digital outputs fill the frame: 2 + 2 + 4 bytes.
const RPDO1_BRAKE_MAP: [u32; 3] =
    [mapping_entry(0x6040, 0, 16), mapping_entry(0x6071, 0, 16), mapping_entry(0x60FE, 1, 32)];
const TPDO2_MAP: [u32; 1] = [mapping_entry(0x606C, 0, 32)];
// TPDO transmission type 1: sent on every SYNC.
const TPDO_ON_EVERY_SYNC: u8 = 1;

/// A PDO the master maps on a drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PdoMap {
    /// Its communication parameter object (0x1400…, 0x1800…).
    pub comm: u16,
    /// Its mapping parameter object (0x1600…, 0x1A00…).
    pub mapping: u16,
    /// Whether the drive transmits it.
    pub tpdo: bool,
    /// Its COB-ID.
    pub cob: Cob,
    /// The mapping entries, `index << 16 | sub << 8 | bits`.
    pub entries: &'static [u32],
    /// Its transmission type.
    pub transmission: u8,
}

impl PdoMap {
    /// The objects it maps, with their lengths in bits.
    pub fn objects(&self) -> impl Iterator<Item = (ObjectAddr, u32)> + '_ {
        self.entries.iter().map(|&e| mapped_object(e))
    }
}

fn ms16(node: NodeId, what: &'static str, d: Duration) -> Result<u16, ConfigError> {
    let ms = d.as_millis();
    u16::try_from(ms).ok().filter(|&m| m > 0).ok_or(ConfigError::TimeRange { node, what, ms })
}

impl DriveConfig {
    /// A configuration with the defaults of DESIGN.md §4: synchronous RPDO, no TPDO2, 100 ms
    /// heartbeat, 300 ms master-side timeout, no master heartbeat consumer; a quick stop at
    /// [`DEFAULT_QUICK_STOP_DECELERATION_RAD_S2`], no holding brake.
    pub fn new(node: NodeId, position: PositionScale, torque: TorqueScale) -> Self {
        Self {
            node,
            position,
            torque,
            rated_torque_from_drive: false,
            rpdo_transmission: RpdoTransmission::Synchronous,
            velocity_tpdo: false,
            heartbeat_period: Duration::from_millis(100),
            heartbeat_timeout: Duration::from_millis(300),
            master_heartbeat: None,
            stop: Some(DriveStop::QuickStop { deceleration_rad_s2: DEFAULT_QUICK_STOP_DECELERATION_RAD_S2 }),
            brake: None,
            identity: None,
            startup: StartupSdos::default(),
            encoder_resolution: None,
            homing: None,
        }
    }

    fn rpdo1_map(&self) -> &'static [u32] {
        match self.brake {
            Some(_) => &RPDO1_BRAKE_MAP,
            None => &RPDO1_MAP,
        }
    }

    /// RPDO1's length in bytes: 4, or 8 with the digital outputs of a brake.
    pub fn rpdo1_bytes(&self) -> usize {
        self.rpdo1_map().iter().map(|&e| mapped_object(e).1 as usize / 8).sum()
    }

    /// The PDOs the master maps: TPDO1, RPDO1, and TPDO2 where it takes the velocity.
    pub fn pdo_maps(&self) -> Vec<PdoMap> {
        let n = self.node;
        let mut maps = vec![
            PdoMap {
                comm: 0x1800,
                mapping: 0x1A00,
                tpdo: true,
                cob: Cob::Tpdo1(n),
                entries: &TPDO1_MAP,
                transmission: TPDO_ON_EVERY_SYNC,
            },
            PdoMap {
                comm: 0x1400,
                mapping: 0x1600,
                tpdo: false,
                cob: Cob::Rpdo1(n),
                entries: self.rpdo1_map(),
                transmission: self.rpdo_transmission.type_code(),
            },
        ];
        if self.velocity_tpdo {
            maps.push(PdoMap {
                comm: 0x1801,
                mapping: 0x1A01,
                tpdo: true,
                cob: Cob::Tpdo2(n),
                entries: &TPDO2_MAP,
                transmission: TPDO_ON_EVERY_SYNC,
            });
        }
        maps
    }

    /// The SDO writes that configure the drive, in order (the start-up SDOs follow them). PDOs
    /// are disabled (COB-ID bit 31) and their mapping count zeroed before remapping, as CiA 301
    /// requires, then re-enabled. Refused where a start-up SDO would write one of the master's
    /// objects: in the communication profile area (0x1000–0x1FFF), or one it writes, maps into
    /// a PDO or reads back.
    pub fn sdo_writes(&self) -> Result<Vec<SdoWrite>, ConfigError> {
        let writes = self.own_writes()?;
        for w in self.startup.iter() {
            if self.owns(w.addr, &writes) {
                return Err(ConfigError::StartupSdoOnMastersObject { node: self.node, addr: w.addr });
            }
        }
        Ok(writes)
    }

    /// Whether the master configures `addr`: it is in the communication profile area
    /// (0x1000–0x1FFF), or the master writes it at start-up, maps it into a PDO or reads it back.
    /// A write there by anyone else would undo its configuration or fight its cycle. (A
    /// configuration the master cannot write owns everything.)
    pub fn is_masters(&self, addr: ObjectAddr) -> bool {
        self.own_writes().map_or(true, |writes| self.owns(addr, &writes))
    }

    /// Whether `addr` is the master's: in the communication profile area (0x1000–0x1FFF: the
    /// identity, heartbeats, PDOs), or one of its start-up `writes`, maps into a PDO or reads
    /// back. A start-up SDO there would undo the master's configuration or fight its cycle.
    fn owns(&self, addr: ObjectAddr, writes: &[SdoWrite]) -> bool {
        let special = addr.index < 0x2000 || addr == MODES_OF_OPERATION_DISPLAY || addr == RATED_TORQUE;
        let mapped = self.pdo_maps().iter().any(|pdo| pdo.objects().any(|(object, _)| object == addr));
        special || mapped || writes.iter().any(|w| w.addr == addr)
    }

    fn own_writes(&self) -> Result<Vec<SdoWrite>, ConfigError> {
        let n = self.node;
        if self.heartbeat_timeout <= self.heartbeat_period {
            return Err(ConfigError::TimeoutBelowPeriod { node: n });
        }
        let period = ms16(n, "heartbeat period", self.heartbeat_period)?;
        let mut w = Vec::with_capacity(40);
        for pdo in self.pdo_maps() {
            let cob_id = u32::from(pdo.cob.id().raw());
            w.push(SdoWrite::u32(pdo.comm, 1, cob_id | PDO_INVALID));
            w.push(SdoWrite::u8(pdo.mapping, 0, 0));
            for (sub, e) in (1u8..).zip(pdo.entries) {
                w.push(SdoWrite::u32(pdo.mapping, sub, *e));
            }
            w.push(SdoWrite::u8(pdo.mapping, 0, pdo.entries.len() as u8));
            w.push(SdoWrite::u8(pdo.comm, 2, pdo.transmission));
            w.push(SdoWrite::u32(pdo.comm, 1, cob_id));
        }
        if !self.velocity_tpdo {
            w.push(SdoWrite::u32(0x1801, 1, u32::from(Cob::Tpdo2(n).id().raw()) | PDO_INVALID));
        }
        w.push(SdoWrite::u16(0x1017, 0, period));
        if let Some(hb) = self.master_heartbeat {
            let t = ms16(n, "master heartbeat consumer time", hb.timeout)?;
            w.push(SdoWrite::u32(0x1016, 1, u32::from(hb.master.raw()) << 16 | u32::from(t)));
        }
        if !self.rated_torque_from_drive {
            w.push(SdoWrite::u32(RATED_TORQUE.index, RATED_TORQUE.sub, self.torque.rated_mnm()));
        }
        w.push(SdoWrite::u16(0x6072, 0, self.torque.max_permille()));
        if let Some(stop) = self.stop {
            let [abort_connection, quick_stop, fault_reaction] = stop.option_codes();
            w.push(SdoWrite::i16(0x6007, 0, abort_connection));
            w.push(SdoWrite::i16(0x605A, 0, quick_stop));
            w.push(SdoWrite::i16(0x605E, 0, fault_reaction));
            if let DriveStop::QuickStop { deceleration_rad_s2 } = stop {
                let counts = self
                    .position
                    .acceleration_to_counts(deceleration_rad_s2)
                    .map_err(|source| ConfigError::QuickStopDeceleration { node: n, source })?;
                w.push(SdoWrite::u32(0x6085, 0, counts));
            }
        }
        if self.brake.is_some() {
            // Engaged before the master takes the output over, so it never opens on the way.
            w.push(SdoWrite::u32(0x60FE, 1, DIGITAL_OUTPUT_BRAKE));
            w.push(SdoWrite::u32(0x60FE, 2, DIGITAL_OUTPUT_BRAKE));
        }
        if let Some(h) = self.homing {
            w.push(SdoWrite::new(HOMING_METHOD, &h.method.to_le_bytes()).expect("1 byte"));
            w.push(SdoWrite::u32(HOMING_SPEEDS, 1, h.switch_speed_counts_s));
            w.push(SdoWrite::u32(HOMING_SPEEDS, 2, h.zero_speed_counts_s));
            w.push(SdoWrite::u32(HOMING_ACCELERATION.index, HOMING_ACCELERATION.sub, h.acceleration_counts_s2));
            w.push(SdoWrite::new(HOME_OFFSET, &h.home_offset_counts.to_le_bytes()).expect("4 bytes"));
        }
        w.push(SdoWrite::u8(MODES_OF_OPERATION.index, MODES_OF_OPERATION.sub, MODE_CST as u8));
        Ok(w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cia402::Direction;

    fn config() -> DriveConfig {
        let n = NodeId::new(2).unwrap();
        let pos = PositionScale::new(1 << 20, 0, Direction::Normal).unwrap();
        DriveConfig::new(n, pos, TorqueScale::new(10_000, 1500).unwrap())
    }

    fn find(w: &[SdoWrite], index: u16, sub: u8) -> Vec<Vec<u8>> {
        w.iter().filter(|x| x.addr == ObjectAddr::new(index, sub)).map(|x| x.value().to_vec()).collect()
    }

    #[test]
    fn a_rated_torque_the_drive_owns_is_not_written_and_max_torque_is_in_it() {
        let mut c = config();
        assert_eq!(find(&c.sdo_writes().unwrap(), 0x6076, 0), [10_000u32.to_le_bytes().to_vec()]);
        c.torque = TorqueScale::for_joint_limit(1_270, 50.0, 15.0).unwrap();
        c.rated_torque_from_drive = true;
        let w = c.sdo_writes().unwrap();
        assert!(find(&w, 0x6076, 0).is_empty());
        assert_eq!(find(&w, 0x6072, 0), [236u16.to_le_bytes().to_vec()]);
    }

    #[test]
    fn writes_mapping_with_valid_bit_handling() {
        let mut c = config();
        c.master_heartbeat =
            Some(MasterHeartbeat { master: NodeId::new(127).unwrap(), timeout: Duration::from_millis(250) });
        let w = c.sdo_writes().unwrap();
        // TPDO1 COB-ID: first invalid, then valid 0x182.
        assert_eq!(find(&w, 0x1800, 1), [vec![0x82, 0x01, 0x00, 0x80], vec![0x82, 0x01, 0x00, 0x00]]);
        assert_eq!(find(&w, 0x1A00, 2), [0x6064_0020u32.to_le_bytes().to_vec()]);
        assert_eq!(find(&w, 0x1A00, 0), [vec![0], vec![3]]);
        assert_eq!(find(&w, 0x1400, 2), [vec![1]]);
        assert_eq!(find(&w, 0x1801, 1), [vec![0x82, 0x02, 0x00, 0x80]], "TPDO2 disabled");
        assert_eq!(find(&w, 0x1016, 1), [vec![250, 0, 127, 0]]);
        assert_eq!(find(&w, 0x6076, 0), [10_000u32.to_le_bytes().to_vec()]);
        assert_eq!(find(&w, 0x6060, 0), [vec![10]]);
        // Mapping entries are written only while the PDO is invalid.
        let pos = |index, sub, v: &[u8]| {
            w.iter().position(|x| x.addr == ObjectAddr::new(index, sub) && x.value() == v).unwrap()
        };
        assert!(pos(0x1800, 1, &[0x82, 1, 0, 0x80]) < pos(0x1A00, 1, &0x6041_0010u32.to_le_bytes()));
        assert!(pos(0x1A00, 0, &[3]) < pos(0x1800, 1, &[0x82, 1, 0, 0]));
    }

    #[test]
    fn stop_option_codes_and_deceleration() {
        let mut c = config();
        // 20π rad/s² is ten revolutions per s²: 10 · 2^20 counts/s².
        c.stop = Some(DriveStop::QuickStop { deceleration_rad_s2: 20.0 * std::f64::consts::PI });
        let w = c.sdo_writes().unwrap();
        assert_eq!(find(&w, 0x6007, 0), [vec![3, 0]], "abort connection: quick stop");
        assert_eq!(find(&w, 0x605A, 0), [vec![2, 0]], "quick stop ramp, then switch on disabled");
        assert_eq!(find(&w, 0x605E, 0), [vec![2, 0]], "fault reaction on the quick stop ramp");
        assert_eq!(find(&w, 0x6085, 0), [(10u32 << 20).to_le_bytes().to_vec()]);
        c.stop = Some(DriveStop::TorqueOff);
        let w = c.sdo_writes().unwrap();
        assert_eq!(find(&w, 0x6007, 0), [vec![2, 0]], "abort connection: disable voltage");
        assert_eq!(find(&w, 0x605A, 0), [vec![0, 0]]);
        assert_eq!(find(&w, 0x605E, 0), [vec![0, 0]]);
        assert!(find(&w, 0x6085, 0).is_empty(), "no ramp to configure");
        c.stop = None;
        let w = c.sdo_writes().unwrap();
        assert!([0x6007, 0x605A, 0x605E, 0x6085].iter().all(|&i| find(&w, i, 0).is_empty()), "as commissioned");
        c.stop = Some(DriveStop::QuickStop { deceleration_rad_s2: -1.0 });
        assert!(matches!(c.sdo_writes(), Err(ConfigError::QuickStopDeceleration { .. })));
        // The default brakes.
        let w = config().sdo_writes().unwrap();
        let default = PositionScale::new(1 << 20, 0, Direction::Normal)
            .unwrap()
            .acceleration_to_counts(DEFAULT_QUICK_STOP_DECELERATION_RAD_S2)
            .unwrap();
        assert_eq!(find(&w, 0x6007, 0), [vec![3, 0]]);
        assert_eq!(find(&w, 0x6085, 0), [default.to_le_bytes().to_vec()]);
    }

    #[test]
    fn a_brake_maps_the_digital_outputs_into_rpdo1() {
        let mut c = config();
        assert_eq!(c.rpdo1_bytes(), 4);
        assert!(find(&c.sdo_writes().unwrap(), 0x60FE, 1).is_empty());
        c.brake = Some(HoldingBrake { engage: Duration::from_millis(30), release: Duration::from_millis(60) });
        assert_eq!(c.rpdo1_bytes(), 8);
        let w = c.sdo_writes().unwrap();
        assert_eq!(find(&w, 0x1600, 3), [0x60FE_0120u32.to_le_bytes().to_vec()]);
        assert_eq!(find(&w, 0x1600, 0), [vec![0], vec![3]]);
        let brake = |sub| w.iter().position(|x| x.addr == ObjectAddr::new(0x60FE, sub) && x.value() == [1, 0, 0, 0]);
        // Engaged first, then handed to the master (mask bit 0).
        assert!(brake(1).unwrap() < brake(2).unwrap());
    }

    #[test]
    fn async_rpdo_tpdo2_and_time_checks() {
        let mut c = config();
        c.rpdo_transmission = RpdoTransmission::Asynchronous;
        c.velocity_tpdo = true;
        let w = c.sdo_writes().unwrap();
        assert_eq!(find(&w, 0x1400, 2), [vec![255]]);
        assert_eq!(find(&w, 0x1A01, 1), [0x606C_0020u32.to_le_bytes().to_vec()]);
        c.heartbeat_period = Duration::from_secs(70);
        c.heartbeat_timeout = Duration::from_secs(80);
        assert!(matches!(c.sdo_writes(), Err(ConfigError::TimeRange { .. })));
        c.heartbeat_timeout = Duration::from_secs(1);
        assert!(matches!(c.sdo_writes(), Err(ConfigError::TimeoutBelowPeriod { .. })));
    }
}
