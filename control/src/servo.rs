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
