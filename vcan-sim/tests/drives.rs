//! The emulated drives, driven frame by frame by an independent scripted master: every frame
//! below is written out byte by byte from CiA 301 / CiA 402, not produced by the project's
//! own master, and time is passed explicitly so each test is deterministic.

use scarad_drivers::bus::{BusEvent, CanBus, MemoryBus, MemoryEndpoint};
use scarad_drivers::cia402::DriveState;
use scarad_drivers::Frame;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};
use vcan_sim::runner;
use vcan_sim::sim::{Injection, PlantSample, Sim, TimeMode};
use vcan_sim::sim_config::SimConfig;

const MASTER: u8 = 0x7F;

fn frame(id: u16, data: &[u8]) -> Frame {
    Frame::from_raw(id, data).unwrap()
}

/// A scripted master talking to a [`Sim`] with a virtual clock.
struct Bench {
    sim: Sim,
    t0: Instant,
    now: Instant,
    samples: Vec<PlantSample>,
}

impl Bench {
    fn new(mode: TimeMode) -> (Bench, Vec<Frame>) {
        Bench::with(&SimConfig::default(), mode)
    }

    fn with(config: &SimConfig, mode: TimeMode) -> (Bench, Vec<Frame>) {
        let now = Instant::now();
        let mut boot = Vec::new();
        let sim = Sim::new(config, mode, now, &mut boot);
        (Bench { sim, t0: now, now, samples: Vec::new() }, boot)
    }

    fn send(&mut self, f: Frame) -> Vec<Frame> {
        let mut out = Vec::new();
        if let Some(s) = self.sim.handle(&f, self.now, &mut out) {
            self.samples.push(s);
        }
        out
    }

    fn at_ms(&mut self, ms: u64) -> Vec<Frame> {
        self.now = self.t0 + Duration::from_millis(ms);
        let mut out = Vec::new();
        self.sim.poll(self.now, &mut out);
        out
    }

    fn sync(&mut self) -> Vec<Frame> {
        self.send(frame(0x080, &[]))
    }

    fn sdo(&mut self, node: u8, request: [u8; 8]) -> [u8; 8] {
        let replies = self.send(frame(0x600 + u16::from(node), &request));
        let reply = replies.iter().find(|f| f.id().raw() == 0x580 + u16::from(node)).expect("an SDO response");
        reply.data().try_into().unwrap()
    }

    fn write(&mut self, node: u8, index: u16, sub: u8, value: &[u8]) -> [u8; 8] {
        let [i0, i1] = index.to_le_bytes();
        let command = 0x23 | ((4 - value.len() as u8) << 2);
        let mut request = [command, i0, i1, sub, 0, 0, 0, 0];
        request[4..4 + value.len()].copy_from_slice(value);
        self.sdo(node, request)
    }

    fn controlword(&mut self, node: u8, cw: u16, torque_permille: i16) -> Vec<Frame> {
        let [c0, c1] = cw.to_le_bytes();
        let [t0, t1] = torque_permille.to_le_bytes();
        self.send(frame(0x200 + u16::from(node), &[c0, c1, t0, t1]))
    }

    /// Mode CST, NMT start, then shutdown / switch on / enable operation on both drives, one
    /// step per cycle (so synchronous RPDOs work too).
    fn enable(&mut self) {
        for node in [1, 2] {
            assert_eq!(self.write(node, 0x6060, 0, &[10])[0], 0x60);
        }
        self.send(frame(0x000, &[0x01, 0x00]));
        for cw in [0x06, 0x07, 0x0F] {
            for node in [1, 2] {
                self.controlword(node, cw, 0);
            }
            self.sync();
        }
        for axis in 0..2 {
            assert_eq!(self.sim.drive(axis).state(), DriveState::OperationEnabled);
        }
    }
}

fn tpdo(frames: &[Frame], node: u8) -> Option<(u16, i32, i16)> {
    let f = frames.iter().find(|f| f.id().raw() == 0x180 + u16::from(node))?;
    let d = f.data();
    Some((
        u16::from_le_bytes([d[0], d[1]]),
        i32::from_le_bytes([d[2], d[3], d[4], d[5]]),
        i16::from_le_bytes([d[6], d[7]]),
    ))
}

fn emcy(frames: &[Frame], node: u8) -> Option<u16> {
    let f = frames.iter().find(|f| f.id().raw() == 0x080 + u16::from(node))?;
    Some(u16::from_le_bytes([f.data()[0], f.data()[1]]))
}

#[test]
fn boot_up_then_heartbeats_at_the_configured_period() {
    let (mut b, boot) = Bench::new(TimeMode::Lockstep);
    assert_eq!(boot, [frame(0x701, &[0x00]), frame(0x702, &[0x00])]);
    assert!(b.at_ms(500).is_empty(), "heartbeat is off until 0x1017 is set");
    assert_eq!(b.write(1, 0x1017, 0, &100u16.to_le_bytes())[0], 0x60);
    assert_eq!(b.at_ms(500), [frame(0x701, &[0x7F])]);
    assert!(b.at_ms(550).is_empty());
    assert_eq!(b.at_ms(600), [frame(0x701, &[0x7F])]);
    b.send(frame(0x000, &[0x01, 0x01]));
    assert_eq!(b.at_ms(700), [frame(0x701, &[0x05])], "operational after NMT start");
}

