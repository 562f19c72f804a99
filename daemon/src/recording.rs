//! Telemetry recordings: one CSV row per control cycle, written by the non-real-time side, and
//! read back as a [`Run`] for the metrics and plots of `scarad demo`
//! and `scaractl plot`.
//!
//! Recordings go into `recording.directory`, checked when the daemon starts, and are always
//! new files: a client names them over the socket, so no name may reach an existing file, a
//! symbolic link or another directory.

use crate::messages::Telemetry;
use anyhow::{bail, Context};
use scarad_control::Path as GeometricPath;
use scarad_control::{Cartesian, JointVector, Mode, MotionKind, TwoLink};
use scarad_record::{Record, Run};
use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// The CSV columns, in order.
pub const COLUMNS: [&str; 36] = [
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
    "identified_tip_mass_kg",
    "identified_coupling_kgm2",
    "q_est1_rad",
    "q_est2_rad",
    "holding1",
    "holding2",
];

/// The columns a recording may lack: they came later (a recording without them still reads).
const LATER_COLUMNS: [&str; 6] =
    ["identified_tip_mass_kg", "identified_coupling_kgm2", "q_est1_rad", "q_est2_rad", "holding1", "holding2"];

/// The longest recording name (bytes): Linux's NAME_MAX.
pub const MAX_NAME_BYTES: usize = 255;

/// `recording.directory`, checked: a directory itself (not a symbolic link), owned by the
/// user the daemon runs as and not writable by every user, so that nobody else can plant a
/// file or a link under a name a client will record to.
#[derive(Debug, Clone)]
pub struct RecordingDirectory(PathBuf);

impl RecordingDirectory {
    /// Checks the directory at `path`, first creating it (mode 0750) if it is missing; its
    /// parent must exist. Every refusal names `recording.directory`.
    pub fn open(path: &Path) -> anyhow::Result<RecordingDirectory> {
        let refuse = |why: String| anyhow::anyhow!("recording.directory {}: {why}", path.display());
        match std::fs::DirBuilder::new().mode(0o750).create(path) {
            Ok(()) => tracing::info!("created the recording directory {}", path.display()),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(refuse(format!("cannot create it: {e}"))),
        }
        let meta = std::fs::symlink_metadata(path).map_err(|e| refuse(e.to_string()))?;
        let mode = meta.mode() & 0o7777;
        if meta.file_type().is_symlink() {
            return Err(refuse("is a symbolic link; name the directory it points to".into()));
        }
        if !meta.is_dir() {
            return Err(refuse("is not a directory".into()));
        }
        if mode & 0o002 != 0 {
            return Err(refuse(format!(
                "is writable by every user (mode {mode:04o}); use a directory of the daemon's own, e.g. mode 0750"
            )));
        }
        let euid = crate::user::effective_uid();
        if meta.uid() != euid {
            return Err(refuse(format!(
                "is owned by uid {}, not by the user the daemon runs as (uid {euid})",
                meta.uid()
            )));
        }
        Ok(RecordingDirectory(path.into()))
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.0
    }

    /// Starts a recording in a new file `name`: a plain file name, which must not exist yet
    /// (nothing is overwritten, no link followed).
    pub fn create(&self, name: &str) -> Result<Recorder, CreateError> {
        if name.is_empty()
            || name.len() > MAX_NAME_BYTES
            || name.starts_with('.')
            || name.contains('/')
            || name.chars().any(char::is_control)
            || !name.ends_with(".csv")
        {
            return Err(CreateError::Name(name.into()));
        }
        let path = self.0.join(name);
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .custom_flags(libc::O_NOFOLLOW)
            .mode(0o640)
            .open(&path)
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::AlreadyExists => CreateError::Exists(path.clone()),
                _ => CreateError::Io(path.clone(), e),
            })?;
        let mut writer = csv::Writer::from_writer(BufWriter::new(file));
        writer.write_record(COLUMNS).map_err(|e| CreateError::Io(path.clone(), e.into()))?;
        Ok(Recorder { path, writer, rows: 0, every: Every::default(), seen: 0, until: None, complete: false })
    }
}

/// Which cycles a recording keeps, and for how long.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Every {
    /// One cycle in this many (1: every cycle).
    pub decimate: u32,
    /// Stop after this long of the arm's time (s) from the first row; `None`: until `stop`.
    pub duration_s: Option<f64>,
}

