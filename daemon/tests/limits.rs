//! The shipped limits on the embedded simulated arm (examples/scarad-sim.toml, lockstep): a
//! full-speed joint move is within what the torque delivers; jogs, joint or Cartesian, at 2 rad/s
//! or at the speed limit, stop at a soft limit without a fault; a joint found outside its limits
//! comes back only by the recovery jog.
#![cfg(feature = "sim")]

use scarad::inprocess::{sim_config, state, wait_for, InProcess};
use scarad::protocol::{ArmState, Enable, JogParams, JogSpaceName, MoveParams, RecordAction, RecordParams, Status};
use std::path::Path;

/// The arm in `want`, at rest in it (failing on a fault).
fn wait_state(daemon: &mut InProcess, want: ArmState) -> Status {
    wait_for(&mut daemon.client, want.name(), |s| state(s) == Some(want)).unwrap()
}

/// A daemon on the shipped simulated-arm configuration, its recordings in `dir`, enabled.
fn enabled(dir: &Path) -> InProcess {
    let mut config = sim_config().unwrap();
    config.socket.path = dir.join("scarad.sock");
    config.recording.directory = dir.into();
    let mut daemon = InProcess::start(&config).unwrap();
    daemon.client.request(&Enable {}).unwrap();
    wait_state(&mut daemon, ArmState::Holding);
    daemon
}

/// Every recorded cycle's time (s), joint angles (rad) and torques (N m).
fn recorded(file: &Path) -> Vec<(f64, [f64; 2], [f64; 2])> {
    let mut reader = csv::Reader::from_path(file).unwrap();
    let headers = reader.headers().unwrap().clone();
    let column = |name: &str| headers.iter().position(|h| h == name).unwrap_or_else(|| panic!("no {name}"));
    let [t, q1, q2, tau1, tau2] = ["t_s", "q1_rad", "q2_rad", "tau1_nm", "tau2_nm"].map(column);
    reader
        .records()
        .map(|r| {
            let r = r.unwrap();
            let n = |i: usize| r[i].parse::<f64>().unwrap();
            (n(t), [n(q1), n(q2)], [n(tau1), n(tau2)])
        })
        .collect()
}

fn record(daemon: &mut InProcess, action: RecordAction, name: Option<&str>) {
    daemon
        .client
        .request(&RecordParams { action, name: name.map(Into::into), duration_s: None, decimate: None })
        .unwrap();
}

/// The real arm's configuration (systemd/scarad.toml): its controller and its limits.
fn real_arm() -> scarad::config::Config {
    scarad::config::Config::parse(include_str!("../../systemd/scarad.toml"), Path::new("systemd/scarad.toml")).unwrap()
}

#[test]
fn a_full_speed_joint_move_stays_within_the_torque_limits() {
    // On the simulated arm's configuration, and with the real arm's controller and limits.
    for real in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        let mut daemon = started(dir.path(), |c| {
            if real {
                let real = real_arm();
                (c.controller, c.limits) = (real.controller, real.limits);
            }
        });
        daemon.client.request(&Enable {}).unwrap();
        wait_state(&mut daemon, ArmState::Holding);
        record(&mut daemon, RecordAction::Start, Some("move.csv"));
        // `scaractl move --joint-deg -100,100`: speed scale 1, the full joint limits.
        let target = [-100f64.to_radians(), 100f64.to_radians()];
        daemon.client.request(&MoveParams { joint_deg: Some([-100.0, 100.0]), ..MoveParams::default() }).unwrap();
        let held = wait_state(&mut daemon, ArmState::Holding);
        record(&mut daemon, RecordAction::Stop, None);
        let t = held.telemetry.expect("telemetry");
        assert!(held.fault_text.is_none() && (0..2).all(|j| (t.q_rad[j] - target[j]).abs() < 1e-4), "{held:?}");

        let rows = recorded(&dir.path().join("move.csv"));
        let limit = sim_config().unwrap().controller.torque_limit_nm;
        let peak = (0..2).map(|j| rows.iter().map(|r| r.2[j].abs()).fold(0.0, f64::max)).collect::<Vec<_>>();
        // The trapezoid's steps of acceleration (start, cruise, brake) kick the DOB into a
        // cycle or three at the limit; the profile itself must not ask for more than the torque.
        let saturated = (0..2).map(|j| rows.iter().filter(|r| r.2[j].abs() >= limit[j]).count()).collect::<Vec<_>>();
        // From the first cycle the arm moved (the recording starts earlier) to the last it was
        // more than 1e-4 rad from the target.
        let started = rows.iter().find(|r| (r.1[0] - rows[0].1[0]).abs() > 1e-6).expect("the arm moved").0;
        let arrived = rows.iter().filter(|r| (r.1[0] - target[0]).abs() > 1e-4).map(|r| r.0).fold(started, f64::max);
        let duration = arrived - started;
        let which = if real { "the real arm's limits" } else { "the simulated arm's" };
        eprintln!(
            "-100,100 with {which}: peak torque {peak:?} N m of {limit:?}, {saturated:?} cycles at the limit, \
             {duration:.3} s to within 1e-4 rad"
        );
        assert!(saturated.iter().all(|n| *n <= 5), "{saturated:?} cycles at the torque limit");
        daemon.stop().unwrap();
    }
}

