//! Time scaling along a path (the path-parameterisation view of TOPP, the paper's ref. [2]).
//!
//! Along a path `p(s)` followed on one elbow, the joints move on `q(s) = IK(p(s))` with
//! `q̇ = q' ṡ` and `q̈ = q' s̈ + q'' ṡ²`. For any torque model the joint torques at a given
//! `(s, ṡ)` are affine in the path acceleration, `τ = a s̈ + b`, so torque bounds give an
//! interval of admissible `s̈` ([`accel_interval`]). From it: the maximum-velocity curve
//! (the largest `ṡ` at which the interval is not empty), the backward pass (the largest `ṡ`
//! from which the arm can still stop at the end, the boundary of the controllable set) and the
//! forward pass (accelerating as hard as allowed). The look-ahead controller brakes on the
//! backward pass of SERD; the time-optimal planner ([`crate::topp`]) is forward ∧ backward on
//! the full model.

use crate::bounds::TorqueBounds;
use crate::dynamics::ArmModel;
use crate::kinematics::{Elbow, TwoLink};
use crate::modifier::{affine_interval, AlphaInterval};
use crate::path::{Path, PathPoint};
use crate::task::Inadmissible;
use crate::{Cartesian, JointMatrix, JointVector};

/// Grid intervals of a [`SpeedTable`] along the path.
pub const GRID_INTERVALS: usize = 512;

/// The largest `x ≤ hi` for which `holds(x)`, given that it holds at `lo` and everything that
/// holds lies in one interval from `lo` (a convex feasible set): `hi` itself if it holds, else
/// bisection to 2⁻⁶⁰ of `hi − lo`.
pub fn largest_where(lo: f64, hi: f64, holds: impl Fn(f64) -> bool) -> f64 {
    if holds(hi) {
        return hi;
    }
    let (mut lo, mut hi) = (lo, hi);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if holds(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// The joint-space image of one path point: `q(s)`, `q'(s)`, `q''(s)`, with the point itself
/// and the Jacobian there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointPathPoint {
    /// The path point: `p`, `p'`, `p''`.
    pub tip: PathPoint,
    /// `J(q)`.
    pub jacobian: JointMatrix<2>,
    /// Joint angles (rad).
    pub q: JointVector<2>,
    /// `dq/ds` (rad/m).
    pub dq_ds: JointVector<2>,
    /// `d²q/ds²` (rad/m²).
    pub d2q_ds2: JointVector<2>,
}

impl JointPathPoint {
    /// `q = IK(p)`, `q' = J⁻¹ p'`, `q'' = J⁻¹ (p'' − J̇(q, q') q')`; `None` where `p` is out of
    /// reach or the Jacobian is singular.
    pub fn of(kinematics: &TwoLink, elbow: Elbow, point: &PathPoint) -> Option<JointPathPoint> {
        let (q, dq_ds, d2q_ds2) =
            kinematics.inverse_motion(&point.position, &point.tangent, &point.curvature, elbow)?;
        Some(JointPathPoint { tip: *point, jacobian: kinematics.jacobian(&q), q, dq_ds, d2q_ds2 })
    }

    /// Joint velocity at path speed `ṡ` (rad/s).
    pub fn velocity(&self, sdot: f64) -> JointVector<2> {
        self.dq_ds * sdot
    }

    /// Joint acceleration at path speed `ṡ` and acceleration `s̈` (rad/s²).
    pub fn acceleration(&self, sdot: f64, sddot: f64) -> JointVector<2> {
        self.dq_ds * sddot + self.d2q_ds2 * (sdot * sdot)
    }
}

/// A torque model along a path: `τ = a s̈ + b` at a path point and speed.
pub trait PathTorque {
    /// `(a, b)` at `point` moving at `ṡ` (m/s).
    fn affine(&self, point: &JointPathPoint, sdot: f64) -> (JointVector<2>, JointVector<2>);
}

/// SERD, `τ = M̂ q̈`, what the arm looks like to the PD once the DOB has taken the rest; with
/// what the controller has identified of the rest on the way ([`SerdCorrection`]), the part
/// of the DOB's work that grows with the acceleration the path asks for, which a braking plan
/// must budget for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Serd {
    /// Nominal inertias `M̂_ii` (kg m²).
    pub inertia_kgm2: JointVector<2>,
    /// The identified inertia beyond `M̂` (zero: SERD alone).
    pub correction: SerdCorrection,
}

impl Serd {
    /// SERD alone.
    pub fn nominal(inertia_kgm2: JointVector<2>) -> Serd {
        Serd { inertia_kgm2, correction: SerdCorrection::default() }
    }

