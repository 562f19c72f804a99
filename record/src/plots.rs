//! SVG plots of runs, offline or through scarad: the tip path against the desired path,
//! deviation along the path for all controllers (the paper's Fig. 10), and per controller the
//! speed along the path and the joint torques with their limits (Fig. 7–9); for sweeps, a
//! metric against a swept quantity; and for identification, the Bode plot of a measured
//! response with its fit (Fig. 2).

use crate::{Record, Run};
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;
use scarad_control::Path as GeometricPath;
use std::ops::Range;
use std::path::Path;

/// One curve of a chart.
struct Series {
    label: String,
    points: Vec<(f64, f64)>,
    color: RGBColor,
    width: u32,
    mark: Mark,
}

/// How a curve is drawn.
#[derive(Clone, Copy, PartialEq)]
enum Mark {
    /// A line (through dots in [`Style::Points`]).
    Line,
    /// Dots only: measured data.
    Dots,
}

/// One chart: titles, axis labels and its curves.
struct Chart<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    series: Vec<Series>,
}

const PALETTE: [RGBColor; 5] = [
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0xff, 0x7f, 0x0e),
];
const REFERENCE: RGBColor = RGBColor(0x40, 0x40, 0x40);
const LIMIT: RGBColor = RGBColor(0x99, 0x99, 0x99);

/// A plot written, or why not (plotters' error, or the file's).
pub type PlotResult = Result<(), Box<dyn std::error::Error>>;

fn range(values: impl Iterator<Item = f64> + Clone) -> Range<f64> {
    let lo = values.clone().fold(f64::INFINITY, f64::min);
    let hi = values.fold(f64::NEG_INFINITY, f64::max);
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad)..(hi + pad)
}

/// How a chart shows its curves.
#[derive(Clone, Copy, PartialEq)]
enum Style {
    /// Time series and paths: lines on linear axes.
    Curves,
    /// Few points (a sweep): lines through dots, the y axis logarithmic where the curves span
    /// more than a decade.
    Points,
    /// A frequency response: the x axis (Hz) logarithmic.
    Bode,
}

fn draw(area: &DrawingArea<SVGBackend<'_>, Shift>, chart: &Chart<'_>, style: Style) -> PlotResult {
    let all = chart.series.iter().flat_map(|s| s.points.iter());
    let all_x = all.clone().map(|p| p.0);
    let x = range(all_x.clone());
    let y = range(all.clone().map(|p| p.1));
    let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    // With points, the top third is left to the legend so that it hides none of them.
    let legend_room = y.start..y.end + (y.end - y.start) / 2.0;
    match style {
        Style::Curves => draw_on(area, chart, style, x, y),
        Style::Points if lo > 0.0 && hi > 10.0 * lo => {
            draw_on(area, chart, style, x, (lo / 1.2..hi * (hi / lo).sqrt()).log_scale())
        }
        Style::Points => draw_on(area, chart, style, x, legend_room),
        Style::Bode => {
            let (x_lo, x_hi) = all_x.fold((f64::INFINITY, 0.0f64), |(lo, hi), x| (lo.min(x), hi.max(x)));
            let x = x_lo / 1.2..x_hi * 1.2;
            // Labels at 1, 2, 5 of every decade in range: a log axis of plotters labels only
            // decades and their multiples, which leaves a 2–40 Hz band half unlabelled.
            let in_range = |multiples: &[f64]| -> Vec<f64> {
                (-3..6)
                    .flat_map(|e| multiples.iter().map(move |m| m * 10f64.powi(e)))
                    .filter(|f| x.contains(f))
                    .collect()
            };
            let ticks = in_range(&[1.0, 2.0, 5.0]);
            let grid = in_range(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
            let axis = x.clone().log_scale().with_key_points(ticks).with_light_points(grid);
            draw_on(area, chart, style, axis, legend_room)
        }
    }
}

fn draw_on<X, Y>(area: &DrawingArea<SVGBackend<'_>, Shift>, chart: &Chart<'_>, style: Style, x: X, y: Y) -> PlotResult
where
    X: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut ctx = ChartBuilder::on(area)
        .caption(chart.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x, y)?;
    let mut mesh = ctx.configure_mesh();
    mesh.x_desc(chart.x_label).y_desc(chart.y_label);
    if style == Style::Bode {
        // Frequencies as they are (10, 20 Hz), not as 10.0, 20.0.
        mesh.x_label_formatter(&|f| format!("{f}"));
    }
    mesh.draw()?;
    for s in &chart.series {
        let line = ShapeStyle::from(&s.color).stroke_width(s.width);
        if s.mark == Mark::Dots {
            let dot = s.color.filled();
            let drawn = ctx.draw_series(s.points.iter().map(|&p| Circle::new(p, 4, dot)))?;
            drawn.label(s.label.as_str()).legend(move |(x, y)| Circle::new((x + 10, y), 4, dot));
            continue;
        }
        let drawn = ctx.draw_series(LineSeries::new(s.points.iter().copied(), line))?;
        if !s.label.is_empty() {
            drawn.label(s.label.as_str()).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], line));
        }
        if style == Style::Points {
            ctx.draw_series(s.points.iter().map(|&p| Circle::new(p, 3, s.color.filled())))?;
        }
    }
    ctx.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

