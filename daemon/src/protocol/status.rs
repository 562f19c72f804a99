//! The `status` document: the latest telemetry, the fault as text, the cycle timing and the
//! bus accounting.

use super::Telemetry;
use serde::{Deserialize, Serialize};

/// The `status` document.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct Status {
    /// The latest cycle's telemetry.
    pub telemetry: Option<Telemetry>,
    /// The latched fault, as text.
    pub fault_text: Option<String>,
    /// Cycles that overran their period.
    pub overruns: u64,
    /// Wake-up latency (µs).
    pub latency: Option<LatencySummary>,
    /// Wake-up to RPDOs sent, the wait for the TPDOs included (µs).
    pub compute: Option<LatencySummary>,
    /// The cycle's own work: `compute` less the wait for the TPDOs (µs).
    pub work: Option<LatencySummary>,
    /// Bus accounting.
    pub bus: BusStatus,
    /// Whether a recording is being written, and where.
    pub recording: Option<String>,
    /// Each joint's encoder zero.
    #[serde(default)]
    pub zero: [EncoderZero; 2],
    /// The path motion in progress, or the last one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<PathProgress>,
    /// The G-code program in progress, or the last one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub program: Option<ProgramStatus>,
}

/// How far along its path a path motion is, and how far the tip has been from the path.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct PathProgress {
    /// The path's length (m).
    pub length_m: f64,
    /// How far along it the reference is (m).
    pub along_m: f64,
    /// The tip's distance from the path now (m).
    pub deviation_m: f64,
    /// ... and at most, so far (m).
    pub max_deviation_m: f64,
}

/// Where a G-code program is.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct ProgramStatus {
    /// Its name, as `run` gave it.
    pub name: String,
    /// The step running (1-based; the last one once it has ended).
    pub step: usize,
    /// Its steps.
    pub steps: usize,
    /// The source line of the step running.
    pub line: usize,
    /// Running, or how it ended.
    pub state: ProgramState,
    /// Why it stopped or failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
    /// The tip's largest distance from the program's paths so far (m).
    pub max_deviation_m: f64,
}

/// A program's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ProgramState {
    /// Its steps are running.
    Running,
    /// It ran to its end.
    Completed,
    /// A stop, a disable or an e-stop ended it.
    Stopped,
    /// A fault, or a motion the control thread refused, ended it.
    Failed,
}

/// A joint's encoder zero: the count at 0°.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
pub struct EncoderZero {
    /// The zero in use (counts).
    pub offset_counts: i32,
    /// Taught with `scaractl zero` (else `drives.offset_counts`).
    pub taught: bool,
    /// A zero taught since scarad started, applied when it next starts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_start_offset_counts: Option<i32>,
}

/// cyclictest-style summary (µs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Samples.
    pub samples: u64,
    /// Minimum (µs).
    pub min_us: f64,
    /// Mean (µs).
    pub mean_us: f64,
    /// Median (µs).
    pub p50_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// 99.9th percentile (µs).
    pub p999_us: f64,
    /// Maximum (µs).
    pub max_us: f64,
}

/// Bus accounting in the status: what the configured frames need and what the cycles sent
/// and received, in worst-case bit-stuffed bits (DESIGN.md §4).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct BusStatus {
    /// Bit rate (bit/s).
    pub bitrate_bit_s: u32,
    /// Bits per cycle of the configured frame set, heartbeats amortized.
    pub expected_bits_per_cycle: f64,
    /// The bus load that makes at the cycle rate (%).
    pub expected_load_percent: f64,
    /// Bits per cycle of the frames the control loop really sent and received (heartbeats
    /// and EMCYs included), `None` before the first cycle.
    pub measured_bits_per_cycle: Option<f64>,
    /// The bus load that makes at the cycle rate (%).
    pub measured_load_percent: Option<f64>,
    /// The highest cycle rate the configured frame set allows at this bit rate (Hz).
    pub max_cycle_rate_hz: f64,
}