/// A daemon on the shipped configuration with its recordings in `dir`, changed by `edit`.
fn started(dir: &Path, edit: impl FnOnce(&mut scarad::config::Config)) -> InProcess {
    let mut config = sim_config().unwrap();
    config.socket.path = dir.join("scarad.sock");
    config.recording.directory = dir.into();
    edit(&mut config);
    InProcess::start(&config).unwrap()
}

fn jog(space: JogSpaceName, velocity: [f64; 2], recover: bool) -> JogParams {
    // Lockstep runs faster than the wall clock: the lease outlasts the run to the limit.
    JogParams {
        space,
        velocity: Some(velocity),
        lease_ms: Some(5000),
        increment: None,
        recover: recover.then_some(true),
    }
}

/// How far joint `j` went past `limit` (rad, the sign of `limit`'s side) in a recording, and
/// its peak torque.
fn past_limit(file: &Path, j: usize, limit: f64, upper: bool) -> (f64, f64) {
    let rows = recorded(file);
    let side = if upper { 1.0 } else { -1.0 };
    let past = rows.iter().map(|r| (r.1[j] - limit) * side).fold(f64::NEG_INFINITY, f64::max);
    (past, rows.iter().map(|r| r.2[j].abs()).fold(0.0, f64::max))
}

#[test]
fn a_joint_jog_at_2_rad_s_and_at_the_speed_limit_stops_at_the_soft_limit_without_a_fault() {
    let config = sim_config().unwrap();
    let (max, limit) = (config.limits.joint_max_deg[0].to_radians(), config.limits.joint_speed_rad_s[0]);
    for speed in [2.0, limit] {
        let dir = tempfile::tempdir().unwrap();
        let mut daemon = enabled(dir.path());
        record(&mut daemon, RecordAction::Start, Some("jog.csv"));
        daemon.client.request(&jog(JogSpaceName::Joint, [speed, 0.0], false)).unwrap();
        let at_limit = wait_for(&mut daemon.client, "the soft limit", |s| {
            s.telemetry.is_some_and(|t| (t.setpoint_rad[0] - max).abs() < 1e-9 && t.qd_rad_s[0].abs() < 1e-3)
        })
        .unwrap();
        record(&mut daemon, RecordAction::Stop, None);
        assert_eq!(state(&at_limit), Some(ArmState::Jogging), "{at_limit:?}");
        let (past, peak) = past_limit(&dir.path().join("jog.csv"), 0, max, true);
        eprintln!("jog at {speed} rad/s: {:.2e}° past the limit at most, peak torque {peak:.1} N m", past.to_degrees());
        assert!(past < 0.1f64.to_radians(), "{}° past the limit", past.to_degrees());
        daemon.stop().unwrap();
    }
}

