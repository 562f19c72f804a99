//! The joint servo, the same whatever the arm is asked to follow: the joint state it senses
//! ([`Sensing`]: the state estimator of [`crate::estimator`], or the encoder difference through
//! a low-pass), the DOB, PD on SERD within the bound `τ_max = τ_lim − δ̂` that the DOB leaves
//! it, the clip to `±τ_lim`, and the actuation delay: the DOB (and the estimator) are fed the
//! torque in force over each period, and with the estimator under a one-period delay the PD
//! acts on the state predicted for the instant its command will act, against this sample's
//! setpoint: the setpoint is the arm's one period on, so that the acceleration a reference
//! chose for this period is the one the command acts with. One sample is
//! [`JointServo::sense`] (what the arm did) and then [`JointServo::actuate`] (the command for a
//! joint setpoint); the reference in between may use what was sensed.

use crate::bounds::TorqueBounds;
use crate::config::{ConfigError, ControllerConfig, Mode, VelocitySensing};
use crate::dob::{DisturbanceObserver, FilteredMotion};
use crate::dynamics::ArmModel;
use crate::estimator::{JointState, NoiseMeter, StateEstimator, DEFAULT_SPEED_RATIO};
use crate::lowpass;
use crate::pd::{pd_torque, JointSetpoint, PdGains};
use crate::JointVector;

/// Bandwidth of the running mean of `δ̂` at rest (rad/s), what a joint that starts to hold
/// holds: the load at rest, learnt over seconds. A SCARA's joints carry no gravity load; at
/// rest the DOB's estimate is mostly the friction of the joint's last creep, which the joint's
/// static friction provides by itself and whose sign changes as it settles, and a held torque
/// that is not the load makes a joint without static friction creep out of its window. The
/// mean starts from zero and learns only at rest, outside the window.
pub const RESTING_DISTURBANCE_BANDWIDTH_RAD_S: f64 = 0.5;

/// What the servo measured at the start of a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Joint positions as the encoders read them (rad).
    pub encoder_position: JointVector<2>,
    /// The joint positions the PD and the references use (rad): the estimate, or the reading.
    pub position: JointVector<2>,
    /// The joint velocities the PD and the references use (rad/s): the estimate, or the
    /// low-passed encoder difference.
    pub velocity_rad_s: JointVector<2>,
    /// The velocity the DOB takes (rad/s): the estimate where the estimator is fast enough to
    /// build the DOB on, else the encoder difference (the DOB's `Q` filters it).
    pub dob_velocity_rad_s: JointVector<2>,
    /// The DOB's estimate `δ̂` (N m; zero without a DOB).
    pub disturbance_nm: JointVector<2>,
    /// What the PD may use once the DOB has taken `δ̂`: `−τ_lim − δ̂ ≤ τ_pd ≤ τ_lim − δ̂`.
    pub pd_bounds: TorqueBounds<2>,
    /// Joints holding still inside their window around a setpoint at rest.
    pub holding: [bool; 2],
}

impl Measurement {
    /// The joint state the PD and the references use.
    fn state(&self) -> JointState<2> {
        JointState { position: self.position, velocity: self.velocity_rad_s }
    }
}

/// A joint whose command this sample is given rather than servoed (an identification's
/// excitation with its weak loop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenLoopJoint {
    /// The joint (0-based).
    pub joint: usize,
    /// Its command before the clip to `±τ_lim` (N m).
    pub torque_nm: f64,
}

/// The command of one sample and its parts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuation {
    /// Torque command for the amplifiers, inside `±τ_lim` (N m).
    pub torque_nm: JointVector<2>,
    /// PD output after its bound `τ_max = τ_lim − δ̂` (N m); under computed torque, the
    /// feedback part; on an open-loop joint, its command.
    pub pd_torque_nm: JointVector<2>,
    /// The estimate `δ̂` the command compensates (N m; zero on an open-loop joint).
    pub disturbance_nm: JointVector<2>,
    /// Joints whose command sits at `±τ_lim`.
    pub at_limit: [bool; 2],
}

/// How the command is made from the setpoint.
#[derive(Debug, Clone)]
enum Law {
    /// PD on SERD with acceleration feed-forward, plus `δ̂` where a DOB runs.
    Serd { observer: Option<DisturbanceObserver<2>> },
    /// Computed torque of this full model along the setpoint, PD on the error, no DOB (`topp`).
    ComputedTorque(ArmModel),
}

/// How the servo senses the joints' state.
#[derive(Debug, Clone)]
#[expect(
    clippy::large_enum_variant,
    reason = "not boxed: the servo is rebuilt inside the control cycle (Controller::reset), which must not allocate"
)]
enum Sensing {
    /// The encoder difference through a first-order low-pass for the PD and the references,
    /// the raw difference for the DOB; the PD compares the filtered velocity with the
    /// setpoint's own difference through the same filter, so the filter's lag is on both
    /// sides.
    LowPass {
        pole: JointVector<2>,
        filtered_velocity: JointVector<2>,
        /// The setpoint's position difference through the filter (rad/s).
        filtered_setpoint_velocity: JointVector<2>,
    },
    /// The state estimator, with the holding of joints at rest it makes possible.
    Estimator(Estimating),
}