    /// The inertia matrix the model stands for at `q` with Jacobian `J(q)` (kg m²): `M̂`, the
    /// coupling off the diagonal, and `m JᵀJ` of the tip mass (its velocity-product part,
    /// `m Jᵀ J̇ q̇`, is the rest of `m Jᵀ p̈`).
    pub fn mass_matrix(&self, jacobian: &JointMatrix<2>) -> JointMatrix<2> {
        self.joint_inertia() + jacobian.transpose() * jacobian * self.correction.tip_mass_kg
    }

    /// `M̂` with the coupling (kg m²).
    fn joint_inertia(&self) -> JointMatrix<2> {
        let c = self.correction.coupling_kgm2;
        JointMatrix::<2>::new(self.inertia_kgm2[0], c, c, self.inertia_kgm2[1])
    }
}

/// What SERD misses of an arm, as far as a braking plan is concerned: the inertial coupling
/// between the joints (`M₁₂`, which a per-joint DOB leaves out) and a point mass at the tip (a
/// payload). Identified online by [`CorrectionEstimator`](crate::CorrectionEstimator).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SerdCorrection {
    /// `M₁₂` (kg m²).
    pub coupling_kgm2: f64,
    /// Point mass at the tip (kg).
    pub tip_mass_kg: f64,
}

impl PathTorque for Serd {
    fn affine(&self, point: &JointPathPoint, sdot: f64) -> (JointVector<2>, JointVector<2>) {
        let inertia = self.joint_inertia();
        // The tip accelerates at p̈ = p' s̈ + p'' ṡ²; a point mass there takes Jᵀ m p̈.
        let tip = |direction: &Cartesian| point.jacobian.transpose() * (direction * self.correction.tip_mass_kg);
        (
            inertia * point.dq_ds + tip(&point.tip.tangent),
            inertia * point.acceleration(sdot, 0.0) + tip(&(point.tip.curvature * (sdot * sdot))),
        )
    }
}

/// The full rigid-body model, `τ = M(q) q̈ + C(q, q̇) q̇ + f(q̇)`.
impl PathTorque for ArmModel {
    fn affine(&self, point: &JointPathPoint, sdot: f64) -> (JointVector<2>, JointVector<2>) {
        let qd = point.velocity(sdot);
        let m = self.mass_matrix(&point.q);
        (m * point.dq_ds, m * point.acceleration(sdot, 0.0) + self.coriolis(&point.q, &qd) + self.friction(&qd))
    }
}

/// The admissible path accelerations `s̈` (m/s²) at `point` and `ṡ` within `bounds`.
pub fn accel_interval(
    torque: &impl PathTorque,
    point: &JointPathPoint,
    sdot: f64,
    bounds: &TorqueBounds<2>,
) -> Result<AlphaInterval, Inadmissible> {
    let (a, b) = torque.affine(point, sdot);
    affine_interval(&a, &b, bounds)
}

/// Why a path could not be time-scaled.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// A point of the path is out of reach or singular.
    #[error("the path is not followable at s = {s_m:.4} m (out of reach or singular on this elbow)")]
    Unreachable {
        /// Where (m).
        s_m: f64,
    },
    /// Not even standing still is within the bounds somewhere.
    #[error("the torque bounds admit no motion at s = {s_m:.4} m")]
    NoMotion {
        /// Where (m).
        s_m: f64,
    },
    /// The speed cap must be positive.
    #[error("the speed cap must be positive and finite, got {0} m/s")]
    SpeedCap(f64),
    /// The arm cannot get from the start to the end within the bounds.
    #[error("the arm cannot reach s = {s_m:.4} m within the torque bounds")]
    Stuck {
        /// Where the forward pass stalled (m).
        s_m: f64,
    },
}

/// Squared path speed limits `ṡ²` (m²/s²) on a uniform grid over the path, linear in between
/// (under constant `s̈`, `ṡ²` is linear in `s`). `Copy`, so a motion can carry it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedTable {
    step_m: f64,
    sdot_sq: [f64; GRID_INTERVALS + 1],
}

impl SpeedTable {
    /// Grid spacing (m).
    pub fn step_m(&self) -> f64 {
        self.step_m
    }

    /// The values at the grid points (m²/s²).
    pub fn values(&self) -> &[f64; GRID_INTERVALS + 1] {
        &self.sdot_sq
    }

    /// Length of the path the table covers (m).
    pub fn length_m(&self) -> f64 {
        self.step_m * GRID_INTERVALS as f64
    }

