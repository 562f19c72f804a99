//! What crosses the wait-free queues between the real-time control thread and the rest of
//! the daemon: commands in, replies and per-cycle telemetry out. Everything is `Copy` and
//! fixed-size, so pushing and popping never allocates.

// What the control thread reports is what the status document carries, so its records are
// the protocol's types; they cross the queues as they are.
pub use crate::protocol::{ArmState, Fault, HomingError, StopCategory, Telemetry};
use scarad_control::{JointVector, Mode, Motion};
use scarad_drivers::service_sdo::{ServiceOutcome, ServiceRequest};
use serde::Serialize;
use std::fmt;
use std::time::Instant;

/// A command for the control thread. Motions are validated before they are sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Enable the drives and hold.
    Enable,
    /// Disable the drives (torque off).
    Disable,
    /// Start a validated motion from Holding.
    Start(Motion),
    /// Start or renew a continuous jog; it decelerates to rest when `lease_until` passes.
    Jog {
        /// The jog (space, target velocity, ramp).
        motion: Motion,
        /// When the lease lapses.
        lease_until: Instant,
        /// A recovery jog: the only motion allowed while a joint is outside its soft limits.
        recover: bool,
    },
    /// A controlled stop.
    Stop,
    /// Emergency stop: torque off, latched.
    EStop,
    /// Clear a latched fault or e-stop (to Disabled).
    Reset,
    /// Switch the controller mode (only while Disabled or Holding).
    SetMode(Mode),
    /// Home the joints homed by their drives, one after the other (from Disabled).
    Home,
    /// A service SDO transfer on one drive (`scaractl sdo`), answered when it ends.
    Sdo {
        /// The drive's axis (0 or 1).
        axis: usize,
        /// The read or write.
        request: ServiceRequest,
        /// A write that could move the arm: refused unless every drive's power stage is off.
        moves_the_arm: bool,
    },
}

/// Why the control thread refused a command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Refusal {
    /// The command needs another state.
    WrongState {
        /// The state now.
        state: ArmState,
        /// What it needs.
        needs: &'static str,
    },
    /// A fault or e-stop is latched.
    Latched {
        /// The state (fault or e-stop).
        state: ArmState,
    },
    /// The command cannot be carried out as given; why.
    Unsupported(&'static str),
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Refusal::WrongState { state, needs } => write!(f, "the arm is {state}; this needs {needs}"),
            Refusal::Latched { state } => write!(f, "the arm is in {state}, latched: `reset` first"),
            Refusal::Unsupported(why) => f.write_str(why),
        }
    }
}

/// A command with the id its reply carries.
#[derive(Debug, Clone, Copy)]
pub struct Request {
    /// Matches the reply.
    pub id: u64,
    /// What to do.
    pub command: Command,
}

/// The control thread's answer to a [`Request`].
#[derive(Debug, Clone, Copy)]
pub struct Reply {
    /// The request's id.
    pub id: u64,
    /// The first cycle whose telemetry shows the command's effect.
    pub cycle: u64,
    /// Accepted, or why not.
    pub result: Result<(), Refusal>,
    /// A [`Command::Sdo`]'s outcome (its reply comes when the transfer has ended).
    pub service: Option<ServiceOutcome>,
}

/// Convert a joint vector to an array for telemetry.
pub fn pair(v: &JointVector<2>) -> [f64; 2] {
    [v[0], v[1]]
}
