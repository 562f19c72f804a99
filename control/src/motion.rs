//! Motions the controller can follow besides holding still: a path (line, arc, blended
//! polyline, timed by the controller's mode), a synchronised joint-space point-to-point move,
//! jogs in joint or Cartesian space, the controlled stops of each, and a joint's identification. Every type here is
//! `Copy` and is sampled without allocation.

use crate::identify::Identification;
use crate::path_motion::PathMotion;
use crate::pd::JointSetpoint;
use crate::trajectory::{TrajectoryError, Trapezoid};
use crate::JointVector;
use serde::{Deserialize, Serialize};

/// A point-to-point move in joint space: both joints follow one normalised trapezoid, so
/// they start and arrive together, each within its own speed and acceleration limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointMove {
    start: JointVector<2>,
    delta: JointVector<2>,
    profile: Trapezoid,
}

impl JointMove {
    /// From `start` to `end` (rad) within per-joint `speed_rad_s` and `accel_rad_s2`.
    pub fn new(
        start: JointVector<2>,
        end: JointVector<2>,
        speed_rad_s: &JointVector<2>,
        accel_rad_s2: &JointVector<2>,
    ) -> Result<Self, TrajectoryError> {
        let delta = end - start;
        let (mut speed, mut accel) = (f64::INFINITY, f64::INFINITY);
        for j in 0..2 {
            if delta[j].abs() > 0.0 {
                speed = speed.min(speed_rad_s[j] / delta[j].abs());
                accel = accel.min(accel_rad_s2[j] / delta[j].abs());
            }
        }
        if !speed.is_finite() {
            // Already there: a zero-length move that ends at once.
            speed = 1.0;
            accel = 1.0;
        }
        Ok(JointMove { start, delta, profile: Trapezoid::new(1.0, speed, accel)? })
    }

    /// Duration (s).
    pub fn duration_s(&self) -> f64 {
        self.profile.duration_s()
    }

    /// The setpoint at `t_s` after the start.
    pub fn sample(&self, t_s: f64) -> JointSetpoint<2> {
        let p = self.profile.sample(t_s);
        JointSetpoint {
            position: self.start + self.delta * p.s,
            velocity: self.delta * p.speed,
            acceleration: self.delta * p.accel,
        }
    }

    /// Where it ends (rad).
    pub fn end(&self) -> JointVector<2> {
        self.start + self.delta
    }

    /// Each joint's deceleration on the profile (rad/s²): what a stop uses.
    pub fn decel(&self) -> JointVector<2> {
        self.delta.abs() * self.profile.accel()
    }
}

/// Which space a jog moves in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JogSpace {
    /// Velocities are joint rates (rad/s).
    Joint,
    /// Velocities are the tip's (m/s).
    Cartesian,
}

/// A continuous jog: the velocity ramps towards `target` at `accel` per component, and back
/// to zero when the target is set to zero (a lapsed lease or a stop). Each joint slows down
/// in time to stop exactly at its `limits`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jog {
    /// Joint or Cartesian.
    pub space: JogSpace,
    /// Velocity to reach (rad/s or m/s per component).
    pub target: JointVector<2>,
    /// Ramp rate (rad/s² or m/s² per component).
    pub accel: JointVector<2>,
    /// Where each joint must stop, and how hard it may brake to.
    pub limits: JogLimits,
}

/// The joint range a jog stays inside: each joint's velocity is kept low enough that braking
/// at `decel_rad_s2` stops it at `min_rad` or `max_rad`, not past.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JogLimits {
    /// Lowest joint angles (rad).
    pub min_rad: JointVector<2>,
    /// Highest joint angles (rad).
    pub max_rad: JointVector<2>,
    /// Deceleration the stop at a limit is planned with (rad/s², positive).
    pub decel_rad_s2: JointVector<2>,
}