impl Default for Every {
    fn default() -> Self {
        Every { decimate: 1, duration_s: None }
    }
}

/// Why a recording could not start.
#[derive(Debug, thiserror::Error)]
pub enum CreateError {
    /// The name is not a plain file name.
    #[error(
        "`{0}` is not a plain .csv file name (1 to {MAX_NAME_BYTES} bytes ending in `.csv`, no `/`, no control \
         characters, not starting with `.`)"
    )]
    Name(String),
    /// Something is there already (a file, a directory, a link).
    #[error("{} exists; a recording never replaces a file: choose another name", .0.display())]
    Exists(PathBuf),
    /// The file could not be created or written.
    #[error("{}: {}", .0.display(), .1)]
    Io(PathBuf, std::io::Error),
}

/// A recording in progress.
pub struct Recorder {
    path: PathBuf,
    writer: csv::Writer<BufWriter<File>>,
    rows: u64,
    every: Every,
    /// Cycles offered so far, kept or not.
    seen: u64,
    /// The arm's time (s) the recording ends at: its first cycle's plus the duration.
    until: Option<f64>,
    /// The duration has passed: no more rows.
    complete: bool,
}

impl Recorder {
    /// Where it writes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Rows written.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Keeps one cycle in `every.decimate`, for `every.duration_s`.
    pub fn keeping(self, every: Every) -> Recorder {
        Recorder { every, ..self }
    }

    /// Whether its duration has passed: it takes no more rows.
    pub fn is_complete(&self) -> bool {
        self.complete
    }

    /// Offers one cycle: a row if the decimation keeps it (the first cycle, and one in
    /// `decimate` after it) and the duration has not passed.
    pub fn write(&mut self, t: &Telemetry) -> std::io::Result<()> {
        let duration = self.every.duration_s;
        let until = *self.until.get_or_insert_with(|| duration.map_or(f64::INFINITY, |d| t.t_s + d));
        if self.complete || t.t_s >= until {
            self.complete = true;
            return Ok(());
        }
        let kept = self.seen % u64::from(self.every.decimate.max(1)) == 0;
        self.seen += 1;
        if kept {
            self.write_row(t)?;
        }
        Ok(())
    }

    fn write_row(&mut self, t: &Telemetry) -> std::io::Result<()> {
        let row = row(t);
        self.writer.write_record(&row)?;
        self.rows += 1;
        Ok(())
    }

    /// Flushes to the file.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.writer.flush()
    }
}

/// How much of a recording [`LineMotion::read`] takes, from the start of its first line motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Span {
    /// This long (s), whatever the arm does meanwhile: a scenario's `run.duration_s`, as the
    /// demo measures it.
    Seconds(f64),
    /// While that line motion lasts.
    Motion,
}

/// One recorded cycle, as read back.
#[derive(Debug, Clone, Copy)]
struct Row {
    cycle: u64,
    t_s: f64,
    q: [f64; 2],
    qd: [f64; 2],
    tau: [f64; 2],
    dhat: [f64; 2],
    tip: [f64; 2],
    reference: [f64; 2],
    modified: [f64; 2],
    reference_speed: f64,
    modified_speed: f64,
    alpha: f64,
    saturated: bool,
    at_limit: [bool; 2],
    /// The tip mass `lookahead` had identified on the path by this cycle (kg).
    identified_tip_mass_kg: Option<f64>,
    /// The estimated joint positions (rad), where the recording has them.
    q_est: Option<[f64; 2]>,
    holding: [bool; 2],
}

impl Row {
    /// The offline record of this cycle: deviation from `path`, tip velocity through `kinematics`.
    fn record(&self, path: &GeometricPath, kinematics: &TwoLink) -> Record {
        let q = JointVector::<2>::from(self.q);
        let tip = Cartesian::from(self.tip);
        Record {
            t_s: self.t_s,
            q_rad: self.q,
            qd_rad_s: self.qd,
            q_encoder_rad: self.q,
            q_estimated_rad: self.q_est.unwrap_or(self.q),
            qd_estimated_rad_s: self.qd,
            holding: self.holding,
            tau_cmd_nm: self.tau,
            tau_applied_nm: self.tau,
            disturbance_nm: self.dhat,
            tip_m: self.tip,
            tip_velocity_m_s: (kinematics.jacobian(&q) * JointVector::<2>::from(self.qd)).into(),
            reference_m: self.reference,
            reference_speed_m_s: self.reference_speed,
            modified_m: self.modified,
            modified_speed_m_s: self.modified_speed,
            deviation_mm: path.distance(&tip) * 1e3,
            along_m: path.nearest(&tip),
            alpha: self.alpha,
            saturated: self.saturated,
            at_limit: self.at_limit,
        }
    }
}

