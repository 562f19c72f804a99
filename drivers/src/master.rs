//! The CANopen master for `N` CiA 402 drives: frame dispatch, bring-up and drive commands.
//!
//! The per-cycle part lives in [`crate::cycle`]; this module owns the state both share.

use std::thread;
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::bus::{BusError, BusEvent, BusFaults, CanBus};
use crate::bus_load::{FrameSet, Traffic};
use crate::canopen::emcy::Emergency;
use crate::canopen::heartbeat::{decode_heartbeat, HeartbeatConsumer, HeartbeatProducer, NodeHealth};
use crate::canopen::nmt::{NmtCommand, NmtState, NmtTarget};
use crate::canopen::pdo::{Tpdo1, Tpdo2};
use crate::canopen::sdo::{ObjectAddr, SdoClient, SdoError};
use crate::canopen::sync::SyncProducer;
use crate::canopen::{Cob, DecodeError, NodeId};
use crate::cia402::{ConfigError, DriveConfig, ScaleError, MODES_OF_OPERATION_DISPLAY, MODE_CST, RATED_TORQUE};
use crate::cia402::{DriveState, DriveTarget, StateMachine, Statusword};
use crate::cia402::{Identity, TorqueScale, DEVICE_TYPE, PRODUCT_CODE, PROFILE_402, REVISION_NUMBER, VENDOR_ID};
use crate::cia402::{ENCODER_INCREMENTS, ENCODER_MOTOR_REVOLUTIONS};
use crate::frame::Frame;
use crate::homing::HomingRun;
use crate::service_sdo::{Progress, ServiceError, ServiceOutcome, ServiceRequest, ServiceSdo};

// How often a waiting master wakes to produce its heartbeat.
const SERVICE_INTERVAL: Duration = Duration::from_millis(5);

/// Master-wide settings.
#[derive(Clone, Copy, Debug)]
pub struct MasterConfig<const N: usize> {
    /// The master's own node id (its heartbeat is 0x700 + this; drives consume it).
    pub node: NodeId,
    /// The master's heartbeat period.
    pub heartbeat_period: Duration,
    /// The drives, in axis order.
    pub drives: [DriveConfig; N],
    /// SDO timeouts.
    pub sdo: SdoClient,
    /// SYNC with or without counter.
    pub sync: SyncProducer,
    /// The bus cycle used while enabling the drives.
    pub cycle_period: Duration,
    /// How long bring-up waits for each drive's boot-up (or heartbeat).
    pub boot_timeout: Duration,
    /// How long bring-up waits for all drives to reach Operation enabled.
    pub enable_timeout: Duration,
    /// A drive's TPDO1 counts as its heartbeat too. For lockstep pacing on simulated drives,
    /// where the master and the drives' process stall each other on a loaded machine: a drive
    /// that answers the SYNCs is alive whatever the wall clock says of its heartbeat (a drive
    /// that falls silent is still caught by its missing TPDOs). Never for a real bus.
    pub tpdo_proves_alive: bool,
}

impl<const N: usize> MasterConfig<N> {
    /// Defaults: 100 ms master heartbeat, 1 ms cycle, 2 s boot and enable timeouts.
    pub fn new(node: NodeId, drives: [DriveConfig; N]) -> Self {
        Self {
            node,
            heartbeat_period: Duration::from_millis(100),
            drives,
            sdo: SdoClient::default(),
            sync: SyncProducer::new(),
            cycle_period: Duration::from_millis(1),
            boot_timeout: Duration::from_secs(2),
            enable_timeout: Duration::from_secs(2),
            tpdo_proves_alive: false,
        }
    }

    /// The frames this configuration puts on the bus: per cycle the SYNC, each drive's RPDO1
    /// and TPDO1 (and TPDO2 where configured); on their timers the master's and the drives'
    /// heartbeats. EMCYs and SDOs are events, not budgeted.
    pub fn frame_set(&self) -> FrameSet {
        let set = FrameSet::default().per_cycle(self.sync.data_bytes()).every(1, self.heartbeat_period);
        self.drives.iter().fold(set, |set, d| {
            let set = set.per_cycle(d.rpdo1_bytes()).per_cycle(8).every(1, d.heartbeat_period);
            if d.velocity_tpdo {
                set.per_cycle(4)
            } else {
                set
            }
        })
    }
}

/// Frames the master received and ignored, by reason. Counting never allocates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameCounters {
    /// A COB-ID the master does not consume (outside the predefined set, or a master-side
    /// object such as another master's SYNC or RPDO, or a stray SDO response).
    pub unexpected_cob_id: u64,
    /// A drive-side object from a node that is not one of the configured drives.
    pub unknown_node: u64,
    /// The right COB-ID with the wrong number of bytes.
    pub wrong_length: u64,
    /// A field with an undefined value (e.g. an unknown NMT state in a heartbeat).
    pub invalid_value: u64,
    /// A TPDO that arrived after its cycle's deadline.
    pub late_tpdo: u64,
    /// Error frames (and in-memory fault reports).
    pub bus_faults: u64,
}