#[test]
fn bring_up_to_operation_enabled_and_torque_only_there() {
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    // Enabling without CST selected is refused: the drive stays switched on, warning set.
    b.send(frame(0x000, &[0x01, 0x00]));
    for cw in [0x06, 0x07, 0x0F] {
        b.controlword(1, cw, 500);
    }
    assert_eq!(b.sim.drive(0).state(), DriveState::SwitchedOn);
    let (status, _, torque) = tpdo(&b.sync(), 1).unwrap();
    assert_eq!(status & 0x6F, 0x23);
    assert_ne!(status & 0x80, 0, "warning bit");
    assert_eq!(torque, 0);
    assert_eq!(b.sim.drive(0).torque_nm(), 0.0);

    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    b.enable();
    b.controlword(1, 0x0F, 500);
    let (status, _, _) = tpdo(&b.sync(), 1).unwrap();
    assert_eq!(status & 0x6F, 0x27, "operation enabled: {status:#06x}");
    assert!((b.sim.drive(0).torque_nm() - 57.5).abs() < 1e-9, "500 ‰ of 115 N m");
    let (_, _, torque_actual) = tpdo(&b.sync(), 1).unwrap();
    assert_eq!(torque_actual, 500);
    // The clip at max torque 0x6072, with the internal-limit bit.
    assert_eq!(b.write(1, 0x6072, 0, &800u16.to_le_bytes())[0], 0x60);
    b.controlword(1, 0x0F, 1500);
    let (status, _, torque_actual) = tpdo(&b.sync(), 1).unwrap();
    assert_eq!(torque_actual, 800);
    assert_ne!(status & (1 << 11), 0);
}

