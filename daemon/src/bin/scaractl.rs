//! `scaractl`: drives the scarad daemon through its control socket (JSON lines, see
//! `scarad::protocol`), and plots its telemetry recordings.

use anyhow::Context;
use clap::Parser;
use scarad::client::{Client, ClientError};
use scarad::ctl_cli::{usage_error, Cli, Command, IdentifyArgs, Jog, PlotArgs, RecordAction, RunArgs, SdoAction, Wait};
use scarad::identify::IdentifyReport;
use scarad::live::{self, Live};
use scarad::protocol::{
    self, ArmState, BusStatus, Disable, Done, EStop, Enable, ErrorObject, GetStatus, Home, IdentifyParams, JogParams,
    LatencySummary, LineParams, Method, MoveParams, PathParams, PlanIdentify, ProgramState, RecordParams, Reset,
    RunParams, SdoReadParams, SdoWriteParams, SetModeParams, Status, Stop, SubscribeParams, Telemetry, ZeroParams,
};
use scarad::recording::{LineMotion, Signal, Span};
use scarad_config::{ArmSection, PathFile, Scenario};
use scarad_control::identify::MeasurementChain;
use scarad_drivers::cia402::DriveState;
use serde::Serialize;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Where the daemon listens unless `--socket` or `SCARAD_SOCKET` says otherwise.
const DEFAULT_SOCKET: &str = "/run/scarad/scarad.sock";
/// How often a waiting command asks for the status.
const POLL: Duration = Duration::from_millis(10);

/// Why scaractl did not finish its job.
enum Failure {
    /// No daemon at the socket, or it went away.
    Connection { socket: PathBuf, error: std::io::Error },
    /// The daemon refused a request.
    Refused { method: String, error: ErrorObject },
    /// Ctrl-C (or SIGTERM) while waiting: the arm was sent `stop`.
    Interrupted,
    /// Standard output was closed (`scaractl watch | head`): nothing left to do.
    StdoutClosed,
    /// Anything else.
    Other(anyhow::Error),
}

impl From<anyhow::Error> for Failure {
    fn from(e: anyhow::Error) -> Self {
        Failure::Other(e)
    }
}

impl Failure {
    fn report(self, json: bool) -> ExitCode {
        match self {
            Failure::Connection { socket, error } => {
                eprintln!("scaractl: cannot talk to scarad at {}: {error}", socket.display());
                if error.kind() == std::io::ErrorKind::PermissionDenied {
                    eprintln!(
                        "  The socket is for root and group scarad: `usermod -aG scarad $USER`, then log in again."
                    );
                } else {
                    eprintln!(
                        "  Is the daemon running? See `systemctl status scarad`, or give its socket with \
                         --socket PATH (or SCARAD_SOCKET)."
                    );
                }
                ExitCode::from(2)
            }
            Failure::Refused { method, error } => {
                if json {
                    let _ = say(format!("{:#}", json!(error)));
                }
                eprintln!("scaractl: {method}: {}", error.message);
                ExitCode::from(1)
            }
            Failure::Interrupted => {
                eprintln!("scaractl: interrupted: sent `stop`, the arm is coming to rest");
                ExitCode::from(130)
            }
            Failure::StdoutClosed => ExitCode::SUCCESS,
            Failure::Other(e) => {
                eprintln!("scaractl: {}", scarad::error_text::one_line(&e));
                ExitCode::from(1)
            }
        }
    }
}

/// Prints a line on standard output.
fn say(text: impl std::fmt::Display) -> Result<(), Failure> {
    use std::io::Write;
    writeln!(std::io::stdout().lock(), "{text}").map_err(|e| match e.kind() {
        std::io::ErrorKind::BrokenPipe => Failure::StdoutClosed,
        _ => Failure::Other(e.into()),
    })
}

/// Ctrl-C and SIGTERM while a motion runs: noted, so that the arm is stopped before scaractl
/// exits. A second one ends scaractl at once.
mod interrupt {
    use std::sync::atomic::{AtomicBool, Ordering};

    static REQUESTED: AtomicBool = AtomicBool::new(false);

    extern "C" fn note(_: libc::c_int) {
        REQUESTED.store(true, Ordering::SeqCst);
    }

    /// From now on, note the first SIGINT or SIGTERM instead of dying of it.
    pub fn catch() {
        let handler: extern "C" fn(libc::c_int) = note;
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe; the
        // sigaction struct is fully initialised (zeroed, then the fields set).
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = handler as libc::sighandler_t;
            action.sa_flags = libc::SA_RESETHAND | libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            for signal in [libc::SIGINT, libc::SIGTERM] {
                libc::sigaction(signal, &action, std::ptr::null_mut());
            }
        }
    }

    /// Whether one came.
    pub fn requested() -> bool {
        REQUESTED.load(Ordering::SeqCst)
    }

    /// Whether one came, forgetting it.
    pub fn take() -> bool {
        REQUESTED.swap(false, Ordering::SeqCst)
    }
}

