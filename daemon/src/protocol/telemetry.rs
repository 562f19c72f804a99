//! What the control thread reports of each cycle: the arm's state, its latched fault and the
//! cycle's telemetry record, as the status document carries them.

use scarad_control::{Mode, MotionKind};
use scarad_drivers::canopen::emcy::describe_error_code;
use scarad_drivers::cia402::DriveState;
use serde::{Deserialize, Serialize};
use std::fmt;

/// The arm's state, as a person reasons about it. On the wire (and in recordings), its
/// [`name`](ArmState::name).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ArmState {
    /// Drives disabled, no torque.
    Disabled,
    /// Bringing the drives to Operation Enabled.
    Enabling,
    /// Holding position under the DOB/PD.
    Holding,
    /// Following a move, line or path.
    Moving,
    /// Jogging.
    Jogging,
    /// A controlled stop.
    Stopping,
    /// The holding brakes closing with the torque on; the torque goes off next.
    Disabling,
    /// The drives homing their joints (`home`), one after the other.
    Homing,
    /// A fault, latched until `reset`: its reaction ([`Fault::category`]) stops the arm.
    Fault,
    /// Emergency stop: torque off, latched until `reset`.
    EStop,
}

impl ArmState {
    /// The state's name on the wire: `disabled`, `holding`, `e-stop`, …
    pub fn name(self) -> &'static str {
        match self {
            ArmState::Disabled => "disabled",
            ArmState::Enabling => "enabling",
            ArmState::Holding => "holding",
            ArmState::Moving => "moving",
            ArmState::Jogging => "jogging",
            ArmState::Stopping => "stopping",
            ArmState::Disabling => "disabling",
            ArmState::Homing => "homing",
            ArmState::Fault => "fault",
            ArmState::EStop => "e-stop",
        }
    }
}

impl fmt::Display for ArmState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.name())
    }
}

/// Why the arm faulted.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Fault {
    /// A drive reported a fault (EMCY or its statusword).
    DriveFault {
        /// Node id.
        node: u8,
        /// EMCY error code (0 when only the statusword said so).
        code: u16,
    },
    /// A drive's heartbeat stopped.
    DriveLost {
        /// Node id.
        node: u8,
    },
    /// A drive's TPDOs were missing for several cycles in a row.
    MissingTpdo {
        /// Node id.
        node: u8,
        /// Consecutive cycles.
        cycles: u32,
    },
    /// The CAN controller went bus-off.
    BusOff,
    /// The CAN controller went error-passive (when configured as a fault).
    ErrorPassive,
    /// The bus refused to send.
    BusSend,
    /// A joint lagged its setpoint by more than the limit.
    FollowingError {
        /// Joint 1 or 2.
        joint: u8,
        /// The error (rad).
        error_rad: f64,
    },
    /// A joint reached its soft limit.
    SoftLimit {
        /// Joint 1 or 2.
        joint: u8,
        /// Its position (rad).
        position_rad: f64,
    },
    /// The drives did not reach Operation Enabled in time.
    EnableTimeout,
    /// A motion was not in position `limits.settle_timeout_s` after its planned end.
    NotSettled,
    /// The daemon's main thread stopped taking the telemetry (it hangs, or is starved).
    TelemetryLost,
    /// The path's braking could not be re-planned for the arm as identified.
    Planner,
    /// A motion's reference left the reachable, non-singular region (its validation missed
    /// it): the setpoint stopped dead.
    Unreachable,
    /// A drive's homing failed; the run left the drive disabled.
    Homing {
        /// Node id.
        node: u8,
        /// How it failed.
        error: HomingError,
    },
}

/// How a homing failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum HomingError {
    /// The drive did not take homing mode.
    Mode,
    /// It did not enable in homing mode.
    NotEnabled,
    /// It reported a homing error.
    DriveError,
    /// The homing did not end in time.
    Timeout,
    /// The drive left Operation Enabled while homing.
    LeftEnabled,
    /// The joint travelled further than its whole soft-limit range while searching.
    Travel,
}

impl HomingError {
    /// The kind of a homing run's failure.
    pub fn of(failure: &scarad_drivers::HomingFailure) -> HomingError {
        use scarad_drivers::HomingFailure as F;
        match failure {
            F::Mode { .. } => HomingError::Mode,
            F::NotEnabled { .. } => HomingError::NotEnabled,
            F::DriveError { .. } => HomingError::DriveError,
            F::Timeout { .. } => HomingError::Timeout,
            F::LeftEnabled { .. } | F::Aborted { .. } => HomingError::LeftEnabled,
        }
    }
}