#[test]
fn sdo_expedited_segmented_and_aborts() {
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    // Expedited upload of the device type.
    assert_eq!(b.sdo(1, [0x40, 0x00, 0x10, 0, 0, 0, 0, 0]), [0x43, 0x00, 0x10, 0, 0x92, 0x01, 0x02, 0x00]);
    // Segmented upload of the device name, toggling.
    let init = b.sdo(1, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(init[0], 0x41);
    let size = u32::from_le_bytes([init[4], init[5], init[6], init[7]]) as usize;
    let mut name = Vec::new();
    let mut toggle = 0u8;
    loop {
        let seg = b.sdo(1, [0x60 | toggle, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(seg[0] & 0x10, toggle, "toggle echoed");
        let unused = usize::from((seg[0] >> 1) & 7);
        name.extend_from_slice(&seg[1..8 - unused]);
        toggle ^= 0x10;
        if seg[0] & 1 == 1 {
            break;
        }
    }
    assert_eq!(name.len(), size);
    assert_eq!(String::from_utf8(name).unwrap(), "scarad vcan-sim CiA 402 drive");
    // Segmented download of the heartbeat time (2 bytes, 5 unused, last segment).
    assert_eq!(b.sdo(1, [0x21, 0x17, 0x10, 0, 2, 0, 0, 0])[0], 0x60);
    assert_eq!(b.sdo(1, [0x0B, 0xF4, 0x01, 0, 0, 0, 0, 0])[0], 0x20);
    assert_eq!(b.sdo(1, [0x40, 0x17, 0x10, 0, 0, 0, 0, 0]), [0x4B, 0x17, 0x10, 0, 0xF4, 0x01, 0, 0]);
    // Aborts: no object, no sub-index, read-only, toggle error, unknown command.
    let abort = |r: [u8; 8]| (r[0], u32::from_le_bytes([r[4], r[5], r[6], r[7]]));
    assert_eq!(abort(b.sdo(1, [0x40, 0x00, 0x20, 0, 0, 0, 0, 0])), (0x80, 0x0602_0000));
    assert_eq!(abort(b.sdo(1, [0x40, 0x41, 0x60, 1, 0, 0, 0, 0])), (0x80, 0x0609_0011));
    assert_eq!(abort(b.write(1, 0x6041, 0, &[0, 0])), (0x80, 0x0601_0002));
    assert_eq!(abort(b.write(1, 0x6072, 0, &[1])), (0x80, 0x0607_0010));
    b.sdo(1, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(abort(b.sdo(1, [0x70, 0, 0, 0, 0, 0, 0, 0])), (0x80, 0x0503_0000));
    assert_eq!(abort(b.sdo(1, [0xE0, 0, 0, 0, 0, 0, 0, 0])), (0x80, 0x0504_0001));
    // Node 2 is not addressed by node 1's requests.
    assert!(b.send(frame(0x601, &[0x40, 0, 0x10, 0, 0, 0, 0, 0])).iter().all(|f| f.id().raw() == 0x581));
}

#[test]
fn tpdos_follow_sync_with_the_position_sampled_at_the_sync() {
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    assert!(b.sync().is_empty(), "no PDOs in pre-operational");
    b.enable();
    assert!(b.at_ms(10).iter().all(|f| f.id().raw() >= 0x700 || f.id().raw() < 0x180), "no TPDO without SYNC");
    for _ in 0..50 {
        b.controlword(1, 0x0F, 200);
        b.controlword(2, 0x0F, 0);
        let frames = b.sync();
        let counts = b.sim.plant().encoder_counts();
        for (axis, node) in [(0, 1), (1, 2)] {
            assert_eq!(i64::from(tpdo(&frames, node).unwrap().1), counts[axis], "axis {axis}");
        }
    }
    let sample = b.samples.last().unwrap();
    assert!((b.samples.len() as f64 * 1e-3 - sample.t_s).abs() < 1e-9, "one 1 kHz cycle per SYNC");
    assert!((sample.torque_nm[0] - 23.0).abs() < 1e-9, "200 ‰ of 115 N m applied");
    assert!(sample.qd_rad_s[0] > 0.1, "the arm moved under the torque: {sample:?}");
}

#[test]
fn a_synchronous_rpdo_acts_at_the_next_sync() {
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    b.write(1, 0x1400, 2, &[1]);
    b.enable();
    b.controlword(1, 0x0F, 300);
    assert_eq!(b.sim.drive(0).torque_nm(), 0.0, "latched, not yet applied");
    let (_, _, torque) = tpdo(&b.sync(), 1).unwrap();
    assert_eq!(torque, 300);
}

#[test]
fn lost_master_heartbeat_takes_the_torque_off_within_the_consumer_time() {
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    let consumer = u32::from(MASTER) << 16 | 50;
    b.write(1, 0x1016, 1, &consumer.to_le_bytes());
    b.enable();
    b.controlword(1, 0x0F, 500);
    b.send(frame(0x700 + u16::from(MASTER), &[0x05]));
    assert!(emcy(&b.at_ms(45), 1).is_none());
    assert_eq!(b.sim.drive(0).state(), DriveState::OperationEnabled);
    let frames = b.at_ms(51);
    assert_eq!(emcy(&frames, 1), Some(0x8130));
    assert_eq!(b.sim.drive(0).state(), DriveState::Fault);
    assert_eq!(b.sim.drive(0).torque_nm(), 0.0);
    assert_eq!(b.sim.drive(1).state(), DriveState::OperationEnabled, "node 2 does not consume");
}

#[test]
fn lost_rpdo_stream_takes_the_torque_off() {
    // By SYNC count (rpdo_timeout_syncs = 10 by default)...
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    b.enable();
    b.controlword(1, 0x0F, 500);
    b.controlword(2, 0x0F, 0);
    let mut faulted_at = None;
    for k in 1..=20 {
        b.controlword(2, 0x0F, 0);
        let frames = b.sync();
        if let Some(code) = emcy(&frames, 1) {
            assert_eq!(code, 0x8250);
            faulted_at = Some(k);
            break;
        }
    }
    assert_eq!(faulted_at, Some(11));
    assert_eq!(b.sim.drive(0).torque_nm(), 0.0);
    assert_eq!(b.sim.drive(1).state(), DriveState::OperationEnabled);
    // ...and by wall-clock time when no SYNC comes either: 100 ms by default in real time, in
    // lockstep at least LOCKSTEP_MIN_RPDO_TIMEOUT_MS (a master's cycle waits out dropped TPDOs
    // on the wall clock there).
    for (mode, timeout_ms) in
        [(TimeMode::RealTime, 100), (TimeMode::Lockstep, vcan_sim::sim::LOCKSTEP_MIN_RPDO_TIMEOUT_MS)]
    {
        let (mut b, _) = Bench::new(mode);
        b.enable();
        b.at_ms(1);
        b.controlword(1, 0x0F, 500);
        assert!(emcy(&b.at_ms(timeout_ms - 10), 1).is_none(), "{mode:?}");
        assert_eq!(emcy(&b.at_ms(timeout_ms + 10), 1), Some(0x8250), "{mode:?}");
    }
}

/// In lockstep a master that stops between SYNCs (to plan, say) but still heartbeats is
/// alive: simulated time stands still, and only the heartbeat's loss ends the wait. In real
/// time the heartbeat does not stand in for the RPDOs.
#[test]
fn in_lockstep_a_heartbeating_master_may_pause_between_syncs() {
    // The last heartbeat at 2 s: in lockstep its 300 ms consumer time runs out first (the RPDO
    // backstop is a second); in real time the RPDO watchdog's 100 ms after the last RPDO.
    for (mode, faults_at) in [(TimeMode::Lockstep, (2_310, 0x8130)), (TimeMode::RealTime, (110, 0x8250))] {
        let (mut b, _) = Bench::new(mode);
        let consumer = u32::from(MASTER) << 16 | 300;
        b.write(1, 0x1016, 1, &consumer.to_le_bytes());
        b.enable();
        b.at_ms(1);
        b.controlword(1, 0x0F, 500);
        let mut faulted = None;
        for ms in (10..=2_400).step_by(10) {
            if let Some(code) = emcy(&b.at_ms(ms), 1) {
                faulted = Some((ms, code));
                break;
            }
            if ms <= 2_000 && ms % 100 == 0 {
                b.send(frame(0x700 + u16::from(MASTER), &[0x05]));
            }
        }
        assert_eq!(faulted, Some(faults_at), "{mode:?}");
    }
}

#[test]
fn fault_reset_needs_a_rising_edge_of_bit_7() {
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    b.enable();
    b.controlword(1, 0x80, 0);
    assert_eq!(
        b.sim.drive(0).state(),
        DriveState::OperationEnabled,
        "with bit 7 set the word is no command outside Fault"
    );
    let mut out = Vec::new();
    b.sim.inject(&Injection::DriveFault { node: 1, code: 0x2310 }, &mut out).unwrap();
    assert_eq!(emcy(&out, 1), Some(0x2310));
    assert_eq!(b.sim.drive(0).state(), DriveState::Fault);
    b.controlword(1, 0x80, 0);
    assert_eq!(b.sim.drive(0).state(), DriveState::Fault, "bit 7 was already set: no edge");
    b.controlword(1, 0x00, 0);
    let reset = b.controlword(1, 0x80, 0);
    assert_eq!(b.sim.drive(0).state(), DriveState::SwitchOnDisabled);
    assert_eq!(emcy(&reset, 1), Some(0x0000), "error reset EMCY");
}

#[test]
fn quick_stop_brakes_then_disables() {
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    b.enable();
    for _ in 0..100 {
        b.controlword(2, 0x0F, 300);
        b.controlword(1, 0x0F, 0);
        b.sync();
    }
    let speed = b.samples.last().unwrap().qd_rad_s[1];
    assert!(speed > 1.0, "{speed}");
    b.controlword(2, 0x02, 0);
    assert_eq!(b.sim.drive(1).state(), DriveState::QuickStopActive);
    b.sync();
    assert!(b.sim.drive(1).torque_nm() < 0.0, "brakes against the motion");
    for k in 0..2000 {
        b.sync();
        b.at_ms(k);
        if b.sim.drive(1).state() == DriveState::SwitchOnDisabled {
            break;
        }
    }
    assert_eq!(b.sim.drive(1).state(), DriveState::SwitchOnDisabled);
    assert!(b.samples.last().unwrap().qd_rad_s[1].abs() < 0.02);
}

#[test]
fn leaving_operational_while_enabled_is_a_fault() {
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    b.enable();
    let frames = b.send(frame(0x000, &[0x80, 0x02]));
    assert_eq!(emcy(&frames, 2), Some(0x8100));
    assert_eq!(b.sim.drive(1).state(), DriveState::Fault);
    assert_eq!(b.sim.drive(0).state(), DriveState::OperationEnabled);
}

#[test]
fn fault_injections() {
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    b.write(1, 0x1017, 0, &10u16.to_le_bytes());
    b.write(2, 0x1017, 0, &10u16.to_le_bytes());
    b.enable();
    let mut out = Vec::new();
    // Dropping every TPDO of node 1, not node 2's.
    b.sim.inject(&Injection::DropTpdo { node: 1, probability: 1.0 }, &mut out).unwrap();
    let frames = b.sync();
    assert!(tpdo(&frames, 1).is_none() && tpdo(&frames, 2).is_some());
    b.sim.inject(&Injection::DropTpdo { node: 1, probability: 0.0 }, &mut out).unwrap();
    // Delaying node 2's TPDOs by 20 ms.
    b.sim.inject(&Injection::DelayTpdo { node: 2, probability: 1.0, delay_ms: 20 }, &mut out).unwrap();
    b.at_ms(100);
    let frames = b.sync();
    assert!(tpdo(&frames, 1).is_some() && tpdo(&frames, 2).is_none());
    assert!(tpdo(&b.at_ms(119), 2).is_none());
    assert!(tpdo(&b.at_ms(120), 2).is_some());
    b.sim.inject(&Injection::DelayTpdo { node: 2, probability: 0.0, delay_ms: 0 }, &mut out).unwrap();
    // Silencing node 1: no heartbeat, no TPDO.
    b.sim.inject(&Injection::Silence { node: 1, silenced: true }, &mut out).unwrap();
    let mut frames = b.sync();
    frames.extend(b.at_ms(200));
    assert!(frames.iter().all(|f| f.id().raw() & 0x7F != 1), "{frames:?}");
    assert!(frames.iter().any(|f| f.id().raw() == 0x702));
    b.sim.inject(&Injection::Silence { node: 1, silenced: false }, &mut out).unwrap();
    // An encoder jump.
    let before = tpdo(&b.sync(), 2).unwrap().1;
    b.sim.inject(&Injection::EncoderJump { node: 2, counts: 1000 }, &mut out).unwrap();
    assert_eq!(tpdo(&b.sync(), 2).unwrap().1 - before, 1000);
    // A payload change reaches the plant.
    b.sim.inject(&Injection::Payload { kg: 2.5 }, &mut out).unwrap();
    assert_eq!(b.sim.plant().model().payload_kg, 2.5);
    // Bad injections are refused and change nothing.
    assert!(b.sim.inject(&Injection::DropTpdo { node: 9, probability: 0.5 }, &mut out).is_err());
    assert!(b.sim.inject(&Injection::DropTpdo { node: 1, probability: 1.5 }, &mut out).is_err());
    assert!(b.sim.inject(&Injection::Payload { kg: -1.0 }, &mut out).is_err());
    assert_eq!(b.sim.plant().model().payload_kg, 2.5);
    // A drive fault with its EMCY code.
    out.clear();
    b.sim.inject(&Injection::DriveFault { node: 2, code: 0x4310 }, &mut out).unwrap();
    assert_eq!(emcy(&out, 2), Some(0x4310));
    assert_eq!(b.sim.drive(1).state(), DriveState::Fault);
}

/// One lockstep run: enable, then a torque pattern, with 30 % of node 1's TPDOs dropped.
fn lockstep_recording() -> (Vec<PlantSample>, Vec<Frame>) {
    let (mut b, _) = Bench::new(TimeMode::Lockstep);
    b.enable();
    let mut out = Vec::new();
    b.sim.inject(&Injection::DropTpdo { node: 1, probability: 0.3 }, &mut out).unwrap();
    let mut frames = Vec::new();
    for k in 0..500i16 {
        b.controlword(1, 0x0F, (k % 97) * 10 - 400);
        b.controlword(2, 0x0F, 300 - (k % 31) * 20);
        frames.extend(b.sync());
        // Wall-clock noise between SYNCs must not matter in lockstep.
        b.at_ms(u64::from((k as u16).wrapping_mul(7919) % 50));
    }
    (b.samples, frames.into_iter().filter(|f| f.id().raw() < 0x700).collect())
}

#[test]
fn lockstep_runs_are_bit_identical() {
    let (a, fa) = lockstep_recording();
    let (b, fb) = lockstep_recording();
    assert_eq!(a.len(), 503, "three SYNCs to enable, then 500");
    let bits = |s: &[PlantSample]| -> Vec<u64> {
        s.iter()
            .flat_map(|x| [x.t_s, x.q_rad[0], x.q_rad[1], x.qd_rad_s[0], x.qd_rad_s[1], x.torque_nm[0], x.torque_nm[1]])
            .map(f64::to_bits)
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(fa, fb);
    assert!(fa.iter().filter(|f| f.id().raw() == 0x181).count() < 400, "drops happened");
}

/// The runner in a thread on an in-memory bus, with the default simulator in lockstep,
/// recording into `sink` if one is given.
struct RunnerThread {
    /// The master's end of the bus.
    master: MemoryEndpoint,
    /// Stops the runner.
    stop: Arc<AtomicBool>,
    /// The control requests' sender.
    requests: std::sync::mpsc::Sender<runner::InjectionRequest>,
    /// The thread, which hands the simulator back.
    thread: std::thread::JoinHandle<Sim>,
}

impl RunnerThread {
    fn spawn<W: std::io::Write + Send + 'static>(sink: Option<W>) -> RunnerThread {
        let bus = MemoryBus::new();
        let master = bus.endpoint();
        let mut drives_end = bus.endpoint();
        let stop = Arc::new(AtomicBool::new(false));
        let stop_runner = Arc::clone(&stop);
        let (requests, injections) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let mut boot = Vec::new();
            let mut sim = Sim::new(&SimConfig::default(), TimeMode::Lockstep, Instant::now(), &mut boot);
            let mut recorder = sink.map(|s| runner::Recorder::new(s).unwrap());
            runner::run(&mut sim, &mut drives_end, boot, &stop_runner, &injections, recorder.as_mut()).unwrap();
            sim
        });
        RunnerThread { master, stop, requests, thread }
    }

    fn stop(self) -> Sim {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap()
    }
}

#[test]
fn through_the_in_memory_bus_with_the_runner() {
    let mut runner = RunnerThread::spawn(None::<std::io::Sink>);
    let master = &mut runner.master;
    fn receive(master: &mut impl CanBus, want: u16) -> Frame {
        let deadline = Instant::now() + Duration::from_secs(2);
        loop {
            match master.recv_until(deadline).unwrap() {
                Some(BusEvent::Frame(f)) if f.id().raw() == want => return f,
                Some(_) => continue,
                None => panic!("no frame {want:#x} within 2 s"),
            }
        }
    }
    assert_eq!(receive(master, 0x701).data(), [0x00]);
    master.send(&frame(0x602, &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0])).unwrap();
    assert_eq!(receive(master, 0x582).data()[0], 0x43);
    master.send(&frame(0x000, &[0x01, 0x00])).unwrap();
    master.send(&frame(0x080, &[])).unwrap();
    assert_eq!(receive(master, 0x182).len(), 8);
    // An injected error frame reaches the other nodes as a bus fault report.
    let (tx, rx) = std::sync::mpsc::channel();
    let error_frame = Injection::ErrorFrame { error: vcan_sim::sim::ErrorFrameKind::BusOff };
    runner.requests.send((runner::ControlRequest::Inject(error_frame), tx)).unwrap();
    assert!(rx.recv_timeout(Duration::from_secs(2)).unwrap().is_ok());
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        match master.recv_until(deadline).unwrap() {
            Some(BusEvent::Fault(f)) => {
                assert!(f.contains(scarad_drivers::bus::BusFault::BusOff), "{f:?}");
                break;
            }
            Some(_) => continue,
            None => panic!("no error report"),
        }
    }
    runner.stop();
}

