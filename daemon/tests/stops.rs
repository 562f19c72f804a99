//! Stops off the nominal path, on the embedded simulated arm: a signal, a following error and a
//! motion that does not settle each stop the arm under control (stop category 1), within the
//! distance its torque limits allow, measured on the recording of every cycle.
#![cfg(feature = "sim")]

mod common;

use common::*;
use scarad::client::Client;
use scarad::protocol::{ArmState, Fault, MoveParams, RecordParams, StopCategory};
use scarad_control::{ArmModel, JointVector, MotionKind};
use scarad_drivers::cia402::DriveState;
use serde_json::json;
use std::path::Path;

/// Joint 1's motion in a recording: per cycle its position and velocity, and the state.
struct Joint1 {
    q: Vec<f64>,
    qd: Vec<f64>,
    q2: Vec<f64>,
    state: Vec<String>,
}

impl Joint1 {
    fn read(file: &Path) -> Joint1 {
        let mut reader = csv::Reader::from_path(file).unwrap();
        let header = reader.headers().unwrap().clone();
        let column = |name: &str| header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no {name}"));
        let (q, qd, q2, state) = (column("q1_rad"), column("qd1_rad_s"), column("q2_rad"), column("state"));
        let mut j = Joint1 { q: vec![], qd: vec![], q2: vec![], state: vec![] };
        for row in reader.records() {
            let row = row.unwrap();
            j.q.push(row[q].parse().unwrap());
            j.qd.push(row[qd].parse().unwrap());
            j.q2.push(row[q2].parse().unwrap());
            j.state.push(row[state].to_string());
        }
        j
    }

    /// From the first row in state `state`: how far joint 1 went on in the direction it was
    /// moving (rad), against the distance in which its torque limit alone (no friction) stops
    /// it from the speed it had, with `payload_kg` at the tip; and that speed.
    fn braking(&self, state: &str, payload_kg: f64) -> (f64, f64, f64) {
        let k = self.state.iter().position(|s| s == state).unwrap_or_else(|| panic!("never {state}"));
        let (q0, v0) = (self.q[k], self.qd[k]);
        let travelled = self.q[k..].iter().map(|q| (q - q0) * v0.signum()).fold(0.0, f64::max);
        let model = ArmModel { payload_kg, ..ArmModel::cicese() };
        let inertia = model.mass_matrix(&JointVector::<2>::new(q0, self.q2[k]))[(0, 0)];
        let allowed = v0 * v0 * inertia / (2.0 * TORQUE_LIMIT_NM[0]);
        println!(
            "from {v0:.3} rad/s in {state}: {travelled:.5} rad, {:.3} × the {allowed:.5} rad",
            travelled / allowed
        );
        (travelled, allowed, v0)
    }
}

/// The simulated arm's torque limits (examples/scarad-sim.toml).
const TORQUE_LIMIT_NM: [f64; 2] = [115.0, 15.0];

/// Starts a joint-1 move at 2 rad/s, recorded, and waits until it cruises.
fn cruise_joint_1(daemon: &Daemon, c: &mut Client, name: &str) {
    enable(c);
    c.request(&RecordParams::start(Some(name.into()))).unwrap();
    let q2 = telemetry(c).q_rad[1].to_degrees();
    // At a quarter of joint 1's 8 rad/s limit.
    c.request(&MoveParams { joint_deg: Some([150.0, q2]), speed_scale: Some(0.25), ..MoveParams::default() }).unwrap();
    wait_for(c, "2 rad/s", |s| s.telemetry.is_some_and(|t| t.qd_rad_s[0] > 1.95));
    let _ = daemon;
}

#[test]
fn sigterm_while_moving_stops_joint_1_within_the_braking_distance_of_its_torque_limit() {
    let daemon = Daemon::start();
    let mut c = daemon.client();
    cruise_joint_1(&daemon, &mut c, "sigterm.csv");
    let (last, dir) = daemon.shut_down_keeping_files();
    assert_eq!(last.drive_state, [Some(DriveState::SwitchOnDisabled); 2], "{last:?}");
    let (travelled, allowed, v0) = Joint1::read(&dir.path().join("sigterm.csv")).braking("stopping", 0.0);
    assert!(v0 > 1.9, "braked from {v0} rad/s");
    assert!(travelled <= 1.2 * allowed, "{travelled:.4} rad past the stop, {allowed:.4} rad allowed");
}

#[test]
fn a_following_error_while_moving_stops_joint_1_within_the_braking_distance_of_its_torque_limit() {
    let daemon = Daemon::start_with(|c| c.limits.following_error_rad = [0.02, 0.5]);
    let mut c = daemon.client();
    cruise_joint_1(&daemon, &mut c, "following.csv");
    // The payload multiplies joint 1's inertia; the move's deceleration cannot be followed.
    daemon.inject(json!({ "fault": "payload", "kg": 50.0 }));
    let t = wait_state(&mut c, ArmState::Fault);
    assert!(matches!(t.fault, Some(Fault::FollowingError { .. })), "{t:?}");
    wait_for(&mut c, "holding after the stop", |s| s.telemetry.is_some_and(|t| t.motion == MotionKind::Hold));
    c.request(&RecordParams::stop()).unwrap();
    let (travelled, allowed, v0) = Joint1::read(&daemon._dir.path().join("following.csv")).braking("fault", 50.0);
    assert!(v0.abs() > 0.5, "braked from {v0} rad/s");
    assert!(travelled <= 1.2 * allowed, "{travelled:.4} rad past the stop, {allowed:.4} rad allowed");
}

