//! `scarad demo`: the README's main job. The daemon runs in-process on the embedded
//! simulated arm (lockstep, 1 kHz, synchronous RPDOs); paper-line is driven through the
//! control socket exactly as `scaractl path` does, once per controller mode; the telemetry
//! recordings give the metrics table, and the CSV files and SVG plots land in `--out`.

use crate::client::Client;
use crate::config::Config;
use crate::recording::{LineMotion, Span};
use anyhow::{bail, Context};
use scarad_control::controller::Mode;
use serde_json::{json, Value};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use vcan_sim::offline::Run;
use vcan_sim::scenario::Scenario;

const SIM_CONFIG: &str = include_str!("../../examples/scarad-sim.toml");
const PAPER_LINE: &str = include_str!("../../examples/paper-line.toml");

/// Runs the demo, writing into `out`.
pub fn run(out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let out = out.canonicalize()?;
    let mut config = Config::parse(SIM_CONFIG, Path::new("examples/scarad-sim.toml"))?;
    config.socket.path = std::env::temp_dir().join(format!("scarad-demo-{}.sock", std::process::id()));
    config.recording.directory = out.clone();
    let scenario = Scenario::parse(PAPER_LINE, Path::new("examples/paper-line.toml"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let daemon = {
        let (config, stop) = (config.clone(), Arc::clone(&stop));
        std::thread::spawn(move || crate::daemon::run(config, stop))
    };
    let result = drive_modes(&config, &scenario, &out);
    stop.store(true, Ordering::Relaxed);
    let daemon_result = daemon.join().map_err(|_| anyhow::anyhow!("the daemon thread panicked"))?;
    let runs = result?;
    daemon_result?;

    println!(
        "{}: through scarad on the simulated arm, {} Hz bus cycle, synchronous RPDOs (measured on the encoders)",
        scenario.name, config.cycle.rate_hz
    );
    print!("{}", vcan_sim::report::table(&runs));
    vcan_sim::plots::write_all(&out, &scenario.path(), scenario.arm.amplifier_limit_nm, &runs)
        .map_err(|e| anyhow::anyhow!("writing plots into {}: {e}", out.display()))?;
    println!("wrote telemetry CSV and SVG plots to {}", out.display());
    Ok(())
}

fn connect(path: &Path) -> anyhow::Result<Client> {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        match Client::connect(path) {
            Ok(c) => return Ok(c),
            Err(e) if Instant::now() > deadline => return Err(e).context("the daemon did not open its socket"),
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

/// Waits until `done` holds for the status, failing on a fault.
fn wait_for(client: &mut Client, what: &str, done: impl Fn(&Value) -> bool) -> anyhow::Result<Value> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let status = client.call("status", json!({}))?;
        if let Some(fault) = status["fault_text"].as_str() {
            bail!("the arm faulted while waiting for {what}: {fault}");
        }
        if done(&status) {
            return Ok(status);
        }
        if Instant::now() > deadline {
            bail!("timed out waiting for {what}; status {status}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn state(status: &Value) -> &str {
    status["telemetry"]["state"].as_str().unwrap_or("")
}

fn t_s(status: &Value) -> f64 {
    status["telemetry"]["t_s"].as_f64().unwrap_or(0.0)
}

/// The `path` method's params for a scenario's `[path]` and `[profile]` (`scaractl path` sends
/// the same).
pub fn path_params(scenario: &Scenario) -> Value {
    json!({
        "path": scenario.path,
        "speed_m_s": scenario.profile.speed_m_s,
        "accel_m_s2": scenario.profile.accel_m_s2,
    })
}

fn drive_modes(config: &Config, scenario: &Scenario, out: &Path) -> anyhow::Result<Vec<Run>> {
    let mut client = connect(&config.socket.path)?;
    let geometry = scenario.path();
    let start = [geometry.start().x, geometry.start().y];
    let path = path_params(scenario);
    let kinematics = scenario.arm_model().kinematics();
    let t_opt_s = scenario.t_opt_s();
    let mut runs = Vec::new();
    // Every mode the daemon runs: `topp` needs a full arm model, which scarad does not have.
    for mode in Mode::ALL.into_iter().filter(|m| *m != Mode::Topp) {
        client.call("set_mode", json!({ "mode": mode.name() }))?;
        client.call("enable", json!({}))?;
        wait_for(&mut client, "holding", |s| state(s) == "holding")?;
        client.call("move", json!({ "xy": start, "speed_scale": 0.3 }))?;
        let arrived = wait_for(&mut client, "the start point", |s| state(s) == "holding")?;
        // Let the arm settle at the start, as the offline runs start from rest.
        let settle = t_s(&arrived) + 0.5;
        wait_for(&mut client, "the arm to settle", |s| t_s(s) >= settle)?;
        let file = format!("{}.csv", mode.name());
        client.call("record", json!({ "action": "start", "name": file }))?;
        let started = t_s(&client.call("status", json!({}))?);
        client.call("path", path.clone())?;
        wait_for(&mut client, "the run to end", |s| t_s(s) >= started + scenario.run.duration_s + 0.01)?;
        client.call("record", json!({ "action": "stop" }))?;
        client.call("disable", json!({}))?;
        let motion = LineMotion::read(&out.join(&file), Span::Seconds(scenario.run.duration_s))?;
        runs.push(Run { t_opt_s: Some(t_opt_s), ..motion.run(&geometry, &kinematics, config.period().as_secs_f64()) });
    }
    print_timing(&client.call("status", json!({}))?);
    Ok(runs)
}

/// The control thread's timing from the status: in lockstep there is no sleep, so the
/// wake-up latency is zero and the compute time (SYNC to RPDOs, the simulated drives'
/// answers included) is the figure.
fn print_timing(status: &Value) {
    let summary = |key: &str| {
        let s = &status[key];
        format!(
            "p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs",
            s["p50_us"].as_f64().unwrap_or(f64::NAN),
            s["p99_us"].as_f64().unwrap_or(f64::NAN),
            s["p999_us"].as_f64().unwrap_or(f64::NAN),
            s["max_us"].as_f64().unwrap_or(f64::NAN)
        )
    };
    println!(
        "control thread: {} cycles, {} overruns; wake-up latency {}; cycle compute {}",
        status["telemetry"]["cycle"],
        status["overruns"],
        summary("latency"),
        summary("compute")
    );
}