fn save(file: &Path, size: (u32, u32), charts: &[Chart<'_>]) -> PlotResult {
    save_in_style(file, size, charts, Style::Curves)
}

fn save_in_style(file: &Path, size: (u32, u32), charts: &[Chart<'_>], style: Style) -> PlotResult {
    let root = SVGBackend::new(file, size).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((charts.len(), 1));
    for (area, chart) in areas.iter().zip(charts) {
        draw(area, chart, style)?;
    }
    root.present()?;
    Ok(())
}

fn series(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Series {
    Series { label: label.into(), points, color, width: 2, mark: Mark::Line }
}

fn limit_lines(limit: f64, t_end: f64) -> [Series; 2] {
    [1.0, -1.0].map(|sign| Series {
        label: if sign > 0.0 { "±limit".into() } else { String::new() },
        points: vec![(0.0, sign * limit), (t_end, sign * limit)],
        color: LIMIT,
        width: 1,
        mark: Mark::Line,
    })
}

/// Writes `path.svg`, `deviation.svg` and `<mode>-speed.svg`, `<mode>-torque.svg` for each run.
pub fn write_run_plots(dir: &Path, path: &GeometricPath, limits_nm: [f64; 2], runs: &[Run]) -> PlotResult {
    let mut path_series = Vec::new();
    let mut deviation_series = Vec::new();
    for (run, color) in runs.iter().zip(PALETTE.iter().cycle()) {
        path_series.push(series(
            run.mode.name(),
            *color,
            run.records.iter().map(|r| (r.tip_m[0], r.tip_m[1])).collect(),
        ));
        deviation_series.push(series(
            run.mode.name(),
            *color,
            run.records.iter().map(|r| (r.along_m, r.deviation_mm)).collect(),
        ));
    }
    // Drawn last and thin, so the line stays visible under a controller that follows it.
    path_series.push(Series {
        label: "desired path".into(),
        points: (0..=400).map(|k| path.at(path.length_m() * k as f64 / 400.0).position).map(|p| (p.x, p.y)).collect(),
        color: REFERENCE,
        width: 1,
        mark: Mark::Line,
    });
    save(
        &dir.join("path.svg"),
        (800, 800),
        &[Chart { title: "Tip path", x_label: "x (m)", y_label: "y (m)", series: path_series }],
    )?;
    save(
        &dir.join("deviation.svg"),
        (900, 500),
        &[Chart {
            title: "Deviation from the path",
            x_label: "distance along the path (m)",
            y_label: "deviation (mm)",
            series: deviation_series,
        }],
    )?;

    for run in runs {
        let name = run.mode.name();
        let t_end = run.records.last().map_or(1.0, |r| r.t_s);
        let time_series = |f: &dyn Fn(&Record) -> f64| run.records.iter().map(|r| (r.t_s, f(r))).collect::<Vec<_>>();
        let speed = Chart {
            title: &format!("{name}: speed along the path"),
            x_label: "time (s)",
            y_label: "speed (m/s)",
            series: vec![
                series("reference |ṗr|", REFERENCE, time_series(&|r| r.reference_speed_m_s)),
                series("modified |ṗm|", PALETTE[1], time_series(&|r| r.modified_speed_m_s)),
                series("tip", PALETTE[0], time_series(&|r| r.tip_velocity_m_s[0].hypot(r.tip_velocity_m_s[1]))),
            ],
        };
        save(&dir.join(format!("{name}-speed.svg")), (900, 450), &[speed])?;
        let torque = |j: usize, title: &str| {
            let mut s = vec![series(format!("τ{} commanded", j + 1), PALETTE[j], time_series(&|r| r.tau_cmd_nm[j]))];
            s.extend(limit_lines(limits_nm[j], t_end));
            let title = format!("{name}: {title}");
            (title, s)
        };
        let (t1, s1) = torque(0, "joint 1 torque");
        let (t2, s2) = torque(1, "joint 2 torque");
        save(
            &dir.join(format!("{name}-torque.svg")),
            (900, 700),
            &[
                Chart { title: &t1, x_label: "time (s)", y_label: "torque (N m)", series: s1 },
                Chart { title: &t2, x_label: "time (s)", y_label: "torque (N m)", series: s2 },
            ],
        )?;
    }
    Ok(())
}

/// Writes `file`: one chart of `y_label` against `x_label` at the points of a sweep, one curve
/// per `(label, points)`, in the order and colours of the other plots.
pub fn write_sweep_plot(
    file: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    curves: impl IntoIterator<Item = (String, Vec<(f64, f64)>)>,
) -> PlotResult {
    let series = curves.into_iter().zip(PALETTE.iter().cycle()).map(|((label, points), c)| series(label, *c, points));
    save_in_style(file, (900, 500), &[Chart { title, x_label, y_label, series: series.collect() }], Style::Points)
}

/// One signal of a time plot: its name, its unit and its `(t s, value)` samples.
pub struct TimeSignal {
    /// The signal's name (`q1`, `tau2`, …): the chart's title and the curve's legend.
    pub name: String,
    /// Its axis label, with the unit (`q1 (°)`).
    pub y_label: String,
    /// The samples.
    pub points: Vec<(f64, f64)>,
}

/// Writes `file`: each of `signals` against time, one chart under the other.
pub fn write_time_plot(file: &Path, title: &str, signals: &[TimeSignal]) -> PlotResult {
    let titles: Vec<String> = signals.iter().map(|s| format!("{title}: {}", s.name)).collect();
    let charts: Vec<Chart<'_>> = signals
        .iter()
        .zip(&titles)
        .zip(PALETTE.iter().cycle())
        .map(|((signal, title), color)| Chart {
            title,
            x_label: "t (s)",
            y_label: &signal.y_label,
            series: vec![series(signal.name.clone(), *color, signal.points.clone())],
        })
        .collect();
    let height = 60 + 280 * u32::try_from(charts.len()).unwrap_or(u32::MAX / 280);
    save_in_style(file, (900, height), &charts, Style::Curves)
}

/// One curve of a Bode plot: `(frequency Hz, magnitude dB, phase °)` per point; measured data
/// are drawn as dots, a model as a line.
pub struct BodeCurve {
    /// The legend's text.
    pub label: String,
    /// The points.
    pub points: Vec<(f64, f64, f64)>,
    /// Measured (dots) rather than a model (a line).
    pub measured: bool,
}

/// Writes `file`: the magnitude (dB) and phase (°) of `curves` against frequency (Hz, log),
/// in the order and colours of the other plots.
pub fn write_bode_plot(file: &Path, title: &str, curves: &[BodeCurve]) -> PlotResult {
    let part = |pick: fn(&(f64, f64, f64)) -> f64| -> Vec<Series> {
        curves
            .iter()
            .zip(PALETTE.iter().cycle())
            .map(|(c, color)| Series {
                label: c.label.clone(),
                points: c.points.iter().map(|p| (p.0, pick(p))).collect(),
                color: *color,
                width: 2,
                mark: if c.measured { Mark::Dots } else { Mark::Line },
            })
            .collect()
    };
    let magnitude_title = format!("{title}: magnitude");
    let phase_title = format!("{title}: phase");
    save_in_style(
        file,
        (900, 800),
        &[
            Chart {
                title: &magnitude_title,
                x_label: "frequency (Hz)",
                y_label: "|G| (dB re 1 rad/s per N m)",
                series: part(|p| p.1),
            },
            Chart { title: &phase_title, x_label: "frequency (Hz)", y_label: "phase (°)", series: part(|p| p.2) },
        ],
        Style::Bode,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::tests::run_along;

    #[test]
    fn a_runs_plots_are_written_and_carry_their_titles_and_legends() {
        let dir = tempfile::tempdir().unwrap();
        let (run, line) = run_along();
        write_run_plots(dir.path(), &line, [115.0, 15.0], std::slice::from_ref(&run)).unwrap();
        for file in ["path.svg", "deviation.svg", "lookahead-speed.svg", "lookahead-torque.svg"] {
            let svg = std::fs::read_to_string(dir.path().join(file)).unwrap();
            assert!(svg.starts_with("<svg"), "{file}");
            assert!(svg.contains("lookahead"), "{file} has no legend for the run");
        }
        let torque = std::fs::read_to_string(dir.path().join("lookahead-torque.svg")).unwrap();
        assert!(torque.contains("joint 1 torque") && torque.contains("joint 2 torque"));
    }

    #[test]
    fn a_time_plot_draws_each_signal_in_its_own_chart() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("time.svg");
        let signal = |name: &str, unit: &str| TimeSignal {
            name: name.into(),
            y_label: format!("{name} ({unit})"),
            points: vec![(0.0, 0.0), (0.5, 1.0), (1.0, -0.5)],
        };
        write_time_plot(&file, "jog.csv", &[signal("q1", "°"), signal("tau1", "N m")]).unwrap();
        let svg = std::fs::read_to_string(&file).unwrap();
        assert!(svg.starts_with("<svg"));
        assert!(svg.contains("jog.csv: q1") && svg.contains("jog.csv: tau1") && svg.contains("tau1 (N m)"), "{svg}");
    }

    #[test]
    fn a_bode_plot_draws_magnitude_and_phase() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("bode.svg");
        let curve = BodeCurve {
            label: "measured".into(),
            points: vec![(2.0, -10.0, -90.0), (20.0, -30.0, -95.0)],
            measured: true,
        };
        write_bode_plot(&file, "Joint 2", &[curve]).unwrap();
        let svg = std::fs::read_to_string(&file).unwrap();
        assert!(svg.contains("Joint 2: magnitude") && svg.contains("Joint 2: phase") && svg.contains("measured"));
    }
}
