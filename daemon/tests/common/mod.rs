//! The daemon in-process on the embedded simulated arm, as the daemon's tests start it.
// Each test crate uses its part of the harness.
#![allow(dead_code)]

use scarad::client::{Client, ClientError};
use scarad::config::Config;
use scarad::control_loop::{ControlLoop, Queues};
use scarad::daemon::control_loop;
use scarad::embedded_sim::EmbeddedSim;
use scarad::messages::{Reply, Request};
use scarad::protocol::{ArmState, Enable, GetStatus, PathParams, Reset, Status, Telemetry};
use scarad_control::{Braking, BrakingReplan, Cartesian, Elbow, PathSpec};
use scarad_drivers::bus::{MemoryBus, MemoryEndpoint};
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub const SIM_CONFIG: &str = include_str!("../../../examples/scarad-sim.toml");

/// examples/scarad-sim.toml in lockstep, as the tests run it: deterministic, and faster than
/// the wall clock.
pub fn lockstep_sim_config() -> Config {
    let mut config = Config::parse(SIM_CONFIG, Path::new("examples/scarad-sim.toml")).unwrap();
    config.cycle.pacing = scarad::config::Pacing::Lockstep;
    config
}

/// A daemon on its own thread, stopped (as SIGTERM stops it) when dropped.
pub struct Daemon {
    pub _dir: tempfile::TempDir,
    pub socket: PathBuf,
    sim_socket: PathBuf,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<anyhow::Result<Option<Telemetry>>>>,
}

impl Daemon {
    pub fn start_with(edit: impl FnOnce(&mut Config)) -> Daemon {
        let dir = tempfile::tempdir().unwrap();
        let mut config = lockstep_sim_config();
        config.socket.path = dir.path().join("scarad.sock");
        config.recording.directory = dir.path().into();
        config.bus.sim_control_socket = Some(dir.path().join("sim.sock"));
        edit(&mut config);
        let stop = Arc::new(AtomicBool::new(false));
        let (socket, sim_socket) = (config.socket.path.clone(), dir.path().join("sim.sock"));
        let stop_thread = Arc::clone(&stop);
        let thread = std::thread::spawn(move || scarad::daemon::run(config, stop_thread));
        let deadline = Instant::now() + Duration::from_secs(10);
        while !socket.exists() {
            assert!(Instant::now() < deadline, "the daemon did not open its socket");
            std::thread::sleep(Duration::from_millis(10));
        }
        Daemon { _dir: dir, socket, sim_socket, stop, thread: Some(thread) }
    }

    pub fn start() -> Daemon {
        Daemon::start_with(|_| {})
    }

    pub fn client(&self) -> Client {
        Client::connect(&self.socket).unwrap()
    }

    pub fn inject(&self, fault: Value) {
        self.sim_request(fault);
    }

    /// The simulated drives as vcan-sim reports them (`{"query":"drives"}`): per drive its
    /// state, fault, torque and whether its brake holds.
    pub fn query_drives(&self) -> Vec<Value> {
        let reply = self.sim_request(serde_json::json!({ "query": "drives" }));
        reply["drives"].as_array().expect("drives").clone()
    }

    fn sim_request(&self, request: Value) -> Value {
        let stream = UnixStream::connect(&self.sim_socket).unwrap();
        let mut writer = stream.try_clone().unwrap();
        writeln!(writer, "{request}").unwrap();
        let mut reply = String::new();
        BufReader::new(stream).read_line(&mut reply).unwrap();
        let reply: Value = serde_json::from_str(&reply).unwrap();
        assert_eq!(reply["ok"], true, "{reply}");
        reply
    }

    /// Stops as SIGTERM does and returns the last telemetry.
    pub fn shut_down(self) -> Telemetry {
        self.shut_down_keeping_files().0
    }

