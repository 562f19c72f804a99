//! The simulated arm: the full nonlinear dynamics integrated with RK4, sub-stepped well below
//! the control period, behind the amplifiers' torque clip and quantising encoders, with an
//! optional holding brake on each joint.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, Uniform};
use scarad_config::{AmplifierSection, ArmSection, EncoderSection};
use scarad_control::{ArmModel, JointVector, TorqueBounds};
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
    jitter: Option<LatchJitter>,
}

/// The jitter of the instant each drive latches its position around the SYNC: uniform on
/// `±half_width`, drawn per joint and sample instant from its own seeded stream.
#[derive(Debug, Clone, PartialEq)]
struct LatchJitter {
    uniform: Uniform<f64>,
    rng: ChaCha8Rng,
    /// The latch instant of the current reading of each joint, from the nominal one (s).
    current_s: [f64; 2],
}

/// The ChaCha stream of the latch jitter (the noise's is [`NOISE_STREAM`]).
const JITTER_STREAM: u64 = 2;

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
        Encoder { counts_per_rev, noise: None, jitter: None }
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

    /// The same encoder latching at an instant jittered uniformly by up to `±half_width_s`
    /// (s, ≥ 0; 0 latches at the nominal instant) around each sample instant, per joint, from
    /// the stream `seed` selects (independent of the noise's).
    pub fn with_latch_jitter(self, half_width_s: f64, seed: u64) -> Self {
        assert!(half_width_s.is_finite() && half_width_s >= 0.0, "latch jitter {half_width_s} s");
        if half_width_s == 0.0 {
            return Encoder { jitter: None, ..self };
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(JITTER_STREAM);
        let uniform = Uniform::new_inclusive(-half_width_s, half_width_s).expect("checked above");
        let mut jitter = LatchJitter { uniform, rng, current_s: [0.0; 2] };
        jitter.draw();
        Encoder { jitter: Some(jitter), ..self }
    }

    /// The encoders a scenario's or the simulator's `[encoder]` section describes; `seed` makes
    /// their noise and latch jitter repeatable.
    pub fn of(section: &EncoderSection, seed: u64) -> Self {
        Encoder::new(section.counts_per_rev)
            .with_noise(section.noise_counts, seed)
            .with_latch_jitter(section.latch_jitter_us * 1e-6, seed)
    }

    /// When joint `joint`'s current reading is latched, from the nominal sample instant (s);
    /// `None` without jitter.
    pub fn latch_offset_s(&self, joint: usize) -> Option<f64> {
        self.jitter.as_ref().map(|j| j.current_s[joint])
    }

    /// The count for an angle (rad), without noise.
    pub fn counts(&self, angle_rad: f64) -> i64 {
        self.count(angle_rad, 0.0)
    }

    /// What joint `joint`'s encoder reads at `angle_rad` at the current sample instant.
    pub fn reading(&self, joint: usize, angle_rad: f64) -> i64 {
        self.count(angle_rad, self.noise.as_ref().map_or(0.0, |n| n.current_counts[joint]))
    }

    /// Moves on to the next sample instant: new noise and latch jitter (if any) for every joint.
    pub fn next_sample(&mut self) {
        if let Some(noise) = &mut self.noise {
            noise.draw();
        }
        if let Some(jitter) = &mut self.jitter {
            jitter.draw();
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

impl LatchJitter {
    fn draw(&mut self) {
        self.current_s = std::array::from_fn(|_| self.uniform.sample(&mut self.rng));
    }
}

/// What the true arm has beyond the rigid-body model with viscous and smoothed Coulomb
/// friction behind an ideal clipping amplifier; each part `None` (off, the default), and with
/// all off the plant computes exactly what it did without them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Realism {
    /// The amplifiers' current loop, a first-order lag `τ̇ = ω (u − τ)` of this bandwidth
    /// `ω` (rad/s) from the command `u` to the motor torque `τ`, integrated exactly over each
    /// sub-step (the command is constant over it).
    pub current_bandwidth_rad_s: Option<f64>,
    /// The torque command's resolution per joint (N m): the command is rounded to the nearest
    /// multiple (then clipped) before the current loop.
    pub torque_quantum_nm: Option<[f64; 2]>,
    /// Cogging / torque ripple periodic in the joint angle.
    pub ripple: Option<Ripple>,
    /// Static friction with a Stribeck curve, on top of the model's Coulomb term.
    pub stiction: Option<Stiction>,
}

/// Cogging / torque ripple: `a_j sin(n_j q_j)` added to joint `j`'s torque.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ripple {
    /// Amplitude `a` (N m).
    pub amplitude_nm: [f64; 2],
    /// Periods per joint revolution `n`.
    pub periods_per_rev: [f64; 2],
}

/// Static friction: the friction force falls from the breakaway torque `F_s` at (almost) zero
/// speed to the Coulomb level `F_c` along the Stribeck curve,
/// `f(q̇) = B q̇ + (F_c + (F_s − F_c) exp(−(q̇/v_st)²)) tanh(q̇/v_s)`. The model already has
/// `B q̇ + F_c tanh(q̇/v_s)`; this adds the excess `(F_s − F_c) exp(−(q̇/v_st)²) tanh(q̇/v_s)`.
///
/// Smoothed like the Coulomb term, by the same `tanh(q̇/v_s)` (`v_s =
/// coulomb_smoothing_rad_s`): the right-hand side stays Lipschitz in `q̇`, so RK4 at constant
/// step stays well-posed at zero speed with no switching or sticking logic (a discontinuous
/// `sign(q̇)` would chatter at every crossing, and a stick–slip state machine would be a second
/// friction model beside the controller's). The price is a creep: under a torque `|τ| < F_s` a
/// joint at rest drifts at `|q̇| ≈ v_s atanh(|τ| / F_s)` (1.5 mrad/s at 90 % of `F_s` with
/// `v_s = 1e-3`), far below what a path-following error shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stiction {
    /// `F_s − F_c` per joint (N m, ≥ 0).
    pub excess_nm: [f64; 2],
    /// Stribeck velocity `v_st` (rad/s).
    pub stribeck_velocity_rad_s: f64,
    /// Smoothing velocity `v_s` (rad/s), the Coulomb term's.
    pub smoothing_rad_s: f64,
}

