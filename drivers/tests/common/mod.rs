//! Test support. Here, a scripted CiA 402 drive: answers NMT, SDO (expedited and segmented)
//! and SYNC like a real amplifier, written from the CiA 301/402 byte layouts rather than with
//! the crate's own codecs wherever the crate is the thing under test. In [`candump`], the
//! can-utils log format; in [`dbc`], frames decoded by `scarad.dbc`.
#![allow(dead_code)] // each test binary uses a different part of it

pub mod candump;
pub mod dbc;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering::SeqCst};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use scarad_drivers::bus::{BusEvent, CanBus, MemoryBus};
use scarad_drivers::canopen::NodeId;
use scarad_drivers::cia402::{
    Direction, DriveConfig, DriveState, MasterHeartbeat, PositionScale, Statusword, TorqueScale,
};
use scarad_drivers::{Frame, MasterConfig};

pub fn node(raw: u8) -> NodeId {
    NodeId::new(raw).unwrap()
}

/// Knobs the test flips while the drive runs.
#[derive(Default)]
pub struct Controls {
    pub stop: AtomicBool,
    pub mute_heartbeat: AtomicBool,
    pub mute_tpdo: AtomicBool,
    pub mute_sdo: AtomicBool,
    /// Ignore this many more SDO requests (a lost request or response on a real bus).
    pub ignore_sdo_requests: AtomicU32,
    /// Send segmented upload responses with the toggle bit wrong.
    pub bad_toggle: AtomicBool,
    /// Delay the TPDOs by this many ms after the SYNC.
    pub tpdo_delay_ms: AtomicU32,
    /// Enter Fault and send an EMCY 0x2310 at the next SYNC.
    pub inject_fault: AtomicBool,
}

/// What the drive observed, for assertions.
#[derive(Default)]
pub struct Observed {
    /// Every controlword applied at a SYNC.
    pub controlwords: Vec<u16>,
    /// The digital outputs 0x60FE:01 applied with each controlword, where RPDO1 maps them.
    pub digital_outputs: Vec<Option<u32>>,
    /// The drive's state after each SYNC.
    pub states: Vec<DriveState>,
    pub od: BTreeMap<(u16, u8), Vec<u8>>,
    pub nmt_commands: Vec<u8>,
}

pub struct DriveHandle {
    pub controls: Arc<Controls>,
    pub observed: Arc<Mutex<Observed>>,
    thread: Option<JoinHandle<()>>,
}

impl DriveHandle {
    pub fn od(&self, index: u16, sub: u8) -> Option<Vec<u8>> {
        self.observed.lock().unwrap().od.get(&(index, sub)).cloned()
    }
    pub fn controlwords(&self) -> Vec<u16> {
        self.observed.lock().unwrap().controlwords.clone()
    }
    pub fn last_state(&self) -> Option<DriveState> {
        self.observed.lock().unwrap().states.last().copied()
    }
    /// SYNCs the drive has handled so far.
    pub fn syncs_handled(&self) -> usize {
        self.observed.lock().unwrap().states.len()
    }
    /// Waits (up to 2 s) until the drive has handled more than `syncs` SYNCs.
    pub fn wait_past_sync(&self, syncs: usize) {
        let deadline = Instant::now() + Duration::from_secs(2);
        while self.syncs_handled() <= syncs {
            assert!(Instant::now() < deadline, "the drive did not handle the SYNC");
            thread::sleep(Duration::from_micros(200));
        }
    }
}

impl Drop for DriveHandle {
    fn drop(&mut self) {
        self.controls.stop.store(true, SeqCst);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }
}

struct Segmented {
    index: u16,
    sub: u8,
    data: Vec<u8>,
    pos: usize,
    toggle: u8,
    upload: bool,
}

struct Drive<B> {
    node: u8,
    ep: B,
    od: BTreeMap<(u16, u8), Vec<u8>>,
    operational: bool,
    state: DriveState,
    latched_cw: u16,
    latched_outputs: Option<u32>,
    applied_cw: u16,
    target_torque: i16,
    position: i32,
    next_heartbeat: Option<Instant>,
    seg: Option<Segmented>,
    controls: Arc<Controls>,
    observed: Arc<Mutex<Observed>>,
}

fn send(ep: &mut impl CanBus, id: u16, data: &[u8]) {
    ep.send(&Frame::from_raw(id, data).unwrap()).unwrap();
}

/// Starts a drive on `bus`: it sends its boot-up message at once, like a drive at power-on.
pub fn spawn_drive(bus: &MemoryBus, node_id: u8) -> DriveHandle {
    spawn_drive_on(bus.endpoint(), node_id)
}

