//! The harness of the vcan integration tests: it starts the real `vcan-sim` and `scarad`
//! binaries on `vcan0`, drives them with the real `scaractl`, and cleans up after every test,
//! keeping both processes' logs (printed when a test fails).
//!
//! The binaries are taken from `SCARAD_BIN_DIR` (set by `scripts/test`), else from the
//! workspace's `target/release`. Every test's files live in `target/vcan-tests/<test>/`.

use scarad::protocol::{ArmState, Status, Telemetry};
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").canonicalize().expect("workspace root")
}

/// A project binary.
pub fn bin(name: &str) -> PathBuf {
    let dir = std::env::var_os("SCARAD_BIN_DIR").map_or_else(|| workspace().join("target/release"), PathBuf::from);
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built (build with `cargo build --release --bins`, or set SCARAD_BIN_DIR)",
        path.display()
    );
    path
}

/// The CAN interface the suite runs on.
pub const IFACE: &str = "vcan0";

/// Fails the test with a clear message when there is no vcan0 (the suite is `#[ignore]`d
/// and run by `scripts/test` where one exists).
pub fn require_vcan() {
    assert!(
        Path::new("/sys/class/net").join(IFACE).exists(),
        "no {IFACE}: run the vcan suite through scripts/test (it boots User-Mode Linux when the kernel has no SocketCAN)"
    );
}

/// A child process that is stopped when dropped, its output in `<dir>/<name>.log`.
pub struct Process {
    name: String,
    log: PathBuf,
    child: Option<Child>,
}

impl Process {
    /// Starts `program args…` with its output in `dir/name.log`.
    pub fn spawn(dir: &Path, name: &str, program: &Path, args: &[&str]) -> Process {
        let log = dir.join(format!("{name}.log"));
        let file = std::fs::File::create(&log).expect("log file");
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file.try_clone().expect("log file"))
            .stderr(file)
            .env("RUST_LOG", "info")
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", program.display()));
        Process { name: name.into(), log, child: Some(child) }
    }

    /// The process id.
    pub fn pid(&self) -> i32 {
        self.child.as_ref().map_or(0, |c| c.id() as i32)
    }

    /// Sends a signal.
    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.pid(), signal) };
    }

    /// Waits for the process to exit (up to `timeout`) and returns its status code.
    pub fn wait(&mut self, timeout: Duration) -> Option<i32> {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut()?;
        loop {
            if let Some(status) = child.try_wait().expect("wait") {
                self.child = None;
                return Some(status.code().unwrap_or(-1));
            }
            if Instant::now() > deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if self.child.is_some() {
            self.signal(libc::SIGTERM);
            if self.wait(Duration::from_secs(5)).is_none() {
                if let Some(mut child) = self.child.take() {
                    let _ = child.kill();
                    let _ = child.wait();
                }
            }
        }
        if std::thread::panicking() {
            let log = self.log();
            let tail: Vec<&str> = log.lines().rev().take(40).collect();
            eprintln!("---- {} log ({}), last lines:", self.name, self.log.display());
            for line in tail.into_iter().rev() {
                eprintln!("{line}");
            }
        }
    }
}

/// A test's directory, emptied at the start.
pub fn test_dir(test: &str) -> PathBuf {
    let dir = workspace().join("target/vcan-tests").join(test);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("test directory");
    dir
}