    /// Stops as SIGTERM does; the last telemetry, and the directory of the socket and the
    /// recordings.
    pub fn shut_down_keeping_files(mut self) -> (Telemetry, tempfile::TempDir) {
        self.stop.store(true, Ordering::Relaxed);
        let last = self.thread.take().unwrap().join().unwrap().unwrap().expect("telemetry");
        let dir = std::mem::replace(&mut self._dir, tempfile::tempdir().unwrap());
        (last, dir)
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The latest telemetry (the control thread has run by the time a test asks).
pub fn telemetry(c: &mut Client) -> Telemetry {
    c.request(&GetStatus {}).unwrap().telemetry.expect("telemetry")
}

pub fn state(c: &mut Client) -> ArmState {
    telemetry(c).state
}

pub fn wait_for(c: &mut Client, what: &str, done: impl Fn(&Status) -> bool) -> Status {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let s = c.request(&GetStatus {}).unwrap();
        if done(&s) {
            return s;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}: {s:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Waits for the arm to be in `want`; its telemetry then. A motion's reply comes once the
/// status shows the motion under way, so `Holding` after it is the motion's end; a state on
/// the way may pass unseen (lockstep runs a short motion in milliseconds).
pub fn wait_state(c: &mut Client, want: ArmState) -> Telemetry {
    let s = wait_for(c, want.name(), |s| s.telemetry.is_some_and(|t| t.state == want));
    s.telemetry.expect("telemetry")
}

pub fn enable(c: &mut Client) {
    if let Err(e) = c.request(&Enable {}) {
        panic!("enable: {e}; {:?}", c.request(&GetStatus {}));
    }
    wait_state(c, ArmState::Holding);
}

/// A line path from `start_m` on the upper elbow.
pub fn line_path(start_m: [f64; 2], direction: [f64; 2], length_m: f64, speed_m_s: f64, accel_m_s2: f64) -> PathParams {
    let path = PathSpec::line(Cartesian::from(start_m), Cartesian::from(direction), length_m, Elbow::Up);
    PathParams { path, speed_m_s, accel_m_s2 }
}

/// Resets a latched fault as soon as its controlled stop has ended (until then a reset is
/// refused).
pub fn reset_after_the_stop(c: &mut Client) {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        match c.request(&Reset {}) {
            Ok(_) => return,
            Err(ClientError::Refused(e)) if e.message.contains("stop to end") && Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(e) => panic!("reset: {e}"),
        }
    }
}

/// The control loop on the shipped simulated-arm configuration over the in-memory bus, its
/// drives brought up on the embedded simulated arm, for tests that run its cycles themselves.
pub fn control_bench() -> (Config, MemoryBus, EmbeddedSim, ControlLoop<MemoryEndpoint>) {
    control_bench_with(|_| {})
}

/// [`control_bench`] on the configuration as `edit` changes it.
pub fn control_bench_with(
    edit: impl FnOnce(&mut Config),
) -> (Config, MemoryBus, EmbeddedSim, ControlLoop<MemoryEndpoint>) {
    let mut config = lockstep_sim_config();
    edit(&mut config);
    let bus = MemoryBus::new();
    let sim = EmbeddedSim::start(&config, &bus).unwrap();
    let control = control_loop(&config, bus.endpoint()).unwrap();
    (config, bus, sim, control)
}

/// The control loop's queues and the test's ends of them (the planner is the test's thread).
pub struct TestQueues {
    pub queues: Queues,
    pub commands: rtrb::Producer<Request>,
    pub replies: rtrb::Consumer<Reply>,
    pub telemetry: rtrb::Consumer<Telemetry>,
    pub replans: rtrb::Consumer<BrakingReplan>,
    pub brakings: rtrb::Producer<Braking>,
}

/// Queues of `capacity` slots, the telemetry's of `telemetry_capacity`.
pub fn test_queues(capacity: usize, telemetry_capacity: usize) -> TestQueues {
    let (commands, commands_out) = rtrb::RingBuffer::new(capacity);
    let (replies_in, replies) = rtrb::RingBuffer::new(capacity);
    let (telemetry_in, telemetry) = rtrb::RingBuffer::new(telemetry_capacity);
    let (replans_in, replans) = rtrb::RingBuffer::new(1);
    let (brakings, brakings_out) = rtrb::RingBuffer::new(1);
    let queues = Queues {
        commands: commands_out,
        replies: replies_in,
        telemetry: telemetry_in,
        replans: replans_in,
        brakings: brakings_out,
        planner: std::thread::current(),
    };
    TestQueues { queues, commands, replies, telemetry, replans, brakings }
}