/// A status document, as sent and as read.
struct Snapshot {
    document: Value,
    status: Status,
}

impl Snapshot {
    fn state(&self) -> Option<ArmState> {
        self.status.telemetry.as_ref().map(|t| t.state)
    }

    fn state_name(&self) -> &'static str {
        self.state().map_or("unknown", ArmState::name)
    }

    fn cycle(&self) -> u64 {
        self.status.telemetry.as_ref().map_or(0, |t| t.cycle)
    }
}

/// Joint angles as scaractl prints them: degrees, or radians with `--rad`.
mod angles {
    use std::sync::atomic::{AtomicBool, Ordering};

    static RADIANS: AtomicBool = AtomicBool::new(false);

    /// Print in radians from now on (`--rad`).
    pub fn use_radians() {
        RADIANS.store(true, Ordering::Relaxed);
    }

    /// `q` (rad) in the unit in use, with it.
    pub fn angle(q: f64) -> String {
        if RADIANS.load(Ordering::Relaxed) {
            format!("{q:.4} rad")
        } else {
            format!("{:.2}°", q.to_degrees())
        }
    }

    /// Both joints' angles.
    pub fn joints(q: [f64; 2]) -> String {
        format!("q1 {}, q2 {}", angle(q[0]), angle(q[1]))
    }
}

fn position(t: &Telemetry) -> String {
    format!("x {:.4} m, y {:.4} m ({})", t.tip_m[0], t.tip_m[1], angles::joints(t.q_rad))
}

fn latency(l: &Option<LatencySummary>) -> String {
    l.as_ref().map_or("no samples yet".into(), |l| {
        format!(
            "min {:.1}  mean {:.1}  p50 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1} µs ({} cycles)",
            l.min_us, l.mean_us, l.p50_us, l.p99_us, l.p999_us, l.max_us, l.samples
        )
    })
}

fn bus(b: &BusStatus) -> String {
    let measured = match (b.measured_bits_per_cycle, b.measured_load_percent) {
        (Some(bits), Some(load)) => format!("measured {bits:.1} bit/cycle, {load:.1} %"),
        _ => "measured: no cycles yet".into(),
    };
    format!(
        "expected {:.1} bit/cycle, {:.1} % of {} kbit/s; {measured}; frame set fits up to {:.0} Hz",
        b.expected_bits_per_cycle,
        b.expected_load_percent,
        b.bitrate_bit_s / 1000,
        b.max_cycle_rate_hz
    )
}

/// The `status` text.
fn describe(s: &Status) -> String {
    let Some(t) = &s.telemetry else { return "the control thread has not reported yet".into() };
    let drive = |j: usize| t.drive_state[j].map_or("silent", DriveState::name);
    [
        format!("state      {}", t.state),
        format!("fault      {}", s.fault_text.as_deref().unwrap_or("none")),
        format!("mode       {}", t.mode),
        format!("motion     {}", t.motion.name()),
        format!("joints     {}", angles::joints(t.q_rad)),
        format!("tip        x {:.4} m, y {:.4} m", t.tip_m[0], t.tip_m[1]),
        format!("drives     joint 1 {}, joint 2 {}", drive(0), drive(1)),
        format!("encoders   joint 1 {}; joint 2 {}", encoder(s, 0), encoder(s, 1)),
        format!("cycle      {} (t = {:.3} s)", t.cycle, t.t_s),
        format!("overruns   {} (telemetry records dropped: {})", s.overruns, t.telemetry_drops),
        format!("latency    {}", latency(&s.latency)),
        format!("compute    {}", latency(&s.compute)),
        format!("work       {}", latency(&s.work)),
        format!("bus        {}", bus(&s.bus)),
        format!("recording  {}", s.recording.as_deref().unwrap_or("off")),
    ]
    .join("\n")
}

/// A joint's encoder: its count, the zero in use and where it comes from, a zero taught for
/// the next start.
fn encoder(s: &Status, j: usize) -> String {
    let counts = s.telemetry.as_ref().and_then(|t| t.position_counts[j]).map_or("-".into(), |c| c.to_string());
    let zero = &s.zero[j];
    let source = if zero.taught { "taught" } else { "configured" };
    let next = zero.next_start_offset_counts.map_or(String::new(), |n| format!("; {n} from the next start"));
    format!("{counts} counts (zero {} {source}{next})", zero.offset_counts)
}

