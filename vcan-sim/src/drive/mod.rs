//! One emulated CiA 402 servo drive in cyclic synchronous torque mode: NMT, heartbeat
//! producer and consumer, the SDO server over its object dictionary, the device state
//! machine driven by the controlword, PDOs per their mapping and transmission type, the
//! torque clip, the amplifier's own reactions (on losing the master's heartbeat or RPDO
//! stream, or Operational, while its power stage is on: abort connection option code 0x6007;
//! on a fault: fault reaction option code 0x605E; on quick stop: quick stop option code
//! 0x605A), its own velocity loop for stopping on the quick stop ramp 0x6085, the holding
//! brake output 0x60FE, and where its data sheet has the homing objects, homing mode
//! ([`homing`]) on the motor encoder's index pulses and a home switch.

pub mod homing;
pub mod od;
pub mod sdo_server;

use homing::{Homing, HomingParams, Joint};
use od::{DriveDescription, ObjectDictionary, Value};
use scarad_drivers::canopen::emcy::Emergency;
use scarad_drivers::canopen::heartbeat::{decode_heartbeat, encode_heartbeat};
use scarad_drivers::canopen::nmt::{NmtCommand, NmtState, NmtTarget};
use scarad_drivers::canopen::pdo::PDO_INVALID;
use scarad_drivers::canopen::{Cob, NodeId};
use scarad_drivers::cia402::{DriveState, Statusword, DIGITAL_OUTPUT_BRAKE};
use scarad_drivers::Frame;
use sdo_server::SdoServer;
use std::f64::consts::TAU;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// EMCY: heartbeat (life guard) error — the master's heartbeat stopped.
pub const EMCY_HEARTBEAT: u16 = 0x8130;
/// EMCY: RPDO timeout — the master's set-points stopped.
pub const EMCY_RPDO_TIMEOUT: u16 = 0x8250;
/// EMCY: communication error — the node left Operational while enabled.
pub const EMCY_COMMUNICATION: u16 = 0x8100;
/// Error register bits (0x1001): generic, and communication.
const REGISTER_GENERIC: u8 = 0x01;
const REGISTER_COMMUNICATION: u8 = 0x10;
/// Statusword bit 7 (warning): set while enabling is refused for a wrong mode of operation.
const STATUS_WARNING: u16 = 1 << 7;
/// Statusword bit 11 (internal limit active): set while the torque clip is active.
const STATUS_INTERNAL_LIMIT: u16 = 1 << 11;
/// Mode of operation: cyclic synchronous torque.
const MODE_CST: i64 = 10;
/// Mode of operation: homing.
const MODE_HOMING: i64 = 6;
/// Controlword bit 4 in homing mode: homing operation start (on its rising edge; clearing it
/// interrupts the procedure).
const CW_HOMING_START: u16 = 1 << 4;
/// Controlword bit 8: halt.
const CW_HALT: u16 = 1 << 8;
/// Digital inputs 0x60FD bit 2: home switch (CiA 402).
const DIGITAL_INPUT_HOME_SWITCH: u32 = 1 << 2;
/// Abort connection option codes 0x6007 (CiA 402).
const ABORT_FAULT: i64 = 1;
const ABORT_DISABLE_VOLTAGE: i64 = 2;
const ABORT_QUICK_STOP: i64 = 3;
/// Quick stop option code 0x605A 0: disable the drive function (the joint coasts); 2: ramp,
/// then Switch On Disabled (6, ramp and stay in Quick Stop Active, is the third supported).
const QUICK_STOP_DISABLE: i64 = 0;
const QUICK_STOP_THEN_DISABLE: i64 = 2;
/// Fault reaction option code 0x605E 2: ramp down before Fault (0: disable at once).
const FAULT_REACTION_RAMP: i64 = 2;