/// A simulator that stalls (here its recording's disk, 250 ms) takes what queued meanwhile
/// before its watchdogs judge the master: a heartbeat in the queue is a master alive.
#[test]
fn after_a_stall_of_its_own_the_runner_takes_the_queued_heartbeats_before_judging_the_master() {
    /// A sink whose first write blocks for 250 ms.
    struct SlowDisk(bool);
    impl std::io::Write for SlowDisk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if !std::mem::replace(&mut self.0, true) {
                std::thread::sleep(Duration::from_millis(250));
            }
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    let mut runner = RunnerThread::spawn(Some(SlowDisk(false)));
    let master = &mut runner.master;
    // Node 1 consumes the master's heartbeat with a 100 ms consumer time; the master sends it
    // every 20 ms, and SYNCs until the recording's buffer goes to the disk.
    let consumer = (u32::from(MASTER) << 16 | 100).to_le_bytes();
    master.send(&frame(0x601, &[0x23, 0x16, 0x10, 0x01, consumer[0], consumer[1], consumer[2], consumer[3]])).unwrap();
    master.send(&frame(0x000, &[0x01, 0x00])).unwrap();
    let heartbeat = frame(0x700 + u16::from(MASTER), &[0x05]);
    let mut emcys = Vec::new();
    let mut take = |master: &mut MemoryEndpoint| {
        while let Some(event) = master.recv_until(Instant::now()).unwrap() {
            if let BusEvent::Frame(f) = event {
                emcys.extend(emcy(&[f], 1));
            }
        }
    };
    for k in 0..40 {
        master.send(&heartbeat).unwrap();
        if k < 10 {
            for _ in 0..50 {
                master.send(&frame(0x080, &[])).unwrap();
            }
        }
        std::thread::sleep(Duration::from_millis(20));
        take(master);
    }
    take(master);
    let sim = runner.stop();
    assert!(sim.time_s() > 0.2, "the SYNCs filled the recording's buffer: {} s", sim.time_s());
    assert_eq!(emcys, Vec::<u16>::new(), "node 1 took the master for lost");
}

