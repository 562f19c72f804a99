//! The daemon: brings the drives up, runs the control thread, serves the control socket,
//! talks to systemd, and shuts down cleanly on SIGTERM and the other stopping signals
//! (`STOPPING`: motion stopped, drives disabled, the recording closed).

use crate::config::{BusKind, Config, Pacing};
use crate::control_loop::{ControlLoop, Queues, Supervision};
use crate::messages::Telemetry;
use crate::planner::spawn_planner;
use crate::realtime::make_current_thread_realtime;
use crate::recording::RecordingDirectory;
use crate::server::{self, Shared};
use crate::status::BusBudget;
use crate::supervisor::SupervisorConfig;
use crate::zero::{self, TaughtZeros};
use anyhow::{bail, Context};
use scarad_control::{Controller, JointVector};
use scarad_drivers::bus::{CanBus, SocketCanBus};
use scarad_drivers::canopen::sdo::SdoClient;
use scarad_drivers::canopen::NodeId;
use scarad_drivers::cia402::HoldingBrake;
use scarad_drivers::{Master, MasterConfig};
use sd_notify::NotifyState;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How often the main thread takes the control thread's telemetry and replies: often enough
/// that a command's answer is not noticeably late, seldom enough that an idle daemon's main
/// thread sleeps.
const PUMP_PERIOD: Duration = Duration::from_millis(10);

/// The TPDO deadline under lockstep pacing and on the embedded simulated arm: only a silent
/// simulated drive misses it, so it is
/// long enough that a simulator stalled by its machine (a one-CPU User-Mode Linux under load
/// stalled 150 ms, three 50 ms cycles, and faulted a disabled arm) is not taken for one.
const LOCKSTEP_TPDO_DEADLINE: Duration = Duration::from_millis(200);
/// The drives must reach Operation Enabled this soon after `enable`.
const ENABLE_TIMEOUT: Duration = Duration::from_secs(2);
/// Both drives must report Operation Enabled this many cycles in a row before the arm is
/// Holding: longer than a command takes to reach a drive and its effect to come back in a
/// TPDO (RPDO applied at the next SYNC), so an earlier disable still in flight is seen.
const ENABLED_CONFIRM_CYCLES: u32 = 4;

/// Runs the daemon until `stop` is set (by a signal handler or the caller). Returns the last
/// cycle's telemetry: after a clean stop it shows the drives disabled.
pub fn run(mut config: Config, stop: Arc<AtomicBool>) -> anyhow::Result<Option<Telemetry>> {
    struct Daemon(Config, TaughtZeros, Arc<AtomicBool>);
    impl OnTheBus for Daemon {
        type Output = Option<Telemetry>;
        fn config(&self) -> &Config {
            &self.0
        }
        fn run<B: CanBus + Send + 'static>(self, bus: B) -> anyhow::Result<Option<Telemetry>> {
            run_on(self.0, self.1, bus, self.2)
        }
    }
    let zeros = zero::apply(&mut config)?;
    for j in 0..2 {
        if let Some(z) = zeros.joint(j) {
            tracing::info!(
                "joint {}: the zero taught at {}° ({} counts) is applied: the encoder reads {} counts at 0°",
                j + 1,
                z.at_deg,
                z.raw_counts,
                z.offset_counts
            );
        }
    }
    on_the_bus(Daemon(config, zeros, stop))
}

/// What runs on the bus its configuration names ([`on_the_bus`]).
pub(crate) trait OnTheBus {
    /// What it gives.
    type Output;
    /// The configuration naming the bus.
    fn config(&self) -> &Config;
    /// Runs over `bus`.
    fn run<B: CanBus + Send + 'static>(self, bus: B) -> anyhow::Result<Self::Output>;
}

