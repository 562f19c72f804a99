//! `vcan-sim sweep`: the controllers on one scenario over a grid of model mismatch (a tip
//! payload the controller does not know, errors of its nominal inertias and friction), DOB
//! bandwidth and encoder noise, each run reported with DESIGN.md §3's metrics.

use crate::offline;
use scarad_config::{Scenario, Validated};
use scarad_control::Mode;
use scarad_record::{arrival_cell, ratio_cell, write_sweep_plot, ReportRow};
use serde::Serialize;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// A quantity a sweep varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// `arm.payload_kg`: the true tip payload, which the controller does not know.
    PayloadKg,
    /// `controller.model_inertia_error`.
    InertiaError,
    /// `controller.model_friction_error`.
    FrictionError,
    /// `controller.dob_bandwidth_rad_s`, both joints.
    DobBandwidth,
    /// `encoder.noise_counts`.
    EncoderNoise,
    /// `encoder.latch_jitter_us`.
    LatchJitter,
    /// `amplifier.current_bandwidth_hz` (0: ideal).
    CurrentBandwidth,
    /// `arm.ripple_nm`, both joints as ‰ of their amplifier limits.
    Ripple,
}

impl Axis {
    /// The command-line flag that lists the axis's values.
    pub fn flag(self) -> &'static str {
        match self {
            Axis::PayloadKg => "--payload-kg",
            Axis::InertiaError => "--inertia-error",
            Axis::FrictionError => "--friction-error",
            Axis::DobBandwidth => "--dob-bandwidth",
            Axis::EncoderNoise => "--encoder-noise",
            Axis::LatchJitter => "--latch-jitter",
            Axis::CurrentBandwidth => "--current-bandwidth",
            Axis::Ripple => "--ripple",
        }
    }

    /// What the axis is, with its unit.
    pub fn label(self) -> &'static str {
        match self {
            Axis::PayloadKg => "tip payload unknown to the controller (kg)",
            Axis::InertiaError => "error of the nominal inertias (relative: 0.3 is 30 % high)",
            Axis::FrictionError => "error of the nominal friction (relative: 0.3 is 30 % high)",
            Axis::DobBandwidth => "DOB bandwidth, both joints (rad/s)",
            Axis::EncoderNoise => "encoder noise σ (counts)",
            Axis::LatchJitter => "latch jitter half-width (µs)",
            Axis::CurrentBandwidth => "current-loop bandwidth (Hz; 0 ideal)",
            Axis::Ripple => "torque ripple amplitude (‰ of the amplifier limits)",
        }
    }

    /// The axis's value in `s` (for the DOB, joint 1's bandwidth).
    fn value(self, s: &Scenario) -> f64 {
        match self {
            Axis::PayloadKg => s.arm.payload_kg,
            Axis::InertiaError => s.controller.inertia_error(),
            Axis::FrictionError => s.controller.friction_error(),
            Axis::DobBandwidth => s.controller.dob_bandwidth_rad_s[0],
            Axis::EncoderNoise => s.encoder.noise_counts,
            Axis::LatchJitter => s.encoder.latch_jitter_us,
            Axis::CurrentBandwidth => s.amplifier.current_bandwidth_hz,
            Axis::Ripple => ripple_permille(s),
        }
    }

    fn set(self, s: &mut Scenario, value: f64) {
        match self {
            Axis::PayloadKg => s.arm.payload_kg = value,
            Axis::InertiaError => s.controller.model_inertia_error = Some(value),
            Axis::FrictionError => s.controller.model_friction_error = Some(value),
            Axis::DobBandwidth => s.controller.dob_bandwidth_rad_s = [value; 2],
            Axis::EncoderNoise => s.encoder.noise_counts = value,
            Axis::LatchJitter => s.encoder.latch_jitter_us = value,
            Axis::CurrentBandwidth => s.amplifier.current_bandwidth_hz = value,
            Axis::Ripple => s.arm.ripple_nm = s.arm.amplifier_limit_nm.map(|l| l * value * 1e-3),
        }
    }
}