/// The arm without friction and with joint 1 locked by a brake its drive never releases: joint
/// 2 is then a rigid inertia `M₂₂` (constant for this arm) with no coupling, so the closed
/// forms below hold exactly. Joint 2 gets a brake of `brake_nm` (0: none).
fn joint_2_alone(brake_nm: f64) -> (Bench, f64) {
    let mut config = SimConfig::default();
    for link in [&mut config.arm.link1, &mut config.arm.link2] {
        link.viscous_nms_per_rad = 0.0;
        link.coulomb_nm = 0.0;
    }
    config.drives.brake_torque_nm = [1000.0, brake_nm];
    config.drives.brake_engage_ms = [25, 25];
    config.drives.brake_release_ms = [50, 50];
    let (mut b, _) = Bench::with(&config, TimeMode::Lockstep);
    let inertia = config.arm.model().mass_matrix(&b.sim.plant().state().position)[(1, 1)];
    assert_eq!(b.write(2, 0x6060, 0, &[10])[0], 0x60);
    b.send(frame(0x000, &[0x01, 0x00]));
    (b, inertia)
}

impl Bench {
    /// Drive 2 to Operation Enabled, one command per cycle.
    fn enable_2(&mut self) {
        for cw in [0x06, 0x07, 0x0F] {
            self.controlword(2, cw, 0);
            self.sync();
        }
        assert_eq!(self.sim.drive(1).state(), DriveState::OperationEnabled);
    }

