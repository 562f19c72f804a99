//! Commissioning: a joint's nominal inertia `M̂_ii` from its frequency response, as the paper
//! measures it (its §2 and Fig. 2). The other joint holds under its normal stiff control; the
//! joint under test gets a periodic multisine torque with Schroeder phases ([`Multisine`]) plus a weak position loop
//! that only keeps it near its start, and no DOB. From the torque commanded (excitation and
//! loop together) to the encoder-difference velocity, the response is the open-loop plant
//! `1/(M s + B)` whatever the loop does; [`estimate`] estimates it and [`fit_joint`] fits `M` and `B` (and
//! the Coulomb friction that would otherwise bias them).
//!
//! [`Identification`] is the motion the controller follows (fixed-size, sampled without
//! allocation); [`IdentifySpec`] is what a user asks for, refused with a reason when the
//! cycle rate cannot measure the band, the duration holds too few periods, or the amplitude
//! would take the joint past its limits.

mod excitation;
mod fit;
mod frf;

pub use excitation::{Multisine, MAX_LINES};
pub use fit::{excited, fit_joint, FitError, JointFit, LineSpectra, MeasurementChain, MIN_LINES};
pub use frf::{estimate, mean_spectrum, FrfError, FrfPoint};

use crate::JointVector;
pub use realfft::num_complex::Complex64;
use std::f64::consts::TAU;

/// The band's upper edge may be at most this fraction of the cycle rate: above it the sampled
/// velocity and the actuation delay distort the response more than the fit can trust.
pub const MAX_BAND_FRACTION_OF_RATE: f64 = 0.1;
/// Periods to average after the first (which is discarded: the fade-in and the loop's
/// transient).
pub const MIN_AVERAGES: u32 = 4;
/// Lines of the multisine (fewer where the band holds fewer harmonics).
pub const LINES: usize = 24;
/// The excitation's peak may use at most this fraction of the joint's torque limit; the rest
/// is the position loop's, so the command is never clipped (a clipped torque is not the torque
/// commanded).
pub const MAX_TORQUE_FRACTION: f64 = 0.6;
/// The predicted excursion times this must fit between the start and the joint's limits.
pub const EXCURSION_SAFETY: f64 = 2.0;
/// The weak position loop's poles, both at `−ω` with `ω` = this fraction of the band's lower
/// edge (rad/s per Hz × 2π): well below every line, so the loop moves the joint little there.
const LOOP_FRACTION_OF_LOW_EDGE: f64 = 0.25;

/// What a user asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifySpec {
    /// The joint under test (0 = joint 1).
    pub joint: usize,
    /// Where the arm is when it starts (rad).
    pub start: JointVector<2>,
    /// Lower and upper edge of the band (Hz).
    pub band_hz: [f64; 2],
    /// Peak of the excitation torque (N m).
    pub peak_torque_nm: f64,
    /// How long to excite (s); rounded down to whole periods.
    pub duration_s: f64,
    /// The control cycle rate (Hz).
    pub sample_rate_hz: f64,
    /// A conservative guess of the joint's inertia (kg m²), for the excursion prediction: the
    /// configured nominal inertia.
    pub inertia_guess_kgm2: f64,
    /// The joint's torque limit (N m).
    pub torque_limit_nm: f64,
    /// Where the joint may go (rad): its soft limits, less a margin, and the following-error
    /// limit around the start.
    pub allowed_rad: [f64; 2],
}

