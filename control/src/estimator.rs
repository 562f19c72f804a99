//! The joint-state estimator: per joint a steady-state Kalman filter on SERD's double
//! integrator `M̂_ii q̈_i = τ_i − δ̂_i`, driven by the torque the amplifier applies and the DOB's
//! estimate, corrected by the encoder reading. It replaces the encoder difference through a
//! low-pass: a 2^20-count encoder differenced at 10 kHz has a 0.06 rad/s velocity quantum,
//! which the DOB's `g M̂` and the PD's `K_d M̂` turn into torque chatter of several N m.
//!
//! The model is the discrete white-noise-acceleration one (Bar-Shalom, *Estimation with
//! Applications to Tracking and Navigation*, §6.5): over a period `T` the acceleration the
//! model with `δ̂` does not explain is constant with standard deviation `σ_a`, and a reading is
//! the position with noise `σ_n`. Its steady-state gains depend on the tracking index
//! `λ = σ_a T² / σ_n` alone, in Kalata's closed form:
//!
//! ```text
//! α = −(λ² + 8λ − (λ + 4)√(λ² + 8λ)) / 8,   β = (λ² + 4λ − λ√(λ² + 8λ)) / 4,
//! q̂ ← q̂⁻ + α (y − q̂⁻),   v̂ ← v̂⁻ + (β/T)(y − q̂⁻)
//! ```
//!
//! and along that family `β = 2(1 − √(1−α))²`: the filter is a Butterworth pair of bandwidth
//! `ω = √β / T`, so `α = 1 − (1 − ωT/√2)²`. The estimator is tuned by that bandwidth rather
//! than by `σ_a`, which nobody knows: the DOB built on the estimate closes a loop through it
//! (`δ̂` drives the model), and the two together are a fourth-order observer that is well damped
//! only while the estimator is a few times faster than the DOB's `Q` ([`DEFAULT_SPEED_RATIO`]).
//! Holding still, where nothing but quantisation moves the reading, the estimator slows to its
//! holding bandwidth: one count's flip then moves `v̂` by `(ω_h T)² Δ / T` instead of `(ωT)² Δ / T`.
//!
//! With a synchronous RPDO the command of sample `k` is applied over the period after the next
//! SYNC: [`StateEstimator::predicted`] gives the state one period on, at the instant the
//! command will act, from the torque already in flight.

use crate::JointVector;

/// The default estimator bandwidth as a multiple of the DOB's: at three times, the slower pair
/// of the fourth-order observer the two make has a damping ratio above 0.7.
pub const DEFAULT_SPEED_RATIO: f64 = 3.0;

/// The highest bandwidth the estimator takes, as `ωT`: towards `ωT = √2` (`α = 1`, `β = 2`)
/// its poles run to `z = −1` and the estimate rings at the Nyquist rate; at 1 they sit at
/// `|z| = 0.29`.
pub const MAX_BANDWIDTH_PERIODS: f64 = 1.0;

/// How the estimator is tuned, per joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig<const N: usize> {
    /// Bandwidth while the arm moves (rad/s).
    pub bandwidth_rad_s: JointVector<N>,
    /// Bandwidth while a joint holds still inside its window (rad/s).
    pub holding_bandwidth_rad_s: JointVector<N>,
    /// Bandwidth of the PD's own estimate while moving (rad/s), at most `bandwidth_rad_s`.
    /// The DOB built on the estimate needs it fast; the PD's `K_d M̂` turns its noise into
    /// torque, and needs it only some fifteen times faster than its own poles.
    pub feedback_bandwidth_rad_s: JointVector<N>,
}