/// Runs `user` over the bus its configuration names: its SocketCAN interface, or the embedded
/// simulated arm's in-memory bus with the arm running on it meanwhile.
pub(crate) fn on_the_bus<U: OnTheBus>(user: U) -> anyhow::Result<U::Output> {
    let config = user.config();
    match config.bus.kind {
        BusKind::Socketcan => {
            let interface = config.bus.interface.clone().expect("validated");
            let bus = SocketCanBus::open(&interface).map_err(|e| match open_hint(&interface, &e) {
                Some(hint) => anyhow::anyhow!("{e}: {hint}"),
                None => anyhow::Error::from(e),
            })?;
            user.run(bus)
        }
        #[cfg(feature = "sim")]
        BusKind::Sim => {
            // Lockstep's cycles follow each other at once: there both sides spin for the answer.
            let bus = match config.cycle.pacing {
                Pacing::Lockstep => scarad_drivers::bus::MemoryBus::new(),
                Pacing::Clock => scarad_drivers::bus::MemoryBus::blocking(),
            };
            let endpoint = crate::embedded_sim::ControllerEndpoint::start(config, &bus)?;
            user.run(endpoint)
        }
        #[cfg(not(feature = "sim"))]
        BusKind::Sim => bail!("this scarad was built without the embedded simulated arm (cargo feature `sim`)"),
    }
}

/// What to do about a CAN interface that would not open, for the common causes.
fn open_hint(interface: &str, error: &scarad_drivers::bus::BusError) -> Option<String> {
    let scarad_drivers::bus::BusError::Open { source, .. } = error else { return None };
    Some(match source.raw_os_error()? {
        libc::ENODEV => format!(
            "there is no interface {interface} (`ip link show` lists them): load the adapter's driver, or for a \
             virtual bus `modprobe vcan; ip link add dev {interface} type vcan`"
        ),
        libc::ENETDOWN => format!("{interface} is down: `ip link set {interface} up type can bitrate 1000000`"),
        libc::EAFNOSUPPORT => "this kernel has no SocketCAN: `modprobe can can-raw` (CONFIG_CAN)".into(),
        libc::EACCES | libc::EPERM => "permission denied: run scarad as its user from the systemd unit".into(),
        _ => return None,
    })
}

pub(crate) fn master_config(config: &Config) -> anyhow::Result<MasterConfig<2>> {
    let master_timeout = config.master_heartbeat_timeout();
    let drives = [0, 1].map(|j| config.drive_config(j));
    let [Ok(d1), Ok(d2)] = drives else { bail!("drive configuration: {drives:?}") };
    let mut m = MasterConfig::new(NodeId::new(config.drives.master_node).expect("validated"), [d1, d2]);
    m.cycle_period = config.period();
    m.sdo =
        SdoClient { timeout: Duration::from_millis(config.drives.sdo_timeout_ms), retries: config.drives.sdo_retries };
    // Three heartbeats per consumer time, so one lost frame does not trip the drives.
    m.heartbeat_period = master_timeout / 3;
    // In lockstep (simulated drives only), and with the embedded simulated drives, a drive
    // that answers the SYNCs is alive: its process (or thread) and ours stall each other on a
    // loaded machine, and a late heartbeat there is not a lost drive. A silent one is still
    // caught by its missing TPDOs.
    m.tpdo_proves_alive = simulated_timing(config);
    Ok(m)
}

/// Whether the drives' answers keep simulated time, not the wall clock's: in lockstep, and on
/// the embedded simulated arm, which steps once per SYNC whatever the pacing.
fn simulated_timing(config: &Config) -> bool {
    config.cycle.pacing == Pacing::Lockstep || config.bus.kind == BusKind::Sim
}

