//! The joint servo, the same whatever the arm is asked to follow: the velocity estimate from
//! encoder differences, the DOB, PD on SERD within the bound `τ_max = τ_lim − δ̂` that the DOB
//! leaves it, the clip to `±τ_lim`, and the actuation delay the DOB must know of. One sample is
//! [`JointServo::sense`] (what the arm did) and then [`JointServo::actuate`] (the command for a
//! joint setpoint); the reference in between may use what was sensed.

use crate::bounds::TorqueBounds;
use crate::config::{ControllerConfig, Mode};
use crate::dob::{DisturbanceObserver, DobError, FilteredMotion};
use crate::dynamics::ArmModel;
use crate::lowpass;
use crate::pd::{pd_torque, JointSetpoint, PdGains};
use crate::JointVector;

/// What the servo measured at the start of a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Joint positions from the encoders (rad).
    pub position: JointVector<2>,
    /// The encoder-difference velocity (rad/s): what the DOB takes (its `Q` filters it).
    pub raw_velocity_rad_s: JointVector<2>,
    /// The low-passed velocity (rad/s): what the PD and the modifier use.
    pub velocity_rad_s: JointVector<2>,
    /// The DOB's estimate `δ̂` (N m; zero without a DOB).
    pub disturbance_nm: JointVector<2>,
    /// What the PD may use once the DOB has taken `δ̂`: `−τ_lim − δ̂ ≤ τ_pd ≤ τ_lim − δ̂`.
    pub pd_bounds: TorqueBounds<2>,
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

/// The servo's state: the filters, the DOB, the setpoint it tracks and the command in flight.
#[derive(Debug, Clone)]
pub struct JointServo {
    period_s: f64,
    torque_limit_nm: JointVector<2>,
    nominal_inertia_kgm2: JointVector<2>,
    gains: PdGains<2>,
    law: Law,
    /// The amplifier applies a command one period late (a synchronous RPDO).
    delayed: bool,
    velocity_pole: JointVector<2>,
    previous_position: Option<JointVector<2>>,
    filtered_velocity: JointVector<2>,
    setpoint: JointSetpoint<2>,
    /// The setpoint's position difference through the velocity filter (rad/s).
    filtered_setpoint_velocity: JointVector<2>,
    /// The last command, for a one-period actuation delay.
    previous_command: JointVector<2>,
}

impl JointServo {
    /// A servo holding `q_hold` (rad) with the law `config.mode` calls for.
    pub fn new(config: &ControllerConfig, q_hold: JointVector<2>) -> Result<Self, DobError> {
        let period_s = config.pd_period_s();
        let law = match (config.mode, config.nominal_model) {
            (Mode::Topp, Some(model)) => Law::ComputedTorque(model),
            (mode, _) => Law::Serd {
                observer: mode.uses_dob().then(|| DisturbanceObserver::new(&config.dob, period_s)).transpose()?,
            },
        };
        Ok(JointServo {
            period_s,
            torque_limit_nm: config.torque_limit_nm,
            nominal_inertia_kgm2: config.dob.nominal_inertia_kgm2,
            gains: config.gains,
            law,
            delayed: config.actuation_delay_cycles != 0,
            velocity_pole: lowpass::pole(&config.velocity_filter_rad_s, period_s),
            previous_position: None,
            filtered_velocity: JointVector::zeros(),
            setpoint: JointSetpoint::hold(q_hold),
            filtered_setpoint_velocity: JointVector::zeros(),
            previous_command: JointVector::zeros(),
        })
    }

    /// The joint setpoint of the last sample.
    pub fn setpoint(&self) -> &JointSetpoint<2> {
        &self.setpoint
    }

    /// The nominal inertias `M̂_ii` of SERD (kg m²).
    pub fn nominal_inertia(&self) -> &JointVector<2> {
        &self.nominal_inertia_kgm2
    }

    /// The start of a sample with the measured joint positions `q` (rad): the velocity
    /// estimate, and the DOB's estimate with the bound it leaves the PD.
    pub fn sense(&mut self, q: &JointVector<2>) -> Measurement {
        let raw_velocity = self.previous_position.map_or(JointVector::zeros(), |prev| (q - prev) / self.period_s);
        self.previous_position = Some(*q);
        self.filtered_velocity = lowpass::step(&self.filtered_velocity, &raw_velocity, &self.velocity_pole);
        let disturbance = match &self.law {
            Law::Serd { observer: Some(dob) } => dob.estimate(&raw_velocity),
            _ => JointVector::zeros(),
        };
        Measurement {
            position: *q,
            raw_velocity_rad_s: raw_velocity,
            velocity_rad_s: self.filtered_velocity,
            disturbance_nm: disturbance,
            pd_bounds: TorqueBounds::after_disturbance(&self.torque_limit_nm, &disturbance),
        }
    }

    /// The joint motion behind the DOB's estimate of this sample (`None` without a DOB).
    pub fn observed_motion(&self, measured: &Measurement) -> Option<FilteredMotion<2>> {
        match &self.law {
            Law::Serd { observer: Some(dob) } => Some(dob.filtered_motion(&measured.raw_velocity_rad_s)),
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
        let setpoint_rate = (self.setpoint.position - previous_setpoint) / self.period_s;
        self.filtered_setpoint_velocity =
            lowpass::step(&self.filtered_setpoint_velocity, &setpoint_rate, &self.velocity_pole);
        // What the PD tracks: the setpoint, its velocity seen through the measurement's filter.
        let tracked = JointSetpoint { velocity: self.filtered_setpoint_velocity, ..self.setpoint };

        let (q, velocity) = (&measured.position, &measured.velocity_rad_s);
        let limit = TorqueBounds::symmetric(&self.torque_limit_nm);
        let (mut pd, mut torque) = match &self.law {
            Law::ComputedTorque(model) => {
                // Computed torque of the nominal model along the setpoint, PD on the error.
                let s = &self.setpoint;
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
            dob.advance(&measured.raw_velocity_rad_s, &applied);
        }
        Actuation {
            torque_nm: torque,
            pd_torque_nm: pd,
            disturbance_nm: disturbance,
            at_limit: limit.at_bound(&torque, 1e-9),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::reference_config;

    const Q0: JointVector<2> = JointVector::<2>::new(0.3, 1.2);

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
            (first.raw_velocity_rad_s, first.velocity_rad_s),
            (JointVector::<2>::zeros(), JointVector::<2>::zeros())
        );
        let v = JointVector::<2>::new(0.5, -1.0);
        let a = (-2000.0f64 * 1e-4).exp();
        for k in 1..=200 {
            let m = servo.sense(&(Q0 + v * (k as f64 * 1e-4)));
            assert!((m.raw_velocity_rad_s - v).norm() < 1e-9, "{}", m.raw_velocity_rad_s);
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
}
