//! `scarad demo`: the README's main job. The daemon runs in-process on the embedded
//! simulated arm (lockstep, 1 kHz, synchronous RPDOs); paper-line is driven through the
//! control socket exactly as `scaractl path` does, once per controller mode; the telemetry
//! recordings give the metrics table, and the CSV files and SVG plots land in `--out`.

use crate::client::Client;
use crate::config::Config;
use anyhow::{bail, Context};
use scarad_control::controller::Mode;
use scarad_control::metrics::{evaluate, MetricSample};
use scarad_control::Cartesian;
use serde_json::{json, Value};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use vcan_sim::offline::{Record, Run};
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
    vcan_sim::plots::write_all(&out, &scenario.trajectory().line, scenario.arm.amplifier_limit_nm, &runs)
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

fn drive_modes(config: &Config, scenario: &Scenario, out: &Path) -> anyhow::Result<Vec<Run>> {
    let mut client = connect(&config.socket.path)?;
    let start = scenario.path.start_m;
    let path = json!({
        "start_m": start,
        "direction": scenario.path.direction,
        "length_m": scenario.path.length_m,
        "elbow": "up",
        "speed_m_s": scenario.profile.speed_m_s,
        "accel_m_s2": scenario.profile.accel_m_s2,
    });
    let mut runs = Vec::new();
    for mode in Mode::ALL {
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
        runs.push(run_from_recording(&out.join(&file), mode, scenario, config.period().as_secs_f64())?);
    }
    Ok(runs)
}

/// The metrics of one recorded run, from motion start for the scenario's duration.
fn run_from_recording(file: &Path, mode: Mode, scenario: &Scenario, period: f64) -> anyhow::Result<Run> {
    let mut reader = csv::Reader::from_path(file).with_context(|| format!("reading {}", file.display()))?;
    let headers = reader.headers()?.clone();
    let column = |name: &str| headers.iter().position(|h| h == name).with_context(|| format!("no column {name}"));
    let [t, motion, q1, q2, qd1, qd2, tau1, tau2, d1, d2, tx, ty, rx, ry, mx, my, rs, ms, alpha, sat, l1, l2] = [
        "t_s",
        "motion",
        "q1_rad",
        "q2_rad",
        "qd1_rad_s",
        "qd2_rad_s",
        "tau1_nm",
        "tau2_nm",
        "dhat1_nm",
        "dhat2_nm",
        "tip_x_m",
        "tip_y_m",
        "ref_x_m",
        "ref_y_m",
        "mod_x_m",
        "mod_y_m",
        "ref_speed_m_s",
        "mod_speed_m_s",
        "alpha",
        "saturated",
        "at_limit1",
        "at_limit2",
    ]
    .map(column);
    let idx = [
        t?, motion?, q1?, q2?, qd1?, qd2?, tau1?, tau2?, d1?, d2?, tx?, ty?, rx?, ry?, mx?, my?, rs?, ms?, alpha?,
        sat?, l1?, l2?,
    ];
    let line = scenario.trajectory().line;
    let kin = scenario.arm_model().kinematics();
    let mut records: Vec<Record> = Vec::new();
    let mut t0 = None;
    for row in reader.records() {
        let row = row?;
        let f = |i: usize| -> anyhow::Result<f64> { Ok(row[idx[i]].parse::<f64>()?) };
        if t0.is_none() && &row[idx[1]] == "line" {
            t0 = Some(f(0)?);
        }
        let Some(t0) = t0 else { continue };
        let t = f(0)? - t0;
        if t > scenario.run.duration_s {
            break;
        }
        let q = scarad_control::JointVector::<2>::new(f(2)?, f(3)?);
        let qd = scarad_control::JointVector::<2>::new(f(4)?, f(5)?);
        let tip = Cartesian::new(f(10)?, f(11)?);
        let tau = [f(6)?, f(7)?];
        records.push(Record {
            t_s: t,
            q_rad: [q[0], q[1]],
            qd_rad_s: [qd[0], qd[1]],
            tau_cmd_nm: tau,
            tau_applied_nm: tau,
            disturbance_nm: [f(8)?, f(9)?],
            tip_m: [tip.x, tip.y],
            tip_velocity_m_s: (kin.jacobian(&q) * qd).into(),
            reference_m: [f(12)?, f(13)?],
            reference_speed_m_s: f(16)?,
            modified_m: [f(14)?, f(15)?],
            modified_speed_m_s: f(17)?,
            deviation_mm: line.distance(&tip) * 1e3,
            along_m: line.along(&tip),
            alpha: f(18)?,
            saturated: f(19)? != 0.0,
            at_limit: [f(20)? != 0.0, f(21)? != 0.0],
        });
    }
    if records.is_empty() {
        bail!("{}: the recording has no line motion", file.display());
    }
    let samples: Vec<MetricSample> = records
        .iter()
        .map(|r| MetricSample { t_s: r.t_s, tip: Cartesian::from(r.tip_m), at_limit: r.at_limit })
        .collect();
    let metrics = evaluate(&line, &samples, period);
    Ok(Run { mode, records, metrics, start_accel_max: None })
}
