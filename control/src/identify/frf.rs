//! Frequency-response estimation from an input and an output record: the H1 estimate
//! `Ĝ = S_yu / S_uu` from cross and auto spectra averaged over segments, with the coherence
//! `γ² = |S_yu|² / (S_uu S_yy)`. With a periodic excitation and segments of exactly one period
//! (rectangular window, no overlap) each segment's spectrum is leakage-free, so this is Welch's
//! estimate without a window. H1 is unbiased by noise on the output (encoder quantisation,
//! friction that is not linear in the input); noise on the measured input would bias it low,
//! which is why the input is the torque commanded, known exactly.
//!
//! Runs on the non-real-time side; it allocates.

use realfft::num_complex::Complex64;
use realfft::RealFftPlanner;

/// The response at one frequency.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrfPoint {
    /// Hz.
    pub frequency_hz: f64,
    /// `Ĝ(jω)`: output units per input unit.
    pub response: Complex64,
    /// `γ²` in [0, 1].
    pub coherence: f64,
    /// `S_uu` at this bin, averaged over segments (input units² per bin, unnormalised): which
    /// bins the input excited.
    pub input_power: f64,
}

/// Why no estimate could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FrfError {
    /// Input and output of different lengths.
    #[error("the input has {input} samples but the output {output}")]
    Lengths {
        /// Input samples.
        input: usize,
        /// Output samples.
        output: usize,
    },
    /// Too short for two segments: the coherence of a single segment is always 1.
    #[error("{samples} samples hold fewer than two segments of {segment}: record longer")]
    TooShort {
        /// Samples given.
        samples: usize,
        /// Segment length.
        segment: usize,
    },
}

/// The DFT of each whole `segment`-sample segment of `x` at the bins `1 .. segment/2`.
fn segment_spectra(x: &[f64], segment: usize) -> Result<Vec<Vec<Complex64>>, FrfError> {
    let segments = if segment >= 4 { x.len() / segment } else { 0 };
    if segments < 2 {
        return Err(FrfError::TooShort { samples: x.len(), segment });
    }
    let fft = RealFftPlanner::<f64>::new().plan_fft_forward(segment);
    let (mut buffer, mut spectrum) = (fft.make_input_vec(), fft.make_output_vec());
    Ok((0..segments)
        .map(|p| {
            buffer.copy_from_slice(&x[p * segment..(p + 1) * segment]);
            fft.process(&mut buffer, &mut spectrum).expect("buffers sized by the plan");
            spectrum[1..segment / 2].to_vec()
        })
        .collect())
}

/// The DFT of `x` at the bins `1 .. segment/2`, averaged over its whole `segment`-sample
/// segments (a trailing partial segment is ignored): for a periodic signal, its spectrum with
/// the noise averaged down.
pub fn mean_spectrum(x: &[f64], segment: usize) -> Result<Vec<Complex64>, FrfError> {
    let spectra = segment_spectra(x, segment)?;
    let n = spectra.len() as f64;
    Ok((0..spectra[0].len()).map(|b| spectra.iter().map(|s| s[b]).sum::<Complex64>() / n).collect())
}

/// The H1 estimate at the bins `1 .. segment/2` (DC and Nyquist left out) from the whole
/// non-overlapping `segment`-sample segments of `input` and `output`, sampled every
/// `sample_period_s`. A trailing partial segment is ignored.
pub fn estimate(
    input: &[f64],
    output: &[f64],
    segment: usize,
    sample_period_s: f64,
) -> Result<Vec<FrfPoint>, FrfError> {
    if input.len() != output.len() {
        return Err(FrfError::Lengths { input: input.len(), output: output.len() });
    }
    let (u, y) = (segment_spectra(input, segment)?, segment_spectra(output, segment)?);
    let resolution_hz = 1.0 / (segment as f64 * sample_period_s);
    Ok((0..u[0].len())
        .map(|b| {
            let s_uu: f64 = u.iter().map(|s| s[b].norm_sqr()).sum();
            let s_yy: f64 = y.iter().map(|s| s[b].norm_sqr()).sum();
            let s_yu: Complex64 = u.iter().zip(&y).map(|(u, y)| y[b] * u[b].conj()).sum();
            let power = s_uu * s_yy;
            FrfPoint {
                frequency_hz: (b + 1) as f64 * resolution_hz,
                response: if s_uu > 0.0 { s_yu / s_uu } else { Complex64::default() },
                coherence: if power > 0.0 { s_yu.norm_sqr() / power } else { 0.0 },
                input_power: s_uu / u.len() as f64,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// y[k] = g u[k − 1] (a gain and one sample of delay) plus noise uncorrelated with u.
    #[test]
    fn recovers_a_known_response_and_sees_noise_in_the_coherence() {
        let n = 256;
        let tone = |k: i64| {
            let w = std::f64::consts::TAU * k as f64 / n as f64;
            (5.0 * w).cos() + (23.0 * w + 0.3).cos()
        };
        let u: Vec<f64> = (0..8 * n as i64).map(tone).collect();
        let y: Vec<f64> = (0..8 * n as i64).map(|k| 2.0 * tone(k - 1)).collect();
        // A deterministic broadband "noise" (a linear congruential generator).
        let mut state = 12345u64;
        let noisy_y: Vec<f64> = y
            .iter()
            .map(|v| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                v + ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2.0
            })
            .collect();
        let clean = estimate(&u, &y, n, 1e-3).unwrap();
        let noisy = estimate(&u, &noisy_y, n, 1e-3).unwrap();
        assert_eq!(clean[0].frequency_hz, 1.0 / (n as f64 * 1e-3));
        for bin in [5, 23] {
            let (c, d) = (&clean[bin - 1], &noisy[bin - 1]);
            let expected = Complex64::from_polar(2.0, -std::f64::consts::TAU * c.frequency_hz * 1e-3);
            assert!((c.response - expected).norm() < 1e-9, "{} Hz: {} vs {expected}", c.frequency_hz, c.response);
            assert!((c.coherence - 1.0).abs() < 1e-9, "{}", c.coherence);
            assert!(d.coherence < 0.9999 && d.coherence > 0.5, "noise lowers the coherence: {}", d.coherence);
            assert!((d.response - expected).norm() < 0.1, "H1 is unbiased by output noise: {}", d.response);
        }
        // Bins the input does not excite carry no input power.
        assert!(clean[10].input_power < 1e-18 && clean[4].input_power > 1.0);
        // The mean spectrum of a periodic signal is its one-period DFT: a cosine of amplitude 1
        // over 256 samples is 128 on its bin.
        let mean = mean_spectrum(&u, n).unwrap();
        assert!((mean[4].norm() - 128.0).abs() < 1e-9 && mean[10].norm() < 1e-9);
    }

    #[test]
    fn refuses_records_too_short_or_mismatched() {
        assert!(matches!(estimate(&[0.0; 100], &[0.0; 99], 50, 1e-3), Err(FrfError::Lengths { .. })));
        assert!(matches!(estimate(&[0.0; 100], &[0.0; 100], 51, 1e-3), Err(FrfError::TooShort { .. })));
    }
}
