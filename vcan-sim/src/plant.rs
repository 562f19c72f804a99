//! The simulated arm: the full nonlinear dynamics integrated with RK4, sub-stepped well below
//! the control period, behind the amplifiers' torque clip and quantising encoders.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use scarad_config::EncoderSection;
use scarad_control::{ArmModel, JointVector};
use std::f64::consts::TAU;

/// Joint positions and velocities (rad, rad/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    /// q (rad).
    pub position: JointVector<2>,
    /// q̇ (rad/s).
    pub velocity: JointVector<2>,
}

/// An incremental encoder on each joint: reports whole counts, truncating towards −∞ as a
/// counter does, optionally with Gaussian read noise.
#[derive(Debug, Clone, PartialEq)]
pub struct Encoder {
    counts_per_rev: u32,
    noise: Option<ReadNoise>,
}

/// Zero-mean Gaussian noise added to each joint's position before it is counted, drawn once
/// per sample instant from a seeded stream so that a run can be repeated exactly.
#[derive(Debug, Clone, PartialEq)]
struct ReadNoise {
    normal: Normal<f64>,
    rng: ChaCha8Rng,
    /// The noise of the current reading of each joint (counts).
    current_counts: [f64; 2],
}

/// The ChaCha stream of the encoder noise: the same seed may drive other draws (the sim's
/// fault injection uses stream 0) without the two being correlated.
const NOISE_STREAM: u64 = 1;

impl Encoder {
    /// An exact encoder with `counts_per_rev` counts per joint revolution (≥ 1).
    pub fn new(counts_per_rev: u32) -> Self {
        assert!(counts_per_rev > 0, "an encoder has at least one count per revolution");
        Encoder { counts_per_rev, noise: None }
    }

    /// The same encoder with read noise of standard deviation `sigma_counts` (≥ 0; 0 keeps it
    /// exact) from the stream `seed` selects.
    pub fn with_noise(self, sigma_counts: f64, seed: u64) -> Self {
        assert!(sigma_counts.is_finite() && sigma_counts >= 0.0, "encoder noise {sigma_counts} counts");
        if sigma_counts == 0.0 {
            return Encoder { noise: None, ..self };
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(NOISE_STREAM);
        let normal = Normal::new(0.0, sigma_counts).expect("checked above");
        let mut noise = ReadNoise { normal, rng, current_counts: [0.0; 2] };
        noise.draw();
        Encoder { noise: Some(noise), ..self }
    }

    /// The encoders a scenario's or the simulator's `[encoder]` section describes; `seed` makes
    /// their noise repeatable.
    pub fn of(section: &EncoderSection, seed: u64) -> Self {
        Encoder::new(section.counts_per_rev).with_noise(section.noise_counts, seed)
    }

    /// The count for an angle (rad), without noise.
    pub fn counts(&self, angle_rad: f64) -> i64 {
        self.count(angle_rad, 0.0)
    }

    /// What joint `joint`'s encoder reads at `angle_rad` at the current sample instant.
    pub fn reading(&self, joint: usize, angle_rad: f64) -> i64 {
        self.count(angle_rad, self.noise.as_ref().map_or(0.0, |n| n.current_counts[joint]))
    }

    /// Moves on to the next sample instant: new noise (if any) for every joint.
    pub fn next_sample(&mut self) {
        if let Some(noise) = &mut self.noise {
            noise.draw();
        }
    }

    fn count(&self, angle_rad: f64, noise_counts: f64) -> i64 {
        (angle_rad * f64::from(self.counts_per_rev) / TAU + noise_counts).floor() as i64
    }

    /// Counts per joint revolution.
    pub fn counts_per_rev(&self) -> u32 {
        self.counts_per_rev
    }

    /// The angle a count stands for (rad).
    pub fn angle(&self, counts: i64) -> f64 {
        counts as f64 * TAU / f64::from(self.counts_per_rev)
    }
}

impl ReadNoise {
    fn draw(&mut self) {
        self.current_counts = std::array::from_fn(|_| self.normal.sample(&mut self.rng));
    }
}

/// The true arm with its amplifiers and encoders.
#[derive(Debug, Clone)]
pub struct Plant {
    model: ArmModel,
    amplifier_limit_nm: JointVector<2>,
    substep_s: f64,
    encoder: Encoder,
    state: JointState,
}

impl Plant {
    /// The arm at rest at `q0`, integrated in steps no longer than `substep_s`.
    pub fn new(
        model: ArmModel,
        amplifier_limit_nm: JointVector<2>,
        encoder: Encoder,
        substep_s: f64,
        q0: JointVector<2>,
    ) -> Self {
        assert!(substep_s > 0.0, "the integration step must be positive");
        Plant {
            model,
            amplifier_limit_nm,
            substep_s,
            encoder,
            state: JointState { position: q0, velocity: JointVector::zeros() },
        }
    }