#[test]
fn a_cartesian_jog_stops_where_the_elbow_reaches_its_soft_limit_without_a_fault() {
    let dir = tempfile::tempdir().unwrap();
    let mut daemon = enabled(dir.path());
    let max = sim_config().unwrap().limits.joint_max_deg[1].to_radians();
    record(&mut daemon, RecordAction::Start, Some("jog.csv"));
    // From (0.4, 0.4) m towards the base: the elbow folds up to its limit.
    let v = 0.5 / 2f64.sqrt();
    daemon.client.request(&jog(JogSpaceName::Cartesian, [-v, -v], false)).unwrap();
    let at_limit = wait_for(&mut daemon.client, "the elbow's soft limit", |s| {
        s.telemetry.is_some_and(|t| t.setpoint_rad[1] > max - 1e-6 && t.qd_rad_s.iter().all(|v| v.abs() < 1e-3))
    })
    .unwrap();
    record(&mut daemon, RecordAction::Stop, None);
    assert_eq!(state(&at_limit), Some(ArmState::Jogging), "{at_limit:?}");
    let (past, _) = past_limit(&dir.path().join("jog.csv"), 1, max, true);
    eprintln!("Cartesian jog: {:.2e}° past the elbow's limit at most", past.to_degrees());
    assert!(past < 0.1f64.to_radians(), "{}° past the limit", past.to_degrees());
    daemon.stop().unwrap();
}

#[test]
fn an_arm_5_degrees_outside_its_limit_recovers_with_the_recovery_jog_only() {
    let dir = tempfile::tempdir().unwrap();
    let config = sim_config().unwrap();
    let max = config.limits.joint_max_deg[0];
    // The simulated arm powers on with joint 1 5° past its upper limit.
    let outside = [(max + 5.0).to_radians(), 100f64.to_radians()];
    let tip = config.kinematics().forward(&outside.into());
    let mut daemon =
        started(dir.path(), |c| c.bus.sim.get_or_insert_with(Default::default).start.position_m = [tip.x, tip.y]);
    daemon.client.request(&Enable {}).unwrap();
    let held = wait_state(&mut daemon, ArmState::Holding);
    assert!((held.telemetry.unwrap().q_rad[0] - outside[0]).abs() < 1e-4, "found outside, no fault");
    let refusal = |r: Result<_, scarad::client::ClientError>| match r {
        Err(scarad::client::ClientError::Refused(e)) => e.message,
        other => panic!("refused, not {other:?}"),
    };
    let e = refusal(daemon.client.request(&MoveParams { joint_deg: Some([0.0, 100.0]), ..MoveParams::default() }));
    assert!(e.contains("outside its soft limits") && e.contains("--recover"), "{e}");
    let e = refusal(daemon.client.request(&jog(JogSpaceName::Joint, [-0.5, 0.0], false)));
    assert!(e.contains("recover"), "{e}");
    let e = refusal(daemon.client.request(&jog(JogSpaceName::Joint, [0.5, 0.0], true)));
    assert!(e.contains("out"), "outwards: {e}");
    // Inwards, with the recovery jog: back inside, then anything goes.
    daemon.client.request(&jog(JogSpaceName::Joint, [-0.5, 0.0], true)).unwrap();
    wait_for(&mut daemon.client, "joint 1 back inside", |s| {
        s.telemetry.is_some_and(|t| t.setpoint_rad[0] < max.to_radians() - 0.05)
    })
    .unwrap();
    daemon.client.request(&scarad::protocol::Stop {}).unwrap();
    wait_state(&mut daemon, ArmState::Holding);
    daemon.client.request(&MoveParams { joint_deg: Some([0.0, 100.0]), ..MoveParams::default() }).unwrap();
    let done = wait_state(&mut daemon, ArmState::Holding);
    assert!(done.fault_text.is_none() && done.telemetry.unwrap().q_rad[0].abs() < 1e-3, "{done:?}");
    daemon.stop().unwrap();
}
