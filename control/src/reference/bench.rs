//! A bench for the references' tests: the joint servo of the shared test configuration on an
//! arm that is where the last setpoint was, no controller around them.

use super::{Clock, Followed, PathReference, Reference, Sample};
use crate::common::reference_config;
use crate::config::{ControllerConfig, Mode};
use crate::kinematics::Elbow;
use crate::path::Path;
use crate::path_motion::PathMotion;
use crate::servo::JointServo;
use crate::time_scaling::SerdCorrection;
use crate::{Cartesian, JointVector};

/// The paper line's start (m), where the benches hold the tip.
pub const START: Cartesian = Cartesian::new(0.4, 0.4);

/// The servo on an arm that is SERD itself (`M̂ q̈ = τ`, under the configured actuation
/// delay), its configuration and the clock.
pub struct Bench {
    pub config: ControllerConfig,
    pub servo: JointServo,
    /// Time since the reference started (s).
    pub time_s: f64,
    samples: u64,
    q: JointVector<2>,
    qd: JointVector<2>,
    /// The command the amplifier applies next under a one-period delay (N m).
    in_flight: JointVector<2>,
}

impl Bench {
    /// Holding the joints at `q` (rad) in `mode`.
    pub fn new(mode: Mode, q: JointVector<2>) -> Self {
        let config = reference_config(mode);
        let servo = JointServo::new(&config, q).unwrap();
        Bench { servo, config, time_s: 0.0, samples: 0, q, qd: JointVector::zeros(), in_flight: JointVector::zeros() }
    }

    /// Holding the tip at [`START`] on the upper elbow in `mode`.
    pub fn at_start(mode: Mode) -> Self {
        Bench::new(mode, reference_config(mode).kinematics.inverse(&START, Elbow::Up).unwrap())
    }

    /// The paper's line from [`START`], planned for the bench's mode.
    pub fn paper_line(&self) -> PathMotion {
        let line = Path::line(START, Cartesian::new(18.0, -80.0), 0.8).unwrap();
        PathMotion::plan(&self.config, line, Elbow::Up, 2.0, 82.0).unwrap()
    }

    /// `motion` as a reference from its start, nothing identified before.
    pub fn start(&self, motion: &PathMotion) -> Reference {
        Reference::Path(PathReference::start(motion, &self.config, SerdCorrection::default()).unwrap())
    }

    /// The PD period (s).
    pub fn period_s(&self) -> f64 {
        self.config.pd_period_s()
    }

    /// One sample: `follow` gives the reference, the servo acts on it, the arm moves.
    pub fn step(&mut self, follow: impl FnOnce(&Sample<'_>) -> Followed) -> Followed {
        let measured = self.servo.sense(&self.q);
        let followed = follow(&Sample::new(
            &self.config,
            Clock::of(&self.config),
            &self.servo,
            &measured,
            self.time_s,
            self.samples,
        ));
        let command = self.servo.actuate(&measured, followed.setpoint, followed.open_loop).torque_nm;
        let applied = if self.config.actuation_delay_cycles == 0 { command } else { self.in_flight };
        self.in_flight = command;
        let (dt, qdd) = (self.period_s(), applied.component_div(&self.config.dob.nominal_inertia_kgm2));
        self.q += self.qd * dt + qdd * (0.5 * dt * dt);
        self.qd += qdd * dt;
        self.time_s += dt;
        self.samples += 1;
        followed
    }

    /// Follows `reference` until it is done, at most `max` samples: what each gave.
    pub fn run(&mut self, reference: &mut Reference, max: usize) -> Vec<Followed> {
        let mut samples = Vec::new();
        for _ in 0..max {
            let followed = self.step(|sample| reference.follow(sample));
            reference.advance(self.period_s());
            samples.push(followed);
            if reference.is_done(self.time_s, &followed.modified) {
                break;
            }
        }
        samples
    }
}
