//! `vcan-sim`'s command line, in the library so that the man page and shell completions are
//! generated from the same definition (`scarad-packaging`).
// clap makes every doc comment here help text (and the man pages): the types and fields
// that carry none are plumbing the help must not show.
#![allow(missing_docs)]

use crate::sim::Injection;
use clap::{Parser, Subcommand, ValueEnum};
use scarad_control::Mode;
use std::path::PathBuf;

/// Without a subcommand: emulate the arm's two CiA 402 drives on a CAN interface.
#[derive(Parser)]
#[command(
    name = "vcan-sim",
    version,
    about = "The simulated 2-DOF SCARA arm for scarad",
    args_conflicts_with_subcommands = true
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    #[command(flatten)]
    pub drives: DriveArgs,
}

#[derive(clap::Args)]
pub struct DriveArgs {
    /// SocketCAN interface to put the drives on (e.g. vcan0, can0).
    #[arg(long)]
    pub iface: Option<String>,
    /// Arm and drive parameters (TOML); defaults are DESIGN.md §2's arm at paper-line's start.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Advance the plant exactly one cycle per SYNC instead of following the wall clock.
    #[arg(long)]
    pub lockstep: bool,
    /// Write the true plant state at every SYNC to this CSV file.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Serve fault injection on this Unix socket (JSON lines; see the README).
    #[arg(long)]
    pub control_socket: Option<PathBuf>,
    /// Drop a node's TPDOs with a probability: NODE:P (e.g. 1:0.01). Repeatable.
    #[arg(long, value_parser = parse_drop)]
    pub drop_tpdo: Vec<Injection>,
    /// Delay a node's TPDOs with a probability: NODE:P:MS (e.g. 2:0.1:5). Repeatable.
    #[arg(long, value_parser = parse_delay)]
    pub delay_tpdo: Vec<Injection>,
    /// Silence a node from the start (no heartbeat, no PDOs). Repeatable.
    #[arg(long)]
    pub silence: Vec<u8>,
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
pub enum Command {
    /// Run controllers on the simulated arm without any bus and report DESIGN.md §3's metrics.
    Offline(OfflineArgs),
    /// Run controllers offline over a grid of model mismatch, DOB bandwidth, encoder noise, latch jitter, current-loop bandwidth and torque ripple.
    Sweep(SweepArgs),
}

#[derive(Clone, Copy, ValueEnum)]
pub enum ControllerChoice {
    Pd,
    PdDob,
    Proposed,
    Lookahead,
    Topp,
    All,
}

impl ControllerChoice {
    pub fn includes(self, mode: Mode) -> bool {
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
pub fn modes(choices: &[ControllerChoice]) -> Vec<Mode> {
    Mode::ALL.into_iter().filter(|&m| choices.iter().any(|c| c.includes(m))).collect()
}

#[derive(clap::Args)]
pub struct OfflineArgs {
    /// Scenario file (TOML), e.g. examples/paper-line.toml.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Which controller to run.
    #[arg(long, value_enum, default_value = "all")]
    pub controller: ControllerChoice,
    /// Print a JSON array (one object per controller) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write per-controller CSV time series and SVG plots into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override the scenario's PD/DOB rate (Hz).
    #[arg(long)]
    pub pd_rate: Option<f64>,
    /// Override the scenario's modifier rate (Hz).
    #[arg(long)]
    pub modifier_rate: Option<f64>,
    /// Override the scenario's actuation delay (PD periods; 1 models a synchronous RPDO).
    #[arg(long)]
    pub actuation_delay: Option<usize>,
}

/// The axes take comma-separated values. By default each axis is swept with the others at the
/// centre (the scenario's value where a list holds it, else the list's first); `--full` runs
/// every combination.
#[derive(clap::Args)]
pub struct SweepArgs {
    /// Scenario file (TOML), e.g. examples/paper-line.toml.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Which controllers to run.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "all")]
    pub controller: Vec<ControllerChoice>,
    /// Tip payloads the controller does not know (kg).
    #[arg(long, value_name = "KG", value_delimiter = ',', allow_hyphen_values = true, default_values_t = [0.0, 1.0, 2.0, 3.0])]
    pub payload_kg: Vec<f64>,
    /// Relative errors of the controller's nominal inertias (M̂, and topp's masses and inertias).
    #[arg(long, value_name = "E", value_delimiter = ',', allow_hyphen_values = true, default_values_t = [-0.3, 0.0, 0.3])]
    pub inertia_error: Vec<f64>,
    /// Relative errors of the nominal friction (topp's model).
    #[arg(long, value_name = "E", value_delimiter = ',', allow_hyphen_values = true, default_values_t = [-0.3, 0.0, 0.3])]
    pub friction_error: Vec<f64>,
    /// DOB bandwidths for both joints (rad/s) [default: the scenario's].
    #[arg(long, value_name = "RAD_S", value_delimiter = ',', allow_hyphen_values = true)]
    pub dob_bandwidth: Vec<f64>,
    /// Standard deviations of the encoder noise (counts) [default: the scenario's].
    #[arg(long, value_name = "COUNTS", value_delimiter = ',', allow_hyphen_values = true)]
    pub encoder_noise: Vec<f64>,
    /// Half-widths of the encoders' latch jitter around the SYNC (µs) [default: the scenario's].
    #[arg(long, value_name = "US", value_delimiter = ',', allow_hyphen_values = true)]
    pub latch_jitter: Vec<f64>,
    /// Current-loop bandwidths of the amplifiers (Hz; 0 ideal) [default: the scenario's].
    #[arg(long, value_name = "HZ", value_delimiter = ',', allow_hyphen_values = true)]
    pub current_bandwidth: Vec<f64>,
    /// Torque ripple amplitudes, both joints (‰ of their amplifier limits) [default: the scenario's].
    #[arg(long, value_name = "PERMILLE", value_delimiter = ',', allow_hyphen_values = true)]
    pub ripple: Vec<f64>,
    /// Run every combination of the values instead of one axis at a time.
    #[arg(long)]
    pub full: bool,
    /// Override the scenario's simulated time (s).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Print a JSON array (one object per grid point and controller) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write sweep.json, sweep.csv and an SVG plot per swept axis into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
}
