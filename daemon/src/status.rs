//! The non-real-time view of the control thread: the latest telemetry, the wake-up latency
//! histogram and overrun count, the bus accounting, and the status document `status` returns.

use crate::messages::Telemetry;
use crate::protocol::{
    ArmState, BusStatus, EncoderZero, Fault, LatencySummary, PathProgress, ProgramStatus, Status, StopCategory,
};
use scarad_control::{Cartesian, MotionKind, Path};
use scarad_drivers::FrameSet;
use std::time::Duration;

/// Latency histogram bins: 1 µs wide up to this, then one overflow bin (µs).
const HISTOGRAM_RANGE_US: usize = 20_000;

/// A fixed-bin histogram of wake-up latencies.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    bins: Vec<u64>,
    count: u64,
    sum_us: f64,
    max_us: f64,
    min_us: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            bins: vec![0; HISTOGRAM_RANGE_US + 1],
            count: 0,
            sum_us: 0.0,
            max_us: 0.0,
            min_us: f64::INFINITY,
        }
    }
}

impl LatencyHistogram {
    /// Adds one sample (µs).
    pub fn record(&mut self, us: f64) {
        let bin = (us.max(0.0) as usize).min(HISTOGRAM_RANGE_US);
        self.bins[bin] += 1;
        self.count += 1;
        self.sum_us += us;
        self.max_us = self.max_us.max(us);
        self.min_us = self.min_us.min(us);
    }

    fn percentile(&self, p: f64) -> f64 {
        let rank = ((p * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (bin, n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= rank {
                // The bin's upper edge, capped by the true maximum.
                return ((bin + 1) as f64).min(self.max_us);
            }
        }
        self.max_us
    }

    /// The summary, or `None` before the first sample.
    pub fn summary(&self) -> Option<LatencySummary> {
        (self.count > 0).then(|| LatencySummary {
            samples: self.count,
            min_us: self.min_us,
            mean_us: self.sum_us / self.count as f64,
            p50_us: self.percentile(0.5),
            p99_us: self.percentile(0.99),
            p999_us: self.percentile(0.999),
            max_us: self.max_us,
        })
    }
}

/// The bus the daemon's frames use: its bit rate, the configured frame set and the cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusBudget {
    /// Bit rate (bit/s).
    pub bitrate: u32,
    /// The configured frames.
    pub frames: FrameSet,
    /// The bus cycle.
    pub period: Duration,
}

impl BusBudget {
    fn status(&self, latest: Option<&Telemetry>) -> BusStatus {
        let percent_of = |bits: f64| 100.0 * bits / (self.period.as_secs_f64() * f64::from(self.bitrate));
        let expected = self.frames.bits_per_cycle(self.period);
        let measured = latest.filter(|t| t.cycle > 0).map(|t| t.bus_bits as f64 / t.cycle as f64);
        BusStatus {
            bitrate_bit_s: self.bitrate,
            expected_bits_per_cycle: expected,
            expected_load_percent: percent_of(expected),
            measured_bits_per_cycle: measured,
            measured_load_percent: measured.map(percent_of),
            max_cycle_rate_hz: self.frames.max_cycle_rate_hz(self.bitrate),
        }
    }
}

/// Follows a path motion's telemetry: how far along the reference is, and how far the tip is
/// from the path.
#[derive(Debug, Clone, Copy)]
struct PathFollower {
    path: Path,
    /// The last cycle taken (s, controller time).
    last_t_s: Option<f64>,
    progress: PathProgress,
}

impl PathFollower {
    fn new(path: Path) -> Self {
        let progress = PathProgress { length_m: path.length_m(), along_m: 0.0, deviation_m: 0.0, max_deviation_m: 0.0 };
        PathFollower { path, last_t_s: None, progress }
    }

    /// Takes a cycle of the motion: while it follows the path and while it stops along it.
    fn observe(&mut self, t: &Telemetry) {
        let following = matches!(t.motion, MotionKind::Path | MotionKind::Stopping)
            && matches!(t.state, ArmState::Moving | ArmState::Stopping);
        if !following {
            return;
        }
        // The reference's arc length, from its speed: a closed path's end is its start.
        if let Some(last) = self.last_t_s {
            let along = self.progress.along_m + t.modified_speed_m_s * (t.t_s - last).max(0.0);
            self.progress.along_m = along.min(self.progress.length_m);
        }
        self.last_t_s = Some(t.t_s);
        let deviation = self.path.distance(&Cartesian::from(t.tip_m));
        self.progress.deviation_m = deviation;
        self.progress.max_deviation_m = self.progress.max_deviation_m.max(deviation);
    }

