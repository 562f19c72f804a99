//! The crate's own CAN frame: classic CAN 2.0A (11-bit identifier, up to 8 data bytes).
//!
//! Every codec in this crate produces and consumes [`Frame`], so the protocol code never
//! depends on a particular transport.

use thiserror::Error;

/// An 11-bit CAN identifier (0x000..=0x7FF).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CanId(u16);

impl CanId {
    /// The largest standard identifier.
    pub const MAX: u16 = 0x7FF;

    /// Validates an 11-bit identifier.
    pub const fn new(raw: u16) -> Result<Self, FrameError> {
        if raw > Self::MAX {
            Err(FrameError::IdOutOfRange(raw as u32))
        } else {
            Ok(Self(raw))
        }
    }

    /// The raw identifier.
    pub const fn raw(self) -> u16 {
        self.0
    }
}

/// Why a frame could not be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
#[non_exhaustive]
pub enum FrameError {
    /// The identifier does not fit in 11 bits (extended ids are not used on this bus).
    #[error("CAN id {0:#x} is not an 11-bit identifier")]
    IdOutOfRange(u32),
    /// More than 8 data bytes.
    #[error("CAN frame of {0} bytes exceeds the classic CAN maximum of 8")]
    TooLong(usize),
}

/// A classic CAN data frame. `Copy`, 12 bytes: it is moved around by value on the hot path.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: CanId,
    len: u8,
    data: [u8; 8],
}

impl Frame {
    /// Builds a frame from an identifier and up to 8 data bytes.
    pub fn new(id: CanId, data: &[u8]) -> Result<Self, FrameError> {
        if data.len() > 8 {
            return Err(FrameError::TooLong(data.len()));
        }
        let mut buf = [0u8; 8];
        buf[..data.len()].copy_from_slice(data);
        Ok(Self { id, len: data.len() as u8, data: buf })
    }

    /// Builds a frame from a raw identifier, validating it.
    pub fn from_raw(id: u16, data: &[u8]) -> Result<Self, FrameError> {
        Self::new(CanId::new(id)?, data)
    }

    /// Builds a frame from a fixed-size payload; the length is checked at compile time.
    pub(crate) const fn with_payload<const L: usize>(id: CanId, payload: [u8; L]) -> Self {
        const { assert!(L <= 8) };
        let mut data = [0u8; 8];
        let mut i = 0;
        while i < L {
            data[i] = payload[i];
            i += 1;
        }
        Self { id, len: L as u8, data }
    }

    /// The identifier.
    pub const fn id(&self) -> CanId {
        self.id
    }

    /// The data bytes (`len()` of them).
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    /// The number of data bytes (0..=8).
    pub const fn len(&self) -> usize {
        self.len as usize
    }

    /// Whether the frame carries no data (SYNC without counter, for instance).
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl core::fmt::Debug for Frame {
    // candump style (`181#27000000...`), which is what one compares against on a bus.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:03X}#", self.id.raw())?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_id_and_length() {
        assert_eq!(CanId::new(0x800), Err(FrameError::IdOutOfRange(0x800)));
        assert!(CanId::new(0x7FF).is_ok());
        assert_eq!(Frame::from_raw(0x181, &[0; 9]), Err(FrameError::TooLong(9)));
    }

    #[test]
    fn keeps_only_len_bytes() {
        let f = Frame::from_raw(0x181, &[1, 2, 3]).unwrap();
        assert_eq!(f.data(), &[1, 2, 3]);
        assert_eq!(format!("{f:?}"), "181#010203");
    }
}
