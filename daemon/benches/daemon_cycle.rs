//! The daemon's control cycle (`ControlLoop::cycle_once`: SYNC, TPDOs, supervision, the
//! controller step, RPDOs, telemetry) against the embedded simulated drives on the in-memory
//! bus, as `scarad demo` runs it: lockstep, so without the sleep; the benchmark's thread is
//! made real-time as the control thread is (SCHED_FIFO, mlockall), and the simulated drives'
//! thread, started from it, inherits the priority, as the clock-paced daemon gives its
//! simulated drives one just below. Each mode drives paper-line over and over: enable, joint
//! move to the start, the path for the scenario's run time, disable; the commands are
//! applied in the cycle they arrive, as the control thread does.
//!
//! `daemon_cycle/<mode>` is the cycle's own work: the cycle's wall time less the time it
//! waited after its SYNC for the simulated drives' TPDOs (their plant integration and the
//! thread hand-over on the in-memory bus, which on a real bus is the drives' and the wire's
//! time). `daemon_cycle_with_drives/lookahead` is the whole cycle, that wait included.

use criterion::{criterion_group, criterion_main, Criterion};
use scarad::config::Config;
use scarad::control_loop::ControlLoop;
use scarad::daemon::control_loop;
use scarad::embedded_sim::EmbeddedSim;
use scarad::inprocess::{daemon_modes, paper_line, sim_config};
use scarad::messages::{ArmState, Command, Telemetry};
use scarad::protocol::{MoveParams, PathParams};
use scarad::realtime::make_current_thread_realtime;
use scarad::requests::Validator;
use scarad_config::Scenario;
use scarad_control::{JointVector, Mode};
use scarad_drivers::bus::{MemoryBus, MemoryEndpoint};
use std::time::{Duration, Instant};

/// Where the exercise is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Enable sent; waiting for Holding.
    Enabling,
    /// The joint move to the path's start sent; waiting for Holding.
    ToStart,
    /// The path sent; it runs until this cycle.
    Path { until_cycle: u64 },
}

/// The control loop with its simulated drives and the commands of paper-line in one mode.
struct Exercise {
    control: ControlLoop<MemoryEndpoint>,
    sim: Option<EmbeddedSim>,
    _bus: MemoryBus,
    validator: Validator,
    to_start: MoveParams,
    path: PathParams,
    run_cycles: u64,
    mode: Mode,
    phase: Phase,
    last: Option<Telemetry>,
    telemetry: rtrb::Producer<Telemetry>,
    drain: rtrb::Consumer<Telemetry>,
}

/// One cycle's time: all of it, and the part spent waiting for the TPDOs.
struct CycleTime {
    total: Duration,
    tpdo_wait: Duration,
}

impl Exercise {
    fn new(config: &Config, scenario: &Scenario, mode: Mode) -> Exercise {
        let bus = MemoryBus::new();
        let sim = EmbeddedSim::start(config, &bus).unwrap();
        let mut control = control_loop(config, bus.endpoint()).unwrap();
        control.apply(Command::SetMode(mode)).unwrap();
        let start = scenario.path().start();
        let (telemetry, drain) = rtrb::RingBuffer::new(1024);
        let mut exercise = Exercise {
            control,
            sim: Some(sim),
            _bus: bus,
            validator: Validator::new(config),
            to_start: MoveParams { xy: Some([start.x, start.y]), speed_scale: Some(0.3), ..MoveParams::default() },
            path: PathParams::from(scenario),
            run_cycles: (scenario.run.duration_s * config.cycle.rate_hz).round() as u64,
            mode,
            phase: Phase::Enabling,
            last: None,
            telemetry,
            drain,
        };
        exercise.control.apply(Command::Enable).unwrap();
        exercise
    }

    /// The command the exercise sends before the next cycle, if any (planned outside the
    /// cycle, as the daemon's socket side plans it).
    fn next_command(&mut self) -> Option<Command> {
        let t = self.last?;
        let from = JointVector::from(t.setpoint_rad);
        let holding = t.state == ArmState::Holding;
        match self.phase {
            Phase::Enabling if holding => {
                self.phase = Phase::ToStart;
                Some(self.validator.move_to(&self.to_start, &from).unwrap())
            }
            Phase::ToStart if holding => {
                self.phase = Phase::Path { until_cycle: t.cycle + self.run_cycles };
                Some(self.validator.path(&self.path, &from, self.mode).unwrap())
            }
            Phase::Path { until_cycle } if t.cycle >= until_cycle => {
                self.phase = Phase::Enabling;
                Some(Command::Disable)
            }
            Phase::Enabling if t.state == ArmState::Disabled => Some(Command::Enable),
            _ => None,
        }
    }

    /// One cycle as the control thread runs it: the command, the cycle, the telemetry out.
    fn cycle(&mut self) -> CycleTime {
        let command = self.next_command();
        let woke = Instant::now();
        if let Some(command) = command {
            self.control.apply(command).unwrap();
        }
        let t = self.control.cycle_once(woke, Duration::ZERO);
        let _ = self.telemetry.push(t);
        let total = woke.elapsed();
        assert!(t.fault.is_none(), "{:?} faulted: {:?}", self.mode, t.fault);
        while self.drain.pop().is_ok() {}
        self.last = Some(t);
        CycleTime { total, tpdo_wait: Duration::from_secs_f64(t.tpdo_wait_us * 1e-6) }
    }
}

impl Drop for Exercise {
    fn drop(&mut self) {
        if let Some(sim) = self.sim.take() {
            sim.stop();
        }
    }
}

fn daemon_cycle(c: &mut Criterion) {
    let config = sim_config().unwrap();
    // As the daemon's control thread runs: SCHED_FIFO at the configured priority, memory
    // locked (without the privilege, measured as an ordinary thread, and said so).
    let rt = &config.realtime;
    let report = make_current_thread_realtime(rt.priority, rt.cpu, rt.lock_memory);
    if !report.is_complete() {
        eprintln!("daemon_cycle: measuring without real-time set-up: {}", report.problems().join("; "));
    }
    let scenario = paper_line().unwrap();
    let mut group = c.benchmark_group("daemon_cycle");
    for mode in daemon_modes() {
        let mut exercise = Exercise::new(&config, &scenario, mode);
        group.bench_function(mode.name(), |b| {
            b.iter_custom(|iters| {
                (0..iters).map(|_| exercise.cycle()).map(|t| t.total.saturating_sub(t.tpdo_wait)).sum()
            })
        });
    }
    group.finish();
    let mut group = c.benchmark_group("daemon_cycle_with_drives");
    let mut exercise = Exercise::new(&config, &scenario, Mode::Lookahead);
    group.bench_function("lookahead", |b| b.iter_custom(|iters| (0..iters).map(|_| exercise.cycle().total).sum()));
    group.finish();
}

criterion_group!(benches, daemon_cycle);
criterion_main!(benches);