impl fmt::Display for HomingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            HomingError::Mode => "it did not take homing mode (0x6060 = 6)",
            HomingError::NotEnabled => "it did not enable in homing mode",
            HomingError::DriveError => "the drive reports a homing error (statusword bit 13)",
            HomingError::Timeout => "it did not end within drives.homing timeout_s",
            HomingError::LeftEnabled => "the drive left Operation Enabled",
            HomingError::Travel => "the joint travelled further than its soft-limit range while searching",
        })
    }
}

/// A stop category of IEC 60204-1 §9.2.2: how a fault stops the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StopCategory {
    /// Stopping by removing power at once: torque off, brakes closed.
    #[serde(rename = "0")]
    Zero,
    /// A controlled stop with power available to the drives, then power removed (or held).
    #[serde(rename = "1")]
    One,
}

impl Fault {
    /// The stop this fault calls for: category 0 where the drives may no longer take the
    /// controller's torque (or their feedback is gone), category 1 where they still do.
    pub fn category(&self) -> StopCategory {
        match self {
            Fault::DriveFault { .. }
            | Fault::DriveLost { .. }
            | Fault::MissingTpdo { .. }
            | Fault::BusOff
            | Fault::ErrorPassive
            | Fault::BusSend
            | Fault::EnableTimeout
            | Fault::Homing { .. } => StopCategory::Zero,
            Fault::FollowingError { .. }
            | Fault::SoftLimit { .. }
            | Fault::NotSettled
            | Fault::TelemetryLost
            | Fault::Planner
            | Fault::Unreachable => StopCategory::One,
        }
    }

    /// Whether a path's controlled stop brakes along the path: where the arm still follows it.
    /// Off it (a following error, a motion that does not settle) each joint brakes from where
    /// it is.
    pub fn stops_along_path(&self) -> bool {
        !matches!(self, Fault::FollowingError { .. } | Fault::NotSettled | Fault::Unreachable)
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Fault::DriveFault { node, code: 0 } => {
                write!(f, "drive {node} fault: it left Operation Enabled by itself (no EMCY)")
            }
            Fault::DriveFault { node, code } => {
                write!(f, "drive {node} fault: EMCY {code:#06x} {}", describe_error_code(code))
            }
            Fault::DriveLost { node } => write!(f, "drive {node} lost: no heartbeat"),
            Fault::MissingTpdo { node, cycles } => write!(f, "drive {node}: TPDO missing for {cycles} cycles"),
            Fault::BusOff => write!(f, "CAN bus-off"),
            Fault::ErrorPassive => write!(f, "CAN error-passive"),
            Fault::BusSend => write!(f, "CAN send failed"),
            Fault::FollowingError { joint, error_rad } => {
                write!(f, "joint {joint} following error {:.2}° over the limit", error_rad.to_degrees())
            }
            Fault::SoftLimit { joint, position_rad } => {
                write!(f, "joint {joint} at its soft limit ({:.2}°)", position_rad.to_degrees())
            }
            Fault::EnableTimeout => write!(f, "the drives did not enable in time"),
            Fault::NotSettled => write!(f, "the motion did not settle in time after its planned end"),
            Fault::TelemetryLost => write!(f, "the daemon stopped taking the control thread's telemetry"),
            Fault::Planner => write!(f, "the path's braking could not be re-planned"),
            Fault::Unreachable => write!(f, "the motion's reference left the reachable workspace"),
            Fault::Homing { node, error } => write!(f, "drive {node} homing failed: {error}"),
        }
    }
}