    fn q2(&self) -> f64 {
        self.sim.plant().state().position[1]
    }

    fn qd2(&self) -> f64 {
        self.sim.plant().state().velocity[1]
    }
}

/// 0x6085 in counts/s² for `rad_s2` (2^20 counts per revolution, the default encoder).
fn counts_s2(rad_s2: f64) -> [u8; 4] {
    ((rad_s2 * f64::from(1u32 << 20) / std::f64::consts::TAU).round() as u32).to_le_bytes()
}

/// Joint 2 brought to `V0` with drive 2 consuming the master's heartbeat (50 ms) and reacting
/// to its loss with abort connection option code `abort`; then the heartbeat stops. Returns the
/// bench at the moment the drive reacted, with joint 2 still at `V0`.
const V0: f64 = 2.0;
fn lose_the_master_at_speed(abort: i16, deceleration_rad_s2: f64) -> (Bench, f64, u64) {
    let (mut b, inertia) = joint_2_alone(0.0);
    let consumer = u32::from(MASTER) << 16 | 50;
    assert_eq!(b.write(2, 0x1016, 1, &consumer.to_le_bytes())[0], 0x60);
    for (index, value) in [(0x6007, abort), (0x605A, 2), (0x605E, 2)] {
        assert_eq!(b.write(2, index, 0, &value.to_le_bytes())[0], 0x60, "{index:#06x}");
    }
    assert_eq!(b.write(2, 0x6085, 0, &counts_s2(deceleration_rad_s2))[0], 0x60);
    b.enable_2();
    // Accelerate to V0 (100 ‰ of 15 N m), then coast at it: no friction, nothing couples.
    // One cycle of simulated time per ms of the drives' wall clock, as the master keeps it.
    let mut ms = 0;
    let mut cycle = |b: &mut Bench, permille: i16| {
        ms += 1;
        b.at_ms(ms);
        b.controlword(2, 0x0F, permille);
        b.sync();
    };
    while b.qd2() < V0 {
        cycle(&mut b, 100);
    }
    // Take back the overshoot of the last cycle.
    let overshoot = b.qd2() - V0;
    cycle(&mut b, -((overshoot * inertia / 1e-3 / 15.0 * 1000.0).round() as i16));
    cycle(&mut b, 0);
    assert!((b.qd2() - V0).abs() < 0.01, "{}", b.qd2());
    // The master's last heartbeat; its SYNCs (simulated time) and RPDOs go on.
    b.send(frame(0x700 + u16::from(MASTER), &[0x05]));
    loop {
        ms += 1;
        let frames = b.at_ms(ms);
        if let Some(code) = emcy(&frames, 2) {
            assert_eq!(code, 0x8130, "heartbeat lost");
            return (b, inertia, ms);
        }
        assert_eq!(b.sim.drive(1).state(), DriveState::OperationEnabled);
        b.controlword(2, 0x0F, 0);
        b.sync();
    }
}