    /// The true state.
    pub fn state(&self) -> &JointState {
        &self.state
    }

    /// The true arm model (e.g. to change the payload at run time).
    pub fn model_mut(&mut self) -> &mut ArmModel {
        &mut self.model
    }

    /// The true arm model.
    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    /// The encoder counts now.
    pub fn encoder_counts(&self) -> [i64; 2] {
        std::array::from_fn(|j| self.encoder.reading(j, self.state.position[j]))
    }

    /// What the encoders report, as angles (rad).
    pub fn measured_position(&self) -> JointVector<2> {
        let counts = self.encoder_counts();
        JointVector::<2>::from_fn(|j, _| self.encoder.angle(counts[j]))
    }

    /// The torque the amplifiers deliver for a command: clipped at their limit (N m).
    pub fn applied_torque(&self, command_nm: &JointVector<2>) -> JointVector<2> {
        JointVector::<2>::from_fn(|j, _| command_nm[j].clamp(-self.amplifier_limit_nm[j], self.amplifier_limit_nm[j]))
    }

    /// Holds the command for `dt_s` and integrates; returns the torque actually applied. The
    /// encoders then read at a new instant: every read until the next advance sees the same
    /// noise, as a drive latches its position at the sample instant.
    pub fn advance(&mut self, command_nm: &JointVector<2>, dt_s: f64) -> JointVector<2> {
        let tau = self.applied_torque(command_nm);
        let steps = (dt_s / self.substep_s).ceil().max(1.0) as usize;
        let h = dt_s / steps as f64;
        for _ in 0..steps {
            self.state = rk4(&self.model, &self.state, &tau, h);
        }
        self.encoder.next_sample();
        tau
    }
}

/// One classical Runge–Kutta step of `(q̇, q̈) = (q̇, M⁻¹(τ − C q̇ − f))` at constant torque.
fn rk4(model: &ArmModel, s: &JointState, tau: &JointVector<2>, h: f64) -> JointState {
    let deriv = |q: &JointVector<2>, qd: &JointVector<2>| (*qd, model.forward_dynamics(q, qd, tau));
    let (k1q, k1v) = deriv(&s.position, &s.velocity);
    let (k2q, k2v) = deriv(&(s.position + k1q * (h / 2.0)), &(s.velocity + k1v * (h / 2.0)));
    let (k3q, k3v) = deriv(&(s.position + k2q * (h / 2.0)), &(s.velocity + k2v * (h / 2.0)));
    let (k4q, k4v) = deriv(&(s.position + k3q * h), &(s.velocity + k3v * h));
    JointState {
        position: s.position + (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (h / 6.0),
        velocity: s.velocity + (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (h / 6.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn free_arm(velocity: JointVector<2>) -> Plant {
        let model = ArmModel::cicese().without_friction();
        let mut plant = Plant::new(
            model,
            JointVector::<2>::new(115.0, 15.0),
            Encoder::new(1 << 20),
            1e-5,
            JointVector::<2>::new(0.3, 1.2),
        );
        plant.state.velocity = velocity;
        plant
    }

    #[test]
    fn free_frictionless_arm_conserves_energy_over_one_second() {
        let mut plant = free_arm(JointVector::<2>::new(3.0, -8.0));
        let e0 = plant.model.kinetic_energy(&plant.state.position, &plant.state.velocity);
        for _ in 0..1000 {
            plant.advance(&JointVector::zeros(), 1e-3);
        }
        let e1 = plant.model.kinetic_energy(&plant.state.position, &plant.state.velocity);
        assert!(((e1 - e0) / e0).abs() < 1e-6, "relative energy drift {}", (e1 - e0) / e0);
        // The elbow really moved through the coupling, so the check is not trivial.
        assert!((plant.state.position[1] - 1.2).abs() > 1.0);
    }

    #[test]
    fn free_arm_conserves_angular_momentum_about_the_base() {
        // No external torque about joint 1's axis: the total angular momentum ∂T/∂q̇1 is constant.
        let mut plant = free_arm(JointVector::<2>::new(-2.0, 5.0));
        let momentum = |p: &Plant| (p.model.mass_matrix(&p.state.position) * p.state.velocity)[0];
        let l0 = momentum(&plant);
        for _ in 0..1000 {
            plant.advance(&JointVector::zeros(), 1e-3);
        }
        assert!((momentum(&plant) - l0).abs() < 1e-9 * l0.abs().max(1.0));
    }

    #[test]
    fn amplifier_clips_and_encoder_quantises() {
        let plant = free_arm(JointVector::zeros());
        assert_eq!(plant.applied_torque(&JointVector::<2>::new(500.0, -20.0)), JointVector::<2>::new(115.0, -15.0));
        let enc = Encoder::new(1 << 20);
        let step = TAU / f64::from(1u32 << 20);
        assert_eq!(enc.counts(2.5 * step), 2);
        assert_eq!(enc.counts(-0.5 * step), -1);
        assert!((enc.angle(enc.counts(1.0)) - 1.0).abs() <= step);
        let err = (plant.measured_position() - plant.state.position).abs();
        assert!(err.max() <= step && plant.measured_position() != plant.state.position);
    }

    fn noisy(sigma_counts: f64, seed: u64) -> Encoder {
        Encoder::new(1 << 20).with_noise(sigma_counts, seed)
    }

    #[test]
    fn without_noise_the_reading_is_the_quantised_angle() {
        let mut enc = noisy(0.0, 7);
        assert_eq!(enc, Encoder::new(1 << 20));
        for k in 0..1000 {
            let angle = -3.0 + 0.006 * k as f64;
            assert_eq!(enc.reading(k % 2, angle), enc.counts(angle));
            enc.next_sample();
        }
    }

    #[test]
    fn read_noise_has_the_configured_standard_deviation() {
        let sigma = 10.0;
        let mut enc = noisy(sigma, 3);
        let angle = 0.7;
        let exact = angle * f64::from(1u32 << 20) / TAU;
        let errors: Vec<f64> = (0..20_000)
            .flat_map(|_| {
                let e = [0, 1].map(|j| enc.reading(j, angle) as f64 - exact);
                enc.next_sample();
                e
            })
            .collect();
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        // The counter's truncation adds a uniform error on (−1, 0]: mean −0.5, variance 1/12.
        assert!((std - sigma).abs() < 0.03 * sigma, "sample standard deviation {std}");
        assert!((mean + 0.5).abs() < 0.2, "mean {mean}");
    }

    #[test]
    fn read_noise_repeats_with_its_seed_and_holds_until_the_next_sample() {
        let readings = |seed| {
            let mut plant = free_arm(JointVector::zeros());
            plant.encoder = noisy(5.0, seed);
            (0..100)
                .map(|_| {
                    let counts = plant.encoder_counts();
                    assert_eq!(plant.encoder_counts(), counts, "two reads at one instant");
                    plant.advance(&JointVector::zeros(), 1e-4);
                    counts
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(readings(1), readings(1));
        assert_ne!(readings(1), readings(2));
    }

    #[test]
    fn constant_torque_from_rest_matches_the_model_acceleration() {
        let mut plant = free_arm(JointVector::zeros());
        let tau = JointVector::<2>::new(10.0, 1.0);
        let q0 = plant.state.position;
        let acc = plant.model.forward_dynamics(&q0, &JointVector::zeros(), &tau);
        let dt = 1e-4;
        plant.advance(&tau, dt);
        let expected = q0 + acc * (0.5 * dt * dt);
        assert!((plant.state.position - expected).norm() < 1e-3 * (acc * 0.5 * dt * dt).norm());
    }
}
