//! Emergency messages (0x080 + node): error code, error register, 5 vendor bytes.

use super::{exact, Cob, DecodeError, NodeId};
use crate::frame::Frame;

/// A decoded EMCY frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Emergency {
    /// The node that sent it.
    pub node: NodeId,
    /// The CiA 301/402 error code (0x0000 = error reset / no error).
    pub code: u16,
    /// The error register (object 0x1001) at the time of the error.
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub vendor: [u8; 5],
}

impl Emergency {
    /// Decodes an EMCY frame (exactly 8 bytes, little-endian code).
    pub fn decode(frame: &Frame) -> Result<Self, DecodeError> {
        let Some(Cob::Emcy(node)) = Cob::classify(frame.id()) else {
            return Err(DecodeError::UnexpectedCobId(frame.id().raw()));
        };
        let d = exact::<8>(frame)?;
        Ok(Self {
            node,
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            vendor: [d[3], d[4], d[5], d[6], d[7]],
        })
    }

    /// Encodes the frame (the drive side, e.g. the simulator).
    pub fn encode(&self) -> Frame {
        let [c0, c1] = self.code.to_le_bytes();
        let v = self.vendor;
        Frame::with_payload(Cob::Emcy(self.node).id(), [c0, c1, self.register, v[0], v[1], v[2], v[3], v[4]])
    }

    /// Whether this is the "error reset / no error" message a node sends when its errors clear.
    pub const fn is_reset(&self) -> bool {
        self.code == 0
    }

    /// A readable description of the error code.
    pub const fn description(&self) -> &'static str {
        describe_error_code(self.code)
    }
}

impl core::fmt::Display for Emergency {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "EMCY from {}: {:#06x} {} (error register {:#04x}, vendor {:02x?})",
            self.node,
            self.code,
            self.description(),
            self.register,
            self.vendor
        )
    }
}

/// Describes a CiA 301 / CiA 402 emergency error code: the exact code where it is a common
/// drive error, else its class (the high nibble or byte).
pub const fn describe_error_code(code: u16) -> &'static str {
    match code {
        0x0000 => "error reset or no error",
        0x1000 => "generic error",
        0x2220 => "continuous over-current (device input side)",
        0x2310 => "continuous over-current (motor side)",
        0x2320 => "short circuit / earth leakage (motor side)",
        0x2330 => "earth leakage",
        0x3110 => "mains over-voltage",
        0x3120 => "mains under-voltage",
        0x3210 => "DC link over-voltage",
        0x3220 => "DC link under-voltage",
        0x4210 => "excess temperature device",
        0x4310 => "excess temperature drive",
        0x4410 => "excess temperature supply",
        0x5113 => "supply low voltage",
        0x5530 => "data storage (EEPROM) error",
        0x6010 => "software reset (watchdog)",
        0x6320 => "parameter error",
        0x7121 => "motor blocked",
        0x7300 => "sensor error",
        0x7305 => "incremental sensor 1 fault (encoder)",
        0x7500 => "communication error",
        0x8100 => "communication error (CAN)",
        0x8110 => "CAN overrun (objects lost)",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard or heartbeat error",
        0x8140 => "recovered from bus off",
        0x8210 => "PDO not processed due to length error",
        0x8220 => "PDO length exceeded",
        0x8250 => "RPDO timeout",
        0x8400 => "velocity speed controller (following/overspeed)",
        0x8611 => "following error",
        0x8612 => "reference limit",
        0x9000 => "external error",
        0xFF00..=0xFFFF => "device specific",
        _ => match code >> 12 {
            0x1 => "generic error",
            0x2 => "current error",
            0x3 => "voltage error",
            0x4 => "temperature error",
            0x5 => "device hardware error",
            0x6 => "device software error",
            0x7 => "additional modules error",
            0x8 => "monitoring error",
            0x9 => "external error",
            0xF => "additional functions error",
            _ => "unknown error code",
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_node_code_register_and_vendor_bytes() {
        let f = Frame::from_raw(0x082, &[0x10, 0x23, 0x03, 1, 2, 3, 4, 5]).unwrap();
        let e = Emergency::decode(&f).unwrap();
        assert_eq!(e.node.raw(), 2);
        assert_eq!((e.code, e.register, e.vendor), (0x2310, 0x03, [1, 2, 3, 4, 5]));
        assert_eq!(e.description(), "continuous over-current (motor side)");
        assert_eq!(e.encode(), f);
        assert!(e.to_string().contains("node 2"));
        assert_eq!(describe_error_code(0x4321), "temperature error");
        // SYNC shares the function code but is not an EMCY.
        assert!(Emergency::decode(&Frame::from_raw(0x080, &[0; 8]).unwrap()).is_err());
        assert!(Emergency::decode(&Frame::from_raw(0x081, &[0; 7]).unwrap()).is_err());
    }
}