/// The drive's own parameters (what a commissioning engineer sets in the amplifier).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveParams {
    /// Rated torque 0x6076 at power-on (mN m).
    pub rated_torque_mnm: u32,
    /// Max torque 0x6072 at power-on (‰ of rated).
    pub max_torque_permille: u16,
    /// Fault if no RPDO arrives for this long while Operation Enabled (wall clock).
    pub rpdo_timeout: Duration,
    /// The consumed master's heartbeat restarts that wall-clock watchdog too. For lockstep
    /// time, where simulated time stands still between SYNCs however long the master takes:
    /// a master that still heartbeats is alive, and the SYNC count judges its RPDOs.
    pub heartbeat_feeds_rpdo_timeout: bool,
    /// Fault if this many SYNCs pass without an RPDO while Operation Enabled.
    pub rpdo_timeout_syncs: u32,
    /// Quick stop deceleration 0x6085 at power-on (counts/s²).
    pub quick_stop_deceleration_counts_s2: u32,
    /// Encoder counts per joint revolution (the unit of 0x6085).
    pub counts_per_rev: u32,
    /// Motor revolutions per joint revolution: a ‰ of the motor's rated torque is this many
    /// at the joint. (The drive works at the joint otherwise: its counts are the joint's.)
    pub gear_ratio: f64,
    /// Gain of the velocity loop that stops the joint (N m s/rad).
    pub quick_stop_damping_nms: f64,
    /// Below this speed, with the ramp at zero, a stop has finished (rad/s).
    pub quick_stop_done_rad_s: f64,
    /// An incremental encoder's position actual 0x6064 at power-on (counts), whatever the
    /// joint's angle: it counts from there until homing references it. `None`: an absolute
    /// encoder, which reads the joint's counts.
    pub power_on_counts: Option<i32>,
    /// The home switch, the index pulses and the position loop of homing mode.
    pub homing: HomingParams,
}

impl DriveParams {
    /// Encoder counts per motor revolution (the gear ratio divides the joint's, checked by the
    /// configuration): the index pulses' spacing, 0x608F:01.
    pub fn motor_counts_per_rev(&self) -> u32 {
        (f64::from(self.counts_per_rev) / self.gear_ratio).round() as u32
    }
}

/// What the drive reads from its motor at a SYNC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuals {
    /// Encoder position (counts).
    pub position_counts: i32,
    /// Velocity (counts/s).
    pub velocity_counts_s: i32,
}

/// A drive fault, latched until a fault reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveFault {
    /// The EMCY error code.
    pub code: u16,
}

/// One drive node.
#[derive(Debug, Clone)]
pub struct Drive {
    node: NodeId,
    params: DriveParams,
    description: Arc<DriveDescription>,
    od: ObjectDictionary,
    sdo: SdoServer,
    nmt: NmtState,
    state: DriveState,
    fault: Option<DriveFault>,
    previous_controlword: u16,
    /// A synchronous RPDO's payload, applied at the next SYNC.
    latched_rpdo: Option<Frame>,
    /// When the wall-clock RPDO watchdog was last fed (an RPDO, or see
    /// [`DriveParams::heartbeat_feeds_rpdo_timeout`]).
    last_rpdo: Option<Instant>,
    syncs_without_rpdo: u32,
    syncs: u32,
    master_last_seen: Option<Instant>,
    next_heartbeat: Option<Instant>,
    /// While stopping: the velocity loop's reference on its ramp to zero (rad/s).
    stop_ramp: Option<f64>,
    /// While stopping: the velocity loop's last torque (N m).
    stop_torque_nm: f64,
    /// Position actual 0x6064 less the encoder's reading (counts): zero for an absolute
    /// encoder until homing; `None` for an incremental one until its first reading, which
    /// reads [`DriveParams::power_on_counts`]. Application data: a reset of communication
    /// keeps it, a reset of the node loses it.
    position_offset_counts: Option<i64>,
    homing: Homing,
}

