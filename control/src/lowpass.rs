//! The first-order low-pass `Q_1(s) = g/(s+g)`, discretised exactly for a zero-order-hold
//! input: `y ← a y + (1−a) u` with `a = e^{−gT}`. The DOB's Q cascade and the velocity filter
//! are both built from it.

use crate::JointVector;

/// Pole `a = e^{−gT}` of each joint's section for cut-off `g` (rad/s) at period `T` (s).
pub fn pole<const N: usize>(bandwidth_rad_s: &JointVector<N>, period_s: f64) -> JointVector<N> {
    bandwidth_rad_s.map(|g| (-g * period_s).exp())
}

/// One update of a section: `a y + (1−a) u`, per joint.
pub fn step<const N: usize>(state: &JointVector<N>, input: &JointVector<N>, pole: &JointVector<N>) -> JointVector<N> {
    JointVector::from_fn(|i, _| pole[i] * state[i] + (1.0 - pole[i]) * input[i])
}
