//! Statusword 0x6041 and the device state it encodes (CiA 402 §6.2).

use serde::{Deserialize, Serialize};

/// The statusword 0x6041.
///
/// ```
/// use scarad_drivers::cia402::{DriveState, Statusword};
/// // 0x0637: operation enabled, voltage enabled, remote, target reached.
/// let word = Statusword(0x0637);
/// assert_eq!(word.state(), Some(DriveState::OperationEnabled));
/// assert!(word.voltage_enabled() && word.remote() && !word.fault());
/// // 0x0008: a fault, torque off.
/// assert_eq!(Statusword(0x0008).state(), Some(DriveState::Fault));
/// // Bits 0–3 set with quick stop (bit 5) clear and switch-on-disabled (bit 6) set is no state.
/// assert_eq!(Statusword(0x004F).state(), None);
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Statusword(pub u16);

/// A CiA 402 power drive system state. Its serde form is its [`name`](DriveState::name), as
/// the daemon's telemetry carries it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DriveState {
    /// Not ready to switch on: the drive is initialising (brake applied, no power).
    NotReadyToSwitchOn,
    /// Switch on disabled: initialised, high voltage may be on, no torque.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on: power stage ready, no torque.
    SwitchedOn,
    /// Operation enabled: the drive follows the target torque.
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault: torque off, waiting for a fault reset.
    Fault,
}

impl DriveState {
    /// A short kebab-case name (`operation-enabled`), for status displays and telemetry.
    pub const fn name(self) -> &'static str {
        match self {
            DriveState::NotReadyToSwitchOn => "not-ready-to-switch-on",
            DriveState::SwitchOnDisabled => "switch-on-disabled",
            DriveState::ReadyToSwitchOn => "ready-to-switch-on",
            DriveState::SwitchedOn => "switched-on",
            DriveState::OperationEnabled => "operation-enabled",
            DriveState::QuickStopActive => "quick-stop-active",
            DriveState::FaultReactionActive => "fault-reaction-active",
            DriveState::Fault => "fault",
        }
    }
}

impl Statusword {
    const READY_TO_SWITCH_ON: u16 = 1 << 0;
    const SWITCHED_ON: u16 = 1 << 1;
    const OPERATION_ENABLED: u16 = 1 << 2;
    const FAULT: u16 = 1 << 3;
    const VOLTAGE_ENABLED: u16 = 1 << 4;
    const QUICK_STOP: u16 = 1 << 5;
    const SWITCH_ON_DISABLED: u16 = 1 << 6;
    const WARNING: u16 = 1 << 7;
    const REMOTE: u16 = 1 << 9;
    const TARGET_REACHED: u16 = 1 << 10;
    const INTERNAL_LIMIT: u16 = 1 << 11;

    /// Decodes the device state from bits 0–3, 5 and 6; `None` for patterns CiA 402 does not
    /// define.
    pub const fn state(self) -> Option<DriveState> {
        let s = self.0;
        // Patterns of CiA 402 table 30: (mask, value).
        if s & 0x4F == 0x00 {
            Some(DriveState::NotReadyToSwitchOn)
        } else if s & 0x4F == 0x40 {
            Some(DriveState::SwitchOnDisabled)
        } else if s & 0x6F == 0x21 {
            Some(DriveState::ReadyToSwitchOn)
        } else if s & 0x6F == 0x23 {
            Some(DriveState::SwitchedOn)
        } else if s & 0x6F == 0x27 {
            Some(DriveState::OperationEnabled)
        } else if s & 0x6F == 0x07 {
            Some(DriveState::QuickStopActive)
        } else if s & 0x4F == 0x0F {
            Some(DriveState::FaultReactionActive)
        } else if s & 0x4F == 0x08 {
            Some(DriveState::Fault)
        } else {
            None
        }
    }

    /// Bit 3: a fault is present.
    pub const fn fault(self) -> bool {
        self.0 & Self::FAULT != 0
    }

    /// Bit 4: high voltage is applied to the power stage.
    pub const fn voltage_enabled(self) -> bool {
        self.0 & Self::VOLTAGE_ENABLED != 0
    }

    /// Bit 7: a warning is present (the drive keeps running).
    pub const fn warning(self) -> bool {
        self.0 & Self::WARNING != 0
    }

    /// Bit 9: the drive accepts commands over the bus (not under local control).
    pub const fn remote(self) -> bool {
        self.0 & Self::REMOTE != 0
    }

    /// Bit 10: target reached (mode-specific).
    pub const fn target_reached(self) -> bool {
        self.0 & Self::TARGET_REACHED != 0
    }

    /// Bit 11: an internal limit (e.g. torque clip) is active.
    pub const fn internal_limit(self) -> bool {
        self.0 & Self::INTERNAL_LIMIT != 0
    }

    /// The canonical statusword of a state (for drive simulators): voltage and remote set.
    pub const fn of(state: DriveState) -> Self {
        let bits = match state {
            DriveState::NotReadyToSwitchOn => 0,
            DriveState::SwitchOnDisabled => Self::SWITCH_ON_DISABLED,
            DriveState::ReadyToSwitchOn => Self::QUICK_STOP | Self::READY_TO_SWITCH_ON,
            DriveState::SwitchedOn => Self::QUICK_STOP | Self::SWITCHED_ON | Self::READY_TO_SWITCH_ON,
            DriveState::OperationEnabled => {
                Self::QUICK_STOP | Self::OPERATION_ENABLED | Self::SWITCHED_ON | Self::READY_TO_SWITCH_ON
            }
            DriveState::QuickStopActive => Self::OPERATION_ENABLED | Self::SWITCHED_ON | Self::READY_TO_SWITCH_ON,
            DriveState::FaultReactionActive => {
                Self::FAULT | Self::OPERATION_ENABLED | Self::SWITCHED_ON | Self::READY_TO_SWITCH_ON
            }
            DriveState::Fault => Self::FAULT,
        };
        let voltage = match state {
            DriveState::NotReadyToSwitchOn => 0,
            _ => Self::VOLTAGE_ENABLED,
        };
        Self(bits | voltage | Self::REMOTE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_every_state_from_its_canonical_word_and_typical_drive_words() {
        use DriveState::*;
        for s in [
            NotReadyToSwitchOn,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            QuickStopActive,
            FaultReactionActive,
            Fault,
        ] {
            assert_eq!(Statusword::of(s).state(), Some(s), "{s:?}");
        }
        // Words seen on real drives (manufacturer bits set).
        assert_eq!(Statusword(0x0250).state(), Some(SwitchOnDisabled));
        assert_eq!(Statusword(0x0231).state(), Some(ReadyToSwitchOn));
        assert_eq!(Statusword(0x0233).state(), Some(SwitchedOn));
        assert_eq!(Statusword(0x1637).state(), Some(OperationEnabled));
        assert_eq!(Statusword(0x0218).state(), Some(Fault));
        // Switched-on bits with "switch on disabled" set is undefined.
        assert_eq!(Statusword(0x0063).state(), None);
        assert!(Statusword(0x0218).fault() && Statusword(0x0218).remote());
    }
}
