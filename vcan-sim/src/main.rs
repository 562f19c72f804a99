//! `vcan-sim`: the simulated arm's command line.

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use scarad_control::controller::Mode;
use std::path::PathBuf;
use vcan_sim::scenario::Scenario;
use vcan_sim::{offline, plots, report};

#[derive(Parser)]
#[command(name = "vcan-sim", version, about = "The simulated 2-DOF SCARA arm for scarad")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run controllers on the simulated arm without any bus and report DESIGN.md §3's metrics.
    Offline(OfflineArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum ControllerChoice {
    Pd,
    PdDob,
    Proposed,
    All,
}

#[derive(clap::Args)]
struct OfflineArgs {
    /// Scenario file (TOML), e.g. examples/paper-line.toml.
    #[arg(long)]
    scenario: PathBuf,
    /// Which controller to run.
    #[arg(long, value_enum, default_value = "all")]
    controller: ControllerChoice,
    /// Print a JSON array (one object per controller) instead of the table.
    #[arg(long)]
    json: bool,
    /// Write per-controller CSV time series and SVG plots into this directory.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override the scenario's PD/DOB rate (Hz).
    #[arg(long)]
    pd_rate: Option<f64>,
    /// Override the scenario's modifier rate (Hz).
    #[arg(long)]
    modifier_rate: Option<f64>,
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Offline(args) => run_offline(args),
    }
}

fn run_offline(args: OfflineArgs) -> anyhow::Result<()> {
    let scenario = Scenario::load(&args.scenario)?
        .with_rates(args.pd_rate, args.modifier_rate)
        .with_context(|| format!("{}: the rates given on the command line", args.scenario.display()))?;
    let modes: Vec<Mode> = match args.controller {
        ControllerChoice::Pd => vec![Mode::Pd],
        ControllerChoice::PdDob => vec![Mode::PdDob],
        ControllerChoice::Proposed => vec![Mode::Proposed],
        ControllerChoice::All => Mode::ALL.to_vec(),
    };
    let runs: Vec<_> = modes.iter().map(|&m| offline::run(&scenario, m)).collect();
    if args.json {
        println!("{}", report::json(&runs)?);
    } else {
        println!(
            "{}: PD/DOB {} Hz, modifier {} Hz",
            scenario.name, scenario.rates.pd_hz, scenario.rates.modifier_hz
        );
        print!("{}", report::table(&runs));
    }
    if let Some(dir) = args.out {
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for run in &runs {
            let file = dir.join(format!("{}.csv", run.mode.name()));
            report::write_csv(run, &file).with_context(|| format!("writing {}", file.display()))?;
        }
        plots::write_all(&dir, &scenario.trajectory().line, scenario.arm.amplifier_limit_nm, &runs)
            .map_err(|e| anyhow::anyhow!("writing plots into {}: {e}", dir.display()))?;
        if !args.json {
            println!("wrote CSV and SVG plots to {}", dir.display());
        }
    }
    Ok(())
}
