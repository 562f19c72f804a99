//! CiA 402 drive profile: the device state machine, unit scaling and start-up configuration.

pub mod config;
pub mod controlword;
pub mod scaling;
pub mod state;

pub use config::{DriveConfig, RpdoTransmission};
pub use controlword::{Command, DriveTarget, StateMachine};
pub use scaling::{Direction, PositionScale, ScaleError, TorqueScale};
pub use state::{DriveState, Statusword};