/// The state estimator and what holding still needs.
#[derive(Debug, Clone)]
struct Estimating {
    estimator: StateEstimator<2>,
    /// The DOB is built on the estimate: the two close a loop (`δ̂` drives the estimator's
    /// model) that is well damped only with the estimator [`DEFAULT_SPEED_RATIO`] times faster
    /// than the DOB, which a slow rate may not allow; there the DOB takes the encoder
    /// difference, as the paper's does, and only the PD and the references see the estimate.
    dob_on_estimate: bool,
    /// Per joint: holding still inside its window around a setpoint at rest. There the DOB's
    /// estimate is held and the estimator runs at its holding bandwidth: near rest a DOB that
    /// goes on compensating friction, whose slope there is far steeper than any damping the
    /// servo adds, makes the joint hunt — a limit cycle of tens of counts.
    holding: [bool; 2],
    /// The DOB's estimate each holding joint holds (N m).
    held_disturbance: JointVector<2>,
    /// The running mean of `δ̂` at rest outside the window (N m).
    resting_disturbance: JointVector<2>,
    resting_pole: f64,
    /// The half-width of the window a joint holds in (rad).
    hold_window_rad: JointVector<2>,
    /// The speed below which a joint inside its window starts to hold (rad/s).
    hold_speed_rad_s: JointVector<2>,
    /// The bandwidths' fall with the measured noise, where the DOB is built on the estimate.
    adaptation: Option<Adaptation>,
    /// The PD's own estimate, where it is to be slower than the estimator's.
    feedback: Option<Feedback>,
}

/// A second estimate of the same readings and model for the PD alone, slower than the one the
/// DOB is built on: the DOB needs its estimate three times faster than its `Q`, while the PD's
/// `K_d M̂` turns the estimate's noise into torque and needs it only some fifteen times faster
/// than its own poles.
#[derive(Debug, Clone)]
struct Feedback {
    estimator: StateEstimator<2>,
    /// Its configured bandwidth (rad/s); it follows the estimator's where that falls below.
    bandwidth_rad_s: JointVector<2>,
    /// This sample's estimate.
    state: JointState<2>,
}

/// The DOB's and the estimator's bandwidths under the measured reading noise `σ_n`: as
/// configured up to a reference noise `σ_0`, above it both times `√(σ_0/σ_n)`, the law of the
/// steady-state Kalman filter's bandwidth (`ω = √(σ_a/σ_n)`, [`crate::estimator`]).
#[derive(Debug, Clone)]
struct Adaptation {
    meter: NoiseMeter<2>,
    reference_noise_rad: JointVector<2>,
    /// The configured bandwidths (rad/s).
    dob_bandwidth_rad_s: JointVector<2>,
    estimator_bandwidth_rad_s: JointVector<2>,
}

impl Adaptation {
    /// The DOB's and the estimator's bandwidths for the noise measured so far (rad/s).
    fn bandwidths(&self) -> (JointVector<2>, JointVector<2>) {
        let noise = self.meter.noise_rad();
        let scale = JointVector::<2>::from_fn(|j, _| {
            if noise[j] > self.reference_noise_rad[j] {
                (self.reference_noise_rad[j] / noise[j]).sqrt()
            } else {
                1.0
            }
        });
        (self.dob_bandwidth_rad_s.component_mul(&scale), self.estimator_bandwidth_rad_s.component_mul(&scale))
    }
}

/// The servo's state: the sensing, the DOB, the setpoint it tracks and the command in flight.
#[derive(Debug, Clone)]
pub struct JointServo {
    period_s: f64,
    torque_limit_nm: JointVector<2>,
    nominal_inertia_kgm2: JointVector<2>,
    gains: PdGains<2>,
    law: Law,
    /// The amplifier applies a command one period late (a synchronous RPDO).
    delayed: bool,
    sensing: Sensing,
    /// The last encoder reading, for the difference.
    previous_reading: Option<JointVector<2>>,
    setpoint: JointSetpoint<2>,
    /// The last command, for a one-period actuation delay.
    previous_command: JointVector<2>,
}

impl JointServo {
    /// A servo holding `q_hold` (rad) with the law `config.mode` calls for.
    pub fn new(config: &ControllerConfig, q_hold: JointVector<2>) -> Result<Self, ConfigError> {
        let period_s = config.pd_period_s();
        let law = match (config.mode, config.nominal_model) {
            (Mode::Topp, Some(model)) => Law::ComputedTorque(model),
            (mode, _) => Law::Serd {
                observer: mode.uses_dob().then(|| DisturbanceObserver::new(&config.dob, period_s)).transpose()?,
            },
        };
        let dob_runs = matches!(law, Law::Serd { observer: Some(_) });
        let sensing = match &config.velocity {
            VelocitySensing::LowPass { cutoff_rad_s } => Sensing::LowPass {
                pole: lowpass::pole(cutoff_rad_s, period_s),
                filtered_velocity: JointVector::zeros(),
                filtered_setpoint_velocity: JointVector::zeros(),
            },
            VelocitySensing::Estimator { estimator, hold_window_rad, reference_noise_rad } => {
                let dob_on_estimate = (0..2).all(|j| {
                    estimator.bandwidth_rad_s[j] >= DEFAULT_SPEED_RATIO * config.dob.bandwidth_rad_s[j] * (1.0 - 1e-9)
                });
                let slower = (0..2).any(|j| estimator.feedback_bandwidth_rad_s[j] < estimator.bandwidth_rad_s[j]);
                Sensing::Estimator(Estimating {
                    estimator: StateEstimator::new(estimator, period_s)?,
                    feedback: slower
                        .then(|| {
                            Ok::<_, ConfigError>(Feedback {
                                estimator: StateEstimator::new(&estimator.feedback(), period_s)?,
                                bandwidth_rad_s: estimator.feedback_bandwidth_rad_s,
                                state: JointState { position: q_hold, velocity: JointVector::zeros() },
                            })
                        })
                        .transpose()?,
                    dob_on_estimate,
                    adaptation: reference_noise_rad.filter(|_| dob_on_estimate && dob_runs).map(|reference| {
                        Adaptation {
                            meter: NoiseMeter::new(&reference, period_s),
                            reference_noise_rad: reference,
                            dob_bandwidth_rad_s: config.dob.bandwidth_rad_s,
                            estimator_bandwidth_rad_s: estimator.bandwidth_rad_s,
                        }
                    }),
                    holding: [false; 2],
                    held_disturbance: JointVector::zeros(),
                    resting_disturbance: JointVector::zeros(),
                    resting_pole: (-RESTING_DISTURBANCE_BANDWIDTH_RAD_S * period_s).exp(),
                    hold_window_rad: *hold_window_rad,
                    // A joint crossing its window at the PD's own speed of response is not at rest.
                    hold_speed_rad_s: hold_window_rad.component_mul(&config.gains.kp_per_s2.map(f64::sqrt)),
                })
            }
        };
        Ok(JointServo {
            period_s,
            torque_limit_nm: config.torque_limit_nm,
            nominal_inertia_kgm2: config.dob.nominal_inertia_kgm2,
            gains: config.gains,
            law,
            delayed: config.actuation_delay_cycles != 0,
            sensing,
            previous_reading: None,
            setpoint: JointSetpoint::hold(q_hold),
            previous_command: JointVector::zeros(),
        })
    }

