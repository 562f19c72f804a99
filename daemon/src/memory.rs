//! `scarad bench-memory`: the process's resident memory after bring-up and while the
//! embedded simulated arm drives paper-line in every mode, clock-paced at 1 kHz. Memory that
//! grows with the moves is a leak (or a buffer without a bound); it must stay flat.

use crate::inprocess::{self, InProcess};
use anyhow::{bail, Context};
use std::time::{Duration, Instant};

/// The 1 % the resident memory may grow by after the first round of moves.
pub const ALLOWED_GROWTH: f64 = 0.01;
/// How often a sample is printed.
const PRINT_EVERY: Duration = Duration::from_secs(30);

/// Resident memory from `/proc/self/status` (KiB).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Resident {
    /// VmRSS: resident now (KiB).
    pub rss_kib: u64,
    /// VmHWM: the high-water mark of VmRSS (KiB).
    pub hwm_kib: u64,
}

impl Resident {
    /// Parses the VmRSS and VmHWM lines of a `/proc/<pid>/status` text.
    pub fn parse(status: &str) -> Option<Resident> {
        let field = |name: &str| {
            status.lines().find_map(|l| l.strip_prefix(name)?.trim().strip_suffix("kB")?.trim().parse().ok())
        };
        Some(Resident { rss_kib: field("VmRSS:")?, hwm_kib: field("VmHWM:")? })
    }

    /// This process's, now.
    pub fn now() -> anyhow::Result<Resident> {
        let text = std::fs::read_to_string("/proc/self/status").context("reading /proc/self/status")?;
        Resident::parse(&text).context("/proc/self/status has no VmRSS or VmHWM")
    }
}

/// Relative growth from `from` to `to`.
fn growth(from: u64, to: u64) -> f64 {
    (to as f64 - from as f64) / from as f64
}

/// Runs the moves for `duration`, printing samples; fails on growth beyond 1 %.
pub fn run(duration: Duration) -> anyhow::Result<()> {
    let config = inprocess::clock_config(Duration::from_millis(1), 80)?;
    let scenario = inprocess::paper_line()?;
    let mut daemon = InProcess::start(&config)?;
    let brought_up = Resident::now()?;
    println!("after bring-up: VmRSS {} KiB, VmHWM {} KiB", brought_up.rss_kib, brought_up.hwm_kib);
    let started = Instant::now();
    let mut first: Option<Resident> = None;
    let mut last = brought_up;
    let mut peak_rss = 0;
    let mut printed = started;
    let mut failure = None;
    let rounds = inprocess::demo_moves(&mut daemon.client, &scenario, started + duration, |_| match Resident::now() {
        Ok(r) => {
            last = r;
            let is_first = first.is_none();
            let base = *first.get_or_insert(r);
            peak_rss = peak_rss.max(r.rss_kib);
            if is_first || printed.elapsed() >= PRINT_EVERY {
                printed = Instant::now();
                println!(
                    "{:7.1} s: VmRSS {} KiB ({:+.2} % since the first round), VmHWM {} KiB",
                    started.elapsed().as_secs_f64(),
                    r.rss_kib,
                    100.0 * growth(base.rss_kib, r.rss_kib),
                    r.hwm_kib
                );
            }
        }
        Err(e) => failure = Some(e),
    });
    let stopped = daemon.stop();
    let rounds = rounds?;
    stopped?;
    if let Some(e) = failure {
        return Err(e);
    }
    let Some(first) = first else { bail!("no move finished in {duration:?}") };
    let end_growth = growth(first.rss_kib, last.rss_kib);
    let peak_growth = growth(first.rss_kib, peak_rss);
    println!(
        "{} moves ({} faults) in {:.0} s: VmRSS after bring-up {} KiB, after the first round {} KiB, at the end {} KiB \
         ({:+.2} %), peak {:+.2} %; VmHWM at the end {} KiB",
        rounds.moves,
        rounds.faults,
        started.elapsed().as_secs_f64(),
        brought_up.rss_kib,
        first.rss_kib,
        last.rss_kib,
        100.0 * end_growth,
        100.0 * peak_growth,
        last.hwm_kib
    );
    if peak_growth > ALLOWED_GROWTH {
        bail!("resident memory grew by {:.2} % (allowed {:.0} %)", 100.0 * peak_growth, 100.0 * ALLOWED_GROWTH);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_vmrss_and_vmhwm() {
        let text = "Name:\tscarad\nVmPeak:\t  20000 kB\nVmHWM:\t    9000 kB\nVmRSS:\t    8500 kB\n";
        assert_eq!(Resident::parse(text), Some(Resident { rss_kib: 8500, hwm_kib: 9000 }));
        assert_eq!(Resident::parse("VmRSS:\t1 kB\n"), None);
        let own = Resident::now().unwrap();
        assert!(own.rss_kib > 0 && own.hwm_kib >= own.rss_kib);
    }
}
