//! The real binaries over a real SocketCAN vcan0: vcan-sim (lockstep, recording the true
//! plant), scarad on it, driven by scaractl. `#[ignore]`d in a plain `cargo test`: the
//! harness (`scripts/test`) runs them where vcan0 exists, inside User-Mode Linux here.

use scarad::protocol::{ArmState, ErrorCode, Fault, Response};
use scarad_control::Path as GeometricPath;
use scarad_control::{evaluate, Cartesian, JointVector, MetricSample, TwoLink};
use scarad_drivers::cia402::DriveState;
use scarad_integration::*;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(60);

fn enable(b: &Bench) {
    b.ctl_ok(&["enable"]);
    b.wait_state(ArmState::Holding, T);
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn bring_up_enable_disable() {
    let b = Bench::start("bring_up_enable_disable", |c| c);
    let t = b.telemetry();
    assert_eq!(t.drive_state, [Some(DriveState::SwitchOnDisabled); 2], "{t:?}");
    enable(&b);
    let t = b.telemetry();
    assert_eq!(t.drive_state, [Some(DriveState::OperationEnabled); 2], "{t:?}");
    b.ctl_ok(&["disable"]);
    b.wait_state(ArmState::Disabled, T);
    let drives = b.sim_request(json!({ "query": "drives" }));
    for d in drives["drives"].as_array().unwrap() {
        assert_eq!(d["torque_nm"], 0.0, "{drives}");
    }
}

/// The bring-ups of `bring_ups_in_real_time_one_after_another`.
const REAL_TIME_BRING_UPS: usize = 20;

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn bring_ups_in_real_time_one_after_another() {
    // vcan-sim on the wall clock and scarad clock-paced, each started afresh, REAL_TIME_BRING_UPS
    // times: the drives boot before scarad listens, so it finds them by an SDO read of 0x1000,
    // then configures them by SDO and enables them with cycles on the clock; then the operator
    // enables the arm. At 100 Hz with 8 ms for the TPDOs, the DOB at 150 rad/s and the PD's
    // poles at -30 rad/s (what that rate holds): User-Mode Linux (one CPU, slow syscalls) on a
    // loaded host cannot hold 1 kHz (at 200 Hz a cycle's work took 3.5 ms at the median, and
    // TPDOs went missing), and it stalls for tens of ms: a disabled arm faulted on 3 cycles
    // without TPDOs, so it may miss 10 (100 ms, the most the configuration takes).
    require_vcan();
    let mut times = Vec::new();
    for run in 0..REAL_TIME_BRING_UPS {
        let dir = test_dir(&format!("real_time_bring_up_{run}"));
        // The plant at 100 µs steps: on the wall clock vcan-sim integrates every cycle as it
        // passes, and at its 10 µs it alone took most of what the one CPU gives.
        let sim = start_sim_in(&dir, Some("[time]\nplant_substep_s = 1e-4\n"), false);
        let config = daemon_config(&dir, |c| {
            c.replacen("rate_hz = 1000.0", "rate_hz = 100.0", 1)
                .replacen("pacing = \"lockstep\"", "pacing = \"clock\"", 1)
                .replacen("tpdo_deadline_us = 800", "tpdo_deadline_us = 8000", 1)
                .replacen("missing_tpdo_fault_cycles = 3", "missing_tpdo_fault_cycles = 10", 1)
                .replacen("dob_bandwidth_rad_s = [1000.0, 1000.0]", "dob_bandwidth_rad_s = [150.0, 150.0]", 1)
                .replacen("kp_per_s2 = [14400.0, 14400.0]", "kp_per_s2 = [900.0, 900.0]", 1)
                .replacen("kd_per_s = [240.0, 240.0]", "kd_per_s = [60.0, 60.0]", 1)
        });
        let started = Instant::now();
        let daemon = spawn_daemon(&dir, &config);
        let mut b = Bench { dir, daemon, sim };
        wait_for_file(&b.socket(), T);
        b.wait_state(ArmState::Disabled, T);
        let up = started.elapsed();
        // The drives come up enabled and are disabled at the loop's first cycles.
        let disabled = Instant::now() + T;
        while b.telemetry().drive_state != [Some(DriveState::SwitchOnDisabled); 2] {
            assert!(Instant::now() < disabled, "run {run}: {:?}", b.telemetry());
            std::thread::sleep(Duration::from_millis(20));
        }
        // Once up, the arm is supervised: a stall of the one CPU (it happens, rarely, even on
        // an idle host) faults it on the missing TPDOs (over 10 cycles), on a drive's heartbeat
        // (over 300 ms), or a drive faults itself on the master's (EMCY 0x8130) or its RPDOs
        // (0x8250). That is the supervision working, not the bring-up failing: such a fault is
        // reset, counted and the arm enabled again; any other fails the test.
        if run == 0 {
            // One stall on purpose, so that the recovery below is exercised: the daemon stopped
            // for longer than the drives' 300 ms master-heartbeat timeout.
            b.daemon.signal(libc::SIGSTOP);
            std::thread::sleep(Duration::from_millis(800));
            b.daemon.signal(libc::SIGCONT);
            std::thread::sleep(Duration::from_millis(300));
        }
        let mut stalls = 0;
        loop {
            match b.telemetry().fault {
                None => {}
                Some(fault) if stalled(&fault) && stalls < 5 => {
                    stalls += 1;
                    eprintln!("bring-up {run}: {fault} after it, reset");
                    if b.ctl(&["reset"]).status.success() {
                        // Disabled, or faulted again by a drive still silent: the next round
                        // sees that.
                        wait_for_state_or_fault(&b, ArmState::Disabled);
                    } else {
                        // A drive still lost: its heartbeat comes back, then the reset takes.
                        std::thread::sleep(Duration::from_millis(500));
                    }
                    continue;
                }
                Some(fault) => panic!("run {run}: {fault}"),
            }
            // Refused only where a fault came first, which the next round sees.
            let _ = b.ctl(&["enable"]);
            if wait_holding_or_fault(&b).fault.is_none() {
                break;
            }
        }
        assert!(run != 0 || stalls > 0, "the stall on purpose faulted nothing");
        let enabled = started.elapsed();
        b.stop();
        eprintln!(
            "bring-up {run}: configured in {:.2} s, enabled at {:.2} s ({stalls} stall faults reset)",
            up.as_secs_f64(),
            enabled.as_secs_f64()
        );
        times.push((up.as_secs_f64(), enabled.as_secs_f64(), stalls));
    }
    let slowest = times.iter().map(|t| t.1).fold(0.0, f64::max);
    let stalls: usize = times.iter().map(|t| t.2).sum();
    eprintln!(
        "{REAL_TIME_BRING_UPS} real-time bring-ups, all enabled; slowest {slowest:.2} s; {stalls} stall faults reset: \
         {times:.2?}"
    );
}

/// The faults a stall of the machine causes on an arm that is up: missing TPDOs, a drive's
/// heartbeat missing, a drive's own reaction to the master's heartbeat or RPDOs missing.
fn stalled(fault: &Fault) -> bool {
    matches!(
        fault,
        Fault::MissingTpdo { .. } | Fault::DriveLost { .. } | Fault::DriveFault { code: 0x8130 | 0x8250, .. }
    )
}

/// Polls until the arm holds or is in fault; the telemetry then.
fn wait_holding_or_fault(b: &Bench) -> scarad::protocol::Telemetry {
    wait_for_state_or_fault(b, ArmState::Holding)
}

/// Waits until the arm is in `state` or in a fault (within `T`).
fn wait_for_state_or_fault(b: &Bench, state: ArmState) -> scarad::protocol::Telemetry {
    let deadline = Instant::now() + T;
    loop {
        let t = b.telemetry();
        if t.state == state || t.fault.is_some() {
            return t;
        }
        assert!(Instant::now() < deadline, "neither {state} nor in fault: {t:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The offline 1 kHz result for paper-line with `lookahead`, as `vcan-sim offline` computes it
/// with the bus's one-cycle actuation delay.
fn offline_max_dev_mm(dir: &std::path::Path) -> (f64, std::path::PathBuf) {
    let scenario = dir.join("paper-line.toml");
    std::fs::copy(workspace().join("examples/paper-line.toml"), &scenario).unwrap();
    let out = Command::new(bin("vcan-sim"))
        .args([
            "offline",
            "--controller",
            "lookahead",
            "--pd-rate",
            "1000",
            "--actuation-delay",
            "1",
            "--json",
            "--scenario",
        ])
        .arg(&scenario)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rows: Value = serde_json::from_slice(&out.stdout).unwrap();
    (rows[0]["max_dev_mm"].as_f64().unwrap(), scenario)
}

/// Enables the arm on `b` and drives paper-line with `lookahead` through scaractl, until it
/// has held for 300 ms: the offline 1 kHz figure, and the simulator's recording row it
/// started after.
fn drive_paper_line(b: &Bench) -> (f64, usize) {
    enable(b);
    follow_paper_line(b)
}

/// [`drive_paper_line`] on an arm already holding at the line's start.
fn follow_paper_line(b: &Bench) -> (f64, usize) {
    let (offline_mm, scenario) = offline_max_dev_mm(&b.dir);
    let rows_before = b.plant().len();
    b.ctl_ok(&["path", path(&scenario)]);
    b.wait_state(ArmState::Holding, T);
    std::thread::sleep(Duration::from_millis(300));
    (offline_mm, rows_before)
}

/// Paper-line as the simulator's recording `rows` shows the true tip, from the motion's start
/// after row `rows_before` on: its metrics, once checked against the offline figure
/// `offline_mm` (within 0.5 mm) and what `lookahead` keeps to at the bus rate. The offline
/// figure comes from the same controller code, so it cannot catch a broken controller by
/// itself: lookahead keeps within 1.5 mm of the line at the bus rate (0.26 mm offline), does not
/// pass the end by more than 0.2 mm and stops within 0.5 mm of it.
fn paper_line_on_the_plant(rows: &[Vec<f64>], rows_before: usize, offline_mm: f64) -> scarad_control::PathMetrics {
    let line = GeometricPath::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8).unwrap();
    let start = line.start();
    let moving = rows[rows_before..]
        .iter()
        .position(|r| (Cartesian::new(r[7], r[8]) - start).norm() > 1e-5)
        .expect("the tip moved")
        + rows_before;
    let samples: Vec<MetricSample> = rows[moving.saturating_sub(1)..]
        .iter()
        .map(|r| MetricSample { t_s: r[0], tip: Cartesian::new(r[7], r[8]), at_limit: [false; 2] })
        .collect();
    let m = evaluate(&line, &samples, 1e-3);
    assert!(m.max_dev_mm <= offline_mm + 0.5, "over vcan0 {} mm, offline {offline_mm} mm", m.max_dev_mm);
    let on_segment_mm = samples
        .iter()
        .filter(|s| (0.0..line.length_m()).contains(&line.nearest(&s.tip)))
        .map(|s| line.distance(&s.tip) * 1e3)
        .fold(0.0, f64::max);
    assert!(on_segment_mm <= 1.5, "left the line by {on_segment_mm:.3} mm before its end");
    assert!(m.overshoot_mm <= 0.2, "passed the end by {:.3} mm", m.overshoot_mm);
    let end = samples.last().unwrap().tip;
    assert!((end - line.end()).norm() < 0.5e-3, "ended {:.3} mm from the end point", (end - line.end()).norm() * 1e3);
    m
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn paper_line_with_lookahead_matches_the_offline_result_and_stops_on_the_end() {
    // Logged from before the drives boot, so that the log holds the whole bring-up too
    // (drivers/tests/data/paper-line.candump, the master's replay fixture, is cut from it).
    // Inside User-Mode Linux candump falls behind the bus: with its default receive buffer it
    // dropped frames (SYNCs the drives answered were missing from the log), with 8 MiB it
    // lags instead and catches up once the bus is quiet.
    require_vcan();
    let log = workspace().join("target/vcan-tests/paper-line.candump");
    std::fs::create_dir_all(log.parent().unwrap()).unwrap();
    let mut candump = Command::new("candump")
        .args(["-L", "-r", "8388608", IFACE])
        .stdout(std::fs::File::create(&log).unwrap())
        .stderr(Stdio::null())
        .spawn()
        .expect("candump (can-utils)");
    let mut b = Bench::start("paper_line", |c| c);
    let (offline_mm, rows_before) = drive_paper_line(&b);
    b.stop();
    // The bus is quiet now: once the log stops growing candump has caught up, and SIGTERM
    // (not SIGKILL) lets it write out what it still buffers.
    let mut logged = 0;
    let caught_up = Instant::now() + T;
    while Instant::now() < caught_up {
        std::thread::sleep(Duration::from_millis(500));
        let size = std::fs::metadata(&log).map_or(0, |m| m.len());
        if size == logged {
            break;
        }
        logged = size;
    }
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(candump.id() as i32, libc::SIGTERM) };
    let _ = candump.wait();

    let m = paper_line_on_the_plant(&b.plant(), rows_before, offline_mm);
    eprintln!(
        "paper-line over vcan0: max_dev {:.3} mm (offline {offline_mm:.3} mm), candump log {}",
        m.max_dev_mm,
        log.display()
    );

    // The candump log decodes with the project's DBC: every frame is one it defines.
    let dbc_text = std::fs::read_to_string(workspace().join("drivers/scarad.dbc")).unwrap();
    let dbc = can_dbc::Dbc::try_from(dbc_text.as_str()).expect("scarad.dbc parses");
    let ids: Vec<u32> = dbc.messages().iter().map(|m| m.id().raw()).collect();
    let text = std::fs::read_to_string(&log).unwrap();
    let frames: Vec<u32> = text
        .lines()
        .filter_map(|l| l.split_whitespace().nth(2))
        .map(|f| u32::from_str_radix(f.split('#').next().unwrap(), 16).unwrap())
        .collect();
    assert!(frames.len() > 1000, "{} frames logged", frames.len());
    for id in [0x080, 0x181, 0x182, 0x201, 0x202, 0x77F] {
        assert!(frames.contains(&id), "{id:#x} not on the bus");
    }
    for id in &frames {
        assert!(ids.contains(id), "frame {id:#x} is not in scarad.dbc");
    }
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn jogs_and_moves_end_where_asked() {
    let b = Bench::start("jogs_and_moves", |c| c);
    enable(&b);
    b.ctl_ok(&["move", "--xy", "0.45,0.3"]);
    let p = b.wait_state(ArmState::Holding, T).tip_m;
    assert!((p[0] - 0.45).hypot(p[1] - 0.3) < 1e-4, "{p:?}");
    b.ctl_ok(&["move", "--joint", "-20,100"]);
    let j = b.wait_state(ArmState::Holding, T).q_rad;
    assert!((j[0] - (-20f64).to_radians()).abs() < 1e-3 && (j[1] - 100f64.to_radians()).abs() < 1e-3, "{j:?}");
    b.ctl_ok(&["--rad", "jog", "--joint", "2", "--step", "0.02"]);
    let t = b.wait_state(ArmState::Holding, T);
    let j2 = t.q_rad;
    assert!((j2[1] - j[1] - 0.02).abs() < 1e-3, "{j:?} → {j2:?}");
    // An increment is taken from where the arm is commanded to be (its setpoint).
    let p: [f64; 2] = TwoLink { l1: 0.45, l2: 0.45 }.forward(&JointVector::<2>::from(t.setpoint_rad)).into();
    b.ctl_ok(&["jog", "--cartesian", "--step", "0.01,-0.01"]);
    let p2 = b.wait_state(ArmState::Holding, T).tip_m;
    assert!((p2[0] - p[0] - 0.01).hypot(p2[1] - p[1] + 0.01) < 1e-4, "{p:?} → {p2:?}");
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn a_silenced_drive_faults_the_daemon_with_zero_torque() {
    let b = Bench::start("silenced_drive", |c| c);
    enable(&b);
    assert_eq!(b.sim_request(json!({ "fault": "silence", "node": 2, "silenced": true }))["ok"], true);
    let t = b.wait_state(ArmState::Fault, T);
    assert_eq!(t.torque_nm, [0.0, 0.0], "{t:?}");
    let drives = b.sim_request(json!({ "query": "drives" }));
    assert_eq!(drives["drives"][0]["torque_nm"], 0.0, "the other drive gets zero torque: {drives}");
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn killing_the_daemon_mid_move_makes_the_drives_stop_by_themselves() {
    let mut b = Bench::start("kill_9", |c| c);
    enable(&b);
    b.ctl_ok(&["line", "0.5,0.0", "--speed", "0.1", "--accel", "1", "--no-wait"]);
    b.wait_state(ArmState::Moving, T);
    b.daemon.signal(9); // SIGKILL: no orderly shutdown
    let killed = Instant::now();
    assert_eq!(b.daemon.wait(Duration::from_secs(10)), Some(-1), "killed by a signal");
    // faults.drive_stop = "quick-stop": each drive left on its own brakes its joint with its
    // own velocity loop (0x6007 = 3) instead of following the last torque or coasting. (In
    // lockstep the simulated time stops with the master's SYNCs, so the quick stop itself
    // does not play out here; the drives' own tests run it: vcan-sim/tests/drives.rs.)
    let off = loop {
        let drives = b.sim_request(json!({ "query": "drives" }));
        let stopping = drives["drives"].as_array().unwrap().iter().all(|d| d["state"] == "QuickStopActive");
        if stopping {
            break killed.elapsed();
        }
        assert!(killed.elapsed() < Duration::from_secs(5), "drives not stopping: {drives}");
        std::thread::sleep(Duration::from_millis(5));
    };
    // The drives consume the master's heartbeat (150 ms here) and its RPDOs (100 ms); the
    // slack covers User-Mode Linux's scheduling.
    assert!(off < Duration::from_millis(150 + 250), "quick stop after {off:?}");
    eprintln!("kill -9: both drives in Quick Stop Active {off:?} after the kill");
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn a_drive_fault_is_latched_then_reset_and_a_new_move_works() {
    let b = Bench::start("drive_fault", |c| c);
    enable(&b);
    assert_eq!(b.sim_request(json!({ "fault": "drive_fault", "node": 1, "code": 0x2310 }))["ok"], true);
    let t = b.wait_state(ArmState::Fault, T);
    assert!(matches!(t.fault, Some(Fault::DriveFault { code: 0x2310, .. })), "{t:?}");
    let refused = b.ctl(&["move", "--xy", "0.45,0.3"]);
    assert_eq!(refused.status.code(), Some(1), "a move is refused while latched");
    b.ctl_ok(&["reset"]);
    b.wait_state(ArmState::Disabled, T);
    enable(&b);
    b.ctl_ok(&["move", "--xy", "0.45,0.3"]);
    let p = b.wait_state(ArmState::Holding, T).tip_m;
    assert!((p[0] - 0.45).hypot(p[1] - 0.3) < 1e-4, "{p:?}");
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn one_percent_of_tpdos_dropped_the_move_still_completes() {
    let b = Bench::start("dropped_tpdos", |c| c);
    enable(&b);
    for node in [1, 2] {
        assert_eq!(b.sim_request(json!({ "fault": "drop_tpdo", "node": node, "probability": 0.01 }))["ok"], true);
    }
    b.ctl_ok(&["line", "0.5,0.0", "--speed", "0.5", "--accel", "5"]);
    let t = b.wait_state(ArmState::Holding, T);
    let p = t.tip_m;
    assert!((p[0] - 0.5).hypot(p[1]) < 1e-4, "{p:?}: {t:?}");
    assert!(t.fault.is_none());
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn bad_input_gets_clear_errors_and_moves_nothing() {
    let b = Bench::start("bad_input", |c| c);
    enable(&b);
    let before = b.telemetry().q_rad;
    // A path outside the workspace: refused with the reason.
    let out = b.ctl(&["line", "5,5"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("outside the workspace"), "{out:?}");
    // A malformed request on the socket gets an error line; the daemon carries on.
    let stream = UnixStream::connect(b.socket()).unwrap();
    let mut writer = stream.try_clone().unwrap();
    writeln!(writer, "{{this is not json").unwrap();
    let mut line = String::new();
    BufReader::new(stream).read_line(&mut line).unwrap();
    let reply: Response = serde_json::from_str(&line).unwrap();
    assert_eq!(reply.error.map(|e| e.code), Some(ErrorCode::ParseError), "{line}");
    let t = b.telemetry();
    assert_eq!(t.state, ArmState::Holding);
    let after = t.q_rad;
    assert!((after[0] - before[0]).abs() < 1e-5 && (after[1] - before[1]).abs() < 1e-5);
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn a_wrong_config_refuses_to_start_and_nothing_goes_on_the_bus() {
    require_vcan();
    let dir = test_dir("wrong_config");
    let record = dir.join("plant.csv");
    let _sim = start_sim(&dir);
    let config = daemon_config(&dir, |c| c.replace("rate_hz = 1000.0", "rate_hz = 1000.0\nratehz = 5"));
    let mut daemon = Process::spawn(&dir, "scarad", &bin("scarad"), &["--config", path(&config)]);
    let code = daemon.wait(Duration::from_secs(20));
    assert!(matches!(code, Some(c) if c != 0), "exit {code:?}");
    let log = daemon.log();
    assert!(log.contains("ratehz") && log.contains("scarad.toml"), "{log}");
    std::thread::sleep(Duration::from_millis(200));
    let rows = std::fs::read_to_string(&record).unwrap_or_default().lines().count();
    assert!(rows <= 1, "no SYNC reached the simulator ({rows} lines)");
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn paper_line_on_a_geared_drive_of_another_make() {
    // Joint 2 on examples/eds/example-geared-cst-drive.eds, as vcan-sim builds it and scarad
    // checks it: another identity and PDO capacities, a 17-bit motor encoder behind 8:1 (2^20
    // counts per joint revolution, as the plant's encoder), and a motor rated 2.5 N m that the
    // drive keeps read-only: scarad reads it (no drives.rated_torque_nm) and expresses joint
    // 2's 15 N m in it, 750 ‰ for max torque 0x6072 (its factory default is 3000 ‰). Its
    // encoder is incremental: it reads 987 654 at power-on wherever the joint is, and the drive
    // homes it (method 4: the first index pulse at or above its home switch, 1° above where the
    // joint starts; the index 3° above, home there at its exact count).
    let sheets = workspace().join("examples/eds");
    let (own, geared) = (sheets.join("vcan-sim-drive.eds"), sheets.join("example-geared-cst-drive.eds"));
    let start = TwoLink { l1: 0.45, l2: 0.45 }.inverse(&Cartesian::new(0.4, 0.4), scarad_control::Elbow::Up).unwrap();
    let count_rad = std::f64::consts::TAU / 1_048_576.0;
    let index_counts = ((start[1] + 3f64.to_radians()) / count_rad).round() as i64;
    let home_deg = (index_counts as f64 * count_rad).to_degrees();
    let sim = format!(
        "[drives]\neds = [\"{}\", \"{}\"]\ngear_ratio = [1.0, 8.0]\nmotor_rated_torque_nm = [115.0, 2.5]\n\
         power_on_counts = [0, 987654]\nincremental = [false, true]\nhome_switch_rad = [10.0, {}]\nindex_phase_counts = [0, {}]\n",
        own.display(),
        geared.display(),
        start[1] + 1f64.to_radians(),
        index_counts.rem_euclid(131_072),
    );
    let both = format!("eds = [\"{0}\", \"{0}\"]", own.display());
    let homing = format!(
        "\n[[drives.homing]]\njoint = 2\nmethod = 4\nswitch_speed_deg_s = 20.0\nzero_speed_deg_s = 2.0\n\
         acceleration_deg_s2 = 200.0\nhome_deg = {home_deg}\ntimeout_s = 30.0\n"
    );
    let mut b = Bench::start_on("geared_drive", Some(&sim), |c| {
        let c = c
            .replace(&both, &format!("eds = [\"{}\", \"{}\"]", own.display(), geared.display()))
            .replacen(
                "counts_per_rev = [1048576, 1048576]",
                "counts_per_rev = [1048576, 131072]\ngear_ratio = [1.0, 8.0]",
                1,
            )
            .replacen("rated_torque_nm = [115.0, 15.0]\n", "", 1)
            .replacen("\n[cycle]", &format!("{homing}\n[cycle]"), 1);
        assert!(c.contains("gear_ratio") && !c.contains("rated_torque_nm") && c.contains("[[drives.homing]]"), "{c}");
        c
    });
    // The service channel reads the drives' identities over the bus: vendor-IDs 0 and 0x4D2.
    let vendor = |node: &str| b.ctl_ok(&["--json", "sdo", "read", node, "0x1018", "1"]);
    let vendors: Vec<Value> = ["1", "2"].iter().map(|n| serde_json::from_str(&vendor(n)).unwrap()).collect();
    assert_eq!((vendors[0]["value"].as_i64(), vendors[1]["value"].as_i64()), (Some(0), Some(0x4D2)), "{vendors:?}");

    let t = b.telemetry();
    assert_eq!((t.homed, t.position_counts[1]), ([None, Some(false)], Some(987_654)), "{t:?}");
    let refused = b.ctl(&["enable"]);
    assert!(!refused.status.success(), "enabled before homing");
    let homed = b.ctl_ok(&["home"]);
    let t = b.telemetry();
    assert_eq!((t.state, t.homed), (ArmState::Disabled, [None, Some(true)]), "{homed}");
    assert!(
        (t.q_rad[1] - home_deg.to_radians()).abs() <= count_rad,
        "joint 2 reads {}°, home {home_deg}°",
        t.q_rad[1].to_degrees()
    );

    enable(&b);
    b.ctl_ok(&["move", "--xy", "0.4,0.4"]);
    b.wait_state(ArmState::Holding, T);
    // The simulator's recording lags by its write buffer (under 100 rows): holding a while, the
    // move is in it before the path starts.
    std::thread::sleep(Duration::from_millis(300));
    let (offline_mm, rows_before) = follow_paper_line(&b);
    let drive = &b.sim_request(json!({ "query": "drives" }))["drives"][1];
    assert_eq!(
        (drive["rated_torque_mnm"].as_i64(), drive["max_torque_permille"].as_i64()),
        (Some(2500), Some(750)),
        "{drive}"
    );
    b.stop();
    let plant = b.plant();
    // The true joint came to rest at home: 100 recorded cycles in a row within one count of it
    // (between the homing and the move).
    let at_home =
        plant[..rows_before].windows(100).any(|w| w.iter().all(|r| (r[2] - home_deg.to_radians()).abs() <= count_rad));
    assert!(at_home, "the simulated joint 2 never rested within a count of home ({home_deg}°)");
    let m = paper_line_on_the_plant(&plant, rows_before, offline_mm);
    eprintln!(
        "paper-line on the geared drive over vcan0, homed first: max_dev {:.3} mm (offline {offline_mm:.3} mm)",
        m.max_dev_mm
    );
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn another_drives_data_sheet_is_refused_before_anything_is_enabled() {
    require_vcan();
    let dir = test_dir("wrong_datasheet");
    let record = dir.join("plant.csv");
    let _sim = start_sim(&dir);
    let sheet_path = workspace().join("examples/eds/vcan-sim-drive.eds");
    let sheet = std::fs::read_to_string(&sheet_path).unwrap();
    // Another product, which the drive on the bus is not; and one that cannot map the torque.
    let other = sheet.replacen("ProductNumber=0x53434152", "ProductNumber=0x00000402", 1);
    let torque = "DataType=0x0003\nAccessType=rww\nDefaultValue=0\nPDOMapping=1\n\n[6072]";
    let unmappable = sheet.replacen(torque, &torque.replace("PDOMapping=1", "PDOMapping=0"), 1);
    assert_ne!(unmappable, sheet);
    for (name, text, says) in [
        ("other.eds", other, "node 2: product code 0x1018:02 is 0x53434152, the configured drive's is 0x00000402"),
        ("unmappable.eds", unmappable, "node 2: object 0x6071:00 cannot be mapped into an RPDO"),
    ] {
        let file = dir.join(name);
        std::fs::write(&file, text).unwrap();
        let both = format!("eds = [\"{0}\", \"{0}\"]", sheet_path.display());
        let config = daemon_config(&dir, |c| {
            c.replace(&both, &format!("eds = [\"{}\", \"{}\"]", sheet_path.display(), file.display()))
        });
        let mut daemon = spawn_daemon(&dir, &config);
        let code = daemon.wait(Duration::from_secs(30));
        assert!(matches!(code, Some(c) if c != 0), "{name}: exit {code:?}");
        let log = daemon.log();
        assert!(log.contains(says), "{name}: {log}");
    }
    // Neither got as far as a SYNC: no drive was started, let alone enabled.
    std::thread::sleep(Duration::from_millis(200));
    let rows = std::fs::read_to_string(&record).unwrap_or_default().lines().count();
    assert!(rows <= 1, "no SYNC reached the simulator ({rows} lines)");
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn sigterm_stops_the_motion_and_disables_the_drives() {
    let mut b = Bench::start("sigterm", |c| c);
    enable(&b);
    b.ctl_ok(&["line", "0.5,0.0", "--speed", "0.1", "--accel", "1", "--no-wait"]);
    b.wait_state(ArmState::Moving, T);
    b.daemon.signal(15);
    assert_eq!(b.daemon.wait(Duration::from_secs(20)), Some(0), "scarad exits 0 on SIGTERM");
    let drives = b.sim_request(json!({ "query": "drives" }));
    for d in drives["drives"].as_array().unwrap() {
        assert_eq!(d["state"], "SwitchOnDisabled", "{drives}");
        assert_eq!(d["torque_nm"], 0.0, "{drives}");
    }
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn an_error_frame_reporting_bus_off_faults_the_daemon() {
    let b = Bench::start("bus_off", |c| c);
    enable(&b);
    assert_eq!(b.sim_request(json!({ "fault": "error_frame", "error": "bus_off" }))["ok"], true);
    let t = b.wait_state(ArmState::Fault, T);
    assert_eq!(t.fault, Some(Fault::BusOff), "{t:?}");
    assert_eq!(t.torque_nm, [0.0, 0.0]);
}