/// One `watch` line.
fn summary(s: &Status) -> String {
    let Some(t) = &s.telemetry else { return "the control thread has not reported yet".into() };
    let p99 = s.latency.as_ref().map_or(String::new(), |l| format!("  p99 {:.0} µs", l.p99_us));
    let fault = s.fault_text.as_ref().map_or(String::new(), |f| format!("  FAULT {f}"));
    let recording = if s.recording.is_some() { "  rec" } else { "" };
    format!(
        "{:10.3} s  {:<9} {:<8} {:<10} q {:>10} {:>10}  tip {:7.4} {:7.4} m{p99}  overruns {}{fault}{recording}",
        t.t_s,
        t.state.name(),
        t.mode.name(),
        t.motion.name(),
        angles::angle(t.q_rad[0]),
        angles::angle(t.q_rad[1]),
        t.tip_m[0],
        t.tip_m[1],
        s.overruns
    )
}

/// How close to its path a motion kept the tip, `max_deviation_m` at most.
fn within_the_path(max_deviation_m: f64) -> String {
    format!("the tip within {:.3} mm of the path", max_deviation_m * 1e3)
}

/// How many of each signal's last values `watch --signals` draws as a sparkline.
const SPARK_SAMPLES: usize = 60;

/// `values` as a line of block characters, lowest to highest of them.
fn sparkline(values: &std::collections::VecDeque<f64>) -> String {
    const BLOCKS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];
    let (low, high) = values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| (l.min(*v), h.max(*v)));
    let span = high - low;
    values
        .iter()
        .map(|v| if span > 0.0 { BLOCKS[(((v - low) / span) * 7.0).round() as usize] } else { BLOCKS[0] })
        .collect()
}

/// What a command waits for once the daemon accepted it.
struct Settle {
    /// States that mean it is done.
    done: &'static [ArmState],
    /// States on the way there.
    pending: &'static [ArmState],
    /// How long it may take (none: as long as a motion lasts).
    limit: Option<Duration>,
}

const MOTION: Settle =
    Settle { done: &[ArmState::Holding], pending: &[ArmState::Moving, ArmState::Stopping], limit: None };

/// A command answered by a state change.
struct Simple<M> {
    request: M,
    settle: Settle,
    done: &'static str,
}

const ENABLE: Simple<Enable> = Simple {
    request: Enable {},
    settle: Settle { done: &[ArmState::Holding], pending: &[ArmState::Enabling], limit: Some(Duration::from_secs(10)) },
    done: "enabled: the arm is holding",
};
const DISABLE: Simple<Disable> = Simple {
    request: Disable {},
    // A moving arm stops under control first; the brakes close before the torque goes off. A
    // latched fault stays latched.
    settle: Settle {
        done: &[ArmState::Disabled, ArmState::Fault, ArmState::EStop],
        pending: &[ArmState::Moving, ArmState::Jogging, ArmState::Stopping, ArmState::Disabling],
        limit: Some(Duration::from_secs(5)),
    },
    done: "disabled: torque off",
};
const STOP: Simple<Stop> = Simple {
    request: Stop {},
    settle: Settle {
        done: &[ArmState::Holding, ArmState::Disabled],
        pending: &[ArmState::Moving, ArmState::Jogging, ArmState::Stopping],
        limit: Some(Duration::from_secs(10)),
    },
    done: "stopped: the arm is at rest",
};
const ESTOP: Simple<EStop> = Simple {
    request: EStop {},
    settle: Settle { done: &[ArmState::EStop], pending: &[], limit: Some(Duration::from_secs(5)) },
    done: "emergency stop: torque off, latched until `scaractl reset`",
};
/// Two joints' homing, each at most `MAX_HOMING_TIMEOUT_S`.
const HOMING: Settle = Settle {
    done: &[ArmState::Disabled, ArmState::Fault, ArmState::EStop],
    pending: &[ArmState::Homing],
    // Both joints at their longest homing, and the mode changes around them.
    limit: Some(Duration::from_secs(2 * scarad::config::MAX_HOMING_TIMEOUT_S as u64 + 10)),
};

const RESET: Simple<Reset> = Simple {
    request: Reset {},
    // Disabled after a category-0 stop; still holding after a category-1 stop that holds.
    settle: Settle {
        done: &[ArmState::Disabled, ArmState::Holding],
        pending: &[],
        limit: Some(Duration::from_secs(5)),
    },
    done: "reset: the fault is cleared (`scaractl enable` if the arm is disabled)",
};

/// A connection to the daemon.
struct Session {
    client: Client,
    socket: PathBuf,
    json: bool,
}

impl Session {
    fn connect(socket: PathBuf, json: bool) -> Result<Session, Failure> {
        match Client::connect(&socket) {
            Ok(client) => Ok(Session { client, socket, json }),
            Err(error) => Err(Failure::Connection { socket, error }),
        }
    }

    fn failure(&self, method: &str, error: ClientError) -> Failure {
        match error {
            ClientError::Io(error) => Failure::Connection { socket: self.socket.clone(), error },
            ClientError::Refused(error) => Failure::Refused { method: method.into(), error },
            e @ ClientError::Malformed(_) => Failure::Other(e.into()),
        }
    }

