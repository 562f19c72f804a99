//! `scarad`'s command line, in the library so that the man page and shell completions are
//! generated from the same definition (`scarad-packaging`).

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "scarad",
    version,
    about = "Real-time controller daemon for a 2-DOF SCARA arm on CANopen CiA 402 drives",
    args_conflicts_with_subcommands = true
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Configuration file (TOML), e.g. /etc/scarad/scarad.toml; see systemd/scarad.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(Subcommand)]
pub enum Command {
    /// The paper's experiment through the full stack on the embedded simulated arm: each
    /// controller drives paper-line; prints the metrics, writes CSV and SVG plots.
    Demo {
        /// Directory for the CSV files and plots.
        #[arg(long, default_value = "target/demo")]
        out: PathBuf,
    },
}
