//! The daemon in-process on the embedded simulated arm, driven through its control socket as
//! scaractl drives it: `scarad demo`, `scarad latency` and `scarad bench-memory` run on it.

use crate::client::Client;
use crate::config::{Config, Pacing};
use crate::protocol::{ArmState, Disable, Enable, GetStatus, MoveParams, PathParams, Reset, SetModeParams, Status};
use anyhow::{bail, Context};
use scarad_config::Scenario;
use scarad_control::Mode;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// `examples/scarad-sim.toml`: the daemon on the embedded simulated arm.
pub const SIM_CONFIG: &str = include_str!("../../examples/scarad-sim.toml");
/// `examples/paper-line.toml`: the paper's experiment.
pub const PAPER_LINE: &str = include_str!("../../examples/paper-line.toml");

/// The simulated-arm configuration in lockstep (deterministic, and faster than the wall
/// clock), with its socket and recordings in this process's own temporary places (so that two
/// runs do not meet).
pub fn sim_config() -> anyhow::Result<Config> {
    let mut config = Config::parse(SIM_CONFIG, Path::new("examples/scarad-sim.toml"))?;
    config.cycle.pacing = Pacing::Lockstep;
    config.socket.path = std::env::temp_dir().join(format!("scarad-inprocess-{}.sock", std::process::id()));
    Ok(config)
}

/// The simulated-arm configuration paced by the clock at `period` (the real control thread's
/// absolute-deadline sleeps), the TPDO deadline at 80 % of the period.
pub fn clock_config(period: Duration, priority: i32) -> anyhow::Result<Config> {
    let mut config = sim_config()?;
    config.cycle.pacing = Pacing::Clock;
    config.cycle.rate_hz = 1.0 / period.as_secs_f64();
    config.cycle.tpdo_deadline_us = (period.as_micros() * 8 / 10) as u64;
    config.realtime.priority = priority;
    Ok(config)
}

/// `config` with the arm `scenario` describes embedded (its `[arm]`, `[encoder]` and
/// `[amplifier]`) and its `[controller]` tuning for scarad's controller (the mode and the soft limits stay
/// `config`'s); refused, naming the key, where the daemon's checks refuse the result, and
/// then `config` is left as it was.
pub fn embed_scenario(config: &mut Config, scenario: &Scenario) -> anyhow::Result<()> {
    use scarad_config::Validated;
    let mut embedded = config.clone();
    let mut sim = embedded.bus.sim.clone().unwrap_or_default();
    sim.arm = scenario.arm.clone();
    sim.encoder = scenario.encoder.clone();
    sim.amplifier = scenario.amplifier.clone();
    embedded.bus.sim = Some(sim);
    let lengths = scenario.arm_model().kinematics();
    embedded.controller = scarad_config::ControllerSection {
        mode: config.controller.mode,
        link_lengths_m: Some([lengths.l1, lengths.l2]),
        // The controller's inertias as the scenario has them wrong; the friction error is
        // `topp`'s, which the daemon does not run.
        nominal_inertia_kgm2: scenario
            .controller
            .nominal_inertia_kgm2
            .map(|m| m * (1.0 + scenario.controller.inertia_error())),
        model_inertia_error: None,
        model_friction_error: None,
        ..scenario.controller.clone()
    };
    embedded.validate().map_err(|(key, message)| anyhow::anyhow!("{key} {message}"))?;
    *config = embedded;
    Ok(())
}

/// paper-line, the scenario the demo moves follow.
pub fn paper_line() -> anyhow::Result<Scenario> {
    Ok(Scenario::parse(PAPER_LINE, Path::new("examples/paper-line.toml"))?)
}

/// A running in-process daemon and a client connected to it.
pub struct InProcess {
    /// The client.
    pub client: Client,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<anyhow::Result<()>>,
}

