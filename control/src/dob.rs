//! Per-joint disturbance observer (DOB) on a velocity measurement.
//!
//! With the nominal plant `M̂_ii q̈_i + τ_d,i = τ_i` (the paper's eq. 2), the observer
//! estimates the equivalent disturbance through a binomial low-pass
//! `Q(s) = (g/(s+g))^r`:
//!
//! ```text
//! δ̂ = Q[τ] − M̂ (s Q)[q̇],   and since s Q_r = g (Q_{r−1} − Q_r):
//! δ̂ = Q_r[τ] − g M̂ (Q_{r−1}[q̇] − Q_r[q̇])          (Q_0 = 1)
//! ```
//!
//! so no acceleration signal is needed. Each `Q_1` is the exact zero-order-hold
//! discretisation `y[k+1] = a y[k] + (1−a) u[k]`, `a = e^{−gT}`. For `r = 1` this is
//! DESIGN.md §1's form. The gain on `M̂ q̇` is taken as `g_d = (1−a)/T` rather than `g`:
//! each discrete stage lags a ramp by `1/(1−a)` samples, and with `g_d` the two branches cancel
//! exactly, so a constant acceleration leaves no bias in `δ̂` (with `g` the bias would be about
//! `gT/2` of `M̂ q̈`, 25 % at g = 500 rad/s and 1 kHz).
//!
//! Feed [`DisturbanceObserver::advance`] the torque that was really applied (after the
//! amplifier's clip), or the estimate winds up during saturation. The cascades filter `τ` and
//! `q̇` themselves, so the bandwidth may change between samples
//! ([`DisturbanceObserver::set_bandwidth`]) and the estimate moves with it continuously.

use crate::{lowpass, JointVector};

/// Highest binomial order of `Q` supported.
pub const MAX_ORDER: usize = 4;

/// DOB settings for N joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DobConfig<const N: usize> {
    /// Nominal inertia `M̂_ii` of each joint (kg m²).
    pub nominal_inertia_kgm2: JointVector<N>,
    /// Cut-off `g` of each joint's `Q` filter (rad/s).
    pub bandwidth_rad_s: JointVector<N>,
    /// Binomial order `r` of `Q` (1..=[`MAX_ORDER`]).
    pub order: usize,
}

impl<const N: usize> DobConfig<N> {
    /// Refuses an order outside 1..=[`MAX_ORDER`], and inertias and bandwidths that are not
    /// positive, or bandwidths that sampling every `period_s` cannot resolve.
    pub fn validate(&self, period_s: f64) -> Result<(), DobError> {
        if !(1..=MAX_ORDER).contains(&self.order) {
            return Err(DobError::Order(self.order));
        }
        let nyquist = std::f64::consts::PI / period_s;
        for j in 0..N {
            let m = self.nominal_inertia_kgm2[j];
            if !(m.is_finite() && m > 0.0) {
                return Err(DobError::Inertia { joint: j + 1, value: m });
            }
            let g = self.bandwidth_rad_s[j];
            if !(g.is_finite() && g > 0.0 && g <= nyquist) {
                return Err(DobError::Bandwidth { joint: j + 1, value: g, max: nyquist });
            }
        }
        Ok(())
    }
}

/// Why a DOB configuration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DobError {
    /// Order outside 1..=MAX_ORDER.
    #[error("DOB order {0} is not supported (use 1 to {MAX_ORDER})")]
    Order(usize),
    /// A nominal inertia that is not positive and finite.
    #[error("nominal inertia of joint {joint} must be positive, got {value} kg m²")]
    Inertia {
        /// 1-based joint number.
        joint: usize,
        /// The value given.
        value: f64,
    },
    /// A bandwidth that is not positive, or not resolvable at the sampling rate.
    #[error("DOB bandwidth of joint {joint} must be in (0, {max:.0}] rad/s (π/T at this rate), got {value} rad/s")]
    Bandwidth {
        /// 1-based joint number.
        joint: usize,
        /// The value given.
        value: f64,
        /// The Nyquist limit π/T.
        max: f64,
    },
}

