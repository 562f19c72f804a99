//! The master against a real bus capture, `tests/data/paper-line.candump`: `candump -L vcan0`
//! while the real `scarad` daemon brought up the real `vcan-sim` drives and drove them through
//! paper-line (how it was recorded, and how to record it again: `tests/data/README.md`).
//!
//! The drives' frames are played back to the master in their recorded order relative to its
//! own, and what it sends must be what the daemon's master sent, as a conformance check against
//! a trace would demand: the same NMT commands and start-up SDO requests (index, sub-index,
//! data) in the same order, the same SYNCs, and byte for byte the same RPDO1s, whose
//! controlwords come from its own CiA 402 state machine. Only what comes from outside this
//! crate is taken from the recording: the controller's target torques, and when the daemon's
//! control loop disabled and enabled the drives. Every TPDO1 the master reports must decode,
//! by `scarad.dbc`, to what the drive sent.

mod common;

use std::cell::RefCell;
use std::collections::VecDeque;
use std::time::{Duration, Instant};

use common::candump::{self, Logged, Record};
use common::dbc::{dbc, signal};
use common::node;
use scarad_drivers::bus::{BusError, BusEvent, BusFaults, CanBus};
use scarad_drivers::canopen::pdo::Tpdo1;
use scarad_drivers::canopen::Cob;
use scarad_drivers::cia402::{
    Command, Direction, DriveConfig, DriveStop, DriveTarget, Identity, MasterHeartbeat, PositionScale, TorqueScale,
};
use scarad_drivers::{CanId, Feedback, Frame, FrameCounters, Master, MasterConfig};

const FIXTURE: &str = include_str!("data/paper-line.candump");

/// The master's node and the drives', by axis (examples/scarad-sim.toml).
const MASTER: u8 = 127;
const NODES: [u8; 2] = [1, 2];
/// Rated torque by axis, N m: the ‰ of the RPDO1s and TPDO1s are of these.
const RATED_NM: [f64; 2] = [115.0, 15.0];
const COUNTS_PER_REV: u32 = 1 << 20;

/// The master as the daemon configures it from examples/scarad-sim.toml with the simulated
/// drive's data sheet (the vcan bench's configuration: `master_config` in
/// daemon/src/daemon.rs, `drive_config` in daemon/src/config.rs), but for the boot timeout.
/// The drives had booted before the daemon started, so it waited out half the timeout for each
/// and then asked it for its device type by SDO, as the recording shows. The replay bus
/// delivers only what the recording shows before the master's next frame, so such a wait ends
/// the same way whatever its length, and a short one keeps the test fast.
fn daemon_master_config() -> MasterConfig<2> {
    let timeout = Duration::from_millis(300);
    // The drives' own stop brakes at what the controller's would: (1 − brake_margin) τ_lim / M̂.
    let deceleration_rad_s2 = [0.9 * 115.0 / 2.28, 0.9 * 15.0 / 0.1];
    let drive = |axis: usize| {
        let position = PositionScale::new(COUNTS_PER_REV, 0, Direction::Normal).unwrap();
        // max_torque_nm = rated_torque_nm: 1000 ‰.
        let torque = TorqueScale::new((RATED_NM[axis] * 1e3).round() as u32, 1000).unwrap();
        let mut c = DriveConfig::new(node(NODES[axis]), position, torque);
        c.heartbeat_period = Duration::from_millis(100);
        c.heartbeat_timeout = timeout;
        c.master_heartbeat = Some(MasterHeartbeat { master: node(MASTER), timeout });
        c.stop = Some(DriveStop::QuickStop { deceleration_rad_s2: deceleration_rad_s2[axis] });
        // examples/eds/vcan-sim-drive.eds: VendorNumber 0, ProductNumber "SCAR".
        c.identity = Some(Identity { vendor_id: 0, product_code: 0x5343_4152, revision: None });
        c
    };
    let mut m = MasterConfig::new(node(MASTER), [drive(0), drive(1)]);
    m.cycle_period = Duration::from_millis(1);
    m.heartbeat_period = timeout / 3;
    m.boot_timeout = Duration::from_millis(20);
    m
}

