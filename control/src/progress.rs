//! Progress along a path, `(s, ṡ, s̈)`, and the rule that advances it: the online time scaling
//! of the `lookahead` mode, riding a planned speed profile (`topp`), and stopping on the path.
//!
//! Each modifier period chooses one `s̈`, held until the next. The choice is the first that
//! applies of: stay inside the admissible interval of `s̈` (from `τ_max = τ_lim − δ̂` and the
//! velocity-product terms), stay under the speed limit at the *next* period (the backward pass,
//! so the tip can always still stop at the end), and follow the nominal profile with recovery
//! of lost progress.

use crate::modifier::AlphaInterval;
use crate::task::{Inadmissible, Modification};
use crate::time_scaling::{largest_where, SpeedTable};

/// A path acceleration beyond anything an arm does (m/s²): the bracket of the searches.
const HARDEST_STOP_M_S2: f64 = 1e6;

/// `(s, ṡ, s̈)`: distance along the path (m), speed (m/s), acceleration (m/s²).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Progress {
    /// Distance from the start (m).
    pub s: f64,
    /// Speed along the path (m/s).
    pub sdot: f64,
    /// Acceleration along the path (m/s²), held over the modifier period.
    pub sddot: f64,
}

impl Progress {
    /// Integrates over `dt_s` at the held acceleration; a deceleration that brings the speed
    /// to zero within `dt_s` stops there (progress never runs backwards).
    pub fn advance(&mut self, dt_s: f64) {
        *self = self.after(self.sddot, dt_s);
    }

    fn after(&self, sddot: f64, dt_s: f64) -> Progress {
        if sddot < 0.0 && self.sdot + sddot * dt_s <= 0.0 {
            let t_stop = -self.sdot / sddot;
            Progress { s: self.s + 0.5 * self.sdot * t_stop, sdot: 0.0, sddot: 0.0 }
        } else {
            Progress { s: self.s + self.sdot * dt_s + 0.5 * sddot * dt_s * dt_s, sdot: self.sdot + sddot * dt_s, sddot }
        }
    }

    /// The largest `s̈ ≤ wanted` after which, one period ahead, the state is still within
    /// `limit` (`ṡ² ≤ limit(s)`, and not past the end). Stopping at once always is, so the
    /// largest is found between that and `wanted`.
    pub fn limited_accel(&self, wanted: f64, limit: &SpeedTable, period_s: f64) -> f64 {
        let wanted = wanted.min(HARDEST_STOP_M_S2);
        let within = |sddot: f64| {
            let next = self.after(sddot, period_s);
            next.s <= limit.length_m() && next.sdot * next.sdot <= limit.sdot_sq(next.s)
        };
        largest_where(-HARDEST_STOP_M_S2, wanted, within)
    }

    /// One `lookahead` period: `wanted` is the nominal profile's acceleration with the progress
    /// recovery; `interval` is the admissible `s̈` at the current state; `limit` the backward
    /// pass; `fallback_decel` (> 0) what to brake at when no `s̈` is admissible. Returns what
    /// limited the choice.
    pub fn scale(
        &mut self,
        wanted: f64,
        interval: Result<AlphaInterval, Inadmissible>,
        limit: &SpeedTable,
        fallback_decel: f64,
        period_s: f64,
    ) -> Modification {
        let capped = self.limited_accel(wanted, limit, period_s);
        let (sddot, modification) = match interval {
            Err(why) => (-fallback_decel, Modification::Inadmissible(why)),
            Ok(iv) if capped < iv.lower => (iv.lower, Modification::BrakeShort),
            Ok(iv) if capped > iv.upper => {
                let alpha = if wanted > 0.0 { (iv.upper / wanted.min(HARDEST_STOP_M_S2)).clamp(0.0, 1.0) } else { 0.0 };
                (iv.upper, Modification::Scaled { alpha, binding_joint: iv.upper_binding_joint })
            }
            Ok(_) if capped < wanted => (capped, Modification::Braking),
            Ok(_) => (capped, Modification::Nominal),
        };
        self.sddot = sddot;
        modification
    }

    /// One period riding a planned profile as fast as it allows (`topp`).
    pub fn ride(&mut self, profile: &SpeedTable, period_s: f64) {
        // Ask for far more than any arm can do; the profile caps it.
        self.sddot = self.limited_accel(HARDEST_STOP_M_S2, profile, period_s);
    }

    /// One period of a controlled stop on the path at `decel` (> 0), inside `interval` when
    /// there is one.
    pub fn brake(&mut self, decel: f64, interval: Result<AlphaInterval, Inadmissible>) {
        let sddot = match interval {
            Ok(iv) => (-decel).clamp(iv.lower, iv.upper.max(iv.lower)),
            Err(_) => -decel,
        };
        self.sddot = sddot.min(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bounds::TorqueBounds;
    use crate::kinematics::{Elbow, TwoLink};
    use crate::path::Path;
    use crate::time_scaling::{accel_interval, JointPathPoint, Planner, Serd};
    use crate::{Cartesian, JointVector};

    const ARM: TwoLink = TwoLink { l1: 0.45, l2: 0.45 };

    /// On SERD itself (no disturbance), lookahead with an unreachable nominal demand accelerates
    /// at the bound, rides the backward pass and stops exactly at the end, never beyond it.
    #[test]
    fn lookahead_on_serd_stops_at_the_end_without_overshoot() {
        let path = Path::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8).unwrap();
        let serd = Serd::nominal(JointVector::<2>::new(2.28, 0.1));
        let bounds = TorqueBounds::symmetric(&JointVector::<2>::new(115.0, 15.0));
        // Planned with 2 % of the torque in reserve: the grid's discretisation needs less.
        let planning = TorqueBounds::symmetric(&JointVector::<2>::new(115.0, 15.0).scale(0.98));
        let planner = Planner::new(&path, &ARM, Elbow::Up, &serd, planning, 2.0).unwrap();
        let limit = planner.backward().unwrap();
        let mut p = Progress::default();
        let period = 1e-3;
        let mut t = 0.0;
        let mut saw = [false; 3];
        while t < 2.0 {
            let point = JointPathPoint::of(&ARM, Elbow::Up, &path.at(p.s)).unwrap();
            let iv = accel_interval(&serd, &point, p.sdot, &bounds);
            let m = p.scale(1e3, iv, &limit, 10.0, period);
            saw[0] |= matches!(m, Modification::Scaled { .. });
            saw[1] |= m == Modification::Braking;
            saw[2] |= m == Modification::BrakeShort;
            p.advance(period);
            assert!(p.s <= path.length_m() + 1e-9 && p.sdot >= -1e-12 && p.sdot <= 2.0 + 1e-9, "{p:?}");
            t += period;
            if p.sdot == 0.0 && t > 0.1 {
                break;
            }
        }
        assert!(saw[0] && saw[1] && !saw[2], "{saw:?}");
        assert!(path.length_m() - p.s < 1e-6, "stopped {} m short", path.length_m() - p.s);
        // Within a few periods of the planner's own traversal time.
        let planned = limit_time(&planner);
        assert!((t - planned).abs() < 0.01, "{t} s vs planned {planned} s");
    }

    fn limit_time(planner: &Planner<'_, Serd>) -> f64 {
        planner.forward(&planner.backward().unwrap()).unwrap().traversal_time_s()
    }
}
