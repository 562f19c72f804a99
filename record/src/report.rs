//! What a set of runs prints and writes: the metrics table, the JSON report, and the
//! per-controller CSV time series.

use crate::{Record, Run};
use scarad_control::PathMetrics;
use serde::Serialize;
use std::io::Write;
use std::path::Path;

/// One controller's line of the JSON report.
#[derive(Debug, Serialize)]
pub struct ReportRow {
    /// Controller mode name.
    pub controller: &'static str,
    /// The metrics, flattened into the row.
    #[serde(flatten)]
    pub metrics: PathMetrics,
    /// The first admissible acceleration the modifier computed ([x, y] m/s²; `proposed`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_accel_max: Option<[f64; 2]>,
    /// The time-optimal traversal of the path by the true arm (s), where the arm is known.
    pub t_opt_s: Option<f64>,
    /// `arrival_s / t_opt_s`: how close to the physical limit the controller arrived.
    pub arrival_over_t_opt: Option<f64>,
    /// `lookahead`: the tip mass it identified by the end of the path (kg).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub identified_tip_mass_kg: Option<f64>,
    /// `lookahead`: the joints' inertial coupling it identified (kg m²).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub identified_coupling_kgm2: Option<f64>,
}

impl From<&Run> for ReportRow {
    fn from(run: &Run) -> Self {
        ReportRow {
            controller: run.mode.name(),
            metrics: run.metrics,
            start_accel_max: run.start_accel_max.map(|a| [a.x, a.y]),
            t_opt_s: run.t_opt_s,
            arrival_over_t_opt: arrival_over_t_opt(run),
            identified_tip_mass_kg: run.identified.map(|c| c.tip_mass_kg),
            identified_coupling_kgm2: run.identified.map(|c| c.coupling_kgm2),
        }
    }
}

fn arrival_over_t_opt(run: &Run) -> Option<f64> {
    Some(run.metrics.arrival_s? / run.t_opt_s?)
}

/// An arrival time for a table: `never` when the tip did not arrive (s).
pub fn arrival_cell(arrival_s: Option<f64>) -> String {
    arrival_s.map_or("never".to_string(), |t| format!("{t:.4}"))
}

/// `arrival_s / t_opt_s` for a table: `-` when either is unknown.
pub fn ratio_cell(ratio: Option<f64>) -> String {
    ratio.map_or("-".to_string(), |r| format!("{r:.3}"))
}

/// The metrics of every run as a text table.
pub fn metrics_table(runs: &[Run]) -> String {
    let mut out = format!(
        "{:<10} {:>10} {:>10} {:>10} {:>12} {:>10} {:>9} {:>9} {:>9}  {}\n",
        "controller",
        "max_dev_mm",
        "rms_dev_mm",
        "end_err_mm",
        "overshoot_mm",
        "arrival_s",
        "/t_opt",
        "sat1_s",
        "sat2_s",
        "start_accel_max"
    );
    for run in runs {
        let m = &run.metrics;
        let arrival = arrival_cell(m.arrival_s);
        let accel = run.start_accel_max.map_or(String::new(), |a| format!("({:.3}, {:.3}) m/s²", a.x, a.y));
        let ratio = ratio_cell(arrival_over_t_opt(run));
        out.push_str(&format!(
            "{:<10} {:>10.3} {:>10.3} {:>10.3} {:>12.3} {:>10} {:>9} {:>9.4} {:>9.4}  {}\n",
            run.mode.name(),
            m.max_dev_mm,
            m.rms_dev_mm,
            m.end_err_mm,
            m.overshoot_mm,
            arrival,
            ratio,
            m.sat_s[0],
            m.sat_s[1],
            accel
        ));
    }
    out
}

/// The JSON array of DESIGN.md §3's metrics, one object per controller.
pub fn metrics_json(runs: &[Run]) -> serde_json::Result<String> {
    let rows: Vec<ReportRow> = runs.iter().map(ReportRow::from).collect();
    serde_json::to_string_pretty(&rows)
}