/// Who puts a frame on the bus.
enum Side {
    Master,
    /// The master's heartbeat, on its own timer: it is kept out of the frame order, which
    /// would otherwise depend on how fast the replay runs.
    MasterHeartbeat,
    Drive,
}

fn side(frame: &Frame) -> Option<Side> {
    Some(match Cob::classify(frame.id())? {
        Cob::Nmt | Cob::Sync | Cob::Rpdo1(_) | Cob::SdoRequest(_) => Side::Master,
        Cob::Heartbeat(n) if n == node(MASTER) => Side::MasterHeartbeat,
        Cob::Emcy(_) | Cob::Tpdo1(_) | Cob::Tpdo2(_) | Cob::SdoResponse(_) | Cob::Heartbeat(_) => Side::Drive,
    })
}

fn axis_of(node_id: u8) -> usize {
    NODES.iter().position(|&n| n == node_id).unwrap_or_else(|| panic!("node {node_id} is no drive of the bench"))
}

/// One frame the master sent in the recording, and the drive frames logged after it, up to
/// its next one.
struct Step {
    line: usize,
    frame: Frame,
    then: Vec<Frame>,
}

/// The recording as the master took part in it.
struct Recording {
    /// Drive frames logged after the master's first frame (its heartbeat) and before any
    /// other. Those logged before the master's first frame are left out: it was not on
    /// the bus yet (it never saw the drives' boot-ups, which is why it reset them).
    initial: Vec<Frame>,
    steps: Vec<Step>,
    heartbeats: Vec<Frame>,
}

impl Recording {
    fn parse(text: &str) -> Recording {
        let records = candump::parse(text).unwrap();
        let iface = &records[0].iface;
        let mut rec = Recording { initial: Vec::new(), steps: Vec::new(), heartbeats: Vec::new() };
        for Record { line, iface: on, frame, .. } in &records {
            assert_eq!(on, iface, "line {line}: one bus");
            let Logged::Data(frame) = *frame else { panic!("line {line}: a remote frame; this master uses none") };
            match side(&frame) {
                None => panic!("line {line}: {frame:?} is none of the objects this master uses"),
                Some(Side::MasterHeartbeat) => rec.heartbeats.push(frame),
                Some(Side::Master) => rec.steps.push(Step { line: *line, frame, then: Vec::new() }),
                Some(Side::Drive) => match rec.steps.last_mut() {
                    Some(step) => step.then.push(frame),
                    None if !rec.heartbeats.is_empty() => rec.initial.push(frame),
                    None => {}
                },
            }
        }
        rec
    }

    fn frames(&self) -> Vec<Frame> {
        self.steps.iter().map(|s| s.frame).collect()
    }

    /// What the recording says of each cycle. Which TPDO1 belongs to which cycle follows the
    /// bus order: the master collects after its SYNC until it has one from each drive; any
    /// other TPDO1 it reads before the next SYNC, and counts as late.
    fn cycles(&self) -> Vec<Cycle> {
        let mut cycles: Vec<Cycle> = Vec::new();
        let mut unread_tpdo = [0; 2];
        let tpdo_axis = |f: &Frame| match Cob::classify(f.id()) {
            Some(Cob::Tpdo1(n)) => Some(axis_of(n.raw())),
            _ => None,
        };
        for (i, step) in self.steps.iter().enumerate() {
            let cob = Cob::classify(step.frame.id());
            if cob == Some(Cob::Sync) {
                let mut tpdo = [None; 2];
                let mut after = [0; 2];
                for f in &step.then {
                    let Some(axis) = tpdo_axis(f) else { continue };
                    if tpdo.iter().all(Option::is_some) {
                        after[axis] += 1;
                    } else {
                        tpdo[axis] = Some(*f);
                    }
                }
                let late = std::mem::replace(&mut unread_tpdo, after);
                cycles.push(Cycle { sync: i, tpdo, late, rpdo: [None; 2] });
                continue;
            }
            if let Some(Cob::Rpdo1(n)) = cob {
                let cycle = cycles.last_mut().expect("an RPDO1 before the first SYNC");
                cycle.rpdo[axis_of(n.raw())] = Some(step.frame);
            }
            for axis in step.then.iter().filter_map(tpdo_axis) {
                unread_tpdo[axis] += 1;
            }
        }
        cycles
    }
}