#[test]
fn losing_the_master_quick_stops_the_joint_on_the_drive_s_ramp() {
    let a = 20.0;
    let (mut b, inertia, mut ms) = lose_the_master_at_speed(3, a);
    assert_eq!(b.sim.drive(1).state(), DriveState::QuickStopActive, "0x6007 = 3: quick stop");
    let (q0, v0) = (b.q2(), b.qd2());
    let mut peak_torque: f64 = 0.0;
    let mut cycles = 0;
    while b.sim.drive(1).state() == DriveState::QuickStopActive {
        ms += 1;
        b.at_ms(ms);
        b.sync();
        cycles += 1;
        // On the ramp the loop's torque rises towards what decelerates the inertia at the
        // ramp's rate, −J a (1 − exp(−t D / J)): it brakes, it does not just let go.
        if cycles == (500.0 * v0 / a) as u32 {
            let torque = b.sim.drive(1).torque_nm();
            let t = f64::from(cycles) * 1e-3;
            let expected = -inertia * a * (1.0 - (-t * 4.0 / inertia).exp());
            assert!((torque - expected).abs() < 0.02 * expected.abs(), "{torque} N m at {t} s, expected {expected}");
        }
        peak_torque = peak_torque.max(b.sim.drive(1).torque_nm().abs());
        assert!(cycles < 2000, "never came to rest");
    }
    assert_eq!(b.sim.drive(1).state(), DriveState::SwitchOnDisabled, "0x605A = 2: then disabled");
    let distance = b.q2() - q0;
    // A velocity loop of gain D following a ramp to zero at a, from v0 with no initial error:
    // the ramp's v0²/2a plus the loop's lag, J v0 / D.
    let expected = v0 * v0 / (2.0 * a) + inertia * v0 / 4.0;
    assert!((distance - expected).abs() < 0.005 * expected, "stopped in {distance} rad, expected {expected} rad");
    assert!(b.qd2().abs() < 0.01);
    assert!(peak_torque > 0.9 * inertia * a && peak_torque < 15.0, "peak {peak_torque} N m");
    eprintln!("quick stop: {distance:.4} rad (closed form {expected:.4}), {cycles} ms, peak {peak_torque:.3} N m");
}

#[test]
fn losing_the_master_with_torque_off_lets_the_joint_coast() {
    let (mut b, _, mut ms) = lose_the_master_at_speed(2, 20.0);
    assert_eq!(b.sim.drive(1).state(), DriveState::SwitchOnDisabled, "0x6007 = 2: disable voltage");
    let (q0, v0) = (b.q2(), b.qd2());
    for _ in 0..300 {
        ms += 1;
        b.at_ms(ms);
        b.sync();
        assert_eq!(b.sim.drive(1).torque_nm(), 0.0);
    }
    // Nothing stops a frictionless joint without its drive: 0.3 s at v0.
    assert!((b.qd2() - v0).abs() < 1e-9, "{}", b.qd2());
    assert!((b.q2() - q0 - 0.3 * v0).abs() < 1e-6, "coasted {} rad", b.q2() - q0);
}

#[test]
fn a_fault_reaction_on_the_ramp_stops_the_joint_before_fault() {
    // 0x6007 = 1 (fault signal), 0x605E = 2: Fault Reaction Active ramps down first.
    let (mut b, _, mut ms) = lose_the_master_at_speed(1, 20.0);
    assert_eq!(b.sim.drive(1).state(), DriveState::FaultReactionActive);
    let q0 = b.q2();
    while b.sim.drive(1).state() == DriveState::FaultReactionActive {
        ms += 1;
        b.at_ms(ms);
        let (status, _, _) = tpdo(&b.sync(), 2).unwrap();
        assert!(status & 0x4F == 0x0F || status & 0x4F == 0x08, "{status:#06x}");
        assert!(ms < 5000);
    }
    assert_eq!(b.sim.drive(1).state(), DriveState::Fault);
    assert_eq!(b.sim.drive(1).fault().map(|f| f.code), Some(0x8130));
    assert!(b.qd2().abs() < 0.01 && b.q2() - q0 < 0.2, "stopped in {} rad", b.q2() - q0);
}

/// Drive 2 with RPDO1 = controlword, target torque, digital outputs 0x60FE:01, bit 0 the master's.
fn brake_by_rpdo(b: &mut Bench) {
    let writes: [(u16, u8, &[u8]); 6] = [
        (0x1400, 1, &0x8000_0202u32.to_le_bytes()),
        (0x1600, 0, &[0]),
        (0x1600, 3, &0x60FE_0120u32.to_le_bytes()),
        (0x1600, 0, &[3]),
        (0x1400, 1, &0x202u32.to_le_bytes()),
        (0x60FE, 2, &1u32.to_le_bytes()),
    ];
    for (index, sub, value) in writes {
        assert_eq!(b.write(2, index, sub, value)[0], 0x60, "{index:#06x}:{sub}");
    }
}

impl Bench {
    fn rpdo_with_brake(&mut self, cw: u16, torque_permille: i16, engaged: bool) -> Vec<Frame> {
        let [c0, c1] = cw.to_le_bytes();
        let [t0, t1] = torque_permille.to_le_bytes();
        self.send(frame(0x202, &[c0, c1, t0, t1, u8::from(engaged), 0, 0, 0]))
    }

    fn cycles_with_brake(&mut self, n: usize, torque_permille: i16, engaged: bool) {
        for _ in 0..n {
            self.rpdo_with_brake(0x0F, torque_permille, engaged);
            self.sync();
        }
    }
}