fn notify(states: &[NotifyState<'_>]) {
    // Outside systemd there is no socket and this does nothing.
    let _ = sd_notify::notify(states);
}

/// Brings the drives up over `bus` and builds the control loop the configuration describes.
pub fn control_loop<B: CanBus>(config: &Config, bus: B) -> anyhow::Result<ControlLoop<B>> {
    let mut control = build_control_loop(config, bus)?;
    control.bring_up()?;
    Ok(control)
}

/// The control loop the configuration describes over `bus`, its drives not yet up.
fn build_control_loop<B: CanBus>(config: &Config, bus: B) -> anyhow::Result<ControlLoop<B>> {
    let master = Master::new(bus, master_config(config)?).context("master configuration")?;

    let controller = Controller::new(config.controller_config(), JointVector::zeros()).context("controller")?;
    let limits = crate::requests::Validator::new(config);
    let (joint_min_rad, joint_max_rad) = limits.soft_limits();
    let l = &config.limits;
    let supervision = Supervision {
        joint_min_rad,
        joint_max_rad,
        following_error_rad: JointVector::from(l.following_error_rad),
        in_position_rad: JointVector::from(l.in_position_rad),
        missing_tpdo_fault_cycles: config.cycle.missing_tpdo_fault_cycles,
        error_passive_is_fault: config.faults.error_passive_is_fault,
        supervisor: supervisor_config(config, &master),
        homing_timeout: [0, 1].map(|j| config.drives.homing_of(j).map(|h| Duration::from_secs_f64(h.timeout_s))),
    };
    // In lockstep simulated time does not follow the wall clock, and the embedded simulated
    // drives answer each SYNC when their thread gets the CPU: a TPDO is late only when the
    // simulated drive is silent, so the deadline only bounds how long that takes to see.
    let tpdo_deadline = if simulated_timing(config) {
        LOCKSTEP_TPDO_DEADLINE
    } else {
        Duration::from_micros(config.cycle.tpdo_deadline_us)
    };
    Ok(ControlLoop::new(master, controller, supervision, config.period(), config.cycle.pacing, tpdo_deadline))
}

/// The state machine's timing, in cycles of the configured period.
fn supervisor_config<B: CanBus>(config: &Config, master: &Master<B, 2>) -> SupervisorConfig {
    let cycles = |d: Duration| (d.as_secs_f64() * config.cycle.rate_hz).ceil() as u64;
    // Both joints' brakes are worked together: the slower one sets the delays.
    let brakes: Vec<_> = (0..2).filter_map(|axis| master.drive_config(axis).and_then(|d| d.brake)).collect();
    let delay = |of: fn(&HoldingBrake) -> Duration| cycles(brakes.iter().map(of).max().unwrap_or_default());
    // The longest a category-1 stop brakes for: from the speed limits at the admissible
    // deceleration.
    let decel = config.admissible_decel_rad_s2();
    let braking_s = (0..2).map(|j| config.limits.joint_speed_rad_s[j] / decel[j]).fold(0.0, f64::max);
    let settle = config.settle_timeout();
    SupervisorConfig {
        enable_timeout_cycles: cycles(ENABLE_TIMEOUT),
        enabled_confirm_cycles: ENABLED_CONFIRM_CYCLES,
        brakes: !brakes.is_empty(),
        brake_engage_cycles: delay(|b| b.engage),
        brake_release_cycles: delay(|b| b.release),
        after_stop: config.faults.after_stop,
        settle_timeout_cycles: cycles(settle),
        stop_timeout_cycles: cycles(settle + Duration::from_secs_f64(braking_s)),
    }
}

fn run_on<B: CanBus + Send + 'static>(
    config: Config,
    zeros: TaughtZeros,
    bus: B,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<Option<Telemetry>> {
    // What the daemon needs of the file system is checked before the drives come up, so that
    // a wrong path fails the start with its cause and never leaves drives up unserved.
    let recordings = RecordingDirectory::open(&config.recording.directory)?;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().context("tokio runtime")?;
    let listener = {
        let _in = runtime.enter();
        server::bind(&config.socket.path)?
    };
    let _socket = SocketFile(&config.socket.path);
    let budget =
        BusBudget { bitrate: config.bus.bitrate, frames: master_config(&config)?.frame_set(), period: config.period() };

    let mut control = build_control_loop(&config, bus)?;
    // From here on every stopping signal stops the motion and disables the drives.
    let signals = {
        let _in = runtime.enter();
        Signals::new()?
    };
    let (command_tx, command_rx) = rtrb::RingBuffer::new(64);
    let (reply_tx, mut reply_rx) = rtrb::RingBuffer::new(64);
    let (telemetry_tx, mut telemetry_rx) = rtrb::RingBuffer::new(16_384);
    let (replan_tx, replan_rx) = rtrb::RingBuffer::new(1);
    let (braking_tx, braking_rx) = rtrb::RingBuffer::new(1);
    let planner = spawn_planner(*control.controller_config(), replan_rx, braking_tx, Arc::clone(&stop))?;
    let mut queues = Queues {
        commands: command_rx,
        replies: reply_tx,
        telemetry: telemetry_tx,
        replans: replan_tx,
        brakings: braking_rx,
        planner: planner.thread().clone(),
    };
    let shared = Shared::new(&config, zeros, recordings, budget, command_tx)?;

    let rt = config.realtime.clone();
    let cpu = control_cpu(&config);
    let (report_tx, report_rx) = std::sync::mpsc::channel();
    let stop_rt = Arc::clone(&stop);
    let control_thread = std::thread::Builder::new().name("control".into()).spawn(move || {
        let report = make_current_thread_realtime(rt.priority, cpu, rt.lock_memory);
        let go = report.is_complete() || !rt.required;
        // The drives come up on this thread, once it is set up: its cycles follow at once.
        let up = go.then(|| {
            notify(&[NotifyState::Status("bringing up the drives")]);
            control.bring_up()
        });
        let running = matches!(up, Some(Ok(())));
        let _ = report_tx.send((report, up));
        if running {
            drop(control.run(&mut queues, &stop_rt));
        }
    });
    let result = (|| {
        if let Err(e) = &control_thread {
            bail!("spawning the control thread: {e}");
        }
        let (report, up) = report_rx.recv().context("the control thread died during set-up")?;
        if !report.is_complete() {
            let problems = report.problems().join("; ");
            if config.realtime.required {
                bail!("real-time set-up failed and realtime.required = true: {problems}");
            }
            tracing::warn!("running without full real-time guarantees: {problems}");
        }
        match up {
            Some(Ok(())) => tracing::info!("drives {:?} up", config.drives.nodes),
            Some(Err(e)) => return Err(e),
            None => bail!("the control thread did not start"),
        }
        runtime.block_on(supervise(&config, listener, signals, &shared, &mut telemetry_rx, &mut reply_rx, &stop));
        Ok(())
    })();
    // However supervision ended, the threads stop (the control thread disabling the drives)
    // before they are joined.
    stop.store(true, Ordering::Relaxed);
    if let Ok(thread) = control_thread {
        let _ = thread.join();
    }
    let _ = planner.join();
    shared.pump(&mut telemetry_rx, &mut reply_rx);
    shared.finish_recording();
    let last = shared.latest();
    if let Some(t) = &last {
        tracing::info!("stopped; drives {:?}", t.drive_state);
    }
    result.map(|()| last)
}

/// The CPU the control thread is pinned to: `realtime.cpu`, or with the embedded simulated arm
/// the one its drives run on ([`crate::embedded_sim::shared_cpu`]).
fn control_cpu(config: &Config) -> Option<usize> {
    #[cfg(feature = "sim")]
    if config.bus.kind == BusKind::Sim {
        let cpu = crate::embedded_sim::shared_cpu(config);
        if let (Some(cpu), None) = (cpu, config.realtime.cpu) {
            tracing::info!("the control thread and the simulated drives share CPU {cpu}");
        }
        return cpu.or(config.realtime.cpu);
    }
    config.realtime.cpu
}

/// Serves the socket and pumps the control thread's telemetry and replies until `stop` is set
/// (by a signal or the caller); talks to systemd meanwhile.
async fn supervise(
    config: &Config,
    listener: tokio::net::UnixListener,
    mut signals: Signals,
    shared: &Arc<Shared>,
    telemetry_rx: &mut rtrb::Consumer<Telemetry>,
    reply_rx: &mut rtrb::Consumer<crate::messages::Reply>,
    stop: &AtomicBool,
) {
    // Served from the first telemetry on, so that every status shows the arm; clients that
    // came earlier wait in the listen backlog.
    let mut listener = Some(listener);
    let watchdog = sd_notify::watchdog_enabled().map(|timeout| timeout / 2);
    let mut last_watchdog = Instant::now();
    let mut cycles_at_watchdog = 0;
    // The telemetry queue holds 16 s of cycles; a command's reply waits for the next pump.
    let mut tick = tokio::time::interval(PUMP_PERIOD);
    let mut last_state = None;
    while !stop.load(Ordering::Relaxed) {
        tokio::select! {
            _ = tick.tick() => {}
            Some(signal) = signals.next() => {
                tracing::info!("{signal}: stopping motion and disabling the drives");
                notify(&[NotifyState::Stopping, NotifyState::Status("stopping")]);
                stop.store(true, Ordering::Relaxed);
            }
        }
        shared.pump(telemetry_rx, reply_rx);
        if let Some(listener) = listener.take_if(|_| shared.latest().is_some()) {
            tokio::spawn(server::serve(listener, Arc::clone(shared), server::Limits::default()));
            tracing::info!("control socket {}", config.socket.path.display());
            notify(&[NotifyState::Ready, NotifyState::Status("drives up; control thread running")]);
        }
        if let Some(t) = shared.latest() {
            if last_state != Some((t.state, t.fault)) {
                match t.fault {
                    Some(f) => tracing::error!("arm {}: {f}", t.state),
                    None => tracing::info!("arm {}", t.state),
                }
                notify(&[NotifyState::Status(&format!("arm {}", t.state))]);
                last_state = Some((t.state, t.fault));
            }
        }
        // The watchdog is petted only while the control thread makes progress.
        if let Some(interval) = watchdog {
            if last_watchdog.elapsed() >= interval {
                let cycles = shared.cycles_seen();
                if cycles > cycles_at_watchdog {
                    notify(&[NotifyState::Watchdog]);
                }
                cycles_at_watchdog = cycles;
                last_watchdog = Instant::now();
            }
        }
    }
}

/// The control socket's file, removed when the daemon stops (or fails to start after binding).
struct SocketFile<'a>(&'a std::path::Path);