/// What the recording says of one cycle.
struct Cycle {
    /// Its SYNC, as an index into the steps.
    sync: usize,
    /// By axis, the TPDO1 the master reports for the cycle (`None`: missing).
    tpdo: [Option<Frame>; 2],
    /// By axis, how many TPDO1s of earlier cycles the master reads before this SYNC.
    late: [u64; 2],
    /// By axis, the RPDO1 sent.
    rpdo: [Option<Frame>; 2],
}

impl Cycle {
    fn rpdo(&self, axis: usize) -> &Frame {
        self.rpdo[axis].as_ref().unwrap_or_else(|| panic!("a cycle without the RPDO1 of axis {axis}"))
    }
}

/// The replay's state, shared by the bus the master owns and the test that inspects it.
struct Replay<'a> {
    recording: &'a Recording,
    /// Recorded frames the master may read now.
    inbox: VecDeque<Frame>,
    /// What the master sent, its heartbeats aside.
    sent: Vec<Frame>,
    heartbeats: Vec<Frame>,
}

/// The bus the master is given. Each frame it sends (but its heartbeat) stands for the next
/// recorded master frame, whatever it contains, and releases the drive frames that followed
/// that one; the comparison is made afterwards. A receive never waits: what came before the
/// master's next frame is all there is.
struct ReplayBus<'a>(&'a RefCell<Replay<'a>>);

impl CanBus for ReplayBus<'_> {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let mut r = self.0.borrow_mut();
        if matches!(side(frame), Some(Side::MasterHeartbeat)) {
            r.heartbeats.push(*frame);
            return Ok(());
        }
        // The recording has ended: as if the drives were gone.
        let step = r.recording.steps.get(r.sent.len()).ok_or(BusError::Disconnected)?;
        r.inbox.extend(&step.then);
        r.sent.push(*frame);
        Ok(())
    }

    fn recv_until(&mut self, _deadline: Instant) -> Result<Option<BusEvent>, BusError> {
        Ok(self.0.borrow_mut().inbox.pop_front().map(BusEvent::Frame))
    }

    fn send_error_report(&mut self, _faults: BusFaults) -> Result<(), BusError> {
        panic!("the master sent an error report, which no recording can answer")
    }
}

/// Decoding by the DBC alone, for the comparisons.
struct Decoder(can_dbc::Dbc);

/// An SDO request (CiA 301 initiate layout) as the DBC decodes it.
#[derive(Debug, PartialEq)]
struct SdoRequest {
    node: u8,
    command: i128,
    index: i128,
    sub: i128,
    data: i128,
}

/// An RPDO1 as the DBC decodes it, with its cycle (its SYNC's ordinal).
#[derive(Debug, PartialEq)]
struct Rpdo {
    cycle: usize,
    node: u8,
    controlword: i128,
    torque: i128,
}

impl Decoder {
    fn signal(&self, frame: &Frame, name: &str) -> i128 {
        signal(&self.0, frame, name)
    }

    /// `[command, node]` of each NMT frame, with its position among `frames`.
    fn nmt(&self, frames: &[Frame]) -> Vec<(usize, [i128; 2])> {
        let f = |f: &Frame| [self.signal(f, "NMT_Command"), self.signal(f, "NMT_NodeId")];
        frames
            .iter()
            .enumerate()
            .filter(|(_, x)| Cob::classify(x.id()) == Some(Cob::Nmt))
            .map(|(i, x)| (i, f(x)))
            .collect()
    }