const CSV_HEADER: [&str; 36] = [
    "t_s",
    "q1_rad",
    "q2_rad",
    "qd1_rad_s",
    "qd2_rad_s",
    "tau_cmd1_nm",
    "tau_cmd2_nm",
    "tau_applied1_nm",
    "tau_applied2_nm",
    "dhat1_nm",
    "dhat2_nm",
    "tip_x_m",
    "tip_y_m",
    "tip_vx_m_s",
    "tip_vy_m_s",
    "ref_x_m",
    "ref_y_m",
    "ref_speed_m_s",
    "mod_x_m",
    "mod_y_m",
    "mod_speed_m_s",
    "deviation_mm",
    "along_m",
    "alpha",
    "saturated",
    "at_limit1",
    "at_limit2",
    "tip_speed_m_s",
    "q_enc1_rad",
    "q_enc2_rad",
    "q_est1_rad",
    "q_est2_rad",
    "qd_est1_rad_s",
    "qd_est2_rad_s",
    "holding1",
    "holding2",
];

fn csv_row(r: &Record) -> [String; 36] {
    let speed = r.tip_velocity_m_s[0].hypot(r.tip_velocity_m_s[1]);
    let values = [
        r.t_s,
        r.q_rad[0],
        r.q_rad[1],
        r.qd_rad_s[0],
        r.qd_rad_s[1],
        r.tau_cmd_nm[0],
        r.tau_cmd_nm[1],
        r.tau_applied_nm[0],
        r.tau_applied_nm[1],
        r.disturbance_nm[0],
        r.disturbance_nm[1],
        r.tip_m[0],
        r.tip_m[1],
        r.tip_velocity_m_s[0],
        r.tip_velocity_m_s[1],
        r.reference_m[0],
        r.reference_m[1],
        r.reference_speed_m_s,
        r.modified_m[0],
        r.modified_m[1],
        r.modified_speed_m_s,
        r.deviation_mm,
        r.along_m,
        r.alpha,
        f64::from(u8::from(r.saturated)),
        f64::from(u8::from(r.at_limit[0])),
        f64::from(u8::from(r.at_limit[1])),
        speed,
        r.q_encoder_rad[0],
        r.q_encoder_rad[1],
        r.q_estimated_rad[0],
        r.q_estimated_rad[1],
        r.qd_estimated_rad_s[0],
        r.qd_estimated_rad_s[1],
        f64::from(u8::from(r.holding[0])),
        f64::from(u8::from(r.holding[1])),
    ];
    values.map(|v| v.to_string())
}

/// Writes a run's time series as CSV.
pub fn write_csv(run: &Run, file: &Path) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_writer(std::io::BufWriter::new(std::fs::File::create(file)?));
    w.write_record(CSV_HEADER)?;
    for r in &run.records {
        w.write_record(csv_row(r))?;
    }
    w.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::tests::run_along;

    #[test]
    fn the_table_and_the_json_carry_each_runs_metrics() {
        let (run, _) = run_along();
        let table = metrics_table(std::slice::from_ref(&run));
        let row = table.lines().nth(1).unwrap();
        assert!(row.starts_with("lookahead") && row.contains(" 1.000 "), "{table}");
        let json: serde_json::Value = serde_json::from_str(&metrics_json(std::slice::from_ref(&run)).unwrap()).unwrap();
        assert_eq!(json[0]["controller"], "lookahead");
        assert_eq!(json[0]["max_dev_mm"].as_f64(), Some(run.metrics.max_dev_mm));
        assert_eq!(json[0]["t_opt_s"], serde_json::Value::Null);
        assert!(json[0].get("identified_tip_mass_kg").is_none());
    }

    #[test]
    fn the_csv_has_a_row_per_record_under_its_header() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("run.csv");
        let (run, _) = run_along();
        write_csv(&run, &file).unwrap();
        let text = std::fs::read_to_string(&file).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1 + run.records.len());
        assert_eq!(lines[0].split(',').count(), CSV_HEADER.len());
        assert!(lines[2].starts_with("0.5,") && lines[2].split(',').nth(12) == Some("0.001"), "{}", lines[2]);
    }
}