/// Why an estimator configuration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EstimatorError {
    /// A bandwidth that is not positive, or above what the rate resolves.
    #[error("estimator {what} of joint {joint} must be in (0, {max:.0}] rad/s (1/T at this rate), got {value} rad/s")]
    Bandwidth {
        /// Which bandwidth.
        what: &'static str,
        /// 1-based joint number.
        joint: usize,
        /// The value given.
        value: f64,
        /// `1 / T`.
        max: f64,
    },
    /// A feedback bandwidth above the estimator's own.
    #[error(
        "estimator feedback bandwidth of joint {joint} must be at most its bandwidth {bandwidth} rad/s, got {value} rad/s"
    )]
    FeedbackAboveEstimator {
        /// 1-based joint number.
        joint: usize,
        /// The feedback bandwidth given (rad/s).
        value: f64,
        /// The estimator's bandwidth (rad/s).
        bandwidth: f64,
    },
}

impl<const N: usize> EstimatorConfig<N> {
    /// Refuses bandwidths that are not positive or that sampling every `period_s` cannot give,
    /// and a feedback bandwidth above the estimator's.
    pub fn validate(&self, period_s: f64) -> Result<(), EstimatorError> {
        let max = MAX_BANDWIDTH_PERIODS / period_s;
        for j in 0..N {
            for (what, value) in [
                ("bandwidth", self.bandwidth_rad_s[j]),
                ("holding bandwidth", self.holding_bandwidth_rad_s[j]),
                ("feedback bandwidth", self.feedback_bandwidth_rad_s[j]),
            ] {
                if !(value.is_finite() && value > 0.0 && value <= max) {
                    return Err(EstimatorError::Bandwidth { what, joint: j + 1, value, max });
                }
            }
            let (value, bandwidth) = (self.feedback_bandwidth_rad_s[j], self.bandwidth_rad_s[j]);
            if value > bandwidth {
                return Err(EstimatorError::FeedbackAboveEstimator { joint: j + 1, value, bandwidth });
            }
        }
        Ok(())
    }

    /// The configuration of the PD's own estimate: this one at its feedback bandwidth.
    pub fn feedback(&self) -> Self {
        EstimatorConfig { bandwidth_rad_s: self.feedback_bandwidth_rad_s, ..*self }
    }
}

/// The steady-state gains `(α, β)` of the white-noise-acceleration Kalman filter for the
/// tracking index `λ = σ_a T² / σ_n` (Kalata's closed form).
pub fn steady_state_gains(tracking_index: f64) -> (f64, f64) {
    let l = tracking_index;
    let root = (l * l + 8.0 * l).sqrt();
    let alpha = -(l * l + 8.0 * l - (l + 4.0) * root) / 8.0;
    let beta = (l * l + 4.0 * l - l * root) / 4.0;
    (alpha, beta)
}

/// The gains `(α, β)` of the steady-state filter of bandwidth `ω = bandwidth_rad_s` at
/// `period_s`: `β = (ωT)²`, `α = 1 − (1 − ωT/√2)²`.
pub fn gains_for_bandwidth(bandwidth_rad_s: f64, period_s: f64) -> (f64, f64) {
    let wt = bandwidth_rad_s * period_s;
    (1.0 - (1.0 - wt / std::f64::consts::SQRT_2).powi(2), wt * wt)
}

/// The tracking index `λ` whose steady-state filter has the gains `(α, β)`: `λ² = β²/(1−α)`.
pub fn tracking_index(alpha: f64, beta: f64) -> f64 {
    beta / (1.0 - alpha).sqrt()
}

/// One set of gains per joint: `α`, and `β / T` (1/s).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Gains<const N: usize> {
    position: JointVector<N>,
    velocity: JointVector<N>,
}

impl<const N: usize> Gains<N> {
    fn of(bandwidth_rad_s: &JointVector<N>, period_s: f64) -> Self {
        let mut gains = Gains { position: JointVector::zeros(), velocity: JointVector::zeros() };
        for j in 0..N {
            let (alpha, beta) = gains_for_bandwidth(bandwidth_rad_s[j], period_s);
            gains.position[j] = alpha;
            gains.velocity[j] = beta / period_s;
        }
        gains
    }
}