    fn sdo(&self, frames: &[Frame]) -> Vec<(usize, SdoRequest)> {
        let mut out = Vec::new();
        for (i, f) in frames.iter().enumerate() {
            let Some(Cob::SdoRequest(n)) = Cob::classify(f.id()) else { continue };
            let n = n.raw();
            let s = |field: &str| self.signal(f, &format!("SDO_Request_{n}_{field}"));
            let request =
                SdoRequest { node: n, command: s("Command"), index: s("Index"), sub: s("SubIndex"), data: s("Data") };
            out.push((i, request));
        }
        out
    }

    fn rpdo(&self, frames: &[Frame]) -> Vec<(usize, Rpdo)> {
        let mut syncs = 0usize;
        let mut out = Vec::new();
        for (i, f) in frames.iter().enumerate() {
            match Cob::classify(f.id()) {
                Some(Cob::Sync) => syncs += 1,
                Some(Cob::Rpdo1(n)) => {
                    let cycle = syncs.checked_sub(1).expect("an RPDO1 before the first SYNC");
                    out.push((i, self.rpdo1(cycle, n.raw(), f)));
                }
                _ => {}
            }
        }
        out
    }

    fn rpdo1(&self, cycle: usize, node: u8, f: &Frame) -> Rpdo {
        let s = |field: &str| self.signal(f, &format!("RPDO1_{node}_{field}"));
        Rpdo { cycle, node, controlword: s("Controlword"), torque: s("TargetTorque") }
    }

    fn tpdo1(&self, f: &Frame) -> Tpdo1 {
        let n = Cob::classify(f.id()).and_then(Cob::node).unwrap().raw();
        let s = |field: &str| self.signal(f, &format!("TPDO1_{n}_{field}"));
        Tpdo1 {
            statusword: s("Statusword").try_into().unwrap(),
            position: s("PositionActual").try_into().unwrap(),
            torque: s("TorqueActual").try_into().unwrap(),
        }
    }
}

fn syncs(frames: &[Frame]) -> usize {
    frames.iter().filter(|f| Cob::classify(f.id()) == Some(Cob::Sync)).count()
}

/// Panics at the first item where the master's `sent` differs from the `recorded` ones (each
/// with its position among the master's frames), naming the recording's line.
fn assert_same<T: PartialEq + std::fmt::Debug>(
    what: &str,
    recording: &Recording,
    sent: &[(usize, T)],
    recorded: &[(usize, T)],
) {
    for (k, (s, (at, r))) in sent.iter().map(|(_, s)| s).zip(recorded).enumerate() {
        let line = recording.steps[*at].line;
        assert!(s == r, "{what} #{k} (recording line {line}): the master sent {s:x?}, the recording has {r:x?}");
    }
    assert_eq!(sent.len(), recorded.len(), "{what}: how many the master sent, how many the recording has");
}

