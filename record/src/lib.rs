//! What a scarad run leaves, the same for a run through the daemon and one offline: the
//! [`Record`] of every PD period, the [`Run`] with DESIGN.md §3's metrics, the report of a set
//! of runs (a text table, JSON, a CSV time series), and the SVG plots (the paper's Fig. 7–10
//! for paths, sweeps, and the Bode plot of an identification).

mod plots;
mod report;
mod run;

pub use plots::{
    write_bode_plot, write_run_plots, write_sweep_plot, write_time_plot, BodeCurve, PlotResult, TimeSignal,
};
pub use report::{arrival_cell, metrics_json, metrics_table, ratio_cell, write_csv, ReportRow};
pub use run::{Record, Run};
