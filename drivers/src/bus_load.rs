//! Bus time: the worst-case length of a classic CAN frame, the bits the cycle's frame set
//! needs, the load that makes at a bit rate and the fastest cycle it allows (DESIGN.md §4),
//! and the count of the frames a node really sent and received. Pure arithmetic; counting
//! never allocates.

use std::time::Duration;

use crate::frame::Frame;

/// SOF 1, identifier 11, RTR 1, IDE 1, r0 1, DLC 4, CRC 15: the bits besides the data that
/// bit stuffing applies to (11-bit identifiers).
const STUFFED_OVERHEAD_BITS: u32 = 34;
/// CRC delimiter 1, ACK slot and delimiter 2, end of frame 7: not stuffed.
const UNSTUFFED_TAIL_BITS: u32 = 10;
/// The intermission between two frames.
const INTERFRAME_BITS: u32 = 3;

/// Worst-case bus time in bits of a classic CAN data frame with an 11-bit identifier and
/// `data_bytes` data bytes (at most 8), the interframe space included: `8n + 47` bits plus a
/// stuff bit after every four equal bits of the `34 + 8n` stuffed ones,
/// `⌊(34 + 8n − 1) / 4⌋`. SYNC (0 bytes) 55, a 4-byte RPDO 95, an 8-byte TPDO 135.
pub const fn frame_bits(data_bytes: usize) -> u32 {
    assert!(data_bytes <= 8, "a classic CAN frame has at most 8 data bytes");
    let data = 8 * data_bytes as u32;
    let stuffed = STUFFED_OVERHEAD_BITS + data;
    stuffed + (stuffed - 1) / 4 + UNSTUFFED_TAIL_BITS + INTERFRAME_BITS
}

/// A frame set: frames sent once per cycle, and frames sent on their own timers
/// (heartbeats), whose share of a cycle depends on the cycle period.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameSet {
    /// Bits of the frames of every cycle (SYNC, RPDOs, TPDOs), worst-case stuffing.
    pub cycle_bits: u32,
    /// Bits per second of the timer-driven frames (bit/s).
    pub periodic_bits_per_s: f64,
}

impl FrameSet {
    /// Adds a frame of `data_bytes` bytes to every cycle.
    pub const fn per_cycle(mut self, data_bytes: usize) -> Self {
        self.cycle_bits += frame_bits(data_bytes);
        self
    }

    /// Adds a frame of `data_bytes` bytes sent every `period` (a zero period: never).
    pub fn every(mut self, data_bytes: usize, period: Duration) -> Self {
        if !period.is_zero() {
            self.periodic_bits_per_s += f64::from(frame_bits(data_bytes)) / period.as_secs_f64();
        }
        self
    }

    /// Bits per cycle of `period`, the timer-driven frames amortized over the cycles.
    pub fn bits_per_cycle(&self, period: Duration) -> f64 {
        f64::from(self.cycle_bits) + self.periodic_bits_per_s * period.as_secs_f64()
    }

    /// The fraction of the bus a cycle of `period` takes at `bitrate` bit/s (1.0 is full).
    pub fn load(&self, period: Duration, bitrate: u32) -> f64 {
        self.bits_per_cycle(period) / (period.as_secs_f64() * f64::from(bitrate))
    }

    /// The highest cycle rate (Hz) at which the frame set fits in `bitrate` bit/s: 100 % load.
    pub fn max_cycle_rate_hz(&self, bitrate: u32) -> f64 {
        (f64::from(bitrate) - self.periodic_bits_per_s).max(0.0) / f64::from(self.cycle_bits.max(1))
    }
}

/// Frames and their worst-case bits, counted as they pass.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameCount {
    /// Frames.
    pub frames: u64,
    /// Their bits, as [`frame_bits`] counts them.
    pub bits: u64,
}

impl FrameCount {
    /// Counts one frame.
    pub fn add(&mut self, frame: &Frame) {
        self.frames += 1;
        self.bits += u64::from(frame_bits(frame.len()));
    }

