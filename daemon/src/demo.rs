//! `scarad demo`: the README's main job. The daemon runs in-process on the embedded
//! simulated arm (lockstep, 1 kHz, synchronous RPDOs); paper-line, or the scenario given with
//! `--scenario` on the arm it describes, is driven through the control socket exactly as
//! `scaractl path` does, once per controller mode; the telemetry recordings give the metrics
//! table, and the CSV files and SVG plots land in `--out`.

use crate::client::Client;
use crate::inprocess::{self, paper_line, t_s, wait_for, InProcess};
use crate::protocol::{GetStatus, LatencySummary, PathParams, RecordParams, Status};
use crate::recording::{LineMotion, Span};
use anyhow::Context;
use scarad_config::Scenario;
use scarad_control::Mode;
use scarad_record::Run;
use std::path::Path;

/// Runs the demo on paper-line, or on the scenario in `scenario_file` and the arm it
/// describes, writing into `out`.
pub fn run(out: &Path, scenario_file: Option<&Path>) -> anyhow::Result<()> {
    let mut config = inprocess::sim_config()?;
    let scenario = match scenario_file {
        None => paper_line()?,
        Some(file) => {
            let scenario = Scenario::load(file)?;
            inprocess::embed_scenario(&mut config, &scenario)
                .with_context(|| format!("{}: scarad cannot run it on the embedded arm", file.display()))?;
            scenario
        }
    };
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let out = out.canonicalize()?;
    config.recording.directory = out.clone();
    let mut daemon = InProcess::start(&config)?;
    let result =
        drive_modes(&mut daemon.client, &scenario, &out, config.period().as_secs_f64(), inprocess::daemon_modes());
    let daemon_result = daemon.stop();
    let runs = result?;
    daemon_result?;

    println!(
        "{}: through scarad on the simulated arm, {} Hz bus cycle, synchronous RPDOs (measured on the encoders)",
        scenario.name, config.cycle.rate_hz
    );
    print!("{}", scarad_record::metrics_table(&runs));
    scarad_record::write_run_plots(&out, &scenario.path(), scenario.arm.amplifier_limit_nm, &runs)
        .map_err(|e| anyhow::anyhow!("writing plots into {}: {e}", out.display()))?;
    println!("wrote telemetry CSV and SVG plots to {}", out.display());
    Ok(())
}

fn drive_modes(
    client: &mut Client,
    scenario: &Scenario,
    out: &Path,
    period_s: f64,
    modes: impl Iterator<Item = Mode>,
) -> anyhow::Result<Vec<Run>> {
    let geometry = scenario.path();
    let path = PathParams::from(scenario);
    let kinematics = scenario.arm_model().kinematics();
    let t_opt_s = scenario.t_opt_s();
    let mut runs = Vec::new();
    let modes: Vec<Mode> = modes.collect();
    let live = crate::live::Live::bar("demo", false);
    for (i, &mode) in modes.iter().enumerate() {
        live.show(i as f64 / modes.len() as f64, format!("{mode} on {}", scenario.name));
        inprocess::to_start(client, scenario, mode, None)?;
        // Let the arm settle at the start, as the offline runs start from rest.
        let settle = t_s(&client.request(&GetStatus {})?) + 0.5;
        wait_for(client, "the arm to settle", |s| t_s(s) >= settle)?;
        let file = format!("{}.csv", mode.name());
        client.request(&RecordParams::start(Some(file.clone())))?;
        let started = t_s(&client.request(&GetStatus {})?);
        client.request(&path)?;
        wait_for(client, "the run to end", |s| t_s(s) >= started + scenario.run.duration_s + 0.01)?;
        client.request(&RecordParams::stop())?;
        inprocess::disable(client)?;
        let motion = LineMotion::read(&out.join(&file), Span::Seconds(scenario.run.duration_s))?;
        runs.push(Run { t_opt_s: Some(t_opt_s), ..motion.run(&geometry, &kinematics, period_s) });
    }
    print_timing(&client.request(&GetStatus {})?);
    Ok(runs)
}

/// The control thread's timing from the status: in lockstep there is no sleep, so the
/// wake-up latency is zero and the compute time (SYNC to RPDOs, the simulated drives'
/// answers included) is the figure.
fn print_timing(status: &Status) {
    let summary = |s: &Option<LatencySummary>| match s {
        Some(s) => {
            format!("p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs", s.p50_us, s.p99_us, s.p999_us, s.max_us)
        }
        None => "not measured".to_string(),
    };
    println!(
        "control thread: {} cycles, {} overruns; wake-up latency {}; cycle compute {}; of which the cycle's own \
         work (without the wait for the TPDOs) {}",
        status.telemetry.as_ref().map_or(0, |t| t.cycle),
        status.overruns,
        summary(&status.latency),
        summary(&status.compute),
        summary(&status.work)
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scenario's plant on the embedded arm, driven through the control socket, leaves the
    /// line as far as `vcan-sim offline` on the same scenario (within 10 % of what the offline
    /// run gives over realisations of the read noise and the latch jitter: the path starts at
    /// a cycle the wall clock picks, so the embedded arm meets another stretch of them on each
    /// run) and arrives as soon (the arm holds at the start before the path, as the offline run
    /// does not: 0.526 mm against 0.421 mm before a joint leaving its holding restarted its
    /// DOB).
    #[test]
    fn paper_line_real_through_scarad_matches_its_offline_run() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-line-real.toml");
        let scenario = Scenario::load(&file).unwrap();
        let mut config = inprocess::sim_config().unwrap();
        inprocess::embed_scenario(&mut config, &scenario).unwrap();
        let out = tempfile::tempdir().unwrap();
        config.recording.directory = out.path().canonicalize().unwrap();
        let mut daemon = InProcess::start(&config).unwrap();
        let period_s = config.period().as_secs_f64();
        let runs = drive_modes(&mut daemon.client, &scenario, out.path(), period_s, [Mode::Lookahead].into_iter());
        daemon.stop().unwrap();
        let through = runs.unwrap()[0].metrics;
        let offline: Vec<_> =
            (0..8).map(|seed| vcan_sim::offline::run_seeded(&scenario, Mode::Lookahead, seed).metrics).collect();
        let deviations = offline.iter().map(|m| m.max_dev_mm);
        let (least, most) = deviations.fold((f64::INFINITY, 0.0f64), |(lo, hi), d| (lo.min(d), hi.max(d)));
        assert!(
            (0.9 * least..=1.1 * most).contains(&through.max_dev_mm),
            "through scarad {through:?}, offline {least}–{most} mm"
        );
        let offline = offline[0];
        let (arrived, offline_arrived) = (through.arrival_s.unwrap(), offline.arrival_s.unwrap());
        assert!((arrived - offline_arrived).abs() <= 0.005, "arrival {arrived} s, offline {offline_arrived} s");
        // The overshoot is not compared: the path starts at a cycle the wall clock picks, so
        // the latch jitter's realisation differs from run to run, and with it the overshoot
        // (0.09–0.10 mm; DESIGN.md §1.3.1) and where stiction holds the arm after it: 0.007 to
        // 0.054 mm from the end over twelve runs.
        assert!(through.end_err_mm <= 0.1, "{through:?}");
    }
}