impl FrameCounters {
    fn count(&mut self, err: DecodeError) {
        match err {
            DecodeError::UnexpectedCobId(_) => self.unexpected_cob_id += 1,
            DecodeError::WrongLength { .. } => self.wrong_length += 1,
            DecodeError::InvalidValue { .. } => self.invalid_value += 1,
        }
    }
}

/// Why bring-up failed.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum BringUpError {
    /// The configuration cannot be written.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The transport failed.
    #[error("bring-up: {0}")]
    Bus(#[from] BusError),
    /// A configuration write or read failed.
    #[error("bring-up: {0}")]
    Sdo(#[from] SdoError),
    /// No boot-up, heartbeat or SDO answer from the drive, even after an NMT reset
    /// communication.
    #[error("{0}: no boot-up, heartbeat or SDO answer")]
    NoBootUp(NodeId),
    /// The device type 0x1000 is not a CiA 402 drive's.
    #[error("{node}: device type 0x1000 is {got:#010x}, not a CiA 402 drive (profile 0x0192)")]
    NotADrive {
        /// The drive.
        node: NodeId,
        /// What 0x1000 reads.
        got: u32,
    },
    /// The identity 0x1018 is not the configured one: another drive than its data sheet's.
    #[error("{node}: {what} {addr} is {got:#010x}, the configured drive's is {expected:#010x}")]
    WrongIdentity {
        /// The drive.
        node: NodeId,
        /// Which part.
        what: &'static str,
        /// Its object.
        addr: ObjectAddr,
        /// What the configuration (its data sheet) says.
        expected: u32,
        /// What the drive reports.
        got: u32,
    },
    /// Another master runs the bus: a probe must not ask its drives meanwhile.
    #[error("another master runs the bus ({what} heard, this master being {node}): stop it before probing")]
    AnotherMaster {
        /// This master's node id, which the other one uses too (or another, producing SYNCs).
        node: NodeId,
        /// What was heard.
        what: &'static str,
    },
    /// The rated torque the drive reports cannot express the configured joint torque limit in
    /// its max torque 0x6072.
    #[error("{node}: rated torque 0x6076:00 reads {rated_mnm} mN m: {source}")]
    RatedTorque {
        /// The drive.
        node: NodeId,
        /// What 0x6076 reads.
        rated_mnm: u32,
        /// Why the limit does not fit.
        source: ScaleError,
    },
    /// The drive's encoder resolution 0x608F is not the configured one.
    #[error(
        "{node}: position encoder resolution 0x608F reads {increments} increments per {revolutions} motor \
         revolution(s); the configuration has {configured} counts per motor revolution"
    )]
    EncoderResolution {
        /// The drive.
        node: NodeId,
        /// 0x608F:01.
        increments: u32,
        /// 0x608F:02.
        revolutions: u32,
        /// The configured counts per motor revolution.
        configured: u32,
    },
    /// A start-up SDO of the drive's commissioning reads back otherwise than written.
    #[error("{node}: start-up SDO {addr} reads back {read:02x?} after {wrote:02x?} was written")]
    StartupSdoNotTaken {
        /// The drive.
        node: NodeId,
        /// The object.
        addr: ObjectAddr,
        /// What was written (little-endian bytes).
        wrote: Vec<u8>,
        /// What it reads.
        read: Vec<u8>,
    },
    /// The drive did not accept cyclic synchronous torque mode.
    #[error("{node}: modes of operation display is {got}, expected {MODE_CST} (CST)")]
    WrongMode {
        /// The drive.
        node: NodeId,
        /// What 0x6061 reads.
        got: i8,
    },
    /// A drive did not reach Operation enabled in time.
    #[error("{node}: still {state:?} after the enable timeout (last EMCY: {emcy:?})")]
    EnableTimeout {
        /// The drive.
        node: NodeId,
        /// Its last reported state (`None`: no TPDO or undefined statusword).
        state: Option<DriveState>,
        /// Its last emergency, if any.
        emcy: Option<Emergency>,
    },
}

/// A step of [`Master::bring_up_reporting`] done.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BringUpStep {
    /// A drive was found: by its boot-up or heartbeat, or (booted before the master, silent)
    /// by an SDO read of its device type.
    Found {
        /// The drive.
        node: NodeId,
        /// Found by SDO.
        by_sdo: bool,
        /// How long it took.
        after: Duration,
    },
    /// A drive's identity was checked and its configuration written and verified.
    Configured {
        /// The drive.
        node: NodeId,
        /// The SDO writes (the master's and the start-up SDOs).
        writes: usize,
        /// Its rated torque (mN m), the unit of its ‰ torques.
        rated_mnm: u32,
        /// How long it took.
        after: Duration,
    },
    /// Every drive was started and reached Operation Enabled.
    Enabled {
        /// How long enabling took.
        after: Duration,
    },
}

