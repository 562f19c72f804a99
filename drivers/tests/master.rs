//! The master against two scripted drives on the in-memory bus.

mod common;

use std::sync::atomic::Ordering::SeqCst;
use std::time::{Duration, Instant};

use common::{deadline, master_config, node, spawn_drive, DriveHandle};
use scarad_drivers::bus::{BusEvent, BusFault, CanBus, MemoryBus, MemoryEndpoint};
use scarad_drivers::canopen::heartbeat::NodeHealth;
use scarad_drivers::canopen::nmt::NmtState;
use scarad_drivers::cia402::{
    DriveConfig, DriveState, DriveTarget, HoldingBrake, Identity, TorqueScale, DEFAULT_QUICK_STOP_DECELERATION_RAD_S2,
};
use scarad_drivers::frame_bits;
use scarad_drivers::{Feedback, Frame, FrameCounters, Master, MasterConfig};

struct Rig {
    bus: MemoryBus,
    master: Master<MemoryEndpoint, 2>,
    drives: [DriveHandle; 2],
}

fn enabled_rig() -> Rig {
    rig_with(master_config())
}

fn rig_with(config: MasterConfig<2>) -> Rig {
    let bus = MemoryBus::new();
    let master = Master::new(bus.endpoint(), config).unwrap();
    let drives = [spawn_drive(&bus, 1), spawn_drive(&bus, 2)];
    let mut rig = Rig { bus, master, drives };
    rig.master.bring_up().unwrap();
    rig
}

impl Rig {
    fn cycle(&mut self, torque: [f64; 2]) -> Feedback<2> {
        let fb = self.master.begin_cycle(deadline()).unwrap();
        self.master.finish_cycle(&torque).unwrap();
        fb
    }
}

fn state(fb: &Feedback<2>, axis: usize) -> Option<DriveState> {
    fb.drives[axis].sample.and_then(|s| s.state)
}

#[test]
fn bring_up_from_power_on_to_operation_enabled() {
    let mut rig = enabled_rig();
    for d in &rig.drives {
        // Start-up configuration as written by SDO.
        assert_eq!(d.od(0x6060, 0), Some(vec![10]));
        assert_eq!(d.od(0x1A00, 0), Some(vec![3]));
        assert_eq!(d.od(0x1A00, 1), Some(0x6041_0010u32.to_le_bytes().to_vec()));
        assert_eq!(d.od(0x1600, 2), Some(0x6071_0010u32.to_le_bytes().to_vec()));
        assert_eq!(d.od(0x1400, 2), Some(vec![1]));
        assert_eq!(d.od(0x1017, 0), Some(20u16.to_le_bytes().to_vec()));
        assert_eq!(d.od(0x1016, 1), Some(vec![200, 0, 127, 0]));
        assert_eq!(d.od(0x6076, 0), Some(10_000u32.to_le_bytes().to_vec()));
        assert_eq!(d.od(0x6072, 0), Some(1500u16.to_le_bytes().to_vec()));
        // The drive stops by itself if the master goes: quick stop, on the ramp, to Switch on
        // disabled (0x6007 = 3, 0x605A = 2), and ramps down before a Fault (0x605E = 2).
        assert_eq!(
            (d.od(0x6007, 0), d.od(0x605A, 0), d.od(0x605E, 0)),
            (Some(vec![3, 0]), Some(vec![2, 0]), Some(vec![2, 0]))
        );
        let counts_s2 =
            (DEFAULT_QUICK_STOP_DECELERATION_RAD_S2 * f64::from(1u32 << 20) / std::f64::consts::TAU).round();
        assert_eq!(d.od(0x6085, 0), Some((counts_s2 as u32).to_le_bytes().to_vec()));
        // No brake: RPDO1 stays controlword and target torque, the outputs the drive's own.
        assert_eq!(d.od(0x1600, 0), Some(vec![2]));
        assert_eq!(d.od(0x60FE, 2), None);
        // The CiA 402 walk: shutdown, switch on, enable operation, in that order.
        let cws = d.controlwords();
        let first = |w: u16| cws.iter().position(|&c| c == w).unwrap();
        assert!(first(0x06) < first(0x07) && first(0x07) < first(0x0F), "{cws:x?}");
        assert_eq!(d.last_state(), Some(DriveState::OperationEnabled));
        // Pre-operational for the configuration, then start.
        let nmt = d.observed.lock().unwrap().nmt_commands.clone();
        assert_eq!(nmt, [0x80, 0x01]);
    }
    // Torque goes through once enabled: 1.5 N m = 150 per mille, echoed as torque actual.
    rig.cycle([1.5, -0.25]);
    let fb = rig.cycle([1.5, -0.25]);
    assert!(fb.is_clean(), "{fb:?}");
    let s = fb.drives[0].sample.unwrap();
    assert_eq!((s.raw.torque, s.state), (150, Some(DriveState::OperationEnabled)));
    assert!((s.torque_nm - 1.5).abs() < 1e-9);
    assert_eq!(fb.drives[1].sample.unwrap().raw.torque, -25);
    // The next heartbeats (20 ms period) report Operational.
    std::thread::sleep(Duration::from_millis(25));
    rig.cycle([0.0, 0.0]);
    assert_eq!(rig.master.health(0), Some(NodeHealth::Alive(NmtState::Operational)));
    // Beyond max torque (15 N m) is an error, and nothing is sent.
    let err = rig.master.finish_cycle(&[15.5, 0.0]).unwrap_err();
    assert!(err.to_string().contains("node 1"), "{err}");
}