/// The scripted drive's identity 0x1018: vendor-ID, product code, revision number.
pub const SCRIPTED_IDENTITY: [u32; 3] = [0x0000_1234, 0x0402_0001, 7];

/// Starts a drive on any transport (SocketCAN for the vcan0 test).
pub fn spawn_drive_on<B: CanBus + Send + 'static>(ep: B, node_id: u8) -> DriveHandle {
    spawn_drive_edited(ep, node_id, |_| {})
}

/// Starts a drive whose object dictionary at power-on `edit` has changed.
pub fn spawn_drive_edited<B: CanBus + Send + 'static>(
    ep: B,
    node_id: u8,
    edit: impl FnOnce(&mut BTreeMap<(u16, u8), Vec<u8>>),
) -> DriveHandle {
    let controls = Arc::new(Controls::default());
    let observed = Arc::new(Mutex::new(Observed::default()));
    let mut od = BTreeMap::new();
    od.insert((0x1000, 0), 0x0002_0192u32.to_le_bytes().to_vec()); // CiA 402 servo drive
    od.insert((0x1008, 0), b"scripted CiA 402 drive".to_vec()); // device name, segmented
    od.insert((0x1017, 0), vec![0, 0]);
    for (sub, value) in (1..).zip(SCRIPTED_IDENTITY) {
        od.insert((0x1018, sub), value.to_le_bytes().to_vec());
    }
    od.insert((0x6061, 0), vec![0]);
    edit(&mut od);
    let mut drive = Drive {
        node: node_id,
        ep,
        od,
        operational: false,
        state: DriveState::SwitchOnDisabled,
        latched_cw: 0,
        latched_outputs: None,
        applied_cw: 0,
        target_torque: 0,
        position: 1000 * i32::from(node_id),
        next_heartbeat: None,
        seg: None,
        controls: Arc::clone(&controls),
        observed: Arc::clone(&observed),
    };
    let thread = thread::spawn(move || drive.run());
    DriveHandle { controls, observed, thread: Some(thread) }
}

impl<B: CanBus> Drive<B> {
    fn run(&mut self) {
        send(&mut self.ep, 0x700 + u16::from(self.node), &[0x00]); // boot-up
        while !self.controls.stop.load(SeqCst) {
            let now = Instant::now();
            self.heartbeat(now);
            if let Ok(Some(BusEvent::Frame(f))) = self.ep.recv_until(now + Duration::from_millis(2)) {
                self.handle(&f);
            }
        }
    }

    fn heartbeat(&mut self, now: Instant) {
        let period = u16::from_le_bytes(self.od[&(0x1017, 0)][..2].try_into().unwrap());
        if period == 0 || self.controls.mute_heartbeat.load(SeqCst) {
            return;
        }
        if self.next_heartbeat.is_none_or(|t| now >= t) {
            self.next_heartbeat = Some(now + Duration::from_millis(period.into()));
            let state = if self.operational { 0x05 } else { 0x7F };
            send(&mut self.ep, 0x700 + u16::from(self.node), &[state]);
        }
    }

