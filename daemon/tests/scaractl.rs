//! The `scaractl` binary against the real `scarad` binary on its embedded simulated arm
//! (examples/scarad-sim.toml: lockstep, with the socket and recordings in a temporary
//! directory).
#![cfg(feature = "sim")]

use scarad::protocol::{ArmState, ErrorCode, ErrorObject, Status, Telemetry};
use scarad_control::{Mode, MotionKind};
use scarad_drivers::cia402::DriveState;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

const SCARAD: &str = env!("CARGO_BIN_EXE_scarad");
const SCARACTL: &str = env!("CARGO_BIN_EXE_scaractl");
const EXAMPLES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples");

/// One daemon at a time: each runs the simulated arm in lockstep on two busy threads, and the
/// drives' watchdogs run on the wall clock, so daemons in parallel tests would starve each other.
static ONE_DAEMON: Mutex<()> = Mutex::new(());

/// What a finished scaractl did.
#[derive(Debug)]
struct Ran {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

impl Ran {
    /// Asserts success; returns standard output.
    fn ok(&self) -> &str {
        assert_eq!(self.code, Some(0), "scaractl failed: {self:?}");
        &self.stdout
    }
}

/// Runs scaractl (no SCARAD_SOCKET from the environment), killing it after 20 s.
fn scaractl(args: &[&str]) -> Ran {
    let mut child = Command::new(SCARACTL)
        .args(args)
        .env_remove("SCARAD_SOCKET")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("scaractl starts");
    let deadline = Instant::now() + Duration::from_secs(20);
    while child.try_wait().expect("waiting for scaractl").is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("scaractl {args:?} did not finish within 20 s");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let output = child.wait_with_output().expect("scaractl's output");
    Ran {
        code: output.status.code(),
        stdout: String::from_utf8_lossy(&output.stdout).into(),
        stderr: String::from_utf8_lossy(&output.stderr).into(),
    }
}

/// A `scarad` process, killed (and waited for) when dropped, even when the test fails.
struct Daemon {
    child: Child,
    dir: tempfile::TempDir,
    _turn: MutexGuard<'static, ()>,
}

impl Daemon {
    fn start() -> Daemon {
        Daemon::start_editing(|_| {})
    }

    /// A daemon whose example configuration `edit` has changed first.
    fn start_editing(edit: impl FnOnce(&mut toml::Table)) -> Daemon {
        // A test that failed while holding the lock poisoned it; the lock is still good.
        let turn = ONE_DAEMON.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let dir = tempfile::tempdir().expect("a temporary directory");
        let text = std::fs::read_to_string(format!("{EXAMPLES}/scarad-sim.toml")).expect("the example config");
        let mut config: toml::Table = text.parse().expect("the example config is TOML");
        let set = |config: &mut toml::Table, section: &str, key: &str, value: &Path| {
            let table = config[section].as_table_mut().expect("a section");
            table.insert(key.into(), toml::Value::from(value.to_str().expect("a UTF-8 path")));
        };
        set(&mut config, "socket", "path", &dir.path().join("scarad.sock"));
        config["cycle"].as_table_mut().expect("[cycle]").insert("pacing".into(), "lockstep".into());
        set(&mut config, "recording", "directory", dir.path());
        edit(&mut config);
        let file = dir.path().join("scarad.toml");
        std::fs::write(&file, toml::to_string(&config).expect("TOML")).expect("writing the config");
        let log = std::fs::File::create(dir.path().join("scarad.log")).expect("the log file");
        let mut command = Command::new(SCARAD);
        command.arg("--config").arg(&file);
        if scarad::user::is_root() {
            command.arg("--allow-root");
        }
        let child = command.stdin(Stdio::null()).stdout(Stdio::null()).stderr(log).spawn().expect("scarad starts");
        let mut daemon = Daemon { child, dir, _turn: turn };
        daemon.wait_for_socket();
        daemon
    }