/// Joint 1's ripple amplitude in ‰ of its amplifier limit, to 1e-9 ‰ (so that the value a
/// scenario file writes in N m is found in a list of ‰).
fn ripple_permille(s: &Scenario) -> f64 {
    (s.arm.ripple_nm[0] / s.arm.amplifier_limit_nm[0] * 1e12).round() / 1e9
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// A grid point: a value for each axis of its grid, in the grid's order.
pub type Point = Vec<(Axis, f64)>;

fn describe(point: &[(Axis, f64)]) -> String {
    point.iter().map(|(axis, v)| format!("{} {v}", axis.flag())).collect::<Vec<_>>().join(" ")
}

/// The values each swept axis takes; an axis not in the grid keeps the scenario's value.
#[derive(Debug, Clone)]
pub struct Grid {
    axes: Vec<(Axis, Vec<f64>)>,
    full: bool,
}

impl Grid {
    /// The grid of `axes` (an empty list leaves that axis at the scenario's value): with
    /// `full` every combination of the values, otherwise one axis at a time through its values
    /// with the others at the centre.
    pub fn new(axes: impl IntoIterator<Item = (Axis, Vec<f64>)>, full: bool) -> Grid {
        Grid { axes: axes.into_iter().filter(|(_, values)| !values.is_empty()).collect(), full }
    }

    /// Where the one-at-a-time lines cross: per axis, the scenario's value where the list
    /// holds it, else the list's first (so a single value sets that axis for every run).
    pub fn centre(&self, scenario: &Scenario) -> Point {
        let centre_of = |axis: Axis, values: &[f64]| {
            let own = axis.value(scenario);
            if values.contains(&own) {
                own
            } else {
                values[0]
            }
        };
        self.axes.iter().map(|(axis, values)| (*axis, centre_of(*axis, values))).collect()
    }

    /// The grid's points without repeats: one-at-a-time, the centre first and then each axis
    /// in turn; full, the product with the first axis outermost.
    pub fn points(&self, scenario: &Scenario) -> Vec<Point> {
        let candidates: Vec<Point> = if self.full {
            self.axes.iter().fold(vec![Vec::new()], |points, (axis, values)| {
                points.iter().flat_map(|p| values.iter().map(|&v| [p.as_slice(), &[(*axis, v)]].concat())).collect()
            })
        } else {
            let centre = self.centre(scenario);
            let mut points = vec![centre.clone()];
            for (i, (_, values)) in self.axes.iter().enumerate() {
                points.extend(values.iter().map(|&v| {
                    let mut p = centre.clone();
                    p[i].1 = v;
                    p
                }));
            }
            points
        };
        let mut points = Vec::with_capacity(candidates.len());
        for p in candidates {
            if !points.contains(&p) {
                points.push(p);
            }
        }
        points
    }
}

/// A grid value the scenario cannot take.
#[derive(Debug, thiserror::Error)]
#[error("{at}: `{key}`: {message}")]
pub struct BadPoint {
    /// The flags and values, e.g. `--payload-kg -1`.
    pub at: String,
    /// The scenario key the value lands in, dotted.
    pub key: &'static str,
    /// What is wrong with it.
    pub message: String,
}

fn scenario_at(base: &Scenario, point: &[(Axis, f64)]) -> Result<Scenario, BadPoint> {
    let mut s = base.clone();
    for &(axis, v) in point {
        axis.set(&mut s, v);
    }
    s.validate().map_err(|(key, message)| BadPoint { at: describe(point), key, message })?;
    Ok(s)
}

/// The swept quantities as a run had them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Settings {
    /// The true tip payload (kg).
    pub payload_kg: f64,
    /// Relative error of the controller's inertias.
    pub model_inertia_error: f64,
    /// Relative error of the controller's friction.
    pub model_friction_error: f64,
    /// DOB Q-filter cut-offs (rad/s).
    pub dob_bandwidth_rad_s: [f64; 2],
    /// Standard deviation of the encoder noise (counts).
    pub encoder_noise_counts: f64,
    /// Half-width of the encoder latch jitter (µs); left out of the JSON when 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub latch_jitter_us: f64,
    /// Current-loop bandwidth (Hz; 0 ideal, left out of the JSON).
    #[serde(skip_serializing_if = "is_zero")]
    pub current_bandwidth_hz: f64,
    /// Joint 1's torque ripple (‰ of its amplifier limit; left out of the JSON when 0).
    #[serde(skip_serializing_if = "is_zero")]
    pub ripple_permille: f64,
}

impl From<&Scenario> for Settings {
    fn from(s: &Scenario) -> Self {
        Settings {
            payload_kg: s.arm.payload_kg,
            model_inertia_error: s.controller.inertia_error(),
            model_friction_error: s.controller.friction_error(),
            dob_bandwidth_rad_s: s.controller.dob_bandwidth_rad_s,
            encoder_noise_counts: s.encoder.noise_counts,
            latch_jitter_us: s.encoder.latch_jitter_us,
            current_bandwidth_hz: s.amplifier.current_bandwidth_hz,
            ripple_permille: ripple_permille(s),
        }
    }
}

