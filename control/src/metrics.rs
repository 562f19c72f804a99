//! The path metrics of DESIGN.md §3, computed the same way everywhere.

use crate::path::Path;
use crate::Cartesian;
use serde::Serialize;

/// The tip counts as arrived while within this distance of the end point (m).
pub const ARRIVAL_TOLERANCE_M: f64 = 0.5e-3;
/// The end error is taken this long after arrival (s).
pub const END_ERROR_DELAY_S: f64 = 0.2;

/// One sample of a run, from the start of the motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricSample {
    /// Time since motion start (s).
    pub t_s: f64,
    /// End-effector position (m).
    pub tip: Cartesian,
    /// Joints whose commanded torque is at the amplifier limit.
    pub at_limit: [bool; 2],
}

/// DESIGN.md §3's metrics, plus how far past the end the tip went.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PathMetrics {
    /// Largest distance from the path, motion start to arrival (mm).
    pub max_dev_mm: f64,
    /// RMS distance from the path, motion start to arrival (mm).
    pub rms_dev_mm: f64,
    /// Distance to the end point 0.2 s after arrival, or at the end of the run (mm).
    pub end_err_mm: f64,
    /// Farthest the tip went beyond the end point along the end tangent, where the end was
    /// the path's nearest point (mm).
    pub overshoot_mm: f64,
    /// From motion start until the tip is, and stays, within 0.5 mm of the end (s); `None`
    /// if it never does within the run.
    pub arrival_s: Option<f64>,
    /// Per joint, total time the commanded torque was at the amplifier limit (s).
    pub sat_s: [f64; 2],
}

/// Evaluates a run against the path it should have followed. `samples` are evenly spaced by
/// `sample_period_s` and start at motion start.
pub fn evaluate(path: &Path, samples: &[MetricSample], sample_period_s: f64) -> PathMetrics {
    let end = path.end();
    // The first sample after which the tip never again leaves the arrival ball.
    let arrived_from = samples
        .iter()
        .rposition(|s| (s.tip - end).norm() > ARRIVAL_TOLERANCE_M)
        .map_or(0, |last_outside| last_outside + 1);
    let arrival = samples.get(arrived_from).map(|s| s.t_s);
    let until = if arrival.is_some() { arrived_from + 1 } else { samples.len() };
    let tracked = &samples[..until];

    let deviations = tracked.iter().map(|s| path.distance(&s.tip));
    let max_dev = deviations.clone().fold(0.0, f64::max);
    let rms_dev = (deviations.map(|d| d * d).sum::<f64>() / tracked.len().max(1) as f64).sqrt();

    let end_sample = arrival.and_then(|t| samples.iter().find(|s| s.t_s >= t + END_ERROR_DELAY_S)).or(samples.last());
    let end_err = end_sample.map_or(f64::NAN, |s| (s.tip - end).norm());
    let overshoot = samples.iter().map(|s| path.past_end(&s.tip)).fold(0.0, f64::max);
    let sat_s = std::array::from_fn(|j| samples.iter().filter(|s| s.at_limit[j]).count() as f64 * sample_period_s);

    PathMetrics {
        max_dev_mm: max_dev * 1e3,
        rms_dev_mm: rms_dev * 1e3,
        end_err_mm: end_err * 1e3,
        overshoot_mm: overshoot * 1e3,
        arrival_s: arrival,
        sat_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line() -> Path {
        Path::line(Cartesian::new(0.0, 0.0), Cartesian::new(1.0, 0.0), 1.0).unwrap()
    }

    #[test]
    fn metrics_of_a_hand_made_run() {
        // 0..1 s along the line with a 2 mm bump at x = 0.5, 3 mm past the end at 1.0 s,
        // back within tolerance from 1.2 s on.
        let dt = 0.01;
        let samples: Vec<_> = (0..=200)
            .map(|k| {
                let t = k as f64 * dt;
                let tip = if t < 1.0 {
                    Cartesian::new(t, if (t - 0.5).abs() < 1e-9 { 0.002 } else { 0.0 })
                } else if t < 1.2 {
                    Cartesian::new(1.003, 0.0)
                } else {
                    Cartesian::new(1.0001, 0.0)
                };
                MetricSample { t_s: t, tip, at_limit: [k < 10, false] }
            })
            .collect();
        let m = evaluate(&line(), &samples, dt);
        assert!((m.max_dev_mm - 3.0).abs() < 1e-9, "{m:?}"); // the overshoot is off the segment
        assert!((m.overshoot_mm - 3.0).abs() < 1e-9);
        assert!((m.arrival_s.unwrap() - 1.2).abs() < 1e-9);
        assert!((m.end_err_mm - 0.1).abs() < 1e-9);
        assert!((m.sat_s[0] - 0.1).abs() < 1e-12 && m.sat_s[1] == 0.0);
    }

    #[test]
    fn a_run_that_never_arrives_has_no_arrival_and_reports_the_last_error() {
        let samples: Vec<_> = (0..10)
            .map(|k| MetricSample {
                t_s: k as f64 * 0.1,
                tip: Cartesian::new(0.09 * k as f64, 0.0),
                at_limit: [false; 2],
            })
            .collect();
        let m = evaluate(&line(), &samples, 0.1);
        assert_eq!(m.arrival_s, None);
        assert!((m.end_err_mm - 190.0).abs() < 1e-9);
        assert_eq!(m.overshoot_mm, 0.0);
    }

    #[test]
    fn on_an_arc_the_deviation_is_radial_and_overshoot_follows_the_end_tangent() {
        // Quarter circle of radius 0.2 about the origin from (0.2, 0) to (0, 0.2).
        let arc = Path::arc(Cartesian::new(0.2, 0.0), Cartesian::zeros(), std::f64::consts::FRAC_PI_2).unwrap();
        let samples: Vec<_> = (0..=100)
            .map(|k| {
                let a = std::f64::consts::FRAC_PI_2 * (k.min(90) as f64 / 90.0);
                let r = if k == 45 { 0.201 } else { 0.2 };
                let tip =
                    if k > 90 && k < 95 { Cartesian::new(-0.002, 0.2) } else { Cartesian::new(a.cos(), a.sin()) * r };
                MetricSample { t_s: k as f64 * 0.01, tip, at_limit: [false; 2] }
            })
            .collect();
        let m = evaluate(&arc, &samples, 0.01);
        assert!((m.overshoot_mm - 2.0).abs() < 1e-6, "{m:?}");
        assert!((m.max_dev_mm - 2.0).abs() < 1e-6, "{m:?}");
        assert!((m.arrival_s.unwrap() - 0.95).abs() < 1e-9);
    }
}