#[test]
fn a_drive_that_never_boots_is_reported() {
    let bus = MemoryBus::new();
    let mut cfg = master_config();
    cfg.boot_timeout = Duration::from_millis(100);
    let mut master = Master::new(bus.endpoint(), cfg).unwrap();
    let _d1 = spawn_drive(&bus, 1);
    let err = master.bring_up().unwrap_err();
    assert_eq!(err.to_string(), "node 2: no boot-up, heartbeat or SDO answer");
}

#[test]
fn a_drive_that_booted_before_the_master_is_found_by_an_sdo_read_not_reset() {
    // Both boot-ups are sent before the master listens, and the drives' heartbeats are off.
    let bus = MemoryBus::new();
    let mut spy = bus.endpoint();
    let drives = [spawn_drive(&bus, 1), spawn_drive(&bus, 2)];
    std::thread::sleep(Duration::from_millis(50));
    let mut cfg = master_config();
    cfg.boot_timeout = Duration::from_millis(200);
    let mut master = Master::new(bus.endpoint(), cfg).unwrap();
    master.bring_up().unwrap();
    assert!(drives.iter().all(|d| d.od(0x6060, 0) == Some(vec![10])));
    let mut resets = 0;
    while let Ok(Some(BusEvent::Frame(f))) = spy.recv_until(Instant::now()) {
        resets += usize::from(f.id().raw() == 0 && f.data().first() == Some(&0x82));
    }
    assert_eq!(resets, 0, "no NMT reset communication was needed");
}

#[test]
fn a_drive_of_another_identity_or_profile_is_refused_before_it_is_configured() {
    let [vendor, product, revision] = common::SCRIPTED_IDENTITY;
    let wrong_revision = Identity { vendor_id: vendor, product_code: product, revision: Some(revision + 1) };
    let right = Identity { revision: Some(revision), ..wrong_revision };
    for (identity, device_type, expected) in [
        (
            wrong_revision,
            0x0002_0192u32,
            "node 2: revision number 0x1018:03 is 0x00000007, the configured drive's is 0x00000008",
        ),
        (right, 0x0002_0191, "node 2: device type 0x1000 is 0x00020191, not a CiA 402 drive (profile 0x0192)"),
    ] {
        let bus = MemoryBus::new();
        let mut cfg = master_config();
        cfg.drives[1].identity = Some(identity);
        let mut master = Master::new(bus.endpoint(), cfg).unwrap();
        let _d1 = spawn_drive(&bus, 1);
        let d2 = common::spawn_drive_edited(bus.endpoint(), 2, |od| {
            od.insert((0x1000, 0), device_type.to_le_bytes().to_vec());
        });
        let err = master.bring_up().unwrap_err();
        assert_eq!(err.to_string(), expected);
        // Nothing was written to it.
        assert_eq!((d2.od(0x6060, 0), d2.od(0x1017, 0)), (None, None));
    }
    // The right identity is taken.
    let bus = MemoryBus::new();
    let mut cfg = master_config();
    cfg.drives = cfg.drives.map(|d| DriveConfig { identity: Some(right), ..d });
    let mut master = Master::new(bus.endpoint(), cfg).unwrap();
    let _drives = [spawn_drive(&bus, 1), spawn_drive(&bus, 2)];
    master.bring_up().unwrap();
}

#[test]
fn a_drive_that_owns_its_rated_torque_is_read_and_the_joint_limit_written_in_it() {
    // Joint 2 behind a 50:1 gear, limited to 15 N m at the joint; its drive knows its motor
    // (1.27 N m rated) and the master's provisional 1 N m is not what it uses.
    let geared = |mut cfg: MasterConfig<2>| {
        cfg.drives[1].torque = TorqueScale::for_joint_limit(1_000, 50.0, 15.0).unwrap();
        cfg.drives[1].rated_torque_from_drive = true;
        cfg
    };
    let bus = MemoryBus::new();
    let mut master = Master::new(bus.endpoint(), geared(master_config())).unwrap();
    let _d1 = spawn_drive(&bus, 1);
    let d2 = common::spawn_drive_edited(bus.endpoint(), 2, |od| {
        od.insert((0x6076, 0), 1_270u32.to_le_bytes().to_vec());
    });
    master.bring_up().unwrap();
    let torque = master.drive_config(1).unwrap().torque;
    // 15 N m / (1.27 N m × 50) = 236.2 ‰.
    assert_eq!((torque.rated_mnm(), torque.max_permille()), (1_270, 236));
    assert!((torque.to_nm(1000) - 63.5).abs() < 1e-9);
    assert_eq!(d2.od(0x6072, 0), Some(236u16.to_le_bytes().to_vec()));
    // A rated torque in which the joint's limit is no ‰ the drive takes is refused, naming it,
    // before anything else is written.
    let bus = MemoryBus::new();
    let mut master = Master::new(bus.endpoint(), geared(master_config())).unwrap();
    let _d1 = spawn_drive(&bus, 1);
    let d2 = common::spawn_drive_edited(bus.endpoint(), 2, |od| {
        od.insert((0x6076, 0), 1u32.to_le_bytes().to_vec());
    });
    let e = master.bring_up().unwrap_err().to_string();
    assert!(e.starts_with("node 2: rated torque 0x6076:00 reads 1 mN m: torque limit 15"), "{e}");
    assert_eq!((d2.od(0x6072, 0), d2.od(0x6060, 0)), (None, None));
}