/// One controller at one grid point: a line of the table, the JSON and the CSV.
#[derive(Debug, Serialize)]
pub struct SweepRow {
    /// The grid point (its index in the sweep's points).
    #[serde(skip)]
    pub point: usize,
    /// The swept quantities.
    #[serde(flatten)]
    pub settings: Settings,
    /// The controller and its metrics, as `vcan-sim offline --json` reports them.
    #[serde(flatten)]
    pub report: ReportRow,
}

/// A sweep ready to run: every grid point as a validated scenario, and the controllers.
#[derive(Debug)]
pub struct Sweep {
    name: String,
    grid: Grid,
    centre: Point,
    points: Vec<Point>,
    scenarios: Vec<Scenario>,
    modes: Vec<Mode>,
}

impl Sweep {
    /// Builds and validates every grid point's scenario, so that a value the scenario cannot
    /// take is refused before anything runs, named by its flag.
    pub fn new(base: &Scenario, grid: Grid, modes: Vec<Mode>) -> Result<Sweep, BadPoint> {
        let points = grid.points(base);
        // Each value alone first, so that an error names the one flag at fault.
        let probes = grid.axes.iter().flat_map(|(axis, values)| values.iter().map(|&v| vec![(*axis, v)]));
        let checks: Vec<Point> = probes.chain(points.iter().cloned()).collect();
        let mut scenarios =
            parallel_map(&checks, |p| scenario_at(base, p)).into_iter().collect::<Result<Vec<_>, _>>()?;
        let scenarios = scenarios.split_off(checks.len() - points.len());
        Ok(Sweep { name: base.name.clone(), centre: grid.centre(base), grid, points, scenarios, modes })
    }

    /// How many runs [`Sweep::run`] does.
    pub fn runs(&self) -> usize {
        self.points.len() * self.modes.len()
    }

    /// What the sweep will do, in a line.
    pub fn plan(&self) -> String {
        let how = if self.grid.full {
            "every combination".to_string()
        } else if self.centre.is_empty() {
            "the scenario as it is".to_string()
        } else {
            format!("one axis at a time around {}", describe(&self.centre))
        };
        format!(
            "{} grid points ({how}) × {} controllers = {} runs on {} threads",
            self.points.len(),
            self.modes.len(),
            self.runs(),
            workers(self.runs())
        )
    }

    /// Runs every controller at every grid point on all cores; rows by point, then controller.
    pub fn run(&self) -> Vec<SweepRow> {
        let jobs: Vec<(usize, Mode)> =
            (0..self.points.len()).flat_map(|p| self.modes.iter().map(move |&m| (p, m))).collect();
        parallel_map(&jobs, |&(point, mode)| {
            let scenario = &self.scenarios[point];
            // Only the metrics are kept: a run's time series is megabytes.
            let report = ReportRow::from(&offline::run(scenario, mode));
            SweepRow { point, settings: Settings::from(scenario), report }
        })
    }

    /// The plots: per axis with more than one value, `max_dev_mm` against it with the other
    /// axes at the centre, one curve per controller; returns the files written.
    pub fn write_plots(&self, dir: &Path, rows: &[SweepRow]) -> Result<Vec<String>, Box<dyn std::error::Error>> {
        let mut files = Vec::new();
        for (i, (axis, values)) in self.grid.axes.iter().enumerate() {
            if values.len() < 2 {
                continue;
            }
            let on_line = |p: &Point| p.iter().enumerate().all(|(j, &(_, v))| j == i || v == self.centre[j].1);
            let curves = self.modes.iter().map(|&mode| {
                let mut points: Vec<(f64, f64)> = rows
                    .iter()
                    .filter(|r| r.report.controller == mode.name() && on_line(&self.points[r.point]))
                    .map(|r| (self.points[r.point][i].1, r.report.metrics.max_dev_mm))
                    .collect();
                points.sort_by(|a, b| a.0.total_cmp(&b.0));
                (mode.name().to_string(), points)
            });
            let file = format!("sweep-{}.svg", &axis.flag()[2..]);
            let others: Point = self.centre.iter().filter(|(a, _)| a != axis).copied().collect();
            let title = format!("{}: largest deviation from the path; {}", self.name, describe(&others));
            write_sweep_plot(&dir.join(&file), &title, axis.label(), "max_dev (mm)", curves)?;
            files.push(file);
        }
        Ok(files)
    }
}

fn workers(jobs: usize) -> usize {
    std::thread::available_parallelism().map_or(1, usize::from).min(jobs).max(1)
}

