//! The live progress of scaractl's and scarad's long commands: a bar (or a spinner where the end is not
//! known) with a line of what the arm does, on standard error. It is drawn only on a
//! terminal and never with `--json`: piped or scripted, scaractl prints only its results.

use crate::protocol::{PathProgress, ProgramStatus, Status};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::time::Duration;

/// Steps of a bar: per mille.
const BAR_STEPS: u64 = 1000;

/// A progress line, hidden where it must not be drawn.
pub struct Live {
    bar: ProgressBar,
}

impl Live {
    /// A bar titled `prefix`, drawn on standard error if it is a terminal and not `json`.
    pub fn bar(prefix: &str, json: bool) -> Live {
        let style = ProgressStyle::with_template("{prefix} [{bar:30}] {percent:>3}% {elapsed:>4} {msg}")
            .expect("a valid template")
            .progress_chars("=> ");
        Live::new(ProgressBar::new(BAR_STEPS).with_style(style), prefix, json)
    }

    /// A spinner titled `prefix`, for a wait whose end is not known.
    pub fn spinner(prefix: &str, json: bool) -> Live {
        let style = ProgressStyle::with_template("{spinner} {prefix} {elapsed:>4} {msg}").expect("a valid template");
        let live = Live::new(ProgressBar::new_spinner().with_style(style), prefix, json);
        live.bar.enable_steady_tick(Duration::from_millis(100));
        live
    }

    fn new(bar: ProgressBar, prefix: &str, json: bool) -> Live {
        // indicatif hides a bar on standard error when it is not a terminal.
        bar.set_draw_target(if json { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr() });
        bar.set_prefix(prefix.to_string());
        Live { bar }
    }

    /// Shows `fraction` (0 to 1) done, and `message`.
    pub fn show(&self, fraction: f64, message: String) {
        self.bar.set_position((fraction.clamp(0.0, 1.0) * BAR_STEPS as f64).round() as u64);
        self.bar.set_message(message);
    }

    /// Shows `message` alone.
    pub fn say(&self, message: String) {
        self.bar.set_message(message);
    }
}

impl Drop for Live {
    /// The line goes when the wait ends: the result is printed after it.
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}

/// A path motion's line: how far along, and the tip's deviation from the path now and at most.
pub fn path_line(p: &PathProgress) -> (f64, String) {
    let fraction = if p.length_m > 0.0 { p.along_m / p.length_m } else { 0.0 };
    let text = format!(
        "{:.0} of {:.0} mm, deviation {:.3} mm (max {:.3} mm)",
        p.along_m * 1e3,
        p.length_m * 1e3,
        p.deviation_m * 1e3,
        p.max_deviation_m * 1e3
    );
    (fraction, text)
}

/// A program's line: its step and source line, and the path motion's line.
pub fn program_line(program: &ProgramStatus, status: &Status) -> (f64, String) {
    let step = format!("step {}/{}, line {}", program.step, program.steps, program.line);
    let within = status.path.map(|p| path_line(&p));
    let fraction_of_step = within.as_ref().map_or(0.0, |(f, _)| *f);
    let fraction = ((program.step as f64 - 1.0) + fraction_of_step) / program.steps.max(1) as f64;
    match within {
        Some((_, path)) => (fraction, format!("{step}: {path}")),
        None => (fraction, step),
    }
}