/// The observer's state for N joints; fixed size, no allocation.
#[derive(Debug, Clone)]
pub struct DisturbanceObserver<const N: usize> {
    nominal_inertia: JointVector<N>,
    pole: JointVector<N>,
    /// The discrete bandwidth `g_d = (1−a)/T` per joint (rad/s).
    discrete_bandwidth: JointVector<N>,
    /// `g_d M̂` per joint (N m s/rad).
    velocity_gain: JointVector<N>,
    order: usize,
    /// Outputs of `Q_1 … Q_r` applied to `τ`.
    torque_chain: [JointVector<N>; MAX_ORDER],
    /// Outputs of `Q_1 … Q_r` applied to `q̇` (the estimate uses up to `Q_{r−1}`).
    velocity_chain: [JointVector<N>; MAX_ORDER],
}

/// The joint motion as the DOB sees it: velocity and acceleration through the same `Q` as
/// the estimate, so that `δ̂ = Q[τ] − M̂ q̈_Q` holds sample by sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilteredMotion<const N: usize> {
    /// `Q[q̇]` (rad/s).
    pub velocity: JointVector<N>,
    /// `(s Q)[q̇]` (rad/s²).
    pub acceleration: JointVector<N>,
}

impl<const N: usize> DisturbanceObserver<N> {
    /// An observer sampled every `period_s`, starting from a zero estimate at rest.
    pub fn new(config: &DobConfig<N>, period_s: f64) -> Result<Self, DobError> {
        config.validate(period_s)?;
        let pole = lowpass::pole(&config.bandwidth_rad_s, period_s);
        let discrete_bandwidth = pole.map(|a| (1.0 - a) / period_s);
        Ok(DisturbanceObserver {
            nominal_inertia: config.nominal_inertia_kgm2,
            pole,
            discrete_bandwidth,
            velocity_gain: discrete_bandwidth.component_mul(&config.nominal_inertia_kgm2),
            order: config.order,
            torque_chain: [JointVector::zeros(); MAX_ORDER],
            velocity_chain: [JointVector::zeros(); MAX_ORDER],
        })
    }

    /// The nominal inertias `M̂_ii` (kg m²).
    pub fn nominal_inertia(&self) -> &JointVector<N> {
        &self.nominal_inertia
    }

    /// `Q_{r−1}[q̇]` at this sample (`Q_0 = 1`).
    fn velocity_below(&self, qd: &JointVector<N>) -> JointVector<N> {
        if self.order == 1 {
            *qd
        } else {
            self.velocity_chain[self.order - 2]
        }
    }

    /// The disturbance estimate `δ̂[k]` (N m) given this sample's velocity `q̇[k]` (rad/s).
    pub fn estimate(&self, qd: &JointVector<N>) -> JointVector<N> {
        let filtered = self.velocity_chain[self.order - 1];
        self.torque_chain[self.order - 1] - self.velocity_gain.component_mul(&(self.velocity_below(qd) - filtered))
    }

    /// The cut-off `g` of each joint's `Q` from the next sample on (rad/s, positive and at most
    /// π/T; the caller keeps it there).
    pub fn set_bandwidth(&mut self, bandwidth_rad_s: &JointVector<N>, period_s: f64) {
        self.pole = lowpass::pole(bandwidth_rad_s, period_s);
        self.discrete_bandwidth = self.pole.map(|a| (1.0 - a) / period_s);
        self.velocity_gain = self.discrete_bandwidth.component_mul(&self.nominal_inertia);
    }

    /// The motion behind [`DisturbanceObserver::estimate`] at this sample, given the same
    /// `q̇[k]`: `s Q_r = g_d (Q_{r−1} − Q_r)`.
    pub fn filtered_motion(&self, qd: &JointVector<N>) -> FilteredMotion<N> {
        let velocity = self.velocity_chain[self.order - 1];
        FilteredMotion {
            velocity,
            acceleration: self.discrete_bandwidth.component_mul(&(self.velocity_below(qd) - velocity)),
        }
    }

