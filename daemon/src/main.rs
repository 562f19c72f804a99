//! `scarad`: the real-time daemon that owns the arm.

use anyhow::Context;
use clap::Parser;
use scarad::cli::{Cli, Command};
use scarad::config::Config;
use std::io::IsTerminal;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

fn init_logging() {
    use tracing_subscriber::prelude::*;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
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

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Demo { out }) => scarad::demo::run(&out),
        None => {
            init_logging();
            let file = cli.config.context("say which configuration to run: scarad --config FILE (or `scarad demo`)")?;
            let config = Config::load(&file)?;
            scarad::daemon::run(config, Arc::new(AtomicBool::new(false))).map(drop)
        }
    }
}