#[test]
fn a_50_kg_payload_mid_path_ends_in_a_controlled_stop_and_a_fault_within_the_settle_time() {
    let daemon = Daemon::start();
    let mut c = daemon.client();
    enable(&mut c);
    c.request(&RecordParams::start(Some("heavy.csv".into()))).unwrap();
    // paper-line's route, slower (in lockstep the simulated time runs ahead of the test's),
    // planned to take length/speed + speed/accel.
    let (length, speed, accel) = (0.8, 0.5, 5.0);
    c.request(&line_path([0.4, 0.4], [18.0, -80.0], length, speed, accel)).unwrap();
    daemon.inject(json!({ "fault": "payload", "kg": 50.0 }));
    let t = wait_state(&mut c, ArmState::Fault);
    assert!(matches!(t.fault, Some(Fault::NotSettled | Fault::FollowingError { .. })), "{t:?}");
    assert_eq!(t.stop_category, Some(StopCategory::One), "a controlled stop: {t:?}");
    // The shipped configuration's faults.after_stop = "disable": the torque went off at rest.
    reset_after_the_stop(&mut c);
    let t = wait_state(&mut c, ArmState::Disabled);
    assert_eq!(t.stop_category, None);
    c.request(&RecordParams::stop()).unwrap();
    let mut reader = csv::Reader::from_path(daemon._dir.path().join("heavy.csv")).unwrap();
    let rows: Vec<(String, f64)> =
        reader.records().map(|r| r.unwrap()).map(|r| (r[2].to_string(), r[1].parse().unwrap())).collect();
    let started = rows.iter().find(|(state, _)| state == "moving").expect("moved").1;
    let faulted = rows.iter().find(|(state, _)| state == "fault").expect("faulted").1;
    let planned = length / speed + speed / accel;
    let settle_s = 1.0;
    println!("faulted {:.3} s after the start; planned {planned:.3} s + {settle_s} s", faulted - started);
    assert!(faulted - started <= planned + settle_s + 0.01, "{} s", faulted - started);
}

#[test]
fn shutdown_with_both_drives_silent_ends_within_2_s() {
    let daemon = Daemon::start();
    let mut c = daemon.client();
    enable(&mut c);
    for node in [1, 2] {
        daemon.inject(json!({ "fault": "silence", "node": node, "silenced": true }));
    }
    let asked = std::time::Instant::now();
    let last = daemon.shut_down();
    let took = asked.elapsed();
    println!("shut down in {took:?} with both drives silent");
    assert!(took < std::time::Duration::from_secs(2), "{took:?}");
    assert_eq!(last.torque_nm, [0.0, 0.0]);
}

/// The simulated brakes' holding torques, and the delays the daemon is told (longer than the
/// simulated brakes' 25 ms to grip and 50 ms to open).
const BRAKE_TORQUE_NM: [f64; 2] = [150.0, 30.0];
const ENGAGE_MS: u32 = 30;

fn with_brakes(config: &mut scarad::config::Config) {
    config.drives.brake = [true, true];
    config.drives.brake_engage_ms = Some([ENGAGE_MS; 2]);
    config.drives.brake_release_ms = Some([60; 2]);
    config.bus.sim.get_or_insert_with(Default::default).drives.brake_torque_nm = BRAKE_TORQUE_NM;
}

fn brakes_hold(daemon: &Daemon) -> Vec<bool> {
    daemon.query_drives().iter().map(|d| d["brake_holds"].as_bool().expect("a brake")).collect()
}

#[test]
fn the_brakes_open_before_a_motion_and_close_before_the_torque_goes_off() {
    let daemon = Daemon::start_with(with_brakes);
    let mut c = daemon.client();
    assert_eq!(telemetry(&mut c).brake_engaged, [Some(true); 2], "closed at power-on");
    assert_eq!(brakes_hold(&daemon), [true, true]);
    cruise_joint_1(&daemon, &mut c, "brakes.csv");
    assert_eq!(telemetry(&mut c).brake_engaged, [Some(false); 2]);
    // A disable while moving: a controlled stop, the brakes close with the torque on, then off.
    c.request(&scarad::protocol::Disable {}).unwrap();
    let t = wait_state(&mut c, ArmState::Disabled);
    assert_eq!((t.brake_engaged, t.torque_nm), ([Some(true); 2], [0.0; 2]));
    // The master has commanded the drives off; their statuswords follow within a few cycles.
    let within = t.t_s + 0.01;
    let off = |t: &scarad::protocol::Telemetry| t.drive_state == [Some(DriveState::SwitchOnDisabled); 2];
    let t = wait_for(&mut c, "the drives off", |s| s.telemetry.as_ref().is_some_and(|t| off(t) || t.t_s > within));
    assert!(t.telemetry.as_ref().is_some_and(off), "{:?}", t.telemetry);
    assert_eq!(brakes_hold(&daemon), [true, true], "{:?}", daemon.query_drives());
    c.request(&RecordParams::stop()).unwrap();
    let j = Joint1::read(&daemon._dir.path().join("brakes.csv"));
    let first = |state: &str| j.state.iter().position(|s| s == state).unwrap_or_else(|| panic!("never {state}"));
    let (stopping, disabling, disabled) = (first("stopping"), first("disabling"), first("disabled"));
    assert!(stopping < disabling && disabling < disabled, "{stopping} {disabling} {disabled}");
    // 1 kHz cycles: the torque stayed on for the brakes' engage time, and nothing moved meanwhile.
    assert!(disabled - disabling >= ENGAGE_MS as usize, "{} cycles", disabled - disabling);
    let moved = j.q[disabling..].iter().map(|q| (q - j.q[disabling]).abs()).fold(0.0, f64::max);
    assert!(moved < 1e-4, "joint 1 moved {moved} rad while the brakes closed and after");
}