    fn wait_for_socket(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(10);
        while !self.socket().exists() {
            if let Some(status) = self.child.try_wait().expect("waiting for scarad") {
                panic!("scarad exited ({status}):\n{}", self.log());
            }
            assert!(Instant::now() < deadline, "scarad did not open its socket:\n{}", self.log());
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn socket(&self) -> PathBuf {
        self.dir.path().join("scarad.sock")
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("scarad.log")).unwrap_or_default()
    }

    /// Runs scaractl on this daemon's socket.
    fn ctl(&self, args: &[&str]) -> Ran {
        let socket = self.socket();
        let mut all = vec!["--socket", socket.to_str().expect("a UTF-8 path")];
        all.extend_from_slice(args);
        scaractl(&all)
    }

    /// Starts `scaractl --socket SOCKET ARGS…` in the background, its output piped.
    fn spawn_ctl(&self, args: &[&str]) -> Child {
        Command::new(SCARACTL)
            .args(["--socket", self.socket().to_str().expect("a UTF-8 path")])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("scaractl starts")
    }

    /// Runs scaractl and asserts success; the daemon's log helps when it fails.
    fn ok(&self, args: &[&str]) -> String {
        let ran = self.ctl(args);
        assert_eq!(ran.code, Some(0), "scaractl {args:?} failed: {ran:?}\nscarad's log:\n{}", self.log());
        ran.stdout
    }

    /// The status document, through `scaractl --json status`.
    fn status(&self) -> Status {
        serde_json::from_str(&self.ok(&["--json", "status"])).expect("status --json prints the status document")
    }

    /// The latest telemetry, through `scaractl --json status`.
    fn telemetry(&self) -> Telemetry {
        self.status().telemetry.expect("telemetry")
    }

    fn state(&self) -> ArmState {
        self.telemetry().state
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[test]
fn status_enable_move_and_a_refused_move() {
    let daemon = Daemon::start();
    assert_eq!(daemon.state(), ArmState::Disabled);
    assert!(daemon.ok(&["enable"]).contains("enabled: the arm is holding"));
    let text = daemon.ok(&["status"]);
    assert!(text.contains("state      holding") && text.contains("latency") && text.contains("p99.9"), "{text}");

    let out = daemon.ok(&["move", "--xy", "0.45,0.3"]);
    assert!(out.starts_with("move: done, holding at x 0.45"), "{out}");
    let before = daemon.telemetry();
    assert_eq!(before.state, ArmState::Holding);
    assert!(distance(before.tip_m, [0.45, 0.3]) < 1e-4, "{:?}", before.tip_m);

    let refused = daemon.ctl(&["move", "--xy", "5,5"]);
    assert_eq!(refused.code, Some(1), "{refused:?}");
    assert!(refused.stderr.starts_with("scaractl: move: ") && refused.stderr.contains("outside the workspace"));
    let error: ErrorObject =
        serde_json::from_str(&daemon.ctl(&["--json", "move", "--xy", "5,5"]).stdout).expect("an error object");
    assert_eq!(error.code, ErrorCode::Rejected, "{error:?}");
    let after = daemon.telemetry();
    assert_eq!(after.state, ArmState::Holding);
    assert_eq!(after.setpoint_rad, before.setpoint_rad, "the setpoint moved");
    assert!(distance(after.tip_m, [0.45, 0.3]) < 1e-4, "the arm moved: {:?}", after.tip_m);

    assert!(daemon.ok(&["mode", "pd"]).contains("pd"));
    assert_eq!(daemon.telemetry().mode, Mode::Pd);
    assert!(daemon.ok(&["estop"]).contains("latched"));
    assert_eq!(daemon.state(), ArmState::EStop);
    let refused = daemon.ctl(&["enable"]);
    assert_eq!(refused.code, Some(1), "{refused:?}");
    assert!(refused.stderr.contains("reset"), "{refused:?}");
    daemon.ok(&["reset"]);
    assert_eq!(daemon.state(), ArmState::Disabled);
}

#[test]
fn sdo_reads_in_any_state_and_refuses_writes_that_could_move_the_arm_while_enabled() {
    let daemon = Daemon::start_editing(|config| {
        let sheet = toml::Value::from(format!("{EXAMPLES}/eds/vcan-sim-drive.eds"));
        let drives = config["drives"].as_table_mut().expect("[drives]");
        drives.insert("eds".into(), toml::Value::Array(vec![sheet.clone(), sheet]));
    });
    // The vendor-ID and product code of the simulated drive's data sheet.
    assert_eq!(daemon.ok(&["sdo", "read", "1", "0x1018", "1"]).trim(), "node 1 0x1018:01 Unsigned(32) = 0 (0x0)");
    let out = daemon.ok(&["sdo", "read", "2", "0x1018", "2"]);
    assert_eq!(out.trim(), "node 2 0x1018:02 Unsigned(32) = 1396916562 (0x53434152)");
    let name = daemon.ok(&["sdo", "read", "1", "0x1008"]);
    assert_eq!(name.trim(), r#"node 1 0x1008:00 VisibleString = "scarad vcan-sim CiA 402 drive""#, "segmented");
    let value: serde_json::Value =
        serde_json::from_str(&daemon.ok(&["--json", "sdo", "read", "1", "0x6041"])).expect("JSON");
    assert_eq!((value["index"].as_u64(), value["bytes"].as_str().map(str::len)), (Some(0x6041), Some(4)), "{value}");

    let refused = |args: &[&str], why: &str| {
        let ran = daemon.ctl(args);
        assert_eq!(ran.code, Some(1), "{args:?}: {ran:?}");
        assert!(ran.stderr.contains(why), "{args:?}: {}", ran.stderr);
    };
    refused(&["sdo", "read", "9", "0x1000"], "node 9 is not one of the drives (nodes 1 and 2)");
    refused(&["sdo", "read", "1", "0x2F00"], "node 1 has no object 0x2f00:00 in its data sheet");
    refused(&["sdo", "write", "1", "0x6060", "0", "6"], "0x6060:00 is configured by scarad");
    refused(&["sdo", "write", "1", "0x1008", "0", "1"], "0x1008:00 is configured by scarad");
    refused(&["sdo", "write", "1", "0x60FE", "2", "1", "--type", "u16"], "is Unsigned(32) (u32), not u16");
    refused(&["sdo", "write", "1", "0x60FE", "2", "-1"], "-1 does not fit u32");

    // The digital outputs' enable mask would hand the brake output over: not while enabled.
    daemon.ok(&["enable"]);
    refused(&["sdo", "write", "1", "0x60FE", "2", "1"], "every drive disabled: this object could move the arm");
    assert_eq!(daemon.state(), ArmState::Holding, "the refusal changed nothing");
    let mask = || daemon.ok(&["sdo", "read", "1", "0x60FE", "2"]);
    assert!(mask().trim().ends_with("= 0 (0x0)"), "{}", mask());
    daemon.ok(&["disable"]);
    let out = daemon.ok(&["sdo", "write", "1", "0x60FE", "2", "0x1"]);
    assert_eq!(out.trim(), "node 1 0x60fe:02 = 1: written");
    assert!(mask().trim().ends_with("= 1 (0x1)"), "{}", mask());
}

/// `[state] directory = dir` in a configuration.
fn state_in(dir: &Path) -> impl FnOnce(&mut toml::Table) + '_ {
    move |config| {
        let mut state = toml::Table::new();
        state.insert("directory".into(), toml::Value::from(dir.to_str().expect("a UTF-8 path")));
        config.insert("state".into(), toml::Value::Table(state));
    }
}

#[test]
fn a_taught_zero_shows_in_the_status_and_is_the_zero_after_a_restart() {
    let state = tempfile::tempdir().expect("a state directory");
    let (raw, q_before) = {
        let daemon = Daemon::start_editing(state_in(state.path()));
        let t = daemon.telemetry();
        let raw = t.position_counts[1].expect("an encoder reading");
        let out = daemon.ok(&["zero", "--joint", "2", "--at", "-30"]);
        assert!(out.contains(&format!("at -30.00° the encoder reads {raw} counts")), "{out}");
        let status = daemon.status();
        let next = status.zero[1].next_start_offset_counts.expect("a zero for the next start");
        assert!(!status.zero[1].taught);
        let text = daemon.ok(&["status"]);
        assert!(text.contains(&format!("{raw} counts (zero 0 configured; {next} from the next start)")), "{text}");
        // Until the restart the zero in use stays.
        assert_eq!(daemon.telemetry().q_rad[1], t.q_rad[1]);
        (raw, t.q_rad)
    };
    let daemon = Daemon::start_editing(state_in(state.path()));
    let t = daemon.telemetry();
    assert_eq!(t.position_counts[1], Some(raw), "the arm did not move");
    let count = std::f64::consts::TAU / 1_048_576.0;
    assert!((t.q_rad[1] - (-30f64).to_radians()).abs() <= count, "joint 2 at {}°", t.q_rad[1].to_degrees());
    assert_eq!(t.q_rad[0], q_before[0], "joint 1 keeps its zero");
    let text = daemon.ok(&["status"]);
    assert!(text.contains(&format!("{raw} counts (zero ")) && text.contains(" taught)"), "{text}");

    // Not a joint the arm lacks; not without a state directory.
    let refused = daemon.ctl(&["zero", "--joint", "3", "--at", "0"]);
    assert_eq!(refused.code, Some(2), "clap refuses joint 3: {refused:?}");
    drop(daemon);
    let stateless = Daemon::start();
    let refused = stateless.ctl(&["zero", "--joint", "1", "--at", "0"]);
    assert_eq!(refused.code, Some(1), "{refused:?}");
    assert!(refused.stderr.contains("no state directory is configured"), "{}", refused.stderr);
}

/// The simulated arm's joints where they stand at power-on (rad).
fn joints_at_power_on() -> [f64; 2] {
    let config = vcan_sim::sim_config::SimConfig::default();
    let sim = vcan_sim::sim::Sim::new(&config, vcan_sim::sim::TimeMode::Lockstep, Instant::now(), &mut Vec::new());
    sim.plant().state().position.into()
}

fn joint_2_at_power_on() -> f64 {
    joints_at_power_on()[1]
}

/// Joint 2 on the commercial drive's data sheet behind 8:1, with an incremental encoder that
/// reads 987 654 at power-on, a home switch 1° above where the joint starts and an index pulse
/// at `index_counts` (plant counts): homed by method 4 (the first index at or above the switch's
/// edge) to read `home_deg` there.
fn geared_incremental_joint_2(config: &mut toml::Table, index_counts: i64, home_deg: f64) {
    homed_by(config, index_counts, home_deg, Search { method: 4, switch_deg: 1.0, switch_speed_deg_s: 20.0 });
}

/// How joint 2's drive searches: its method, where its home switch is (° above where the joint
/// starts), the speed it searches the switch at.
struct Search {
    method: u8,
    switch_deg: f64,
    switch_speed_deg_s: f64,
}

fn homed_by(config: &mut toml::Table, index_counts: i64, home_deg: f64, search: Search) {
    let Search { method, switch_deg, switch_speed_deg_s } = search;
    let sheets = format!("{EXAMPLES}/eds");
    let eds = || {
        toml::Value::Array(vec![
            toml::Value::from(format!("{sheets}/vcan-sim-drive.eds")),
            toml::Value::from(format!("{sheets}/example-geared-cst-drive.eds")),
        ])
    };
    let pair = |a: f64, b: f64| toml::Value::Array(vec![toml::Value::from(a), toml::Value::from(b)]);
    let drives = config["drives"].as_table_mut().expect("[drives]");
    drives.insert("eds".into(), eds());
    drives.insert("counts_per_rev".into(), toml::Value::Array(vec![1_048_576.into(), 131_072.into()]));
    drives.insert("gear_ratio".into(), pair(1.0, 8.0));
    drives.remove("rated_torque_nm");
    drives.insert("velocity_tpdo".into(), toml::Value::Array(vec![true.into(), true.into()]));
    let homing = format!(
        "joint = 2\nmethod = {method}\nswitch_speed_deg_s = {switch_speed_deg_s}\nzero_speed_deg_s = 2.0\n\
         acceleration_deg_s2 = 2000.0\n\
         home_deg = {home_deg}\ntimeout_s = 20.0\n"
    );
    drives.insert("homing".into(), toml::Value::Array(vec![toml::Value::Table(homing.parse().expect("TOML"))]));
    let sim_drives = format!(
        "eds = {}\ngear_ratio = [1.0, 8.0]\nmotor_rated_torque_nm = [115.0, 2.5]\npower_on_counts = [0, 987654]\n\
         incremental = [false, true]\n\
         home_switch_rad = [10.0, {}]\nindex_phase_counts = [0, {}]\n",
        eds(),
        joint_2_at_power_on() + switch_deg.to_radians(),
        index_counts.rem_euclid(131_072)
    );
    let mut sim = toml::Table::new();
    sim.insert("drives".into(), toml::Value::Table(sim_drives.parse().expect("TOML")));
    config["bus"].as_table_mut().expect("[bus]").insert("sim".into(), toml::Value::Table(sim));
}

#[test]
fn an_incremental_geared_joint_is_homed_before_the_arm_is_enabled_then_follows_a_path() {
    // The index 3° above where joint 2 starts, and home there (at its exact count).
    let count_rad = std::f64::consts::TAU / 1_048_576.0;
    let index_counts = ((joint_2_at_power_on() + 3f64.to_radians()) / count_rad).round() as i64;
    let home_deg = (index_counts as f64 * count_rad).to_degrees();
    let daemon = Daemon::start_editing(|config| geared_incremental_joint_2(config, index_counts, home_deg));
    let t = daemon.telemetry();
    assert_eq!(t.homed, [None, Some(false)]);
    assert_eq!(t.position_counts[1], Some(987_654), "the encoder does not know where it is");
    assert!((t.q_rad[0] - joints_at_power_on()[0]).abs() <= count_rad, "joint 1's absolute encoder knows: {t:?}");
    let refused = daemon.ctl(&["enable"]);
    assert_eq!(refused.code, Some(1), "{refused:?}");
    assert!(refused.stderr.contains("not homed yet: `scaractl home` first"), "{}", refused.stderr);
    let refused = daemon.ctl(&["zero", "--joint", "2", "--at", "0"]);
    assert!(refused.stderr.contains("joint 2's drive homes it"), "{}", refused.stderr);

    let out = daemon.ok(&["home"]);
    assert!(out.starts_with("homed: "), "{out}");
    let t = daemon.telemetry();
    assert_eq!((t.state, t.homed), (ArmState::Disabled, [None, Some(true)]));
    assert!(
        (t.q_rad[1] - home_deg.to_radians()).abs() <= count_rad,
        "joint 2 reads {}°, home is {home_deg}°",
        t.q_rad[1].to_degrees()
    );
    let refused = daemon.ctl(&["home"]);
    assert!(refused.code == Some(0), "homing again from disabled is allowed: {refused:?}");

    daemon.ok(&["enable"]);
    // Both drives send their velocity (TPDO2; compared with the estimate while moving in
    // daemon/tests/control_loop.rs): at rest, none.
    assert_eq!(daemon.telemetry().drive_velocity_rad_s, [Some(0.0), Some(0.0)]);
    daemon.ok(&["move", "--xy", "0.55,0.1"]);
    let out = daemon.ok(&["move", "--xy", "0.4,0.4"]);
    assert!(out.starts_with("move: done, holding at x 0.4000 m, y 0.4000 m"), "{out}");
    let out = daemon.ok(&["path", &format!("{EXAMPLES}/paper-line.toml")]);
    assert!(out.starts_with("path: done, the tip within "), "{out}");
    let refused = daemon.ctl(&["home"]);
    assert!(refused.code == Some(1) && refused.stderr.contains("this needs disabled"), "{refused:?}");
}

#[test]
fn a_homing_that_does_not_find_its_switch_within_the_joints_range_is_a_fault_and_ends_disabled() {
    // The switch 400° away: joint 2's soft limits span 300°.
    let search = Search { method: 3, switch_deg: 400.0, switch_speed_deg_s: 360.0 };
    let daemon = Daemon::start_editing(|config| homed_by(config, 0, 0.0, search));
    let failed = daemon.ctl(&["home"]);
    assert_eq!(failed.code, Some(1), "{failed:?}");
    let says = "drive 2 homing failed: the joint travelled further than its soft-limit range while searching";
    assert!(failed.stderr.contains(says), "{}", failed.stderr);
    let t = daemon.telemetry();
    assert_eq!((t.state, t.homed[1]), (ArmState::Fault, Some(false)));
    let deadline = Instant::now() + Duration::from_secs(10);
    while daemon.telemetry().drive_state[1] != Some(DriveState::SwitchOnDisabled) {
        assert!(Instant::now() < deadline, "the drive was not disabled: {:?}", daemon.telemetry());
    }
    let mode = daemon.ok(&["sdo", "read", "2", "0x6061"]);
    assert!(mode.trim().ends_with("= 10 (0xa)"), "back in CST: {mode}");
    daemon.ok(&["reset"]);
    assert!(daemon.ctl(&["enable"]).stderr.contains("not homed yet"));
}

#[test]
fn path_record_and_plot() {
    let daemon = Daemon::start();
    daemon.ok(&["enable"]);
    daemon.ok(&["move", "--xy", "0.45,0.3"]);
    daemon.ok(&["move", "--xy", "0.4,0.4", "--speed-scale", "0.5"]);
    let out = daemon.ok(&["record", "start", "--name", "run.csv"]);
    let csv = daemon.dir.path().join("run.csv");
    assert!(out.contains(csv.to_str().unwrap()), "{out}");
    assert!(daemon.status().recording.is_some());

    let out = daemon.ok(&["path", &format!("{EXAMPLES}/paper-line.toml")]);
    assert!(out.starts_with("path: done, the tip within "), "{out}");
    let t = daemon.telemetry();
    assert_eq!((t.state, t.motion), (ArmState::Holding, MotionKind::Hold));

    let out = daemon.ok(&["record", "stop"]);
    let rows = std::fs::read_to_string(&csv).expect("the recording").lines().count() - 1;
    assert!(rows > 100 && out.contains(&format!("({rows} rows)")), "{rows}: {out}");

    for (out, scenario) in [("plots", None), ("plots-path", Some(format!("{EXAMPLES}/paper-line.toml")))] {
        let dir = daemon.dir.path().join(out);
        let mut args = vec!["plot", csv.to_str().unwrap(), "--out", dir.to_str().unwrap()];
        args.extend(scenario.iter().flat_map(|s| ["--path", s.as_str()]));
        let printed = scaractl(&args);
        assert!(printed.ok().contains("max_dev_mm") && printed.stdout.contains("lookahead"), "{printed:?}");
        for svg in ["path.svg", "deviation.svg", "lookahead-speed.svg", "lookahead-torque.svg"] {
            let text = std::fs::read_to_string(dir.join(svg)).expect("an SVG file");
            assert!(text.contains("<svg"), "{svg}");
        }
    }
}

#[test]
fn jog_by_steps_and_continuously_until_interrupted() {
    let daemon = Daemon::start();
    daemon.ok(&["enable"]);
    let start = daemon.telemetry().q_rad;
    // Degrees, unless --rad.
    daemon.ok(&["jog", "--joint", "2", "--step", "-5"]);
    let stepped = daemon.telemetry().q_rad;
    let expected = start[1] - 5f64.to_radians();
    assert!((stepped[1] - expected).abs() < 1e-3 && (stepped[0] - start[0]).abs() < 1e-3, "{stepped:?}");
    let out = daemon.ok(&["--rad", "jog", "--joint", "2", "--step", "0.1"]);
    let back = daemon.telemetry().q_rad;
    assert!((back[1] - (stepped[1] + 0.1)).abs() < 1e-3, "{back:?}");
    assert!(out.contains(&format!("q2 {:.4} rad", back[1])), "{out}");

    let before = daemon.telemetry().tip_m;
    let out = daemon.ok(&["jog", "--cartesian", "--velocity", "0.02,0", "--duration", "0.3"]);
    assert!(out.starts_with("jog: done, holding at"), "{out}");
    let after = daemon.telemetry().tip_m;
    assert!(after[0] - before[0] > 1e-3 && (after[1] - before[1]).abs() < 1e-3, "{before:?} -> {after:?}");

    // An open-ended jog ends with Ctrl-C: the arm is stopped and scaractl succeeds.
    let mut jog = daemon.spawn_ctl(&["jog", "--joint", "1", "--velocity", "3"]);
    let deadline = Instant::now() + Duration::from_secs(10);
    while daemon.state() != ArmState::Jogging {
        assert!(Instant::now() < deadline, "the jog did not start");
    }
    let interrupted = Command::new("kill").args(["-INT", &jog.id().to_string()]).status().expect("kill");
    assert!(interrupted.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    while jog.try_wait().expect("waiting for scaractl").is_none() {
        if Instant::now() > deadline {
            let _ = jog.kill();
            panic!("scaractl jog did not end on SIGINT");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let output = jog.wait_with_output().expect("scaractl's output");
    assert!(output.status.success(), "{output:?}");
    assert!(String::from_utf8_lossy(&output.stdout).starts_with("jog: done, holding at"), "{output:?}");
    assert_eq!(daemon.state(), ArmState::Holding);
}

/// The first three lines `scaractl --socket SOCKET ARGS…` prints, then it is killed.
fn first_lines(socket: &Path, args: &[&str]) -> Vec<String> {
    let mut watch = Command::new(SCARACTL)
        .args(["--socket", socket.to_str().unwrap()])
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .expect("scaractl starts");
    let lines = BufReader::new(watch.stdout.take().expect("stdout")).lines().take(3).map(|l| l.unwrap()).collect();
    let _ = watch.kill();
    let _ = watch.wait();
    lines
}

#[test]
fn watch_prints_a_status_per_line() {
    let daemon = Daemon::start();
    let socket = daemon.socket();
    let lines = first_lines(&socket, &["--json", "watch", "--rate", "50"]);
    let cycles: Vec<u64> = lines
        .iter()
        .map(|line| serde_json::from_str::<Status>(line).expect("one status document per line"))
        .map(|s| s.telemetry.expect("telemetry").cycle)
        .collect();
    assert!(cycles.windows(2).all(|w| w[0] < w[1]), "{cycles:?}");

    // Chosen signals: off a terminal, a line of values per update, in their units.
    for line in &first_lines(&socket, &["watch", "--rate", "50", "--signals", "q2,tau2,latency"]) {
        let q2 = number_after(line, "q2 ");
        assert!(line.starts_with("t ") && line.contains("° ") && line.contains(" N m  latency "), "{line}");
        assert!((q2 - daemon.telemetry().q_rad[1].to_degrees()).abs() < 1.0, "{line}");
    }
    let refused = daemon.ctl(&["watch", "--signals", "q2,torque"]);
    assert!(refused.code == Some(1) && refused.stderr.contains("no signal `torque`"), "{refused:?}");
}

/// The CPU time `pid` has used (s): user and system, from /proc.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("the process's stat");
    // The fields after the command's closing parenthesis: utime and stime are the 12th and 13th.
    let fields: Vec<&str> = stat[stat.rfind(')').unwrap() + 2..].split(' ').collect();
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

#[test]
fn an_idle_lockstep_daemon_keeps_the_wall_clock_and_does_not_spin() {
    let daemon = Daemon::start();
    daemon.ok(&["enable"]);
    let (before, cpu_before, started) = (daemon.telemetry(), cpu_seconds(daemon.child.id()), Instant::now());
    std::thread::sleep(Duration::from_secs(2));
    let (after, cpu_after, took) = (daemon.telemetry(), cpu_seconds(daemon.child.id()), started.elapsed());
    let simulated = after.t_s - before.t_s;
    // Holding still: a cycle a period, not as fast as the simulated drives answer (that ran
    // simulated time 1.4–15 times faster, and used a whole core or more).
    assert!(simulated < 1.1 * took.as_secs_f64() + 0.05, "{simulated} s simulated in {took:?}");
    let busy = (cpu_after - cpu_before) / took.as_secs_f64();
    assert!(busy < 0.6, "an idle daemon used {:.0} % of a core", busy * 100.0);
}

#[test]
fn without_a_daemon_the_error_says_where_it_looked_and_what_to_do() {
    let ran = scaractl(&["--socket", "/nonexistent/scarad.sock", "status"]);
    assert_eq!(ran.code, Some(2), "{ran:?}");
    for needle in ["/nonexistent/scarad.sock", "systemctl status scarad", "--socket"] {
        assert!(ran.stderr.contains(needle), "{needle}: {}", ran.stderr);
    }
    let by_env = Command::new(SCARACTL).arg("enable").env("SCARAD_SOCKET", "/nonexistent/env.sock").output().unwrap();
    assert_eq!(by_env.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&by_env.stderr).contains("/nonexistent/env.sock"));
}

#[test]
fn bad_numbers_and_bad_scenarios_are_refused_before_connecting() {
    for (args, flag) in [
        (&["move", "--xy", "0.4"][..], "--xy"),
        (&["move", "--joint", "10,x"][..], "--joint"),
        (&["line", "0.4"][..], "<X,Y>"),
        (&["jog", "--joint", "1", "--velocity", "0.1,0.2"][..], "--velocity"),
        (&["jog", "--cartesian", "--step", "0.1"][..], "--step"),
        // Only the modes the daemon runs: topp needs a full model of the arm.
        (&["mode", "topp"][..], "[possible values: pd, pd-dob, proposed, lookahead]"),
    ] {
        let ran = scaractl(&[&["--socket", "/nonexistent.sock"][..], args].concat());
        assert_eq!(ran.code, Some(2), "{args:?}: {ran:?}");
        assert!(ran.stderr.starts_with("error: ") && ran.stderr.contains(flag), "{args:?}: {}", ran.stderr);
    }
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("typo.toml");
    let text = std::fs::read_to_string(format!("{EXAMPLES}/paper-line.toml")).unwrap();
    std::fs::write(&scenario, text.replace("speed_m_s = 2.0", "sped_m_s = 2.0")).unwrap();
    let ran = scaractl(&["--socket", "/nonexistent.sock", "path", scenario.to_str().unwrap()]);
    assert_eq!(ran.code, Some(1), "{ran:?}");
    assert!(ran.stderr.contains("typo.toml") && ran.stderr.contains("sped_m_s"), "{}", ran.stderr);
    assert_eq!(ran.stderr.matches("unknown field `sped_m_s`").count(), 1, "said once: {}", ran.stderr);
    let ran = scaractl(&["--socket", "/nonexistent.sock", "path", "/nonexistent/path.toml"]);
    assert_eq!(ran.stderr.matches("No such file or directory").count(), 1, "said once: {}", ran.stderr);
}

#[test]
fn a_path_file_of_just_its_path_and_profile_is_followed() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("line.toml");
    let text = "[path]\nkind = \"line\"\nelbow = \"up\"\nstart_m = [0.4, 0.4]\ndirection = [18.0, -80.0]\n\
                length_m = 0.2\n\n[profile]\nspeed_m_s = 0.5\naccel_m_s2 = 5.0\n";
    std::fs::write(&file, text).unwrap();
    let daemon = Daemon::start();
    daemon.ok(&["enable"]);
    let out = daemon.ok(&["path", file.to_str().unwrap()]);
    assert!(out.starts_with("path: done, the tip within "), "{out}");
    let tip = daemon.telemetry().tip_m;
    let norm = 18.0f64.hypot(-80.0);
    let expected = [0.4 + 0.2 * 18.0 / norm, 0.4 - 0.2 * 80.0 / norm];
    assert!(distance(tip, expected) < 5e-4, "ended at {tip:?}, the line ends at {expected:?}");
}

/// The number after `label` in `text`.
fn number_after(text: &str, label: &str) -> f64 {
    let rest = &text[text.find(label).unwrap_or_else(|| panic!("no {label} in {text}")) + label.len()..];
    rest.split_whitespace().next().and_then(|n| n.parse().ok()).unwrap_or_else(|| panic!("no number after {label}"))
}

#[test]
fn identify_plots_writes_the_config_and_reads_its_recording_back() {
    let daemon = Daemon::start();
    daemon.ok(&["enable"]);
    daemon.ok(&["record", "start", "--name", "ident.csv"]);
    let out_dir = daemon.dir.path().join("ident");
    let config = daemon.dir.path().join("scarad.toml");
    let (out, config_arg) = (out_dir.to_str().unwrap(), config.to_str().unwrap());
    let printed = daemon.ok(&[
        "identify",
        "--joint",
        "2",
        "--at",
        "0,90",
        "--duration",
        "5",
        "--out",
        out,
        "--write-config",
        "--config",
        config_arg,
    ]);
    daemon.ok(&["record", "stop"]);
    // The plan first, before the arm moved; then the report, whose peak torque it predicted.
    let at = printed.find("identify joint 2: ").unwrap_or_else(|| panic!("no plan: {printed}"));
    let plan = printed[at..].lines().next().unwrap();
    assert!(plan.ends_with(": running") && printed[at..].contains("M̂22 ="), "{printed}");
    let (planned, ran) = (number_after(plan, "peak torque"), number_after(&printed[at + plan.len()..], "peak torque"));
    assert!((planned / ran - 1.0).abs() < 0.05, "{printed}");
    let measured = number_after(&printed, "M̂22 =");
    assert!((measured / 0.1019395 - 1.0).abs() < 0.05, "{printed}");
    assert!(printed.contains("coherence min") && printed.contains("0.1 ->"), "{printed}");
    let svg = std::fs::read_to_string(out_dir.join("identify-joint2-bode.svg")).expect("the Bode plot");
    assert!(svg.contains("<svg") && svg.contains("frequency (Hz)") && svg.contains("phase (°)"));
    let response = std::fs::read_to_string(out_dir.join("identify-joint2-response.csv")).expect("the response");
    assert!(response.starts_with("frequency_hz,magnitude_db,phase_deg,coherence") && response.lines().count() > 10);
    let written: toml::Table = std::fs::read_to_string(&config).unwrap().parse().unwrap();
    let inertia = written["controller"]["nominal_inertia_kgm2"][1].as_float().unwrap();
    assert!(
        (inertia - measured).abs() < 1e-4 && written["controller"]["nominal_inertia_kgm2"][0].as_float() == Some(2.28)
    );

    // The recording of the run gives the same fit offline, without the daemon.
    let csv = daemon.dir.path().join("ident.csv");
    let offline = scaractl(&["identify", "--from-csv", csv.to_str().unwrap(), "--joint", "2"]);
    assert_eq!(number_after(offline.ok(), "M̂22 ="), measured, "{offline:?}");
}

#[test]
fn plot_draws_time_plots_of_the_signals_of_a_jog_recording() {
    let daemon = Daemon::start();
    daemon.ok(&["record", "start", "--name", "jog.csv"]);
    daemon.ok(&["enable"]);
    daemon.ok(&["jog", "--joint", "1", "--step", "5"]);
    daemon.ok(&["record", "stop"]);
    let recording = daemon.dir.path().join("jog.csv");
    let out = daemon.dir.path().join("plots");
    let (file, plots) = (recording.to_str().unwrap(), out.to_str().unwrap());
    let said = daemon.ok(&["plot", file, "--out", plots, "--signals", "q1,qd1,tau1,dhat1"]);
    assert!(said.starts_with("wrote ") && said.contains("signals.svg (q1, qd1, tau1, dhat1 over "), "{said}");
    let svg = std::fs::read_to_string(out.join("signals.svg")).unwrap();
    for label in ["jog.csv: q1", "q1 (°)", "qd1 (°/s)", "tau1 (N m)", "dhat1 (N m)"] {
        assert!(svg.contains(label), "no {label} in the plot");
    }
    let refused = daemon.ctl(&["plot", file, "--out", plots, "--signals", "q1,torque"]);
    assert_eq!(refused.code, Some(1), "{refused:?}");
    assert!(refused.stderr.contains("no signal `torque`; the signals are q1, q2, qd1"), "{}", refused.stderr);
}

/// The tip's largest distance from the polyline through `corners` (m), over `tips`.
fn farthest_from_polyline(tips: &[[f64; 2]], corners: &[[f64; 2]]) -> f64 {
    let to_segment = |p: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        let (d, v) = ([b[0] - a[0], b[1] - a[1]], [p[0] - a[0], p[1] - a[1]]);
        let t = ((v[0] * d[0] + v[1] * d[1]) / (d[0] * d[0] + d[1] * d[1])).clamp(0.0, 1.0);
        distance(p, [a[0] + t * d[0], a[1] + t * d[1]])
    };
    let nearest = |p: [f64; 2]| corners.windows(2).map(|w| to_segment(p, w[0], w[1])).fold(f64::INFINITY, f64::min);
    tips.iter().map(|&p| nearest(p)).fold(0.0, f64::max)
}

#[test]
fn a_gcode_program_follows_the_rounded_square_within_half_a_millimetre_of_its_corners() {
    let daemon = Daemon::start();
    daemon.ok(&["enable"]);
    daemon.ok(&["move", "--xy", "0.35,-0.075"]);
    daemon.ok(&["record", "start", "--name", "square.csv"]);
    let program = format!("{EXAMPLES}/rounded-square.ngc");
    // Not on a terminal: the plan, then the result; no progress line.
    let ran = daemon.ctl(&["run", &program]);
    let out = ran.ok();
    assert!(out.starts_with("rounded-square.ngc: "), "{out}");
    assert!(out.contains(": running\n") && out.contains("rounded-square.ngc: completed, the tip within "), "{out}");
    assert!(ran.stderr.is_empty(), "progress on a pipe: {:?}", ran.stderr);
    daemon.ok(&["record", "stop"]);
    let reported = number_after(out, "the tip within ") * 1e-3;

    let csv = daemon.dir.path().join("square.csv");
    let names = ["tip_x".to_string(), "tip_y".to_string()];
    let signals = scarad::recording::read_signals(&csv, &names).expect("the recording");
    let tips: Vec<[f64; 2]> = signals[0].points.iter().zip(&signals[1].points).map(|(x, y)| [x.1, y.1]).collect();
    // From the square's programmed corners (G64 P0.2 cuts them by 0.2 mm), not the blended path.
    let corners = [[0.35, -0.075], [0.5, -0.075], [0.5, 0.075], [0.35, 0.075], [0.35, -0.075]];
    let farthest = farthest_from_polyline(&tips, &corners);
    assert!(farthest < 0.5e-3, "the tip was {:.3} mm from the programmed square", farthest * 1e3);
    assert!(reported > 0.0 && reported < farthest + 0.2e-3 + 1e-6, "reported {reported}, measured {farthest}");
    // It went all the way round: to each corner's neighbourhood.
    for corner in &corners[1..4] {
        let closest = tips.iter().map(|&p| distance(p, *corner)).fold(f64::INFINITY, f64::min);
        assert!(closest < 0.5e-3, "the tip came no closer than {closest} m to {corner:?}");
    }
    let status = daemon.status();
    let p = status.program.expect("the program's status");
    // The square, after a rapid of the few micrometres from where the move ended, if any.
    assert!(p.state == scarad::protocol::ProgramState::Completed && p.step == p.steps && p.steps <= 2, "{p:?}");
}

#[test]
fn a_program_with_an_error_or_leaving_the_workspace_is_refused_before_the_arm_moves() {
    let daemon = Daemon::start();
    daemon.ok(&["enable"]);
    daemon.ok(&["move", "--xy", "0.35,-0.075"]);
    let before = daemon.telemetry().setpoint_rad;
    let square = std::fs::read_to_string(format!("{EXAMPLES}/rounded-square.ngc")).unwrap();
    let edited = |line: usize, text: &str| {
        let mut lines: Vec<&str> = square.lines().collect();
        lines[line - 1] = text;
        let file = daemon.dir.path().join(format!("edited-{line}.ngc"));
        std::fs::write(&file, lines.join("\n")).unwrap();
        file
    };
    for (file, expected) in [
        (edited(7, "G1 X500 Y-75 F6000 G2"), "edited-7.ngc: line 7, column 20: "),
        (edited(9, "G1 X990 Y75"), "edited-9.ngc: line 9: at ("),
    ] {
        let ran = daemon.ctl(&["run", file.to_str().unwrap()]);
        assert_eq!(ran.code, Some(1), "{ran:?}");
        assert!(ran.stderr.starts_with(&format!("scaractl: run: {expected}")), "{ran:?}");
        assert_eq!(ran.stderr.lines().count(), 1, "said once: {ran:?}");
        let t = daemon.telemetry();
        assert_eq!((t.state, t.setpoint_rad), (ArmState::Holding, before), "the arm moved");
    }
    // --check plans it and moves nothing.
    let out = daemon.ok(&["run", "--check", &format!("{EXAMPLES}/circle.ngc")]);
    assert!(out.starts_with("circle.ngc: checked: 2 steps") && out.contains("nothing moved"), "{out}");
    assert_eq!(daemon.telemetry().setpoint_rad, before);
}

/// Runs scaractl with its standard error on a pseudo-terminal; what it drew there.
fn on_a_terminal(args: &[&str]) -> (Option<i32>, String) {
    use std::io::Read;
    use std::os::fd::{FromRawFd, OwnedFd};
    let (mut controller, mut device) = (0, 0);
    // SAFETY: openpty writes two descriptors, owned from here on; no name, termios or size.
    let opened = unsafe {
        libc::openpty(&mut controller, &mut device, std::ptr::null_mut(), std::ptr::null(), std::ptr::null())
    };
    assert_eq!(opened, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: just opened, and owned by nothing else.
    let (controller, device) = unsafe { (OwnedFd::from_raw_fd(controller), OwnedFd::from_raw_fd(device)) };
    let mut child = Command::new(SCARACTL)
        .args(args)
        .env_remove("SCARAD_SOCKET")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(device))
        .spawn()
        .expect("scaractl starts");
    let mut reader = std::fs::File::from(controller);
    let drawn = std::thread::spawn(move || {
        let mut bytes = Vec::new();
        // Ends with EIO once scaractl, the last holder of the device, has exited.
        let _ = reader.read_to_end(&mut bytes);
        String::from_utf8_lossy(&bytes).into_owned()
    });
    let status = child.wait().expect("scaractl ends");
    (status.code(), drawn.join().expect("the reader"))
}

#[test]
fn on_a_terminal_a_program_and_a_path_show_their_progress_and_deviation() {
    let daemon = Daemon::start();
    daemon.ok(&["enable"]);
    daemon.ok(&["move", "--xy", "0.53,0.05"]);
    let socket = daemon.socket();
    let socket = socket.to_str().unwrap();
    // The circle at a slow feed, so that the bar is drawn a few times.
    let circle = std::fs::read_to_string(format!("{EXAMPLES}/circle.ngc")).unwrap().replace("F6000", "F1500");
    let file = daemon.dir.path().join("slow-circle.ngc");
    std::fs::write(&file, circle).unwrap();
    let (code, drawn) = on_a_terminal(&["--socket", socket, "run", file.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{drawn}");
    assert!(drawn.contains("slow-circle.ngc [") && drawn.contains(", line 7: "), "{drawn}");
    assert!(drawn.contains(" of 503 mm, deviation ") && drawn.contains(" mm (max "), "{drawn}");
    // With --json nothing is drawn.
    let (code, drawn) = on_a_terminal(&["--socket", socket, "--json", "run", file.to_str().unwrap()]);
    assert_eq!((code, drawn.as_str()), (Some(0), ""));
    // A line shows how far along it the arm is, and its deviation.
    let (code, drawn) = on_a_terminal(&["--socket", socket, "line", "0.53,0.25", "--speed", "0.05"]);
    assert_eq!(code, Some(0), "{drawn}");
    assert!(drawn.contains("line [") && drawn.contains(" of 200 mm, deviation "), "{drawn}");
}

/// The CPUs process `pid`'s thread `name` may run on (`Cpus_allowed_list`, e.g. "1" or "0-1").
fn allowed_cpus(pid: u32, name: &str) -> String {
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).expect("the process's threads") {
        let task = task.expect("a thread").path();
        if std::fs::read_to_string(task.join("comm")).is_ok_and(|comm| comm.trim() == name) {
            let status = std::fs::read_to_string(task.join("status")).expect("the thread's status");
            let line = status.lines().find_map(|l| l.strip_prefix("Cpus_allowed_list:"));
            return line.expect("Cpus_allowed_list").trim().to_string();
        }
    }
    panic!("no thread {name} in process {pid}");
}

#[test]
fn the_example_configuration_runs_in_real_time_a_jog_turns_by_its_velocity_times_its_duration() {
    // examples/scarad-sim.toml as shipped: clock-paced, as the README starts it.
    let daemon = Daemon::start_editing(|config| {
        config["cycle"].as_table_mut().unwrap().insert("pacing".into(), "clock".into());
    });
    daemon.ok(&["enable"]);
    // The control thread and the simulated drives hand frames to each other every cycle: on
    // one CPU, not across two (on this VM that fell 40 % behind the wall clock).
    let (control, drives) =
        (allowed_cpus(daemon.child.id(), "control"), allowed_cpus(daemon.child.id(), "embedded-sim"));
    assert!(control == drives && !control.contains([',', '-']), "control on {control}, drives on {drives}");
    let (before, started) = (daemon.telemetry(), Instant::now());
    let out = daemon.ok(&["jog", "--joint", "1", "--velocity", "11.5", "--duration", "1"]);
    let (after, took) = (daemon.telemetry(), started.elapsed());
    let turned = (after.q_rad[0] - before.q_rad[0]).to_degrees();
    // Simulated time keeps the wall clock: never ahead of it (lockstep ran 1.4–15 times
    // faster, and a 1 s jog turned 163°). A debug build on a loaded machine overruns some
    // periods and falls behind; the release build keeps up (11.48–11.56° measured under load).
    let (simulated, wall) = (after.t_s - before.t_s, took.as_secs_f64());
    assert!(simulated <= wall + 0.05 && simulated > 0.6 * wall, "{simulated} s simulated in {took:?}");
    let expected = 11.5 * simulated / wall;
    assert!((turned - expected).abs() < 1.0, "joint 1 turned {turned:.2}°, not {expected:.2}°: {out}");
    assert_eq!(after.fault, None);
}

#[test]
fn while_a_program_runs_nothing_else_moves_the_arm_and_stop_ends_it() {
    let daemon = Daemon::start();
    daemon.ok(&["enable"]);
    daemon.ok(&["move", "--xy", "0.53,0.05"]);
    // The circle slowly: 50 s of simulated time.
    let circle = std::fs::read_to_string(format!("{EXAMPLES}/circle.ngc")).unwrap().replace("F6000", "F600");
    let file = daemon.dir.path().join("slow-circle.ngc");
    std::fs::write(&file, circle).unwrap();
    let run = daemon.spawn_ctl(&["run", file.to_str().unwrap()]);
    let deadline = Instant::now() + Duration::from_secs(10);
    // On the circle (line 7), after the rapid of a few micrometres from where the move ended.
    while daemon.status().program.is_none_or(|p| p.state != scarad::protocol::ProgramState::Running || p.line != 7) {
        assert!(Instant::now() < deadline, "the program did not start");
    }
    for args in [&["move", "--xy", "0.45,0.3"][..], &["mode", "pd"], &["jog", "--joint", "1", "--step", "1"]] {
        let refused = daemon.ctl(args);
        assert_eq!(refused.code, Some(1), "{args:?}: {refused:?}");
        assert!(
            refused.stderr.contains("program slow-circle.ngc is running (line 7); `scaractl stop` ends it"),
            "{refused:?}"
        );
    }
    daemon.ok(&["stop"]);
    let output = run.wait_with_output().expect("scaractl run ends");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{output:?}");
    assert!(stderr.contains("slow-circle.ngc: stopped at line 7 by a stop, disable or e-stop"), "{stderr}");
    let p = daemon.status().program.expect("the program's status");
    assert_eq!(p.state, scarad::protocol::ProgramState::Stopped);
    // Stopped, the arm takes other motions again.
    daemon.ok(&["move", "--xy", "0.45,0.3"]);
}
