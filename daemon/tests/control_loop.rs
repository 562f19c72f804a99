//! The control thread's own watch on the rest of the daemon: a main thread that stops taking
//! the telemetry (it hangs, or is starved) makes the arm stop under control, and so does a path
//! whose braking the planner thread cannot re-plan; in lockstep, a planner slower than the
//! drives' watchdogs does not lose them.
#![cfg(feature = "sim")]

mod common;

use common::{control_bench, test_queues, TestQueues};
use scarad::control_loop::ControlLoop;
use scarad::messages::{ArmState, Command, Fault, Request, StopCategory, Telemetry};
use scarad_control::{Cartesian, Elbow, Motion, Path as GeometricPath, PathMotion};
use scarad_drivers::bus::MemoryEndpoint;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[test]
fn a_main_thread_that_stops_taking_the_telemetry_is_a_category_1_fault() {
    let (_config, _bus, sim, control) = control_bench();
    let TestQueues { mut queues, mut commands, mut telemetry, .. } = test_queues(4, 1 << 20);
    let stop = Arc::new(AtomicBool::new(false));
    let stop_loop = Arc::clone(&stop);
    let thread = std::thread::spawn(move || drop(control.run(&mut queues, &stop_loop)));
    commands.push(Request { id: 1, command: Command::Enable }).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut last = None;
    while last.is_none_or(|t: Telemetry| t.state != ArmState::Holding) {
        assert!(Instant::now() < deadline, "never holding: {last:?}");
        last = telemetry.pop().ok().or(last);
    }
    // The main thread goes silent: nothing takes the telemetry.
    std::thread::sleep(Duration::from_millis(1500));
    let records: Vec<Telemetry> = std::iter::from_fn(|| telemetry.pop().ok()).collect();
    let lost = records.iter().find(|t| t.fault.is_some()).expect("a fault");
    assert_eq!((lost.fault, lost.stop_category), (Some(Fault::TelemetryLost), Some(StopCategory::One)));
    assert_eq!(lost.state, ArmState::Fault);
    stop.store(true, Ordering::Relaxed);
    thread.join().unwrap();
    sim.stop();
}

/// Enables the drives, cycling until the arm holds, and starts paper-line (the simulated arm
/// is at its start).
fn start_paper_line(control: &mut ControlLoop<MemoryEndpoint>) {
    control.apply(Command::Enable).unwrap();
    while control.cycle_once(Instant::now(), Duration::ZERO).state != ArmState::Holding {}
    let line = GeometricPath::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8).unwrap();
    let path = PathMotion::plan(control.controller_config(), line, Elbow::Up, 2.0, 82.0).unwrap();
    control.apply(Command::Start(Motion::Path(path))).unwrap();
}

#[test]
fn a_path_its_braking_cannot_be_replanned_for_is_a_category_1_fault() {
    use scarad_control::{Braking, PlanError};
    let (_config, _bus, sim, mut control) = control_bench();
    let TestQueues { mut queues, brakings: mut answers, .. } = test_queues(1, 1);
    start_paper_line(&mut control);
    for _ in 0..100 {
        assert_eq!(control.cycle_once(Instant::now(), Duration::ZERO).state, ArmState::Moving);
    }
    // The first motion since the drives were enabled is the controller's motion 1.
    let unbrakeable =
        Braking { motion_serial: 1, correction: Default::default(), limit: Err(PlanError::SpeedCap(0.0)) };
    answers.push(unbrakeable).unwrap();
    control.exchange_replans(&mut queues);
    let t = control.cycle_once(Instant::now(), Duration::ZERO);
    assert_eq!((t.state, t.fault, t.stop_category), (ArmState::Fault, Some(Fault::Planner), Some(StopCategory::One)));
    drop(control);
    sim.stop();
}

