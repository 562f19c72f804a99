//! Telemetry recordings: one CSV row per control cycle, written by the non-real-time side.

use crate::messages::Telemetry;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The CSV columns, in order.
pub const COLUMNS: [&str; 30] = [
    "cycle",
    "t_s",
    "state",
    "mode",
    "motion",
    "q1_rad",
    "q2_rad",
    "qd1_rad_s",
    "qd2_rad_s",
    "tau1_nm",
    "tau2_nm",
    "dhat1_nm",
    "dhat2_nm",
    "qd1_set_rad",
    "qd2_set_rad",
    "ref_x_m",
    "ref_y_m",
    "mod_x_m",
    "mod_y_m",
    "tip_x_m",
    "tip_y_m",
    "ref_speed_m_s",
    "mod_speed_m_s",
    "alpha",
    "saturated",
    "at_limit1",
    "at_limit2",
    "latency_us",
    "compute_us",
    "overrun",
];

/// A recording in progress.
pub struct Recorder {
    path: PathBuf,
    writer: csv::Writer<BufWriter<File>>,
    rows: u64,
}

impl Recorder {
    /// Creates the file and writes the header.
    pub fn create(path: &Path) -> std::io::Result<Recorder> {
        let mut writer = csv::Writer::from_writer(BufWriter::new(File::create(path)?));
        writer.write_record(COLUMNS)?;
        Ok(Recorder { path: path.into(), writer, rows: 0 })
    }

    /// Where it writes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Rows written.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// One cycle.
    pub fn write(&mut self, t: &Telemetry) -> std::io::Result<()> {
        let name = |v: serde_json::Value| v.as_str().unwrap_or_default().to_string();
        let n = |v: f64| v.to_string();
        let b = |v: bool| u8::from(v).to_string();
        let row = [
            t.cycle.to_string(),
            n(t.t_s),
            name(serde_json::to_value(t.state).unwrap_or_default()),
            t.mode.name().to_string(),
            t.motion.to_string(),
            n(t.q_rad[0]),
            n(t.q_rad[1]),
            n(t.qd_rad_s[0]),
            n(t.qd_rad_s[1]),
            n(t.torque_nm[0]),
            n(t.torque_nm[1]),
            n(t.disturbance_nm[0]),
            n(t.disturbance_nm[1]),
            n(t.setpoint_rad[0]),
            n(t.setpoint_rad[1]),
            n(t.reference_m[0]),
            n(t.reference_m[1]),
            n(t.modified_m[0]),
            n(t.modified_m[1]),
            n(t.tip_m[0]),
            n(t.tip_m[1]),
            n(t.reference_speed_m_s),
            n(t.modified_speed_m_s),
            n(t.alpha),
            b(t.saturated),
            b(t.at_limit[0]),
            b(t.at_limit[1]),
            n(t.latency_us),
            n(t.compute_us),
            b(t.overrun),
        ];
        self.writer.write_record(&row)?;
        self.rows += 1;
        Ok(())
    }

    /// Flushes to the file.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.writer.flush()
    }
}