impl InProcess {
    /// Starts the daemon with `config` (bring-up included) and connects to it.
    pub fn start(config: &Config) -> anyhow::Result<InProcess> {
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (config, stop) = (config.clone(), Arc::clone(&stop));
            std::thread::spawn(move || crate::daemon::run(config, stop).map(drop))
        };
        let deadline = Instant::now() + Duration::from_secs(20);
        let client = loop {
            match Client::connect(&config.socket.path) {
                Ok(c) => break c,
                Err(e) if thread.is_finished() || Instant::now() > deadline => {
                    stop.store(true, Ordering::Relaxed);
                    let daemon = thread.join().map_err(|_| anyhow::anyhow!("the daemon thread panicked"))?;
                    daemon?;
                    return Err(e).context("the daemon did not open its socket");
                }
                Err(_) => std::thread::sleep(Duration::from_millis(20)),
            }
        };
        Ok(InProcess { client, stop, thread })
    }

    /// The daemon's status.
    pub fn status(&mut self) -> anyhow::Result<Status> {
        Ok(self.client.request(&GetStatus {})?)
    }

    /// Stops the daemon as SIGTERM does and waits for it.
    pub fn stop(self) -> anyhow::Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().map_err(|_| anyhow::anyhow!("the daemon thread panicked"))?
    }
}