impl JogLimits {
    /// The fastest joint `j`, at `position` (rad) and moving at `velocity` (rad/s) now, may
    /// move at the end of the next `period_s` in the direction of `direction`'s sign and still
    /// stop exactly at its limit there.
    ///
    /// The setpoint moves by the step's mean velocity, `(v + v')·T/2`; `v'` is the largest
    /// value that leaves the continuous braking distance `v'²/2a` after the step:
    /// `v'²/2a + (v + v')·T/2 = d`. Once this binds, each next solution is `v' − aT`: the
    /// setpoint brakes at exactly `a`, with `v²/2a` left, until a last partial step (see
    /// [`JogLimits::clamp`]).
    pub fn speed_towards(&self, j: usize, position: f64, velocity: f64, direction: f64, period_s: f64) -> f64 {
        let a = self.decel_rad_s2[j];
        let (distance, speed) = if direction > 0.0 {
            (self.max_rad[j] - position, velocity)
        } else {
            (position - self.min_rad[j], -velocity)
        };
        let left = distance - 0.5 * speed * period_s;
        if left <= 0.0 {
            return 0.0;
        }
        let half = 0.5 * a * period_s;
        ((half * half + 2.0 * a * left).sqrt() - half).max(0.0)
    }

    /// `position` held inside the limits: a step that would pass a limit ends on it (the
    /// last, partial step of a stop, shorter than a period at the braking rate).
    pub fn clamp(&self, j: usize, position: f64) -> f64 {
        position.clamp(self.min_rad[j], self.max_rad[j])
    }

    /// The range widened to take in `position` (rad): a joint outside its limits may move
    /// back inside but no further out than it is.
    pub fn containing(self, position: &JointVector<2>) -> JogLimits {
        JogLimits { min_rad: self.min_rad.inf(position), max_rad: self.max_rad.sup(position), ..self }
    }
}

/// Braking to rest from a moving setpoint at constant deceleration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Brake {
    start: JointVector<2>,
    velocity: JointVector<2>,
    duration_s: f64,
}

impl Brake {
    /// From `start` moving at `velocity`, each component decelerating to zero in the same
    /// time, the shortest that keeps every component within its `decel`.
    pub fn new(start: JointVector<2>, velocity: JointVector<2>, decel: &JointVector<2>) -> Self {
        // A component that is not moving needs no deceleration (and may have none).
        let duration_s =
            (0..2).filter(|&i| velocity[i] != 0.0).map(|i| velocity[i].abs() / decel[i]).fold(0.0, f64::max);
        Brake { start, velocity, duration_s }
    }

    /// Duration (s).
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Position, velocity, acceleration at `t_s` after braking began.
    pub fn sample(&self, t_s: f64) -> (JointVector<2>, JointVector<2>, JointVector<2>) {
        if self.duration_s <= 0.0 {
            return (self.start, JointVector::zeros(), JointVector::zeros());
        }
        let t = t_s.clamp(0.0, self.duration_s);
        let decel = -self.velocity / self.duration_s;
        let position = self.start + self.velocity * t + decel * (0.5 * t * t);
        if t_s >= self.duration_s {
            (position, JointVector::zeros(), JointVector::zeros())
        } else {
            (position, self.velocity + decel * t, decel)
        }
    }
}

/// What the controller is asked to follow.
// A path carries its speed table inline (a few kB): boxing it would make the real-time loop
// free memory when a motion ends.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Standing still at the last setpoint.
    Hold,
    /// A path in the plane.
    Path(PathMotion),
    /// A joint-space point-to-point move.
    Joint(JointMove),
    /// A jog.
    Jog(Jog),
    /// Braking in joint space.
    JointBrake(Brake),
    /// Identifying one joint's inertia: it is excited, the other holds.
    Identify(Identification),
}

impl Motion {
    /// How long the motion is planned to take (s): a path at its profile's speed (the
    /// look-ahead arrives later where the torque limits slow it); `None` for holding and a jog,
    /// which lasts as long as it is renewed.
    pub fn planned_duration_s(&self) -> Option<f64> {
        match self {
            Motion::Path(path) => Some(path.route.profile.duration_s()),
            Motion::Joint(m) => Some(m.duration_s()),
            Motion::JointBrake(b) => Some(b.duration_s()),
            Motion::Identify(id) => Some(id.duration_s()),
            Motion::Hold | Motion::Jog(_) => None,
        }
    }
}

