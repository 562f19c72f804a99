//! Fitting a joint's `1 / (M s + B)` to its measured torque-to-velocity response.
//!
//! Per excited line the joint obeys `τ = (M s + B) q̇ + F_c sgn(q̇)`: besides its inertia and
//! viscous friction, its Coulomb friction takes a torque whose spectrum is that of `sgn(q̇)`,
//! known from the measured velocity. That is linear in the unknowns `M`, `B`, `F_c`, so the fit
//! is a weighted linear least-squares over the lines (real and imaginary parts). Left out of
//! the model, friction's torque is seen as the joint's (it sticks at velocity reversals and
//! moves less), which on the reference arm biased `M̂_22` by +3 % at 9 N m and +12 % at 5 N m of
//! excitation; with the regressor the bias is below 1.5 %.
//!
//! The weights make it a fit of the *relative* error (each line by `1/|τ|²`) times the line's
//! signal-to-noise ratio `γ²/(1 − γ²)`, so neither the strong lines nor a noisy line dominate.
//!
//! What the controller measures is not the joint itself: the torque acts one zero-order-hold
//! period after `delay_samples` periods of actuation delay, and the velocity is the backward
//! difference of encoder positions. For an inertia that chain is exactly
//! `e^{−jωT(1+d)} / (M s̃ + B)` with `s̃ = j (2/T) tan(ωT/2)` (and to first order in `BT/M` with
//! the damping): [`MeasurementChain`] divides it out, so the fit needs no model of the loop.

use super::frf::FrfPoint;
use nalgebra::{Matrix3, Vector3};
use realfft::num_complex::Complex64;
use std::f64::consts::{PI, TAU};

/// A line counts as excited when its input power is at least this fraction of the strongest
/// in the band (the others carry only what the position loop fed back).
const EXCITED_FRACTION: f64 = 1e-2;
/// At least this many lines: three parameters and a residual.
pub const MIN_LINES: usize = 4;
/// The signal-to-noise weight `γ²/(1−γ²)` is capped here, so a line of coherence 1 does not
/// take all the weight.
const MAX_SNR: f64 = 1e3;

/// How the measurement was sampled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasurementChain {
    /// The control period T (s).
    pub sample_period_s: f64,
    /// Control periods between a torque command and the drive applying it.
    pub delay_samples: u32,
}

impl MeasurementChain {
    /// The sampled `ω` of the backward-difference velocity, `(2/T) tan(ωT/2)` (rad/s).
    fn warped_rad_s(&self, frequency_hz: f64) -> f64 {
        2.0 / self.sample_period_s * (PI * frequency_hz * self.sample_period_s).tan()
    }

    /// The delay of the chain at `frequency_hz`.
    fn delay(&self, frequency_hz: f64) -> Complex64 {
        let periods = 1.0 + f64::from(self.delay_samples);
        Complex64::from_polar(1.0, -TAU * frequency_hz * self.sample_period_s * periods)
    }

    /// `response` (as measured at `frequency_hz`) with the chain's delay divided out: the
    /// joint's own phase, as a Bode plot shows it.
    pub fn without_delay(&self, response: Complex64, frequency_hz: f64) -> Complex64 {
        response / self.delay(frequency_hz)
    }

    /// The response this chain measures for `1 / (M s + B)` at `frequency_hz`.
    pub fn measured(&self, inertia_kgm2: f64, damping_nms_per_rad: f64, frequency_hz: f64) -> Complex64 {
        self.delay(frequency_hz) / Complex64::new(damping_nms_per_rad, inertia_kgm2 * self.warped_rad_s(frequency_hz))
    }
}

/// The spectra of one period of a run at each point's bin, averaged over the periods.
#[derive(Debug, Clone, Copy)]
pub struct LineSpectra<'a> {
    /// The torque commanded.
    pub torque: &'a [Complex64],
    /// The encoder-difference velocity.
    pub velocity: &'a [Complex64],
    /// `sgn` of that velocity: the shape of Coulomb friction's torque.
    pub velocity_sign: &'a [Complex64],
}

/// The fitted joint, as the daemon reports it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JointFit {
    /// `M̂` (kg m²).
    pub inertia_kgm2: f64,
    /// `B`, viscous friction (N m s/rad).
    pub damping_nms_per_rad: f64,
    /// `F_c`, Coulomb friction (N m).
    pub coulomb_nm: f64,
    /// RMS over the lines used of the torque the model leaves unexplained, relative to the
    /// line's torque: `|τ − (M s + B) q̇ − F_c sgn(q̇)| / |τ|`.
    pub relative_error: f64,
    /// The lowest and highest line used (Hz).
    pub band_used_hz: [f64; 2],
    /// Lines used.
    pub lines: usize,
    /// Lowest coherence of the lines used.
    pub coherence_min: f64,
    /// Mean coherence of the lines used.
    pub coherence_mean: f64,
    /// For each point given, whether the fit used it (reported per point instead).
    #[serde(skip)]
    pub used: Vec<bool>,
}

impl JointFit {
    /// The response of the joint without its Coulomb friction at one line, as the chain
    /// measures it: `q̇ / (τ − F_c sgn(q̇))`, what the fitted `1/(M s + B)` is to match.
    pub fn linear_response(&self, torque: Complex64, velocity: Complex64, velocity_sign: Complex64) -> Complex64 {
        velocity / (torque - self.coulomb_nm * velocity_sign)
    }
}