/// Bandwidth of the running estimate of the reading noise (rad/s): a few milliseconds of
/// readings, at the PD rate hundreds of them.
pub const NOISE_METER_BANDWIDTH_RAD_S: f64 = 300.0;

/// A residual beyond this many standard deviations counts as this many: a disturbance the
/// model did not foresee is not noise.
const NOISE_CLIP_SIGMAS: f64 = 4.0;

/// The running estimate of the reading noise per joint, from the second differences of the
/// readings less what the model's accelerations explain:
///
/// ```text
/// r[k] = y[k] − 2 y[k−1] + y[k−2] − T² (a[k−2] + a[k−1]) / 2,   E[r²] = 6 σ_n²
/// ```
///
/// for white reading noise `σ_n`, `a[i]` the acceleration SERD gives over period `i`. What the
/// model does not explain adds `T²` times the unexplained acceleration: at 10 kHz 10⁻⁸ rad per
/// rad/s², far below a count of a 2^20-count encoder. A moving joint's quantisation counts as
/// noise (`Δ²/12`), a still one's does not.
#[derive(Debug, Clone)]
pub struct NoiseMeter<const N: usize> {
    period_s: f64,
    pole: f64,
    /// `y[k−1]`, `y[k−2]`.
    readings: Option<(JointVector<N>, Option<JointVector<N>>)>,
    /// `a[k−1]`, `a[k−2]`.
    accelerations: (JointVector<N>, JointVector<N>),
    /// The running mean of `r²` (rad²).
    mean_square: JointVector<N>,
}

impl<const N: usize> NoiseMeter<N> {
    /// A meter sampled every `period_s` that starts from the noise `initial_rad`.
    pub fn new(initial_rad: &JointVector<N>, period_s: f64) -> Self {
        NoiseMeter {
            period_s,
            pole: (-NOISE_METER_BANDWIDTH_RAD_S * period_s).exp(),
            readings: None,
            accelerations: (JointVector::zeros(), JointVector::zeros()),
            mean_square: initial_rad.map(|n| 6.0 * n * n),
        }
    }

    /// The estimated standard deviation of a reading (rad).
    pub fn noise_rad(&self) -> JointVector<N> {
        self.mean_square.map(|m| (m / 6.0).sqrt())
    }

    /// Takes this sample's reading `y` (rad) and the acceleration over the coming period
    /// (rad/s²).
    pub fn observe(&mut self, y: &JointVector<N>, acceleration: &JointVector<N>) {
        if let Some((previous, Some(before))) = self.readings {
            let (a1, a2) = self.accelerations;
            let t2 = self.period_s * self.period_s;
            for j in 0..N {
                let residual = y[j] - 2.0 * previous[j] + before[j] - 0.5 * t2 * (a2[j] + a1[j]);
                let bound = NOISE_CLIP_SIGMAS * self.mean_square[j].sqrt();
                let r = if bound > 0.0 { residual.clamp(-bound, bound) } else { residual };
                self.mean_square[j] = self.pole * self.mean_square[j] + (1.0 - self.pole) * r * r;
            }
        }
        self.readings = Some((*y, self.readings.map(|(previous, _)| previous)));
        self.accelerations = (*acceleration, self.accelerations.0);
    }
}

/// An estimated joint state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState<const N: usize> {
    /// Joint positions (rad).
    pub position: JointVector<N>,
    /// Joint velocities (rad/s).
    pub velocity: JointVector<N>,
}

/// The estimator's state for N joints; fixed size, no allocation.
#[derive(Debug, Clone)]
pub struct StateEstimator<const N: usize> {
    period_s: f64,
    moving: Gains<N>,
    holding: Gains<N>,
    /// The prediction for the next reading, `None` before the first.
    prior: Option<JointState<N>>,
}