    fn request<M: Method>(&mut self, params: &M) -> Result<M::Reply, Failure> {
        self.client.request(params).map_err(|e| self.failure(M::NAME, e))
    }

    /// A request's reply as the daemon wrote it, and read.
    fn request_document<M: Method>(&mut self, params: &M) -> Result<(Value, M::Reply), Failure> {
        self.client.request_document(params).map_err(|e| self.failure(M::NAME, e))
    }

    fn status(&mut self) -> Result<Snapshot, Failure> {
        let (document, status) = self.request_document(&GetStatus {})?;
        Ok(Snapshot { document, status })
    }

    /// Prints `text`, or with `--json` the JSON of `document`.
    fn show(&self, document: &impl Serialize, text: impl std::fmt::Display) -> Result<(), Failure> {
        if self.json {
            let value = serde_json::to_value(document).context("the reply as JSON")?;
            say(format!("{value:#}"))
        } else {
            say(text)
        }
    }

    /// Waits for a state of `settle.done`, in a cycle after the request was answered (the
    /// status may still show the cycle before it).
    fn settle(&mut self, settle: &Settle) -> Result<Snapshot, Failure> {
        self.settle_showing(settle, |_| {})
    }

    /// [`Session::settle`], showing each status on the way.
    fn settle_showing(&mut self, settle: &Settle, mut show: impl FnMut(&Snapshot)) -> Result<Snapshot, Failure> {
        let answered = self.status()?.cycle();
        let deadline = settle.limit.map(|limit| Instant::now() + limit);
        loop {
            let s = self.status()?;
            show(&s);
            if s.cycle() > answered {
                if s.state().is_some_and(|state| settle.done.contains(&state)) {
                    return Ok(s);
                }
                if !s.state().is_some_and(|state| settle.pending.contains(&state)) {
                    return Err(unexpected(&s));
                }
            }
            if interrupt::requested() {
                self.request(&Stop {})?;
                return Err(Failure::Interrupted);
            }
            if deadline.is_some_and(|d| Instant::now() > d) {
                return Err(anyhow::anyhow!(
                    "the arm is still {} after {:?}; `scaractl status` shows what it does",
                    s.state_name(),
                    settle.limit.unwrap_or_default()
                )
                .into());
            }
            std::thread::sleep(POLL);
        }
    }

    fn simple<M: Method<Reply = Done>>(&mut self, command: &Simple<M>) -> Result<(), Failure> {
        self.request(&command.request)?;
        let s = self.settle(&command.settle)?;
        self.show(&s.document, command.done)
    }

    /// Sends a motion and, unless `--no-wait`, waits until the arm holds again.
    fn motion<M: Method<Reply = Done>>(&mut self, params: &M, wait: &Wait) -> Result<(), Failure> {
        if wait.no_wait {
            let done = self.request(params)?;
            return self.show(&done, format!("{}: started; `scaractl watch` to follow it", M::NAME));
        }
        interrupt::catch();
        self.request(params)?;
        // A path motion's status follows it; a joint move or a jog shows where the joints are.
        let along_a_path = matches!(M::NAME, PathParams::NAME | LineParams::NAME);
        let live = if along_a_path { Live::bar(M::NAME, self.json) } else { Live::spinner(M::NAME, self.json) };
        let s = self.settle_showing(&MOTION, |s| match (along_a_path, &s.status.path, &s.status.telemetry) {
            (true, Some(p), _) => {
                let (fraction, text) = live::path_line(p);
                live.show(fraction, text);
            }
            (_, _, Some(t)) => live.say(format!("at {}", position(t))),
            _ => {}
        })?;
        drop(live);
        match (along_a_path, s.status.path) {
            (true, Some(p)) => self.arrived(&format!("{}: done, {}", M::NAME, within_the_path(p.max_deviation_m)), &s),
            _ => self.arrived(&format!("{}: done", M::NAME), &s),
        }
    }

    fn arrived(&self, what: &str, s: &Snapshot) -> Result<(), Failure> {
        let at = s.status.telemetry.as_ref().map_or(String::new(), position);
        self.show(&s.document, format!("{what}, holding at {at}"))
    }

