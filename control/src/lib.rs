//! Pure control math for scarad: the 2-link SCARA's kinematics and dynamics, the per-joint
//! disturbance observer (DOB), PD on the simple equivalent robot dynamics (SERD), the paper's
//! Cartesian acceleration modifier, trajectories, and the path metrics of DESIGN.md §3.
//!
//! Nothing here does I/O. [`controller::Controller::step`] and everything it calls works on
//! fixed-size `nalgebra` types and never allocates (proved by `tests/no_alloc.rs`).
//!
//! Conventions: SI units throughout (m, rad, s, kg, N m); joint vectors are
//! [`JointVector`]s indexed from joint 1 = index 0; Cartesian vectors are [`Cartesian`] in the
//! base frame of the arm. Field and argument names carry the unit where it is not obvious.

pub mod bounds;
pub mod config;
pub mod controller;
pub mod dob;
pub mod dynamics;
pub mod identify;
pub mod kinematics;
pub mod lowpass;
pub mod metrics;
pub mod modifier;
pub mod motion;
pub mod online_model;
pub mod path;
pub mod path_motion;
pub mod pd;
pub mod progress;
pub(crate) mod reference;
pub(crate) mod servo;
pub mod task;
pub mod time_scaling;
pub mod topp;
pub mod trajectory;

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