/// `f` over `items` on every core (the runs are independent and CPU-bound), results in order.
fn parallel_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let work = || {
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(item) = items.get(i) else { break done };
            done.push((i, f(item)));
        }
    };
    let mut results: Vec<Option<R>> = items.iter().map(|_| None).collect();
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers(items.len())).map(|_| scope.spawn(work)).collect();
        for handle in handles {
            for (i, r) in handle.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)) {
                results[i] = Some(r);
            }
        }
    });
    results.into_iter().map(|r| r.expect("every item was taken")).collect()
}

fn bandwidth(b: [f64; 2]) -> String {
    if b[0] == b[1] {
        format!("{}", b[0])
    } else {
        format!("{}/{}", b[0], b[1])
    }
}

/// Whether any row has a plant option on: then the table and the CSV show them.
fn any_plant_option(rows: &[SweepRow]) -> bool {
    rows.iter().any(|r| r.settings.plant().iter().any(|v| *v != 0.0))
}

impl Settings {
    fn plant(&self) -> [f64; 3] {
        [self.latch_jitter_us, self.current_bandwidth_hz, self.ripple_permille]
    }
}

/// The rows as a text table (with columns for the latch jitter, the current loop and the
/// ripple where any row has one).
pub fn table(rows: &[SweepRow]) -> String {
    let plant = any_plant_option(rows);
    let mut out =
        if plant { format!("{:>9} {:>10} {:>10} ", "jitter_us", "current_hz", "ripple_pm") } else { String::new() };
    out += &format!(
        "{:>10} {:>11} {:>12} {:>11} {:>9}  {:<10} {:>10} {:>10} {:>12} {:>10} {:>7}\n",
        "payload_kg",
        "inertia_err",
        "friction_err",
        "dob_rad_s",
        "noise_cts",
        "controller",
        "max_dev_mm",
        "end_err_mm",
        "overshoot_mm",
        "arrival_s",
        "/t_opt"
    );
    for r in rows {
        let (s, m) = (&r.settings, &r.report.metrics);
        if plant {
            let [j, c, p] = s.plant();
            out.push_str(&format!("{j:>9} {c:>10} {p:>10} "));
        }
        out.push_str(&format!(
            "{:>10} {:>11} {:>12} {:>11} {:>9}  {:<10} {:>10.3} {:>10.3} {:>12.3} {:>10} {:>7}\n",
            s.payload_kg,
            s.model_inertia_error,
            s.model_friction_error,
            bandwidth(s.dob_bandwidth_rad_s),
            s.encoder_noise_counts,
            r.report.controller,
            m.max_dev_mm,
            m.end_err_mm,
            m.overshoot_mm,
            arrival_cell(m.arrival_s),
            ratio_cell(r.report.arrival_over_t_opt),
        ));
    }
    out
}

const CSV_HEADER: [&str; 16] = [
    "payload_kg",
    "model_inertia_error",
    "model_friction_error",
    "dob_bandwidth1_rad_s",
    "dob_bandwidth2_rad_s",
    "encoder_noise_counts",
    "controller",
    "max_dev_mm",
    "rms_dev_mm",
    "end_err_mm",
    "overshoot_mm",
    "arrival_s",
    "sat1_s",
    "sat2_s",
    "t_opt_s",
    "arrival_over_t_opt",
];