/// Waits until `done` holds for the status, failing on a fault.
pub fn wait_for(client: &mut Client, what: &str, done: impl Fn(&Status) -> bool) -> anyhow::Result<Status> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let status = client.request(&GetStatus {})?;
        if let Some(fault) = &status.fault_text {
            bail!("the arm faulted while waiting for {what}: {fault}");
        }
        if done(&status) {
            return Ok(status);
        }
        if Instant::now() > deadline {
            bail!("timed out waiting for {what}; status {status:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Disables the arm and waits until it is: a moving arm first stops under control (DESIGN.md
/// §5.4), and the next mode may only be set once it is disabled.
pub fn disable(client: &mut Client) -> anyhow::Result<Status> {
    client.request(&Disable {})?;
    wait_for(client, "the arm to disable", |s| state(s) == Some(ArmState::Disabled))
}

/// The arm's state in a status (none before the first cycle).
pub fn state(status: &Status) -> Option<ArmState> {
    status.telemetry.as_ref().map(|t| t.state)
}

/// Simulated time in a status (s).
pub fn t_s(status: &Status) -> f64 {
    status.telemetry.as_ref().map_or(0.0, |t| t.t_s)
}

/// Every mode the daemon runs ([`DAEMON_MODES`](crate::config::DAEMON_MODES)).
pub fn daemon_modes() -> impl Iterator<Item = Mode> + Clone {
    crate::config::DAEMON_MODES.into_iter()
}

/// Enables the arm in `mode` and brings it to the scenario's start point, at rest (or stops
/// waiting at `until`).
pub fn to_start(client: &mut Client, scenario: &Scenario, mode: Mode, until: Option<Instant>) -> anyhow::Result<()> {
    let geometry = scenario.path();
    let holding = |s: &Status| state(s) == Some(ArmState::Holding) || until.is_some_and(|u| Instant::now() >= u);
    client.request(&SetModeParams { mode })?;
    client.request(&Enable {})?;
    wait_for(client, "holding", holding)?;
    let start = geometry.start();
    client.request(&MoveParams { xy: Some([start.x, start.y]), speed_scale: Some(0.3), ..MoveParams::default() })?;
    wait_for(client, "the start point", holding)?;
    Ok(())
}

/// What a loop of demo moves did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rounds {
    /// Scenario paths driven to the end.
    pub moves: u64,
    /// Faults met (each reset, and the loop went on).
    pub faults: u64,
}

/// Drives the scenario's path in each daemon mode in turn for the scenario's run time, the
/// arm disabled in between, until `until` (a move still running then is left to the caller's
/// stop); `after_move` sees the status after each move. A fault (a clock-paced cycle on a
/// loaded machine can miss its TPDOs) is reset and counted.
pub fn demo_moves(
    client: &mut Client,
    scenario: &Scenario,
    until: Instant,
    mut after_move: impl FnMut(&Status),
) -> anyhow::Result<Rounds> {
    let path = PathParams::from(scenario);
    let mut rounds = Rounds::default();
    let over = || Instant::now() >= until;
    for mode in daemon_modes().cycle() {
        if over() {
            break;
        }
        let one = |client: &mut Client| -> anyhow::Result<Option<Status>> {
            to_start(client, scenario, mode, Some(until))?;
            if over() {
                return Ok(None);
            }
            let started = t_s(&client.request(&GetStatus {})?);
            client.request(&path)?;
            // As long as the scenario's run: `pd` and `proposed` never come to rest on the
            // path's end point (DESIGN.md §1): `pd` would stay Moving, `proposed` settle short.
            let end = started + scenario.run.duration_s;
            let done = wait_for(client, "the path's end", |s| t_s(s) >= end || over())?;
            disable(client)?;
            Ok(Some(done))
        };
        match one(client) {
            Ok(_) if over() => break,
            Ok(status) => {
                rounds.moves += 1;
                if let Some(status) = status {
                    after_move(&status);
                }
            }
            Err(e) => {
                if client.request(&GetStatus {})?.fault_text.is_none() {
                    return Err(e);
                }
                rounds.faults += 1;
                client.request(&Reset {})?;
            }
        }
    }
    Ok(rounds)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str) -> Scenario {
        Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples").join(name)).unwrap()
    }

    #[test]
    fn a_scenario_brings_its_arm_and_its_tuning_to_the_embedded_arm() {
        let mut config = sim_config().unwrap();
        let real = scenario("paper-line-real.toml");
        embed_scenario(&mut config, &real).unwrap();
        let sim = config.bus.sim.as_ref().unwrap();
        assert_eq!((sim.encoder.noise_counts, sim.encoder.latch_jitter_us), (0.5, 20.0));
        assert_eq!(sim.arm.stiction_nm, [8.6, 2.08]);
        assert_eq!(sim.amplifier.current_bandwidth_hz, 1500.0);
        assert_eq!(config.controller.dob_bandwidth_rad_s, real.controller.dob_bandwidth_rad_s);
        assert_eq!(config.controller.mode(), Mode::Lookahead, "the daemon's mode stays");
        assert_eq!(config.controller.link_lengths_m, Some([0.45, 0.45]));
        // A scenario whose controller's inertias are wrong brings them wrong (paper-line's
        // braking reserve leaves the daemon's limits room for it; paper-line-real's does not).
        let mut wrong = scenario("paper-line.toml");
        wrong.controller.model_inertia_error = Some(0.1);
        embed_scenario(&mut config, &wrong).unwrap();
        assert_eq!(config.controller.nominal_inertia_kgm2, [2.28 * 1.1, 0.1 * 1.1]);
        // Too wrong for the daemon's joint accelerations: refused with the numbers.
        wrong.controller.model_inertia_error = Some(0.5);
        let e = embed_scenario(&mut config, &wrong).unwrap_err().to_string();
        assert!(e.contains("limits.joint_accel_rad_s2") && e.contains("3.42 kg m²"), "{e}");
    }

    #[test]
    fn a_scenario_the_daemon_cannot_run_is_refused_naming_the_key() {
        let mut config = sim_config().unwrap();
        let mut strong = scenario("paper-line.toml");
        strong.controller.torque_limit_nm = [200.0, 15.0];
        let e = embed_scenario(&mut config, &strong).unwrap_err().to_string();
        assert!(e.contains("controller.torque_limit_nm"), "{e}");
        // Nothing changed.
        assert!(config.bus.sim.is_none());
        assert_eq!(config.controller.torque_limit_nm, [115.0, 15.0]);
    }
}
