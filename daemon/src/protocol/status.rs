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
