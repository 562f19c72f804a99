//! The project's CiA 402 master (drivers) against the emulated drives, over the in-memory
//! bus: bring-up, cycles with torque, and the drives' own reaction when the master dies.

use scarad_drivers::bus::MemoryBus;
use scarad_drivers::canopen::NodeId;
use scarad_drivers::cia402::{
    Direction, DriveConfig, DriveState, DriveTarget, MasterHeartbeat, PositionScale, RpdoTransmission, TorqueScale,
};
use scarad_drivers::{Master, MasterConfig};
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
        let mut endpoint = bus.endpoint();
        let stop = Arc::new(AtomicBool::new(false));
        let stop_thread = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let mut boot = Vec::new();
            let mut sim = Sim::new(&SimConfig::default(), TimeMode::Lockstep, Instant::now(), &mut boot);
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
    let config =
        MasterConfig::new(NodeId::new(127).unwrap(), [drive_config(1, 115_000, rpdo), drive_config(2, 15_000, rpdo)]);
    Master::new(bus.endpoint(), config).unwrap()
}

#[test]
fn the_master_brings_the_simulated_drives_up_and_drives_the_arm() {
    for rpdo in [RpdoTransmission::Synchronous, RpdoTransmission::Asynchronous] {
        let bus = MemoryBus::new();
        let mut master = master(&bus, rpdo);
        let drives = Drives::start(&bus);
        master.bring_up().expect("bring-up against the simulated drives");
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

#[test]
fn the_drives_take_the_torque_off_when_the_master_stops() {
    let bus = MemoryBus::new();
    let mut master = master(&bus, RpdoTransmission::Synchronous);
    let drives = Drives::start(&bus);
    master.bring_up().unwrap();
    master.set_all_targets(DriveTarget::Enabled);
    for _ in 0..20 {
        master.begin_cycle(Instant::now() + Duration::from_millis(50)).unwrap();
        master.finish_cycle(&[5.0, 1.0]).unwrap();
    }
    drop(master); // no more heartbeat, SYNC or RPDO
    std::thread::sleep(Duration::from_millis(400));
    let (sim, _) = drives.stop();
    for axis in 0..2 {
        assert_eq!(sim.drive(axis).state(), DriveState::Fault, "axis {axis}");
        assert_eq!(sim.drive(axis).torque_nm(), 0.0);
    }
}