/// Where each of [`COLUMNS`] is in a recording.
struct Header(HashMap<String, usize>);

impl Header {
    fn new(headers: &csv::StringRecord) -> anyhow::Result<Header> {
        let index: HashMap<String, usize> = headers.iter().enumerate().map(|(i, h)| (h.to_string(), i)).collect();
        if let Some(missing) = COLUMNS.iter().find(|c| !index.contains_key(**c) && !LATER_COLUMNS.contains(c)) {
            bail!("not a scarad recording: it has no column `{missing}`");
        }
        Ok(Header(index))
    }

    fn text<'r>(&self, row: &'r csv::StringRecord, column: &str) -> anyhow::Result<&'r str> {
        row.get(self.0[column]).with_context(|| format!("the row has no `{column}`"))
    }

    fn number(&self, row: &csv::StringRecord, column: &str) -> anyhow::Result<f64> {
        let text = self.text(row, column)?;
        text.parse().with_context(|| format!("`{column}` is `{text}`, not a number"))
    }

    /// A number that may be absent: an empty cell, or a column the recording does not have.
    fn optional(&self, row: &csv::StringRecord, column: &str) -> anyhow::Result<Option<f64>> {
        match self.0.get(column).and_then(|&i| row.get(i)) {
            None | Some("") => Ok(None),
            Some(_) => self.number(row, column).map(Some),
        }
    }

    fn row(&self, row: &csv::StringRecord) -> anyhow::Result<Row> {
        let n = |column| self.number(row, column);
        let pair = |a, b| anyhow::Ok([n(a)?, n(b)?]);
        let cycle = self.text(row, "cycle")?;
        Ok(Row {
            cycle: cycle.parse().with_context(|| format!("`cycle` is `{cycle}`, not a cycle number"))?,
            t_s: n("t_s")?,
            q: pair("q1_rad", "q2_rad")?,
            qd: pair("qd1_rad_s", "qd2_rad_s")?,
            tau: pair("tau1_nm", "tau2_nm")?,
            dhat: pair("dhat1_nm", "dhat2_nm")?,
            tip: pair("tip_x_m", "tip_y_m")?,
            reference: pair("ref_x_m", "ref_y_m")?,
            modified: pair("mod_x_m", "mod_y_m")?,
            reference_speed: n("ref_speed_m_s")?,
            modified_speed: n("mod_speed_m_s")?,
            alpha: n("alpha")?,
            saturated: n("saturated")? != 0.0,
            at_limit: [n("at_limit1")? != 0.0, n("at_limit2")? != 0.0],
            identified_tip_mass_kg: self.optional(row, "identified_tip_mass_kg")?,
            q_est: match (self.optional(row, "q_est1_rad")?, self.optional(row, "q_est2_rad")?) {
                (Some(a), Some(b)) => Some([a, b]),
                _ => None,
            },
            holding: [
                self.optional(row, "holding1")?.is_some_and(|v| v != 0.0),
                self.optional(row, "holding2")?.is_some_and(|v| v != 0.0),
            ],
        })
    }
}