/// What the controller is doing, without the motion's data (for status and telemetry). Its
/// serde form is its [`name`](MotionKind::name), as the daemon's telemetry carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MotionKind {
    /// Standing still.
    Hold,
    /// Following a path.
    Path,
    /// A joint-space move.
    #[serde(rename = "joint move")]
    Joint,
    /// A jog.
    Jog,
    /// A controlled stop (of a path or a joint move).
    Stopping,
    /// Identifying a joint's inertia.
    Identify,
}

impl MotionKind {
    /// A short name for status displays.
    pub fn name(&self) -> &'static str {
        match self {
            MotionKind::Hold => "hold",
            MotionKind::Path => "path",
            MotionKind::Joint => "joint move",
            MotionKind::Jog => "jog",
            MotionKind::Stopping => "stopping",
            MotionKind::Identify => "identify",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_move_is_synchronised_and_within_each_joints_limits() {
        let m = JointMove::new(
            JointVector::<2>::new(0.0, 1.0),
            JointVector::<2>::new(1.0, 0.5),
            &JointVector::<2>::new(2.0, 2.0),
            &JointVector::<2>::new(10.0, 1.0),
        )
        .unwrap();
        let dt = 1e-4;
        let mut t = 0.0;
        while t <= m.duration_s() + dt {
            let s = m.sample(t);
            assert!(s.velocity[0].abs() <= 2.0 + 1e-9 && s.velocity[1].abs() <= 2.0 + 1e-9);
            assert!(s.acceleration[0].abs() <= 10.0 + 1e-9 && s.acceleration[1].abs() <= 1.0 + 1e-9);
            t += dt;
        }
        // Joint 2's acceleration limit binds: 0.5 rad at 1 rad/s² is a triangle of 2·√0.5 s.
        assert!((m.duration_s() - 2.0 * 0.5f64.sqrt()).abs() < 1e-9, "{}", m.duration_s());
        assert_eq!(m.sample(m.duration_s()).position, m.end());
    }

    #[test]
    fn jog_limits_let_a_joint_outside_move_back_in_but_no_further_out() {
        let limits = JogLimits {
            min_rad: JointVector::<2>::new(-1.0, -1.0),
            max_rad: JointVector::<2>::new(1.0, 1.0),
            decel_rad_s2: JointVector::repeat(10.0),
        };
        let widened = limits.containing(&JointVector::<2>::new(1.2, 0.0));
        assert_eq!((widened.min_rad, widened.max_rad), (limits.min_rad, JointVector::<2>::new(1.2, 1.0)));
        assert_eq!(widened.speed_towards(0, 1.2, 0.0, 1.0, 1e-3), 0.0, "outwards: nowhere to go");
        // Inwards from rest 2.2 rad from the far limit: sqrt(2 a d) less the half step.
        let inwards = widened.speed_towards(0, 1.2, 0.0, -1.0, 1e-3);
        assert!((inwards - ((0.005f64.powi(2) + 44.0).sqrt() - 0.005)).abs() < 1e-12, "{inwards}");
        assert_eq!(widened.clamp(0, 1.3), 1.2);
    }

    #[test]
    fn brake_stops_in_the_shortest_common_time_and_stays_stopped() {
        let b = Brake::new(
            JointVector::<2>::new(0.0, 0.0),
            JointVector::<2>::new(1.0, -2.0),
            &JointVector::<2>::new(4.0, 4.0),
        );
        assert!((b.duration_s() - 0.5).abs() < 1e-12);
        let (p, v, _) = b.sample(0.5);
        assert_eq!(v, JointVector::<2>::zeros());
        assert!((p - JointVector::<2>::new(0.25, -0.5)).norm() < 1e-12);
        let (p2, _, a) = b.sample(10.0);
        assert_eq!(p2, p);
        assert_eq!(a, JointVector::<2>::zeros());
    }
}