impl core::fmt::Display for BringUpStep {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            BringUpStep::Found { node, by_sdo, after } => {
                let how = if by_sdo {
                    "answering an SDO (it booted before the master)"
                } else {
                    "by its boot-up or heartbeat"
                };
                write!(f, "{node}: found {how} after {after:.0?}")
            }
            BringUpStep::Configured { node, writes, rated_mnm, after } => write!(
                f,
                "{node}: a CiA 402 drive as configured, {writes} SDO writes taken, rated torque {rated_mnm} mN m \
                 ({after:.0?})"
            ),
            BringUpStep::Enabled { after } => write!(f, "every drive operational and enabled ({after:.0?})"),
        }
    }
}

/// What [`Master::probe`] read of a drive.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Probe {
    /// Device type 0x1000.
    pub device_type: u32,
    /// Vendor-ID 0x1018:01.
    pub vendor_id: u32,
    /// Product code 0x1018:02.
    pub product_code: u32,
    /// Revision number 0x1018:03, where the drive has one.
    pub revision: Option<u32>,
    /// Rated torque 0x6076 (mN m).
    pub rated_torque_mnm: u32,
}

/// Who started the service SDO transfer, and takes its outcome.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ServiceOwner {
    /// [`Master::start_service`]'s caller.
    Operator,
    /// The homing run's mode changes.
    Homing,
}

/// Per-drive state kept by the master.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Drive {
    pub(crate) config: DriveConfig,
    pub(crate) sm: StateMachine,
    pub(crate) status: Option<Statusword>,
    pub(crate) last_emcy: Option<Emergency>,
    // The "set brake" output RPDO1 carries (with a brake configured).
    pub(crate) brake_engaged: bool,
    // Filled while a cycle collects its TPDOs.
    pub(crate) tpdo1: Option<Tpdo1>,
    pub(crate) tpdo2: Option<Tpdo2>,
    pub(crate) new_emcy: Option<Emergency>,
    pub(crate) late: bool,
}

/// A CANopen master for `N` CiA 402 drives on one bus.
///
/// Typical use: [`Master::new`], [`bring_up`](Master::bring_up), then per cycle
/// [`begin_cycle`](Master::begin_cycle) and [`finish_cycle`](Master::finish_cycle). See the
/// crate documentation for an example.
pub struct Master<B: CanBus, const N: usize> {
    pub(crate) bus: B,
    pub(crate) drives: [Drive; N],
    pub(crate) heartbeats: HeartbeatConsumer<N>,
    pub(crate) producer: HeartbeatProducer,
    pub(crate) sync: SyncProducer,
    pub(crate) counters: FrameCounters,
    pub(crate) faults: BusFaults,
    pub(crate) collecting: bool,
    traffic: Traffic,
    sdo: SdoClient,
    /// Service access while the cycle runs, and the outcome of its last transfer until its
    /// owner takes it.
    service: ServiceSdo,
    service_owner: ServiceOwner,
    service_outcome: Option<ServiceOutcome>,
    /// The homing run in progress.
    pub(crate) homing: Option<HomingRun>,
    cycle_period: Duration,
    boot_timeout: Duration,
    pub(crate) enable_timeout: Duration,
    tpdo_proves_alive: bool,
}

impl<B: CanBus, const N: usize> Master<B, N> {
    /// A master on `bus`. Checks the configuration (distinct nodes, writable times); sends
    /// nothing yet.
    pub fn new(bus: B, config: MasterConfig<N>) -> Result<Self, ConfigError> {
        for (i, d) in config.drives.iter().enumerate() {
            d.sdo_writes()?;
            if config.drives[..i].iter().any(|o| o.node == d.node) || d.node == config.node {
                return Err(ConfigError::DuplicateNode(d.node));
            }
        }
        Ok(Self {
            bus,
            drives: config.drives.map(|config| Drive {
                config,
                sm: StateMachine::new(),
                status: None,
                last_emcy: None,
                brake_engaged: true,
                tpdo1: None,
                tpdo2: None,
                new_emcy: None,
                late: false,
            }),
            heartbeats: HeartbeatConsumer::new(config.drives.map(|d| (d.node, d.heartbeat_timeout))),
            producer: HeartbeatProducer::new(config.node, config.heartbeat_period),
            sync: config.sync,
            counters: FrameCounters::default(),
            faults: BusFaults::NONE,
            collecting: false,
            traffic: Traffic::default(),
            sdo: config.sdo,
            service: ServiceSdo::new(config.sdo.timeout),
            service_owner: ServiceOwner::Operator,
            service_outcome: None,
            homing: None,
            cycle_period: config.cycle_period,
            boot_timeout: config.boot_timeout,
            enable_timeout: config.enable_timeout,
            tpdo_proves_alive: config.tpdo_proves_alive,
        })
    }

    /// The ignored-frame counters.
    pub fn counters(&self) -> FrameCounters {
        self.counters
    }

