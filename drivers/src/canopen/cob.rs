//! Node ids and the CiA 301 predefined connection set (which COB-ID carries what).

use thiserror::Error;

use crate::frame::CanId;

/// A CANopen node id, 1..=127.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(u8);

/// A node id outside 1..=127.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
#[error("node id {0} is outside 1..=127")]
pub struct InvalidNodeId(pub u8);

impl NodeId {
    /// Validates a node id.
    pub const fn new(raw: u8) -> Result<Self, InvalidNodeId> {
        if raw >= 1 && raw <= 127 {
            Ok(Self(raw))
        } else {
            Err(InvalidNodeId(raw))
        }
    }

    /// The raw id.
    pub const fn raw(self) -> u8 {
        self.0
    }
}

impl core::fmt::Display for NodeId {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "node {}", self.0)
    }
}

/// A communication object of the predefined connection set that this master uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Cob {
    /// NMT command, 0x000.
    Nmt,
    /// SYNC, 0x080.
    Sync,
    /// Emergency, 0x080 + node.
    Emcy(NodeId),
    /// TPDO1 (drive → master), 0x180 + node.
    Tpdo1(NodeId),
    /// RPDO1 (master → drive), 0x200 + node.
    Rpdo1(NodeId),
    /// TPDO2 (drive → master), 0x280 + node.
    Tpdo2(NodeId),
    /// SDO response (server → client), 0x580 + node.
    SdoResponse(NodeId),
    /// SDO request (client → server), 0x600 + node.
    SdoRequest(NodeId),
    /// Heartbeat / boot-up, 0x700 + node.
    Heartbeat(NodeId),
}

impl Cob {
    /// The COB-ID of this object.
    pub const fn id(self) -> CanId {
        let raw = match self {
            Cob::Nmt => 0x000,
            Cob::Sync => 0x080,
            Cob::Emcy(n) => 0x080 + n.0 as u16,
            Cob::Tpdo1(n) => 0x180 + n.0 as u16,
            Cob::Rpdo1(n) => 0x200 + n.0 as u16,
            Cob::Tpdo2(n) => 0x280 + n.0 as u16,
            Cob::SdoResponse(n) => 0x580 + n.0 as u16,
            Cob::SdoRequest(n) => 0x600 + n.0 as u16,
            Cob::Heartbeat(n) => 0x700 + n.0 as u16,
        };
        match CanId::new(raw) {
            Ok(id) => id,
            // Every base + 127 is at most 0x77F.
            Err(_) => unreachable!(),
        }
    }

    /// Which object a COB-ID carries, or `None` outside the objects listed here.
    pub fn classify(id: CanId) -> Option<Cob> {
        let raw = id.raw();
        let node = NodeId::new((raw & 0x7F) as u8);
        Some(match (raw >> 7, node) {
            (0x0, Err(_)) => Cob::Nmt,
            (0x1, Err(_)) => Cob::Sync,
            (0x1, Ok(n)) => Cob::Emcy(n),
            (0x3, Ok(n)) => Cob::Tpdo1(n),
            (0x4, Ok(n)) => Cob::Rpdo1(n),
            (0x5, Ok(n)) => Cob::Tpdo2(n),
            (0xB, Ok(n)) => Cob::SdoResponse(n),
            (0xC, Ok(n)) => Cob::SdoRequest(n),
            (0xE, Ok(n)) => Cob::Heartbeat(n),
            _ => return None,
        })
    }

    /// The node this object belongs to, if any (NMT and SYNC are broadcast).
    pub const fn node(self) -> Option<NodeId> {
        match self {
            Cob::Nmt | Cob::Sync => None,
            Cob::Emcy(n)
            | Cob::Tpdo1(n)
            | Cob::Rpdo1(n)
            | Cob::Tpdo2(n)
            | Cob::SdoResponse(n)
            | Cob::SdoRequest(n)
            | Cob::Heartbeat(n) => Some(n),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_id_range() {
        assert!(NodeId::new(0).is_err());
        assert!(NodeId::new(128).is_err());
        assert_eq!(NodeId::new(127).map(NodeId::raw), Ok(127));
    }

    #[test]
    fn classify_inverts_id_for_every_node() {
        for raw in 1..=127 {
            let n = NodeId::new(raw).unwrap();
            for cob in [
                Cob::Emcy(n),
                Cob::Tpdo1(n),
                Cob::Rpdo1(n),
                Cob::Tpdo2(n),
                Cob::SdoResponse(n),
                Cob::SdoRequest(n),
                Cob::Heartbeat(n),
            ] {
                assert_eq!(Cob::classify(cob.id()), Some(cob));
                assert_eq!(cob.node(), Some(n));
            }
        }
        assert_eq!(Cob::classify(Cob::Nmt.id()), Some(Cob::Nmt));
        assert_eq!(Cob::classify(Cob::Sync.id()), Some(Cob::Sync));
        assert_eq!(Cob::Tpdo1(NodeId::new(1).unwrap()).id().raw(), 0x181);
        // TIME (0x100), RPDO2 (0x302) and LSS (0x7E5) are not used here.
        for raw in [0x100, 0x302, 0x7E5, 0x001] {
            assert_eq!(Cob::classify(CanId::new(raw).unwrap()), None, "{raw:#x}");
        }
    }
}