/// Plays `text` to the master, bring-up and every cycle, and checks it against the recording;
/// returns the master's counters.
fn replay(text: &str) -> FrameCounters {
    let recording = Recording::parse(text);
    let cycles = recording.cycles();
    let decoder = Decoder(dbc());
    let recorded = recording.frames();
    let state = RefCell::new(Replay {
        recording: &recording,
        inbox: recording.initial.iter().copied().collect(),
        sent: Vec::new(),
        heartbeats: Vec::new(),
    });
    let sent = || state.borrow().sent.clone();
    let mut master = Master::new(ReplayBus(&state), daemon_master_config()).unwrap();

    let brought_up = master.bring_up();
    if let Err(e) = &brought_up {
        // Said first: the comparisons below show where the master left the recording.
        eprintln!("bring-up failed: {e}");
    }
    assert_same("SDO request", &recording, &decoder.sdo(&sent()), &decoder.sdo(&recorded));
    assert_same("NMT command", &recording, &decoder.nmt(&sent()), &decoder.nmt(&recorded));
    // The RPDO1s of the cycles in `range`.
    let rpdo_in = |frames: &[Frame], range: std::ops::Range<usize>| {
        decoder.rpdo(frames).into_iter().filter(|(_, r)| range.contains(&r.cycle)).collect::<Vec<_>>()
    };
    let cycles_in_bring_up = syncs(&sent());
    let enabling = 0..cycles_in_bring_up;
    assert_same(
        "RPDO1 while bring-up enables the drives",
        &recording,
        &rpdo_in(&sent(), enabling.clone()),
        &rpdo_in(&recorded, enabling),
    );
    brought_up.expect("bring-up as recorded");

    // The daemon's control loop disables the drives at once; later `scaractl enable` enables
    // them. The recording shows that request as the first Shutdown after bring-up.
    master.set_all_targets(DriveTarget::Disabled);
    let shutdown = i128::from(Command::Shutdown.bits());
    let controlword = format!("RPDO1_{}_Controlword", NODES[0]);
    let enable_at = (cycles_in_bring_up..cycles.len())
        .find(|&k| decoder.signal(cycles[k].rpdo(0), &controlword) == shutdown)
        .expect("an enable request");
    let mut feedback: Vec<Feedback<2>> = Vec::new();
    for (k, cycle) in cycles.iter().enumerate().skip(cycles_in_bring_up) {
        feedback.push(master.begin_cycle(Instant::now() + Duration::from_millis(50)).expect("SYNC"));
        if k == enable_at {
            master.set_all_targets(DriveTarget::Enabled);
        }
        // The controller's torque, N m, from the recorded ‰.
        let torque_nm = [0, 1].map(|a| {
            let permille = decoder.signal(cycle.rpdo(a), &format!("RPDO1_{}_TargetTorque", NODES[a]));
            permille as f64 * RATED_NM[a] / 1e3
        });
        master.finish_cycle(&torque_nm).expect("RPDO1s");
    }

    let sent = sent();
    assert_eq!(syncs(&sent), syncs(&recorded), "SYNCs sent and recorded");
    let control = cycles_in_bring_up..cycles.len();
    assert_same(
        "RPDO1 in the control loop",
        &recording,
        &rpdo_in(&sent, control.clone()),
        &rpdo_in(&recorded, control),
    );
    // Everything else too, byte for byte.
    let numbered = |frames: &[Frame]| frames.iter().copied().enumerate().collect::<Vec<_>>();
    assert_same("master frame", &recording, &numbered(&sent), &numbered(&recorded));
    let heartbeats = &state.borrow().heartbeats;
    assert!(!heartbeats.is_empty() && heartbeats.iter().all(|h| recording.heartbeats.contains(h)), "{heartbeats:?}");

    for (fb, (k, cycle)) in feedback.iter().zip(cycles.iter().enumerate().skip(cycles_in_bring_up)) {
        let line = recording.steps[cycle.sync].line;
        for (axis, d) in fb.drives.iter().enumerate() {
            let at = format!("cycle {k} (SYNC at recording line {line}), node {}", NODES[axis]);
            let expected = cycle.tpdo[axis].map(|f| decoder.tpdo1(&f));
            assert_eq!(d.sample.map(|s| s.raw), expected, "{at}: TPDO1");
            assert_eq!((d.missing, d.late), (expected.is_none(), cycle.late[axis] > 0), "{at}: missing, late");
            let Some((s, raw)) = d.sample.zip(expected) else { continue };
            assert_eq!(s.statusword.0, raw.statusword, "{at}");
            let rad = f64::from(raw.position) * std::f64::consts::TAU / f64::from(COUNTS_PER_REV);
            assert!(
                (s.position_rad - rad).abs() <= 1e-12 * rad.abs().max(1.0),
                "{at}: {} rad, {rad} rad",
                s.position_rad
            );
            let nm = f64::from(raw.torque) * RATED_NM[axis] / 1e3;
            assert!((s.torque_nm - nm).abs() <= 1e-12 * RATED_NM[axis], "{at}: {} N m, {nm} N m", s.torque_nm);
        }
    }
    // Every frame was one the master consumes; the late TPDO1s are those the bus order says.
    let late = cycles.iter().flat_map(|c| c.late).sum();
    assert_eq!(master.counters(), FrameCounters { late_tpdo: late, ..FrameCounters::default() });
    master.counters()
}