    /// `run`: a G-code program, checked by the daemon, then followed to its end.
    fn run_program(&mut self, args: &RunArgs) -> Result<(), Failure> {
        let file = args.file.display();
        let text = std::fs::read_to_string(&args.file).with_context(|| format!("reading {file}"))?;
        let name = args.file.file_name().map_or_else(|| file.to_string(), |n| n.to_string_lossy().into_owned());
        let params = RunParams {
            name: name.clone(),
            program: text,
            rapid_speed_m_s: args.rapid_speed,
            accel_m_s2: args.accel,
            check_only: args.check,
        };
        // The request is one line of at most MAX_LINE_BYTES, its envelope included.
        let bytes = serde_json::to_string(&params).context("the program as JSON")?.len();
        let room = protocol::Request::MAX_LINE_BYTES - 256;
        if bytes > room {
            return Err(anyhow::anyhow!(
                "{file}: the program is {bytes} bytes as JSON; the daemon takes at most {room} in one request: split it"
            )
            .into());
        }
        interrupt::catch();
        let plan = self.request(&params)?;
        let summary = format!(
            "{} steps ({} motions from rest to rest), {:.3} m, {:.1} s of dwell",
            plan.steps, plan.motions, plan.length_m, plan.dwell_s
        );
        if args.check {
            return self.show(&plan, format!("{name}: checked: {summary}; nothing moved"));
        }
        if !self.json {
            say(format!("{name}: {summary}: running"))?;
        }
        let live = Live::bar(&name, self.json);
        let s = loop {
            let s = self.status()?;
            match &s.status.program {
                Some(p) if p.state == ProgramState::Running => {
                    let (fraction, text) = live::program_line(p, &s.status);
                    live.show(fraction, text);
                }
                Some(_) => break s,
                None => return Err(anyhow::anyhow!("the daemon shows no program after starting one").into()),
            }
            if interrupt::requested() {
                self.request(&Stop {})?;
                return Err(Failure::Interrupted);
            }
            std::thread::sleep(POLL);
        };
        drop(live);
        let p = s.status.program.as_ref().expect("matched above");
        match p.state {
            ProgramState::Completed => {
                self.arrived(&format!("{name}: completed, {}", within_the_path(p.max_deviation_m)), &s)
            }
            _ => Err(anyhow::anyhow!("{name}: {}", p.message.as_deref().unwrap_or("ended early")).into()),
        }
    }

    fn watch(&mut self, rate: f64) -> Result<(), Failure> {
        let (mut document, mut status) = self.request_document(&SubscribeParams { rate_hz: rate })?;
        loop {
            say(if self.json { document.to_string() } else { summary(&status) })?;
            let next = self.client.next_document::<SubscribeParams>();
            (document, status) = next.map_err(|e| self.failure(SubscribeParams::NAME, e))?;
        }
    }