/// The signals `plot --signals` draws: a short name, its column, its unit on the plot and the
/// factor from the column's unit to it (joint angles in degrees, as scaractl shows them).
const SIGNALS: [(&str, &str, &str, f64); 22] = [
    ("q1", "q1_rad", "°", DEGREES),
    ("q2", "q2_rad", "°", DEGREES),
    ("qd1", "qd1_rad_s", "°/s", DEGREES),
    ("qd2", "qd2_rad_s", "°/s", DEGREES),
    ("q_est1", "q_est1_rad", "°", DEGREES),
    ("q_est2", "q_est2_rad", "°", DEGREES),
    ("q_set1", "qd1_set_rad", "°", DEGREES),
    ("q_set2", "qd2_set_rad", "°", DEGREES),
    ("tau1", "tau1_nm", "N m", 1.0),
    ("tau2", "tau2_nm", "N m", 1.0),
    ("dhat1", "dhat1_nm", "N m", 1.0),
    ("dhat2", "dhat2_nm", "N m", 1.0),
    ("tip_x", "tip_x_m", "m", 1.0),
    ("tip_y", "tip_y_m", "m", 1.0),
    ("ref_x", "ref_x_m", "m", 1.0),
    ("ref_y", "ref_y_m", "m", 1.0),
    ("ref_speed", "ref_speed_m_s", "m/s", 1.0),
    ("mod_speed", "mod_speed_m_s", "m/s", 1.0),
    ("alpha", "alpha", "1", 1.0),
    ("latency", "latency_us", "µs", 1.0),
    ("compute", "compute_us", "µs", 1.0),
    ("tip_mass", "identified_tip_mass_kg", "kg", 1.0),
];
const DEGREES: f64 = 180.0 / std::f64::consts::PI;

/// One cycle's row: the values of [`COLUMNS`], as written.
fn row(t: &Telemetry) -> [String; COLUMNS.len()] {
    let n = |v: f64| v.to_string();
    let b = |v: bool| u8::from(v).to_string();
    [
        t.cycle.to_string(),
        n(t.t_s),
        t.state.name().to_string(),
        t.mode.name().to_string(),
        t.motion.name().to_string(),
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
        t.identified_tip_mass_kg.map_or(String::new(), n),
        t.identified_coupling_kgm2.map_or(String::new(), n),
        n(t.q_est_rad[0]),
        n(t.q_est_rad[1]),
        b(t.holding[0]),
        b(t.holding[1]),
    ]
}

/// A signal of [`signal_names`]: its column, unit and scale.
#[derive(Debug, Clone, Copy)]
pub struct Signal {
    name: &'static str,
    column: usize,
    unit: &'static str,
    scale: f64,
}

impl Signal {
    /// The signal called `name`, or an error that lists them.
    pub fn named(name: &str) -> anyhow::Result<Signal> {
        let (name, column, unit, scale) = *SIGNALS.iter().find(|s| s.0 == name).ok_or_else(|| {
            let known: Vec<&str> = signal_names().collect();
            anyhow::anyhow!("no signal `{name}`; the signals are {}", known.join(", "))
        })?;
        let column = COLUMNS.iter().position(|c| *c == column).expect("every signal is a column");
        Ok(Signal { name, column, unit, scale })
    }

    /// Its short name.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// Its unit.
    pub fn unit(&self) -> &'static str {
        self.unit
    }

    /// Each of `signals` in a cycle, in its unit (`None` where the cycle has none): from the
    /// cycle's row, made once.
    pub fn values(signals: &[Signal], t: &Telemetry) -> Vec<Option<f64>> {
        let row = row(t);
        signals.iter().map(|s| row[s.column].parse::<f64>().ok().map(|v| v * s.scale)).collect()
    }
}

/// The names `plot --signals` takes.
pub fn signal_names() -> impl Iterator<Item = &'static str> {
    SIGNALS.iter().map(|s| s.0)
}

/// The signals `names` (short names, [`signal_names`]) of every row of `file`, against its time
/// from the first row, in their plot units. An unknown name, or one the recording lacks, is
/// refused naming it.
pub fn read_signals(file: &Path, names: &[String]) -> anyhow::Result<Vec<scarad_record::TimeSignal>> {
    let wanted = names.iter().map(|name| Signal::named(name)).collect::<anyhow::Result<Vec<_>>>()?;
    let context = || format!("reading the recording {}", file.display());
    let mut reader = csv::Reader::from_path(file).with_context(context)?;
    let header = Header::new(reader.headers().with_context(context)?).with_context(context)?;
    if let Some(s) = wanted.iter().find(|s| !header.0.contains_key(COLUMNS[s.column])) {
        let (column, name) = (COLUMNS[s.column], s.name);
        bail!("{}: the recording has no `{column}` (signal `{name}`): it was made by an older scarad", file.display());
    }
    let mut signals: Vec<scarad_record::TimeSignal> = wanted
        .iter()
        .map(|s| scarad_record::TimeSignal {
            name: s.name.into(),
            y_label: format!("{} ({})", s.name, s.unit),
            points: Vec::new(),
        })
        .collect();
    let mut t0 = None;
    for record in reader.records() {
        let record = record.with_context(context)?;
        let at = || format!("{}: line {}", file.display(), record.position().map_or(0, |p| p.line()));
        let t = header.number(&record, "t_s").with_context(at)?;
        let t0 = *t0.get_or_insert(t);
        for (signal, s) in signals.iter_mut().zip(&wanted) {
            if let Some(v) = header.optional(&record, COLUMNS[s.column]).with_context(at)? {
                signal.points.push((t - t0, v * s.scale));
            }
        }
    }
    Ok(signals)
}