impl<const N: usize> StateEstimator<N> {
    /// An estimator sampled every `period_s`.
    pub fn new(config: &EstimatorConfig<N>, period_s: f64) -> Result<Self, EstimatorError> {
        config.validate(period_s)?;
        Ok(StateEstimator {
            period_s,
            moving: Gains::of(&config.bandwidth_rad_s, period_s),
            holding: Gains::of(&config.holding_bandwidth_rad_s, period_s),
            prior: None,
        })
    }

    /// The bandwidth while moving from the next sample on (rad/s per joint, positive and at
    /// most [`MAX_BANDWIDTH_PERIODS`]` / T`; the caller keeps it there).
    pub fn set_bandwidth(&mut self, bandwidth_rad_s: &JointVector<N>) {
        self.moving = Gains::of(bandwidth_rad_s, self.period_s);
    }

    /// The gains `(α, β)` per joint while moving, or while `holding`.
    pub fn gains(&self, holding: bool) -> (JointVector<N>, JointVector<N>) {
        let gains = if holding { &self.holding } else { &self.moving };
        (gains.position, gains.velocity * self.period_s)
    }

    /// The state at this sample from its reading `position_rad`, with the holding gains on the
    /// joints that hold still: the prediction corrected by the innovation. The first reading is
    /// taken as it is, at rest.
    pub fn update(&mut self, position_rad: &JointVector<N>, holding: &[bool; N]) -> JointState<N> {
        let Some(prior) = self.prior else {
            return JointState { position: *position_rad, velocity: JointVector::zeros() };
        };
        let mut state = prior;
        for j in 0..N {
            let gains = if holding[j] { &self.holding } else { &self.moving };
            let innovation = position_rad[j] - prior.position[j];
            state.position[j] += gains.position[j] * innovation;
            state.velocity[j] += gains.velocity[j] * innovation;
        }
        state
    }

    /// The state one period after `state` under `acceleration` (rad/s²) held over it.
    pub fn predicted(&self, state: &JointState<N>, acceleration: &JointVector<N>) -> JointState<N> {
        let t = self.period_s;
        JointState {
            position: state.position + state.velocity * t + acceleration * (0.5 * t * t),
            velocity: state.velocity + acceleration * t,
        }
    }

    /// Moves on to the next sample from `state`, this sample's estimate, under `acceleration`
    /// (rad/s²), what the torque applied over the coming period less `δ̂` gives on SERD.
    pub fn advance(&mut self, state: &JointState<N>, acceleration: &JointVector<N>) {
        self.prior = Some(self.predicted(state, acceleration));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Complex, Matrix2, Vector2};

    const T: f64 = 1e-4;

    fn estimator(bandwidth: f64) -> StateEstimator<1> {
        let config = EstimatorConfig {
            bandwidth_rad_s: JointVector::<1>::new(bandwidth),
            holding_bandwidth_rad_s: JointVector::<1>::new(bandwidth / 10.0),
            feedback_bandwidth_rad_s: JointVector::<1>::new(bandwidth),
        };
        StateEstimator::new(&config, T).unwrap()
    }

    /// The Kalman gain the Riccati recursion of the white-noise-acceleration model settles to.
    fn riccati_gain(sigma_a: f64, sigma_n: f64, period: f64) -> Vector2<f64> {
        let f = Matrix2::new(1.0, period, 0.0, 1.0);
        let g = Vector2::new(0.5 * period * period, period);
        let q = g * g.transpose() * sigma_a * sigma_a;
        let r = sigma_n * sigma_n;
        let mut p = Matrix2::identity() * 1e-6;
        let mut gain = Vector2::zeros();
        for _ in 0..200_000 {
            let prior = f * p * f.transpose() + q;
            gain = prior.column(0) / (prior[(0, 0)] + r);
            p = (Matrix2::identity() - gain * Vector2::new(1.0, 0.0).transpose()) * prior;
        }
        gain
    }