#[test]
fn start_up_sdos_follow_the_masters_own_in_order_and_are_read_back() {
    use scarad_drivers::canopen::sdo::ObjectAddr;
    use scarad_drivers::cia402::{SdoWrite, StartupSdos};
    let write = |index, sub, value: &[u8]| SdoWrite::new(ObjectAddr::new(index, sub), value).unwrap();
    let limited = ObjectAddr::new(common::LIMITED_PARAMETER, 0);
    // Joint 2's drive: a vendor gain, then a 32-bit parameter, written in that order after the
    // master's own (the mode of operation last of those).
    let sdos = [write(0x2010, 0, &1200u16.to_le_bytes()), write(0x2011, 3, &(-5i32).to_le_bytes())];
    let bus = MemoryBus::new();
    let mut cfg = master_config();
    cfg.drives[1].startup = StartupSdos::new(&sdos).unwrap();
    let mut master = Master::new(bus.endpoint(), cfg).unwrap();
    let _d1 = spawn_drive(&bus, 1);
    let d2 = spawn_drive(&bus, 2);
    master.bring_up().unwrap();
    assert_eq!(d2.od(0x2010, 0), Some(1200u16.to_le_bytes().to_vec()));
    assert_eq!(d2.od(0x2011, 3), Some((-5i32).to_le_bytes().to_vec()));
    // A parameter the drive takes but does not keep as written is refused, naming it and both
    // values, before the drive is started.
    let bus = MemoryBus::new();
    let mut cfg = master_config();
    cfg.drives[0].startup = StartupSdos::new(&[write(limited.index, 0, &1500u16.to_le_bytes())]).unwrap();
    let mut master = Master::new(bus.endpoint(), cfg).unwrap();
    let d1 = spawn_drive(&bus, 1);
    let _d2 = spawn_drive(&bus, 2);
    let e = master.bring_up().unwrap_err().to_string();
    assert_eq!(e, "node 1: start-up SDO 0x2f00:00 reads back [e8, 03] after [dc, 05] was written");
    assert!(!d1.observed.lock().unwrap().nmt_commands.contains(&0x01), "never started");
    // One that would write an object the master configures is refused before anything is sent.
    let mut cfg = master_config();
    cfg.drives[1].startup = StartupSdos::new(&[write(0x6071, 0, &[0, 0])]).unwrap();
    let e = Master::new(MemoryBus::new().endpoint(), cfg).map(drop).unwrap_err().to_string();
    assert_eq!(e, "node 2: the start-up SDO to 0x6071:00 would write an object the master configures itself");
}

#[test]
fn a_probe_reads_what_the_drives_are_and_changes_nothing() {
    let [vendor, product, revision] = common::SCRIPTED_IDENTITY;
    let bus = MemoryBus::new();
    let mut cfg = master_config();
    cfg.drives[1].identity = Some(Identity { vendor_id: vendor, product_code: product, revision: Some(revision) });
    let mut master = Master::new(bus.endpoint(), cfg).unwrap();
    let rated = |mnm: u32| {
        move |od: &mut std::collections::BTreeMap<(u16, u8), Vec<u8>>| {
            od.insert((0x6076, 0), mnm.to_le_bytes().to_vec());
        }
    };
    let d1 = common::spawn_drive_edited(bus.endpoint(), 1, rated(10_000));
    let d2 = common::spawn_drive_edited(bus.endpoint(), 2, rated(12_500));
    let probes = master.probe().unwrap();
    assert_eq!(
        probes[1],
        scarad_drivers::Probe {
            device_type: 0x0002_0192,
            vendor_id: vendor,
            product_code: product,
            revision: Some(revision),
            rated_torque_mnm: 12_500
        }
    );
    assert_eq!(probes[0].rated_torque_mnm, 10_000);
    // Nothing was written and no NMT command sent: the drives are as they booted.
    for d in [&d1, &d2] {
        assert_eq!((d.od(0x6060, 0), d.od(0x1017, 0)), (None, None));
        assert!(d.observed.lock().unwrap().nmt_commands.is_empty());
    }
    // A drive without a revision number (CiA 301 makes only the vendor-ID mandatory) is probed
    // where its identity does not name one, and refused where it does.
    let without_revision = |bus: &MemoryBus, node| {
        common::spawn_drive_edited(bus.endpoint(), node, |od| {
            od.remove(&(0x1018, 3));
            od.insert((0x6076, 0), 10_000u32.to_le_bytes().to_vec());
        })
    };
    let bus = MemoryBus::new();
    let mut master = Master::new(bus.endpoint(), master_config()).unwrap();
    let _drives = [without_revision(&bus, 1), common::spawn_drive_edited(bus.endpoint(), 2, rated(12_500))];
    let probes = master.probe().unwrap();
    assert_eq!((probes[0].revision, probes[1].revision), (None, Some(revision)));
    let bus = MemoryBus::new();
    let mut cfg = master_config();
    cfg.drives[0].identity = Some(Identity { vendor_id: vendor, product_code: product, revision: Some(revision) });
    let mut master = Master::new(bus.endpoint(), cfg).unwrap();
    let _drives = [without_revision(&bus, 1), common::spawn_drive_edited(bus.endpoint(), 2, rated(12_500))];
    let e = master.probe().unwrap_err().to_string();
    assert!(e.contains("0x1018:03") && e.contains("aborted"), "{e}");
    // Another identity is refused as bring-up refuses it.
    let bus = MemoryBus::new();
    let mut cfg = master_config();
    cfg.drives[0].identity = Some(Identity { vendor_id: vendor + 1, product_code: product, revision: None });
    let mut master = Master::new(bus.endpoint(), cfg).unwrap();
    let _drives = [spawn_drive(&bus, 1), spawn_drive(&bus, 2)];
    let e = master.probe().unwrap_err().to_string();
    assert!(e.starts_with("node 1: vendor-ID 0x1018:01"), "{e}");
    // A bus another master runs (a daemon: its SYNCs, or its heartbeat as this master's node id)
    // is refused before any drive is asked.
    for (id, says) in [(0x080u16, "a SYNC"), (0x77F, "a heartbeat of its node id")] {
        let bus = MemoryBus::new();
        let mut master = Master::new(bus.endpoint(), master_config()).unwrap();
        let drives = [spawn_drive(&bus, 1), spawn_drive(&bus, 2)];
        let mut other = bus.endpoint();
        let running = std::thread::spawn(move || {
            for _ in 0..50 {
                let data: &[u8] = if id == 0x080 { &[] } else { &[0x05] };
                other.send(&Frame::new(scarad_drivers::CanId::new(id).unwrap(), data).unwrap()).unwrap();
                std::thread::sleep(Duration::from_millis(10));
            }
        });
        let e = master.probe().unwrap_err().to_string();
        assert_eq!(
            e,
            format!("another master runs the bus ({says} heard, this master being node 127): stop it before probing")
        );
        running.join().unwrap();
        for d in &drives {
            assert_eq!(d.od(0x1018, 1), None, "nothing asked");
        }
    }
}

