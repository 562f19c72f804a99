//! The daemon: brings the drives up, runs the control thread, serves the control socket,
//! talks to systemd, and shuts down cleanly on SIGTERM (motion stopped, drives disabled).

use crate::config::{BusKind, Config, Pacing};
use crate::control_loop::{ControlLoop, Queues, Supervision};
use crate::messages::Telemetry;
use crate::planner::spawn_planner;
use crate::realtime::make_current_thread_realtime;
use crate::server::{self, Shared};
use crate::status::BusBudget;
use anyhow::{bail, Context};
use scarad_control::{Controller, JointVector};
use scarad_drivers::bus::{CanBus, SocketCanBus};
use scarad_drivers::canopen::NodeId;
use scarad_drivers::{Master, MasterConfig};
use sd_notify::NotifyState;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The TPDO deadline under lockstep pacing.
const LOCKSTEP_TPDO_DEADLINE: Duration = Duration::from_millis(50);

/// Runs the daemon until `stop` is set (by a signal handler or the caller). Returns the last
/// cycle's telemetry: after a clean stop it shows the drives disabled.
pub fn run(config: Config, stop: Arc<AtomicBool>) -> anyhow::Result<Option<Telemetry>> {
    match config.bus.kind {
        BusKind::Socketcan => {
            let interface = config.bus.interface.clone().expect("validated");
            let bus = SocketCanBus::open(&interface).with_context(|| format!("opening CAN interface {interface}"))?;
            run_on(config, bus, stop)
        }
        #[cfg(feature = "sim")]
        BusKind::Sim => {
            let bus = scarad_drivers::bus::MemoryBus::new();
            let sim = crate::embedded_sim::EmbeddedSim::start(&config, &bus)?;
            let result = run_on(config, bus.endpoint(), stop);
            sim.stop();
            result
        }
        #[cfg(not(feature = "sim"))]
        BusKind::Sim => bail!("this scarad was built without the embedded simulated arm (cargo feature `sim`)"),
    }
}

fn master_config(config: &Config) -> anyhow::Result<MasterConfig<2>> {
    let master_timeout = Duration::from_millis(config.drives.master_heartbeat_timeout_ms);
    let drives = [0, 1].map(|j| config.drive_config(j, master_timeout));
    let [Ok(d1), Ok(d2)] = drives else { bail!("drive configuration: {drives:?}") };
    let mut m = MasterConfig::new(NodeId::new(config.drives.master_node).expect("validated"), [d1, d2]);
    m.cycle_period = config.period();
    // Three heartbeats per consumer time, so one lost frame does not trip the drives.
    m.heartbeat_period = master_timeout / 3;
    Ok(m)
}

