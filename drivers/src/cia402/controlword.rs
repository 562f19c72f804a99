//! Controlword 0x6040 commands and the master side of the CiA 402 state machine.

use super::state::{DriveState, Statusword};

/// A CiA 402 device control command (CiA 402 table 28).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Command {
    /// Shutdown (→ Ready to switch on): 0x06.
    Shutdown,
    /// Switch on (→ Switched on): 0x07.
    SwitchOn,
    /// Enable operation (→ Operation enabled): 0x0F.
    EnableOperation,
    /// Disable voltage (→ Switch on disabled, torque off): 0x00.
    DisableVoltage,
    /// Quick stop (→ Quick stop active): 0x02.
    QuickStop,
    /// Disable operation (Operation enabled → Switched on): 0x07.
    DisableOperation,
    /// Fault reset: bit 7. It acts on the *rising edge*, so it must follow a word with bit 7
    /// clear; [`StateMachine`] takes care of that.
    FaultReset,
}

impl Command {
    /// The controlword bits.
    pub const fn bits(self) -> u16 {
        match self {
            Command::Shutdown => 0x0006,
            Command::SwitchOn | Command::DisableOperation => 0x0007,
            Command::EnableOperation => 0x000F,
            Command::DisableVoltage => 0x0000,
            Command::QuickStop => 0x0002,
            Command::FaultReset => 0x0080,
        }
    }
}

/// What the master wants the drive to be doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum DriveTarget {
    /// Torque off: Switch on disabled (via Disable operation when enabled).
    #[default]
    Disabled,
    /// Operation enabled: follow the target torque.
    Enabled,
    /// Quick stop: the drive brakes with its quick-stop ramp, then disables.
    QuickStop,
}

/// Computes, cycle by cycle, the controlword that moves a drive towards its
/// [`DriveTarget`], one CiA 402 transition per cycle.
///
/// A drive in Fault stays there until [`request_fault_reset`](Self::request_fault_reset):
/// resetting is a decision, not a reflex. The reset is sent as a rising edge of bit 7: a word
/// with bit 7 clear, then 0x80.
#[derive(Clone, Copy, Debug, Default)]
pub struct StateMachine {
    target: DriveTarget,
    reset_pending: bool,
    last: u16,
    /// The operation-mode-specific bits (4 to 6, and halt, 8) of Enable operation.
    operation_bits: u16,
}

/// The controlword bits a mode of operation gives its own meaning (CiA 402: 4, 5, 6 and halt, 8;
/// homing start is bit 4).
pub const OPERATION_MODE_BITS: u16 = 0x0170;

const FAULT_RESET_BIT: u16 = 0x0080;

impl StateMachine {
    /// A state machine targeting [`DriveTarget::Disabled`].
    pub const fn new() -> Self {
        Self { target: DriveTarget::Disabled, reset_pending: false, last: 0, operation_bits: 0 }
    }

    /// Sets the operation-mode-specific bits ([`OPERATION_MODE_BITS`]; others are ignored) that
    /// Enable operation carries, e.g. homing start.
    pub fn set_operation_bits(&mut self, bits: u16) {
        self.operation_bits = bits & OPERATION_MODE_BITS;
    }

    /// Sets the target.
    pub fn set_target(&mut self, target: DriveTarget) {
        self.target = target;
    }

    /// The current target.
    pub const fn target(&self) -> DriveTarget {
        self.target
    }

    /// Asks for one fault reset (taken into account while the drive is in Fault).
    pub fn request_fault_reset(&mut self) {
        self.reset_pending = true;
    }

    /// The controlword last returned by [`next`](Self::next).
    pub const fn last_controlword(&self) -> u16 {
        self.last
    }

    /// The controlword for this cycle, given the drive's latest statusword.
    pub fn next(&mut self, status: Statusword) -> u16 {
        let word = match status.state() {
            Some(DriveState::Fault) if self.reset_pending => {
                if self.last & FAULT_RESET_BIT != 0 {
                    // Bit 7 is still high from before: drop it first so the next word is an edge.
                    self.last & !FAULT_RESET_BIT
                } else {
                    self.reset_pending = false;
                    Command::FaultReset.bits()
                }
            }
            state => match self.command_for(state) {
                Command::EnableOperation => Command::EnableOperation.bits() | self.operation_bits,
                command => command.bits(),
            },
        };
        self.last = word;
        word
    }

