//! NMT (network management): node control commands and the NMT states nodes report.

use super::{exact, Cob, DecodeError, NodeId};
use crate::frame::Frame;

/// An NMT node control command (first byte of a 0x000 frame).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum NmtCommand {
    /// Enter Operational: PDOs run.
    Start = 0x01,
    /// Enter Stopped.
    Stop = 0x02,
    /// Enter Pre-operational: SDO configuration, no PDOs.
    EnterPreOperational = 0x80,
    /// Reset the application (the whole node).
    ResetNode = 0x81,
    /// Reset the communication parameters; the node sends a new boot-up message.
    ResetCommunication = 0x82,
}

/// Which nodes an NMT command addresses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NmtTarget {
    /// Every node (node byte 0).
    All,
    /// One node.
    Node(NodeId),
}

/// An NMT state as reported in the heartbeat (CiA 301 §7.2.8.3.2.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum NmtState {
    /// The boot-up message: the node has just (re)started and is entering pre-operational.
    BootUp = 0x00,
    /// Stopped.
    Stopped = 0x04,
    /// Operational.
    Operational = 0x05,
    /// Pre-operational.
    PreOperational = 0x7F,
}

impl NmtState {
    /// Decodes a heartbeat state byte. Bit 7 is the (obsolete) node-guarding toggle and is
    /// ignored.
    pub const fn from_byte(b: u8) -> Option<Self> {
        match b & 0x7F {
            0x00 => Some(Self::BootUp),
            0x04 => Some(Self::Stopped),
            0x05 => Some(Self::Operational),
            0x7F => Some(Self::PreOperational),
            _ => None,
        }
    }
}

impl NmtCommand {
    const fn from_byte(b: u8) -> Option<Self> {
        match b {
            0x01 => Some(Self::Start),
            0x02 => Some(Self::Stop),
            0x80 => Some(Self::EnterPreOperational),
            0x81 => Some(Self::ResetNode),
            0x82 => Some(Self::ResetCommunication),
            _ => None,
        }
    }

    /// The 0x000 frame sending this command to `target`.
    pub fn encode(self, target: NmtTarget) -> Frame {
        let node = match target {
            NmtTarget::All => 0,
            NmtTarget::Node(n) => n.raw(),
        };
        Frame::with_payload(Cob::Nmt.id(), [self as u8, node])
    }

    /// Decodes an NMT frame.
    pub fn decode(frame: &Frame) -> Result<(NmtCommand, NmtTarget), DecodeError> {
        let cob_id = frame.id().raw();
        if Cob::classify(frame.id()) != Some(Cob::Nmt) {
            return Err(DecodeError::UnexpectedCobId(cob_id));
        }
        let [cmd, node] = exact::<2>(frame)?;
        let command = Self::from_byte(cmd).ok_or(DecodeError::InvalidValue {
            cob_id,
            field: "NMT command",
            value: cmd.into(),
        })?;
        let target = match node {
            0 => NmtTarget::All,
            n => NmtTarget::Node(NodeId::new(n).map_err(|_| DecodeError::InvalidValue {
                cob_id,
                field: "NMT node id",
                value: n.into(),
            })?),
        };
        Ok((command, target))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encodes_per_cia301() {
        let n2 = NodeId::new(2).unwrap();
        let f = NmtCommand::Start.encode(NmtTarget::Node(n2));
        assert_eq!((f.id().raw(), f.data()), (0x000, &[0x01, 0x02][..]));
        let f = NmtCommand::ResetCommunication.encode(NmtTarget::All);
        assert_eq!(f.data(), &[0x82, 0x00]);
        assert_eq!(NmtCommand::decode(&f), Ok((NmtCommand::ResetCommunication, NmtTarget::All)));
    }

    #[test]
    fn rejects_malformed() {
        let bad_cmd = Frame::from_raw(0, &[0x03, 1]).unwrap();
        assert!(matches!(NmtCommand::decode(&bad_cmd), Err(DecodeError::InvalidValue { .. })));
        let short = Frame::from_raw(0, &[0x01]).unwrap();
        assert!(matches!(NmtCommand::decode(&short), Err(DecodeError::WrongLength { .. })));
        let bad_node = Frame::from_raw(0, &[0x01, 200]).unwrap();
        assert!(NmtCommand::decode(&bad_node).is_err());
        let wrong_id = Frame::from_raw(0x80, &[0x01, 1]).unwrap();
        assert_eq!(NmtCommand::decode(&wrong_id), Err(DecodeError::UnexpectedCobId(0x80)));
    }
}