    #[test]
    fn the_gains_are_the_riccati_equations_steady_state() {
        for (sigma_a, sigma_n, period) in
            [(0.4, 1.7e-6, 1e-4), (5.0, 1.2e-5, 1e-3), (50.0, 3e-6, 1e-3), (0.01, 1e-5, 1e-4)]
        {
            let index = sigma_a * period * period / sigma_n;
            let (alpha, beta) = steady_state_gains(index);
            let gain = riccati_gain(sigma_a, sigma_n, period);
            assert!((alpha - gain[0]).abs() < 1e-6 * alpha, "α {alpha} vs {}", gain[0]);
            assert!((beta / period - gain[1]).abs() < 1e-6 * gain[1], "β/T {} vs {}", beta / period, gain[1]);
            assert!((tracking_index(alpha, beta) / index - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn a_bandwidth_gives_the_kalman_gains_of_its_tracking_index() {
        for (bandwidth, period) in [(3000.0, 1e-4), (300.0, 1e-4), (900.0, 1e-3), (20.0, 1e-3)] {
            let (alpha, beta) = gains_for_bandwidth(bandwidth, period);
            let (kalman_alpha, kalman_beta) = steady_state_gains(tracking_index(alpha, beta));
            assert!((alpha - kalman_alpha).abs() < 1e-12 && (beta - kalman_beta).abs() < 1e-12, "{bandwidth}");
            assert!((beta.sqrt() / period / bandwidth - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn the_observer_poles_are_the_closed_forms() {
        // Error dynamics of the filtered estimate: e ← (I − K H) F e, with the characteristic
        // polynomial z² − (2 − α − β) z + (1 − α). With `1 − α = r²` its roots are a complex
        // pair of modulus r = 1 − ωT/√2 whose continuous equivalents sit near 45°: a
        // Butterworth pair of bandwidth ω.
        for (bandwidth, period) in [(3000.0, 1e-4), (400.0, 1e-4), (250.0, 1e-3)] {
            let (alpha, beta) = gains_for_bandwidth(bandwidth, period);
            let f = Matrix2::new(1.0, period, 0.0, 1.0);
            let k = Vector2::new(alpha, beta / period);
            let error = (Matrix2::identity() - k * Vector2::new(1.0, 0.0).transpose()) * f;
            let modulus = 1.0 - bandwidth * period / std::f64::consts::SQRT_2;
            for z in error.complex_eigenvalues().iter() {
                assert!((z.norm() - modulus).abs() < 1e-9, "{bandwidth}: |{z}| vs {modulus}");
                let s: Complex<f64> = z.ln() / period;
                let damping = -s.re / s.norm();
                // The zero-order-hold equivalents drift from the Butterworth pair as ωT grows.
                let tolerance = 0.5 * bandwidth * period;
                assert!((damping - std::f64::consts::FRAC_1_SQRT_2).abs() < tolerance, "{bandwidth}: ζ = {damping}");
                assert!((s.norm() / bandwidth - 1.0).abs() < tolerance, "{bandwidth}: |s| = {}", s.norm());
            }
        }
    }

    #[test]
    fn a_known_acceleration_is_followed_without_bias() {
        // A constant-acceleration ramp the model is told of: the estimate is exact from the
        // second sample on, however slow the filter.
        let mut est = estimator(200.0);
        let accel = JointVector::<1>::new(30.0);
        let truth = |k: usize| {
            let t = k as f64 * T;
            (0.2 + 0.5 * 30.0 * t * t, 30.0 * t)
        };
        let mut state = est.update(&JointVector::<1>::new(truth(0).0), &[false]);
        for k in 0..2_000 {
            est.advance(&state, &accel);
            state = est.update(&JointVector::<1>::new(truth(k + 1).0), &[k % 2 == 0]);
            let (q, v) = truth(k + 1);
            assert!((state.position[0] - q).abs() < 1e-12 && (state.velocity[0] - v).abs() < 1e-9, "{k}");
        }
    }

    #[test]
    fn an_unmodelled_acceleration_leaves_the_closed_form_lag() {
        // The same ramp not told of: the α-β filter settles to a position lag `a T² (1−α)/β`
        // and a velocity lag `a T (α − β/2)/β` behind the truth.
        for holding in [false, true] {
            let mut est = estimator(3000.0);
            let (alpha, beta) = est.gains(holding);
            let (alpha, beta, a) = (alpha[0], beta[0], 30.0);
            let mut state = est.update(&JointVector::<1>::zeros(), &[holding]);
            let mut t = 0.0;
            for _ in 0..100_000 {
                est.advance(&state, &JointVector::<1>::zeros());
                t += T;
                state = est.update(&JointVector::<1>::new(0.5 * a * t * t), &[holding]);
            }
            let lag_q = 0.5 * a * t * t - state.position[0];
            let lag_v = a * t - state.velocity[0];
            assert!((lag_q / (a * T * T * (1.0 - alpha) / beta) - 1.0).abs() < 1e-6, "{lag_q}");
            assert!((lag_v / (a * T * (alpha - 0.5 * beta) / beta) - 1.0).abs() < 1e-6, "{lag_v}");
        }
    }

    #[test]
    fn the_prediction_is_the_state_when_the_delayed_torque_acts() {
        // A pure double integrator whose command reaches it one period late: one period on
        // from the estimate, under the acceleration already in flight, is where the arm is
        // when the command computed now starts to act.
        let mut est = estimator(1000.0);
        let (mut q, mut v) = (0.1, 0.0);
        let command = |k: usize| (k as f64 * 0.37).sin() * 40.0 / 2.28;
        let mut in_flight = 0.0;
        let mut state = est.update(&JointVector::<1>::new(q), &[false]);
        for k in 0..500 {
            let predicted = est.predicted(&state, &JointVector::<1>::new(in_flight));
            q += v * T + 0.5 * in_flight * T * T;
            v += in_flight * T;
            assert!((predicted.position[0] - q).abs() < 1e-12 && (predicted.velocity[0] - v).abs() < 1e-9, "{k}");
            est.advance(&state, &JointVector::<1>::new(in_flight));
            in_flight = command(k);
            state = est.update(&JointVector::<1>::new(q), &[false]);
        }
    }

    #[test]
    fn holding_slows_the_response_to_a_count_by_the_square_of_the_bandwidths() {
        let flip = |holding: bool| {
            let mut est = estimator(3000.0);
            let state = est.update(&JointVector::<1>::zeros(), &[holding]);
            est.advance(&state, &JointVector::<1>::zeros());
            est.update(&JointVector::<1>::new(6e-6), &[holding]).velocity[0]
        };
        assert!((flip(false) / flip(true) - 100.0).abs() < 1e-9, "{} {}", flip(false), flip(true));
        assert!((flip(false) - 0.09 * 6e-6 / T).abs() < 1e-12);
    }

    #[test]
    fn bandwidths_the_rate_cannot_give_are_refused() {
        let ok = EstimatorConfig {
            bandwidth_rad_s: JointVector::<1>::new(3000.0),
            holding_bandwidth_rad_s: JointVector::<1>::new(300.0),
            feedback_bandwidth_rad_s: JointVector::<1>::new(1200.0),
        };
        assert!(ok.validate(T).is_ok());
        assert!(ok.validate(1e-3).is_err(), "3000 rad/s at 1 kHz is above 1/T");
        for bad in [0.0, -1.0, f64::NAN, 1.1e4] {
            let config = EstimatorConfig { holding_bandwidth_rad_s: JointVector::<1>::new(bad), ..ok };
            assert!(
                matches!(
                    config.validate(T),
                    Err(EstimatorError::Bandwidth { what: "holding bandwidth", joint: 1, .. })
                ),
                "{bad}"
            );
        }
        let faster = EstimatorConfig { feedback_bandwidth_rad_s: JointVector::<1>::new(3500.0), ..ok };
        assert_eq!(
            faster.validate(T),
            Err(EstimatorError::FeedbackAboveEstimator { joint: 1, value: 3500.0, bandwidth: 3000.0 })
        );
    }
}
