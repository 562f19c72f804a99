//! CiA 402 drive profile: the device state machine, unit scaling and start-up configuration.

mod config;
mod controlword;
mod datasheet;
mod homing;
mod scaling;
mod state;

pub use config::{
    ConfigError, DriveConfig, DriveStop, HoldingBrake, MasterHeartbeat, PdoMap, RpdoTransmission, SdoWrite,
    StartupSdos, DEFAULT_QUICK_STOP_DECELERATION_RAD_S2, DIGITAL_OUTPUT_BRAKE, ENCODER_INCREMENTS,
    ENCODER_MOTOR_REVOLUTIONS, MAX_STARTUP_SDOS, MODES_OF_OPERATION, MODES_OF_OPERATION_DISPLAY, MODE_CST,
    RATED_TORQUE,
};
pub use controlword::{Command, DriveTarget, StateMachine, OPERATION_MODE_BITS};
pub use datasheet::{
    encoder_resolution_is_the_drives, DatasheetError, Identity, DEVICE_TYPE, PRODUCT_CODE, PROFILE_402,
    REVISION_NUMBER, VENDOR_ID,
};
pub use homing::{
    Homing, HomingSpec, HOME_OFFSET, HOMING_ACCELERATION, HOMING_ATTAINED, HOMING_ERROR, HOMING_METHOD, HOMING_SPEEDS,
    HOMING_START, MODE_HOMING, TARGET_REACHED,
};
pub use scaling::{Direction, PositionScale, ScaleError, TorqueScale, MAX_GEAR_RATIO};
pub use state::{DriveState, Statusword};