    /// The joint setpoint of the last sample.
    pub fn setpoint(&self) -> &JointSetpoint<2> {
        &self.setpoint
    }

    /// Tracks `position` moving at `velocity` from now on, without a step in the tracked
    /// velocity: a stop that starts from where the arm is rather than from where the setpoint
    /// had got to.
    pub fn rebase(&mut self, position: JointVector<2>, velocity: JointVector<2>) {
        self.setpoint = JointSetpoint { position, velocity, acceleration: JointVector::zeros() };
        if let Sensing::LowPass { filtered_setpoint_velocity, .. } = &mut self.sensing {
            *filtered_setpoint_velocity = velocity;
        }
    }

    /// The nominal inertias `M̂_ii` of SERD (kg m²).
    pub fn nominal_inertia(&self) -> &JointVector<2> {
        &self.nominal_inertia_kgm2
    }

    /// The start of a sample with the encoder readings `q` (rad): the joint state, and the
    /// DOB's estimate with the bound it leaves the PD.
    pub fn sense(&mut self, q: &JointVector<2>) -> Measurement {
        let difference = self.previous_reading.map_or(JointVector::zeros(), |previous| (q - previous) / self.period_s);
        self.previous_reading = Some(*q);
        let (state, dob_velocity, holding) = match &mut self.sensing {
            Sensing::LowPass { pole, filtered_velocity, .. } => {
                *filtered_velocity = lowpass::step(filtered_velocity, &difference, pole);
                (JointState { position: *q, velocity: *filtered_velocity }, difference, [false; 2])
            }
            Sensing::Estimator(e) => {
                if let Some(adaptation) = &e.adaptation {
                    let (dob, estimator) = adaptation.bandwidths();
                    // All at most as configured, which the estimators and the DOB checked.
                    e.estimator.set_bandwidth(&estimator);
                    if let Some(feedback) = &mut e.feedback {
                        feedback.estimator.set_bandwidth(&feedback.bandwidth_rad_s.inf(&estimator));
                    }
                    if let Law::Serd { observer: Some(observer) } = &mut self.law {
                        observer.set_bandwidth(&dob, self.period_s);
                    }
                }
                let state = e.estimator.update(q, &e.holding);
                if let Some(feedback) = &mut e.feedback {
                    feedback.state = feedback.estimator.update(q, &e.holding);
                }
                (state, if e.dob_on_estimate { state.velocity } else { difference }, e.holding)
            }
        };
        let mut disturbance = match &self.law {
            Law::Serd { observer: Some(dob) } => dob.estimate(&dob_velocity),
            _ => JointVector::zeros(),
        };
        if let Sensing::Estimator(e) = &self.sensing {
            for j in (0..2).filter(|&j| e.holding[j]) {
                disturbance[j] = e.held_disturbance[j];
            }
        }
        Measurement {
            encoder_position: *q,
            position: state.position,
            velocity_rad_s: state.velocity,
            dob_velocity_rad_s: dob_velocity,
            disturbance_nm: disturbance,
            pd_bounds: TorqueBounds::after_disturbance(&self.torque_limit_nm, &disturbance),
            holding,
        }
    }

    /// The joint motion behind the DOB's estimate of this sample (`None` without a DOB).
    pub fn observed_motion(&self, measured: &Measurement) -> Option<FilteredMotion<2>> {
        match &self.law {
            Law::Serd { observer: Some(dob) } => Some(dob.filtered_motion(&measured.dob_velocity_rad_s)),
            _ => None,
        }
    }

    /// The torque a reference may plan the coming accelerations with, leaving the PD
    /// `headroom` (a fraction of `τ_lim`) to correct what no plan foresees: `δ̂` lags the
    /// disturbance it estimates. Without a DOB the PD has the whole range.
    pub fn planning_bounds(&self, measured: &Measurement, headroom: f64) -> TorqueBounds<2> {
        match &self.law {
            Law::Serd { observer: Some(_) } => {
                let headroom = self.torque_limit_nm * headroom;
                TorqueBounds { lower: measured.pd_bounds.lower + headroom, upper: measured.pd_bounds.upper - headroom }
            }
            _ => TorqueBounds::symmetric(&self.torque_limit_nm),
        }
    }