fn notify(states: &[NotifyState<'_>]) {
    // Outside systemd there is no socket and this does nothing.
    let _ = sd_notify::notify(states);
}

/// Brings the drives up over `bus` and builds the control loop the configuration describes.
pub fn control_loop<B: CanBus>(config: &Config, bus: B) -> anyhow::Result<ControlLoop<B>> {
    notify(&[NotifyState::Status("bringing up the drives")]);
    let mut master = Master::new(bus, master_config(config)?).context("master configuration")?;
    master.bring_up().context("bringing up the drives")?;
    tracing::info!("drives {:?} up", config.drives.nodes);

    let controller = Controller::new(config.controller_config(), JointVector::zeros()).context("controller")?;
    let limits = crate::requests::Validator::new(config);
    let (joint_min_rad, joint_max_rad) = limits.soft_limits();
    let l = &config.limits;
    let supervision = Supervision {
        joint_min_rad,
        joint_max_rad,
        following_error_rad: JointVector::from(l.following_error_rad),
        in_position_rad: JointVector::from(l.in_position_rad),
        joint_accel_rad_s2: JointVector::from(l.joint_accel_rad_s2),
        tip_accel_m_s2: l.tip_accel_m_s2,
        singularity_margin_rad: l.singularity_margin_deg.to_radians(),
        missing_tpdo_fault_cycles: config.cycle.missing_tpdo_fault_cycles,
        error_passive_is_fault: config.faults.error_passive_is_fault,
        reaction: config.faults.reaction,
    };
    // In lockstep simulated time does not follow the wall clock: a TPDO is late only when
    // the simulated drive is silent, so the deadline only bounds how long that takes to see.
    let tpdo_deadline = match config.cycle.pacing {
        Pacing::Clock => Duration::from_micros(config.cycle.tpdo_deadline_us),
        Pacing::Lockstep => LOCKSTEP_TPDO_DEADLINE,
    };
    Ok(ControlLoop::new(master, controller, supervision, config.period(), config.cycle.pacing, tpdo_deadline))
}

fn run_on<B: CanBus + Send + 'static>(
    config: Config,
    bus: B,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<Option<Telemetry>> {
    let control = control_loop(&config, bus)?;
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
    let budget =
        BusBudget { bitrate: config.bus.bitrate, frames: master_config(&config)?.frame_set(), period: config.period() };
    let shared = Shared::new(&config, budget, command_tx);

    let rt = config.realtime.clone();
    let (report_tx, report_rx) = std::sync::mpsc::channel();
    let stop_rt = Arc::clone(&stop);
    let control_thread = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || {
            let report = make_current_thread_realtime(rt.priority, rt.cpu, rt.lock_memory);
            let go = report.is_complete() || !rt.required;
            let _ = report_tx.send(report);
            if go {
                drop(control.run(&mut queues, &stop_rt));
            }
        })
        .context("spawning the control thread")?;
    let report = report_rx.recv().context("the control thread died during set-up")?;
    if !report.is_complete() {
        let problems = report.problems().join("; ");
        if config.realtime.required {
            stop.store(true, Ordering::Relaxed);
            let _ = control_thread.join();
            bail!("real-time set-up failed and realtime.required = true: {problems}");
        }
        tracing::warn!("running without full real-time guarantees: {problems}");
    }

    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().context("tokio runtime")?;
    let result = runtime.block_on(async {
        let listener = server::bind(&config.socket.path)
            .with_context(|| format!("binding the control socket {}", config.socket.path.display()))?;
        tracing::info!("control socket {}", config.socket.path.display());
        tokio::spawn(server::serve(listener, Arc::clone(&shared)));
        notify(&[NotifyState::Ready, NotifyState::Status("drives up; control thread running")]);
        let watchdog = sd_notify::watchdog_enabled().map(|timeout| timeout / 2);
        let mut last_watchdog = Instant::now();
        let mut cycles_at_watchdog = 0;
        let mut signals = Signals::new()?;
        let mut tick = tokio::time::interval(Duration::from_millis(2));
        let mut last_state = None;
        while !stop.load(Ordering::Relaxed) {
            tokio::select! {
                _ = tick.tick() => {}
                signal = signals.next() => {
                    tracing::info!("{signal}: stopping motion and disabling the drives");
                    notify(&[NotifyState::Stopping, NotifyState::Status("stopping")]);
                    stop.store(true, Ordering::Relaxed);
                }
            }
            shared.pump(&mut telemetry_rx, &mut reply_rx);
            if let Some(t) = shared.latest() {
                if last_state != Some((t.state, t.fault)) {
                    match t.fault {
                        Some(f) => tracing::error!("arm {:?}: {f}", t.state),
                        None => tracing::info!("arm {:?}", t.state),
                    }
                    notify(&[NotifyState::Status(&format!("{:?}", t.state))]);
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
        anyhow::Ok(())
    });
    let _ = control_thread.join();
    let _ = planner.join();
    shared.pump(&mut telemetry_rx, &mut reply_rx);
    let _ = std::fs::remove_file(&config.socket.path);
    let last = shared.latest();
    if let Some(t) = &last {
        tracing::info!("stopped; drives {:?}", t.drive_state);
    }
    result.map(|()| last)
}

/// SIGTERM and SIGINT.
struct Signals {
    term: tokio::signal::unix::Signal,
    int: tokio::signal::unix::Signal,
}

impl Signals {
    fn new() -> anyhow::Result<Self> {
        use tokio::signal::unix::{signal, SignalKind};
        Ok(Signals {
            term: signal(SignalKind::terminate()).context("SIGTERM handler")?,
            int: signal(SignalKind::interrupt()).context("SIGINT handler")?,
        })
    }

    async fn next(&mut self) -> &'static str {
        tokio::select! {
            _ = self.term.recv() => "SIGTERM",
            _ = self.int.recv() => "SIGINT",
        }
    }
}
