//! `scarad`'s command line, in the library so that the man page and shell completions are
//! generated from the same definition (`scarad-packaging`).
// clap makes every doc comment here help text (and the man pages): the types and fields
// that carry none are plumbing the help must not show.
#![allow(missing_docs)]

use clap::{Parser, Subcommand};
use std::path::PathBuf;
#[cfg(feature = "sim")]
use std::time::Duration;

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
    /// Run the daemon as root. It refuses to by default: anyone who can write to its socket
    /// or recording directory would be talking to root, and the systemd unit runs it as user
    /// scarad with only the capabilities it needs (CAP_SYS_NICE, CAP_IPC_LOCK).
    #[arg(long)]
    pub allow_root: bool,
}

#[derive(Subcommand)]
pub enum Command {
    /// Checks a configuration file as the daemon does at start (every key, the drives' data
    /// sheets), and prints what it configures on each drive. With --probe it also asks the
    /// drives on its bus what they are (device type, identity, rated torque), by SDO only:
    /// nothing is written to them and nothing is enabled. Exits non-zero, naming the key or
    /// the object, where anything does not fit.
    CheckConfig {
        /// The configuration file, e.g. /etc/scarad/scarad.toml.
        file: PathBuf,
        /// Ask the drives on the bus too (refused where another master, a running daemon, is
        /// heard on it).
        #[arg(long)]
        probe: bool,
    },
    #[cfg(feature = "sim")]
    /// The paper's experiment through the full stack on the embedded simulated arm: each
    /// controller drives paper-line; prints the metrics, writes CSV and SVG plots.
    Demo {
        /// Directory for the CSV files and plots.
        #[arg(long, default_value = "target/demo")]
        out: PathBuf,
        /// A scenario file to drive instead of paper-line: its path and profile, and its
        /// `[arm]`, `[encoder]`, `[amplifier]` and `[controller]` for the embedded arm and scarad's
        /// controller (at the 1 kHz bus cycle, whatever its `[rates]`).
        #[arg(long)]
        scenario: Option<PathBuf>,
    },
    #[cfg(feature = "sim")]
    /// Measures the control thread's wake-up latency the way cyclictest does: the real
    /// control thread (SCHED_FIFO, CPU affinity, locked memory, absolute-deadline sleeps)
    /// runs the full cycle on the in-memory bus against the embedded simulated arm, which
    /// drives paper-line in every mode meanwhile; prints min, mean, p50, p99, p99.9 and max
    /// (µs) and the overruns. Without the privilege for SCHED_FIFO or mlockall it says so
    /// once and measures anyway.
    Latency {
        /// Cycle period, e.g. 1ms or 500us (250us to 100ms).
        #[arg(long, default_value = "1ms", value_parser = period)]
        period: Duration,
        /// How long to measure, e.g. 30s or 5m.
        #[arg(long, default_value = "30s", value_parser = duration)]
        duration: Duration,
        /// SCHED_FIFO priority of the control thread (1 to 99).
        #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(i32).range(1..=99))]
        priority: i32,
        /// Pin the control thread and the simulated drives to this CPU (default: the last one).
        #[arg(long, value_parser = cpu_number)]
        cpu: Option<usize>,
        /// Print the summary as one JSON document.
        #[arg(long)]
        json: bool,
    },
    #[cfg(feature = "sim")]
    /// Watches the process's resident memory (VmRSS, VmHWM) after bring-up and while the
    /// embedded simulated arm drives paper-line in every mode, clock-paced at 1 kHz, for the
    /// duration; fails if it grew by more than 1 % after the first round of moves.
    BenchMemory {
        /// How long to run the moves, e.g. 10m.
        #[arg(long, default_value = "10m", value_parser = duration)]
        duration: Duration,
    },
}

#[cfg(feature = "sim")]
/// A human-readable duration (`humantime`: 30s, 10m, 1m30s) of at least one second.
fn duration(text: &str) -> Result<Duration, String> {
    match humantime::parse_duration(text) {
        Ok(d) if d >= Duration::from_secs(1) => Ok(d),
        Ok(_) => Err("must be at least 1s".into()),
        Err(e) => Err(format!("{e} (e.g. 30s, 10m)")),
    }
}

#[cfg(feature = "sim")]
/// A cycle period (`humantime`: 1ms, 500us) the daemon can run: 250 µs (4 kHz) to 100 ms.
fn period(text: &str) -> Result<Duration, String> {
    match humantime::parse_duration(text) {
        Ok(d) if (Duration::from_micros(250)..=Duration::from_millis(100)).contains(&d) => Ok(d),
        Ok(d) => Err(format!("{d:?} is outside 250us..=100ms (4 kHz to 10 Hz)")),
        Err(e) => Err(format!("{e} (e.g. 1ms, 500us)")),
    }
}

#[cfg(feature = "sim")]
/// A CPU number a thread can be pinned to.
fn cpu_number(text: &str) -> Result<usize, String> {
    let limit = crate::realtime::CPU_LIMIT;
    match text.parse::<usize>() {
        Ok(cpu) if cpu < limit => Ok(cpu),
        _ => Err(format!("must be a CPU number, below {limit}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn root_is_allowed_on_the_run_command_only() {
        let cli = Cli::try_parse_from(["scarad", "--config", "a.toml", "--allow-root"]).unwrap();
        assert!(cli.allow_root && cli.command.is_none());
        assert!(!Cli::try_parse_from(["scarad", "--config", "a.toml"]).unwrap().allow_root);
        #[cfg(feature = "sim")]
        assert!(Cli::try_parse_from(["scarad", "demo", "--allow-root"]).is_err());
        #[cfg(feature = "sim")]
        assert!(matches!(
            Cli::try_parse_from(["scarad", "demo", "--scenario", "x.toml"]).unwrap().command,
            Some(Command::Demo { scenario: Some(file), .. }) if file == std::path::Path::new("x.toml")
        ));
    }

    #[cfg(feature = "sim")]
    #[test]
    fn periods_and_durations_are_checked() {
        assert_eq!(period("1ms"), Ok(Duration::from_millis(1)));
        assert_eq!(period("500us"), Ok(Duration::from_micros(500)));
        assert!(period("100us").unwrap_err().contains("outside"));
        assert!(period("1 s").is_err());
        assert!(period("fast").unwrap_err().contains("e.g."));
        assert_eq!(duration("10m"), Ok(Duration::from_secs(600)));
        assert!(duration("10ms").unwrap_err().contains("at least"));
    }

    #[cfg(feature = "sim")]
    #[test]
    fn latency_defaults() {
        let cli = Cli::try_parse_from(["scarad", "latency"]).unwrap();
        let Some(Command::Latency { period, duration, priority, cpu, json }) = cli.command else { panic!() };
        assert_eq!(
            (period, duration, priority, cpu, json),
            (Duration::from_millis(1), Duration::from_secs(30), 80, None, false)
        );
        assert!(Cli::try_parse_from(["scarad", "latency", "--period", "0"]).is_err());
        assert!(Cli::try_parse_from(["scarad", "latency", "--priority", "100"]).is_err());
        let e = Cli::try_parse_from(["scarad", "latency", "--cpu", "5000"]).err().unwrap().to_string();
        assert!(e.contains("below 1024"), "{e}");
    }
}
