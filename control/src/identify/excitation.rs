//! The excitation for frequency-response identification: a random-phase multisine whose lines
//! are harmonics of one base frequency, so each period is a whole number of control samples and
//! a period-long FFT segment sees each line on one bin, with no leakage.
//!
//! The lines are log-spaced over the band, with Schroeder's phases, which keep the crest factor
//! low, so the joint gets the most excitation for the torque it may use.
//!
//! Everything here is fixed-size (`Copy`): the real-time cycle samples it without allocating.

use std::f64::consts::TAU;

/// At most this many lines.
pub const MAX_LINES: usize = 32;
/// A periodic multisine over `N` samples, `τ(k) = a Σ_i cos(2π h_i k / N + φ_i)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Multisine {
    harmonics: [u32; MAX_LINES],
    phases_rad: [f64; MAX_LINES],
    count: usize,
    /// `a`: the amplitude of every line (N m).
    amplitude_nm: f64,
    period_samples: u32,
    sample_period_s: f64,
}

impl Multisine {
    /// Up to `max_lines` log-spaced harmonics of `1 / (period_samples · sample_period_s)`
    /// between harmonic `lowest` and `highest` (inclusive), scaled to peak at `peak_nm`. The
    /// caller has checked `1 ≤ lowest < highest < period_samples / 2` and
    /// `2 ≤ max_lines ≤ MAX_LINES`.
    pub fn schroeder(
        lowest: u32,
        highest: u32,
        max_lines: usize,
        period_samples: u32,
        sample_period_s: f64,
        peak_nm: f64,
    ) -> Multisine {
        debug_assert!(1 <= lowest && lowest < highest && 2 * highest < period_samples);
        debug_assert!((2..=MAX_LINES).contains(&max_lines));
        let mut harmonics = [0; MAX_LINES];
        let mut count = 0;
        let ratio = f64::from(highest) / f64::from(lowest);
        for i in 0..max_lines {
            let wanted = (f64::from(lowest) * ratio.powf(i as f64 / (max_lines - 1) as f64)).round() as u32;
            // At the low end the log grid is finer than the harmonics: take the next one up.
            let harmonic = if count > 0 { wanted.max(harmonics[count - 1] + 1) } else { wanted };
            if harmonic > highest {
                break;
            }
            harmonics[count] = harmonic;
            count += 1;
        }
        let mut phases = [0.0; MAX_LINES];
        // Schroeder (1970): φ_i = −π i (i − 1) / K for K lines of equal power, i = 1..K.
        for (i, phase) in phases[..count].iter_mut().enumerate() {
            *phase = -std::f64::consts::PI * (i * (i + 1)) as f64 / count as f64;
        }
        let mut m =
            Multisine { harmonics, phases_rad: phases, count, amplitude_nm: 1.0, period_samples, sample_period_s };
        m.amplitude_nm = peak_nm / m.peak_nm();
        m
    }

    /// The largest torque over a period (N m, magnitude).
    pub fn peak_nm(&self) -> f64 {
        (0..u64::from(self.period_samples)).map(|k| self.sample_nm(k).abs()).fold(0.0, f64::max)
    }

    /// The torque at control sample `k` after the start (N m).
    pub fn sample_nm(&self, k: u64) -> f64 {
        let n = u64::from(self.period_samples);
        // Reduced modulo the period first, so the phase stays exact however long it runs.
        let k = k % n;
        let sum = self.harmonics().iter().zip(&self.phases_rad).fold(0.0, |sum, (&h, phase)| {
            let turns = (u64::from(h) * k % n) as f64 / n as f64;
            sum + (TAU * turns + phase).cos()
        });
        self.amplitude_nm * sum
    }

    /// The excited harmonics of the base frequency.
    pub fn harmonics(&self) -> &[u32] {
        &self.harmonics[..self.count]
    }

    /// Samples per period.
    pub fn period_samples(&self) -> u32 {
        self.period_samples
    }

    /// The period (s).
    pub fn period_s(&self) -> f64 {
        f64::from(self.period_samples) * self.sample_period_s
    }

    /// The frequency of harmonic `h` (Hz).
    pub fn frequency_hz(&self, harmonic: u32) -> f64 {
        f64::from(harmonic) / self.period_s()
    }

    /// The amplitude of each line (N m).
    pub fn line_amplitude_nm(&self) -> f64 {
        self.amplitude_nm
    }

    /// A bound on the joint's excursion from where the excitation leaves it on a free inertia
    /// `inertia_kgm2` (rad): a torque line of amplitude `a` at `ω` moves it by `a / (M ω²)`,
    /// and the lines add at worst in phase.
    pub fn excursion_bound_rad(&self, inertia_kgm2: f64) -> f64 {
        let a = self.amplitude_nm;
        self.harmonics().iter().map(|&h| a / (inertia_kgm2 * (TAU * self.frequency_hz(h)).powi(2))).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> Multisine {
        Multisine::schroeder(2, 40, 24, 1000, 1e-3, 5.0)
    }

    #[test]
    fn lines_are_distinct_log_spaced_harmonics_inside_the_band() {
        let m = example();
        let h = m.harmonics();
        assert_eq!((h[0], *h.last().unwrap()), (2, 40), "{h:?}");
        assert!(h.windows(2).all(|w| w[0] < w[1]), "{h:?}");
        assert!(h.len() >= 20, "{h:?}");
        assert!((m.frequency_hz(h[1]) - f64::from(h[1])).abs() < 1e-12, "1 Hz base at 1000 samples of 1 ms");
    }

    #[test]
    fn the_signal_is_periodic_and_peaks_at_the_requested_torque() {
        let m = example();
        let peak = (0..1000).map(|k| m.sample_nm(k).abs()).fold(0.0, f64::max);
        assert!((peak - 5.0).abs() < 1e-9, "{peak}");
        for k in [0u64, 17, 999] {
            assert!((m.sample_nm(k) - m.sample_nm(k + 7 * 1000)).abs() < 1e-12);
        }
        // Schroeder's phases: a crest factor (peak / rms) well below the √(2K) of equal phases.
        let rms = (0..1000).map(|k| m.sample_nm(k).powi(2)).sum::<f64>().sqrt() / 1000f64.sqrt();
        let equal_phases = (2.0 * m.harmonics().len() as f64).sqrt();
        assert!(peak / rms < 0.5 * equal_phases, "crest factor {} vs {equal_phases}", peak / rms);
    }

    #[test]
    fn each_line_is_on_its_own_bin() {
        // The DFT over one period picks out each line's amplitude exactly, and nothing else.
        let m = example();
        let dft = |h: u32| {
            let (mut re, mut im) = (0.0, 0.0);
            for k in 0..1000u64 {
                let w = TAU * f64::from(h) * k as f64 / 1000.0;
                re += m.sample_nm(k) * w.cos();
                im -= m.sample_nm(k) * w.sin();
            }
            2.0 * f64::hypot(re, im) / 1000.0
        };
        for &h in m.harmonics() {
            assert!((dft(h) - m.line_amplitude_nm()).abs() < 1e-9, "harmonic {h}: {}", dft(h));
        }
        assert!(dft(41) < 1e-9 && dft(1) < 1e-9);
    }

    #[test]
    fn excursion_bound_is_the_sum_of_the_lines_displacements() {
        let m = Multisine::schroeder(1, 2, 2, 100, 0.01, 1.0);
        let a = m.line_amplitude_nm();
        let expected = a / TAU.powi(2) + a / (2.0 * TAU).powi(2);
        assert!((m.excursion_bound_rad(1.0) - expected).abs() < 1e-15);
    }
}