    /// The frames sent and received so far, bring-up included.
    pub fn traffic(&self) -> Traffic {
        self.traffic
    }

    /// Sends one frame, counting it.
    pub(crate) fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        self.bus.send(frame)?;
        self.traffic.sent.add(frame);
        Ok(())
    }

    /// Receives one event until `deadline`, counting frames.
    pub(crate) fn recv_until(&mut self, deadline: Instant) -> Result<Option<BusEvent>, BusError> {
        let event = self.bus.recv_until(deadline)?;
        if let Some(BusEvent::Frame(frame)) = &event {
            self.traffic.received.add(frame);
        }
        Ok(event)
    }

    /// The heartbeat health of axis `axis` (as of the last cycle or bring-up step).
    pub fn health(&self, axis: usize) -> Option<NodeHealth> {
        self.drives.get(axis).and_then(|d| self.heartbeats.health(d.config.node))
    }

    /// The CiA 402 state axis `axis` last reported (`None` before its first statusword or for
    /// an undefined one).
    pub fn drive_state(&self, axis: usize) -> Option<DriveState> {
        self.drives.get(axis).and_then(|d| d.status).and_then(Statusword::state)
    }

    /// The configuration of axis `axis`.
    pub fn drive_config(&self, axis: usize) -> Option<&DriveConfig> {
        self.drives.get(axis).map(|d| &d.config)
    }

    /// The last emergency received from axis `axis`.
    pub fn last_emergency(&self, axis: usize) -> Option<Emergency> {
        self.drives.get(axis).and_then(|d| d.last_emcy)
    }

    /// Sets what axis `axis` should be doing (out-of-range axes are ignored).
    pub fn set_target(&mut self, axis: usize, target: DriveTarget) {
        if let Some(d) = self.drives.get_mut(axis) {
            d.sm.set_target(target);
        }
    }

    /// Sets every axis's target.
    pub fn set_all_targets(&mut self, target: DriveTarget) {
        for d in &mut self.drives {
            d.sm.set_target(target);
        }
    }

    /// Commands axis `axis`'s holding brake (sent with the next RPDO1); ignored for an axis
    /// without a [`HoldingBrake`](crate::cia402::HoldingBrake). The master engages every brake
    /// at bring-up and does not time anything: the caller engages the brake while the drive
    /// still holds torque and disables it only after the brake's `engage` delay, and moves
    /// only the `release` delay after releasing it, the drive enabled.
    pub fn set_brake(&mut self, axis: usize, engaged: bool) {
        if let Some(d) = self.drives.get_mut(axis) {
            d.brake_engaged = engaged;
        }
    }

    /// What axis `axis`'s brake was last commanded (`true`: engaged); `None` without a brake.
    pub fn brake_engaged(&self, axis: usize) -> Option<bool> {
        self.drives.get(axis).filter(|d| d.config.brake.is_some()).map(|d| d.brake_engaged)
    }

    /// Asks for one fault reset of axis `axis`, sent as a rising edge of controlword bit 7.
    pub fn request_fault_reset(&mut self, axis: usize) {
        if let Some(d) = self.drives.get_mut(axis) {
            d.sm.request_fault_reset();
        }
    }

    /// Sends an NMT command.
    pub fn nmt(&mut self, command: NmtCommand, target: NmtTarget) -> Result<(), BusError> {
        self.send(&command.encode(target))
    }

    /// Starts a service SDO transfer on axis `axis`'s drive while the cycle runs: its frames
    /// go out as the drive answers, the outcome is [`Master::take_service_outcome`]'s. `false`
    /// (nothing sent) while another transfer is in progress (a homing run's mode change
    /// included) or for an unknown axis. Does not allocate.
    pub fn start_service(&mut self, axis: usize, request: ServiceRequest) -> bool {
        axis < N && self.service_free() && self.start_service_for(ServiceOwner::Operator, axis, request)
    }

    /// The outcome of the service transfer [`Master::start_service`] started, once it has
    /// ended; a transfer whose response is overdue ends here, aborted on the drive.
    pub fn take_service_outcome(&mut self) -> Option<ServiceOutcome> {
        self.take_outcome_of(ServiceOwner::Operator)
    }

    pub(crate) fn service_free(&self) -> bool {
        !self.service.busy() && self.service_outcome.is_none()
    }

    pub(crate) fn start_service_for(&mut self, owner: ServiceOwner, axis: usize, request: ServiceRequest) -> bool {
        let node = self.drives[axis].config.node;
        let Some(frame) = self.service.start(node, request, Instant::now()) else { return false };
        self.service_owner = owner;
        if self.send(&frame).is_err() {
            self.end_service_unsent();
        }
        true
    }

    pub(crate) fn take_outcome_of(&mut self, owner: ServiceOwner) -> Option<ServiceOutcome> {
        if self.service_owner != owner {
            return None;
        }
        if let Some(progress) = self.service.poll(Instant::now()) {
            self.carry_out(progress);
        }
        self.service_outcome.take()
    }

    fn carry_out(&mut self, progress: Progress) {
        if let Some(frame) = progress.send {
            if self.send(&frame).is_err() && progress.done.is_none() {
                return self.end_service_unsent();
            }
        }
        if let Some(done) = progress.done {
            self.service_outcome = Some(done);
        }
    }

    // A request that could not be sent ends its transfer (the drive never saw it).
    fn end_service_unsent(&mut self) {
        self.service = ServiceSdo::new(self.sdo.timeout);
        self.service_outcome = Some(Err(ServiceError::Bus));
    }

    fn axis_of(&self, node: NodeId) -> Option<usize> {
        self.drives.iter().position(|d| d.config.node == node)
    }

    /// Sends the master's heartbeat if due.
    pub(crate) fn service_heartbeat(&mut self, now: Instant) -> Result<(), BusError> {
        match self.producer.poll(now, NmtState::Operational) {
            Some(frame) => self.send(&frame),
            None => Ok(()),
        }
    }

    /// Accounts for one received event. Never panics, whatever the frame.
    pub(crate) fn dispatch(&mut self, event: BusEvent, now: Instant) {
        let frame = match event {
            BusEvent::Fault(f) => {
                self.counters.bus_faults += 1;
                self.faults = self.faults.union(f);
                return;
            }
            BusEvent::Frame(frame) => frame,
        };
        let cob = match Cob::classify(frame.id()) {
            Some(cob @ (Cob::Emcy(_) | Cob::Tpdo1(_) | Cob::Tpdo2(_) | Cob::Heartbeat(_))) => cob,
            Some(Cob::SdoResponse(node)) if self.service.busy() => {
                match self.service.on_response(node, &frame, now) {
                    Some(progress) => self.carry_out(progress),
                    None => self.counters.unexpected_cob_id += 1,
                }
                return;
            }
            _ => {
                self.counters.unexpected_cob_id += 1;
                return;
            }
        };
        let Some(axis) = cob.node().and_then(|n| self.axis_of(n)) else {
            self.counters.unknown_node += 1;
            return;
        };
        if let Err(e) = self.accept(axis, cob, &frame, now) {
            self.counters.count(e);
        }
    }

    fn accept(&mut self, axis: usize, cob: Cob, frame: &Frame, now: Instant) -> Result<(), DecodeError> {
        let collecting = self.collecting;
        let drive = &mut self.drives[axis];
        match cob {
            Cob::Heartbeat(_) => {
                let (node, state) = decode_heartbeat(frame)?;
                self.heartbeats.observe(node, state, now);
            }
            Cob::Emcy(_) => {
                let e = Emergency::decode(frame)?;
                drive.last_emcy = Some(e);
                drive.new_emcy = Some(e);
            }
            Cob::Tpdo1(_) => {
                let (node, pdo) = Tpdo1::decode(frame)?;
                if self.tpdo_proves_alive {
                    self.heartbeats.refresh(node, now);
                }
                drive.status = Some(Statusword(pdo.statusword));
                if collecting {
                    drive.tpdo1 = Some(pdo);
                } else {
                    drive.late = true;
                    self.counters.late_tpdo += 1;
                }
            }
            Cob::Tpdo2(_) => {
                let (_, pdo) = Tpdo2::decode(frame)?;
                if collecting {
                    drive.tpdo2 = Some(pdo);
                } else {
                    drive.late = true;
                    self.counters.late_tpdo += 1;
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Takes what the drives still send, keeping the master's heartbeat going, until nothing has
    /// come for `quiet` or `limit` has passed; returns whether the bus went quiet. Drives that
    /// answered the SYNCs of the bring-up late have answered them all then: without this, under
    /// lockstep pacing (the next SYNC when the cycle's TPDOs are in), every later cycle would
    /// take the answer to an older SYNC for its own.
    pub fn await_quiet(&mut self, quiet: Duration, limit: Duration) -> Result<bool, BusError> {
        let give_up = Instant::now() + limit;
        let mut last_frame = Instant::now();
        loop {
            let now = Instant::now();
            if now >= last_frame + quiet {
                return Ok(true);
            }
            if now >= give_up {
                return Ok(false);
            }
            if let Some(event) = self.receive_serviced((last_frame + quiet).min(give_up))? {
                if matches!(event, BusEvent::Frame(_)) {
                    last_frame = Instant::now();
                }
                self.dispatch(event, Instant::now());
            }
        }
    }

    /// Between cycles: keeps the master's heartbeat going and takes what the drives send (their
    /// heartbeats and EMCYs) until `until`. For a cycle that must wait on something else (in
    /// lockstep, the planner) without the drives taking the master for lost.
    pub fn idle(&mut self, until: Instant) -> Result<(), BusError> {
        while Instant::now() < until {
            if let Some(event) = self.receive_serviced(until)? {
                self.dispatch(event, Instant::now());
            }
        }
        Ok(())
    }

    /// One wait for what the drives send with the master's heartbeat going: the next event
    /// before `deadline`, waking at least every [`SERVICE_INTERVAL`] (`None` if nothing came).
    pub(crate) fn receive_serviced(&mut self, deadline: Instant) -> Result<Option<BusEvent>, BusError> {
        let now = Instant::now();
        self.service_heartbeat(now)?;
        self.recv_until(deadline.min(now + SERVICE_INTERVAL))
    }

    // One receive step: dispatches what arrives until `deadline` and hands back an SDO
    // response.
    fn step(&mut self, deadline: Instant) -> Result<Option<Frame>, BusError> {
        match self.receive_serviced(deadline)? {
            Some(BusEvent::Frame(f)) if matches!(Cob::classify(f.id()), Some(Cob::SdoResponse(_))) => Ok(Some(f)),
            Some(event) => {
                self.dispatch(event, Instant::now());
                Ok(None)
            }
            None => Ok(None),
        }
    }

    // Steps until `done` holds or `deadline` passes; returns `done`.
    fn pump_until(&mut self, deadline: Instant, done: impl Fn(&Self) -> bool) -> Result<bool, BusError> {
        while !done(self) {
            if Instant::now() >= deadline {
                return Ok(false);
            }
            if self.step(deadline)?.is_some() {
                // No transfer is running: a stray response.
                self.counters.unexpected_cob_id += 1;
            }
        }
        Ok(true)
    }

    /// Brings every drive from power-on to Operation enabled in CST mode:
    ///
    /// 1. wait for each drive's boot-up (or heartbeat); if silent, ask it by SDO for its device
    ///    type (a drive that booted before the master, its heartbeat off), and if it does not
    ///    answer, NMT reset communication and wait again;
    /// 2. check its device type 0x1000 (CiA 402) and, where configured, its identity 0x1018;
    ///    then NMT pre-operational; where the drive's rated torque is its own, read 0x6076 and
    ///    express the joint's torque limit in it; then the start-up SDO writes of
    ///    [`DriveConfig::sdo_writes`];
    ///    then the drive's start-up SDOs ([`DriveConfig::startup`]), each read back;
    /// 3. verify modes of operation display 0x6061 = 10 (CST);
    /// 4. NMT start, then run cycles with zero torque until every drive is enabled,
    ///    resetting a fault once (rising edge of bit 7) if a drive starts in Fault.
    ///
    /// Every holding brake is engaged throughout and stays so: releasing it is the caller's.
    /// Blocks for up to the configured boot, SDO and enable timeouts; allocates.
    pub fn bring_up(&mut self) -> Result<(), BringUpError> {
        self.bring_up_reporting(|_| {})
    }

    /// [`Master::bring_up`], telling `progress` each drive's steps as they are done.
    pub fn bring_up_reporting(&mut self, mut progress: impl FnMut(BringUpStep)) -> Result<(), BringUpError> {
        for d in &mut self.drives {
            d.brake_engaged = true;
        }
        let mut device_types = [None; N];
        for (axis, device_type) in device_types.iter_mut().enumerate() {
            let since = Instant::now();
            *device_type = self.await_boot(axis)?;
            let node = self.drives[axis].config.node;
            progress(BringUpStep::Found { node, by_sdo: device_type.is_some(), after: since.elapsed() });
        }
        for (axis, device_type) in device_types.into_iter().enumerate() {
            let since = Instant::now();
            let writes = self.configure(axis, device_type)?;
            let config = &self.drives[axis].config;
            let (node, rated_mnm) = (config.node, config.torque.rated_mnm());
            progress(BringUpStep::Configured { node, writes, rated_mnm, after: since.elapsed() });
        }
        for axis in 0..N {
            let node = self.drives[axis].config.node;
            self.nmt(NmtCommand::Start, NmtTarget::Node(node))?;
        }
        let since = Instant::now();
        self.enable_all()?;
        progress(BringUpStep::Enabled { after: since.elapsed() });
        Ok(())
    }

    /// Reads what every drive says it is, by SDO only (no NMT command, no write, no cycle;
    /// refused where another master's SYNC or heartbeat is heard first), and
    /// checks it as [`Master::bring_up`] would: its device type 0x1000 (CiA 402), the configured
    /// identity 0x1018, and, where the drive's rated torque 0x6076 is its own, that the joint's
    /// torque limit fits in it. The drives must be in pre-operational or operational (booted);
    /// blocks for up to the SDO timeouts.
    pub fn probe(&mut self) -> Result<[Probe; N], BringUpError> {
        self.refuse_another_master()?;
        let mut probes = [Probe::default(); N];
        for (axis, probe) in probes.iter_mut().enumerate() {
            let config = self.drives[axis].config;
            let node = config.node;
            let device_type = self.read_u32(node, DEVICE_TYPE)?;
            check_profile(node, device_type)?;
            // Every part of the identity, checked where configured. CiA 301 makes only the
            // vendor-ID mandatory (the data sheet check asks for the product code): a revision
            // number the configuration does not name may be missing.
            let mut read = [None; 3];
            for (slot, (what, addr, expected)) in read.iter_mut().zip(identity_parts(config.identity)) {
                let got = match self.read_u32(node, addr) {
                    Ok(got) => got,
                    Err(SdoError::Aborted { .. }) if addr == REVISION_NUMBER && expected.is_none() => continue,
                    Err(e) => return Err(e.into()),
                };
                if let Some(expected) = expected {
                    check_part(node, what, addr, expected, got)?;
                }
                *slot = Some(got);
            }
            let [Some(vendor_id), Some(product_code), revision] = read else {
                unreachable!("a vendor-ID or product code that could not be read returned above")
            };
            let rated_torque_mnm = self.read_u32(node, RATED_TORQUE)?;
            if config.rated_torque_from_drive {
                joint_torque(&config, rated_torque_mnm)?;
            }
            *probe = Probe { device_type, vendor_id, product_code, revision, rated_torque_mnm };
        }
        Ok(probes)
    }

    /// Listens, sending nothing, for two of this master's heartbeat periods and a cycle: a
    /// SYNC or a heartbeat of this master's node id is another master running the bus (a
    /// daemon), whose SDO client a probe's would collide with on the drives' SDO channels.
    fn refuse_another_master(&mut self) -> Result<(), BringUpError> {
        let node = self.producer.node();
        let until = Instant::now() + self.producer.period() * 2 + self.cycle_period;
        while let Some(event) = self.recv_until(until)? {
            if let BusEvent::Frame(frame) = &event {
                match Cob::classify(frame.id()) {
                    Some(Cob::Sync) => return Err(BringUpError::AnotherMaster { node, what: "a SYNC" }),
                    Some(Cob::Heartbeat(n)) if n == node => {
                        return Err(BringUpError::AnotherMaster { node, what: "a heartbeat of its node id" })
                    }
                    _ => {}
                }
            }
            self.dispatch(event, Instant::now());
        }
        Ok(())
    }

    /// Waits for the drive of `axis` to be there; returns its device type 0x1000 where it
    /// had to be asked for it.
    fn await_boot(&mut self, axis: usize) -> Result<Option<u32>, BringUpError> {
        let node = self.drives[axis].config.node;
        let seen = |m: &Self| m.heartbeats.health(node).is_some_and(|h| h != NodeHealth::NotSeen);
        let half = self.boot_timeout / 2;
        if self.pump_until(Instant::now() + half, seen)? {
            return Ok(None);
        }
        // A drive that booted before us, with its heartbeat disabled, answers an SDO.
        if let Ok(device_type) = self.read_u32(node, DEVICE_TYPE) {
            return Ok(Some(device_type));
        }
        // Else make it announce itself.
        self.nmt(NmtCommand::ResetCommunication, NmtTarget::Node(node))?;
        if self.pump_until(Instant::now() + half, seen)? {
            Ok(None)
        } else {
            Err(BringUpError::NoBootUp(node))
        }
    }

    /// An UNSIGNED32 object of `node`, by SDO.
    fn read_u32(&mut self, node: NodeId, addr: ObjectAddr) -> Result<u32, SdoError> {
        let sdo = self.sdo;
        Ok(u32::from_le_bytes(sdo.upload_exact::<_, 4>(&mut Serviced(self), node, addr)?))
    }

    /// Checks the drive's device type (`device_type`, or read) and identity: a CiA 402 drive,
    /// the configured one (only the configured parts are read).
    fn check_identity(&mut self, axis: usize, device_type: Option<u32>) -> Result<(), BringUpError> {
        let config = self.drives[axis].config;
        let node = config.node;
        let device_type = match device_type {
            Some(known) => known,
            None => self.read_u32(node, DEVICE_TYPE)?,
        };
        check_profile(node, device_type)?;
        for (what, addr, expected) in identity_parts(config.identity) {
            let Some(expected) = expected else { continue };
            let got = self.read_u32(node, addr)?;
            check_part(node, what, addr, expected, got)?;
        }
        Ok(())
    }

    /// Checks and configures one drive; returns the SDO writes it took.
    fn configure(&mut self, axis: usize, device_type: Option<u32>) -> Result<usize, BringUpError> {
        self.check_identity(axis, device_type)?;
        let node = self.drives[axis].config.node;
        self.nmt(NmtCommand::EnterPreOperational, NmtTarget::Node(node))?;
        if self.drives[axis].config.rated_torque_from_drive {
            // The drive's own motor data: its ‰ torques are of this, and the joint's limit
            // in them follows from it.
            let rated_mnm = self.read_u32(node, RATED_TORQUE)?;
            self.drives[axis].config.torque = joint_torque(&self.drives[axis].config, rated_mnm)?;
        }
        if let Some(configured) = self.drives[axis].config.encoder_resolution {
            let increments = self.read_u32(node, ENCODER_INCREMENTS)?;
            let revolutions = self.read_u32(node, ENCODER_MOTOR_REVOLUTIONS)?;
            if u64::from(increments) != u64::from(configured) * u64::from(revolutions) {
                return Err(BringUpError::EncoderResolution { node, increments, revolutions, configured });
            }
        }
        let config = self.drives[axis].config;
        let sdo = self.sdo;
        let writes = config.sdo_writes()?;
        for w in &writes {
            sdo.download(&mut Serviced(self), node, w.addr, w.value())?;
        }
        for w in config.startup.iter() {
            sdo.download(&mut Serviced(self), node, w.addr, w.value())?;
            let read = sdo.upload(&mut Serviced(self), node, w.addr)?;
            if read != w.value() {
                return Err(BringUpError::StartupSdoNotTaken { node, addr: w.addr, wrote: w.value().to_vec(), read });
            }
        }
        let [mode] = sdo.upload_exact::<_, 1>(&mut Serviced(self), node, MODES_OF_OPERATION_DISPLAY)?;
        if mode as i8 != MODE_CST {
            return Err(BringUpError::WrongMode { node, got: mode as i8 });
        }
        Ok(writes.len() + config.startup.iter().count())
    }

    fn enable_all(&mut self) -> Result<(), BringUpError> {
        self.set_all_targets(DriveTarget::Enabled);
        let enabled = |d: &Drive| d.status.and_then(Statusword::state) == Some(DriveState::OperationEnabled);
        let mut reset_done = [false; N];
        let give_up = Instant::now() + self.enable_timeout;
        while Instant::now() < give_up {
            let deadline = Instant::now() + self.cycle_period;
            self.begin_cycle(deadline)?;
            for (axis, done) in reset_done.iter_mut().enumerate() {
                let fault = self.drives[axis].status.and_then(Statusword::state) == Some(DriveState::Fault);
                if fault && !*done {
                    *done = true;
                    self.request_fault_reset(axis);
                }
            }
            self.send_rpdos([0; N])?;
            if self.drives.iter().all(enabled) {
                return Ok(());
            }
            thread::sleep(deadline.saturating_duration_since(Instant::now()));
        }
        let d = self.drives.iter().find(|d| !enabled(d)).unwrap_or(&self.drives[0]);
        Err(BringUpError::EnableTimeout {
            node: d.config.node,
            state: d.status.and_then(Statusword::state),
            emcy: d.last_emcy,
        })
    }
}

/// A CiA 402 drive's device type 0x1000, or the refusal naming it.
fn check_profile(node: NodeId, device_type: u32) -> Result<(), BringUpError> {
    if device_type & 0xFFFF == PROFILE_402 {
        Ok(())
    } else {
        Err(BringUpError::NotADrive { node, got: device_type })
    }
}

/// The parts of a drive's identity 0x1018 (name, object) with the value `identity`, where
/// configured, requires of each.
fn identity_parts(identity: Option<Identity>) -> [(&'static str, ObjectAddr, Option<u32>); 3] {
    [
        ("vendor-ID", VENDOR_ID, identity.map(|id| id.vendor_id)),
        ("product code", PRODUCT_CODE, identity.map(|id| id.product_code)),
        ("revision number", REVISION_NUMBER, identity.and_then(|id| id.revision)),
    ]
}

/// One part of the identity as read, or the refusal naming it.
fn check_part(node: NodeId, what: &'static str, addr: ObjectAddr, expected: u32, got: u32) -> Result<(), BringUpError> {
    if got == expected {
        Ok(())
    } else {
        Err(BringUpError::WrongIdentity { node, what, addr, expected, got })
    }
}

/// The joint's torque scale on a drive whose rated torque 0x6076 reads `rated_mnm`: the same
/// limit at the joint, in its ‰.
fn joint_torque(config: &DriveConfig, rated_mnm: u32) -> Result<TorqueScale, BringUpError> {
    config.torque.with_rated(rated_mnm).map_err(|source| BringUpError::RatedTorque {
        node: config.node,
        rated_mnm,
        source,
    })
}

/// The bus as the SDO client sees it during bring-up: the master keeps producing its
/// heartbeat and accounting for heartbeats and EMCYs while the client waits for responses.
struct Serviced<'a, B: CanBus, const N: usize>(&'a mut Master<B, N>);

impl<B: CanBus, const N: usize> CanBus for Serviced<'_, B, N> {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        self.0.send(frame)
    }

    fn send_error_report(&mut self, faults: BusFaults) -> Result<(), BusError> {
        self.0.bus.send_error_report(faults)
    }

    fn recv_until(&mut self, deadline: Instant) -> Result<Option<BusEvent>, BusError> {
        loop {
            if let Some(f) = self.0.step(deadline)? {
                return Ok(Some(BusEvent::Frame(f)));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }
}