    /// Once the arm holds at the end: all the way along.
    fn arrived(&mut self) {
        self.progress.along_m = self.progress.length_m;
    }
}

/// Everything the daemon knows about the control thread's recent past.
#[derive(Debug)]
pub struct Tracker {
    latest: Option<Telemetry>,
    latency: LatencyHistogram,
    compute: LatencyHistogram,
    work: LatencyHistogram,
    overruns: u64,
    cycles_seen: u64,
    bus: BusBudget,
    /// The path motion in progress, or the last one.
    path: Option<PathFollower>,
}

impl Tracker {
    /// A tracker with nothing observed yet, for a daemon on `bus`.
    pub fn new(bus: BusBudget) -> Self {
        Tracker {
            latest: None,
            latency: LatencyHistogram::default(),
            compute: LatencyHistogram::default(),
            work: LatencyHistogram::default(),
            overruns: 0,
            cycles_seen: 0,
            bus,
            path: None,
        }
    }

    /// Takes one cycle's telemetry.
    pub fn observe(&mut self, t: &Telemetry) {
        self.latency.record(t.latency_us);
        self.compute.record(t.compute_us);
        self.work.record(t.compute_us - t.tpdo_wait_us);
        self.overruns += u64::from(t.overrun);
        self.cycles_seen += 1;
        if let Some(f) = self.path.as_mut() {
            let was_moving = self.latest.is_some_and(|l| l.state == ArmState::Moving);
            f.observe(t);
            if was_moving && t.state == ArmState::Holding {
                f.arrived();
            }
        }
        self.latest = Some(*t);
    }

    /// Follows `path` from the next cycle of a path motion on: the motion about to start.
    pub fn follow(&mut self, path: Path) {
        self.path = Some(PathFollower::new(path));
    }

    /// The path motion in progress, or the last one.
    pub fn path_progress(&self) -> Option<PathProgress> {
        self.path.map(|f| f.progress)
    }

    /// The latest telemetry.
    pub fn latest(&self) -> Option<&Telemetry> {
        self.latest.as_ref()
    }

    /// How many cycles were observed.
    pub fn cycles_seen(&self) -> u64 {
        self.cycles_seen
    }

    /// The status document.
    pub fn status(&self, recording: Option<String>, zero: [EncoderZero; 2], program: Option<ProgramStatus>) -> Status {
        Status {
            telemetry: self.latest,
            fault_text: self.latest.and_then(|t| Some(fault_text(&t.fault?, t.stop_category))),
            overruns: self.overruns,
            latency: self.latency.summary(),
            compute: self.compute.summary(),
            work: self.work.summary(),
            bus: self.bus.status(self.latest.as_ref()),
            recording,
            zero,
            path: self.path_progress(),
            program,
        }
    }
}

/// A fault as the status shows it: what happened and how it stops the arm.
fn fault_text(fault: &Fault, category: Option<StopCategory>) -> String {
    match category {
        Some(StopCategory::Zero) => format!("{fault} (stop category 0: torque off, brakes closed)"),
        Some(StopCategory::One) => format!("{fault} (stop category 1: controlled stop)"),
        None => fault.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = LatencyHistogram::default();
        for us in 0..1000 {
            h.record(us as f64 + 0.5);
        }
        let s = h.summary().unwrap();
        assert_eq!(s.samples, 1000);
        assert!((s.mean_us - 500.0).abs() < 1e-9);
        assert_eq!(s.p50_us, 500.0);
        assert_eq!(s.p99_us, 990.0);
        assert_eq!(s.p999_us, 999.0);
        assert_eq!(s.max_us, 999.5);
        assert_eq!(s.min_us, 0.5);
        h.record(1e6);
        assert_eq!(h.summary().unwrap().max_us, 1e6, "overflow keeps the true maximum");
    }
}
