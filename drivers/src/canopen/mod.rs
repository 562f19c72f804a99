//! CANopen CiA 301 services used by the master: NMT, SYNC, heartbeat, EMCY, SDO and PDOs.
//!
//! Every frame type has an `encode` producing a [`Frame`](crate::frame::Frame) and a `decode`
//! that checks the COB-ID and length and never panics, whatever the bus delivers; the drive
//! side (the simulator) uses the same codecs in the other direction.

pub mod cob;
pub mod eds;
pub mod emcy;
pub mod heartbeat;
pub mod nmt;
pub mod pdo;
pub mod sdo;
pub mod sync;

use thiserror::Error;

pub use cob::{Cob, NodeId};

/// Why a received frame could not be decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// The COB-ID is not the one this decoder handles.
    #[error("unexpected COB-ID {0:#05x}")]
    UnexpectedCobId(u16),
    /// The frame length does not match the object's layout.
    #[error("COB-ID {cob_id:#05x}: {got} data bytes, expected {expected}")]
    WrongLength {
        /// The frame's COB-ID.
        cob_id: u16,
        /// What the layout needs.
        expected: u8,
        /// What arrived.
        got: u8,
    },
    /// A field holds a value the protocol does not define.
    #[error("COB-ID {cob_id:#05x}: invalid {field} {value:#x}")]
    InvalidValue {
        /// The frame's COB-ID.
        cob_id: u16,
        /// Which field.
        field: &'static str,
        /// The raw value.
        value: u32,
    },
}

/// Checks that `frame` has exactly `N` data bytes and returns them as an array.
pub(crate) fn exact<const N: usize>(frame: &crate::frame::Frame) -> Result<[u8; N], DecodeError> {
    frame.data().try_into().map_err(|_| DecodeError::WrongLength {
        cob_id: frame.id().raw(),
        expected: N as u8,
        got: frame.len() as u8,
    })
}