/// Waits until `path` exists.
pub fn wait_for_file(path: &Path, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while !path.exists() {
        assert!(Instant::now() < deadline, "{} did not appear", path.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The daemon's configuration for the vcan bench: examples/scarad-sim.toml on vcan0 in lockstep, with
/// the simulated drive's data sheet for both drives, this test's socket and recording
/// directory, and `edit` applied to the text.
pub fn daemon_config(dir: &Path, edit: impl FnOnce(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(workspace().join("examples/scarad-sim.toml")).expect("example config");
    let sheet = workspace().join("examples/eds/vcan-sim-drive.eds");
    let text = text
        .replacen("[drives]\n", &format!("[drives]\neds = [\"{0}\", \"{0}\"]\n", sheet.display()), 1)
        .replace("kind = \"sim\"", &format!("kind = \"socketcan\"\ninterface = \"{IFACE}\""))
        .replacen("pacing = \"clock\"", "pacing = \"lockstep\"", 1)
        .replace("path = \"/tmp/scarad-sim.sock\"", &format!("path = \"{}\"", dir.join("scarad.sock").display()))
        .replace("directory = \"/tmp/scarad-sim-recordings\"", &format!("directory = \"{}\"", dir.display()));
    let file = dir.join("scarad.toml");
    std::fs::write(&file, edit(text)).expect("config");
    file
}

/// Starts vcan-sim on vcan0 in lockstep, recording to `dir/plant.csv`, with its control socket
/// at `dir/sim.sock`, and waits until it listens there.
pub fn start_sim(dir: &Path) -> Process {
    start_sim_configured(dir, None)
}

/// [`start_sim`] with vcan-sim's configuration `config` (TOML text, written to
/// `dir/sim.toml`), where given.
pub fn start_sim_configured(dir: &Path, config: Option<&str>) -> Process {
    start_sim_in(dir, config, true)
}

/// [`start_sim_configured`] in lockstep, or (`lockstep` false) on the wall clock.
pub fn start_sim_in(dir: &Path, config: Option<&str>, lockstep: bool) -> Process {
    let record = dir.join("plant.csv");
    let sim_socket = dir.join("sim.sock");
    let file = dir.join("sim.toml");
    let mut args = vec!["--iface", IFACE, "--record", path(&record), "--control-socket", path(&sim_socket)];
    if lockstep {
        args.push("--lockstep");
    }
    if let Some(text) = config {
        std::fs::write(&file, text).expect("sim config");
        args.extend(["--config", path(&file)]);
    }
    let sim = Process::spawn(dir, "vcan-sim", &bin("vcan-sim"), &args);
    wait_for_file(&sim_socket, Duration::from_secs(20));
    sim
}

/// Starts scarad with `config`; as root (the suite inside User-Mode Linux) with
/// `--allow-root`, which the daemon wants there.
pub fn spawn_daemon(dir: &Path, config: &Path) -> Process {
    let root = scarad::user::is_root();
    let args: &[&str] = if root { &["--config", path(config), "--allow-root"] } else { &["--config", path(config)] };
    Process::spawn(dir, "scarad", &bin("scarad"), args)
}

/// The simulator and the daemon on vcan0, for one test.
pub struct Bench {
    /// The test's directory.
    pub dir: PathBuf,
    /// scarad (declared before the simulator, so it is stopped first and disables the drives).
    pub daemon: Process,
    /// vcan-sim.
    pub sim: Process,
}

impl Bench {
    /// Starts vcan-sim (lockstep, recording) and scarad with the config `edit` makes.
    pub fn start(test: &str, edit: impl FnOnce(String) -> String) -> Bench {
        Bench::start_on(test, None, edit)
    }

    /// [`Bench::start`] with vcan-sim configured by `sim_config` (TOML text), where given.
    pub fn start_on(test: &str, sim_config: Option<&str>, edit: impl FnOnce(String) -> String) -> Bench {
        require_vcan();
        let dir = test_dir(test);
        let sim = start_sim_configured(&dir, sim_config);
        let config = daemon_config(&dir, edit);
        let daemon = spawn_daemon(&dir, &config);
        let bench = Bench { dir, daemon, sim };
        wait_for_file(&bench.socket(), Duration::from_secs(60));
        bench.wait_state(ArmState::Disabled, Duration::from_secs(30));
        bench
    }

    /// The daemon's control socket.
    pub fn socket(&self) -> PathBuf {
        self.dir.join("scarad.sock")
    }

    /// Runs scaractl against this daemon.
    pub fn ctl(&self, args: &[&str]) -> Output {
        Command::new(bin("scaractl"))
            .arg("--socket")
            .arg(self.socket())
            .args(args)
            .stdin(Stdio::null())
            .output()
            .expect("running scaractl")
    }

    /// Runs scaractl and expects success.
    pub fn ctl_ok(&self, args: &[&str]) -> String {
        let out = self.ctl(args);
        assert!(
            out.status.success(),
            "scaractl {args:?} failed ({}): {}{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// The latest telemetry, from `scaractl status --json`.
    pub fn telemetry(&self) -> Telemetry {
        let status: Status = serde_json::from_str(&self.ctl_ok(&["--json", "status"])).expect("a status document");
        status.telemetry.expect("telemetry")
    }

    /// Waits until the daemon reports `state`; the telemetry then.
    pub fn wait_state(&self, state: ArmState, timeout: Duration) -> Telemetry {
        let deadline = Instant::now() + timeout;
        loop {
            let out = self.ctl(&["--json", "status"]);
            if out.status.success() {
                let status: Status = serde_json::from_slice(&out.stdout).expect("a status document");
                if let Some(t) = status.telemetry.filter(|t| t.state == state) {
                    return t;
                }
                assert!(Instant::now() < deadline, "timed out waiting for {state}: {status:?}");
            } else {
                assert!(Instant::now() < deadline, "scaractl status failed: {}", String::from_utf8_lossy(&out.stderr));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Sends one line to the simulator's control socket and returns its answer.
    pub fn sim_request(&self, request: Value) -> Value {
        let stream = UnixStream::connect(self.dir.join("sim.sock")).expect("vcan-sim control socket");
        let mut writer = stream.try_clone().expect("socket");
        writeln!(writer, "{request}").expect("write");
        let mut line = String::new();
        BufReader::new(stream).read_line(&mut line).expect("read");
        serde_json::from_str(&line).expect("answer JSON")
    }

    /// Stops both processes (the daemon first, so it disables the drives), which completes
    /// the simulator's recording.
    pub fn stop(&mut self) {
        self.daemon.signal(15);
        assert_eq!(self.daemon.wait(Duration::from_secs(20)), Some(0), "scarad exits 0 on SIGTERM");
        self.sim.signal(15);
        assert_eq!(self.sim.wait(Duration::from_secs(20)), Some(0), "vcan-sim exits 0 on SIGTERM");
    }

    /// The true plant state the simulator recorded: rows of (t, q1, q2, …, tip_x, tip_y).
    pub fn plant(&self) -> Vec<Vec<f64>> {
        let text = std::fs::read_to_string(self.dir.join("plant.csv")).expect("plant recording");
        // While the simulator runs, its buffered writer may have written part of a row.
        text.lines()
            .skip(1)
            .map_while(|l| l.split(',').map(|v| v.parse().ok()).collect::<Option<Vec<f64>>>().filter(|r| r.len() == 9))
            .collect()
    }
}

/// A path as a `&str` argument.
pub fn path(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}
