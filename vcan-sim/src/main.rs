//! `vcan-sim`: the simulated arm's command line.

use anyhow::{bail, Context};
use clap::Parser;
use scarad_config::Scenario;
use scarad_config::Validated;
use scarad_drivers::bus::SocketCanBus;
use std::io::IsTerminal;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;
use vcan_sim::cli::{modes, Cli, Command, DriveArgs, OfflineArgs, SweepArgs};
use vcan_sim::runner::{self, Recorder};
use vcan_sim::sim::{Injection, Sim, TimeMode};
use vcan_sim::sim_config::SimConfig;
use vcan_sim::sweep::{self, Axis, Grid, Sweep};
use vcan_sim::{control_socket, offline};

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
        println!("{}", scarad_record::metrics_json(&runs)?);
    } else {
        println!(
            "{}: PD/DOB {} Hz, modifier {} Hz; time-optimal traversal t_opt = {:.4} s",
            scenario.name,
            scenario.rates.pd_hz,
            scenario.rates.modifier_hz,
            scenario.t_opt_s()
        );
        print!("{}", scarad_record::metrics_table(&runs));
    }
    if let Some(dir) = args.out {
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for run in &runs {
            let file = dir.join(format!("{}.csv", run.mode.name()));
            scarad_record::write_csv(run, &file).with_context(|| format!("writing {}", file.display()))?;
        }
        scarad_record::write_run_plots(&dir, &scenario.path(), scenario.arm.amplifier_limit_nm, &runs)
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
            (Axis::LatchJitter, args.latch_jitter),
            (Axis::CurrentBandwidth, args.current_bandwidth),
            (Axis::Ripple, args.ripple),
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
