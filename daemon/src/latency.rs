//! `scarad latency`: the control thread's wake-up latency in cyclictest's terms. The daemon
//! runs in-process as it runs on a controller PC, with the real control thread (SCHED_FIFO,
//! affinity, mlockall, absolute-deadline sleeps, DESIGN.md §5) clock-paced on the in-memory
//! bus against the embedded simulated arm, which drives paper-line in every mode meanwhile;
//! the figures are the status's own latency histogram.

use crate::inprocess::{self, InProcess};
use crate::protocol::LatencySummary;
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::time::{Duration, Instant};

/// What to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Settings {
    /// The cycle period.
    pub period: Duration,
    /// How long to measure.
    pub duration: Duration,
    /// SCHED_FIFO priority of the control thread.
    pub priority: i32,
    /// The CPU the control thread is pinned to.
    pub cpu: Option<usize>,
}

/// The result, as `--json` prints it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// The cycle period (µs).
    pub period_us: u64,
    /// How long the moves ran (s).
    pub duration_s: f64,
    /// SCHED_FIFO priority asked for.
    pub priority: i32,
    /// The CPU the control thread and the simulated drives ran on (`None`: any).
    pub cpu: Option<usize>,
    /// Cycles that overran their period.
    pub overruns: u64,
    /// paper-line moves driven meanwhile.
    pub moves: u64,
    /// Faults met meanwhile (each reset).
    pub faults: u64,
    /// Wake-up latency (µs), one sample per cycle.
    pub latency: LatencySummary,
}

/// Runs the measurement; `progress` hears, after each move, the fraction of the duration
/// gone and the moves so far.
pub fn run(settings: Settings, mut progress: impl FnMut(f64, u64)) -> anyhow::Result<Report> {
    let mut config = inprocess::clock_config(settings.period, settings.priority)?;
    config.realtime.cpu = settings.cpu;
    let cpu = crate::embedded_sim::shared_cpu(&config);
    let scenario = inprocess::paper_line()?;
    let mut daemon = InProcess::start(&config)?;
    let started = Instant::now();
    let mut moves = 0;
    let rounds = inprocess::demo_moves(&mut daemon.client, &scenario, started + settings.duration, |_| {
        moves += 1;
        progress(started.elapsed().as_secs_f64() / settings.duration.as_secs_f64(), moves);
    });
    let status = daemon.status();
    let stopped = daemon.stop();
    let (rounds, status) = (rounds?, status?);
    stopped?;
    let latency = status.latency.context("the status has no latency samples")?;
    check_workload(rounds.moves, rounds.faults, started.elapsed())?;
    Ok(Report {
        period_us: settings.period.as_micros() as u64,
        duration_s: started.elapsed().as_secs_f64(),
        priority: settings.priority,
        cpu,
        overruns: status.overruns,
        moves: rounds.moves,
        faults: rounds.faults,
        latency,
    })
}

/// Latency figures are only those of a working controller: a run whose paper-line moves did
/// not run, or faulted, is refused with what went wrong instead of being reported.
fn check_workload(moves: u64, faults: u64, ran: Duration) -> anyhow::Result<()> {
    if moves == 0 || faults > 0 {
        anyhow::bail!(
            "the workload failed ({moves} paper-line moves, {faults} faults in {:.1} s): its latency figures would \
             not be those of a working controller; see the log (RUST_LOG=info) and run it again on a quieter machine",
            ran.as_secs_f64()
        );
    }
    Ok(())
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.latency;
        let cpu = self.cpu.map_or("any CPU".to_string(), |c| format!("CPU {c}"));
        writeln!(
            f,
            "scarad latency: period {} µs, SCHED_FIFO priority {}, {cpu}, {:.1} s, {} paper-line moves, {} faults",
            self.period_us, self.priority, self.duration_s, self.moves, self.faults
        )?;
        write!(
            f,
            "wake-up latency (µs): samples {}  min {:.1}  mean {:.1}  p50 {:.0}  p99 {:.0}  p99.9 {:.0}  max {:.1}  \
             overruns {}",
            l.samples, l.min_us, l.mean_us, l.p50_us, l.p99_us, l.p999_us, l.max_us, self.overruns
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_whose_workload_failed_is_not_reported() {
        let ran = Duration::from_secs(30);
        assert!(check_workload(12, 0, ran).is_ok());
        let e = check_workload(0, 13, ran).unwrap_err().to_string();
        assert!(e.starts_with("the workload failed (0 paper-line moves, 13 faults in 30.0 s)"), "{e}");
        assert!(check_workload(12, 1, ran).is_err(), "a fault");
        assert!(check_workload(0, 0, ran).is_err(), "no move");
    }
}
