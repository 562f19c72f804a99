//! The process data objects of DESIGN.md §4 (little-endian, as CANopen maps them).
//!
//! | PDO | COB-ID | bytes |
//! |---|---|---|
//! | TPDO1 | 0x180 + node | statusword 0x6041 u16, position actual 0x6064 i32, torque actual 0x6077 i16 |
//! | RPDO1 | 0x200 + node | controlword 0x6040 u16, target torque 0x6071 i16, with a holding brake also digital outputs 0x60FE:01 u32 |
//! | TPDO2 | 0x280 + node | velocity actual 0x606C i32 |

use super::sdo::ObjectAddr;
use super::{exact, Cob, DecodeError, NodeId};
use crate::frame::Frame;

/// COB-ID entry (0x1400…:01, 0x1800…:01) bit 31: the PDO is not valid, as while it is remapped.
pub const PDO_INVALID: u32 = 1 << 31;

/// A PDO mapping entry (0x1600…, 0x1A00… sub-indices 1…) as CiA 301 packs it:
/// `index << 16 | sub << 8 | length in bits`.
pub const fn mapping_entry(index: u16, sub: u8, bits: u8) -> u32 {
    (index as u32) << 16 | (sub as u32) << 8 | bits as u32
}

/// The object a mapping entry maps, and its length in bits.
pub const fn mapped_object(entry: u32) -> (ObjectAddr, u32) {
    (ObjectAddr::new((entry >> 16) as u16, (entry >> 8) as u8), entry & 0xFF)
}

/// TPDO1, drive → master, sent on every SYNC.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Tpdo1 {
    /// Statusword 0x6041.
    pub statusword: u16,
    /// Position actual value 0x6064, encoder counts.
    pub position: i32,
    /// Torque actual value 0x6077, ‰ of rated torque.
    pub torque: i16,
}

/// RPDO1, master → drive: 4 bytes, or 8 where the digital outputs are mapped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Rpdo1 {
    /// Controlword 0x6040.
    pub controlword: u16,
    /// Target torque 0x6071, ‰ of rated torque.
    pub target_torque: i16,
    /// Digital outputs 0x60FE:01 (bit 0: set brake), mapped for a drive with a holding brake.
    pub digital_outputs: Option<u32>,
}

/// TPDO2 (optional), drive → master.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Tpdo2 {
    /// Velocity actual value 0x606C, encoder counts per second.
    pub velocity: i32,
}

// Checks the COB-ID kind and exact length, returning the sender node and payload.
fn payload<const L: usize>(
    frame: &Frame,
    node_of: fn(Cob) -> Option<NodeId>,
) -> Result<(NodeId, [u8; L]), DecodeError> {
    let node = Cob::classify(frame.id()).and_then(node_of).ok_or(DecodeError::UnexpectedCobId(frame.id().raw()))?;
    Ok((node, exact::<L>(frame)?))
}

impl Tpdo1 {
    /// The frame `node` sends.
    pub fn encode(&self, node: NodeId) -> Frame {
        let [s0, s1] = self.statusword.to_le_bytes();
        let [p0, p1, p2, p3] = self.position.to_le_bytes();
        let [t0, t1] = self.torque.to_le_bytes();
        Frame::with_payload(Cob::Tpdo1(node).id(), [s0, s1, p0, p1, p2, p3, t0, t1])
    }

    /// Decodes a TPDO1 frame (exactly 8 bytes).
    pub fn decode(frame: &Frame) -> Result<(NodeId, Self), DecodeError> {
        let (node, d) = payload::<8>(frame, |c| match c {
            Cob::Tpdo1(n) => Some(n),
            _ => None,
        })?;
        Ok((
            node,
            Self {
                statusword: u16::from_le_bytes([d[0], d[1]]),
                position: i32::from_le_bytes([d[2], d[3], d[4], d[5]]),
                torque: i16::from_le_bytes([d[6], d[7]]),
            },
        ))
    }
}