/// In lockstep the cycle waits for a braking re-plan due ([`scarad_control::REPLAN_LATENCY_S`]
/// of simulated time after its request). A planner that takes 600 ms of wall-clock time, past
/// the drives' 300 ms consumer time of the master's heartbeat and their 250 ms RPDO backstop,
/// does not lose them: the master heartbeats while it waits, and the path runs to its end.
#[test]
fn in_lockstep_a_planner_slower_than_the_drives_watchdogs_does_not_lose_them() {
    let (_config, _bus, sim, mut control) = control_bench();
    let TestQueues { mut queues, mut replans, brakings: mut answers, .. } = test_queues(1, 1);
    start_paper_line(&mut control);
    let config = *control.controller_config();
    let planner = std::thread::spawn(move || {
        let give_up = Instant::now() + Duration::from_secs(30);
        while Instant::now() < give_up {
            if let Ok(request) = replans.pop() {
                std::thread::sleep(Duration::from_millis(600));
                answers.push(request.plan(&config)).unwrap();
                return true;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        false
    });
    let mut longest_cycle = Duration::ZERO;
    let mut state = ArmState::Moving;
    for _ in 0..5000 {
        let started = Instant::now();
        let t = control.cycle_once(Instant::now(), Duration::ZERO);
        control.exchange_replans(&mut queues);
        longest_cycle = longest_cycle.max(started.elapsed());
        assert_eq!(t.fault, None, "{t:?}");
        state = t.state;
        if state != ArmState::Moving {
            break;
        }
    }
    assert!(planner.join().unwrap(), "the path asked for a braking re-plan");
    assert!(longest_cycle >= Duration::from_millis(550), "the cycle waited for the planner: {longest_cycle:?}");
    assert_eq!(state, ArmState::Holding, "the path ran to its end");
    drop(control);
    sim.stop();
}

#[test]
fn the_cycle_whose_disable_takes_the_torque_off_reports_no_torque() {
    // With brakes: the torque holds while they close, and goes off in a later cycle's feedback.
    let (_config, _bus, sim, mut control) = common::control_bench_with(|config| {
        config.drives.brake = [true, true];
        config.drives.brake_engage_ms = Some([30; 2]);
        config.drives.brake_release_ms = Some([60; 2]);
        config.bus.sim.get_or_insert_with(Default::default).drives.brake_torque_nm = [150.0, 30.0];
    });
    control.apply(Command::Enable).unwrap();
    let mut states = Vec::new();
    for _ in 0..200 {
        let t = control.cycle_once(Instant::now(), Duration::ZERO);
        states.push(t.state);
        if t.state == ArmState::Holding && states.len() > 50 {
            break;
        }
    }
    assert_eq!(states.last(), Some(&ArmState::Holding));
    // A disable while the arm moves: it stops under control, the brakes close with the torque
    // on, then the torque goes off.
    let q0 = scarad_control::JointVector::<2>::new(-0.1057, 1.7822);
    let limits = scarad_control::JointVector::repeat(2.0);
    let to = q0 + scarad_control::JointVector::<2>::new(0.3, -0.3);
    let joint_move = scarad_control::JointMove::new(q0, to, &limits, &(limits * 10.0)).unwrap();
    control.apply(Command::Start(Motion::Joint(joint_move))).unwrap();
    for _ in 0..100 {
        control.cycle_once(Instant::now(), Duration::ZERO);
    }
    control.apply(Command::Disable).unwrap();
    let first_disabled = (0..200)
        .map(|_| control.cycle_once(Instant::now(), Duration::ZERO))
        .find(|t| t.state == ArmState::Disabled)
        .expect("disabled");
    assert_eq!(first_disabled.torque_nm, [0.0, 0.0], "{first_disabled:?}");
    drop(control);
    sim.stop();
}

#[test]
fn the_drives_velocities_come_with_velocity_tpdo_and_agree_with_the_estimate() {
    let (_config, _bus, sim, mut control) =
        common::control_bench_with(|config| config.drives.velocity_tpdo = [true, true]);
    control.apply(Command::Enable).unwrap();
    for _ in 0..60 {
        control.cycle_once(Instant::now(), Duration::ZERO);
    }
    let q0 = scarad_control::JointVector::<2>::new(-0.1057, 1.7822);
    let limits = scarad_control::JointVector::repeat(2.0);
    let to = q0 + scarad_control::JointVector::<2>::new(0.5, -0.5);
    let joint_move = scarad_control::JointMove::new(q0, to, &limits, &(limits * 10.0)).unwrap();
    control.apply(Command::Start(Motion::Joint(joint_move))).unwrap();
    let moving: Vec<Telemetry> = (0..400)
        .map(|_| control.cycle_once(Instant::now(), Duration::ZERO))
        .filter(|t| t.qd_rad_s[1].abs() > 0.5)
        .collect();
    assert!(moving.len() > 100, "{} cycles moving", moving.len());
    for t in &moving {
        for j in 0..2 {
            let measured = t.drive_velocity_rad_s[j].expect("TPDO2 every cycle");
            // The drive's velocity is sampled at the SYNC, the estimate is of the same sample:
            // within the encoder's velocity quantum and the estimator's lag.
            assert!((measured - t.qd_rad_s[j]).abs() < 0.05 + 0.05 * t.qd_rad_s[j].abs(), "joint {j}: {t:?}");
        }
    }
    drop(control);
    sim.stop();
}