impl Drop for SocketFile<'_> {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(self.0);
    }
}

/// The signals that stop the daemon as SIGTERM does. Each would otherwise kill it at once,
/// the drives enabled and a recording cut mid-row; SIGKILL cannot be caught, and SIGABRT (the
/// systemd watchdog's) is left to kill: the drives' bus timeouts are for that case.
const STOPPING: [(i32, &str); 6] = [
    (libc::SIGTERM, "SIGTERM"),
    (libc::SIGINT, "SIGINT"),
    (libc::SIGHUP, "SIGHUP"),
    (libc::SIGQUIT, "SIGQUIT"),
    (libc::SIGUSR1, "SIGUSR1"),
    (libc::SIGUSR2, "SIGUSR2"),
];

/// The [`STOPPING`] signals as they arrive, by name.
struct Signals(tokio::sync::mpsc::Receiver<&'static str>);

impl Signals {
    /// Installs the handlers (within the runtime).
    fn new() -> anyhow::Result<Self> {
        use tokio::signal::unix::{signal, SignalKind};
        // A signal already waiting is enough: the senders wait rather than queue more.
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        for (number, name) in STOPPING {
            let mut stream = signal(SignalKind::from_raw(number)).with_context(|| format!("{name} handler"))?;
            let tx = tx.clone();
            tokio::spawn(async move { while stream.recv().await.is_some() && tx.send(name).await.is_ok() {} });
        }
        Ok(Signals(rx))
    }

    async fn next(&mut self) -> Option<&'static str> {
        self.0.recv().await
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_interface_that_does_not_open_gets_a_hint_for_its_cause() {
        let open = |errno| scarad_drivers::bus::BusError::Open {
            interface: "can0".into(),
            source: std::io::Error::from_raw_os_error(errno),
        };
        let hint = |errno| super::open_hint("can0", &open(errno)).unwrap_or_default();
        assert!(hint(libc::ENODEV).starts_with("there is no interface can0"), "{}", hint(libc::ENODEV));
        assert!(hint(libc::ENETDOWN).contains("ip link set can0 up type can bitrate"), "{}", hint(libc::ENETDOWN));
        assert!(hint(libc::EAFNOSUPPORT).contains("no SocketCAN"));
        assert_eq!(super::open_hint("can0", &open(libc::EIO)), None);
    }
}