impl Rpdo1 {
    /// The frame the master sends to `node`.
    pub fn encode(&self, node: NodeId) -> Frame {
        let [c0, c1] = self.controlword.to_le_bytes();
        let [t0, t1] = self.target_torque.to_le_bytes();
        let id = Cob::Rpdo1(node).id();
        match self.digital_outputs {
            None => Frame::with_payload(id, [c0, c1, t0, t1]),
            Some(outputs) => {
                let [o0, o1, o2, o3] = outputs.to_le_bytes();
                Frame::with_payload(id, [c0, c1, t0, t1, o0, o1, o2, o3])
            }
        }
    }

    /// Decodes an RPDO1 frame: exactly 4 bytes, or 8 with the digital outputs.
    pub fn decode(frame: &Frame) -> Result<(NodeId, Self), DecodeError> {
        let rpdo1 = |c| match c {
            Cob::Rpdo1(n) => Some(n),
            _ => None,
        };
        let (node, digital_outputs) = if frame.len() > 4 {
            let (node, d) = payload::<8>(frame, rpdo1)?;
            (node, Some(u32::from_le_bytes([d[4], d[5], d[6], d[7]])))
        } else {
            (payload::<4>(frame, rpdo1)?.0, None)
        };
        // Both layouts begin with the controlword and the target torque.
        let d = frame.data();
        let controlword = u16::from_le_bytes([d[0], d[1]]);
        Ok((node, Self { controlword, target_torque: i16::from_le_bytes([d[2], d[3]]), digital_outputs }))
    }
}

impl Tpdo2 {
    /// The frame `node` sends.
    pub fn encode(&self, node: NodeId) -> Frame {
        Frame::with_payload(Cob::Tpdo2(node).id(), self.velocity.to_le_bytes())
    }

    /// Decodes a TPDO2 frame (exactly 4 bytes).
    pub fn decode(frame: &Frame) -> Result<(NodeId, Self), DecodeError> {
        let (node, d) = payload::<4>(frame, |c| match c {
            Cob::Tpdo2(n) => Some(n),
            _ => None,
        })?;
        Ok((node, Self { velocity: i32::from_le_bytes(d) }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tpdo1_layout_is_little_endian_per_design() {
        let n1 = NodeId::new(1).unwrap();
        let t = Tpdo1 { statusword: 0x1237, position: -2, torque: 0x0102 };
        let f = t.encode(n1);
        assert_eq!(f.id().raw(), 0x181);
        assert_eq!(f.data(), &[0x37, 0x12, 0xFE, 0xFF, 0xFF, 0xFF, 0x02, 0x01]);
        assert_eq!(Tpdo1::decode(&f), Ok((n1, t)));
    }

    #[test]
    fn rpdo1_carries_the_digital_outputs_only_when_mapped() {
        let n2 = NodeId::new(2).unwrap();
        let r = Rpdo1 { controlword: 0x0F, target_torque: -100, digital_outputs: Some(0x0100_0001) };
        let f = r.encode(n2);
        assert_eq!(f.data(), &[0x0F, 0x00, 0x9C, 0xFF, 0x01, 0x00, 0x00, 0x01]);
        assert_eq!(Rpdo1::decode(&f), Ok((n2, r)));
        let short = Rpdo1 { digital_outputs: None, ..r };
        assert_eq!(Rpdo1::decode(&short.encode(n2)), Ok((n2, short)));
        for len in [2, 5, 7] {
            let f = Frame::from_raw(0x202, &[0; 8][..len]).unwrap();
            assert!(matches!(Rpdo1::decode(&f), Err(DecodeError::WrongLength { .. })), "{len} bytes");
        }
    }

    #[test]
    fn rejects_wrong_cob_and_length() {
        let r = Rpdo1 { controlword: 0x0F, target_torque: -100, digital_outputs: None }.encode(NodeId::new(2).unwrap());
        assert_eq!(r.data(), &[0x0F, 0x00, 0x9C, 0xFF]);
        assert_eq!(Tpdo1::decode(&r), Err(DecodeError::UnexpectedCobId(0x202)));
        let short = Frame::from_raw(0x181, &[0; 6]).unwrap();
        assert!(matches!(Tpdo1::decode(&short), Err(DecodeError::WrongLength { got: 6, .. })));
        let long = Frame::from_raw(0x281, &[0; 8]).unwrap();
        assert!(matches!(Tpdo2::decode(&long), Err(DecodeError::WrongLength { expected: 4, .. })));
    }
}