    /// Moves the filters on by one sample with this sample's velocity and the torque that was
    /// applied over the coming period (N m).
    pub fn advance(&mut self, qd: &JointVector<N>, applied_torque: &JointVector<N>) {
        self.advance_except(qd, applied_torque, &[false; N]);
    }

    /// [`DisturbanceObserver::advance`] for the joints not `held`; a held joint's filters keep
    /// their state, so its estimate carries on from where it was held.
    pub fn advance_except(&mut self, qd: &JointVector<N>, applied_torque: &JointVector<N>, held: &[bool; N]) {
        let (torque_before, velocity_before) = (self.torque_chain, self.velocity_chain);
        step_chain(&mut self.torque_chain[..self.order], *applied_torque, &self.pole);
        step_chain(&mut self.velocity_chain[..self.order], *qd, &self.pole);
        for j in (0..N).filter(|&j| held[j]) {
            for stage in 0..self.order {
                self.torque_chain[stage][j] = torque_before[stage][j];
                self.velocity_chain[stage][j] = velocity_before[stage][j];
            }
        }
    }

    /// Restarts joint `j`'s filters at rest with the estimate `disturbance_nm` (N m), as if it
    /// had been still under that torque for ever. For a joint that held a disturbance and goes
    /// back to observing: its estimate goes on from the value it held, not from the filters'
    /// state of when it began to hold (a settling transient's).
    pub fn restart_at_rest(&mut self, j: usize, disturbance_nm: f64) {
        for stage in 0..MAX_ORDER {
            self.torque_chain[stage][j] = disturbance_nm;
            self.velocity_chain[stage][j] = 0.0;
        }
    }

    /// Forgets the estimate (a new start from rest).
    pub fn reset(&mut self) {
        self.torque_chain = [JointVector::zeros(); MAX_ORDER];
        self.velocity_chain = [JointVector::zeros(); MAX_ORDER];
    }
}