/// Writes the rows as CSV, the JSON's keys as columns (an absent value is empty).
pub fn write_csv(rows: &[SweepRow], file: &Path) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_writer(std::io::BufWriter::new(std::fs::File::create(file)?));
    let plant = any_plant_option(rows);
    let plant_header = ["latch_jitter_us", "current_bandwidth_hz", "ripple_permille"];
    let extra: &[&str] = if plant { &plant_header } else { &[] };
    w.write_record(CSV_HEADER.iter().chain(extra))?;
    for r in rows {
        let (s, m) = (&r.settings, &r.report.metrics);
        let optional = |v: Option<f64>| v.map_or(String::new(), |x| x.to_string());
        let numbers = [
            s.payload_kg,
            s.model_inertia_error,
            s.model_friction_error,
            s.dob_bandwidth_rad_s[0],
            s.dob_bandwidth_rad_s[1],
            s.encoder_noise_counts,
        ];
        let metrics = [m.max_dev_mm, m.rms_dev_mm, m.end_err_mm, m.overshoot_mm];
        let mut record: Vec<String> = numbers.iter().map(f64::to_string).collect();
        record.push(r.report.controller.to_string());
        record.extend(metrics.iter().map(f64::to_string));
        record.push(optional(m.arrival_s));
        record.extend(m.sat_s.iter().map(f64::to_string));
        record.push(optional(r.report.t_opt_s));
        record.push(optional(r.report.arrival_over_t_opt));
        if plant {
            record.extend(s.plant().iter().map(f64::to_string));
        }
        w.write_record(record)?;
    }
    w.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_line() -> Scenario {
        Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-line.toml")).unwrap()
    }

    fn grid(full: bool) -> Grid {
        Grid::new(
            [
                (Axis::PayloadKg, vec![0.0, 1.0, 2.0]),
                (Axis::InertiaError, vec![-0.3, 0.0, 0.3]),
                (Axis::DobBandwidth, vec![]),
                (Axis::EncoderNoise, vec![5.0]),
            ],
            full,
        )
    }

    #[test]
    fn one_at_a_time_crosses_at_the_scenarios_values_and_a_single_value_sets_its_axis() {
        let s = paper_line();
        let g = grid(false);
        let centre = vec![(Axis::PayloadKg, 0.0), (Axis::InertiaError, 0.0), (Axis::EncoderNoise, 5.0)];
        assert_eq!(g.centre(&s), centre);
        let points = g.points(&s);
        assert_eq!(points.len(), 1 + 2 + 2, "{points:?}");
        assert_eq!(points[0], centre);
        assert!(points.iter().all(|p| p[2] == (Axis::EncoderNoise, 5.0)));
        assert!(points.contains(&vec![(Axis::PayloadKg, 2.0), (Axis::InertiaError, 0.0), (Axis::EncoderNoise, 5.0)]));
    }

    #[test]
    fn full_is_the_product() {
        let points = grid(true).points(&paper_line());
        assert_eq!(points.len(), 3 * 3);
        assert_eq!(points[1], vec![(Axis::PayloadKg, 0.0), (Axis::InertiaError, 0.0), (Axis::EncoderNoise, 5.0)]);
    }

    #[test]
    fn a_bad_value_is_named_by_its_flag() {
        let g = Grid::new([(Axis::PayloadKg, vec![0.0, 1.0]), (Axis::InertiaError, vec![0.0, -1.0])], false);
        let e = Sweep::new(&paper_line(), g, vec![Mode::Pd]).unwrap_err().to_string();
        assert!(e.starts_with("--inertia-error -1: `controller.model_inertia_error`"), "{e}");
    }

    #[test]
    fn the_plant_axes_land_in_their_keys_and_read_back() {
        let mut s = paper_line();
        for axis in [Axis::LatchJitter, Axis::CurrentBandwidth, Axis::Ripple] {
            assert_eq!(axis.value(&s), 0.0, "{}: off in paper-line", axis.flag());
        }
        Axis::LatchJitter.set(&mut s, 20.0);
        Axis::CurrentBandwidth.set(&mut s, 1500.0);
        Axis::Ripple.set(&mut s, 3.0);
        assert_eq!((s.encoder.latch_jitter_us, s.amplifier.current_bandwidth_hz), (20.0, 1500.0));
        assert!((s.arm.ripple_nm[0] - 0.345).abs() < 1e-12 && (s.arm.ripple_nm[1] - 0.045).abs() < 1e-12);
        assert_eq!(Axis::Ripple.value(&s), 3.0);
        let real =
            Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-line-real.toml")).unwrap();
        assert_eq!(Axis::Ripple.value(&real), 3.0, "0.345 N m of 115 is found as 3 ‰");
        // Off, the JSON is as before (the golden sweep's keys); on, the values are in it.
        let off = serde_json::to_value(Settings::from(&paper_line())).unwrap();
        assert!(off.get("latch_jitter_us").is_none() && off.get("ripple_permille").is_none());
        let on = serde_json::to_value(Settings::from(&s)).unwrap();
        assert_eq!(on["current_bandwidth_hz"], 1500.0);
        let g = Grid::new([(Axis::CurrentBandwidth, vec![0.0, 5.0])], false);
        let e = Sweep::new(&paper_line(), g, vec![Mode::Pd]).unwrap_err().to_string();
        assert!(e.starts_with("--current-bandwidth 5: `amplifier.current_bandwidth_hz`"), "{e}");
    }

    #[test]
    fn parallel_map_keeps_the_order() {
        let items: Vec<u64> = (0..100).collect();
        assert_eq!(parallel_map(&items, |x| x * x), items.iter().map(|x| x * x).collect::<Vec<_>>());
    }
}
