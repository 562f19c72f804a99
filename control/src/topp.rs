//! Time-optimal path parameterisation (TOPP, the paper's ref. [2]) by numerical integration:
//! the fastest traversal of a path from rest to rest with every joint torque of the full model
//! within its limit and the tip speed capped. It is the physical limit the controllers are
//! measured against (`t_opt_s`), and the trajectory of the `topp` mode, the time-optimal
//! feed-forward the paper argues against (its Fig. 11).

use crate::bounds::TorqueBounds;
use crate::dynamics::ArmModel;
use crate::kinematics::Elbow;
use crate::path::Path;
use crate::time_scaling::{PlanError, Planner, SpeedTable};
use crate::JointVector;

/// A time-optimal speed profile along a path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeOptimal {
    /// `ṡ²(s)` of the optimal traversal.
    pub profile: SpeedTable,
    /// Its duration (s).
    pub duration_s: f64,
}

/// The time-optimal traversal of `path` on `elbow` for the arm `model` with torque limits
/// `limit_nm` and tip speed at most `speed_cap_m_s`. Friction is in the bounds exactly as
/// `model` has it: pass `model.without_friction()` for DESIGN.md §2's figure.
pub fn time_optimal(
    path: &Path,
    model: &ArmModel,
    elbow: Elbow,
    limit_nm: &JointVector<2>,
    speed_cap_m_s: f64,
) -> Result<TimeOptimal, PlanError> {
    let planner =
        Planner::new(path, &model.kinematics(), elbow, model, TorqueBounds::symmetric(limit_nm), speed_cap_m_s)?;
    let profile = planner.forward(&planner.backward()?)?;
    Ok(TimeOptimal { duration_s: profile.traversal_time_s(), profile })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bounds::TorqueBounds;
    use crate::time_scaling::{accel_interval, JointPathPoint};
    use crate::Cartesian;

    fn paper_line(length_m: f64) -> Path {
        Path::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), length_m).unwrap()
    }

    const LIMIT: [f64; 2] = [115.0, 15.0];

    #[test]
    fn paper_line_takes_the_independently_computed_times() {
        // DESIGN.md §2: 0.460 s for the 0.8 m line, 0.283 s for 0.4 m (true model, no
        // friction in the bound, 2 m/s cap).
        let model = ArmModel::cicese().without_friction();
        for (length, expected) in [(0.8, 0.460), (0.4, 0.283)] {
            let t = time_optimal(&paper_line(length), &model, Elbow::Up, &JointVector::from(LIMIT), 2.0).unwrap();
            assert!((t.duration_s - expected).abs() < 0.01 * expected, "{length} m: {} s", t.duration_s);
        }
    }

    /// An independent check: a fine time-domain simulation of the bang-bang traversal.
    /// Integrated backwards in time from rest at the end at the hardest deceleration, it gives
    /// the braking curve; forwards from rest at the start at the hardest acceleration (or the
    /// cap), it meets that curve; the time is the sum of both parts.
    #[test]
    fn planner_agrees_with_a_time_domain_bang_bang_simulation() {
        let model = ArmModel::cicese().without_friction();
        let path = paper_line(0.4);
        let kin = model.kinematics();
        let bounds = TorqueBounds::symmetric(&JointVector::from(LIMIT));
        let cap = 2.0;
        let iv = |s: f64, sdot: f64| {
            let point = JointPathPoint::of(&kin, Elbow::Up, &path.at(s)).unwrap();
            accel_interval(&model, &point, sdot, &bounds).unwrap()
        };
        let dt = 1e-6;
        // (s, ṡ) of the braking curve, s decreasing; its k-th point is k·dt before the end.
        let (mut s, mut sdot) = (path.length_m(), 0.0);
        let mut brake = vec![(s, sdot)];
        while sdot < cap && s > 0.0 {
            let a = iv(s, sdot).lower;
            s -= sdot * dt;
            sdot -= a * dt;
            brake.push((s, sdot));
        }
        let brake_speed = |s: f64| brake.iter().position(|p| p.0 <= s).map(|k| (k, brake[k].1));
        let (mut s, mut sdot, mut t) = (0.0, 0.0, 0.0);
        let remaining = loop {
            if let Some((k, v)) = brake_speed(s) {
                if sdot >= v {
                    break k as f64 * dt;
                }
            }
            let a = if sdot >= cap { 0.0 } else { iv(s, sdot).upper };
            s += sdot * dt;
            sdot = (sdot + a * dt).min(cap);
            t += dt;
        };
        let simulated = t + remaining;
        let planned = time_optimal(&path, &model, Elbow::Up, &JointVector::from(LIMIT), cap).unwrap();
        assert!(
            (planned.duration_s - simulated).abs() < 0.003 * simulated,
            "planner {} s, simulation {simulated} s",
            planned.duration_s
        );
    }
}