    fn command_for(&self, state: Option<DriveState>) -> Command {
        use DriveState::*;
        match (self.target, state) {
            // No defined state, initialising, or in a fault: keep everything off.
            (_, None | Some(NotReadyToSwitchOn | FaultReactionActive | Fault)) => Command::DisableVoltage,
            (DriveTarget::QuickStop, _) => Command::QuickStop,
            (DriveTarget::Disabled, Some(OperationEnabled)) => Command::DisableOperation,
            (DriveTarget::Disabled, Some(_)) => Command::DisableVoltage,
            (DriveTarget::Enabled, Some(SwitchOnDisabled)) => Command::Shutdown,
            (DriveTarget::Enabled, Some(ReadyToSwitchOn)) => Command::SwitchOn,
            (DriveTarget::Enabled, Some(SwitchedOn | OperationEnabled)) => Command::EnableOperation,
            // Leaving quick stop goes through Switch on disabled and a fresh bring-up.
            (DriveTarget::Enabled, Some(QuickStopActive)) => Command::DisableVoltage,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use DriveState::*;

    #[test]
    fn the_operation_bits_ride_on_enable_operation_only() {
        let mut sm = StateMachine::new();
        sm.set_target(DriveTarget::Enabled);
        sm.set_operation_bits(0x0010 | 0x8000);
        assert_eq!(sm.next(Statusword::of(OperationEnabled)), 0x001F, "homing start, and nothing outside bits 4-8");
        assert_eq!(sm.next(Statusword::of(ReadyToSwitchOn)), 0x0007, "switch on carries none");
        sm.set_target(DriveTarget::Disabled);
        assert_eq!(sm.next(Statusword::of(OperationEnabled)), 0x0007);
        sm.set_target(DriveTarget::Enabled);
        sm.set_operation_bits(0);
        assert_eq!(sm.next(Statusword::of(OperationEnabled)), 0x000F);
    }

    #[test]
    fn walks_to_operation_enabled_one_transition_per_cycle() {
        let mut sm = StateMachine::new();
        sm.set_target(DriveTarget::Enabled);
        assert_eq!(sm.next(Statusword::of(NotReadyToSwitchOn)), 0x00);
        assert_eq!(sm.next(Statusword::of(SwitchOnDisabled)), 0x06);
        assert_eq!(sm.next(Statusword::of(ReadyToSwitchOn)), 0x07);
        assert_eq!(sm.next(Statusword::of(SwitchedOn)), 0x0F);
        assert_eq!(sm.next(Statusword::of(OperationEnabled)), 0x0F);
        sm.set_target(DriveTarget::Disabled);
        assert_eq!(sm.next(Statusword::of(OperationEnabled)), 0x07);
        assert_eq!(sm.next(Statusword::of(SwitchedOn)), 0x00);
        sm.set_target(DriveTarget::QuickStop);
        assert_eq!(sm.next(Statusword::of(OperationEnabled)), 0x02);
    }

    #[test]
    fn fault_reset_is_a_rising_edge_and_only_on_request() {
        let mut sm = StateMachine::new();
        sm.set_target(DriveTarget::Enabled);
        assert_eq!(sm.next(Statusword::of(Fault)), 0x00, "no reset without a request");
        sm.request_fault_reset();
        assert_eq!(sm.next(Statusword::of(Fault)), 0x80, "bit 7 was low: edge now");
        assert_eq!(sm.next(Statusword::of(Fault)), 0x00, "one reset per request");
        // A word with bit 7 still high (e.g. the previous reset) must be dropped first.
        sm.request_fault_reset();
        sm.last = 0x80;
        assert_eq!(sm.next(Statusword::of(Fault)), 0x00);
        assert_eq!(sm.next(Statusword::of(Fault)), 0x80);
        assert_eq!(sm.next(Statusword::of(SwitchOnDisabled)), 0x06);
    }
}
