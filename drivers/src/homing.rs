//! The homing run of one drive while the cycle runs (CiA 402 homing mode): switch the drive to
//! homing mode by SDO, enable it with its brake released, start the homing with controlword bit
//! 4, wait for homing attained or an error, then close the brake, disable it and switch it back
//! to cyclic synchronous torque. A run that fails or is aborted still ends with the drive
//! disabled and back in CST (or says that it could not be switched back).
//!
//! The run moves one cycle at a time ([`Master::poll_homing`]) and uses the service SDO channel
//! for the mode changes; nothing here blocks or allocates.

use std::time::{Duration, Instant};

use thiserror::Error;

use crate::bus::CanBus;
use crate::canopen::NodeId;
use crate::cia402::{
    DriveState, DriveTarget, SdoWrite, Statusword, HOMING_ATTAINED, HOMING_ERROR, HOMING_START, MODES_OF_OPERATION,
    MODE_CST, MODE_HOMING, TARGET_REACHED,
};
use crate::master::{Master, ServiceOwner};
use crate::service_sdo::{ServiceError, ServiceRequest};

/// After the start bit went out, the statusword of this many cycles is still the drive's
/// before it took it (a homing attained earlier is not this run's).
const START_CYCLES: u32 = 3;

/// Why a homing run failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum HomingFailure {
    /// The drive did not take a mode of operation.
    #[error("{node}: writing modes of operation 0x6060 = {mode}: {source}")]
    Mode {
        /// The drive.
        node: NodeId,
        /// The mode.
        mode: i8,
        /// Why.
        source: ServiceError,
    },
    /// The drive did not reach Operation Enabled in homing mode.
    #[error("{node}: did not reach Operation Enabled in homing mode within {0:?}", .timeout)]
    NotEnabled {
        /// The drive.
        node: NodeId,
        /// How long it had.
        timeout: Duration,
    },
    /// The drive reported a homing error (statusword bit 13).
    #[error("{node}: the drive reports a homing error (statusword bit 13)")]
    DriveError {
        /// The drive.
        node: NodeId,
    },
    /// The homing did not end in time.
    #[error("{node}: homing did not end within {timeout:?}")]
    Timeout {
        /// The drive.
        node: NodeId,
        /// How long it had.
        timeout: Duration,
    },
    /// The drive left Operation Enabled while it homed.
    #[error("{node}: the drive left Operation Enabled while it homed")]
    LeftEnabled {
        /// The drive.
        node: NodeId,
    },
    /// The master's user aborted it (a fault, a stop, an e-stop).
    #[error("{node}: homing aborted")]
    Aborted {
        /// The drive.
        node: NodeId,
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Writing 0x6060 = `mode` (sent once the service channel is free).
    SetMode { mode: i8, sent: bool },
    /// Enabling in homing mode, since.
    Enabling { since: Instant },
    /// Operation Enabled, the brake released at `since`: homing starts once it is open.
    Releasing { since: Instant },
    /// Homing start sent, `cycles` ago.
    Homing { cycles: u32 },
    /// The brake closing since `since`, then the drive disabled.
    Finishing { since: Instant },
}

/// One drive's homing run.
#[derive(Clone, Copy, Debug)]
pub(crate) struct HomingRun {
    axis: usize,
    node: NodeId,
    started: Instant,
    timeout: Duration,
    phase: Phase,
    /// Set once the run has failed: it then only brings the drive back to CST, disabled.
    failure: Option<HomingFailure>,
}

fn disabled(status: Option<Statusword>) -> bool {
    use DriveState::*;
    matches!(status.and_then(Statusword::state), Some(SwitchOnDisabled | ReadyToSwitchOn | SwitchedOn | Fault))
}

impl<B: CanBus, const N: usize> Master<B, N> {
    /// Starts homing axis `axis` by its drive's configured method, to end within `timeout`
    /// (the mode changes and the brake's delays included). `false` where the axis has no homing
    /// configured or a run is in progress. The caller keeps the drive's target to the run until
    /// [`Master::poll_homing`] reports its end, and aborts it ([`Master::abort_homing`]) to
    /// stop it. The run ends disabled: enabling for the cycle is the caller's.
    pub fn start_homing(&mut self, axis: usize, timeout: Duration) -> bool {
        let Some(d) = self.drives.get(axis).filter(|d| d.config.homing.is_some()) else { return false };
        if self.homing.is_some() {
            return false;
        }
        let node = d.config.node;
        let phase = Phase::SetMode { mode: MODE_HOMING, sent: false };
        self.homing = Some(HomingRun { axis, node, started: Instant::now(), timeout, phase, failure: None });
        true
    }

    /// The axis being homed, if a run is in progress.
    pub fn homing_axis(&self) -> Option<usize> {
        self.homing.map(|run| run.axis)
    }