/// One cycle, as the control thread saw it: the record it queues, and the `telemetry` of the
/// status document.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct Telemetry {
    /// Cycle number since start.
    pub cycle: u64,
    /// Cycle number × period (s).
    pub t_s: f64,
    /// State after this cycle.
    pub state: ArmState,
    /// The latched fault.
    pub fault: Option<Fault>,
    /// The stop category of the reaction in force, from a fault or an e-stop until `reset`.
    pub stop_category: Option<StopCategory>,
    /// Controller mode.
    pub mode: Mode,
    /// What the controller follows.
    pub motion: MotionKind,
    /// Measured joint positions: the encoders' readings (rad).
    pub q_rad: [f64; 2],
    /// The controller's estimate of the joint positions (rad).
    #[serde(default)]
    pub q_est_rad: [f64; 2],
    /// The controller's estimate of the joint velocities (rad/s).
    pub qd_rad_s: [f64; 2],
    /// Joints holding still inside their window around a setpoint at rest.
    #[serde(default)]
    pub holding: [bool; 2],
    /// Commanded torque (N m).
    pub torque_nm: [f64; 2],
    /// DOB estimate (N m).
    pub disturbance_nm: [f64; 2],
    /// Joint setpoint (rad).
    pub setpoint_rad: [f64; 2],
    /// Nominal reference p_r (m).
    pub reference_m: [f64; 2],
    /// Modified reference p_m (m).
    pub modified_m: [f64; 2],
    /// Modified reference speed |ṗ_m| (m/s).
    pub modified_speed_m_s: f64,
    /// Nominal reference speed |ṗ_r| (m/s).
    pub reference_speed_m_s: f64,
    /// Modified reference acceleration p̈_m (m/s²).
    pub modified_accel_m_s2: [f64; 2],
    /// Tip position from the encoders (m).
    pub tip_m: [f64; 2],
    /// Modifier α.
    pub alpha: f64,
    /// Modifier limiting.
    pub saturated: bool,
    /// Joints at the torque limit.
    pub at_limit: [bool; 2],
    /// An identification ended this cycle because its joint neared a limit.
    pub guard_stop: bool,
    /// CiA 402 state of each drive (`None`: no TPDO this cycle).
    pub drive_state: [Option<DriveState>; 2],
    /// Each encoder's position 0x6064 as the drive sent it (counts; `None`: no TPDO this cycle).
    pub position_counts: [Option<i32>; 2],
    /// Each joint's velocity as its drive measures it, 0x606C in TPDO2 (rad/s; `None` without
    /// `drives.velocity_tpdo` or its TPDO this cycle).
    pub drive_velocity_rad_s: [Option<f64>; 2],
    /// Each joint homed by its drive: whether it is homed (`None`: it needs no homing).
    pub homed: [Option<bool>; 2],
    /// TPDO missing this cycle.
    pub missing: [bool; 2],
    /// Each joint's holding brake as commanded: closed (`true`), open, or none (`None`).
    pub brake_engaged: [Option<bool>; 2],
    /// Wake-up latency: how late the cycle started after its deadline (µs).
    pub latency_us: f64,
    /// Time from the wake-up to the RPDOs sent (µs), the wait for the TPDOs included.
    pub compute_us: f64,
    /// Of `compute_us`, the wait after the SYNC for the drives' TPDOs (µs).
    pub tpdo_wait_us: f64,
    /// Worst-case bits of the frames the master sent and received since the loop started.
    pub bus_bits: u64,
    /// The cycle overran its period.
    pub overrun: bool,
    /// Telemetry records lost so far because the queue was full.
    pub telemetry_drops: u64,
    /// `lookahead`: the tip mass identified so far on the current path (kg).
    pub identified_tip_mass_kg: Option<f64>,
    /// `lookahead`: the joints' inertial coupling `M₁₂` identified so far on the current path
    /// (kg m²).
    pub identified_coupling_kgm2: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    const STATES: [ArmState; 9] = [
        ArmState::Disabled,
        ArmState::Enabling,
        ArmState::Holding,
        ArmState::Moving,
        ArmState::Jogging,
        ArmState::Stopping,
        ArmState::Disabling,
        ArmState::Fault,
        ArmState::EStop,
    ];

    #[test]
    fn a_states_name_is_its_wire_form_and_reads_back() {
        for state in STATES {
            let wire = serde_json::to_value(state).unwrap();
            assert_eq!(wire, serde_json::json!(state.name()));
            assert_eq!(state.to_string(), state.name());
            assert_eq!(serde_json::from_value::<ArmState>(wire).unwrap(), state);
        }
        assert!(serde_json::from_str::<ArmState>("\"EStop\"").is_err(), "only the wire names read");
    }

    #[test]
    fn every_fault_names_its_stop_category() {
        use Fault::*;
        let faults = [
            (DriveFault { node: 1, code: 0x2310 }, StopCategory::Zero),
            (DriveLost { node: 1 }, StopCategory::Zero),
            (MissingTpdo { node: 2, cycles: 3 }, StopCategory::Zero),
            (BusOff, StopCategory::Zero),
            (ErrorPassive, StopCategory::Zero),
            (BusSend, StopCategory::Zero),
            (EnableTimeout, StopCategory::Zero),
            (FollowingError { joint: 1, error_rad: 0.6 }, StopCategory::One),
            (SoftLimit { joint: 2, position_rad: 2.7 }, StopCategory::One),
            (NotSettled, StopCategory::One),
            (TelemetryLost, StopCategory::One),
            (Planner, StopCategory::One),
            (Unreachable, StopCategory::One),
        ];
        for (fault, category) in faults {
            assert_eq!(fault.category(), category, "{fault}");
        }
        assert_eq!(serde_json::to_value(StopCategory::One).unwrap(), serde_json::json!("1"));
    }
}