/// Why an identification was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IdentifyError {
    /// No such joint.
    #[error("there is no joint {}: joints 1 and 2", .0 + 1)]
    Joint(usize),
    /// A value that must be positive and finite.
    #[error("{what} must be positive and finite, got {value}")]
    NotPositive {
        /// Which value.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// The band is empty or reversed.
    #[error("the band {:.3}..{:.3} Hz is empty: give F1..F2 with F1 < F2", .0[0], .0[1])]
    EmptyBand([f64; 2]),
    /// The upper edge is too fast for the cycle.
    #[error(
        "the band's upper edge {upper_hz} Hz is above {max_hz} Hz, a tenth of the {rate_hz} Hz cycle rate: \
         the sampled response is not measurable there"
    )]
    TooFast {
        /// Upper edge (Hz).
        upper_hz: f64,
        /// The limit (Hz).
        max_hz: f64,
        /// Cycle rate (Hz).
        rate_hz: f64,
    },
    /// The band holds too few harmonics of the period.
    #[error("the band {:.3}..{:.3} Hz holds only {lines} lines of a {period_s:.3} s period; widen it", band_hz[0], band_hz[1])]
    TooFewLines {
        /// The band (Hz).
        band_hz: [f64; 2],
        /// Lines it holds.
        lines: usize,
        /// The period (s).
        period_s: f64,
    },
    /// The duration is too short for the lower edge.
    #[error(
        "a lower edge of {lower_hz} Hz needs a {period_s:.3} s period, and {duration_s} s holds {periods} of them; \
         at least {needed} (one to settle, {MIN_AVERAGES} to average) take {min_s:.2} s: raise --duration or the lower edge"
    )]
    TooShort {
        /// Lower edge (Hz).
        lower_hz: f64,
        /// The period (s).
        period_s: f64,
        /// The duration asked (s).
        duration_s: f64,
        /// Whole periods in it.
        periods: u32,
        /// Periods needed.
        needed: u32,
        /// The shortest duration that does (s).
        min_s: f64,
    },
    /// The amplitude would use too much of the torque range.
    #[error(
        "an amplitude of {peak_nm} N m is over {:.0} % of joint {}'s torque limit ({limit_nm} N m): \
         the position loop needs the rest", MAX_TORQUE_FRACTION * 100.0, joint + 1
    )]
    TooMuchTorque {
        /// The joint (0-based).
        joint: usize,
        /// The amplitude asked (N m).
        peak_nm: f64,
        /// Its torque limit (N m).
        limit_nm: f64,
    },
    /// The predicted excursion does not fit inside the limits.
    #[error(
        "{peak_nm:.3} N m from {lower_hz:.3} Hz would move joint {} by up to {:.2}° (on an inertia of {inertia_kgm2} kg m²); \
         with a safety factor of {EXCURSION_SAFETY} that would leave its allowed range ({:.2}° on the near side: soft \
         limits and following-error limit): lower --amplitude or raise the band's lower edge",
        joint + 1, excursion_rad.to_degrees(), room_rad.to_degrees()
    )]
    TooFar {
        /// The joint (0-based).
        joint: usize,
        /// The amplitude (N m).
        peak_nm: f64,
        /// The band's lower edge (Hz).
        lower_hz: f64,
        /// The inertia assumed (kg m²).
        inertia_kgm2: f64,
        /// The predicted excursion (rad).
        excursion_rad: f64,
        /// The room to the nearer limit (rad).
        room_rad: f64,
    },
}

/// The identification motion: the joint under test follows the excitation under a weak
/// position loop, the other joint holds at the start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Identification {
    /// The joint under test (0 = joint 1).
    pub joint: usize,
    /// Where it started; both joints' setpoint (rad).
    pub start: JointVector<2>,
    /// The band asked for (Hz).
    pub band_hz: [f64; 2],
    /// The torque signal.
    pub excitation: Multisine,
    /// The weak loop's position gain on SERD (1/s²).
    pub loop_kp_per_s2: f64,
    /// The weak loop's velocity gain on SERD (1/s).
    pub loop_kd_per_s: f64,
    /// Periods to run, the first discarded.
    pub periods: u32,
    /// If the joint leaves this range (rad), the identification ends early.
    pub allowed_rad: [f64; 2],
}

fn positive(what: &'static str, value: f64) -> Result<f64, IdentifyError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(IdentifyError::NotPositive { what, value })
    }
}