#[test]
fn missing_tpdo_is_reported_against_the_right_node() {
    let mut rig = enabled_rig();
    rig.drives[1].controls.mute_tpdo.store(true, SeqCst);
    let start = Instant::now();
    let fb = rig.master.begin_cycle(start + Duration::from_millis(20)).unwrap();
    assert!(start.elapsed() >= Duration::from_millis(20), "waited up to the deadline");
    assert_eq!(fb.missing().collect::<Vec<_>>(), [node(2)]);
    assert!(fb.drives[0].sample.is_some() && !fb.drives[0].missing);
    assert!(fb.drives[1].sample.is_none());
    rig.master.finish_cycle(&[0.0, 0.0]).unwrap();

    // Late: node 2's TPDO comes 30 ms after SYNC, past a 5 ms deadline; the next cycle says so.
    rig.drives[1].controls.mute_tpdo.store(false, SeqCst);
    rig.drives[1].controls.tpdo_delay_ms.store(30, SeqCst);
    let fb = rig.master.begin_cycle(Instant::now() + Duration::from_millis(5)).unwrap();
    assert_eq!(fb.missing().collect::<Vec<_>>(), [node(2)]);
    rig.master.finish_cycle(&[0.0, 0.0]).unwrap();
    rig.drives[1].controls.tpdo_delay_ms.store(0, SeqCst);
    std::thread::sleep(Duration::from_millis(40));
    let before = rig.master.counters().late_tpdo;
    let fb = rig.master.begin_cycle(deadline()).unwrap();
    assert!(fb.drives[1].late && !fb.drives[0].late, "{fb:?}");
    assert!(rig.master.counters().late_tpdo > before);
}

#[test]
fn lost_drive_heartbeat_is_detected_within_the_consumer_time() {
    let mut rig = enabled_rig();
    let timeout = Duration::from_millis(60); // common::drive_config
    let period = Duration::from_millis(20);
    rig.drives[0].controls.mute_heartbeat.store(true, SeqCst);
    let muted = Instant::now();
    let detected = loop {
        let fb = rig.cycle([0.0, 0.0]);
        assert!(!fb.drives[1].lost, "only drive 1 went silent");
        if fb.drives[0].lost {
            break muted.elapsed();
        }
        assert!(muted.elapsed() < Duration::from_secs(2), "loss never detected");
        std::thread::sleep(Duration::from_millis(2));
    };
    // The last heartbeat came at most one period before muting; the consumer must fire once
    // the consumer time since it has passed, within a few cycles.
    assert!(detected + period >= timeout, "too early: {detected:?}");
    assert!(detected <= timeout + Duration::from_millis(30), "too late: {detected:?}");
    assert_eq!(rig.master.health(0), Some(NodeHealth::Lost));
    rig.drives[0].controls.mute_heartbeat.store(false, SeqCst);
    std::thread::sleep(Duration::from_millis(30));
    rig.cycle([0.0, 0.0]);
    assert!(matches!(rig.master.health(0), Some(NodeHealth::Alive(_))));
}