/// The samples of joint `joint` (0-based) over the first identification in `file`, and the
/// control period (s).
pub fn read_identification(file: &Path, joint: usize) -> anyhow::Result<(crate::identify::Samples, f64)> {
    let context = || format!("reading the recording {}", file.display());
    let mut reader = csv::Reader::from_path(file).with_context(context)?;
    let header = Header::new(reader.headers().with_context(context)?).with_context(context)?;
    let mut samples = crate::identify::Samples::default();
    let mut cycles = Vec::new();
    for record in reader.records() {
        let record = record.with_context(context)?;
        let at = || format!("{}: line {}", file.display(), record.position().map_or(0, |p| p.line()));
        let row = header.row(&record).with_context(at)?;
        if header.text(&record, "motion").with_context(at)? != MotionKind::Identify.name() {
            if !cycles.is_empty() {
                break;
            }
            samples.q_before_rad = Some(row.q[joint]);
            continue;
        }
        if cycles.last().is_some_and(|c| row.cycle != c + 1) {
            bail!(
                "{}: cycle {} follows cycle {}: the recording lost rows",
                at(),
                row.cycle,
                cycles.last().unwrap_or(&0)
            );
        }
        cycles.push(row.cycle);
        samples.t_s.push(row.t_s);
        samples.q_rad.push(row.q[joint]);
        samples.torque_nm.push(row.tau[joint]);
    }
    let (Some(first), Some(last)) = (cycles.first(), cycles.last()) else {
        bail!("{}: the recording has no identification (record while `scaractl identify` runs)", file.display())
    };
    if last == first {
        bail!("{}: the identification lasts a single cycle", file.display());
    }
    let period_s = (samples.t_s[samples.t_s.len() - 1] - samples.t_s[0]) / (last - first) as f64;
    Ok((samples, period_s))
}

/// A recorded reference farther than this from its chord is a curved path (m).
const CURVED_M: f64 = 1e-5;

/// The first path motion (`line` or `path`) of a recording, read back: time from its start.
#[derive(Debug, Clone)]
pub struct LineMotion {
    /// The controller mode it ran in.
    pub mode: Mode,
    rows: Vec<Row>,
}

impl LineMotion {
    /// Reads the rows of `file`'s first line motion, as much of them as `span` says.
    pub fn read(file: &Path, span: Span) -> anyhow::Result<LineMotion> {
        let context = || format!("reading the recording {}", file.display());
        let mut reader = csv::Reader::from_path(file).with_context(context)?;
        let header = Header::new(reader.headers().with_context(context)?).with_context(context)?;
        let mut start: Option<(f64, Mode)> = None;
        let mut rows = Vec::new();
        for record in reader.records() {
            let record = record.with_context(context)?;
            let line_number = record.position().map_or(0, |p| p.line());
            let at = || format!("{}: line {line_number}", file.display());
            let in_line = header.text(&record, "motion").with_context(at)? == MotionKind::Path.name();
            if start.is_none() && in_line {
                let mode = header.text(&record, "mode").with_context(at)?;
                let mode = mode.parse().map_err(anyhow::Error::msg).with_context(at)?;
                start = Some((header.number(&record, "t_s").with_context(at)?, mode));
            }
            let Some((t0, _)) = start else { continue };
            let mut row = header.row(&record).with_context(at)?;
            row.t_s -= t0;
            let past = match span {
                Span::Seconds(duration_s) => row.t_s > duration_s,
                Span::Motion => !in_line,
            };
            if past {
                break;
            }
            rows.push(row);
        }
        match start {
            Some((_, mode)) => Ok(LineMotion { mode, rows }),
            None => bail!(
                "{}: the recording has no path motion (record while `scaractl line` or `scaractl path` runs)",
                file.display()
            ),
        }
    }