#[test]
fn a_closed_brake_holds_below_its_torque_and_slips_above_it() {
    let (mut b, inertia) = joint_2_alone(5.0);
    brake_by_rpdo(&mut b);
    for cw in [0x06, 0x07, 0x0F] {
        b.rpdo_with_brake(cw, 0, true);
        b.sync();
    }
    assert_eq!(b.sim.drive(1).state(), DriveState::OperationEnabled);
    assert_eq!(b.sim.brake_holds(1), Some(true));
    let q0 = b.q2();
    // 300 ‰ of 15 N m = 4.5 N m < 5 N m: not a count of motion in 0.2 s.
    b.cycles_with_brake(200, 300, true);
    assert_eq!((b.q2(), b.qd2()), (q0, 0.0), "held");
    // 400 ‰ = 6 N m > 5 N m: it slips, accelerated by the difference.
    b.cycles_with_brake(100, 400, true);
    let expected = (6.0 - 5.0) / inertia * 0.1;
    assert!((b.qd2() - expected).abs() < 0.02 * expected, "{} rad/s after 0.1 s, expected {expected}", b.qd2());
}

#[test]
fn brake_delays_are_honoured_and_a_released_brake_does_not_hold() {
    let (mut b, inertia) = joint_2_alone(5.0);
    brake_by_rpdo(&mut b);
    for cw in [0x06, 0x07, 0x0F] {
        b.rpdo_with_brake(cw, 0, true);
        b.sync();
    }
    let q0 = b.q2();
    // Release with 4.5 N m applied: held for the 50 ms release delay, then free.
    b.cycles_with_brake(49, 300, false);
    assert_eq!((b.q2(), b.sim.brake_holds(1)), (q0, Some(true)), "still gripping 49 ms after the release");
    b.cycles_with_brake(51, 300, false);
    assert_eq!(b.sim.brake_holds(1), Some(false));
    let accel = 4.5 / inertia;
    assert!((b.qd2() - accel * 0.050).abs() < 0.03 * accel * 0.050, "{} rad/s, free for 50 ms", b.qd2());
    // Engage while moving with no torque: free (coasting) for the 25 ms engage delay...
    let v = b.qd2();
    b.cycles_with_brake(24, 0, true);
    assert!((b.qd2() - v).abs() < 1e-9, "the brake gripped early: {} rad/s", b.qd2());
    // ...then braked at 5 N m / J to rest, and held there.
    b.cycles_with_brake(2, 0, true);
    let t_stop = b.qd2() / (5.0 / inertia);
    b.cycles_with_brake((t_stop * 1e3) as usize + 2, 0, true);
    assert_eq!(b.qd2(), 0.0, "at rest after v / (T / J) = {t_stop} s");
    let q_stop = b.q2();
    b.cycles_with_brake(100, 300, true);
    assert_eq!(b.q2(), q_stop, "held again");
    // The power stage off closes the brake whatever the output says.
    b.cycles_with_brake(60, 0, false);
    assert_eq!(b.sim.brake_holds(1), Some(false));
    b.rpdo_with_brake(0x00, 0, false);
    assert_eq!(b.sim.drive(1).state(), DriveState::SwitchOnDisabled);
    assert!(b.sim.drive(1).brake_engaged(), "disable voltage closes the brake");
    b.cycles_with_brake(26, 0, false);
    assert_eq!(b.sim.brake_holds(1), Some(true));
}

#[test]
fn the_drives_run_the_real_plant_the_current_loop_lag_and_the_jittered_latch() {
    let text = "[encoder]\nlatch_jitter_us = 50.0\n[amplifier]\ncurrent_bandwidth_hz = 1000.0\ntorque_quantum_permille = 1.0\n\
                [arm]\nripple_nm = [0.345, 0.045]\nripple_periods_per_rev = [72, 72]\nstiction_nm = [8.6, 2.08]\n";
    let config: SimConfig = scarad_config::parse(text, std::path::Path::new("real.toml")).unwrap();
    let (mut b, _) = Bench::with(&config, TimeMode::Lockstep);
    b.enable();
    // A 200 ‰ step (23 N m) from no torque through a 1 kHz current loop: over the 1 ms cycle
    // the mean of 23 (1 − e^(−ω t)) is 23 (1 − (1 − e^(−ω T)) / (ω T)), ω T = 2π.
    b.controlword(1, 0x0F, 200);
    b.controlword(2, 0x0F, 0);
    b.sync();
    let wt = std::f64::consts::TAU;
    let expected = 23.0 * (1.0 - (1.0 - (-wt).exp()) / wt);
    let torque = b.samples.last().unwrap().torque_nm[0];
    assert!((torque - expected).abs() < 1e-9, "{torque} N m, not {expected}");
    // The TPDOs carry the jittered latch: what the plant reads, and while joint 1 moves, not
    // always the count of where it is at the SYNC.
    let mut off_the_sync = 0;
    for _ in 0..100 {
        b.controlword(1, 0x0F, 200);
        b.controlword(2, 0x0F, 0);
        let frames = b.sync();
        let counts = b.sim.plant().encoder_counts();
        let at_sync =
            (b.sim.plant().state().position[0] * f64::from(1u32 << 20) / std::f64::consts::TAU).floor() as i64;
        assert_eq!(i64::from(tpdo(&frames, 1).unwrap().1), counts[0]);
        off_the_sync += usize::from(counts[0] != at_sync);
    }
    assert!(b.samples.last().unwrap().qd_rad_s[0] > 0.5, "23 N m breaks the 8.6 N m stiction away");
    assert!(off_the_sync > 50, "{off_the_sync} of 100 readings off the SYNC's count");
}