    fn handle(&mut self, f: &Frame) {
        let id = f.id().raw();
        let d = f.data();
        let me = u16::from(self.node);
        match id {
            0x000 if d.len() == 2 && (d[1] == 0 || d[1] == self.node) => {
                self.observed.lock().unwrap().nmt_commands.push(d[0]);
                match d[0] {
                    0x01 => self.operational = true,
                    0x02 | 0x80 => self.operational = false,
                    0x81 | 0x82 => {
                        self.operational = false;
                        send(&mut self.ep, 0x700 + me, &[0x00]);
                    }
                    _ => {}
                }
            }
            0x080 => self.on_sync(),
            _ if id == 0x200 + me && d.len() == self.rpdo1_len() && self.operational => {
                self.latched_cw = u16::from_le_bytes([d[0], d[1]]);
                self.target_torque = i16::from_le_bytes([d[2], d[3]]);
                // Mapped third, as the master maps 0x60FE:01.
                self.latched_outputs = (d.len() == 8).then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]]));
            }
            // A lost request: the client's abort that follows its timeout is not one.
            _ if id == 0x600 + me
                && d.len() == 8
                && d[0] != 0x80
                && self.controls.ignore_sdo_requests.fetch_update(SeqCst, SeqCst, |n| n.checked_sub(1)).is_ok() => {}
            _ if id == 0x600 + me && d.len() == 8 && !self.controls.mute_sdo.load(SeqCst) => {
                // A client's abort gets no answer (CiA 301).
                if let Some(reply) = self.sdo(d.try_into().unwrap()) {
                    send(&mut self.ep, 0x580 + me, &reply);
                }
            }
            _ => {}
        }
    }

    fn abort(index: u16, sub: u8, code: u32) -> [u8; 8] {
        let i = index.to_le_bytes();
        let c = code.to_le_bytes();
        [0x80, i[0], i[1], sub, c[0], c[1], c[2], c[3]]
    }

    // The SDO server, from the CiA 301 command byte layouts.
    fn sdo(&mut self, r: [u8; 8]) -> Option<[u8; 8]> {
        if r[0] >> 5 == 4 {
            self.seg = None;
            return None;
        }
        Some(self.sdo_reply(r))
    }

    fn sdo_reply(&mut self, r: [u8; 8]) -> [u8; 8] {
        let index = u16::from_le_bytes([r[1], r[2]]);
        let sub = r[3];
        let i = index.to_le_bytes();
        match r[0] >> 5 {
            1 if r[0] & 0x02 != 0 => {
                // Expedited download; size indicated in bits 2-3.
                let len = if r[0] & 0x01 != 0 { 4 - usize::from((r[0] >> 2) & 3) } else { 4 };
                self.write(index, sub, r[4..4 + len].to_vec());
                [0x60, i[0], i[1], sub, 0, 0, 0, 0]
            }
            1 => {
                self.seg = Some(Segmented { index, sub, data: Vec::new(), pos: 0, toggle: 0, upload: false });
                [0x60, i[0], i[1], sub, 0, 0, 0, 0]
            }
            0 => {
                let Some(seg) = self.seg.as_mut().filter(|s| !s.upload) else {
                    return Self::abort(0, 0, 0x0504_0001);
                };
                let t = r[0] & 0x10;
                if t != seg.toggle {
                    return Self::abort(seg.index, seg.sub, 0x0503_0000);
                }
                let len = 7 - usize::from((r[0] >> 1) & 7);
                seg.data.extend_from_slice(&r[1..1 + len]);
                seg.toggle ^= 0x10;
                if r[0] & 1 != 0 {
                    let seg = self.seg.take().unwrap();
                    self.write(seg.index, seg.sub, seg.data);
                }
                [0x20 | t, 0, 0, 0, 0, 0, 0, 0]
            }
            2 => {
                let Some(value) = self.od.get(&(index, sub)).cloned() else {
                    return Self::abort(index, sub, 0x0602_0000);
                };
                if value.len() <= 4 {
                    let mut out = [0x43 | ((4 - value.len() as u8) << 2), i[0], i[1], sub, 0, 0, 0, 0];
                    out[4..4 + value.len()].copy_from_slice(&value);
                    out
                } else {
                    let n = (value.len() as u32).to_le_bytes();
                    self.seg = Some(Segmented { index, sub, data: value, pos: 0, toggle: 0, upload: true });
                    [0x41, i[0], i[1], sub, n[0], n[1], n[2], n[3]]
                }
            }
            3 => {
                let bad = self.controls.bad_toggle.load(SeqCst);
                let Some(seg) = self.seg.as_mut().filter(|s| s.upload) else {
                    return Self::abort(0, 0, 0x0504_0001);
                };
                let chunk = &seg.data[seg.pos..(seg.pos + 7).min(seg.data.len())];
                seg.pos += chunk.len();
                let last = u8::from(seg.pos == seg.data.len());
                let toggle = if bad { seg.toggle ^ 0x10 } else { r[0] & 0x10 };
                let mut out = [toggle | ((7 - chunk.len() as u8) << 1) | last, 0, 0, 0, 0, 0, 0, 0];
                out[1..1 + chunk.len()].copy_from_slice(chunk);
                seg.toggle ^= 0x10;
                if last == 1 {
                    self.seg = None;
                }
                out
            }
            _ => Self::abort(index, sub, 0x0504_0001),
        }
    }

    fn write(&mut self, index: u16, sub: u8, value: Vec<u8>) {
        if index == 0x6060 {
            self.od.insert((0x6061, 0), value.clone());
        }
        // A vendor parameter the drive limits to 1000, whatever it is sent: it takes the write
        // and reads back its own value.
        let value = if (index, sub) == (LIMITED_PARAMETER, 0) {
            u16::from_le_bytes([value[0], *value.get(1).unwrap_or(&0)]).min(1000).to_le_bytes().to_vec()
        } else {
            value
        };
        self.od.insert((index, sub), value);
        // Published before the response goes out, so a test sees it once the client returns.
        self.observed.lock().unwrap().od = self.od.clone();
    }

    // RPDO1's length by its mapping (CiA 301: a PDO of another length is not processed); the
    // power-on mapping is controlword and target torque.
    fn rpdo1_len(&self) -> usize {
        let Some(&[count]) = self.od.get(&(0x1600, 0)).map(Vec::as_slice) else { return 4 };
        (1..=count).filter_map(|sub| self.od.get(&(0x1600, sub))).map(|e| usize::from(e[0]) / 8).sum()
    }

    fn pdo_valid(&self, comm: u16) -> bool {
        self.od.get(&(comm, 1)).is_some_and(|v| v.len() == 4 && v[3] & 0x80 == 0)
    }

    // CiA 402 device state machine, driven by the controlword latched at the SYNC.
    fn on_sync(&mut self) {
        if !self.operational {
            return;
        }
        use DriveState::*;
        let cw = self.latched_cw;
        let rising_reset = cw & 0x80 != 0 && self.applied_cw & 0x80 == 0;
        self.applied_cw = cw;
        let mut emcy = None;
        if self.controls.inject_fault.swap(false, SeqCst) {
            self.state = Fault;
            emcy = Some([0x10, 0x23, 0x03, 0xDE, 0xAD, 0xBE, 0xEF, 0x01]);
        }
        self.state = match (self.state, cw) {
            (Fault, _) if rising_reset => SwitchOnDisabled,
            (Fault, _) => Fault,
            (_, cw) if cw & 0x02 == 0 => SwitchOnDisabled, // disable voltage
            (OperationEnabled, cw) if cw & 0x06 == 0x02 => QuickStopActive,
            (_, cw) if cw & 0x06 == 0x02 => SwitchOnDisabled, // quick stop
            (SwitchOnDisabled | SwitchedOn | OperationEnabled, cw) if cw & 0x87 == 0x06 => ReadyToSwitchOn,
            (ReadyToSwitchOn | OperationEnabled, cw) if cw & 0x8F == 0x07 => SwitchedOn,
            (SwitchedOn, cw) if cw & 0x8F == 0x0F => OperationEnabled,
            (s, _) => s,
        };
        let torque = if self.state == OperationEnabled { self.target_torque } else { 0 };
        self.position = self.position.wrapping_add(i32::from(torque));
        {
            let mut o = self.observed.lock().unwrap();
            o.controlwords.push(cw);
            o.digital_outputs.push(self.latched_outputs);
            o.states.push(self.state);
        }
        let me = u16::from(self.node);
        if let Some(e) = emcy {
            send(&mut self.ep, 0x080 + me, &e);
        }
        if self.controls.mute_tpdo.load(SeqCst) {
            return;
        }
        let delay = self.controls.tpdo_delay_ms.load(SeqCst);
        if delay > 0 {
            thread::sleep(Duration::from_millis(delay.into()));
        }
        if self.pdo_valid(0x1800) {
            let sw = Statusword::of(self.state).0.to_le_bytes();
            let p = self.position.to_le_bytes();
            let t = torque.to_le_bytes();
            send(&mut self.ep, 0x180 + me, &[sw[0], sw[1], p[0], p[1], p[2], p[3], t[0], t[1]]);
        }
        if self.pdo_valid(0x1801) {
            send(&mut self.ep, 0x280 + me, &(i32::from(torque) * 1000).to_le_bytes());
        }
    }
}

/// A vendor parameter (UNSIGNED16) the scripted drive takes any write to and limits to 1000.
pub const LIMITED_PARAMETER: u16 = 0x2F00;

/// The drive configuration the tests use for `node`: 2^20 counts/rev, 10 N m rated, 1500 ‰.
pub fn drive_config(node_id: u8) -> DriveConfig {
    let mut c = DriveConfig::new(
        node(node_id),
        PositionScale::new(1 << 20, 0, Direction::Normal).unwrap(),
        TorqueScale::new(10_000, 1500).unwrap(),
    );
    c.heartbeat_period = Duration::from_millis(20);
    c.heartbeat_timeout = Duration::from_millis(60);
    c.master_heartbeat = Some(MasterHeartbeat { master: node(127), timeout: Duration::from_millis(200) });
    c
}

/// A two-drive master configuration with the test drives.
pub fn master_config() -> MasterConfig<2> {
    let mut c = MasterConfig::new(node(127), [drive_config(1), drive_config(2)]);
    c.cycle_period = Duration::from_millis(2);
    c
}

/// A generous per-cycle deadline: these tests assert on what arrives, not on timing.
pub fn deadline() -> Instant {
    Instant::now() + Duration::from_millis(50)
}
