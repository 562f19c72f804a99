//! Pure control math for scarad: the 2-link SCARA's kinematics and dynamics, the per-joint
//! disturbance observer (DOB), PD on the simple equivalent robot dynamics (SERD), the paper's
//! Cartesian acceleration modifier, trajectories, and the path metrics of DESIGN.md §3.
//!
//! Nothing here does I/O. [`Controller::step`] and everything it calls works on
//! fixed-size `nalgebra` types and never allocates (proved by `tests/no_alloc.rs`).
//!
//! Conventions: SI units throughout (m, rad, s, kg, N m); joint vectors are
//! [`JointVector`]s indexed from joint 1 = index 0; Cartesian vectors are [`Cartesian`] in the
//! base frame of the arm. Field and argument names carry the unit where it is not obvious.

mod bounds;
mod config;
mod controller;
mod dob;
mod dynamics;
mod estimator;
pub mod identify;
mod kinematics;
mod lowpass;
mod metrics;
mod modifier;
mod motion;
mod online_model;
mod path;
mod path_motion;
mod pd;
mod progress;
mod reference;
mod servo;
mod task;
mod time_scaling;
mod topp;
mod trajectory;

pub use bounds::TorqueBounds;
pub use config::{ConfigError, ControllerConfig, LookaheadConfig, Mode, VelocitySensing};
pub use controller::{BrakingInstall, Controller, StepOutput};
pub use dob::{DisturbanceObserver, DobConfig, DobError, FilteredMotion, MAX_ORDER as MAX_DOB_ORDER};
pub use dynamics::{ArmModel, InertiaConstants, LinkParams};
pub use estimator::{
    gains_for_bandwidth, steady_state_gains, tracking_index, EstimatorConfig, EstimatorError, JointState,
    StateEstimator, DEFAULT_SPEED_RATIO, MAX_BANDWIDTH_PERIODS,
};
pub use kinematics::{wrap_angle, Elbow, KinematicsError, TwoLink};
pub use metrics::{evaluate, MetricSample, PathMetrics, ARRIVAL_TOLERANCE_M, END_ERROR_DELAY_S};
pub use modifier::{affine_interval, alpha_interval, AccelerationModifier, AlphaInterval, RecoveryGains};
pub use motion::{Brake, Jog, JogLimits, JogSpace, JointMove, Motion, MotionKind};
pub use online_model::{CorrectionEstimate, CorrectionEstimator, IDENTIFICATION_BANDWIDTH_RAD_S};
pub use path::{
    Path, PathError, PathKind, PathPoint, PathSpec, Segment, JOIN_TOLERANCE_M, MAX_SEGMENTS, TANGENT_TOLERANCE_RAD,
};
pub use path_motion::{
    task_sample, Braking, BrakingReplan, PathMotion, PathMotionError, Route, Timing, REPLAN_LATENCY_S,
};
pub use pd::{pd_torque, JointSetpoint, PdGains};
pub use progress::Progress;
pub use reference::JogReference;
pub use task::{Inadmissible, Modification, TaskSample};
pub use time_scaling::{
    accel_interval, JointPathPoint, PathTorque, PlanError, Planner, Serd, SerdCorrection, SpeedTable, GRID_INTERVALS,
};
pub use topp::{time_optimal, TimeOptimal};
pub use trajectory::{ProfilePoint, TrajectoryError, Trapezoid};

// The unit tests share the integration tests' controller configuration, which names this
// crate by its package name.
#[cfg(test)]
extern crate self as scarad_control;
#[cfg(test)]
#[path = "../tests/common/mod.rs"]
mod common;

/// A vector with one entry per joint.
pub type JointVector<const N: usize> = nalgebra::SVector<f64, N>;
/// An N×N joint-space matrix.
pub type JointMatrix<const N: usize> = nalgebra::SMatrix<f64, N, N>;
/// A position, velocity or acceleration in the arm's base plane (m, m/s, m/s²).
pub type Cartesian = nalgebra::Vector2<f64>;