#[test]
fn the_master_replays_the_recorded_bring_up_and_paper_line() {
    assert_eq!(replay(FIXTURE).late_tpdo, 0, "every TPDO1 came in its cycle");
}

#[test]
fn a_tpdo1_logged_after_the_rpdo1s_is_missing_in_its_cycle_and_late_in_the_next() {
    // A drive 1 TPDO1 of a cycle of the path moved behind the master's RPDO1s, as a drive that
    // answered too slowly would have it. The drive's state does not change in the path, so the
    // master's frames stay those recorded.
    let mut lines: Vec<&str> = FIXTURE.lines().collect();
    let cycle = [" 181#", " 182#", " 201#", " 202#"];
    let regular = |i: usize| lines.get(i..i + 4).is_some_and(|w| cycle.iter().zip(w).all(|(id, l)| l.contains(id)));
    let tpdo = (lines.len() / 2..lines.len()).find(|&i| regular(i)).unwrap();
    lines[tpdo..tpdo + 4].rotate_left(1);
    assert_eq!(replay(&lines.join("\n")).late_tpdo, 1);
}

#[test]
#[should_panic(expected = "SDO request #0 (recording line")]
fn two_swapped_sdo_requests_in_the_recording_fail_the_replay() {
    let mut lines: Vec<&str> = FIXTURE.lines().collect();
    let sdo: Vec<usize> = (0..lines.len()).filter(|&i| lines[i].contains(" 601#")).take(2).collect();
    lines.swap(sdo[0], sdo[1]);
    replay(&lines.join("\n"));
}

#[test]
fn candump_lines_parse_and_other_frames_are_refused() {
    let log =
        "(1797443346.486433) vcan0 181#500214BBFFFF0000\n\n(1.5) vcan0 080#\n(2.25) vcan0 701#R\n(3) can1 123#R8\n";
    let records = candump::parse(log).unwrap();
    let tpdo = Frame::from_raw(0x181, &[0x50, 0x02, 0x14, 0xBB, 0xFF, 0xFF, 0, 0]).unwrap();
    let expected = [
        (1, 1_797_443_346.486433, "vcan0", Logged::Data(tpdo)),
        (3, 1.5, "vcan0", Logged::Data(Frame::from_raw(0x080, &[]).unwrap())),
        (4, 2.25, "vcan0", Logged::Remote { id: CanId::new(0x701).unwrap(), len: 0 }),
        (5, 3.0, "can1", Logged::Remote { id: CanId::new(0x123).unwrap(), len: 8 }),
    ]
    .map(|(line, time_s, iface, frame)| Record { line, time_s, iface: iface.into(), frame });
    assert_eq!(records, expected);
    for bad in [
        "vcan0 181#00",                          // no timestamp
        "(1.0) vcan0 12345678#00",               // extended id
        "(1.0) vcan0 20000080#0000000000000000", // error frame
        "(1.0) vcan0 181##1001122",              // CAN FD
        "(1.0) vcan0 181#0",                     // half a byte
        "(1.0) vcan0 181#R9",                    // DLC beyond 8
        "(1.0) vcan0 800#",                      // beyond 11 bits
        "(1.0) vcan0 181#000000000000000000",    // 9 bytes
    ] {
        let err = candump::parse(bad).unwrap_err();
        assert!(err.starts_with("line 1: "), "{err}");
    }
}
