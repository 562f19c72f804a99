//! The validated TOML files of scarad. Every error names the file and the key: unknown keys,
//! missing keys and wrong types come from serde (`deny_unknown_fields`), unusable values from
//! the type's own [`Validated::validate`].
//!
//! - [`load`] and [`parse`] read any [`Validated`] file; [`FileError`] says what is wrong.
//! - [`ControllerSection`] is the one `[controller]` section, the same in scarad's
//!   configuration and in a scenario, and maps to the controller's own configuration.
//! - [`Scenario`] is an offline experiment's file: the true arm, the encoders, the path and
//!   its profile, the controller, the rates and the run.

mod checks;
mod controller;
mod file;
mod gcode;
mod path_file;
mod scenario;

pub use checks::{check, in_range, non_negative, positive, positive_at_most};
pub use controller::{ControllerSection, Rates};
pub use file::{load, parse, BadKey, FileError, Validated};
pub use gcode::{
    GcodeError, GcodeProblem, Motion, Piece, Program, ProgramStep, ARC_RADIUS_TOLERANCE_MM, DEFAULT_BLEND_TOLERANCE_MM,
    MAX_NUMBER,
};
pub use path_file::PathFile;
pub use scenario::{AmplifierSection, ArmSection, EncoderSection, ProfileSection, RatesSection, RunSection, Scenario};