    /// `watch --signals`: a line of values per update; on a terminal (without `--json`), a
    /// block redrawn in place with a sparkline of each signal's last [`SPARK_SAMPLES`] values.
    fn watch_signals(&mut self, rate: f64, signals: &[Signal]) -> Result<(), Failure> {
        use std::io::IsTerminal;
        let redraw = !self.json && std::io::stdout().is_terminal();
        let mut history: Vec<std::collections::VecDeque<f64>> = vec![Default::default(); signals.len()];
        let mut status = self.request(&SubscribeParams { rate_hz: rate })?;
        let mut drawn = false;
        loop {
            if let Some(t) = status.telemetry.as_ref() {
                let values = Signal::values(signals, t);
                let shown = |v: &Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.4}"));
                if self.json {
                    let row: serde_json::Map<String, Value> =
                        signals.iter().zip(&values).map(|(s, v)| (s.name().to_string(), json!(v))).collect();
                    say(json!({ "t_s": t.t_s, "signals": row }))?;
                } else if redraw {
                    for (h, v) in history.iter_mut().zip(&values) {
                        h.extend(*v);
                        while h.len() > SPARK_SAMPLES {
                            h.pop_front();
                        }
                    }
                    let mut block = if drawn { format!("\x1b[{}A", signals.len() + 1) } else { String::new() };
                    block.push_str(&format!("\x1b[2Kt = {:.3} s, {}\n", t.t_s, t.state));
                    for ((s, v), h) in signals.iter().zip(&values).zip(&history) {
                        block.push_str(&format!(
                            "\x1b[2K{:<10} {:>12} {:<4} {}\n",
                            s.name(),
                            shown(v),
                            s.unit(),
                            sparkline(h)
                        ));
                    }
                    print!("{block}");
                    drawn = true;
                } else {
                    let fields: Vec<String> = signals
                        .iter()
                        .zip(&values)
                        .map(|(s, v)| format!("{} {} {}", s.name(), shown(v), s.unit()))
                        .collect();
                    say(format!("t {:.3} s  {}", t.t_s, fields.join("  ")))?;
                }
            }
            let next = self.client.next_document::<SubscribeParams>();
            (_, status) = next.map_err(|e| self.failure(SubscribeParams::NAME, e))?;
        }
    }

    fn jog(&mut self, jog: Jog) -> Result<(), Failure> {
        match jog {
            Jog::Continuous { space, velocity, lease_ms, duration, recover } => {
                let recover = recover.then_some(true);
                let params =
                    JogParams { space, velocity: Some(velocity), lease_ms: Some(lease_ms), increment: None, recover };
                self.jog_continuously(&params, lease_ms, duration)
            }
            Jog::Step { space, increment, wait } => {
                let params =
                    JogParams { space, velocity: None, lease_ms: None, increment: Some(increment), recover: None };
                self.motion(&params, &wait)
            }
        }
    }

    /// Renews the jog's lease every third of it until `duration` or Ctrl-C, then stops.
    fn jog_continuously(
        &mut self,
        params: &JogParams,
        lease_ms: u64,
        duration: Option<Duration>,
    ) -> Result<(), Failure> {
        interrupt::catch();
        let end = duration.and_then(|d| Instant::now().checked_add(d));
        let renew = Duration::from_millis(lease_ms) / 3;
        let mut renew_at = Instant::now();
        // Ctrl-C is the normal end of an open-ended jog: taken here, not by `settle`.
        while !interrupt::take() && end.is_none_or(|end| Instant::now() < end) {
            if Instant::now() >= renew_at {
                self.request(params)?;
                renew_at = Instant::now() + renew;
            }
            std::thread::sleep(POLL);
        }
        self.request(&Stop {})?;
        let s = self.settle(&STOP.settle)?;
        self.arrived("jog: done", &s)
    }

    fn sdo(&mut self, action: SdoAction) -> Result<(), Failure> {
        match action {
            SdoAction::Read { node, index, sub } => {
                let v = self.request(&SdoReadParams { node, index, sub })?;
                let shown = match (&v.value, &v.text) {
                    (Some(n), _) => format!("{n} ({n:#x})"),
                    (None, Some(text)) => format!("{text:?}"),
                    (None, None) => format!("bytes {}", v.bytes),
                };
                let data_type = v.data_type.as_deref().map_or(String::new(), |t| format!(" {t}"));
                self.show(&v, format!("node {node} {index:#06x}:{sub:02x}{data_type} = {shown}"))
            }
            SdoAction::Write { node, index, sub, value, data_type } => {
                let done = self.request(&SdoWriteParams { node, index, sub, value, data_type })?;
                self.show(&done, format!("node {node} {index:#06x}:{sub:02x} = {value}: written"))
            }
        }
    }

    /// `home`: until the drives have homed their joints; Ctrl-C stops the homing.
    fn home(&mut self) -> Result<(), Failure> {
        interrupt::catch();
        self.request(&Home {})?;
        let live = Live::spinner("home", self.json);
        let s = self.settle_showing(&HOMING, |s| {
            if let Some(t) = &s.status.telemetry {
                let homed = t.homed.map(|h| match h {
                    Some(true) => "homed",
                    Some(false) => "not homed",
                    None => "absolute",
                });
                live.say(format!("{}; joint 1 {}, joint 2 {}", angles::joints(t.q_rad), homed[0], homed[1]));
            }
        })?;
        drop(live);
        let Some(t) = s.status.telemetry.as_ref().filter(|t| t.state == ArmState::Disabled) else {
            return Err(unexpected(&s));
        };
        if t.homed.contains(&Some(false)) {
            return Err(anyhow::anyhow!("the homing was stopped before every joint was homed").into());
        }
        self.show(&s.document, format!("homed: {} (`scaractl enable` next)", angles::joints(t.q_rad)))
    }

    fn record(&mut self, action: RecordAction) -> Result<(), Failure> {
        match action {
            RecordAction::Start { name, duration, decimate } => {
                let params =
                    RecordParams { action: protocol::RecordAction::Start, name, duration_s: duration, decimate };
                let recording = self.request(&params)?;
                let file = recording.file.display();
                self.show(&recording, format!("recording to {file}; `scaractl record stop` ends it"))
            }
            RecordAction::Stop => {
                let stop = RecordParams::stop();
                let recording = self.request(&stop)?;
                let (file, rows) = (recording.file.display(), recording.rows.map_or("?".into(), |r| r.to_string()));
                self.show(&recording, format!("wrote {file} ({rows} rows)"))
            }
        }
    }
}

fn unexpected(s: &Snapshot) -> Failure {
    let hint = match s.state() {
        Some(ArmState::Fault | ArmState::EStop) => "; `scaractl reset`, then `scaractl enable`",
        Some(ArmState::Disabled) => " (disabled by another client?)",
        _ => "",
    };
    let fault = s.status.fault_text.as_ref().map_or(String::new(), |f| format!(": {f}"));
    anyhow::anyhow!("the arm is {}{fault}{hint}", s.state_name()).into()
}

/// `plot --signals`: time plots of the signals named, in `--out`/signals.svg.
fn plot_signals(args: &PlotArgs, names: &[String], json: bool) -> Result<(), Failure> {
    let signals = scarad::recording::read_signals(&args.recording, names)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let file = args.out.join("signals.svg");
    let title = args.recording.file_name().map_or(String::new(), |n| n.to_string_lossy().into_owned());
    scarad_record::write_time_plot(&file, &title, &signals)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", file.display()))?;
    let rows = signals.first().map_or(0, |s| s.points.len());
    let shown = serde_json::json!({ "file": file, "signals": names, "samples": rows });
    if json {
        return say(format!("{shown:#}"));
    }
    say(format!("wrote {} ({} over {rows} samples)", file.display(), names.join(", ")))
}