    /// What was counted since `earlier`, a copy of this count taken before.
    pub fn since(&self, earlier: &FrameCount) -> FrameCount {
        FrameCount { frames: self.frames - earlier.frames, bits: self.bits - earlier.bits }
    }
}

/// What a node put on the bus and what it received.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Traffic {
    /// Frames sent.
    pub sent: FrameCount,
    /// Frames received.
    pub received: FrameCount,
}

impl Traffic {
    /// Both directions' bits.
    pub fn bits(&self) -> u64 {
        self.sent.bits + self.received.bits
    }

    /// What was counted since `earlier`.
    pub fn since(&self, earlier: &Traffic) -> Traffic {
        Traffic { sent: self.sent.since(&earlier.sent), received: self.received.since(&earlier.received) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// DESIGN.md §4's 2-axis cycle: SYNC, two 4-byte RPDOs, two 8-byte TPDOs.
    fn two_axis_cycle() -> FrameSet {
        FrameSet::default().per_cycle(0).per_cycle(4).per_cycle(4).per_cycle(8).per_cycle(8)
    }

    #[test]
    fn frame_lengths_are_the_design_figures() {
        assert_eq!(frame_bits(0), 55, "SYNC");
        assert_eq!(frame_bits(4), 95, "RPDO1");
        assert_eq!(frame_bits(8), 135, "TPDO1");
        // The formula itself, for every length: 8n + 44 + ⌊(34 + 8n − 1)/4⌋ + 3.
        for n in 0..=8u32 {
            assert_eq!(frame_bits(n as usize), 8 * n + 44 + (34 + 8 * n - 1) / 4 + 3, "{n} bytes");
        }
    }

    #[test]
    fn a_two_axis_cycle_is_52_percent_at_1_khz_and_fits_1_94_khz() {
        let set = two_axis_cycle();
        assert_eq!(set.cycle_bits, 515);
        let period = Duration::from_millis(1);
        assert_eq!(set.bits_per_cycle(period), 515.0);
        assert!((set.load(period, 1_000_000) - 0.515).abs() < 1e-12);
        assert_eq!((set.load(period, 1_000_000) * 100.0).round(), 52.0);
        let max = set.max_cycle_rate_hz(1_000_000);
        assert!((max - 1941.75).abs() < 0.01, "{max}");
        // Half the bit rate, half the cycle rate, twice the load.
        assert!((set.max_cycle_rate_hz(500_000) - max / 2.0).abs() < 1e-9);
        assert!((set.load(period, 500_000) - 1.03).abs() < 1e-12);
    }

    #[test]
    fn heartbeats_are_amortized_over_the_cycles() {
        // Master and two drives, each a 1-byte heartbeat every 100 ms: 3 × 65 bit / 0.1 s.
        let set = (0..3).fold(two_axis_cycle(), |s, _| s.every(1, Duration::from_millis(100)));
        assert_eq!(frame_bits(1), 65);
        assert!((set.periodic_bits_per_s - 1950.0).abs() < 1e-9);
        assert!((set.bits_per_cycle(Duration::from_millis(1)) - 516.95).abs() < 1e-9);
        assert!((set.max_cycle_rate_hz(1_000_000) - (1e6 - 1950.0) / 515.0).abs() < 1e-9);
        assert_eq!(set.every(1, Duration::ZERO), set, "a disabled heartbeat costs nothing");
    }

    #[test]
    fn counts_frames_by_their_length() {
        let mut traffic = Traffic::default();
        let before = traffic;
        traffic.sent.add(&Frame::from_raw(0x080, &[]).unwrap());
        traffic.received.add(&Frame::from_raw(0x181, &[0; 8]).unwrap());
        traffic.received.add(&Frame::from_raw(0x182, &[0; 8]).unwrap());
        let d = traffic.since(&before);
        assert_eq!(d.sent, FrameCount { frames: 1, bits: 55 });
        assert_eq!(d.received, FrameCount { frames: 2, bits: 270 });
        assert_eq!(d.bits(), 325);
    }
}