#[test]
fn emcy_is_decoded_and_fault_reset_needs_a_rising_edge() {
    let mut rig = enabled_rig();
    rig.drives[1].controls.inject_fault.store(true, SeqCst);
    rig.cycle([0.0, 0.0]);
    let fb = rig.cycle([0.0, 0.0]);
    let e = fb.drives[1].emergency.or(rig.master.last_emergency(1)).expect("EMCY from node 2");
    assert_eq!((e.node, e.code, e.register), (node(2), 0x2310, 0x03));
    assert_eq!(e.vendor, [0xDE, 0xAD, 0xBE, 0xEF, 0x01]);
    assert_eq!(e.description(), "continuous over-current (motor side)");
    assert_eq!(state(&fb, 1), Some(DriveState::Fault));
    assert_eq!(state(&fb, 0), Some(DriveState::OperationEnabled), "the other axis is unaffected");

    // Without a reset request the master holds bit 7 low and the drive stays in Fault.
    for _ in 0..5 {
        let fb = rig.cycle([0.0, 0.0]);
        assert_eq!(state(&fb, 1), Some(DriveState::Fault));
    }
    rig.master.request_fault_reset(1);
    let mut fb = rig.cycle([0.0, 0.0]);
    for _ in 0..20 {
        if state(&fb, 1) == Some(DriveState::OperationEnabled) {
            break;
        }
        fb = rig.cycle([0.0, 0.0]);
    }
    assert_eq!(state(&fb, 1), Some(DriveState::OperationEnabled), "re-enabled after reset");
    let cws = rig.drives[1].controlwords();
    let reset_at = cws.iter().position(|&c| c & 0x80 != 0).unwrap();
    assert_eq!(cws[reset_at - 1] & 0x80, 0, "bit 7 low before the reset: {cws:x?}");
    assert_eq!(cws.iter().filter(|&&c| c & 0x80 != 0).count(), 1, "one edge per request");
}

#[test]
fn a_level_instead_of_an_edge_does_not_reset() {
    // The scripted drive is edge-triggered, like CiA 402 requires: holding 0x80 does nothing.
    let mut rig = enabled_rig();
    rig.drives[0].controls.inject_fault.store(true, SeqCst);
    rig.cycle([0.0, 0.0]);
    let mut raw = rig.bus.endpoint();
    let rpdo = |cw: u16| Frame::from_raw(0x201, &[cw as u8, (cw >> 8) as u8, 0, 0]).unwrap();
    let sync = Frame::from_raw(0x080, &[]).unwrap();
    // The drive takes frames in order: the RPDO is latched before the SYNC applies it.
    let step = |raw: &mut MemoryEndpoint, cw: u16| {
        let handled = rig.drives[0].syncs_handled();
        raw.send(&rpdo(cw)).unwrap();
        raw.send(&sync).unwrap();
        rig.drives[0].wait_past_sync(handled);
    };
    step(&mut raw, 0x80); // rising edge from the master's 0x00: reset
    assert_eq!(rig.drives[0].last_state(), Some(DriveState::SwitchOnDisabled));
    rig.drives[0].controls.inject_fault.store(true, SeqCst);
    step(&mut raw, 0x80); // fault again, with bit 7 still high
    for _ in 0..3 {
        step(&mut raw, 0x80);
        assert_eq!(rig.drives[0].last_state(), Some(DriveState::Fault), "a level is not an edge");
    }
    step(&mut raw, 0x00);
    step(&mut raw, 0x80);
    assert_eq!(rig.drives[0].last_state(), Some(DriveState::SwitchOnDisabled));
}

#[test]
fn unknown_nodes_and_malformed_frames_are_counted_and_ignored() {
    let mut rig = enabled_rig();
    rig.cycle([0.0, 0.0]);
    let mut intruder = rig.bus.endpoint();
    let before = rig.master.counters();
    let frames: [(u16, &[u8]); 9] = [
        (0x185, &[0; 8]),                      // TPDO1 of node 5: unknown node
        (0x705, &[0x05]),                      // heartbeat of node 5: unknown node
        (0x181, &[0; 6]),                      // TPDO1 of node 1, 6 bytes: wrong length
        (0x082, &[0; 3]),                      // EMCY of node 2, 3 bytes: wrong length
        (0x702, &[0x33]),                      // heartbeat with an undefined NMT state
        (0x100, &[1, 2, 3, 4, 5, 6]),          // TIME: not consumed
        (0x7E5, &[0; 8]),                      // LSS: outside the predefined set
        (0x202, &[0x0F, 0, 0x10, 0x27]),       // another master's RPDO
        (0x582, &[0x60, 0, 0, 0, 0, 0, 0, 0]), // stray SDO response
    ];
    for (id, data) in frames {
        intruder.send(&Frame::from_raw(id, data).unwrap()).unwrap();
    }
    std::thread::sleep(Duration::from_millis(5));
    let fb = rig.cycle([0.0, 0.0]);
    let c = rig.master.counters();
    let delta = FrameCounters {
        unexpected_cob_id: c.unexpected_cob_id - before.unexpected_cob_id,
        unknown_node: c.unknown_node - before.unknown_node,
        wrong_length: c.wrong_length - before.wrong_length,
        invalid_value: c.invalid_value - before.invalid_value,
        late_tpdo: c.late_tpdo - before.late_tpdo,
        bus_faults: c.bus_faults - before.bus_faults,
    };
    assert_eq!(
        delta,
        FrameCounters {
            unexpected_cob_id: 4,
            unknown_node: 2,
            wrong_length: 2,
            invalid_value: 1,
            late_tpdo: 0,
            bus_faults: 0
        }
    );
    // The good frames of the cycle were unaffected.
    assert!(fb.missing().next().is_none(), "{fb:?}");
    assert_eq!(state(&fb, 0), Some(DriveState::OperationEnabled));
}