    /// The run measured against `path`, with the tip velocity through `kinematics` and
    /// saturation times counted in periods of `period_s`.
    pub fn run(&self, path: &GeometricPath, kinematics: &TwoLink, period_s: f64) -> Run {
        let records = self.rows.iter().map(|r| r.record(path, kinematics)).collect();
        Run::measured(self.mode, records, path, period_s)
    }

    fn ends(&self) -> anyhow::Result<(&Row, &Row)> {
        match (self.rows.first(), self.rows.last()) {
            (Some(first), Some(last)) if last.cycle > first.cycle => Ok((first, last)),
            _ => bail!("the line motion lasts a single cycle"),
        }
    }

    /// The tip mass `lookahead` had identified by the end of the motion (kg), if it had.
    pub fn identified_tip_mass_kg(&self) -> Option<f64> {
        self.rows.iter().rev().find_map(|r| r.identified_tip_mass_kg)
    }

    /// The control period (s): the recorded time over the recorded cycles.
    pub fn period_s(&self) -> anyhow::Result<f64> {
        let (first, last) = self.ends()?;
        Ok((last.t_s - first.t_s) / (last.cycle - first.cycle) as f64)
    }

    /// The recorded reference `p_r`: the straight line from its first to its last point. A
    /// curved path (an arc, a blended polyline) is not recoverable from the samples: then its
    /// scenario must be given.
    pub fn reference_line(&self) -> anyhow::Result<GeometricPath> {
        let (first, last) = self.ends()?;
        let (start, end) = (Cartesian::from(first.reference), Cartesian::from(last.reference));
        let line = GeometricPath::line(start, end - start, (end - start).norm())
            .context("the recorded reference does not move")?;
        let off = self.rows.iter().map(|r| line.distance(&Cartesian::from(r.reference))).fold(0.0, f64::max);
        if off > CURVED_M {
            bail!("the recorded reference is not a straight line (it leaves the chord by {:.2} mm): give the path's scenario", off * 1e3);
        }
        Ok(line)
    }

