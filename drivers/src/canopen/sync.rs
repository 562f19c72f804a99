//! The SYNC producer (0x080), with the optional CiA 301 counter.

use super::{Cob, DecodeError};
use crate::frame::Frame;

/// Produces SYNC frames. With a counter, it runs 1..=overflow and wraps to 1 (CiA 301
/// object 0x1019, overflow value 2..=240).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SyncProducer {
    counter: Option<(u8, u8)>, // (next, overflow)
}

impl SyncProducer {
    /// SYNC without a counter (empty frame), the common configuration.
    pub const fn new() -> Self {
        Self { counter: None }
    }

    /// SYNC with a 1-byte counter; `overflow` is clamped into 2..=240.
    pub const fn with_counter(overflow: u8) -> Self {
        let overflow = if overflow < 2 {
            2
        } else if overflow > 240 {
            240
        } else {
            overflow
        };
        Self { counter: Some((1, overflow)) }
    }

    /// The data bytes of its frames: 1 with a counter, 0 without.
    pub const fn data_bytes(&self) -> usize {
        match self.counter {
            Some(_) => 1,
            None => 0,
        }
    }

    /// The next SYNC frame to send.
    pub fn next_frame(&mut self) -> Frame {
        match &mut self.counter {
            None => Frame::with_payload(Cob::Sync.id(), []),
            Some((next, overflow)) => {
                let value = *next;
                *next = if value >= *overflow { 1 } else { value + 1 };
                Frame::with_payload(Cob::Sync.id(), [value])
            }
        }
    }
}

impl Default for SyncProducer {
    fn default() -> Self {
        Self::new()
    }
}

/// Decodes a SYNC frame: `Ok(None)` without counter, `Ok(Some(n))` with one.
pub fn decode_sync(frame: &Frame) -> Result<Option<u8>, DecodeError> {
    if Cob::classify(frame.id()) != Some(Cob::Sync) {
        return Err(DecodeError::UnexpectedCobId(frame.id().raw()));
    }
    match frame.data() {
        [] => Ok(None),
        [n] => Ok(Some(*n)),
        _ => Err(DecodeError::WrongLength { cob_id: frame.id().raw(), expected: 1, got: frame.len() as u8 }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counter_wraps_at_overflow() {
        let mut p = SyncProducer::with_counter(3);
        let seq: Vec<_> = (0..5).map(|_| decode_sync(&p.next_frame()).unwrap()).collect();
        assert_eq!(seq, [Some(1), Some(2), Some(3), Some(1), Some(2)]);
        let f = SyncProducer::new().next_frame();
        assert_eq!((f.id().raw(), f.len()), (0x080, 0));
        assert_eq!(decode_sync(&f), Ok(None));
        assert!(decode_sync(&Frame::from_raw(0x080, &[1, 2]).unwrap()).is_err());
    }
}