#[test]
fn bus_faults_are_reported_in_the_cycle() {
    let mut rig = enabled_rig();
    rig.bus.inject(BusEvent::Fault(BusFault::BusOff.into()));
    let fb = rig.cycle([0.0, 0.0]);
    assert!(fb.faults.contains(BusFault::BusOff) && !fb.is_clean());
    assert_eq!(rig.master.counters().bus_faults, 1);
    let fb = rig.cycle([0.0, 0.0]);
    assert!(fb.faults.is_empty());
}

#[test]
fn bring_up_resets_a_drive_that_starts_in_fault() {
    let bus = MemoryBus::new();
    let mut master = Master::new(bus.endpoint(), master_config()).unwrap();
    let drives = [spawn_drive(&bus, 1), spawn_drive(&bus, 2)];
    // Drive 2 faults at its first SYNC (e.g. a stale over-current from before the restart).
    drives[1].controls.inject_fault.store(true, SeqCst);
    master.bring_up().unwrap();
    assert_eq!(drives[1].last_state(), Some(DriveState::OperationEnabled));
    assert_eq!(master.last_emergency(1).map(|e| e.code), Some(0x2310));
    let cws = drives[1].controlwords();
    let reset_at = cws.iter().position(|&c| c == 0x80).expect("a fault reset");
    assert_eq!(cws[reset_at - 1] & 0x80, 0, "{cws:x?}");
}

#[test]
fn quick_stop_and_disable() {
    let mut rig = enabled_rig();
    rig.master.set_target(0, DriveTarget::QuickStop);
    rig.master.set_target(1, DriveTarget::Disabled);
    rig.cycle([0.0, 0.0]);
    let mut fb = rig.cycle([0.0, 0.0]);
    for _ in 0..5 {
        fb = rig.cycle([0.0, 0.0]);
    }
    // Quick stop active, then (quick stop option codes 1-4, as the scripted drive does)
    // Switch on disabled once stopped.
    let states = rig.drives[0].observed.lock().unwrap().states.clone();
    let qs = states.iter().position(|&s| s == DriveState::QuickStopActive).expect("quick stop");
    assert_eq!(states[qs - 1], DriveState::OperationEnabled);
    assert_eq!(state(&fb, 0), Some(DriveState::SwitchOnDisabled));
    assert_eq!(rig.drives[0].controlwords().last(), Some(&0x02));
    assert_eq!(state(&fb, 1), Some(DriveState::SwitchOnDisabled));
    // Disable went through Disable operation (0x07) first, not straight to no voltage.
    let cws = rig.drives[1].controlwords();
    let last_enable = cws.iter().rposition(|&c| c == 0x0F).unwrap();
    assert_eq!(&cws[last_enable + 1..last_enable + 3], &[0x07, 0x00], "{cws:x?}");
    // Torque commands are withheld from drives that are not enabled.
    assert_eq!(fb.drives[0].sample.unwrap().raw.torque, 0);
}

#[test]
fn the_cycle_traffic_is_the_configured_frame_set() {
    let mut rig = enabled_rig();
    let set = master_config().frame_set();
    assert_eq!(set.cycle_bits, 515, "SYNC, two RPDO1 and two TPDO1 (DESIGN.md §4)");
    let before = rig.master.traffic();
    let start = Instant::now();
    let cycles = 200;
    for _ in 0..cycles {
        rig.cycle([0.0, 0.0]);
    }
    let elapsed = start.elapsed();
    let t = rig.master.traffic().since(&before);
    // Besides the cycle's frames only heartbeats (1 byte, 65 bit) pass: the master's and the
    // drives', each at most once per heartbeat period (and one more for the phase).
    let heartbeats = |period: Duration| (elapsed.as_secs_f64() / period.as_secs_f64()).floor() as u64 + 1;
    let sent_extra = t.sent.frames - 3 * cycles;
    let received_extra = t.received.frames - 2 * cycles;
    assert!(sent_extra <= heartbeats(master_config().heartbeat_period), "{sent_extra} extra frames sent");
    assert!(received_extra <= 2 * heartbeats(Duration::from_millis(20)), "{received_extra} extra frames received");
    assert_eq!(t.sent.bits, cycles * (55 + 2 * 95) + sent_extra * 65);
    assert_eq!(t.received.bits, cycles * 2 * 135 + received_extra * 65);
}

