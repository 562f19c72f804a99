//! `vcan-sim`: the simulated arm's command line.

use anyhow::{bail, Context};
use clap::{Parser, Subcommand, ValueEnum};
use scarad_control::controller::Mode;
use scarad_drivers::bus::SocketCanBus;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;
use vcan_sim::runner::{self, Recorder};
use vcan_sim::scenario::Scenario;
use vcan_sim::sim::{Injection, Sim, TimeMode};
use vcan_sim::sim_config::SimConfig;
use vcan_sim::sweep::{self, Axis, Grid, Sweep};
use vcan_sim::toml_file::Validated;
use vcan_sim::{control_socket, offline, plots, report};

/// Without a subcommand: emulate the arm's two CiA 402 drives on a CAN interface.
#[derive(Parser)]
#[command(
    name = "vcan-sim",
    version,
    about = "The simulated 2-DOF SCARA arm for scarad",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    drives: DriveArgs,
}

#[derive(clap::Args)]
struct DriveArgs {
    /// SocketCAN interface to put the drives on (e.g. vcan0, can0).
    #[arg(long)]
    iface: Option<String>,
    /// Arm and drive parameters (TOML); defaults are DESIGN.md §2's arm at paper-line's start.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Advance the plant exactly one cycle per SYNC instead of following the wall clock.
    #[arg(long)]
    lockstep: bool,
    /// Write the true plant state at every SYNC to this CSV file.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Serve fault injection on this Unix socket (JSON lines; see the README).
    #[arg(long)]
    control_socket: Option<PathBuf>,
    /// Drop a node's TPDOs with a probability: NODE:P (e.g. 1:0.01). Repeatable.
    #[arg(long, value_parser = parse_drop)]
    drop_tpdo: Vec<Injection>,
    /// Delay a node's TPDOs with a probability: NODE:P:MS (e.g. 2:0.1:5). Repeatable.
    #[arg(long, value_parser = parse_delay)]
    delay_tpdo: Vec<Injection>,
    /// Silence a node from the start (no heartbeat, no PDOs). Repeatable.
    #[arg(long)]
    silence: Vec<u8>,
}

fn fields<const N: usize>(s: &str, what: &str) -> Result<[String; N], String> {
    let parts: Vec<String> = s.split(':').map(str::to_string).collect();
    parts.try_into().map_err(|_| format!("expected {what}, got `{s}`"))
}

fn parse_drop(s: &str) -> Result<Injection, String> {
    let [node, p] = fields(s, "NODE:PROBABILITY")?;
    Ok(Injection::DropTpdo {
        node: node.parse().map_err(|e| format!("node: {e}"))?,
        probability: p.parse().map_err(|e| format!("probability: {e}"))?,
    })
}

fn parse_delay(s: &str) -> Result<Injection, String> {
    let [node, p, ms] = fields(s, "NODE:PROBABILITY:MS")?;
    Ok(Injection::DelayTpdo {
        node: node.parse().map_err(|e| format!("node: {e}"))?,
        probability: p.parse().map_err(|e| format!("probability: {e}"))?,
        delay_ms: ms.parse().map_err(|e| format!("delay: {e}"))?,
    })
}