/// `plot`: the recording's run, its metrics on standard output and its SVG plots in `--out`.
fn plot(args: &PlotArgs, json: bool) -> Result<(), Failure> {
    if args.out.is_file() || args.out.extension().is_some_and(|e| e == "svg") {
        return Err(anyhow::anyhow!(
            "--out {} must be a directory: plot writes several SVG files into it (e.g. --out plots)",
            args.out.display()
        )
        .into());
    }
    if let Some(names) = &args.signals {
        return plot_signals(args, names, json);
    }
    let (run, line, limits) = match &args.path {
        Some(file) => {
            let scenario = Scenario::load(file).map_err(anyhow::Error::from)?;
            let motion = LineMotion::read(&args.recording, Span::Seconds(scenario.run.duration_s))?;
            let line = scenario.path();
            (
                motion.run(&line, &scenario.arm_model().kinematics(), motion.period_s()?),
                line,
                scenario.arm.amplifier_limit_nm,
            )
        }
        None => {
            let motion = LineMotion::read(&args.recording, Span::Motion)?;
            let context = || args.recording.display().to_string();
            let line = motion.reference_line().with_context(context)?;
            let kinematics = motion.kinematics().with_context(context)?;
            (
                motion.run(&line, &kinematics, motion.period_s().with_context(context)?),
                line,
                ArmSection::default().amplifier_limit_nm,
            )
        }
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    scarad_record::write_run_plots(
        &args.out,
        &line,
        args.torque_limit_nm.unwrap_or(limits),
        std::slice::from_ref(&run),
    )
    .map_err(|e| anyhow::anyhow!("writing plots into {}: {e}", args.out.display()))?;
    if json {
        return say(scarad_record::metrics_json(std::slice::from_ref(&run)).context("the metrics as JSON")?);
    }
    say(scarad_record::metrics_table(std::slice::from_ref(&run)).trim_end())?;
    say(format!("wrote the {} run's SVG plots to {}", run.mode, args.out.display()))
}

/// `identify`: run one through the daemon (or analyse a recording of one), print the fit, and
/// with `--out` and `--write-config` write the plot, the data and the configuration.
fn identify(args: &IdentifyArgs, socket: PathBuf, json: bool, rad: bool) -> Result<(), Failure> {
    let joint = usize::from(args.joint - 1);
    let report = match &args.from_csv {
        Some(file) => {
            let (samples, period_s) = scarad::recording::read_identification(file, joint)?;
            let chain = MeasurementChain { sample_period_s: period_s, delay_samples: args.delay_cycles };
            let band = args.band.unwrap_or(scarad::requests::DEFAULT_BAND_HZ);
            IdentifyReport::analyse(joint, &samples, band, &chain)
                .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?
        }
        None => {
            let mut session = Session::connect(socket.clone(), json)?;
            if let Some(at) = args.at {
                session.motion(&joint_target(at, rad), &Wait { no_wait: false })?;
            }
            let params = IdentifyParams {
                joint: args.joint,
                amplitude_nm: args.amplitude,
                band_hz: args.band,
                duration_s: args.duration,
            };
            // What it will do, before it moves.
            let plan = session.request(&PlanIdentify(params))?;
            if !json {
                say(format!(
                    "identify joint {}: {:.1}..{:.1} Hz for {:.2} s, peak torque {:.2} N m, excursion at most {} \
                     (it ends early outside {}..{}): running",
                    plan.joint,
                    plan.band_hz[0],
                    plan.band_hz[1],
                    plan.duration_s,
                    plan.peak_torque_nm,
                    angles::angle(plan.excursion_bound_deg.to_radians()),
                    angles::angle(plan.allowed_deg[0].to_radians()),
                    angles::angle(plan.allowed_deg[1].to_radians())
                ))?;
            }
            // The run blocks its connection; Ctrl-C meanwhile stops it through another.
            interrupt::catch();
            let mut runner = Session::connect(socket, json)?;
            let started_s = session.status()?.status.telemetry.map_or(0.0, |t| t.t_s);
            let run = std::thread::spawn(move || runner.request(&params));
            let live = Live::bar(&format!("identify joint {}", plan.joint), json);
            let mut stopped = false;
            while !run.is_finished() {
                if !stopped && interrupt::requested() {
                    session.request(&Stop {})?;
                    stopped = true;
                }
                if let Some(t) = session.status()?.status.telemetry {
                    let elapsed = t.t_s - started_s;
                    let text = format!(
                        "{elapsed:.1} of {:.1} s, q{} {}",
                        plan.duration_s,
                        plan.joint,
                        angles::angle(t.q_rad[joint])
                    );
                    live.show(elapsed / plan.duration_s, text);
                }
                std::thread::sleep(POLL);
            }
            drop(live);
            let report = run.join().map_err(|_| anyhow::anyhow!("the identify request's thread panicked"))?;
            if stopped {
                return Err(Failure::Interrupted);
            }
            report?
        }
    };
    if json {
        say(serde_json::to_string_pretty(&report).context("the report as JSON")?)?;
    } else {
        say(report.summary())?;
    }
    if let Some(dir) = &args.out {
        for file in report.write_files(dir)? {
            say(format!("wrote {}", file.display()))?;
        }
    }
    if args.write_config {
        let (old, new) = scarad::config::write_nominal_inertia(&args.config, joint, report.fit.inertia_kgm2)?;
        say(format!(
            "{}: controller.nominal_inertia_kgm2 of joint {}: {old} -> {new} kg m² (restart scarad to use it)",
            args.config.display(),
            args.joint
        ))?;
    }
    Ok(())
}

/// A move to joint angles `q`, in degrees unless `rad`.
fn joint_target(q: [f64; 2], rad: bool) -> MoveParams {
    if rad {
        MoveParams { joint: Some(q), ..MoveParams::default() }
    } else {
        MoveParams { joint_deg: Some(q), ..MoveParams::default() }
    }
}

fn socket(cli: &Cli) -> PathBuf {
    cli.socket
        .clone()
        .or_else(|| std::env::var_os("SCARAD_SOCKET").filter(|s| !s.is_empty()).map(PathBuf::from))
        .unwrap_or_else(|| Path::new(DEFAULT_SOCKET).into())
}

fn run(cli: Cli) -> Result<(), Failure> {
    if cli.rad {
        angles::use_radians();
    }
    let socket = socket(&cli);
    let connect = || Session::connect(socket.clone(), cli.json);
    match cli.command {
        Command::Plot(args) => plot(&args, cli.json),
        Command::Identify(args) => identify(&args, socket, cli.json, cli.rad),
        Command::Status => {
            let mut session = connect()?;
            let s = session.status()?;
            session.show(&s.document, describe(&s.status))
        }
        Command::Watch { rate, signals: None } => connect()?.watch(rate),
        Command::Watch { rate, signals: Some(names) } => {
            let signals = names.iter().map(|n| Signal::named(n)).collect::<anyhow::Result<Vec<_>>>()?;
            connect()?.watch_signals(rate, &signals)
        }
        Command::Enable => connect()?.simple(&ENABLE),
        Command::Disable => connect()?.simple(&DISABLE),
        Command::Stop => connect()?.simple(&STOP),
        Command::Estop => connect()?.simple(&ESTOP),
        Command::Reset => connect()?.simple(&RESET),
        Command::Home => connect()?.home(),
        Command::Mode { mode } => {
            let mut session = connect()?;
            let done = session.request(&SetModeParams { mode })?;
            session.show(&done, format!("controller mode: {mode}"))
        }
        Command::Jog(args) => {
            let jog = args.resolve(cli.rad).unwrap_or_else(|e| e.exit());
            connect()?.jog(jog)
        }
        Command::Move(args) => {
            let t = &args.target;
            let target = match (t.joint, t.xy) {
                (Some(q), _) => joint_target(q, cli.rad),
                (_, Some(xy)) => MoveParams { xy: Some(xy), ..MoveParams::default() },
                _ => usage_error("move", "give --joint or --xy".into()).exit(),
            };
            connect()?.motion(&MoveParams { speed_scale: args.speed_scale, ..target }, &args.wait)
        }
        Command::Line(args) => {
            let params = LineParams { to: args.to, speed_m_s: args.speed, accel_m_s2: args.accel };
            connect()?.motion(&params, &args.wait)
        }
        Command::Path(args) => {
            let file = PathFile::load(&args.file).map_err(anyhow::Error::from)?;
            connect()?.motion(&PathParams::from(&file), &args.wait)
        }
        Command::Run(args) => connect()?.run_program(&args),
        Command::Record { action } => connect()?.record(action),
        Command::Sdo { action } => connect()?.sdo(action),
        Command::Zero { joint, at } => {
            let mut session = connect()?;
            let at_deg = if cli.rad { at.to_degrees() } else { at };
            let z = session.request(&ZeroParams { joint, at_deg })?;
            let text = format!(
                "joint {joint}: at {} the encoder reads {} counts: the zero is {} counts from the next start \
                 of scarad (now {}); kept in {}",
                angles::angle(at_deg.to_radians()),
                z.raw_counts,
                z.offset_counts,
                z.offset_counts_now,
                z.file.display()
            );
            session.show(&z, text)
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let json = cli.json;
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(failure) => failure.report(json),
    }
}
