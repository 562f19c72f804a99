//! The CAN bus abstraction and its two transports.
//!
//! [`CanBus`] is all the protocol code needs: send one frame, or wait for the next event
//! until an absolute deadline. [`MemoryBus`] is the in-process broadcast bus (unit tests, the
//! no-hardware default, daemon and simulated drives in one process); [`SocketCanBus`] is a
//! Linux SocketCAN interface (`can0`, `vcan0`).

mod fault;
mod memory;
mod socketcan;

use std::time::Instant;

use thiserror::Error;

pub use self::socketcan::SocketCanBus;
pub use fault::{BusFault, BusFaults};
pub use memory::{MemoryBus, MemoryEndpoint};

use crate::frame::Frame;

/// What a receive returns: a data frame or a controller/bus error report.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusEvent {
    /// A data frame from another node.
    Frame(Frame),
    /// An error frame (SocketCAN error class bits, decoded).
    Fault(BusFaults),
}

/// Transport failures. Protocol-level problems are reported elsewhere.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum BusError {
    /// The transmit queue is full (`ENOBUFS`/`EAGAIN` on SocketCAN, a full ring in memory):
    /// the frame was not sent.
    #[error("CAN transmit buffer full, frame {0:?} not sent")]
    TxBufferFull(Frame),
    /// The interface could not be opened or configured.
    #[error("cannot open CAN interface {interface}: {source}")]
    Open {
        /// The interface name.
        interface: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Any other I/O error from the socket.
    #[error("CAN socket I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The other end of an in-memory bus is gone.
    #[error("in-memory CAN bus has no other endpoint")]
    Disconnected,
}

/// A CAN transport. Implementations must not allocate per frame.
///
/// One owner drives an endpoint (`&mut self`); give each thread its own endpoint.
pub trait CanBus {
    /// Queues one frame for transmission without blocking.
    fn send(&mut self, frame: &Frame) -> Result<(), BusError>;

    /// Waits for the next event until `deadline` (absolute, monotonic).
    ///
    /// Returns `Ok(None)` when the deadline passes with nothing received; a deadline in the
    /// past polls once without blocking.
    fn recv_until(&mut self, deadline: Instant) -> Result<Option<BusEvent>, BusError>;

    /// Puts an error report on the bus for the other nodes, as a failing controller's error
    /// frame reaches them (SocketCAN: an error frame, which vcan passes on): fault injection
    /// for simulators and tests.
    fn send_error_report(&mut self, faults: BusFaults) -> Result<(), BusError>;
}

impl<B: CanBus + ?Sized> CanBus for &mut B {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        (**self).send(frame)
    }

    fn recv_until(&mut self, deadline: Instant) -> Result<Option<BusEvent>, BusError> {
        (**self).recv_until(deadline)
    }

    fn send_error_report(&mut self, faults: BusFaults) -> Result<(), BusError> {
        (**self).send_error_report(faults)
    }
}