impl Drive {
    /// A drive that has just powered on: it sends its boot-up message from the first poll.
    pub fn power_on(
        node: NodeId,
        params: DriveParams,
        description: Arc<DriveDescription>,
        now: Instant,
        out: &mut Vec<Frame>,
    ) -> Self {
        let mut od = ObjectDictionary::power_on(node.raw(), &params, &description);
        if let Some(counts) = params.power_on_counts {
            od.set(0x6064, 0, Value::I32(counts));
        }
        let mut drive = Drive {
            node,
            params,
            od,
            description,
            sdo: SdoServer::new(node),
            nmt: NmtState::PreOperational,
            state: DriveState::SwitchOnDisabled,
            fault: None,
            previous_controlword: 0,
            latched_rpdo: None,
            last_rpdo: None,
            syncs_without_rpdo: 0,
            syncs: 0,
            master_last_seen: None,
            next_heartbeat: None,
            stop_ramp: None,
            stop_torque_nm: 0.0,
            position_offset_counts: params.power_on_counts.map_or(Some(0), |_| None),
            homing: Homing::new(params.homing, i64::from(params.motor_counts_per_rev())),
        };
        drive.boot(now, out);
        drive
    }

    fn boot(&mut self, now: Instant, out: &mut Vec<Frame>) {
        out.push(encode_heartbeat(self.node, NmtState::BootUp));
        self.nmt = NmtState::PreOperational;
        self.master_last_seen = None;
        self.next_heartbeat = Some(now);
        self.update_status();
    }

    /// The node id.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The CiA 402 state.
    pub fn state(&self) -> DriveState {
        self.state
    }