impl Identification {
    /// Checks `spec` and builds the motion.
    pub fn new(spec: &IdentifySpec) -> Result<Identification, IdentifyError> {
        if spec.joint > 1 {
            return Err(IdentifyError::Joint(spec.joint));
        }
        let rate = positive("the cycle rate (Hz)", spec.sample_rate_hz)?;
        let [lower, upper] = spec.band_hz;
        positive("the band's lower edge (Hz)", lower)?;
        positive("the band's upper edge (Hz)", upper)?;
        positive("the amplitude (N m)", spec.peak_torque_nm)?;
        positive("the duration (s)", spec.duration_s)?;
        let inertia = positive("the nominal inertia (kg m²)", spec.inertia_guess_kgm2)?;
        if lower >= upper {
            return Err(IdentifyError::EmptyBand(spec.band_hz));
        }
        let max_hz = MAX_BAND_FRACTION_OF_RATE * rate;
        if upper > max_hz {
            return Err(IdentifyError::TooFast { upper_hz: upper, max_hz, rate_hz: rate });
        }
        // The lower edge is the first harmonic: the period is its inverse, in whole samples.
        let samples_per_period = period_samples(lower, rate) as u32;
        let period_s = f64::from(samples_per_period) / rate;
        // The lines are harmonics 1 ..= highest.
        let highest = (upper * period_s).floor() as u32;
        let available = highest as usize;
        if available < MIN_LINES {
            return Err(IdentifyError::TooFewLines { band_hz: spec.band_hz, lines: available, period_s });
        }
        let periods = (spec.duration_s / period_s + 1e-9).floor() as u32;
        let needed = 1 + MIN_AVERAGES;
        if periods < needed {
            return Err(IdentifyError::TooShort {
                lower_hz: lower,
                period_s,
                duration_s: spec.duration_s,
                periods,
                needed,
                min_s: f64::from(needed) * period_s,
            });
        }
        let limit = spec.torque_limit_nm;
        if spec.peak_torque_nm > MAX_TORQUE_FRACTION * limit {
            return Err(IdentifyError::TooMuchTorque {
                joint: spec.joint,
                peak_nm: spec.peak_torque_nm,
                limit_nm: limit,
            });
        }
        let excitation =
            Multisine::schroeder(1, highest, LINES.min(available), samples_per_period, 1.0 / rate, spec.peak_torque_nm);
        let excursion = excitation.excursion_bound_rad(inertia);
        let q = spec.start[spec.joint];
        let room = (q - spec.allowed_rad[0]).min(spec.allowed_rad[1] - q);
        if EXCURSION_SAFETY * excursion > room {
            return Err(IdentifyError::TooFar {
                joint: spec.joint,
                peak_nm: spec.peak_torque_nm,
                lower_hz: lower,
                inertia_kgm2: inertia,
                excursion_rad: excursion,
                room_rad: room.max(0.0),
            });
        }
        let omega = LOOP_FRACTION_OF_LOW_EDGE * TAU * lower;
        Ok(Identification {
            joint: spec.joint,
            start: spec.start,
            band_hz: spec.band_hz,
            excitation,
            loop_kp_per_s2: omega * omega,
            loop_kd_per_s: 2.0 * omega,
            periods,
            allowed_rad: spec.allowed_rad,
        })
    }

    /// Control samples it runs.
    pub fn samples(&self) -> u64 {
        u64::from(self.periods) * u64::from(self.excitation.period_samples())
    }

    /// How long it runs (s).
    pub fn duration_s(&self) -> f64 {
        f64::from(self.periods) * self.excitation.period_s()
    }

    /// The excitation torque at sample `k` (N m): faded in over the first period (which is
    /// not analysed), so the joint does not start with a torque step.
    pub fn excitation_nm(&self, k: u64) -> f64 {
        let n = u64::from(self.excitation.period_samples());
        let fade = if k < n { k as f64 / n as f64 } else { 1.0 };
        fade * self.excitation.sample_nm(k)
    }

    /// The joint's whole command at sample `k` for its position `q` (rad) and velocity `qd`
    /// (rad/s) on SERD with nominal inertia `inertia_kgm2`: the excitation plus the weak loop
    /// towards the start (N m, before the clip).
    pub fn torque_nm(&self, k: u64, inertia_kgm2: f64, q: f64, qd: f64) -> f64 {
        let pull = self.loop_kp_per_s2 * (self.start[self.joint] - q) - self.loop_kd_per_s * qd;
        self.excitation_nm(k) + inertia_kgm2 * pull
    }

