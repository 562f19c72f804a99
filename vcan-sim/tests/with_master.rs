//! The project's CiA 402 master (drivers) against the emulated drives, over the in-memory
//! bus: bring-up, cycles with torque, and the drives' own reaction when the master dies.

use scarad_drivers::bus::MemoryBus;
use scarad_drivers::canopen::NodeId;
use scarad_drivers::cia402::{
    Direction, DriveConfig, DriveState, DriveStop, DriveTarget, Homing, HomingSpec, MasterHeartbeat, PositionScale,
    RpdoTransmission, TorqueScale,
};
use scarad_drivers::{HomingFailure, Master, MasterConfig};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use vcan_sim::runner;
use vcan_sim::sim::{Sim, TimeMode};
use vcan_sim::sim_config::SimConfig;

struct Drives {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<(Sim, Vec<f64>)>>,
}

impl Drives {
    /// The simulated drives on their own endpoint and thread; returns the sim and the
    /// recorded joint-1 positions when stopped.
    fn start(bus: &MemoryBus) -> Drives {
        Drives::start_in(bus, TimeMode::Lockstep)
    }

    fn start_in(bus: &MemoryBus, mode: TimeMode) -> Drives {
        Drives::start_with(bus, mode, SimConfig::default())
    }

    fn start_with(bus: &MemoryBus, mode: TimeMode, config: SimConfig) -> Drives {
        let mut endpoint = bus.endpoint();
        let stop = Arc::new(AtomicBool::new(false));
        let stop_thread = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let mut boot = Vec::new();
            let mut sim = Sim::new(&config, mode, Instant::now(), &mut boot);
            let (_tx, injections) = std::sync::mpsc::channel();
            let mut record = Vec::new();
            {
                let mut recorder = runner::Recorder::new(&mut record).unwrap();
                runner::run(&mut sim, &mut endpoint, boot, &stop_thread, &injections, Some(&mut recorder)).unwrap();
            }
            let text = String::from_utf8(record).unwrap();
            let q1 = text.lines().skip(1).map(|l| l.split(',').nth(1).unwrap().parse().unwrap()).collect();
            (sim, q1)
        });
        Drives { stop, thread: Some(thread) }
    }

    fn stop(mut self) -> (Sim, Vec<f64>) {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

fn drive_config(node: u8, rated_mnm: u32, rpdo: RpdoTransmission) -> DriveConfig {
    let mut config = DriveConfig::new(
        NodeId::new(node).unwrap(),
        PositionScale::new(1 << 20, 0, Direction::Normal).unwrap(),
        TorqueScale::new(rated_mnm, 1000).unwrap(),
    );
    config.rpdo_transmission = rpdo;
    config.master_heartbeat =
        Some(MasterHeartbeat { master: NodeId::new(127).unwrap(), timeout: Duration::from_millis(150) });
    config
}

fn master(bus: &MemoryBus, rpdo: RpdoTransmission) -> Master<scarad_drivers::bus::MemoryEndpoint, 2> {
    master_with(bus, rpdo, |_| {})
}

fn master_with(
    bus: &MemoryBus,
    rpdo: RpdoTransmission,
    adjust: impl Fn(&mut DriveConfig),
) -> Master<scarad_drivers::bus::MemoryEndpoint, 2> {
    let mut drives = [drive_config(1, 115_000, rpdo), drive_config(2, 15_000, rpdo)];
    drives.iter_mut().for_each(adjust);
    Master::new(bus.endpoint(), MasterConfig::new(NodeId::new(127).unwrap(), drives)).unwrap()
}

#[test]
fn the_master_brings_the_simulated_drives_up_and_drives_the_arm() {
    for rpdo in [RpdoTransmission::Synchronous, RpdoTransmission::Asynchronous] {
        let bus = MemoryBus::new();
        let mut master = master(&bus, rpdo);
        let drives = Drives::start(&bus);
        master.bring_up().expect("bring-up against the simulated drives");
        // As scarad does before its first lockstep cycle: the bring-up's cycles run on the
        // wall clock, and on a loaded machine the simulated drives answer some of them late.
        assert!(master.await_quiet(Duration::from_millis(20), Duration::from_secs(2)).unwrap());
        master.set_all_targets(DriveTarget::Enabled);
        let mut first = None;
        let mut last = None;
        for _ in 0..200 {
            let feedback = master.begin_cycle(Instant::now() + Duration::from_millis(50)).unwrap();
            assert!(feedback.is_clean(), "{rpdo:?}: {feedback:?}");
            let sample = feedback.drives[0].sample.unwrap();
            assert_eq!(sample.state, Some(DriveState::OperationEnabled));
            first.get_or_insert(sample.position_rad);
            last = Some(sample);
            master.finish_cycle(&[10.0, 0.0]).unwrap();
        }
        let (sim, q1) = drives.stop();
        let last = last.unwrap();
        assert!((last.torque_nm - 10.0).abs() < 0.12, "{rpdo:?}: torque actual {}", last.torque_nm);
        assert!(last.position_rad - first.unwrap() > 0.01, "{rpdo:?}: joint 1 turned under +10 N m");
        // The last TPDO carried the plant's position at the last SYNC, within one count; in
        // lockstep the plant has not moved since.
        let recorded = q1[q1.len() - 1];
        assert_eq!(recorded, sim.plant().state().position[0]);
        assert!((last.position_rad - recorded).abs() < 6.3e-6, "{rpdo:?}: {} vs {recorded}", last.position_rad);
    }
}

/// Joint 2 turned by 2 N m at the joint for 200 cycles, through its drive as `sim` builds it and
/// the master configured by `adjust`: its displacement, and the last torque it reported.
fn joint_2_under_2_nm(sim: SimConfig, adjust: impl Fn(&mut DriveConfig)) -> (f64, f64) {
    let bus = MemoryBus::new();
    let mut master = master_with(&bus, RpdoTransmission::Synchronous, adjust);
    let drives = Drives::start_with(&bus, TimeMode::Lockstep, sim);
    master.bring_up().expect("bring-up against the simulated drives");
    assert!(master.await_quiet(Duration::from_millis(20), Duration::from_secs(2)).unwrap());
    master.set_all_targets(DriveTarget::Enabled);
    let (mut first, mut last) = (None, None);
    for _ in 0..200 {
        let feedback = master.begin_cycle(Instant::now() + Duration::from_millis(50)).unwrap();
        assert!(feedback.is_clean(), "{feedback:?}");
        let sample = feedback.drives[1].sample.unwrap();
        first.get_or_insert(sample.position_rad);
        last = Some(sample);
        master.finish_cycle(&[0.0, 2.0]).unwrap();
    }
    drives.stop();
    let last = last.unwrap();
    (last.position_rad - first.unwrap(), last.torque_nm)
}

#[test]
fn a_geared_drive_of_another_make_turns_the_joint_as_the_direct_drive_does() {
    let (direct, direct_torque) = joint_2_under_2_nm(SimConfig::default(), |_| {});
    assert!(direct > 0.01 && (direct_torque - 2.0).abs() < 0.02, "{direct} rad, {direct_torque} N m");
    // Joint 2 on the commercial drive's data sheet: a 17-bit motor encoder behind 8:1 (2^20
    // counts per joint revolution again), its motor rated 1.875 N m (15 N m at the joint), which
    // it keeps read-only and the master reads.
    let mut sim = SimConfig::default();
    let eds =
        std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/eds/example-geared-cst-drive.eds"));
    sim.drives.eds = Some([
        std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/eds/vcan-sim-drive.eds")),
        eds,
    ]);
    sim.drives.gear_ratio = [1.0, 8.0];
    sim.drives.motor_rated_torque_nm = Some([115.0, 1.875]);
    let sim = sim.with_datasheets(std::path::Path::new("sim.toml"), "drives.eds").unwrap();
    let geared = |c: &mut DriveConfig| {
        if c.node.raw() == 2 {
            c.position = PositionScale::geared(131_072, 8.0, 0, Direction::Normal).unwrap();
            c.torque = TorqueScale::for_joint_limit(1_000, 8.0, 15.0).unwrap();
            c.rated_torque_from_drive = true;
        }
    };
    let (turned, torque) = joint_2_under_2_nm(sim.clone(), geared);
    assert!((turned - direct).abs() < 1e-3 * direct, "geared {turned} rad, direct {direct} rad");
    assert!((torque - 2.0).abs() < 0.02, "{torque} N m at the joint");
    // A master that takes the motor for the joint, as a direct drive: the same command puts
    // eight times the torque on the joint (and its 0x6072 eight times the limit).
    let as_direct = |c: &mut DriveConfig| {
        if c.node.raw() == 2 {
            c.rated_torque_from_drive = true;
        }
    };
    let (wrong, _) = joint_2_under_2_nm(sim, as_direct);
    assert!(wrong > 5.0 * direct, "{wrong} rad against {direct} rad");
}

/// The arm moving under the master, then the master gone (no more heartbeat, SYNC or RPDO),
/// on the wall clock so that the drives' own reactions play out; the drives as they end.
fn lose_the_master(stop: Option<DriveStop>) -> Sim {
    let bus = MemoryBus::new();
    let mut master = master_with(&bus, RpdoTransmission::Synchronous, |d| d.stop = stop);
    let drives = Drives::start_in(&bus, TimeMode::RealTime);
    master.bring_up().unwrap();
    master.set_all_targets(DriveTarget::Enabled);
    for _ in 0..100 {
        master.begin_cycle(Instant::now() + Duration::from_millis(50)).unwrap();
        master.finish_cycle(&[30.0, 3.0]).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    drop(master);
    std::thread::sleep(Duration::from_millis(400));
    drives.stop().0
}

#[test]
fn the_drives_stop_the_arm_when_the_master_stops() {
    // As the master configures them by default: a quick stop, then Switch on disabled.
    let sim = lose_the_master(Some(DriveStop::QuickStop { deceleration_rad_s2: 100.0 }));
    for axis in 0..2 {
        assert_eq!(sim.drive(axis).state(), DriveState::SwitchOnDisabled, "axis {axis}");
        assert_eq!(sim.drive(axis).torque_nm(), 0.0);
        let speed = sim.plant().state().velocity[axis];
        assert!(speed.abs() < 0.01, "axis {axis} still at {speed} rad/s");
    }
    // Left as commissioned (the simulated drives' power-on 0x6007 = 1, 0x605E = 0): a fault,
    // torque off at once.
    let sim = lose_the_master(None);
    for axis in 0..2 {
        assert_eq!(sim.drive(axis).state(), DriveState::Fault, "axis {axis}");
        assert_eq!(sim.drive(axis).torque_nm(), 0.0);
    }
}

/// Joint 2 on the commercial drive behind 8:1 with an incremental encoder that reads
/// `power_on` wherever the joint is, a home switch `switch_from_start_rad` above where it starts
/// (none: no switch), and homing by `method` to the home position at `HOME_RAD`.
fn incremental_joint_2(method: i8, switch_from_start_rad: Option<f64>) -> (SimConfig, impl Fn(&mut DriveConfig)) {
    let dir = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/eds"));
    let mut sim = SimConfig::default();
    sim.drives.eds = Some([dir.join("vcan-sim-drive.eds"), dir.join("example-geared-cst-drive.eds")]);
    sim.drives.gear_ratio = [1.0, 8.0];
    sim.drives.motor_rated_torque_nm = Some([115.0, 1.875]);
    sim.drives.power_on_counts = Some([0, POWER_ON]);
    sim.drives.incremental = [false, true];
    let start =
        Sim::new(&SimConfig::default(), TimeMode::Lockstep, Instant::now(), &mut Vec::new()).plant().state().position
            [1];
    sim.drives.home_switch_rad = switch_from_start_rad.map(|d| [10.0, start + d]);
    let sim = sim.with_datasheets(std::path::Path::new("sim.toml"), "drives.eds").unwrap();
    let geared = move |c: &mut DriveConfig| {
        if c.node.raw() == 2 {
            c.position = PositionScale::geared(131_072, 8.0, 0, Direction::Normal).unwrap();
            c.torque = TorqueScale::for_joint_limit(1_000, 8.0, 15.0).unwrap();
            c.rated_torque_from_drive = true;
            let spec = HomingSpec {
                method,
                switch_speed_rad_s: 0.5,
                zero_speed_rad_s: 0.1,
                acceleration_rad_s2: 5.0,
                home_rad: HOME_RAD,
            };
            c.homing = Some(Homing::new(&spec, &c.position).unwrap());
        }
    };
    (sim, geared)
}

const POWER_ON: i32 = 4_321_000;
const HOME_RAD: f64 = 0.25;
const COUNT_RAD: f64 = std::f64::consts::TAU / 1_048_576.0;

/// Homes joint 2 through the master's homing run, then enables both joints in CST: the run's
/// outcome, joint 2's reading after it, and the simulated arm.
fn home_joint_2(method: i8, switch_from_start_rad: Option<f64>) -> (Result<(), HomingFailure>, f64, Sim) {
    let (sim, geared) = incremental_joint_2(method, switch_from_start_rad);
    let bus = MemoryBus::new();
    let mut master = master_with(&bus, RpdoTransmission::Synchronous, geared);
    let drives = Drives::start_with(&bus, TimeMode::Lockstep, sim);
    master.bring_up().expect("bring-up against the simulated drives");
    assert!(master.await_quiet(Duration::from_millis(20), Duration::from_secs(2)).unwrap());
    master.set_all_targets(DriveTarget::Disabled);
    assert!(master.start_homing(1, Duration::from_secs(20)));
    assert!(!master.start_homing(1, Duration::from_secs(20)), "one run at a time");
    assert!(!master.start_homing(0, Duration::from_secs(20)), "joint 1 has no homing");
    let mut outcome = None;
    let mut reading = f64::NAN;
    // Joint 1's encoder stays absolute: it reads where the joint is.
    let first = master.begin_cycle(Instant::now() + Duration::from_millis(50)).unwrap();
    let start =
        Sim::new(&SimConfig::default(), TimeMode::Lockstep, Instant::now(), &mut Vec::new()).plant().state().position
            [0];
    assert!((first.drives[0].sample.unwrap().position_rad - start).abs() <= COUNT_RAD, "{first:?}");
    master.finish_cycle(&[0.0, 0.0]).unwrap();
    for _ in 0..60_000 {
        let feedback = master.begin_cycle(Instant::now() + Duration::from_millis(50)).unwrap();
        if let Some(sample) = feedback.drives[1].sample {
            reading = sample.position_rad;
        }
        if let Some(done) = outcome {
            // Both joints enabled in CST, holding by a little torque on joint 2.
            let both =
                feedback.drives.iter().all(|d| d.sample.and_then(|s| s.state) == Some(DriveState::OperationEnabled));
            if both || done != Ok(()) {
                break;
            }
        } else if let Some(done) = master.poll_homing(Instant::now()) {
            assert_eq!(master.homing_axis(), None);
            assert_ne!(master.drive_state(1), Some(DriveState::OperationEnabled), "the run ends disabled");
            outcome = Some(done);
            master.set_all_targets(DriveTarget::Enabled);
        }
        master.finish_cycle(&[0.0, 0.0]).unwrap();
    }
    let (sim, _) = drives.stop();
    (outcome.expect("the homing ended"), reading, sim)
}

#[test]
fn the_masters_homing_run_brings_an_incremental_joint_to_its_index_and_back_to_cst() {
    // Method 34: the next index pulse upwards, one per motor revolution: 2π/8 at the joint.
    let (outcome, reading, sim) = home_joint_2(34, None);
    assert_eq!(outcome, Ok(()));
    let q = sim.plant().state().position[1];
    let start =
        Sim::new(&SimConfig::default(), TimeMode::Lockstep, Instant::now(), &mut Vec::new()).plant().state().position
            [1];
    let pitch = std::f64::consts::TAU / 8.0;
    let index = (start / pitch).ceil() * pitch;
    assert!((q - index).abs() <= COUNT_RAD, "joint 2 at {q} rad, the index above {start} rad is at {index} rad");
    assert!((reading - HOME_RAD).abs() <= COUNT_RAD, "the drive reads {reading} rad there, home is {HOME_RAD} rad");
    assert_eq!(sim.drive(1).state(), DriveState::OperationEnabled, "enabled again, in CST");
    assert_eq!(sim.drive(1).od().int(0x6061, 0), 10);

    // Method 3 with no home switch: the drive reports a homing error; the run still ends with
    // the drive disabled and back in CST.
    let (outcome, _, sim) = home_joint_2(3, None);
    assert!(matches!(outcome, Err(HomingFailure::DriveError { .. })), "{outcome:?}");
    assert_eq!(sim.drive(1).od().int(0x6061, 0), 10);
}
