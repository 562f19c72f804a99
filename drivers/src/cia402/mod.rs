//! CiA 402 drive profile: the device state machine, unit scaling and start-up configuration.

mod config;
mod controlword;
mod scaling;
mod state;

pub use config::{
    ConfigError, DriveConfig, MasterHeartbeat, RpdoTransmission, SdoWrite, MODES_OF_OPERATION,
    MODES_OF_OPERATION_DISPLAY, MODE_CST,
};
pub use controlword::{Command, DriveTarget, StateMachine};
pub use scaling::{Direction, PositionScale, ScaleError, TorqueScale};
pub use state::{DriveState, Statusword};