    /// What the PD acts on and tracks: with the estimator, its own estimate where it has one,
    /// and under a one-period actuation delay the state one period on under the torque in
    /// flight (the command made now acts then); with the low-pass, the setpoint's velocity seen
    /// through the measurement's filter. The setpoint is this sample's either way: under the
    /// delay the arm follows it one period behind. Tracking the setpoint one period on instead
    /// would ask the first period of every acceleration of a torque already sent, and a joint
    /// that accelerates at its torque limit never makes that period up.
    fn acting(&mut self, measured: &Measurement) -> (JointState<2>, JointSetpoint<2>) {
        let estimated = measured.state();
        match &mut self.sensing {
            Sensing::LowPass { filtered_setpoint_velocity, .. } => {
                (estimated, JointSetpoint { velocity: *filtered_setpoint_velocity, ..self.setpoint })
            }
            Sensing::Estimator(e) => {
                let own = e.feedback.as_ref().map_or(estimated, |f| f.state);
                if self.delayed {
                    let in_flight =
                        (self.previous_command - measured.disturbance_nm).component_div(&self.nominal_inertia_kgm2);
                    (e.estimator.predicted(&own, &in_flight), self.setpoint)
                } else {
                    (own, self.setpoint)
                }
            }
        }
    }

    /// The end of a sample: the command that tracks `setpoint` (held where it is for `None`,
    /// a reference that left the reachable region) with `open_loop`'s joint given its own
    /// command, and the DOB moved on with the torque in force over the coming period.
    pub fn actuate(
        &mut self,
        measured: &Measurement,
        setpoint: Option<JointSetpoint<2>>,
        open_loop: Option<OpenLoopJoint>,
    ) -> Actuation {
        let previous_setpoint = self.setpoint.position;
        self.setpoint = setpoint.unwrap_or_else(|| JointSetpoint::hold(self.setpoint.position));
        if let Sensing::LowPass { pole, filtered_setpoint_velocity, .. } = &mut self.sensing {
            let setpoint_rate = (self.setpoint.position - previous_setpoint) / self.period_s;
            *filtered_setpoint_velocity = lowpass::step(filtered_setpoint_velocity, &setpoint_rate, pole);
        }
        let (acting, tracked) = self.acting(measured);

        let (q, velocity) = (&acting.position, &acting.velocity);
        let limit = TorqueBounds::symmetric(&self.torque_limit_nm);
        let (mut pd, mut torque) = match &self.law {
            Law::ComputedTorque(model) => {
                // Computed torque of the nominal model along the setpoint (its own velocity, not
                // the filtered one the PD compares with), PD on the error.
                let s = if matches!(self.sensing, Sensing::LowPass { .. }) { self.setpoint } else { tracked };
                let feedback = JointSetpoint { acceleration: JointVector::zeros(), ..tracked };
                let pd = pd_torque(&self.gains, &self.nominal_inertia_kgm2, &feedback, q, velocity);
                (pd, limit.clip(&(model.inverse_dynamics(&s.position, &s.velocity, &s.acceleration) + pd)))
            }
            Law::Serd { .. } => {
                let pd =
                    measured.pd_bounds.clip(&pd_torque(&self.gains, &self.nominal_inertia_kgm2, &tracked, q, velocity));
                (pd, limit.clip(&(pd + measured.disturbance_nm)))
            }
        };
        let mut disturbance = measured.disturbance_nm;
        if let Some(OpenLoopJoint { joint, torque_nm }) = open_loop {
            pd[joint] = torque_nm;
            let limit_j = self.torque_limit_nm[joint];
            torque[joint] = pd[joint].clamp(-limit_j, limit_j);
            // Not applied: the DOB still runs on the torque applied, so it takes over without
            // a jump when the joint is servoed again.
            disturbance[joint] = 0.0;
        }

        let applied = if self.delayed { self.previous_command } else { torque };
        self.previous_command = torque;
        if let Law::Serd { observer: Some(dob) } = &mut self.law {
            dob.advance_except(&measured.dob_velocity_rad_s, &applied, &measured.holding);
        }
        if let Sensing::Estimator(e) = &mut self.sensing {
            let estimated = measured.state();
            let acceleration = (applied - measured.disturbance_nm).component_div(&self.nominal_inertia_kgm2);
            e.estimator.advance(&estimated, &acceleration);
            if let Some(feedback) = &mut e.feedback {
                feedback.estimator.advance(&feedback.state, &acceleration);
            }
            if let Some(adaptation) = &mut e.adaptation {
                adaptation.meter.observe(&measured.encoder_position, &acceleration);
            }
            let released = e.update_holding(&estimated, measured, &self.setpoint, open_loop.map(|o| o.joint));
            if let Law::Serd { observer: Some(dob) } = &mut self.law {
                for j in (0..2).filter(|&j| released[j]) {
                    dob.restart_at_rest(j, e.held_disturbance[j]);
                }
            }
        }
        Actuation {
            torque_nm: torque,
            pd_torque_nm: pd,
            disturbance_nm: disturbance,
            at_limit: limit.at_bound(&torque, 1e-9),
        }
    }
}