/// One sample of a cascade of identical first-order sections: each stage takes the previous
/// stage's output from *before* this update, so every stage is a one-sample-delay ZOH filter.
fn step_chain<const N: usize>(stages: &mut [JointVector<N>], input: JointVector<N>, pole: &JointVector<N>) {
    let mut stage_input = input;
    for stage in stages {
        let old = *stage;
        *stage = lowpass::step(&old, &stage_input, pole);
        stage_input = old;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A single joint `M q̈ = τ − d` under zero-order-hold torque, exactly integrated.
    struct Joint {
        inertia: f64,
        q: f64,
        qd: f64,
    }

    impl Joint {
        fn step(&mut self, tau: f64, d: f64, dt: f64) {
            let acc = (tau - d) / self.inertia;
            self.q += self.qd * dt + 0.5 * acc * dt * dt;
            self.qd += acc * dt;
        }
    }

    fn observer(order: usize, nominal: f64, g: f64, dt: f64) -> DisturbanceObserver<1> {
        DisturbanceObserver::new(
            &DobConfig {
                nominal_inertia_kgm2: JointVector::<1>::new(nominal),
                bandwidth_rad_s: JointVector::<1>::new(g),
                order,
            },
            dt,
        )
        .unwrap()
    }

    /// Runs a joint whose velocity is measured by backward differences of its position, with
    /// the observer's estimate cancelling the disturbance (`τ = τ_ref + δ̂`), and returns the
    /// final estimate.
    fn converge(order: usize, true_inertia: f64, nominal: f64, d: f64, tau_ref: f64) -> f64 {
        let dt = 1e-4;
        let mut dob = observer(order, nominal, 400.0, dt);
        let mut joint = Joint { inertia: true_inertia, q: 0.0, qd: 0.0 };
        let mut prev_q = 0.0;
        let mut estimate = 0.0;
        for _ in 0..20_000 {
            let qd = JointVector::<1>::new((joint.q - prev_q) / dt);
            prev_q = joint.q;
            estimate = dob.estimate(&qd)[0];
            let tau = tau_ref + estimate;
            dob.advance(&qd, &JointVector::<1>::new(tau));
            joint.step(tau, d, dt);
        }
        estimate
    }

    #[test]
    fn estimate_converges_to_a_constant_disturbance_for_every_order() {
        for order in 1..=MAX_ORDER {
            // Exact nominal inertia: δ̂ → d whatever the acceleration.
            let est = converge(order, 0.1, 0.1, 3.0, 0.2);
            assert!((est - 3.0).abs() < 1e-6, "order {order}: {est}");
        }
    }

    #[test]
    fn inertia_error_at_constant_acceleration_is_seen_without_bias() {
        // With M ≠ M̂ the equivalent disturbance is d + (M − M̂) q̈ (eq. 3). Under τ = τ_ref + δ̂
        // the joint accelerates at τ_ref / M̂, so δ̂ → d + (M − M̂) τ_ref / M̂.
        for order in 1..=3 {
            let (m, m_hat, d, tau_ref) = (0.12, 0.1, -1.5, 0.5);
            let expected = d + (m - m_hat) * tau_ref / m_hat;
            let est = converge(order, m, m_hat, d, tau_ref);
            assert!((est - expected).abs() < 1e-6, "order {order}: {est} vs {expected}");
        }
    }

    #[test]
    fn filtered_motion_is_the_estimates_own_acceleration() {
        // δ̂ + M̂ q̈_Q = Q[τ] for any signals: feed a torque step and an arbitrary velocity and
        // compare with Q_r[τ] filtered independently.
        for order in 1..=MAX_ORDER {
            let dt = 1e-3;
            let mut dob = observer(order, 0.3, 200.0, dt);
            let pole = lowpass::pole(&JointVector::<1>::new(200.0), dt);
            let mut q_tau = [JointVector::<1>::zeros(); MAX_ORDER];
            for k in 0..400 {
                let t = k as f64 * dt;
                let qd = JointVector::<1>::new((7.0 * t).sin() + 0.5 * t);
                let tau = JointVector::<1>::new(if k > 50 { 2.0 } else { -1.0 });
                let seen = dob.estimate(&qd) + dob.filtered_motion(&qd).acceleration * 0.3;
                assert!(
                    (seen[0] - q_tau[order - 1][0]).abs() < 1e-9,
                    "order {order} at {k}: {seen} vs {}",
                    q_tau[order - 1]
                );
                dob.advance(&qd, &tau);
                step_chain(&mut q_tau[..order], tau, &pole);
            }
        }
    }

    #[test]
    fn ramp_acceleration_is_seen_without_bias() {
        for order in 1..=MAX_ORDER {
            let dt = 1e-4;
            let mut dob = observer(order, 0.1, 500.0, dt);
            let mut qd = JointVector::<1>::zeros();
            for k in 0..5000 {
                qd = JointVector::<1>::new(3.0 * k as f64 * dt);
                dob.advance(&qd, &JointVector::<1>::zeros());
            }
            let next = qd + JointVector::<1>::new(3.0 * dt);
            let a = dob.filtered_motion(&next).acceleration[0];
            assert!((a - 3.0).abs() < 1e-6, "order {order}: {a}");
        }
    }

    #[test]
    fn wrong_settings_are_rejected() {
        let ok = DobConfig {
            nominal_inertia_kgm2: JointVector::<1>::new(0.1),
            bandwidth_rad_s: JointVector::<1>::new(300.0),
            order: 1,
        };
        assert!(DisturbanceObserver::new(&DobConfig { order: 0, ..ok }, 1e-3).is_err());
        assert!(DisturbanceObserver::new(&DobConfig { order: 5, ..ok }, 1e-3).is_err());
        let bad_m = DobConfig { nominal_inertia_kgm2: JointVector::<1>::new(-1.0), ..ok };
        assert!(matches!(DisturbanceObserver::new(&bad_m, 1e-3), Err(DobError::Inertia { joint: 1, .. })));
        let too_fast = DobConfig { bandwidth_rad_s: JointVector::<1>::new(4000.0), ..ok };
        assert!(matches!(DisturbanceObserver::new(&too_fast, 1e-3), Err(DobError::Bandwidth { .. })));
    }
}