    /// Whether the joint at `q` (rad) is still where it may be.
    pub fn within_allowed(&self, q: f64) -> bool {
        q >= self.allowed_rad[0] && q <= self.allowed_rad[1]
    }
}

/// Samples of a run, as the analysis takes them: the torque commanded to the joint under
/// test and the velocity from encoder differences, one per control period.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRecord {
    /// The torque commanded at each sample (N m).
    pub torque_nm: Vec<f64>,
    /// The encoder-difference velocity `(q[k] − q[k−1]) / T` at each sample (rad/s).
    pub velocity_rad_s: Vec<f64>,
}

impl RunRecord {
    /// From the joint's positions (rad) and torques (N m) at each sample of the run, starting
    /// with its first sample; `q_before` is the position one sample before it.
    pub fn from_positions(q_before: f64, positions_rad: &[f64], torque_nm: &[f64], sample_period_s: f64) -> Self {
        let velocity_rad_s = std::iter::once(q_before)
            .chain(positions_rad.iter().copied())
            .collect::<Vec<_>>()
            .windows(2)
            .map(|w| (w[1] - w[0]) / sample_period_s)
            .collect();
        RunRecord { torque_nm: torque_nm.to_vec(), velocity_rad_s }
    }
}

/// The analysis of a run: the response at every bin and the fit.
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    /// The H1 response at each bin of a period (the excited lines and the rest).
    pub points: Vec<FrfPoint>,
    /// At each bin, the response without the fitted Coulomb friction's torque (what
    /// `1/(M s + B)` fits; equal to `points` for a joint without it).
    pub linear_response: Vec<Complex64>,
    /// At each bin, whether the excitation had a line there.
    pub excited: Vec<bool>,
    /// The fit.
    pub fit: JointFit,
}

/// Why a run could not be analysed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum AnalysisError {
    /// The spectra.
    #[error(transparent)]
    Frf(#[from] FrfError),
    /// The fit.
    #[error(transparent)]
    Fit(#[from] FitError),
}

/// The coherence a line needs to be fitted.
pub const MIN_COHERENCE: f64 = 0.9;

/// Analyses `record` of a run whose excitation period is `period_samples`: the first period
/// discarded, the rest averaged, the fit over `band_hz` through `chain`.
pub fn analyse(
    record: &RunRecord,
    period_samples: usize,
    band_hz: [f64; 2],
    chain: &MeasurementChain,
) -> Result<Analysis, AnalysisError> {
    let skip = period_samples.min(record.torque_nm.len());
    let (torque, velocity) =
        (&record.torque_nm[skip..], &record.velocity_rad_s[skip.min(record.velocity_rad_s.len())..]);
    let sign: Vec<f64> = velocity.iter().map(|v| if *v == 0.0 { 0.0 } else { v.signum() }).collect();
    let points = estimate(torque, velocity, period_samples, chain.sample_period_s)?;
    let (torque, velocity, sign) = (
        mean_spectrum(torque, period_samples)?,
        mean_spectrum(velocity, period_samples)?,
        mean_spectrum(&sign, period_samples)?,
    );
    let spectra = LineSpectra { torque: &torque, velocity: &velocity, velocity_sign: &sign };
    // A line at the band's edge may sit a rounding of the period off it.
    let tolerance_hz = 0.5 / (period_samples as f64 * chain.sample_period_s);
    let band = [band_hz[0] - tolerance_hz, band_hz[1] + tolerance_hz];
    let fit = fit_joint(&points, &spectra, chain, band, MIN_COHERENCE)?;
    let linear_response = (0..points.len()).map(|i| fit.linear_response(torque[i], velocity[i], sign[i])).collect();
    Ok(Analysis { excited: excited(&points, band), points, linear_response, fit })
}

/// The period (control samples) of the excitation for a band with lower edge `lower_hz` at
/// `sample_rate_hz`: what a recording's analysis needs to cut it into periods.
pub fn period_samples(lower_hz: f64, sample_rate_hz: f64) -> usize {
    (sample_rate_hz / lower_hz).round().max(1.0) as usize
}

#[cfg(test)]
mod tests;
