//! `scarad`: the real-time daemon that owns the arm.

use anyhow::{bail, Context};
use clap::Parser;
use scarad::cli::Cli;
use scarad::config::Config;
use std::io::IsTerminal;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// The log level of the measurements and the configuration check.
const QUIET: &str = "warn,vcan_sim::runner=error";

/// Logs to the journal under systemd, else to stderr; `RUST_LOG` overrides `level`.
fn init_logging(level: &str) {
    use tracing_subscriber::prelude::*;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| level.into());
    // Under systemd (stderr is the journal), log to journald with structured fields.
    let journal = std::env::var_os("JOURNAL_STREAM").and_then(|_| tracing_journald::layer().ok());
    let registry = tracing_subscriber::registry().with(filter);
    match journal {
        Some(layer) => registry.with(layer).init(),
        None => registry
            .with(
                tracing_subscriber::fmt::layer()
                    .with_writer(std::io::stderr)
                    .with_ansi(std::io::stderr().is_terminal()),
            )
            .init(),
    }
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("scarad: {}", scarad::error_text::one_line(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Some(command) => subcommand(command),
        None => {
            init_logging("info");
            let file = cli.config.context("say which configuration to run: scarad --config FILE (or `scarad demo`)")?;
            let config = Config::load(&file)?;
            if scarad::user::is_root() && !cli.allow_root {
                bail!(
                    "refusing to run as root: every client of the control socket would command a root process; \
                     run it as its own user (the systemd unit uses user scarad), or pass --allow-root"
                );
            }
            scarad::daemon::run(config, Arc::new(AtomicBool::new(false))).map(drop)
        }
    }
}

/// The subcommands: all but `check-config` run on the embedded simulated arm.
fn subcommand(command: scarad::cli::Command) -> anyhow::Result<()> {
    use scarad::cli::Command;
    match command {
        Command::CheckConfig { file, probe } => {
            // The embedded arm's bus warnings are not the configuration's.
            init_logging(QUIET);
            print!("{}", scarad::check_config::report(&file, probe)?);
            Ok(())
        }
        #[cfg(feature = "sim")]
        Command::Demo { out, scenario } => {
            // Allowed as root (CI runs everything as root): the demo's daemon drives only its
            // own in-process simulated arm.
            if scarad::user::is_root() {
                eprintln!("scarad demo: warning: running as root (it needs no privileges)");
            }
            scarad::demo::run(&out, scenario.as_deref())
        }
        #[cfg(feature = "sim")]
        Command::Latency { period, duration, priority, cpu, json } => {
            // Warnings only (the one-time word on missing real-time privileges); not the
            // simulated arm's about its bus, which a measurement does not need.
            init_logging(QUIET);
            let settings = scarad::latency::Settings { period, duration, priority, cpu };
            let live = scarad::live::Live::bar("latency", json);
            let report =
                scarad::latency::run(settings, |fraction, moves| live.show(fraction, format!("{moves} moves")));
            drop(live);
            let report = report?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                println!("{report}");
            }
            Ok(())
        }
        #[cfg(feature = "sim")]
        Command::BenchMemory { duration } => {
            init_logging(QUIET);
            scarad::memory::run(duration)
        }
    }
}