impl Realism {
    /// The parts an `[arm]` and an `[amplifier]` section switch on.
    pub fn of(arm: &ArmSection, amplifier: &AmplifierSection) -> Realism {
        let limit = arm.amplifier_limit_nm;
        let q = amplifier.torque_quantum_permille;
        let coulomb = [arm.link1.coulomb_nm, arm.link2.coulomb_nm];
        Realism {
            current_bandwidth_rad_s: amplifier.current_bandwidth_rad_s(),
            torque_quantum_nm: (q > 0.0).then(|| limit.map(|l| l * q * 1e-3)),
            ripple: arm.ripple_nm.iter().any(|a| *a > 0.0).then(|| Ripple {
                amplitude_nm: arm.ripple_nm,
                periods_per_rev: arm.ripple_periods_per_rev.map(f64::from),
            }),
            stiction: arm.stiction_nm.iter().any(|s| *s > 0.0).then(|| Stiction {
                excess_nm: std::array::from_fn(|j| {
                    if arm.stiction_nm[j] > 0.0 {
                        arm.stiction_nm[j] - coulomb[j]
                    } else {
                        0.0
                    }
                }),
                stribeck_velocity_rad_s: arm.stribeck_velocity_rad_s,
                smoothing_rad_s: arm.coulomb_smoothing_rad_s,
            }),
        }
    }

    /// Whether the amplifier is ideal (no quantum, no lag).
    fn ideal_amplifier(&self) -> bool {
        self.current_bandwidth_rad_s.is_none() && self.torque_quantum_nm.is_none()
    }

    /// Whether there are torques beyond the model's.
    fn has_forces(&self) -> bool {
        self.ripple.is_some() || self.stiction.is_some()
    }

    /// The torques on the joints beyond the model's at `(q, q̇)` (N m): the ripple, less the
    /// stiction's excess friction.
    pub fn extra_torque_nm(&self, q: &JointVector<2>, qd: &JointVector<2>) -> JointVector<2> {
        let mut tau = JointVector::<2>::zeros();
        if let Some(r) = &self.ripple {
            tau += JointVector::<2>::from_fn(|j, _| r.amplitude_nm[j] * (r.periods_per_rev[j] * q[j]).sin());
        }
        if let Some(s) = &self.stiction {
            tau -= JointVector::<2>::from_fn(|j, _| s.excess_friction_nm(j, qd[j]));
        }
        tau
    }