#[test]
fn a_holding_brake_rides_in_rpdo1_engaged_from_bring_up() {
    let mut config = master_config();
    config.drives[0].brake =
        Some(HoldingBrake { engage: Duration::from_millis(30), release: Duration::from_millis(60) });
    let mut rig = rig_with(config);
    let braked = &rig.drives[0];
    assert_eq!(braked.od(0x1600, 0), Some(vec![3]));
    assert_eq!(braked.od(0x1600, 3), Some(0x60FE_0120u32.to_le_bytes().to_vec()), "digital outputs 0x60FE:01, 32 bit");
    assert_eq!(braked.od(0x60FE, 1), Some(vec![1, 0, 0, 0]), "set brake");
    assert_eq!(braked.od(0x60FE, 2), Some(vec![1, 0, 0, 0]), "bit 0 is the master's");
    let outputs = |d: &DriveHandle| d.observed.lock().unwrap().digital_outputs.clone();
    // Engaged in every RPDO1 of bring-up, enabling included (the first SYNC comes before any).
    let during_bring_up: Vec<_> = outputs(braked).into_iter().skip_while(Option::is_none).collect();
    assert!(during_bring_up.len() >= 3 && during_bring_up.iter().all(|&o| o == Some(1)), "{during_bring_up:?}");
    assert_eq!(braked.last_state(), Some(DriveState::OperationEnabled));
    assert_eq!(rig.master.brake_engaged(0), Some(true));
    assert_eq!(rig.master.brake_engaged(1), None, "axis 2 has no brake");
    assert!(outputs(&rig.drives[1]).iter().all(Option::is_none), "axis 2's RPDO1 is 4 bytes");

    rig.master.set_brake(0, false);
    rig.master.set_brake(1, true); // no brake: ignored
    assert_eq!((rig.master.brake_engaged(0), rig.master.brake_engaged(1)), (Some(false), None));
    for _ in 0..3 {
        rig.cycle([0.5, 0.0]);
    }
    assert_eq!(outputs(&rig.drives[0]).last(), Some(&Some(0)), "released");
    rig.master.set_brake(0, true);
    for _ in 0..3 {
        rig.cycle([0.5, 0.0]);
    }
    assert_eq!(outputs(&rig.drives[0]).last(), Some(&Some(1)), "engaged again, torque still commanded");
    // The longer RPDO1 is in the bus budget: 8 data bytes instead of 4.
    let config = rig.master.drive_config(0).copied();
    assert_eq!(config.map(|c| c.rpdo1_bytes()), Some(8));
    let mut budget = master_config();
    let plain = budget.frame_set().cycle_bits;
    budget.drives[0].brake = config.and_then(|c| c.brake);
    assert_eq!(budget.frame_set().cycle_bits, plain + frame_bits(8) - frame_bits(4));
}

#[test]
fn await_quiet_takes_the_late_answers_to_earlier_syncs_and_gives_up_on_a_busy_bus() {
    let mut rig = enabled_rig();
    // Node 2 answers every SYNC 30 ms late, past three cycles' 5 ms deadlines: three answers
    // are on their way when the cycles stop.
    rig.drives[1].controls.tpdo_delay_ms.store(30, SeqCst);
    for _ in 0..3 {
        let fb = rig.master.begin_cycle(Instant::now() + Duration::from_millis(5)).unwrap();
        assert_eq!(fb.missing().collect::<Vec<_>>(), [node(2)]);
        rig.master.finish_cycle(&[0.0, 0.0]).unwrap();
    }
    rig.drives[1].controls.tpdo_delay_ms.store(0, SeqCst);
    // With the heartbeats silenced, the bus goes quiet once the late answers are in.
    for d in &rig.drives {
        d.controls.mute_heartbeat.store(true, SeqCst);
    }
    let (before, start) = (rig.master.counters().late_tpdo, Instant::now());
    assert!(rig.master.await_quiet(Duration::from_millis(50), Duration::from_secs(2)).unwrap());
    assert!(start.elapsed() >= Duration::from_millis(50));
    assert!(rig.master.counters().late_tpdo > before, "the late answers were taken");
    // The next cycle's answer is to its own SYNC: on time, none left over.
    let fb = rig.master.begin_cycle(deadline()).unwrap();
    assert!(!fb.drives[1].missing && !fb.drives[1].late, "{fb:?}");
    rig.master.finish_cycle(&[0.0, 0.0]).unwrap();
    // Heartbeats every 20 ms: the bus is never quiet for 100 ms, and it gives up at the limit.
    for d in &rig.drives {
        d.controls.mute_heartbeat.store(false, SeqCst);
    }
    let start = Instant::now();
    assert!(!rig.master.await_quiet(Duration::from_millis(100), Duration::from_millis(300)).unwrap());
    assert!(start.elapsed() >= Duration::from_millis(300));
}

#[test]
fn idle_keeps_the_master_heartbeat_going_and_takes_the_drives_heartbeats() {
    let mut rig = enabled_rig();
    rig.cycle([0.0, 0.0]);
    let before = rig.master.traffic();
    let start = Instant::now();
    rig.master.idle(start + Duration::from_millis(350)).unwrap();
    let elapsed = start.elapsed();
    assert!(elapsed >= Duration::from_millis(350));
    let t = rig.master.traffic().since(&before);
    // Only the master's heartbeat (65 bit) goes out, once per 100 ms period (one more for
    // the phase); the drives' (every 20 ms) come in.
    let periods = (elapsed.as_secs_f64() / master_config().heartbeat_period.as_secs_f64()).floor() as u64;
    assert!((periods..=periods + 1).contains(&t.sent.frames), "{} sent in {elapsed:?}", t.sent.frames);
    assert_eq!(t.sent.bits, t.sent.frames * 65);
    assert!(t.received.frames >= 2 * 15, "{} received", t.received.frames);
    // The next cycle finds both drives heard and answering.
    let fb = rig.cycle([0.0, 0.0]);
    assert_eq!(fb.missing().count(), 0, "{fb:?}");
    for axis in 0..2 {
        assert!(matches!(rig.master.health(axis), Some(NodeHealth::Alive(_))), "{:?}", rig.master.health(axis));
    }
}

#[test]
fn a_long_wait_for_the_tpdos_keeps_the_master_heartbeat_going() {
    let mut rig = enabled_rig();
    rig.cycle([0.0, 0.0]);
    // Node 2 answers a second late: the cycle waits out its whole 350 ms deadline.
    rig.drives[1].controls.tpdo_delay_ms.store(1000, SeqCst);
    let before = rig.master.traffic();
    let start = Instant::now();
    let fb = rig.master.begin_cycle(start + Duration::from_millis(350)).unwrap();
    let waited = start.elapsed();
    assert_eq!(fb.missing().collect::<Vec<_>>(), [node(2)]);
    assert!(waited >= Duration::from_millis(350), "{waited:?}");
    // The SYNC, and the master's heartbeat once per 100 ms period meanwhile.
    let periods = (waited.as_secs_f64() / master_config().heartbeat_period.as_secs_f64()).floor() as u64;
    let sent = rig.master.traffic().since(&before).sent.frames;
    assert!(sent > periods, "{sent} frames sent in {waited:?}");
}