#[derive(Subcommand)]
enum Command {
    /// Run controllers on the simulated arm without any bus and report DESIGN.md §3's metrics.
    Offline(OfflineArgs),
    /// Run controllers offline over a grid of model mismatch, DOB bandwidth and encoder noise.
    Sweep(SweepArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum ControllerChoice {
    Pd,
    PdDob,
    Proposed,
    Lookahead,
    Topp,
    All,
}

impl ControllerChoice {
    fn includes(self, mode: Mode) -> bool {
        match self {
            ControllerChoice::Pd => mode == Mode::Pd,
            ControllerChoice::PdDob => mode == Mode::PdDob,
            ControllerChoice::Proposed => mode == Mode::Proposed,
            ControllerChoice::Lookahead => mode == Mode::Lookahead,
            ControllerChoice::Topp => mode == Mode::Topp,
            ControllerChoice::All => true,
        }
    }
}

/// The chosen modes, in `Mode::ALL`'s order.
fn modes(choices: &[ControllerChoice]) -> Vec<Mode> {
    Mode::ALL.into_iter().filter(|&m| choices.iter().any(|c| c.includes(m))).collect()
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
    /// Override the scenario's actuation delay (PD periods; 1 models a synchronous RPDO).
    #[arg(long)]
    actuation_delay: Option<usize>,
}

/// The axes take comma-separated values. By default each axis is swept with the others at the
/// centre (the scenario's value where a list holds it, else the list's first); `--full` runs
/// every combination.
#[derive(clap::Args)]
struct SweepArgs {
    /// Scenario file (TOML), e.g. examples/paper-line.toml.
    #[arg(long)]
    scenario: PathBuf,
    /// Which controllers to run.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "all")]
    controller: Vec<ControllerChoice>,
    /// Tip payloads the controller does not know (kg).
    #[arg(long, value_name = "KG", value_delimiter = ',', allow_hyphen_values = true, default_values_t = [0.0, 1.0, 2.0, 3.0])]
    payload_kg: Vec<f64>,
    /// Relative errors of the controller's nominal inertias (M̂, and topp's masses and inertias).
    #[arg(long, value_name = "E", value_delimiter = ',', allow_hyphen_values = true, default_values_t = [-0.3, 0.0, 0.3])]
    inertia_error: Vec<f64>,
    /// Relative errors of the nominal friction (topp's model).
    #[arg(long, value_name = "E", value_delimiter = ',', allow_hyphen_values = true, default_values_t = [-0.3, 0.0, 0.3])]
    friction_error: Vec<f64>,
    /// DOB bandwidths for both joints (rad/s) [default: the scenario's].
    #[arg(long, value_name = "RAD_S", value_delimiter = ',', allow_hyphen_values = true)]
    dob_bandwidth: Vec<f64>,
    /// Standard deviations of the encoder noise (counts) [default: the scenario's].
    #[arg(long, value_name = "COUNTS", value_delimiter = ',', allow_hyphen_values = true)]
    encoder_noise: Vec<f64>,
    /// Run every combination of the values instead of one axis at a time.
    #[arg(long)]
    full: bool,
    /// Override the scenario's simulated time (s).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Print a JSON array (one object per grid point and controller) instead of the table.
    #[arg(long)]
    json: bool,
    /// Write sweep.json, sweep.csv and an SVG plot per swept axis into this directory.
    #[arg(long)]
    out: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Offline(args)) => run_offline(args),
        Some(Command::Sweep(args)) => run_sweep(args),
        None => run_drives(cli.drives),
    }
}

fn run_drives(args: DriveArgs) -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let Some(iface) = args.iface else {
        bail!(
            "say which CAN interface to emulate the drives on (--iface vcan0), or run a subcommand (vcan-sim --help)"
        );
    };
    let config = match &args.config {
        Some(file) => SimConfig::load(file)?,
        None => SimConfig::default(),
    };
    let mut bus = SocketCanBus::open(&iface)?;
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop)).context("installing the signal handlers")?;
    }
    let mode = if args.lockstep { TimeMode::Lockstep } else { TimeMode::RealTime };
    let mut out = Vec::new();
    let mut sim = Sim::new(&config, mode, Instant::now(), &mut out);
    let silences = args.silence.iter().map(|&node| Injection::Silence { node, silenced: true });
    for injection in args.drop_tpdo.iter().chain(&args.delay_tpdo).cloned().chain(silences) {
        sim.inject(&injection, &mut out).map_err(|e| anyhow::anyhow!("{injection:?}: {e}"))?;
    }
    let (requests, injections) = std::sync::mpsc::channel();
    let _socket = match &args.control_socket {
        Some(path) => {
            Some(control_socket::serve(path, requests).with_context(|| format!("binding {}", path.display()))?)
        }
        None => None,
    };
    let mut recorder = match &args.record {
        Some(file) => Some(Recorder::new(std::io::BufWriter::new(
            std::fs::File::create(file).with_context(|| format!("creating {}", file.display()))?,
        ))?),
        None => None,
    };
    tracing::info!(
        "drives {:?} on {iface}, {} mode, cycle {} Hz",
        config.drives.nodes,
        if args.lockstep { "lockstep" } else { "real-time" },
        config.time.cycle_hz
    );
    runner::run(&mut sim, &mut bus, out, &stop, &injections, recorder.as_mut())?;
    Ok(())
}

