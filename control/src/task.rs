//! The task-space reference the motions produce and the modifier and the time scaling shape:
//! a sample of the tip's trajectory, and what shaping it did in a modifier period.

use crate::JointVector;

/// A point of a task-space trajectory: position, velocity, acceleration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskSample<const N: usize> {
    /// Position (m).
    pub position: JointVector<N>,
    /// Velocity (m/s).
    pub velocity: JointVector<N>,
    /// Acceleration (m/s²).
    pub acceleration: JointVector<N>,
}

impl<const N: usize> TaskSample<N> {
    /// At rest at `position`.
    pub fn at_rest(position: JointVector<N>) -> Self {
        TaskSample { position, velocity: JointVector::zeros(), acceleration: JointVector::zeros() }
    }
}

/// What the modifier (or the time scaling) did with the requested acceleration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Modification {
    /// The request was admissible and passed unchanged (α = 1).
    Nominal,
    /// A joint would have left its bound: the request was scaled by α (saturated region).
    Scaled {
        /// The scale factor applied.
        alpha: f64,
        /// The joint (0-based) whose bound limited it, if one did.
        binding_joint: Option<usize>,
    },
    /// No scale keeps every joint inside its bound; the modified trajectory coasts (zero
    /// acceleration) and the PD's clip takes over.
    Inadmissible(Inadmissible),
    /// The request was zero (cruise at zero deficit): nothing to scale.
    NoDirection,
    /// Look-ahead: braking on the backward pass (or held at the speed cap), so the tip can
    /// still stop at the end; within the torque bounds.
    Braking,
    /// Look-ahead: the backward pass asked for more braking than the bounds admit now (the
    /// disturbance took more than the planning margin); braking at the bound.
    BrakeShort,
}

impl Modification {
    /// The α applied (1 when unmodified, 0 when inadmissible).
    pub fn alpha(&self) -> f64 {
        match self {
            Modification::Nominal | Modification::NoDirection | Modification::Braking => 1.0,
            Modification::Scaled { alpha, .. } => *alpha,
            Modification::Inadmissible(_) | Modification::BrakeShort => 0.0,
        }
    }

    /// Whether the modifier was limiting (the paper's saturated region).
    pub fn is_saturated(&self) -> bool {
        matches!(self, Modification::Scaled { .. } | Modification::Inadmissible(_) | Modification::BrakeShort)
    }
}

/// Why no α is admissible.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inadmissible {
    /// `D` is singular: the arm is at a kinematic singularity.
    SingularMap,
    /// The joint intervals do not intersect: no acceleration along this direction (not even
    /// zero) keeps every joint inside its bound.
    Empty,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saturation_is_where_the_request_was_cut() {
        let scaled = Modification::Scaled { alpha: 0.25, binding_joint: Some(0) };
        let cases = [
            (Modification::Nominal, 1.0, false),
            (Modification::NoDirection, 1.0, false),
            (Modification::Braking, 1.0, false),
            (scaled, 0.25, true),
            (Modification::Inadmissible(Inadmissible::SingularMap), 0.0, true),
            (Modification::Inadmissible(Inadmissible::Empty), 0.0, true),
            (Modification::BrakeShort, 0.0, true),
        ];
        for (m, alpha, saturated) in cases {
            assert_eq!((m.alpha(), m.is_saturated()), (alpha, saturated), "{m:?}");
        }
    }

    #[test]
    fn at_rest_has_no_motion() {
        let p = JointVector::<2>::new(0.4, -0.2);
        let s = TaskSample::at_rest(p);
        assert_eq!((s.position, s.velocity, s.acceleration), (p, JointVector::zeros(), JointVector::zeros()));
    }
}