impl Estimating {
    /// Whether each joint holds from the next sample on: its setpoint at rest, and the joint
    /// inside its window and slower than its holding speed to start holding, inside twice the
    /// window to go on. A joint that starts to hold holds the running mean of `δ̂` at rest
    /// ([`RESTING_DISTURBANCE_BANDWIDTH_RAD_S`]). An open-loop joint does not hold. Returns the
    /// joints that stop holding, whose DOB goes on from the value they held.
    fn update_holding(
        &mut self,
        estimated: &JointState<2>,
        measured: &Measurement,
        setpoint: &JointSetpoint<2>,
        open_loop: Option<usize>,
    ) -> [bool; 2] {
        let held_before = self.holding;
        for j in 0..2 {
            let at_rest = setpoint.velocity[j] == 0.0 && setpoint.acceleration[j] == 0.0 && open_loop != Some(j);
            let error = (estimated.position[j] - setpoint.position[j]).abs();
            let window = self.hold_window_rad[j];
            let holds = at_rest
                && if self.holding[j] {
                    error <= 2.0 * window
                } else {
                    error <= window && estimated.velocity[j].abs() <= self.hold_speed_rad_s[j]
                };
            if at_rest && !self.holding[j] {
                let a = self.resting_pole;
                self.resting_disturbance[j] = a * self.resting_disturbance[j] + (1.0 - a) * measured.disturbance_nm[j];
            }
            if holds && !self.holding[j] {
                self.held_disturbance[j] = self.resting_disturbance[j];
            }
            self.holding[j] = holds;
        }
        std::array::from_fn(|j| held_before[j] && !self.holding[j])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::reference_config;
    use crate::estimator::{gains_for_bandwidth, EstimatorConfig};

    const Q0: JointVector<2> = JointVector::<2>::new(0.3, 1.2);

    /// A 2^20-count encoder's quantum (rad).
    const COUNT: f64 = std::f64::consts::TAU / 1_048_576.0;

    /// The reference configuration with the state estimator at `bandwidth` (rad/s).
    fn estimating(mode: Mode, delay: usize, bandwidth: f64) -> JointServo {
        let velocity = VelocitySensing::Estimator {
            estimator: EstimatorConfig {
                bandwidth_rad_s: JointVector::<2>::repeat(bandwidth),
                holding_bandwidth_rad_s: JointVector::<2>::repeat(bandwidth / 10.0),
                feedback_bandwidth_rad_s: JointVector::<2>::repeat(bandwidth),
            },
            hold_window_rad: JointVector::<2>::repeat(3.0 * COUNT),
            reference_noise_rad: None,
        };
        let config = ControllerConfig { actuation_delay_cycles: delay, velocity, ..reference_config(mode) };
        JointServo::new(&config, Q0).unwrap()
    }

    fn servo(mode: Mode, delay: usize) -> JointServo {
        JointServo::new(&ControllerConfig { actuation_delay_cycles: delay, ..reference_config(mode) }, Q0).unwrap()
    }

    /// One sample of an arm that does not move whatever the command (a blocked arm).
    fn blocked(servo: &mut JointServo, setpoint: JointSetpoint<2>) -> (Measurement, Actuation) {
        let measured = servo.sense(&Q0);
        (measured, servo.actuate(&measured, Some(setpoint), None))
    }

    #[test]
    fn the_velocity_is_the_encoder_difference_through_the_low_pass() {
        let mut servo = servo(Mode::Pd, 0);
        let first = servo.sense(&Q0);
        assert_eq!(
            (first.dob_velocity_rad_s, first.velocity_rad_s),
            (JointVector::<2>::zeros(), JointVector::<2>::zeros())
        );
        let v = JointVector::<2>::new(0.5, -1.0);
        let a = (-2000.0f64 * 1e-4).exp();
        for k in 1..=200 {
            let m = servo.sense(&(Q0 + v * (k as f64 * 1e-4)));
            assert!((m.dob_velocity_rad_s - v).norm() < 1e-9, "{}", m.dob_velocity_rad_s);
            let expected = v * (1.0 - a.powi(k));
            assert!((m.velocity_rad_s - expected).norm() < 1e-9, "{k}: {} vs {expected}", m.velocity_rad_s);
        }
    }

    #[test]
    fn on_a_setpoint_ramp_the_filter_lags_both_sides_alike() {
        // The arm on the setpoint at every sample: the setpoint's own difference through the
        // same filter cancels the measurement's lag exactly, where the setpoint's velocity
        // would leave `K_d` times the lag.
        let mut servo = servo(Mode::Pd, 0);
        let v = JointVector::<2>::new(0.5, -1.0);
        for k in 0..100 {
            let position = Q0 + v * (k as f64 * 1e-4);
            let measured = servo.sense(&position);
            let setpoint = JointSetpoint { position, velocity: v, acceleration: JointVector::zeros() };
            let out = servo.actuate(&measured, Some(setpoint), None);
            assert_eq!(out.pd_torque_nm, JointVector::<2>::zeros(), "{k}");
            assert!(k < 30 || (v - measured.velocity_rad_s).norm() < 1e-2 * v.norm());
        }
    }

    #[test]
    fn the_pd_keeps_within_what_the_dob_leaves_and_the_command_within_the_limit() {
        let mut servo = servo(Mode::PdDob, 0);
        let limit = TorqueBounds::symmetric(&JointVector::<2>::new(115.0, 15.0));
        let far = JointSetpoint::hold(Q0 + JointVector::<2>::new(0.5, -0.5));
        let mut saw_compensation = false;
        for _ in 0..2_000 {
            let (measured, out) = blocked(&mut servo, far);
            let bounds = measured.pd_bounds;
            assert_eq!(bounds, TorqueBounds::after_disturbance(&limit.upper, &measured.disturbance_nm));
            assert_eq!(out.pd_torque_nm, bounds.clip(&out.pd_torque_nm));
            assert_eq!(out.torque_nm, limit.clip(&(out.pd_torque_nm + measured.disturbance_nm)));
            assert_eq!(out.at_limit, limit.at_bound(&out.torque_nm, 1e-9));
            saw_compensation |= measured.disturbance_nm.norm() > 1.0;
        }
        // Blocked, the DOB takes what is applied for a disturbance; the PD sits at its bound
        // and the sum at the limit.
        let (_, out) = blocked(&mut servo, far);
        assert!(saw_compensation);
        assert_eq!(out.at_limit, [true, true]);
        assert_eq!(out.torque_nm, JointVector::<2>::new(115.0, -15.0));
    }

    #[test]
    fn the_dob_sees_a_command_when_the_amplifier_applies_it() {
        // Blocked at rest, a command from the first sample on: the estimate moves one sample
        // later under a one-period actuation delay.
        let first_estimate = |delay| {
            let mut servo = servo(Mode::PdDob, delay);
            let offset = JointSetpoint::hold(Q0 + JointVector::<2>::new(0.01, 0.01));
            (0..10).position(|_| blocked(&mut servo, offset).0.disturbance_nm != JointVector::<2>::zeros()).unwrap()
        };
        assert_eq!(first_estimate(1), first_estimate(0) + 1);
    }

    #[test]
    fn computed_torque_feeds_the_models_torque_forward_and_the_pd_corrects_without_acceleration() {
        let setpoint = JointSetpoint {
            position: Q0 + JointVector::<2>::new(1e-5, -1e-5),
            velocity: JointVector::<2>::new(0.2, -0.1),
            acceleration: JointVector::<2>::new(3.0, -2.0),
        };
        let (mut topp, mut pd) = (servo(Mode::Topp, 0), servo(Mode::Pd, 0));
        let (measured, ct) = blocked(&mut topp, setpoint);
        let (_, serd) = blocked(&mut pd, setpoint);
        let model = reference_config(Mode::Topp).nominal_model.unwrap();
        let feedforward = model.inverse_dynamics(&setpoint.position, &setpoint.velocity, &setpoint.acceleration);
        assert_eq!(measured.disturbance_nm, JointVector::<2>::zeros());
        assert!(ct.pd_torque_nm.norm() > 0.0 && ct.at_limit == [false, false]);
        assert_eq!(ct.torque_nm, feedforward + ct.pd_torque_nm);
        let inertia_times_acceleration = JointVector::<2>::new(2.28 * 3.0, 0.1 * -2.0);
        assert!((serd.pd_torque_nm - ct.pd_torque_nm - inertia_times_acceleration).norm() < 1e-9);
    }

    #[test]
    fn an_open_loop_joint_gets_its_own_command_clipped_without_compensation() {
        let mut servo = servo(Mode::PdDob, 0);
        let far = JointSetpoint::hold(Q0 + JointVector::<2>::new(0.05, 0.05));
        for _ in 0..200 {
            blocked(&mut servo, far);
        }
        let measured = servo.sense(&Q0);
        assert!(measured.disturbance_nm[1] != 0.0 && measured.disturbance_nm[0] != 0.0);
        let out = servo.actuate(&measured, Some(far), Some(OpenLoopJoint { joint: 1, torque_nm: 40.0 }));
        assert_eq!((out.pd_torque_nm[1], out.torque_nm[1], out.disturbance_nm[1]), (40.0, 15.0, 0.0));
        assert_eq!(out.disturbance_nm[0], measured.disturbance_nm[0]);
        assert_eq!(out.torque_nm[0], (out.pd_torque_nm[0] + measured.disturbance_nm[0]).clamp(-115.0, 115.0));
    }

    #[test]
    fn an_unreachable_setpoint_is_held_where_it_was() {
        let mut servo = servo(Mode::PdDob, 0);
        let measured = servo.sense(&Q0);
        servo.actuate(&measured, None, None);
        assert_eq!(*servo.setpoint(), JointSetpoint::hold(Q0));
    }

    #[test]
    fn the_plan_leaves_the_pd_headroom_only_where_a_dob_takes_its_share() {
        for (mode, observed) in [(Mode::Pd, false), (Mode::PdDob, true), (Mode::Lookahead, true), (Mode::Topp, false)] {
            let mut servo = servo(mode, 0);
            for _ in 0..50 {
                blocked(&mut servo, JointSetpoint::hold(Q0 + JointVector::<2>::new(0.05, 0.05)));
            }
            let measured = servo.sense(&Q0);
            let bounds = servo.planning_bounds(&measured, 0.1);
            assert_eq!(servo.observed_motion(&measured).is_some(), observed, "{mode}");
            let expected = if observed {
                let headroom = JointVector::<2>::new(11.5, 1.5);
                TorqueBounds { lower: measured.pd_bounds.lower + headroom, upper: measured.pd_bounds.upper - headroom }
            } else {
                TorqueBounds::symmetric(&JointVector::<2>::new(115.0, 15.0))
            };
            assert_eq!(bounds, expected, "{mode}");
        }
    }

    /// SERD exactly (`M̂ q̈ = τ`, no disturbance) with the command applied one period late, from
    /// `q`, `v` with nothing in flight: each sample's PD torque, its value by the PD law on the
    /// true state one period on against `setpoint(k)`, and the arm's position one period on.
    fn delayed_double_integrator(
        setpoint: impl Fn(usize) -> JointSetpoint<2>,
        mut q: JointVector<2>,
        mut v: JointVector<2>,
        samples: usize,
    ) -> Vec<(JointVector<2>, JointVector<2>, JointVector<2>)> {
        let mut servo = estimating(Mode::Pd, 1, 3000.0);
        let m = JointVector::<2>::new(2.28, 0.1);
        let gains = reference_config(Mode::Pd).gains;
        let mut in_flight = JointVector::<2>::zeros();
        (0..samples)
            .map(|k| {
                let measured = servo.sense(&q);
                let out = servo.actuate(&measured, Some(setpoint(k)), None);
                // The arm over this period, under the command in flight.
                let a = in_flight.component_div(&m);
                q += v * 1e-4 + a * 0.5e-8;
                v += a * 1e-4;
                in_flight = out.torque_nm;
                (out.pd_torque_nm, pd_torque(&gains, &m, &setpoint(k), &q, &v), q)
            })
            .collect()
    }

    #[test]
    fn under_a_delay_the_pd_acts_on_the_state_when_its_command_acts() {
        // The PD's torque is the PD law on the true state one period on, though that state is
        // not yet read, against the setpoint of the sample.
        let setpoint = |k: usize| {
            let t = k as f64 * 1e-4;
            JointSetpoint {
                position: Q0 + JointVector::<2>::new(0.5 * t * t, -0.2 * t * t),
                velocity: JointVector::<2>::new(t, -0.4 * t),
                acceleration: JointVector::<2>::new(1.0, -0.4),
            }
        };
        let samples = delayed_double_integrator(setpoint, Q0, JointVector::<2>::new(0.3, -0.2), 400);
        // From rest, the estimate has converged to the arm's motion within 150 periods.
        for (k, (pd, expected, _)) in samples.iter().enumerate().skip(150) {
            assert!((pd - expected).norm() < 1e-6, "{k}: {pd} vs {expected}");
        }
    }

    #[test]
    fn under_a_delay_an_acceleration_from_rest_is_followed_one_period_behind_without_correction() {
        // From rest on a setpoint accelerating at 40 rad/s² from the first sample: the command
        // made at sample k acts over the period the setpoint accelerates in at sample k + 1, so
        // the arm is where setpoint k is one period on, and the PD has nothing to correct: its
        // torque is the feed-forward M̂ q̈ throughout. A PD that tracked the setpoint one period
        // on would start a period behind and correct it.
        let acceleration = JointVector::<2>::new(40.0, -40.0);
        let setpoint = |k: usize| {
            let t = k as f64 * 1e-4;
            JointSetpoint { position: Q0 + acceleration * (0.5 * t * t), velocity: acceleration * t, acceleration }
        };
        let feed_forward = acceleration.component_mul(&JointVector::<2>::new(2.28, 0.1));
        for (k, (pd, _, q)) in
            delayed_double_integrator(setpoint, Q0, JointVector::<2>::zeros(), 200).iter().enumerate()
        {
            assert!((pd - feed_forward).norm() < 1e-9, "{k}: {pd} vs {feed_forward}");
            assert!((q - setpoint(k).position).norm() < 1e-12, "{k}: {q} vs {}", setpoint(k).position);
        }
    }

    #[test]
    fn the_pd_acts_on_its_own_slower_estimate() {
        // Arm at rest on a setpoint that creeps (so no joint holds), then one count on joint 1's
        // reading: the PD sees it through its own filter at 1200 rad/s, not the estimator's 3000.
        let velocity = VelocitySensing::Estimator {
            estimator: EstimatorConfig {
                bandwidth_rad_s: JointVector::<2>::repeat(3000.0),
                holding_bandwidth_rad_s: JointVector::<2>::repeat(300.0),
                feedback_bandwidth_rad_s: JointVector::<2>::repeat(1200.0),
            },
            hold_window_rad: JointVector::<2>::repeat(3.0 * COUNT),
            reference_noise_rad: None,
        };
        let config = ControllerConfig { actuation_delay_cycles: 0, velocity, ..reference_config(Mode::Pd) };
        let mut servo = JointServo::new(&config, Q0).unwrap();
        let creeping = JointSetpoint { velocity: JointVector::<2>::new(1e-12, 0.0), ..JointSetpoint::hold(Q0) };
        let measured = servo.sense(&Q0);
        servo.actuate(&measured, Some(creeping), None);
        let step = Q0 + JointVector::<2>::new(COUNT, 0.0);
        let measured = servo.sense(&step);
        let out = servo.actuate(&measured, Some(creeping), None);
        let (alpha, beta) = gains_for_bandwidth(1200.0, 1e-4);
        let (main_alpha, _) = gains_for_bandwidth(3000.0, 1e-4);
        assert!((measured.position[0] - Q0[0] - main_alpha * COUNT).abs() < 1e-15, "the references see the first");
        let gains = reference_config(Mode::Pd).gains;
        let expected =
            2.28 * (gains.kd_per_s[0] * (1e-12 - beta * COUNT / 1e-4) + gains.kp_per_s2[0] * (-alpha * COUNT));
        assert!((out.pd_torque_nm[0] - expected).abs() < 1e-9, "{} vs {expected}", out.pd_torque_nm[0]);
    }

    #[test]
    fn the_dob_is_built_on_the_estimate_only_where_the_estimator_is_fast_enough() {
        // The reference DOB is at 500 rad/s: at 1500 rad/s the estimator is three times faster.
        for (bandwidth, on_estimate) in [(1500.0, true), (1000.0, false)] {
            let mut servo = estimating(Mode::PdDob, 0, bandwidth);
            blocked(&mut servo, JointSetpoint::hold(Q0));
            let step = Q0 + JointVector::<2>::new(COUNT, 0.0);
            let measured = servo.sense(&step);
            let difference = (step - Q0) / 1e-4;
            assert_eq!(measured.dob_velocity_rad_s == difference, !on_estimate, "{bandwidth}");
            assert_eq!(measured.dob_velocity_rad_s == measured.velocity_rad_s, on_estimate, "{bandwidth}");
            // At rest on its setpoint the joint holds: one count moves the estimate by
            // (ω_h T)² of the difference, ω_h the holding bandwidth.
            assert_eq!(measured.holding, [true; 2]);
            let share = (bandwidth / 10.0 * 1e-4_f64).powi(2);
            assert!((measured.velocity_rad_s[0] - share * difference[0]).abs() < 1e-9);
        }
    }

    #[test]
    fn a_joint_at_rest_in_its_window_holds_its_estimate_until_it_leaves_twice_the_window() {
        let mut servo = estimating(Mode::PdDob, 0, 3000.0);
        // Blocked away from its setpoint, the DOB takes what holds the arm for a disturbance.
        // The setpoint has been at rest from the start: the servo keeps the running mean of δ̂.
        let away = JointSetpoint::hold(Q0 + JointVector::<2>::new(-0.01, 0.01));
        let pole = (-RESTING_DISTURBANCE_BANDWIDTH_RAD_S * 1e-4).exp();
        let mut mean = JointVector::<2>::zeros();
        for _ in 0..500 {
            let (measured, _) = blocked(&mut servo, away);
            assert_eq!(measured.holding, [false; 2]);
            mean = mean * pole + measured.disturbance_nm * (1.0 - pole);
        }
        // The setpoint comes to the arm: it holds from the next sample on, with that mean,
        // which it keeps while it holds.
        let there = JointSetpoint::hold(Q0);
        let (before, _) = blocked(&mut servo, there);
        mean = mean * pole + before.disturbance_nm * (1.0 - pole);
        let (first, _) = blocked(&mut servo, there);
        assert_eq!(first.holding, [true; 2]);
        assert!(mean.norm() > 0.1 && (first.disturbance_nm - mean).norm() < 1e-9, "{} vs {mean}", first.disturbance_nm);
        for _ in 0..100 {
            let (measured, out) = blocked(&mut servo, there);
            assert_eq!((measured.holding, measured.disturbance_nm), ([true; 2], first.disturbance_nm));
            assert_eq!(out.torque_nm, out.pd_torque_nm + first.disturbance_nm);
        }
        // Pushed 5 counts off, joint 1 holds on; at 7 counts it servos again.
        for (counts, holds) in [(5.0, true), (7.0, false)] {
            let pushed = Q0 + JointVector::<2>::new(counts * COUNT, 0.0);
            let mut measured = servo.sense(&pushed);
            servo.actuate(&measured, Some(there), None);
            for _ in 0..200 {
                measured = servo.sense(&pushed);
                servo.actuate(&measured, Some(there), None);
            }
            assert_eq!(measured.holding, [holds, true], "{counts} counts");
        }
    }

    #[test]
    fn a_joint_that_stops_holding_observes_on_from_the_value_it_held() {
        let mut servo = estimating(Mode::PdDob, 0, 3000.0);
        let away = JointSetpoint::hold(Q0 + JointVector::<2>::new(-0.01, 0.01));
        for _ in 0..500 {
            blocked(&mut servo, away);
        }
        // The setpoint jumps to the arm: the sample before the holding starts the DOB's filters
        // take the PD's new torque, a transient the held value (the mean at rest) is free of.
        let there = JointSetpoint::hold(Q0);
        blocked(&mut servo, there);
        let (first, _) = blocked(&mut servo, there);
        assert_eq!(first.holding, [true; 2]);
        for _ in 0..50 {
            blocked(&mut servo, there);
        }
        // The setpoint starts to move: the next sample observes again, from the held value.
        let moving = JointSetpoint { velocity: JointVector::<2>::new(1e-3, -1e-3), ..there };
        let (last_held, _) = blocked(&mut servo, moving);
        assert_eq!(last_held.holding, [true; 2]);
        let measured = servo.sense(&Q0);
        assert_eq!(measured.holding, [false; 2]);
        assert!(
            (measured.disturbance_nm - first.disturbance_nm).norm() < 1e-9,
            "{} after holding {}",
            measured.disturbance_nm,
            first.disturbance_nm
        );
    }

    #[test]
    fn a_moving_setpoint_or_an_open_loop_joint_never_holds() {
        let mut servo = estimating(Mode::PdDob, 0, 3000.0);
        let creeping = JointSetpoint { velocity: JointVector::<2>::new(1e-9, 0.0), ..JointSetpoint::hold(Q0) };
        for _ in 0..10 {
            let measured = servo.sense(&Q0);
            servo.actuate(&measured, Some(creeping), Some(OpenLoopJoint { joint: 1, torque_nm: 0.0 }));
        }
        assert_eq!(servo.sense(&Q0).holding, [false; 2]);
    }
}