    /// A command rounded to the torque resolution (if any) and clipped at `limit_nm`.
    pub fn quantise(&self, command_nm: &JointVector<2>, limit_nm: &JointVector<2>) -> JointVector<2> {
        match self.torque_quantum_nm {
            None => *command_nm,
            Some(step) => TorqueBounds::symmetric(limit_nm)
                .clip(&JointVector::<2>::from_fn(|j, _| (command_nm[j] / step[j]).round() * step[j])),
        }
    }
}

impl Stiction {
    /// The friction joint `j` has at `velocity_rad_s` beyond the model's Coulomb term (N m).
    pub fn excess_friction_nm(&self, j: usize, velocity_rad_s: f64) -> f64 {
        let v = velocity_rad_s;
        self.excess_nm[j] * (-(v / self.stribeck_velocity_rad_s).powi(2)).exp() * (v / self.smoothing_rad_s).tanh()
    }
}

/// A spring-applied holding brake: a locking friction of up to `torque_nm` on its joint (a
/// joint at rest stays at rest while the torque on it is below that; a moving one is braked by
/// it), gripping `engage_s` after the command to engage and letting go `release_s` after the
/// command to release.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldingBrake {
    /// Holding (and slipping) torque (N m, > 0).
    pub torque_nm: f64,
    /// Mechanical engage delay (s).
    pub engage_s: f64,
    /// Mechanical release delay (s).
    pub release_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum BrakePhase {
    Released,
    /// Commanded to engage; grips from `at_s`.
    Engaging {
        at_s: f64,
    },
    Engaged,
    /// Commanded to release; grips until `at_s`.
    Releasing {
        at_s: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Brake {
    spec: HoldingBrake,
    phase: BrakePhase,
}

impl Brake {
    // The phase at `now_s`, a delay that has run out taken into account.
    fn phase_at(&self, now_s: f64) -> BrakePhase {
        use BrakePhase::*;
        match self.phase {
            Engaging { at_s } if now_s >= at_s => Engaged,
            Releasing { at_s } if now_s >= at_s => Released,
            phase => phase,
        }
    }

    fn command(&mut self, engage: bool, now_s: f64) {
        use BrakePhase::*;
        self.phase = match (self.phase_at(now_s), engage) {
            (Released, true) => Engaging { at_s: now_s + self.spec.engage_s },
            (Engaged, false) => Releasing { at_s: now_s + self.spec.release_s },
            // Countermanded before the armature moved: it never left where it was.
            (Engaging { .. }, false) => Released,
            (Releasing { .. }, true) => Engaged,
            (phase, _) => phase,
        };
    }

    fn holds(&self, now_s: f64) -> bool {
        matches!(self.phase_at(now_s), BrakePhase::Engaged | BrakePhase::Releasing { .. })
    }
}

/// The true arm with its amplifiers, encoders and brakes.
#[derive(Debug, Clone)]
pub struct Plant {
    model: ArmModel,
    amplifier_limit_nm: JointVector<2>,
    substep_s: f64,
    encoder: Encoder,
    state: JointState,
    brakes: [Option<Brake>; 2],
    /// Integrated time (s), the brakes' clock.
    time_s: f64,
    realism: Realism,
    /// The motor torque now, the current loop's state (N m).
    delivered_nm: JointVector<2>,
    /// The mean acceleration over the last sub-step, for the jittered latch (rad/s²).
    last_acceleration: JointVector<2>,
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
            brakes: [None; 2],
            time_s: 0.0,
            realism: Realism::default(),
            delivered_nm: JointVector::zeros(),
            last_acceleration: JointVector::zeros(),
        }
    }

    /// The same arm with the current loop, torque resolution, ripple and stiction of `realism`.
    pub fn with_realism(mut self, realism: Realism) -> Self {
        self.realism = realism;
        self
    }

    /// The torque the motors deliver now, after the quantum and the current loop (N m).
    pub fn delivered_torque(&self) -> JointVector<2> {
        self.delivered_nm
    }

    /// The same arm with holding brakes where given, engaged (as at power-on).
    pub fn with_brakes(mut self, brakes: [Option<HoldingBrake>; 2]) -> Self {
        self.brakes = brakes.map(|b| b.map(|spec| Brake { spec, phase: BrakePhase::Engaged }));
        self
    }

    /// Commands joint `joint`'s brake (no effect on a joint without one); the mechanical delay
    /// runs from now.
    pub fn set_brake(&mut self, joint: usize, engage: bool) {
        if let Some(brake) = &mut self.brakes[joint] {
            brake.command(engage, self.time_s);
        }
    }

    /// Whether joint `joint`'s brake grips now; `None` without a brake.
    pub fn brake_holds(&self, joint: usize) -> Option<bool> {
        self.brakes[joint].map(|b| b.holds(self.time_s))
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

    /// The encoder counts now: with latch jitter, each joint's at its latch instant `t + δ`,
    /// `q + δ (q̇ + δ q̈ / 2)` with the last sub-step's mean acceleration (for `|δ|` within a
    /// sub-step, the interpolation of that sub-step; its error is of order `q⃛ δ³`, 1e-10 rad
    /// for 50 µs, against 6 µrad a count).
    pub fn encoder_counts(&self) -> [i64; 2] {
        std::array::from_fn(|j| {
            let (q, qd) = (self.state.position[j], self.state.velocity[j]);
            let angle = match self.encoder.latch_offset_s(j) {
                None => q,
                Some(d) => q + d * (qd + 0.5 * d * self.last_acceleration[j]),
            };
            self.encoder.reading(j, angle)
        })
    }

    /// What the encoders report, as angles (rad).
    pub fn measured_position(&self) -> JointVector<2> {
        let counts = self.encoder_counts();
        JointVector::<2>::from_fn(|j, _| self.encoder.angle(counts[j]))
    }

    /// The torque the amplifiers deliver for a command: clipped at their limit (N m).
    pub fn applied_torque(&self, command_nm: &JointVector<2>) -> JointVector<2> {
        TorqueBounds::symmetric(&self.amplifier_limit_nm).clip(command_nm)
    }

    /// Holds the command for `dt_s` and integrates; returns the torque actually applied. The
    /// encoders then read at a new instant: every read until the next advance sees the same
    /// noise, as a drive latches its position at the sample instant.
    /// With a torque quantum or a current loop, the mean torque the motors delivered.
    pub fn advance(&mut self, command_nm: &JointVector<2>, dt_s: f64) -> JointVector<2> {
        let tau = self.applied_torque(command_nm);
        let (steps, sum) = self.integrate(dt_s, |_, _| tau);
        if self.realism.ideal_amplifier() {
            tau
        } else {
            sum / steps as f64
        }
    }

    /// Integrates for `dt_s` under a command the amplifiers recompute at every sub-step from
    /// the state and the sub-step's length (a drive's own velocity loop); returns the mean
    /// torque applied. The encoders then read at a new instant, as for [`advance`](Self::advance).
    pub fn advance_with(
        &mut self,
        dt_s: f64,
        mut command_nm: impl FnMut(&JointState, f64) -> JointVector<2>,
    ) -> JointVector<2> {
        let limit = TorqueBounds::symmetric(&self.amplifier_limit_nm);
        let (steps, sum) = self.integrate(dt_s, |state, h| limit.clip(&command_nm(state, h)));
        sum / steps as f64
    }

    // Sub-steps of at most `substep_s` under the clipped command `torque(state, h)` through the
    // amplifier; returns their number and the sum of the torques applied.
    fn integrate(
        &mut self,
        dt_s: f64,
        mut torque: impl FnMut(&JointState, f64) -> JointVector<2>,
    ) -> (usize, JointVector<2>) {
        let steps = (dt_s / self.substep_s).ceil().max(1.0) as usize;
        let h = dt_s / steps as f64;
        let mut sum = JointVector::<2>::zeros();
        for _ in 0..steps {
            let command = torque(&self.state, h);
            let tau = self.actuate(&command, h);
            sum += tau;
            let before = self.state.velocity;
            self.step(&tau, h);
            self.last_acceleration = (self.state.velocity - before) / h;
            self.time_s += h;
        }
        self.encoder.next_sample();
        (steps, sum)
    }

    // The amplifier over a sub-step `h` of constant command: the quantum, then the current
    // loop's exact solution `τ(t) = u + (τ₀ − u) e^(−ω t)`; returns the mean torque over the
    // sub-step (what RK4 holds constant). Ideal: the command itself.
    fn actuate(&mut self, command_nm: &JointVector<2>, h: f64) -> JointVector<2> {
        if self.realism.ideal_amplifier() {
            self.delivered_nm = *command_nm;
            return *command_nm;
        }
        let u = self.realism.quantise(command_nm, &self.amplifier_limit_nm);
        let Some(w) = self.realism.current_bandwidth_rad_s else {
            self.delivered_nm = u;
            return u;
        };
        let decay = (-w * h).exp();
        let gap = self.delivered_nm - u;
        self.delivered_nm = u + gap * decay;
        u + gap * ((1.0 - decay) / (w * h))
    }

    // One RK4 step, with the brakes that grip acting as a locking friction: a moving joint is
    // braked by the full brake torque until its speed crosses zero; a joint at rest gets the
    // torque that keeps it there, unless that exceeds the brake's, when it slips against it.
    fn step(&mut self, tau: &JointVector<2>, h: f64) {
        let now = self.time_s;
        let grips = self.brakes.map(|b| b.filter(|b| b.holds(now)).map(|b| b.spec.torque_nm));
        let realism = self.realism;
        if grips.iter().all(Option::is_none) {
            self.state = if realism.has_forces() {
                let model = &self.model;
                rk4_of(&self.state, h, |q, qd| model.forward_dynamics(q, qd, &(tau + realism.extra_torque_nm(q, qd))))
            } else {
                rk4(&self.model, &self.state, tau, h)
            };
            return;
        }
        // Under a brake, the ripple and stiction as at the sub-step's start.
        let tau = &if realism.has_forces() {
            tau + realism.extra_torque_nm(&self.state.position, &self.state.velocity)
        } else {
            *tau
        };
        let JointState { position: q, velocity: qd } = self.state;
        let mut brake = JointVector::<2>::zeros();
        let mut stuck = [false; 2];
        for j in 0..2 {
            if let Some(limit) = grips[j] {
                if qd[j] == 0.0 {
                    stuck[j] = true;
                } else {
                    brake[j] = -qd[j].signum() * limit;
                }
            }
        }
        let model = &self.model;
        let inverse = model.mass_matrix(&q).try_inverse().expect("the inertia matrix is positive definite");
        // The holding torque that keeps stuck joint `k` at rest, the other brake as it is: the
        // change of its torque that zeroes its acceleration, within the brake's limit.
        let hold_one = |k: usize, brake: &mut JointVector<2>, stuck: &mut [bool; 2], limit: f64| {
            let free = model.forward_dynamics(&q, &qd, &(tau + *brake));
            let hold = brake[k] - free[k] / inverse[(k, k)];
            brake[k] = hold.clamp(-limit, limit);
            stuck[k] = hold.abs() <= limit;
        };
        let limit = |j: usize| grips[j].unwrap_or(0.0);
        match stuck {
            [true, true] => {
                // Both at rest: the torques that keep both there, if both brakes can give them;
                // else the one most overloaded slips and the other holds against that.
                let hold = -(model.mass_matrix(&q) * model.forward_dynamics(&q, &qd, tau));
                let load = |j: usize| hold[j].abs() / limit(j);
                if load(0) <= 1.0 && load(1) <= 1.0 {
                    brake = hold;
                } else {
                    let slips = usize::from(load(1) > load(0));
                    brake[slips] = hold[slips].clamp(-limit(slips), limit(slips));
                    stuck[slips] = false;
                    hold_one(1 - slips, &mut brake, &mut stuck, limit(1 - slips));
                }
            }
            [true, false] => hold_one(0, &mut brake, &mut stuck, limit(0)),
            [false, true] => hold_one(1, &mut brake, &mut stuck, limit(1)),
            [false, false] => {}
        }
        // A stuck joint is a constraint: at every stage its acceleration is removed through the
        // inertia matrix, so the other joint moves as the arm with that joint locked does.
        let applied = tau + brake;
        let next = rk4_of(&self.state, h, |q, qd| {
            let free = model.forward_dynamics(q, qd, &applied);
            match stuck {
                [true, true] => JointVector::<2>::zeros(),
                [false, false] => free,
                _ => {
                    let j = usize::from(stuck[1]);
                    let inverse = model.mass_matrix(q).try_inverse().expect("the inertia matrix is positive definite");
                    let mut locked = free - inverse.column(j) * (free[j] / inverse[(j, j)]);
                    // Exactly, not to rounding: a stuck joint's speed must stay exactly zero.
                    locked[j] = 0.0;
                    locked
                }
            }
        });
        self.state = next;
        for j in 0..2 {
            // A joint the brake was slowing stopped within the step: it stays at rest.
            let crossed = grips[j].is_some() && qd[j] != 0.0 && next.velocity[j].signum() != qd[j].signum();
            if crossed {
                self.state.velocity[j] = 0.0;
            }
        }
    }
}

/// One classical Runge–Kutta step of `(q̇, q̈) = (q̇, M⁻¹(τ − C q̇ − f))` at constant torque.
fn rk4(model: &ArmModel, s: &JointState, tau: &JointVector<2>, h: f64) -> JointState {
    rk4_of(s, h, |q, qd| model.forward_dynamics(q, qd, tau))
}

/// One classical Runge–Kutta step of `(q̇, q̈) = (q̇, acceleration(q, q̇))`.
fn rk4_of(
    s: &JointState,
    h: f64,
    acceleration: impl Fn(&JointVector<2>, &JointVector<2>) -> JointVector<2>,
) -> JointState {
    let deriv = |q: &JointVector<2>, qd: &JointVector<2>| (*qd, acceleration(q, qd));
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
    fn a_braked_joint_holds_against_the_other_s_motion_until_pushed_beyond_its_torque() {
        let brake = HoldingBrake { torque_nm: 5.0, engage_s: 0.0, release_s: 0.0 };
        let mut plant = free_arm(JointVector::zeros()).with_brakes([None, Some(brake)]);
        let q2 = plant.state.position[1];
        // Joint 1 driven at 20 N m: the elbow's brake takes the reaction (about 1 N m).
        for _ in 0..100 {
            plant.advance(&JointVector::<2>::new(20.0, 0.0), 1e-3);
        }
        assert_eq!((plant.state.position[1], plant.state.velocity[1]), (q2, 0.0));
        assert!(plant.state.velocity[0] > 0.5, "{}", plant.state.velocity[0]);
        // 8 N m on the elbow is more than its brake holds: it slips, braked by the 5 N m.
        plant.advance(&JointVector::<2>::new(0.0, 8.0), 0.05);
        assert!(plant.state.velocity[1] > 0.5, "{}", plant.state.velocity[1]);
        assert_eq!(plant.brake_holds(1), Some(true));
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

    fn cicese_at_rest(realism: Realism) -> Plant {
        Plant::new(
            ArmModel::cicese(),
            JointVector::<2>::new(115.0, 15.0),
            Encoder::new(1 << 20),
            1e-5,
            JointVector::<2>::new(0.3, 1.2),
        )
        .with_realism(realism)
    }

    #[test]
    fn the_current_loop_reaches_63_percent_of_a_step_at_one_over_its_bandwidth() {
        let w = TAU * 1000.0;
        let mut plant = free_arm(JointVector::zeros())
            .with_realism(Realism { current_bandwidth_rad_s: Some(w), ..Realism::default() });
        let u = JointVector::<2>::new(10.0, -1.0);
        let mean = plant.advance(&u, 1.0 / w);
        let expected = 1.0 - (-1.0f64).exp(); // 0.632
        for j in 0..2 {
            let fraction = plant.delivered_torque()[j] / u[j];
            assert!((fraction - expected).abs() < 1e-12, "joint {j}: {fraction}");
            // The mean of u (1 − e^(−ω t)) over [0, 1/ω] is u e^(−1).
            assert!((mean[j] / u[j] - (-1.0f64).exp()).abs() < 1e-12, "joint {j}: mean {}", mean[j]);
        }
        // Five time constants on, within e^(−5) of the command; the lag's own order of steps
        // does not matter (10 µs sub-steps or 1 ms ones give the same exact exponential).
        plant.advance(&u, 4.0 / w);
        assert!(((plant.delivered_torque()[0] / u[0]) - (1.0 - (-5.0f64).exp())).abs() < 1e-12);
        // Ideal: the command, at once.
        let mut ideal = free_arm(JointVector::zeros());
        assert_eq!(ideal.advance(&u, 1e-3), u);
        assert_eq!(ideal.delivered_torque(), u);
    }

    #[test]
    fn the_quantiser_puts_the_command_on_the_grid_within_half_a_step() {
        let limit = JointVector::<2>::new(115.0, 15.0);
        let step = [0.115, 0.015];
        let realism = Realism { torque_quantum_nm: Some(step), ..Realism::default() };
        for k in 0..20_000 {
            let command = JointVector::<2>::new(-130.0 + 0.013 * k as f64, -17.0 + 0.0017 * k as f64);
            let q = realism.quantise(&command, &limit);
            for j in 0..2 {
                let multiple = q[j] / step[j];
                assert!((multiple - multiple.round()).abs() < 1e-9, "{} is off the grid", q[j]);
                let clipped = command[j].clamp(-limit[j], limit[j]);
                assert!((q[j] - clipped).abs() <= 0.5 * step[j] + 1e-12, "{} for {}", q[j], command[j]);
                assert!(q[j].abs() <= limit[j]);
            }
        }
        // Through the plant: the applied torque of a command between two steps.
        let mut plant = free_arm(JointVector::zeros()).with_realism(realism);
        let applied = plant.advance(&JointVector::<2>::new(1.0, 0.1), 1e-3);
        assert!((applied[0] - 9.0 * 0.115).abs() < 1e-12 && (applied[1] - 7.0 * 0.015).abs() < 1e-12, "{applied}");
    }

    #[test]
    fn ripple_torque_at_known_angles() {
        let ripple = Ripple { amplitude_nm: [0.3, 0.05], periods_per_rev: [50.0, 72.0] };
        let realism = Realism { ripple: Some(ripple), ..Realism::default() };
        let zero = JointVector::zeros();
        let at = |q1: f64, q2: f64| realism.extra_torque_nm(&JointVector::<2>::new(q1, q2), &zero);
        let quarter = |n: f64| TAU / n / 4.0;
        let t = at(quarter(50.0), quarter(72.0));
        assert!((t[0] - 0.3).abs() < 1e-12 && (t[1] - 0.05).abs() < 1e-12, "{t}");
        let t = at(3.0 * quarter(50.0), 3.0 * quarter(72.0));
        assert!((t[0] + 0.3).abs() < 1e-12 && (t[1] + 0.05).abs() < 1e-12, "{t}");
        let t = at(TAU / 50.0 * 7.0, 0.0);
        assert!(t[0].abs() < 1e-12 && t[1] == 0.0, "{t}");
        // Periodic: one ripple period on, the same torque.
        let (a, b) = (at(0.123, 0.456), at(0.123 + TAU / 50.0, 0.456 + TAU / 72.0));
        assert!((a - b).abs().max() < 1e-12);
        // On the arm: from rest at a ripple peak, the acceleration of the ripple's torque.
        let mut plant = free_arm(JointVector::zeros());
        plant.state.position = JointVector::<2>::new(quarter(50.0), 1.2);
        let mut rippled = plant.clone().with_realism(realism);
        let expected = plant.model.forward_dynamics(&plant.state.position, &zero, &at(quarter(50.0), 1.2));
        rippled.advance(&zero, 1e-4);
        let acc = (rippled.state.velocity) / 1e-4;
        assert!((acc - expected).norm() < 1e-3 * expected.norm(), "{acc} vs {expected}");
    }

    fn stiction(stiction_nm: [f64; 2], stribeck: f64) -> Realism {
        let mut arm = ArmSection { stiction_nm, stribeck_velocity_rad_s: stribeck, ..ArmSection::default() };
        arm.ripple_nm = [0.0; 2];
        Realism::of(&arm, &AmplifierSection::default())
    }

    #[test]
    fn stiction_holds_a_joint_below_breakaway_and_releases_it_above() {
        // Coulomb 7.17 and 1.734 N m; breakaway 20 % above.
        let fs = [8.6, 2.08];
        let (vs, vst) = (1e-3, 0.02);
        let run = |realism: Realism, tau: [f64; 2]| {
            let mut plant = cicese_at_rest(realism);
            for _ in 0..500 {
                plant.advance(&JointVector::from(tau), 1e-3);
            }
            *plant.state()
        };
        // Above Coulomb, below breakaway: held, but for the smoothing's creep
        // |q̇| ≈ v_s atanh(τ / F_s).
        let below = [8.0, 1.9];
        let held = run(stiction(fs, vst), below);
        for j in 0..2 {
            let creep = vs * (below[j] / fs[j]).atanh();
            assert!(held.velocity[j].abs() <= 1.5 * creep, "joint {j}: {} rad/s", held.velocity[j]);
            assert!((held.position[j] - [0.3, 1.2][j]).abs() <= 0.5 * 1.5 * creep + 1e-3 * creep, "joint {j}");
        }
        // The same torque without stiction moves the arm: Coulomb alone does not hold it.
        let free = run(Realism::default(), below);
        assert!(free.velocity.min() > 5.0 * vst, "{}", free.velocity);
        // Beyond breakaway: it lets go and runs well beyond the Stribeck velocity.
        let moving = run(stiction(fs, vst), [9.0, 2.2]);
        assert!(moving.velocity.min() > 3.0 * vst, "{}", moving.velocity);
    }

    #[test]
    fn stribeck_friction_falls_monotonically_from_stiction_to_coulomb() {
        let (fc, fs, vs, vst) = ([7.17, 1.734], [8.6, 2.08], 1e-3, 0.02);
        let Some(s) = stiction(fs, vst).stiction else { panic!("stiction on") };
        for j in 0..2 {
            // The friction beyond the viscous term: F_c tanh(v/v_s) + the excess.
            let f = |v: f64| fc[j] * (v / vs).tanh() + s.excess_friction_nm(j, v);
            let mut last = f(5.0 * vs);
            assert!(last <= fs[j] && last > fc[j] + 0.9 * (fs[j] - fc[j]), "joint {j}: {last} at 5 v_s");
            for k in 1..=1000 {
                let v = 5.0 * vs + (5.0 * vst - 5.0 * vs) * k as f64 / 1000.0;
                let now = f(v);
                assert!(now <= last && now >= fc[j] - 1e-12, "joint {j}: {now} after {last} at {v}");
                // Odd: the same friction the other way.
                assert!((f(-v) + now).abs() < 1e-12);
                last = now;
            }
            // At v_st the excess is down to 1/e; five of them on, it is Coulomb.
            let at_vst = f(vst) - fc[j];
            assert!((at_vst - (fs[j] - fc[j]) * (-1.0f64).exp()).abs() < 1e-9, "{at_vst}");
            assert!((last - fc[j]).abs() < 1e-9 * fc[j]);
            // Zero at rest: the right-hand side is smooth there.
            assert_eq!(s.excess_friction_nm(j, 0.0), 0.0);
        }
    }

    #[test]
    fn latch_jitter_is_bounded_uniform_and_repeats_with_its_seed() {
        let w = 20e-6;
        let offsets = |seed: u64| {
            let mut enc = Encoder::new(1 << 20).with_latch_jitter(w, seed);
            (0..10_000)
                .flat_map(|_| {
                    let d = [0, 1].map(|j| enc.latch_offset_s(j).unwrap());
                    enc.next_sample();
                    d
                })
                .collect::<Vec<f64>>()
        };
        let d = offsets(4);
        assert!(d.iter().all(|x| x.abs() <= w));
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let var = d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64;
        assert!(mean.abs() < 0.05 * w, "mean {mean}");
        // Uniform on ±w: variance w²/3.
        assert!((var / (w * w / 3.0) - 1.0).abs() < 0.05, "variance {var}");
        assert_eq!(d, offsets(4));
        assert_ne!(d, offsets(5));
        assert_eq!(Encoder::new(8).with_latch_jitter(0.0, 4), Encoder::new(8));
    }

    #[test]
    fn a_jittered_latch_reads_the_position_at_the_jittered_instant() {
        let v0 = JointVector::<2>::new(3.0, -8.0);
        let mut jittered = free_arm(v0);
        jittered.encoder = Encoder::new(1 << 20).with_latch_jitter(50e-6, 9);
        let mut nominal = free_arm(v0);
        let mut moved = 0;
        for k in 1..=40 {
            jittered.advance(&JointVector::zeros(), 1e-3);
            nominal.advance(&JointVector::zeros(), 1e-3);
            let counts = jittered.encoder_counts();
            for (j, &count) in counts.iter().enumerate() {
                let d = jittered.encoder.latch_offset_s(j).unwrap();
                // The same arm integrated to exactly t + δ: the count of its position, unless
                // that is within a thousandth of a count of a boundary.
                let mut exact = free_arm(v0);
                exact.advance(&JointVector::zeros(), k as f64 * 1e-3 + d);
                let truth = exact.state.position[j] * f64::from(1u32 << 20) / TAU;
                if (truth - truth.round()).abs() > 1e-3 {
                    assert_eq!(count, truth.floor() as i64, "sample {k}, joint {j}, δ = {d} s");
                }
                moved += usize::from(count != nominal.encoder_counts()[j]);
            }
        }
        // 3 and 8 rad/s over up to 50 µs: tens of counts; the jitter shows.
        assert!(moved > 70, "{moved}");
    }

    #[test]
    fn with_every_option_off_the_plant_is_the_plant_of_before() {
        let arm = ArmSection::default();
        let realism = Realism::of(&arm, &AmplifierSection::default());
        assert_eq!(realism, Realism::default());
        let section = EncoderSection::default();
        assert_eq!(Encoder::of(&section, 3), Encoder::new(1 << 20));
    }
}