    /// Aborts the homing run (a fault, a stop): it closes the brake, disables the drive after
    /// the brake's engage delay (the caller may take the torque off at once: an e-stop) and
    /// ends once the drive is back in CST.
    pub fn abort_homing(&mut self) {
        if let Some(run) = &mut self.homing {
            run.fail(HomingFailure::Aborted { node: run.node });
            self.drives[run.axis].sm.set_operation_bits(0);
        }
    }

    /// Moves the homing run on by this cycle's statusword; once per cycle, after
    /// [`Master::begin_cycle`]. Returns its outcome when it has ended. Does not allocate.
    pub fn poll_homing(&mut self, now: Instant) -> Option<Result<(), HomingFailure>> {
        let mut run = self.homing?;
        let outcome = self.advance_homing(&mut run, now);
        self.homing = if outcome.is_some() { None } else { Some(run) };
        outcome
    }

    fn advance_homing(&mut self, run: &mut HomingRun, now: Instant) -> Option<Result<(), HomingFailure>> {
        let (axis, node) = (run.axis, run.node);
        let status = self.drives[axis].status;
        let release = self.drives[axis].config.brake.map_or(Duration::ZERO, |b| b.release);
        let engage = self.drives[axis].config.brake.map_or(Duration::ZERO, |b| b.engage);
        if run.failure.is_none() && now.duration_since(run.started) > run.timeout {
            run.fail(HomingFailure::Timeout { node, timeout: run.timeout });
        }
        if run.failure.is_some()
            && !matches!(run.phase, Phase::SetMode { mode: MODE_CST, .. } | Phase::Finishing { .. })
        {
            self.drives[axis].sm.set_operation_bits(0);
            self.drives[axis].brake_engaged = true;
            run.phase = Phase::Finishing { since: now };
        }
        match run.phase {
            Phase::SetMode { mode, sent: false } => {
                if self.service_free() {
                    let write = SdoWrite::new(MODES_OF_OPERATION, &mode.to_le_bytes()).expect("1 byte");
                    self.start_service_for(ServiceOwner::Homing, axis, ServiceRequest::Write(write));
                    run.phase = Phase::SetMode { mode, sent: true };
                }
            }
            Phase::SetMode { mode, sent: true } => match self.take_outcome_of(ServiceOwner::Homing)? {
                Err(source) if mode == MODE_HOMING => run.fail(HomingFailure::Mode { node, mode, source }),
                Err(source) => return Some(Err(run.failure.unwrap_or(HomingFailure::Mode { node, mode, source }))),
                Ok(_) if mode == MODE_HOMING => {
                    self.drives[axis].sm.set_target(DriveTarget::Enabled);
                    run.phase = Phase::Enabling { since: now };
                }
                Ok(_) => return Some(run.failure.map_or(Ok(()), Err)),
            },
            Phase::Enabling { since } => {
                if status.and_then(Statusword::state) == Some(DriveState::OperationEnabled) {
                    self.drives[axis].brake_engaged = false;
                    run.phase = Phase::Releasing { since: now };
                } else if now.duration_since(since) > self.enable_timeout {
                    run.fail(HomingFailure::NotEnabled { node, timeout: self.enable_timeout });
                }
            }
            Phase::Releasing { since } => {
                if !enabled(status) {
                    run.fail(HomingFailure::LeftEnabled { node });
                } else if now.duration_since(since) >= release {
                    self.drives[axis].sm.set_operation_bits(HOMING_START);
                    run.phase = Phase::Homing { cycles: 0 };
                }
            }
            Phase::Homing { cycles } => {
                let word = status.map_or(0, |s| s.0);
                if !enabled(status) {
                    run.fail(HomingFailure::LeftEnabled { node });
                } else if cycles >= START_CYCLES && word & HOMING_ERROR != 0 {
                    run.fail(HomingFailure::DriveError { node });
                } else if cycles >= START_CYCLES
                    && word & (HOMING_ATTAINED | TARGET_REACHED) == HOMING_ATTAINED | TARGET_REACHED
                {
                    self.drives[axis].sm.set_operation_bits(0);
                    self.drives[axis].brake_engaged = true;
                    run.phase = Phase::Finishing { since: now };
                } else {
                    run.phase = Phase::Homing { cycles: cycles + 1 };
                }
            }
            Phase::Finishing { since } => {
                if now.duration_since(since) >= engage {
                    self.drives[axis].sm.set_target(DriveTarget::Disabled);
                }
                if disabled(status) && self.drives[axis].sm.target() != DriveTarget::Enabled {
                    run.phase = Phase::SetMode { mode: MODE_CST, sent: false };
                }
            }
        }
        None
    }
}

fn enabled(status: Option<Statusword>) -> bool {
    status.and_then(Statusword::state) == Some(DriveState::OperationEnabled)
}

impl HomingRun {
    // The first failure is the one reported.
    fn fail(&mut self, failure: HomingFailure) {
        self.failure.get_or_insert(failure);
    }
}