/// Why there is no fit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FitError {
    /// Too few excited lines in the band with good coherence.
    #[error(
        "only {usable} excited lines in {:.1}..{:.1} Hz have coherence ≥ {min_coherence} (at least {MIN_LINES} needed): \
         raise the amplitude or the duration, or narrow the band", band_hz[0], band_hz[1]
    )]
    TooFewLines {
        /// Lines that qualified.
        usable: usize,
        /// The band (Hz).
        band_hz: [f64; 2],
        /// The coherence threshold.
        min_coherence: f64,
    },
    /// The lines do not determine the parameters.
    #[error("the lines do not determine inertia, viscous and Coulomb friction apart: widen the band")]
    Singular,
    /// The response does not look like an inertia.
    #[error("the fitted inertia {0:.4} kg m² is not positive: the response is not that of a free joint")]
    NotAnInertia(f64),
}

/// Which of `points` inside `band_hz` the input excited.
pub fn excited(points: &[FrfPoint], band_hz: [f64; 2]) -> Vec<bool> {
    let in_band = |p: &FrfPoint| p.frequency_hz >= band_hz[0] && p.frequency_hz <= band_hz[1];
    let strongest = points.iter().filter(|p| in_band(p)).map(|p| p.input_power).fold(0.0, f64::max);
    points.iter().map(|p| in_band(p) && strongest > 0.0 && p.input_power >= EXCITED_FRACTION * strongest).collect()
}

/// Fits `M`, `B` and `F_c` to the excited lines among `points` inside `band_hz` whose
/// coherence is at least `min_coherence`; `spectra` are at the same bins as `points`.
pub fn fit_joint(
    points: &[FrfPoint],
    spectra: &LineSpectra<'_>,
    chain: &MeasurementChain,
    band_hz: [f64; 2],
    min_coherence: f64,
) -> Result<JointFit, FitError> {
    let in_band = |p: &FrfPoint| p.frequency_hz >= band_hz[0] && p.frequency_hz <= band_hz[1];
    let strongest = points.iter().filter(|p| in_band(p)).map(|p| p.input_power).fold(0.0, f64::max);
    let used: Vec<bool> = points
        .iter()
        .map(|p| {
            in_band(p)
                && strongest > 0.0
                && p.input_power >= EXCITED_FRACTION * strongest
                && p.coherence >= min_coherence
        })
        .collect();
    let chosen: Vec<usize> = (0..points.len()).filter(|&i| used[i]).collect();
    if chosen.len() < MIN_LINES {
        return Err(FitError::TooFewLines { usable: chosen.len(), band_hz, min_coherence });
    }
    // τ = M (s̃ q̇') + B q̇' + F_c sgn(q̇)', where ' undoes the chain's delay; the columns of each
    // line's complex equation.
    let columns = |i: usize| {
        let p = &points[i];
        let undelay = chain.delay(p.frequency_hz).inv();
        let velocity = spectra.velocity[i] * undelay;
        [
            Complex64::new(0.0, chain.warped_rad_s(p.frequency_hz)) * velocity,
            velocity,
            spectra.velocity_sign[i] * undelay,
        ]
    };
    let weight = |i: usize| {
        let c = points[i].coherence;
        (c / (1.0 - c).max(1.0 / MAX_SNR)).min(MAX_SNR) / spectra.torque[i].norm_sqr()
    };
    let (mut normal, mut rhs) = (Matrix3::<f64>::zeros(), Vector3::<f64>::zeros());
    for &i in &chosen {
        let [a, b, c] = columns(i);
        for part in [|z: Complex64| z.re, |z: Complex64| z.im] {
            let row = Vector3::new(part(a), part(b), part(c));
            normal += weight(i) * row * row.transpose();
            rhs += weight(i) * row * part(spectra.torque[i]);
        }
    }
    let x = normal.try_inverse().ok_or(FitError::Singular)? * rhs;
    let (inertia, damping, coulomb) = (x[0], x[1], x[2]);
    if !(inertia.is_finite() && inertia > 0.0) {
        return Err(FitError::NotAnInertia(inertia));
    }
    let residual = |i: usize| {
        let [a, b, c] = columns(i);
        ((spectra.torque[i] - a * inertia - b * damping - c * coulomb) / spectra.torque[i]).norm_sqr()
    };
    let lines = chosen.len();
    let relative_error = (chosen.iter().map(|&i| residual(i)).sum::<f64>() / lines as f64).sqrt();
    let frequencies = chosen.iter().map(|&i| points[i].frequency_hz);
    let coherences = chosen.iter().map(|&i| points[i].coherence);
    Ok(JointFit {
        inertia_kgm2: inertia,
        damping_nms_per_rad: damping,
        coulomb_nm: coulomb,
        relative_error,
        band_used_hz: [frequencies.clone().fold(f64::INFINITY, f64::min), frequencies.fold(0.0, f64::max)],
        lines,
        coherence_min: coherences.clone().fold(1.0, f64::min),
        coherence_mean: coherences.sum::<f64>() / lines as f64,
        used,
    })
}
