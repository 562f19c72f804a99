//! A run as the daemon and the offline runner leave it: the record of every PD period, and the
//! metrics measured on it.

use scarad_control::{evaluate, Cartesian, MetricSample, Mode, Path, PathMetrics, SerdCorrection};

/// One PD period of a run: the arm's state at the sample instant (the plant's true state
/// offline, the encoders' reading through scarad) and what the controller did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record {
    /// Time since motion start (s).
    pub t_s: f64,
    /// Joint positions (rad).
    pub q_rad: [f64; 2],
    /// Joint velocities (rad/s).
    pub qd_rad_s: [f64; 2],
    /// Joint positions as the encoders read them (rad).
    pub q_encoder_rad: [f64; 2],
    /// The controller's estimate of the joint positions (rad).
    pub q_estimated_rad: [f64; 2],
    /// The controller's estimate of the joint velocities (rad/s).
    pub qd_estimated_rad_s: [f64; 2],
    /// Joints holding still inside their window.
    pub holding: [bool; 2],
    /// Torque commanded by the controller (N m).
    pub tau_cmd_nm: [f64; 2],
    /// Torque the amplifiers applied (N m).
    pub tau_applied_nm: [f64; 2],
    /// DOB estimate δ̂ (N m).
    pub disturbance_nm: [f64; 2],
    /// Tip position (m).
    pub tip_m: [f64; 2],
    /// Tip velocity (m/s).
    pub tip_velocity_m_s: [f64; 2],
    /// Nominal reference p_r (m).
    pub reference_m: [f64; 2],
    /// Nominal reference speed |ṗ_r| (m/s).
    pub reference_speed_m_s: f64,
    /// Modified reference p_m (m).
    pub modified_m: [f64; 2],
    /// Modified reference speed |ṗ_m| (m/s).
    pub modified_speed_m_s: f64,
    /// Distance of the tip from the path (mm).
    pub deviation_mm: f64,
    /// Arc length of the path point nearest the tip (m).
    pub along_m: f64,
    /// The modifier's α.
    pub alpha: f64,
    /// Whether the modifier was limiting.
    pub saturated: bool,
    /// Joints whose command sat at the torque limit.
    pub at_limit: [bool; 2],
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct Run {
    /// The controller mode.
    pub mode: Mode,
    /// Every PD period.
    pub records: Vec<Record>,
    /// DESIGN.md §3's metrics.
    pub metrics: PathMetrics,
    /// The first admissible acceleration the modifier computed (`proposed` only; m/s²).
    pub start_accel_max: Option<Cartesian>,
    /// The physical limit: the time-optimal traversal of the path by the true arm (s), where
    /// the arm is known.
    pub t_opt_s: Option<f64>,
    /// What `lookahead` identified of the arm beyond SERD by the end of the path.
    pub identified: Option<SerdCorrection>,
}

impl Run {
    /// The run of `mode` that left `records`, measured against `path` with saturation times
    /// counted in periods of `period_s`; what only an offline run knows is left unset.
    pub fn measured(mode: Mode, records: Vec<Record>, path: &Path, period_s: f64) -> Run {
        let samples: Vec<MetricSample> = records
            .iter()
            .map(|r| MetricSample { t_s: r.t_s, tip: Cartesian::from(r.tip_m), at_limit: r.at_limit })
            .collect();
        let metrics = evaluate(path, &samples, period_s);
        Run { mode, records, metrics, start_accel_max: None, t_opt_s: None, identified: None }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A run of three records along a 1 m line, for the report and plot tests.
    pub(crate) fn run_along() -> (Run, Path) {
        let line = Path::line(Cartesian::new(0.0, 0.0), Cartesian::new(1.0, 0.0), 1.0).unwrap();
        let records = vec![
            record(0.0, [0.0, 0.0], [false; 2]),
            record(0.5, [0.5, 0.001], [true, false]),
            record(1.0, [1.0, 0.0], [false; 2]),
        ];
        (Run::measured(Mode::Lookahead, records, &line, 0.5), line)
    }

    fn record(t_s: f64, tip: [f64; 2], at_limit: [bool; 2]) -> Record {
        Record {
            t_s,
            q_rad: [0.0; 2],
            qd_rad_s: [0.0; 2],
            q_encoder_rad: [0.0; 2],
            q_estimated_rad: [0.0; 2],
            qd_estimated_rad_s: [0.0; 2],
            holding: [false; 2],
            tau_cmd_nm: [0.0; 2],
            tau_applied_nm: [0.0; 2],
            disturbance_nm: [0.0; 2],
            tip_m: tip,
            tip_velocity_m_s: [0.0; 2],
            reference_m: tip,
            reference_speed_m_s: 0.0,
            modified_m: tip,
            modified_speed_m_s: 0.0,
            deviation_mm: 0.0,
            along_m: 0.0,
            alpha: 1.0,
            saturated: false,
            at_limit,
        }
    }

    #[test]
    fn a_run_is_measured_on_its_records_tips_and_limit_flags() {
        let line = Path::line(Cartesian::new(0.0, 0.0), Cartesian::new(1.0, 0.0), 1.0).unwrap();
        // 2 mm to the side half way, at the end point after; joint 1 at its limit for 3 periods.
        let records = vec![
            record(0.0, [0.0, 0.0], [true, false]),
            record(0.1, [0.5, 0.002], [true, false]),
            record(0.2, [1.0, 0.0], [true, false]),
            record(0.3, [1.0, 0.0], [false, false]),
        ];
        let run = Run::measured(Mode::Lookahead, records, &line, 0.1);
        assert!((run.metrics.max_dev_mm - 2.0).abs() < 1e-9, "{:?}", run.metrics);
        assert!((run.metrics.sat_s[0] - 0.3).abs() < 1e-12 && run.metrics.sat_s[1] == 0.0, "{:?}", run.metrics);
        assert!(run.metrics.end_err_mm < 1e-9);
        assert_eq!((run.records.len(), run.t_opt_s, run.identified), (4, None, None));
    }
}