    /// The NMT state.
    pub fn nmt(&self) -> NmtState {
        self.nmt
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<DriveFault> {
        self.fault
    }

    /// The object dictionary (for tests and the recorder).
    pub fn od(&self) -> &ObjectDictionary {
        &self.od
    }

    /// The torque the amplifier puts on the motor now (N m): in Operation Enabled the clipped
    /// target (in homing mode its position loop's), the velocity loop's while stopping (Quick
    /// Stop Active, Fault Reaction Active), zero otherwise.
    pub fn torque_nm(&self) -> f64 {
        match self.state {
            DriveState::OperationEnabled if self.in_homing_mode() => self.homing.torque_nm(),
            DriveState::OperationEnabled => self.permille_to_nm(self.clipped_target_permille()),
            DriveState::QuickStopActive | DriveState::FaultReactionActive => self.stop_torque_nm,
            _ => 0.0,
        }
    }

    /// The amplifier's torque command over the next `dt_s` with the joint at `position_rad`
    /// and `velocity_rad_s`: in homing mode its position loop's ([`homing`]); while stopping,
    /// its velocity loop follows a reference ramping from the speed the stop began at to zero
    /// at the quick stop deceleration 0x6085; within max torque 0x6072.
    pub fn motor_torque(&mut self, position_rad: f64, velocity_rad_s: f64, dt_s: f64) -> f64 {
        let counts_per_rad = f64::from(self.params.counts_per_rev) / TAU;
        let joint = Joint {
            position_counts: position_rad * counts_per_rad,
            velocity_counts_s: velocity_rad_s * counts_per_rad,
        };
        if self.in_homing_mode() {
            if let Some(home_counts) = self.homing.cycle(joint, &self.homing_settings(), dt_s) {
                // Referenced: position actual reads the home offset at the home position.
                self.position_offset_counts = Some(self.od.int(0x607C, 0) - home_counts);
            }
            return self.homing.torque_nm();
        }
        self.homing.idle(joint.position_counts);
        if !matches!(self.state, DriveState::QuickStopActive | DriveState::FaultReactionActive) {
            (self.stop_ramp, self.stop_torque_nm) = (None, 0.0);
            return self.torque_nm();
        }
        let step = self.od.int(0x6085, 0) as f64 * TAU / f64::from(self.params.counts_per_rev) * dt_s;
        let limit = self.permille_to_nm(self.od.int(0x6072, 0));
        let reference = self.stop_ramp.get_or_insert(velocity_rad_s);
        self.stop_torque_nm = (self.params.quick_stop_damping_nms * (*reference - velocity_rad_s)).clamp(-limit, limit);
        *reference = if *reference > 0.0 { (*reference - step).max(0.0) } else { (*reference + step).min(0.0) };
        self.stop_torque_nm
    }

    /// After the joint moved: a stop that has brought it to rest ends, in Switch On Disabled
    /// (quick stop option code 2) or Fault (a fault reaction); option code 6 keeps holding it
    /// in Quick Stop Active.
    pub fn settle(&mut self, velocity_rad_s: f64) {
        let at_rest = self.stop_ramp == Some(0.0) && velocity_rad_s.abs() < self.params.quick_stop_done_rad_s;
        self.state = match self.state {
            DriveState::QuickStopActive if at_rest && self.od.int(0x605A, 0) == QUICK_STOP_THEN_DISABLE => {
                DriveState::SwitchOnDisabled
            }
            DriveState::FaultReactionActive if at_rest => DriveState::Fault,
            state => state,
        };
        self.update_status();
    }

    /// Whether the holding brake output is set: by the master where 0x60FE:02 hands it bit 0,
    /// and always while the power stage is off (as drives close the brake when they stop
    /// holding the joint).
    pub fn brake_engaged(&self) -> bool {
        let commanded = self.od.int(0x60FE, 1) & self.od.int(0x60FE, 2) & i64::from(DIGITAL_OUTPUT_BRAKE) != 0;
        commanded || !self.powered()
    }

    fn powered(&self) -> bool {
        use DriveState::*;
        matches!(self.state, OperationEnabled | QuickStopActive | FaultReactionActive)
    }

    /// In Operation Enabled in homing mode: the drive moves the joint itself.
    fn in_homing_mode(&self) -> bool {
        self.state == DriveState::OperationEnabled && self.od.int(0x6060, 0) == MODE_HOMING
    }

    /// The homing objects, and the loop's gains per count.
    fn homing_settings(&self) -> homing::Settings {
        let rad_per_count = TAU / f64::from(self.params.counts_per_rev);
        homing::Settings {
            switch_speed_counts_s: self.od.int(0x6099, 1) as f64,
            index_speed_counts_s: self.od.int(0x6099, 2) as f64,
            acceleration_counts_s2: self.od.int(0x609A, 0) as f64,
            max_torque_nm: self.permille_to_nm(self.od.int(0x6072, 0)),
            stiffness_nm_per_count: self.params.homing.stiffness_nm_per_rad * rad_per_count,
            damping_nm_per_count_s: self.params.quick_stop_damping_nms * rad_per_count,
        }
    }

    fn clipped_target_permille(&self) -> i64 {
        let max = self.od.int(0x6072, 0);
        self.od.int(0x6071, 0).clamp(-max, max)
    }

    /// N m at the joint of a torque in ‰ of the motor's rated torque.
    fn permille_to_nm(&self, permille: i64) -> f64 {
        permille as f64 * self.od.int(0x6076, 0) as f64 * 1e-6 * self.params.gear_ratio
    }

    /// Handles a frame from the bus.
    pub fn handle(&mut self, frame: &Frame, now: Instant, out: &mut Vec<Frame>) {
        match Cob::classify(frame.id()) {
            Some(Cob::Nmt) => {
                if let Ok((command, target)) = NmtCommand::decode(frame) {
                    if target == NmtTarget::All || target == NmtTarget::Node(self.node) {
                        self.nmt_command(command, now, out);
                    }
                }
            }
            Some(Cob::SdoRequest(n)) if n == self.node => {
                if let Some(reply) = self.sdo.handle(frame, &mut self.od) {
                    out.push(reply);
                }
                // A controlword written by SDO acts like one from a PDO.
                self.apply_controlword(out);
            }
            Some(Cob::Rpdo1(n)) if n == self.node => self.rpdo(frame, now, out),
            Some(Cob::Heartbeat(master)) => {
                let consumer = self.od.int(0x1016, 1) as u32;
                if (consumer >> 16) as u8 == master.raw() && decode_heartbeat(frame).is_ok() {
                    self.master_last_seen = Some(now);
                    if self.params.heartbeat_feeds_rpdo_timeout {
                        self.last_rpdo = self.last_rpdo.map(|_| now);
                    }
                }
            }
            _ => {}
        }
    }

    fn nmt_command(&mut self, command: NmtCommand, now: Instant, out: &mut Vec<Frame>) {
        let leaving_operational = self.nmt == NmtState::Operational && command != NmtCommand::Start;
        if leaving_operational && self.state == DriveState::OperationEnabled {
            self.abort_connection(EMCY_COMMUNICATION, out);
        }
        match command {
            NmtCommand::Start => self.nmt = NmtState::Operational,
            NmtCommand::Stop => self.nmt = NmtState::Stopped,
            NmtCommand::EnterPreOperational => self.nmt = NmtState::PreOperational,
            NmtCommand::ResetNode => {
                *self = Drive::power_on(self.node, self.params, self.description.clone(), now, out);
            }
            NmtCommand::ResetCommunication => {
                let application = self.od.clone();
                let fresh = ObjectDictionary::power_on(self.node.raw(), &self.params, &self.description);
                self.od = fresh.with_application_of(&application);
                self.boot(now, out);
            }
        }
    }

    fn rpdo(&mut self, frame: &Frame, now: Instant, out: &mut Vec<Frame>) {
        let cob_id = self.od.int(0x1400, 1) as u32;
        if self.nmt != NmtState::Operational || cob_id & PDO_INVALID != 0 {
            return;
        }
        self.last_rpdo = Some(now);
        self.syncs_without_rpdo = 0;
        if self.od.int(0x1400, 2) <= 240 {
            self.latched_rpdo = Some(*frame);
        } else if self.od.unpack(0x1600, frame.data()).is_ok() {
            self.apply_controlword(out);
        }
    }

    /// A SYNC: apply a latched synchronous RPDO, sample the actual values, send the TPDOs due.
    pub fn sync(&mut self, actuals: Actuals, out: &mut Vec<Frame>) {
        if self.nmt != NmtState::Operational {
            return;
        }
        self.syncs = self.syncs.wrapping_add(1);
        if let Some(frame) = self.latched_rpdo.take() {
            if self.od.unpack(0x1600, frame.data()).is_ok() {
                self.apply_controlword(out);
            }
        }
        if self.state == DriveState::OperationEnabled {
            self.syncs_without_rpdo += 1;
            if self.syncs_without_rpdo > self.params.rpdo_timeout_syncs {
                self.abort_connection(EMCY_RPDO_TIMEOUT, out);
            }
        }
        let reading = i64::from(actuals.position_counts);
        let power_on = i64::from(self.params.power_on_counts.unwrap_or(0));
        let offset = *self.position_offset_counts.get_or_insert(power_on - reading);
        // A 32-bit counter: it wraps.
        self.od.set(0x6064, 0, Value::I32((reading + offset) as i32));
        self.od.set(0x606C, 0, Value::I32(actuals.velocity_counts_s));
        if self.od.has(0x60FD, 0) {
            let switch = if self.homing.home_switch_active() { DIGITAL_INPUT_HOME_SWITCH } else { 0 };
            self.od.set(0x60FD, 0, Value::U32(switch));
        }
        let rated = self.od.int(0x6076, 0).max(1) as f64 * self.params.gear_ratio;
        let torque_permille = (self.torque_nm() * 1e6 / rated).round().clamp(i16::MIN.into(), i16::MAX.into());
        self.od.set(0x6077, 0, Value::I16(torque_permille as i16));
        self.update_status();
        for (comm, mapping, is_tpdo) in od::PDOS {
            let cob_id = self.od.int(comm, 1) as u32;
            let kind = self.od.int(comm, 2) as u32;
            if !is_tpdo || cob_id & PDO_INVALID != 0 || kind == 0 || kind > 240 || self.syncs % kind != 0 {
                continue;
            }
            if let Ok(payload) = self.od.pack(mapping) {
                if let Ok(frame) = Frame::from_raw((cob_id & 0x7FF) as u16, &payload) {
                    out.push(frame);
                }
            }
        }
    }

    /// Time-driven duties: the heartbeat, and the master-heartbeat and RPDO watchdogs. Returns
    /// when it next needs to run.
    pub fn poll(&mut self, now: Instant, out: &mut Vec<Frame>) -> Option<Instant> {
        let period_ms = self.od.int(0x1017, 0) as u64;
        if let Some(due) = self.next_heartbeat.filter(|due| period_ms > 0 && *due <= now) {
            out.push(encode_heartbeat(self.node, self.nmt));
            let period = Duration::from_millis(period_ms);
            // After a stall, resume the period from now rather than catching up in a burst.
            self.next_heartbeat = Some(if due + period > now { due + period } else { now + period });
        }
        let consumer = self.od.int(0x1016, 1) as u32;
        let consumer_time = Duration::from_millis(u64::from(consumer & 0xFFFF));
        if let Some(seen) = self.master_last_seen.filter(|_| consumer & 0xFFFF != 0) {
            if now.duration_since(seen) > consumer_time {
                // Reported once per loss; monitoring restarts with the next heartbeat.
                self.master_last_seen = None;
                self.abort_connection(EMCY_HEARTBEAT, out);
            }
        }
        if self.state == DriveState::OperationEnabled
            && self.last_rpdo.is_some_and(|last| now.duration_since(last) > self.params.rpdo_timeout)
        {
            self.abort_connection(EMCY_RPDO_TIMEOUT, out);
        }
        let mut next = self.next_heartbeat.filter(|_| period_ms > 0);
        if let Some(seen) = self.master_last_seen.filter(|_| consumer & 0xFFFF != 0) {
            let deadline = seen + consumer_time + Duration::from_millis(1);
            next = Some(next.map_or(deadline, |n| n.min(deadline)));
        }
        if let Some(last) = self.last_rpdo.filter(|_| self.state == DriveState::OperationEnabled) {
            let deadline = last + self.params.rpdo_timeout + Duration::from_millis(1);
            next = Some(next.map_or(deadline, |n| n.min(deadline)));
        }
        next
    }

    /// The master is lost (`code` says how): EMCY, and in Operation Enabled or Quick Stop Active
    /// the abort connection option code 0x6007's reaction: a fault (1), disable voltage (2:
    /// torque off), quick stop (3), or nothing (0).
    fn abort_connection(&mut self, code: u16, out: &mut Vec<Frame>) {
        // A fault reaction already under way is not the master's to change.
        let holding = matches!(self.state, DriveState::OperationEnabled | DriveState::QuickStopActive);
        let reaction = if holding { self.od.int(0x6007, 0) } else { 0 };
        if reaction == ABORT_FAULT {
            return self.raise(code, REGISTER_COMMUNICATION, out);
        }
        if let ABORT_DISABLE_VOLTAGE | ABORT_QUICK_STOP = reaction {
            let disable = reaction == ABORT_DISABLE_VOLTAGE;
            self.state = if disable { DriveState::SwitchOnDisabled } else { self.quick_stop() };
            // A set-point latched from the lost master is not applied.
            self.latched_rpdo = None;
            self.update_status();
        }
        out.push(Emergency { node: self.node, code, register: REGISTER_COMMUNICATION, vendor: [0; 5] }.encode());
    }

    /// The state a quick stop command leads to from Operation Enabled (or keeps).
    fn quick_stop(&self) -> DriveState {
        match self.state {
            DriveState::OperationEnabled if self.od.int(0x605A, 0) == QUICK_STOP_DISABLE => {
                DriveState::SwitchOnDisabled
            }
            DriveState::OperationEnabled | DriveState::QuickStopActive => DriveState::QuickStopActive,
            _ => DriveState::SwitchOnDisabled,
        }
    }

    /// Raises a drive fault: EMCY, the fault reaction (0x605E: with the power stage on, 2 stops
    /// the joint on the quick stop ramp first, 0 takes the torque off at once), then Fault
    /// until a fault reset.
    pub fn raise(&mut self, code: u16, register: u8, out: &mut Vec<Frame>) {
        let register = register | REGISTER_GENERIC;
        self.fault = Some(DriveFault { code });
        let ramp = self.powered() && self.od.int(0x605E, 0) == FAULT_REACTION_RAMP;
        self.state = if ramp { DriveState::FaultReactionActive } else { DriveState::Fault };
        self.latched_rpdo = None;
        self.od.set(0x1001, 0, Value::U8(register));
        self.od.set(0x603F, 0, Value::U16(code));
        self.update_status();
        out.push(Emergency { node: self.node, code, register, vendor: [0; 5] }.encode());
    }

    /// The controlword state machine (CiA 402 §6.2, table 28 and figure 13).
    fn apply_controlword(&mut self, out: &mut Vec<Frame>) {
        let cw = self.od.int(0x6040, 0) as u16;
        let rising = |bit: u16| cw & bit != 0 && self.previous_controlword & bit == 0;
        let (rising_reset, rising_start) = (rising(0x80), rising(CW_HOMING_START));
        self.previous_controlword = cw;
        let shutdown = cw & 0x87 == 0x06;
        let switch_on = cw & 0x8F == 0x07;
        let enable = cw & 0x8F == 0x0F;
        let disable_voltage = cw & 0x82 == 0x00;
        let quick_stop = cw & 0x86 == 0x02;
        use DriveState::*;
        let mode_ok = matches!(self.od.int(0x6060, 0), MODE_CST | MODE_HOMING);
        self.state = match self.state {
            Fault if rising_reset => {
                self.fault = None;
                self.od.set(0x1001, 0, Value::U8(0));
                self.od.set(0x603F, 0, Value::U16(0));
                out.push(Emergency { node: self.node, code: 0, register: 0, vendor: [0; 5] }.encode());
                SwitchOnDisabled
            }
            SwitchOnDisabled if shutdown => ReadyToSwitchOn,
            ReadyToSwitchOn | SwitchedOn | OperationEnabled if disable_voltage => SwitchOnDisabled,
            ReadyToSwitchOn | SwitchedOn | OperationEnabled if quick_stop => self.quick_stop(),
            SwitchedOn | OperationEnabled if shutdown => ReadyToSwitchOn,
            ReadyToSwitchOn if switch_on => SwitchedOn,
            ReadyToSwitchOn | SwitchedOn if enable => {
                if mode_ok {
                    self.syncs_without_rpdo = 0;
                    self.last_rpdo = None;
                    // Homing mode's loop starts afresh where the joint is.
                    self.homing.leave();
                    OperationEnabled
                } else {
                    SwitchedOn
                }
            }
            OperationEnabled if switch_on => SwitchedOn,
            QuickStopActive if disable_voltage => SwitchOnDisabled,
            state => state,
        };
        self.command_homing(cw, rising_start);
        self.update_status();
    }

    /// Homing mode's controlword bits: halt (8) or bit 4 cleared interrupt a procedure, a
    /// rising edge of bit 4 starts one with method 0x6098. Outside homing mode none runs.
    fn command_homing(&mut self, cw: u16, rising_start: bool) {
        if !self.in_homing_mode() {
            self.homing.leave();
        } else if cw & CW_HALT != 0 || cw & CW_HOMING_START == 0 {
            self.homing.interrupt();
        } else if rising_start {
            self.homing.start(self.od.int(0x6098, 0));
        }
    }

    fn update_status(&mut self) {
        let mut word = Statusword::of(self.state).0;
        let mode = self.od.int(0x6060, 0);
        self.od.set(0x6061, 0, Value::I8(mode as i8));
        let cw = self.od.int(0x6040, 0);
        if !matches!(mode, MODE_CST | MODE_HOMING) && cw & 0x8F == 0x0F {
            word |= STATUS_WARNING;
        }
        let enabled = self.state == DriveState::OperationEnabled;
        if enabled && mode != MODE_HOMING && self.clipped_target_permille() != self.od.int(0x6071, 0) {
            word |= STATUS_INTERNAL_LIMIT;
        }
        if mode == MODE_HOMING {
            word |= self.homing.status_bits(enabled);
        }
        self.od.set(0x6041, 0, Value::U16(word));
    }
}