    /// `ṡ²` at `s` (m²/s²), interpolated; 0 beyond the end, the first value before the start.
    pub fn sdot_sq(&self, s: f64) -> f64 {
        let x = (s / self.step_m).max(0.0);
        let k = x.floor() as usize;
        if k >= GRID_INTERVALS {
            return if x <= GRID_INTERVALS as f64 { self.sdot_sq[GRID_INTERVALS] } else { 0.0 };
        }
        let f = x - k as f64;
        self.sdot_sq[k] * (1.0 - f) + self.sdot_sq[k + 1] * f
    }

    /// Time to traverse the whole path at these speeds (s): `Σ 2Δs / (ṡ_k + ṡ_{k+1})`.
    pub fn traversal_time_s(&self) -> f64 {
        self.sdot_sq.windows(2).map(|w| 2.0 * self.step_m / (w[0].sqrt() + w[1].sqrt())).sum()
    }
}

/// A path on a grid, with the torque model and bounds it is scaled under.
pub struct Planner<'a, T: PathTorque> {
    torque: &'a T,
    bounds: TorqueBounds<2>,
    speed_cap_m_s: f64,
    step_m: f64,
    points: Vec<JointPathPoint>,
}

impl<'a, T: PathTorque> Planner<'a, T> {
    /// The path sampled on the grid, followed on `elbow`, under `torque` within `bounds`, with
    /// the tip speed (= `ṡ`, as `|p'| = 1`) capped at `speed_cap_m_s`.
    pub fn new(
        path: &Path,
        kinematics: &TwoLink,
        elbow: Elbow,
        torque: &'a T,
        bounds: TorqueBounds<2>,
        speed_cap_m_s: f64,
    ) -> Result<Self, PlanError> {
        if !(speed_cap_m_s.is_finite() && speed_cap_m_s > 0.0) {
            return Err(PlanError::SpeedCap(speed_cap_m_s));
        }
        let step_m = path.length_m() / GRID_INTERVALS as f64;
        let points = (0..=GRID_INTERVALS)
            .map(|k| {
                let s_m = k as f64 * step_m;
                JointPathPoint::of(kinematics, elbow, &path.at(s_m)).ok_or(PlanError::Unreachable { s_m })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Planner { torque, bounds, speed_cap_m_s, step_m, points })
    }

    fn s(&self, k: usize) -> f64 {
        k as f64 * self.step_m
    }

    fn interval(&self, k: usize, sdot_sq: f64) -> Result<AlphaInterval, Inadmissible> {
        accel_interval(self.torque, &self.points[k], sdot_sq.max(0.0).sqrt(), &self.bounds)
    }

    /// The maximum-velocity curve: at each grid point the largest `ṡ² ≤ cap²` at which some
    /// `s̈` is admissible (the interval is non-empty from 0 up to it).
    pub fn max_velocity_curve(&self) -> Result<Vec<f64>, PlanError> {
        (0..=GRID_INTERVALS)
            .map(|k| {
                if self.interval(k, 0.0).is_err() {
                    return Err(PlanError::NoMotion { s_m: self.s(k) });
                }
                let sdot = largest_where(0.0, self.speed_cap_m_s, |v| self.interval(k, v * v).is_ok());
                Ok(sdot * sdot)
            })
            .collect()
    }

    /// The backward pass from rest at the end: at each grid point the largest `ṡ²` from
    /// which the arm can still stop at the end, the boundary of the controllable set (as in
    /// TOPP-RA). Going back one step, `x_k` is the largest `x ≤` the maximum-velocity curve for
    /// which some admissible `s̈ = u` at `(s_k, x)` lands within `0 ≤ x + 2Δs u ≤ x_{k+1}`,
    /// braking no harder than the far end allows at `x_{k+1}`. Braking weakens as the arm slows
    /// where the velocity terms help it, and with `u` taken at the near end alone the table
    /// let the tip pass the end by up to 0.7 of a grid step. The feasible `(u, x)` form a
    /// convex set containing rest, so the feasible `x` are an interval from 0 and bisection
    /// finds its top. Every state at or below the table can stay at or below it; riding the
    /// maximum-velocity curve itself is only kept where that holds.
    pub fn backward(&self) -> Result<SpeedTable, PlanError> {
        let mvc = self.max_velocity_curve()?;
        let mut sdot_sq = [0.0; GRID_INTERVALS + 1];
        let two_ds = 2.0 * self.step_m;
        for k in (0..GRID_INTERVALS).rev() {
            let next = sdot_sq[k + 1];
            let far_end_brake = self.interval(k + 1, next).map_or(0.0, |iv| iv.lower.min(0.0));
            let feasible = |x: f64| {
                self.interval(k, x)
                    .is_ok_and(|iv| iv.lower.max(far_end_brake).max(-x / two_ds) <= iv.upper.min((next - x) / two_ds))
            };
            sdot_sq[k] = largest_where(0.0, mvc[k], feasible);
        }
        Ok(SpeedTable { step_m: self.step_m, sdot_sq })
    }

    /// The forward pass from rest at the start under `limit` (usually the backward pass):
    /// accelerate as hard as allowed, never above the limit. The result is the time-optimal
    /// speed profile when `limit` is this planner's backward pass.
    pub fn forward(&self, limit: &SpeedTable) -> Result<SpeedTable, PlanError> {
        let mut sdot_sq = [0.0; GRID_INTERVALS + 1];
        for k in 0..GRID_INTERVALS {
            let v_sq = sdot_sq[k];
            let push = self.interval(k, v_sq).map_or(0.0, |iv| iv.upper);
            let next = (v_sq + 2.0 * self.step_m * push).min(limit.sdot_sq[k + 1]);
            if next <= 0.0 && k + 1 < GRID_INTERVALS {
                return Err(PlanError::Stuck { s_m: self.s(k + 1) });
            }
            sdot_sq[k + 1] = next;
        }
        Ok(SpeedTable { step_m: self.step_m, sdot_sq })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Cartesian;
    use proptest::prelude::*;

    const ARM: TwoLink = TwoLink { l1: 0.45, l2: 0.45 };
    const LIMIT: [f64; 2] = [115.0, 15.0];

    fn bounds() -> TorqueBounds<2> {
        TorqueBounds::symmetric(&JointVector::<2>::from(LIMIT))
    }

    fn paper_line() -> Path {
        Path::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8).unwrap()
    }

    #[test]
    fn joint_path_derivatives_match_finite_differences() {
        let path = Path::arc(Cartesian::new(0.5, 0.1), Cartesian::new(0.3, 0.1), 1.5).unwrap();
        let h = 1e-5;
        for k in 1..20 {
            let s = path.length_m() * k as f64 / 20.0;
            let at = |s| JointPathPoint::of(&ARM, Elbow::Up, &path.at(s)).unwrap();
            let (a, b, c) = (at(s - h), at(s), at(s + h));
            assert!(((c.q - a.q) / (2.0 * h) - b.dq_ds).norm() < 1e-6);
            assert!(((c.dq_ds - a.dq_ds) / (2.0 * h) - b.d2q_ds2).norm() < 1e-4 * (1.0 + b.d2q_ds2.norm()));
        }
    }

    proptest! {
        /// The s̈ interval is exactly the set of s̈ whose torque, computed independently by
        /// inverse dynamics from q̈ = q' s̈ + q'' ṡ², stays within the bounds: on the full model,
        /// and on SERD with a coupling and a tip mass (`m Jᵀ p̈` with `p̈ = J q̈ + J̇ q̇`).
        #[test]
        fn accel_interval_matches_brute_force_over_torque_space(
            frac in 0.0f64..1.0, sdot in 0.0f64..3.0, d1 in -40.0f64..40.0, d2 in -6.0f64..6.0, serd in any::<bool>(),
            coupling in -0.1f64..0.2, tip_mass in 0.0f64..3.0,
        ) {
            let path = paper_line();
            let point = JointPathPoint::of(&ARM, Elbow::Up, &path.at(frac * path.length_m())).unwrap();
            let b = TorqueBounds::after_disturbance(&JointVector::<2>::from(LIMIT), &JointVector::<2>::new(d1, d2));
            let model = ArmModel::cicese();
            let m_hat = JointVector::<2>::new(2.28, 0.1);
            let corrected = Serd { inertia_kgm2: m_hat, correction: SerdCorrection { coupling_kgm2: coupling, tip_mass_kg: tip_mass } };
            let torque_of = |sddot: f64| -> JointVector<2> {
                let qd = point.velocity(sdot);
                let qdd = point.acceleration(sdot, sddot);
                if serd {
                    let tip_accel = ARM.jacobian(&point.q) * qdd + ARM.jdot_qdot(&point.q, &qd);
                    m_hat.component_mul(&qdd)
                        + JointVector::<2>::new(coupling * qdd[1], coupling * qdd[0])
                        + ARM.jacobian(&point.q).transpose() * tip_accel * tip_mass
                } else {
                    model.inverse_dynamics(&point.q, &qd, &qdd)
                }
            };
            let inside = |sddot: f64| {
                let t = torque_of(sddot);
                (0..2).all(|i| t[i] >= b.lower[i] - 1e-9 && t[i] <= b.upper[i] + 1e-9)
            };
            let iv = if serd {
                accel_interval(&corrected, &point, sdot, &b)
            } else {
                accel_interval(&model, &point, sdot, &b)
            };
            let grid = (-4000..=4000).map(|k| k as f64 * 0.05);
            match iv {
                Ok(iv) => {
                    prop_assert!(inside(iv.lower) && inside(iv.upper));
                    for x in grid {
                        prop_assert_eq!(inside(x), x >= iv.lower - 1e-9 && x <= iv.upper + 1e-9, "s̈ = {}", x);
                    }
                }
                Err(_) => {
                    for x in grid {
                        prop_assert!(!inside(x), "s̈ = {} is admissible", x);
                    }
                }
            }
        }
    }

    #[test]
    fn straight_line_has_a_finite_max_velocity_curve_from_the_joint_space_curvature() {
        // A Cartesian line is curved in joint space: q'' ṡ² alone saturates joint 2 at speed.
        let path = paper_line();
        let serd = Serd::nominal(JointVector::<2>::new(2.28, 0.1));
        let planner = Planner::new(&path, &ARM, Elbow::Up, &serd, bounds(), 50.0).unwrap();
        let mvc = planner.max_velocity_curve().unwrap();
        assert!(mvc.iter().all(|v| v.is_finite() && *v > 4.0 && *v < 2500.0), "{:?}", &mvc[..4]);
    }

    #[test]
    fn time_optimal_forward_pass_reaches_the_end_at_rest() {
        let path = paper_line();
        let model = ArmModel::cicese().without_friction();
        let planner = Planner::new(&path, &ARM, Elbow::Up, &model, bounds(), 2.0).unwrap();
        let backward = planner.backward().unwrap();
        let profile = planner.forward(&backward).unwrap();
        assert_eq!(profile.values()[GRID_INTERVALS], 0.0);
        assert!(profile.values().iter().zip(backward.values()).all(|(f, b)| f <= b));
        assert!(profile.values().iter().all(|v| *v <= 4.0 + 1e-12));
    }

    fn random_path(kind: u8, a: f64, b: f64, c: f64) -> Option<Path> {
        let start = Cartesian::new(0.25 + 0.3 * a, -0.3 + 0.6 * b);
        match kind {
            0 => Path::line(start, Cartesian::new((c * 6.0).cos(), (c * 6.0).sin()), 0.1 + 0.4 * a).ok(),
            _ => Path::arc(start, start + Cartesian::new(0.05 + 0.15 * b, 0.1 * c), (c - 0.5) * 5.0).ok(),
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// From any state at or below the backward pass, braking at the hardest admissible
        /// deceleration (finely integrated, with the bounds evaluated where the arm is) stops the
        /// tip at or before the end; riding the table itself never needs more than that.
        #[test]
        fn backward_pass_never_leaves_the_tip_unable_to_stop(
            kind in 0u8..2, a in 0.0f64..1.0, b in 0.0f64..1.0, c in 0.0f64..1.0,
            start_frac in 0.0f64..1.0, below in 0.0f64..1.0,
        ) {
            let Some(path) = random_path(kind, a, b, c) else { return Ok(()) };
            let m_hat = JointVector::<2>::new(2.28, 0.1);
            let serd = Serd::nominal(m_hat);
            let Ok(planner) = Planner::new(&path, &ARM, Elbow::Up, &serd, bounds(), 3.0) else { return Ok(()) };
            let table = planner.backward().unwrap();
            // From the table at each grid point, some admissible s̈ stays at or below it.
            let v = table.values();
            for k in 0..GRID_INTERVALS {
                let needed = (v[k + 1] - v[k]) / (2.0 * table.step_m());
                let iv = planner.interval(k, v[k]).unwrap();
                prop_assert!(needed >= iv.lower - 1e-6 * (1.0 + iv.lower.abs()), "step {k}: {needed} < {}", iv.lower);
            }
            // Braking hard from below the table stops by the end.
            let mut s = start_frac * path.length_m();
            let mut sdot = (below * table.sdot_sq(s)).sqrt();
            let dt = 1e-5;
            while sdot > 0.0 {
                let point = JointPathPoint::of(&ARM, Elbow::Up, &path.at(s)).unwrap();
                let iv = accel_interval(&serd, &point, sdot, &bounds());
                prop_assert!(iv.is_ok(), "no admissible s̈ at s = {s}, ṡ = {sdot}");
                let sddot = iv.unwrap().lower.min(0.0);
                s += sdot * dt + 0.5 * sddot * dt * dt;
                sdot = (sdot + sddot * dt).max(0.0);
                prop_assert!(s <= path.length_m() + 1e-6, "passed the end by {} m", s - path.length_m());
            }
        }
    }
}