fn run_offline(args: OfflineArgs) -> anyhow::Result<()> {
    let scenario = Scenario::load(&args.scenario)?
        .with_rates(args.pd_rate, args.modifier_rate, args.actuation_delay)
        .with_context(|| format!("{}: the rates given on the command line", args.scenario.display()))?;
    let runs: Vec<_> = modes(&[args.controller]).into_iter().map(|m| offline::run(&scenario, m)).collect();
    if args.json {
        println!("{}", report::json(&runs)?);
    } else {
        println!(
            "{}: PD/DOB {} Hz, modifier {} Hz; time-optimal traversal t_opt = {:.4} s",
            scenario.name,
            scenario.rates.pd_hz,
            scenario.rates.modifier_hz,
            scenario.t_opt_s()
        );
        print!("{}", report::table(&runs));
    }
    if let Some(dir) = args.out {
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for run in &runs {
            let file = dir.join(format!("{}.csv", run.mode.name()));
            report::write_csv(run, &file).with_context(|| format!("writing {}", file.display()))?;
        }
        plots::write_all(&dir, &scenario.path(), scenario.arm.amplifier_limit_nm, &runs)
            .map_err(|e| anyhow::anyhow!("writing plots into {}: {e}", dir.display()))?;
        if !args.json {
            println!("wrote CSV and SVG plots to {}", dir.display());
        }
    }
    Ok(())
}

fn run_sweep(args: SweepArgs) -> anyhow::Result<()> {
    let mut scenario = Scenario::load(&args.scenario)?;
    if let Some(duration) = args.duration {
        scenario.run.duration_s = duration;
        scenario.validate().map_err(|(key, message)| anyhow::anyhow!("--duration {duration}: `{key}`: {message}"))?;
    }
    let grid = Grid::new(
        [
            (Axis::PayloadKg, args.payload_kg),
            (Axis::InertiaError, args.inertia_error),
            (Axis::FrictionError, args.friction_error),
            (Axis::DobBandwidth, args.dob_bandwidth),
            (Axis::EncoderNoise, args.encoder_noise),
        ],
        args.full,
    );
    let sweep = Sweep::new(&scenario, grid, modes(&args.controller))
        .with_context(|| format!("{}: a swept value the scenario cannot take", args.scenario.display()))?;
    // On stderr, so that it shows before the runs and leaves --json's output clean.
    eprintln!("{}: {}", scenario.name, sweep.plan());
    let started = Instant::now();
    let rows = sweep.run();
    eprintln!("{}: {} runs in {:.1} s", scenario.name, rows.len(), started.elapsed().as_secs_f64());
    let json = serde_json::to_string_pretty(&rows)?;
    if args.json {
        println!("{json}");
    } else {
        print!("{}", sweep::table(&rows));
    }
    if let Some(dir) = args.out {
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let file = dir.join("sweep.json");
        std::fs::write(&file, json + "\n").with_context(|| format!("writing {}", file.display()))?;
        let file = dir.join("sweep.csv");
        sweep::write_csv(&rows, &file).with_context(|| format!("writing {}", file.display()))?;
        let plots =
            sweep.write_plots(&dir, &rows).map_err(|e| anyhow::anyhow!("writing plots into {}: {e}", dir.display()))?;
        if !args.json {
            println!("wrote sweep.json, sweep.csv and {} to {}", plots.join(", "), dir.display());
        }
    }
    Ok(())
}