    /// The link lengths the daemon computed the tip with, recovered from the q and tip columns:
    /// `tip = l1 (cos q1, sin q1) + l2 (cos(q1+q2), sin(q1+q2))` is linear in them.
    pub fn kinematics(&self) -> anyhow::Result<TwoLink> {
        // Least squares; the normal equations are [[n, c], [c, n]] (l1, l2) = b, c = Σ cos q2.
        let n = self.rows.len() as f64;
        let c: f64 = self.rows.iter().map(|r| r.q[1].cos()).sum();
        let b = self.rows.iter().fold([0.0; 2], |b, r| {
            let (s1, c1) = r.q[0].sin_cos();
            let (s12, c12) = (r.q[0] + r.q[1]).sin_cos();
            [b[0] + r.tip[0] * c1 + r.tip[1] * s1, b[1] + r.tip[0] * c12 + r.tip[1] * s12]
        });
        let det = n * n - c * c;
        if det <= 1e-9 * n * n {
            bail!("the elbow stays at its singularity: the link lengths cannot be recovered");
        }
        Ok(TwoLink { l1: (n * b[0] - c * b[1]) / det, l2: (n * b[1] - c * b[0]) / det })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scarad_control::Elbow;

    const ARM: TwoLink = TwoLink { l1: 0.45, l2: 0.35 };

    /// A row of a recording: the arm's tip on `reference` (every other column zero).
    fn row(cycle: u64, motion: &str, reference: Cartesian) -> Vec<String> {
        let q = ARM.inverse(&reference, Elbow::Up).expect("reachable");
        let tip = ARM.forward(&q);
        let values = HashMap::from([
            ("cycle", cycle.to_string()),
            ("t_s", (cycle as f64 * 1e-3).to_string()),
            ("mode", "pd-dob".to_string()),
            ("motion", motion.to_string()),
            ("q1_rad", q[0].to_string()),
            ("q2_rad", q[1].to_string()),
            ("q_est1_rad", q[0].to_string()),
            ("q_est2_rad", q[1].to_string()),
            ("tip_x_m", tip.x.to_string()),
            ("tip_y_m", tip.y.to_string()),
            ("ref_x_m", reference.x.to_string()),
            ("ref_y_m", reference.y.to_string()),
        ]);
        COLUMNS.iter().map(|c| values.get(c).cloned().unwrap_or_else(|| "0".into())).collect()
    }

    /// Holds at `from`, a 100-cycle line motion to `to`, holds there.
    fn recording(dir: &Path, from: Cartesian, to: Cartesian) -> PathBuf {
        let file = dir.join("run.csv");
        let mut w = csv::Writer::from_path(&file).unwrap();
        w.write_record(COLUMNS).unwrap();
        for cycle in 10..20 {
            w.write_record(row(cycle, "hold", from)).unwrap();
        }
        for k in 0..=100 {
            w.write_record(row(20 + k, "path", from + (to - from) * (k as f64 / 100.0))).unwrap();
        }
        for cycle in 121..140 {
            w.write_record(row(cycle, "hold", to)).unwrap();
        }
        w.flush().unwrap();
        file
    }

    /// A checked recording directory in a new temporary one.
    fn directory() -> (tempfile::TempDir, RecordingDirectory) {
        let dir = tempfile::tempdir().unwrap();
        let recordings = RecordingDirectory::open(dir.path()).unwrap();
        (dir, recordings)
    }

    #[test]
    fn a_recording_is_a_new_plain_file_and_nothing_is_replaced() {
        let (dir, recordings) = directory();
        let mut r = recordings.create("run.csv").unwrap();
        r.flush().unwrap();
        let header = std::fs::read_to_string(dir.path().join("run.csv")).unwrap();
        let e = recordings.create("run.csv").err().unwrap();
        assert!(matches!(e, CreateError::Exists(_)) && e.to_string().contains("run.csv exists"), "{e}");
        assert_eq!(std::fs::read_to_string(dir.path().join("run.csv")).unwrap(), header);
        // A link to elsewhere is not followed: its target stays as it was.
        let target = dir.path().join("precious");
        std::fs::write(&target, "keep").unwrap();
        std::os::unix::fs::symlink(&target, dir.path().join("link.csv")).unwrap();
        assert!(matches!(recordings.create("link.csv"), Err(CreateError::Exists(_))));
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep");
        std::fs::create_dir(dir.path().join("sub.csv")).unwrap();
        assert!(matches!(recordings.create("sub.csv"), Err(CreateError::Exists(_))));
        let long = "x".repeat(MAX_NAME_BYTES - 3) + ".csv";
        let plot = "run.svg";
        for name in
            ["", ".", "..", ".hidden.csv", "a/b.csv", "../up.csv", "line\nbreak.csv", &long, plot, ".csv", "run"]
        {
            assert!(matches!(recordings.create(name), Err(CreateError::Name(_))), "{name:?}");
        }
        assert!(recordings.create(&("x".repeat(MAX_NAME_BYTES - 4) + ".csv")).is_ok());
    }

    #[test]
    fn the_directory_is_made_if_missing_and_refused_if_others_could_plant_files_in_it() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let made = dir.path().join("recordings");
        RecordingDirectory::open(&made).unwrap();
        assert_eq!(std::fs::metadata(&made).unwrap().mode() & 0o7777 & !0o750, 0, "at most 0750");
        RecordingDirectory::open(&made).unwrap();
        let refused = |path: &Path| RecordingDirectory::open(path).unwrap_err().to_string();

        std::fs::set_permissions(&made, std::fs::Permissions::from_mode(0o1777)).unwrap();
        let e = refused(&made);
        assert!(e.contains("recording.directory") && e.contains("writable by every user (mode 1777)"), "{e}");
        std::fs::set_permissions(&made, std::fs::Permissions::from_mode(0o770)).unwrap();
        RecordingDirectory::open(&made).unwrap();

        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&made, &link).unwrap();
        assert!(refused(&link).contains("is a symbolic link"));
        let file = dir.path().join("file");
        std::fs::write(&file, "").unwrap();
        assert!(refused(&file).contains("is not a directory"));
        let e = refused(&dir.path().join("missing/recordings"));
        assert!(e.contains("recording.directory") && e.contains("cannot create it"), "{e}");
        // Another user's directory (as a non-root user, /: root's).
        if !crate::user::is_root() {
            assert!(refused(Path::new("/")).contains("is owned by uid 0"));
        }
    }

    #[test]
    fn the_later_columns_read_back_and_a_recording_from_before_them_still_reads() {
        let dir = tempfile::tempdir().unwrap();
        let (from, to) = (Cartesian::new(0.4, 0.3), Cartesian::new(0.5, 0.1));
        let file = recording(dir.path(), from, to);
        // Every identification column of `recording` is 0: the mass it had by the end; the
        // estimated positions are the readings, and nothing held.
        let motion = LineMotion::read(&file, Span::Motion).unwrap();
        assert_eq!(motion.identified_tip_mass_kg(), Some(0.0));
        assert!(motion.rows.iter().all(|r| r.q_est == Some(r.q) && r.holding == [false; 2]));
        // The same rows with the later columns left empty, then without them.
        let text = std::fs::read_to_string(&file).unwrap();
        let later = LATER_COLUMNS.len();
        let cut = |line: &str, keep: usize| line.split(',').take(keep).collect::<Vec<_>>().join(",");
        let empty: String =
            text.lines().map(|l| format!("{}{}\n", cut(l, COLUMNS.len() - later), ",".repeat(later))).collect();
        let header =
            format!("{},{}", cut(text.lines().next().unwrap(), COLUMNS.len() - later), LATER_COLUMNS.join(","));
        let header_kept = format!("{header}\n{}", empty.split_once('\n').unwrap().1);
        std::fs::write(&file, header_kept).unwrap();
        let motion = LineMotion::read(&file, Span::Motion).unwrap();
        assert_eq!(motion.identified_tip_mass_kg(), None);
        assert!(motion.rows.iter().all(|r| r.q_est.is_none() && r.holding == [false; 2]));
        let old: String = text.lines().map(|l| format!("{}\n", cut(l, COLUMNS.len() - later))).collect();
        std::fs::write(&file, old).unwrap();
        let motion = LineMotion::read(&file, Span::Motion).unwrap();
        assert_eq!((motion.identified_tip_mass_kg(), motion.rows.len()), (None, 101));
        // A cell that is not a number names its column.
        let bad = text.replace(",0,0\n", ",0,x\n");
        std::fs::write(&file, bad).unwrap();
        let e = format!("{:#}", LineMotion::read(&file, Span::Motion).unwrap_err());
        assert!(e.contains("holding2") && e.contains("not a number"), "{e}");
    }

    #[test]
    fn a_line_motion_reads_back_with_its_reference_link_lengths_and_period() {
        let dir = tempfile::tempdir().unwrap();
        let (from, to) = (Cartesian::new(0.4, 0.3), Cartesian::new(0.5, 0.1));
        let file = recording(dir.path(), from, to);

        let motion = LineMotion::read(&file, Span::Motion).unwrap();
        assert_eq!((motion.mode, motion.rows.len()), (Mode::PdDob, 101));
        let line = motion.reference_line().unwrap();
        assert!((line.start() - from).norm() < 1e-12 && (line.end() - to).norm() < 1e-12);
        let arm = motion.kinematics().unwrap();
        assert!((arm.l1 - ARM.l1).abs() < 1e-9 && (arm.l2 - ARM.l2).abs() < 1e-9, "{arm:?}");
        assert!((motion.period_s().unwrap() - 1e-3).abs() < 1e-12);
        let run = motion.run(&line, &arm, 1e-3);
        assert_eq!(run.records[0].t_s, 0.0);
        assert!(run.metrics.max_dev_mm < 1e-6 && run.metrics.arrival_s.is_some(), "{:?}", run.metrics);

        // A scenario's span runs on past the motion's end.
        let longer = LineMotion::read(&file, Span::Seconds(0.11)).unwrap();
        assert_eq!(longer.rows.len(), 111);
    }

    #[test]
    fn a_recording_without_a_path_motion_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let file = recording(dir.path(), Cartesian::new(0.4, 0.3), Cartesian::new(0.5, 0.1));
        let text = std::fs::read_to_string(&file).unwrap().replace(",path,", ",joint move,");
        std::fs::write(&file, text).unwrap();
        let e = LineMotion::read(&file, Span::Motion).unwrap_err().to_string();
        assert!(e.contains("no path motion"), "{e}");
    }
}