#[test]
fn in_lockstep_a_drive_that_answers_the_syncs_is_not_lost_without_its_heartbeat() {
    // The simulated drives' heartbeats can come late when their process stalls; their TPDOs
    // prove them alive. Without the option the same muted heartbeat is a lost drive.
    for proves in [true, false] {
        let mut cfg = master_config();
        cfg.tpdo_proves_alive = proves;
        let mut rig = rig_with(cfg);
        rig.drives[0].controls.mute_heartbeat.store(true, SeqCst);
        let until = Instant::now() + Duration::from_millis(300); // 5 consumer times
        let mut lost = false;
        while Instant::now() < until {
            lost |= rig.cycle([0.0, 0.0]).drives[0].lost;
            std::thread::sleep(Duration::from_millis(2));
        }
        assert_eq!(lost, !proves, "tpdo_proves_alive = {proves}");
        // A drive that falls silent altogether is still caught, by its missing TPDOs.
        if proves {
            rig.drives[0].controls.mute_tpdo.store(true, SeqCst);
            let fb = rig.master.begin_cycle(Instant::now() + Duration::from_millis(20)).unwrap();
            assert_eq!(fb.missing().collect::<Vec<_>>(), [node(1)]);
        }
    }
}

#[test]
fn a_drive_whose_heartbeat_is_lost_is_not_waited_for() {
    let mut rig = enabled_rig();
    rig.cycle([0.0, 0.0]);
    // Node 2 goes silent: no heartbeat, its TPDOs a second late.
    rig.drives[1].controls.mute_heartbeat.store(true, SeqCst);
    rig.drives[1].controls.tpdo_delay_ms.store(1_000, SeqCst);
    let lost = Instant::now() + Duration::from_secs(2);
    while rig.master.health(1) != Some(NodeHealth::Lost) {
        assert!(Instant::now() < lost, "node 2 never lost");
        rig.master.begin_cycle(Instant::now() + Duration::from_millis(5)).unwrap();
        rig.master.finish_cycle(&[0.0, 0.0]).unwrap();
    }
    // A lost drive is not waited for: the cycle ends with node 1's TPDO, not at the deadline.
    let start = Instant::now();
    let fb = rig.master.begin_cycle(start + Duration::from_millis(350)).unwrap();
    assert_eq!(fb.missing().collect::<Vec<_>>(), [node(2)]);
    assert!(start.elapsed() < Duration::from_millis(100), "{:?}", start.elapsed());
}

#[test]
fn a_drive_whose_encoder_resolution_is_not_the_configured_one_is_refused_before_enabling() {
    // 0x608F: 131 072 increments per motor revolution, read-only in the drive.
    let resolution = |od: &mut std::collections::BTreeMap<(u16, u8), Vec<u8>>| {
        od.insert((0x608F, 1), 262_144u32.to_le_bytes().to_vec());
        od.insert((0x608F, 2), 2u32.to_le_bytes().to_vec());
    };
    for (configured, ok) in [(131_072, true), (65_536, false)] {
        let bus = MemoryBus::new();
        let mut cfg = master_config();
        cfg.drives[1].encoder_resolution = Some(configured);
        let mut master = Master::new(bus.endpoint(), cfg).unwrap();
        let _d1 = spawn_drive(&bus, 1);
        let d2 = common::spawn_drive_edited(bus.endpoint(), 2, resolution);
        let result = master.bring_up();
        if ok {
            result.unwrap();
        } else {
            let e = result.unwrap_err().to_string();
            assert_eq!(
                e,
                "node 2: position encoder resolution 0x608F reads 262144 increments per 2 motor revolution(s); \
                 the configuration has 65536 counts per motor revolution"
            );
            assert_ne!(d2.last_state(), Some(DriveState::OperationEnabled), "refused before enabling");
        }
    }
}

#[test]
fn bring_up_reports_each_drives_steps_in_order() {
    let bus = MemoryBus::new();
    let mut master = Master::new(bus.endpoint(), master_config()).unwrap();
    let _drives = [spawn_drive(&bus, 1), spawn_drive(&bus, 2)];
    let mut steps = Vec::new();
    master.bring_up_reporting(|step| steps.push(step)).unwrap();
    let shown: Vec<String> = steps.iter().map(|s| s.to_string()).collect();
    assert_eq!(shown.len(), 5, "{shown:#?}");
    assert!(shown[0].starts_with("node 1: found by its boot-up or heartbeat after "), "{shown:#?}");
    assert!(shown[1].starts_with("node 2: found by its boot-up"), "{shown:#?}");
    assert!(
        shown[2].starts_with("node 1: a CiA 402 drive as configured, ") && shown[2].contains(" SDO writes taken"),
        "{shown:#?}"
    );
    assert!(shown[3].starts_with("node 2: a CiA 402 drive as configured"), "{shown:#?}");
    assert!(shown[4].starts_with("every drive operational and enabled"), "{shown:#?}");
}
