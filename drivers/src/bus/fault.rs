//! Decoding of SocketCAN error frames (`linux/can/error.h`) into bus faults.

/// One condition reported by the CAN controller or the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u16)]
pub enum BusFault {
    /// The controller went bus-off (TEC > 255): it no longer takes part in the bus.
    BusOff = 1 << 0,
    /// Error-passive (TEC or REC > 127).
    ErrorPassive = 1 << 1,
    /// Error warning level (TEC or REC > 95).
    ErrorWarning = 1 << 2,
    /// The controller was restarted after bus-off.
    Restarted = 1 << 3,
    /// A transmitted frame received no acknowledgement: no other node on the bus, or all off.
    NoAck = 1 << 4,
    /// The controller's transmit buffer overflowed.
    TxBufferFull = 1 << 5,
    /// The controller's receive buffer overflowed: frames were lost.
    RxOverflow = 1 << 6,
    /// A transmission timed out in the driver.
    TxTimeout = 1 << 7,
    /// Arbitration was lost.
    LostArbitration = 1 << 8,
    /// A protocol violation (bit, form, stuff error...).
    Protocol = 1 << 9,
    /// A transceiver fault (CAN-H/CAN-L wiring).
    Transceiver = 1 << 10,
    /// A bus error without further detail.
    BusError = 1 << 11,
    /// The controller is back to error-active.
    ErrorActive = 1 << 12,
}

impl BusFault {
    const ALL: [BusFault; 13] = [
        BusFault::BusOff,
        BusFault::ErrorPassive,
        BusFault::ErrorWarning,
        BusFault::Restarted,
        BusFault::NoAck,
        BusFault::TxBufferFull,
        BusFault::RxOverflow,
        BusFault::TxTimeout,
        BusFault::LostArbitration,
        BusFault::Protocol,
        BusFault::Transceiver,
        BusFault::BusError,
        BusFault::ErrorActive,
    ];
}

/// The set of faults one error frame reports (a small bit set, `Copy`).
#[derive(Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct BusFaults(u16);

// Error class bits in the CAN id of an error frame.
const CAN_ERR_TX_TIMEOUT: u32 = 0x001;
const CAN_ERR_LOSTARB: u32 = 0x002;
const CAN_ERR_CRTL: u32 = 0x004;
const CAN_ERR_PROT: u32 = 0x008;
const CAN_ERR_TRX: u32 = 0x010;
const CAN_ERR_ACK: u32 = 0x020;
const CAN_ERR_BUSOFF: u32 = 0x040;
const CAN_ERR_BUSERROR: u32 = 0x080;
const CAN_ERR_RESTARTED: u32 = 0x100;
// Controller status in data[1] when CAN_ERR_CRTL is set.
const CAN_ERR_CRTL_RX_OVERFLOW: u8 = 0x01;
const CAN_ERR_CRTL_TX_OVERFLOW: u8 = 0x02;
const CAN_ERR_CRTL_WARNING: u8 = 0x04 | 0x08;
const CAN_ERR_CRTL_PASSIVE: u8 = 0x10 | 0x20;
const CAN_ERR_CRTL_ACTIVE: u8 = 0x40;

/// The error classes this crate asks the kernel to report (the `CAN_RAW_ERR_FILTER` mask).
pub(crate) const ERROR_MASK: u32 = CAN_ERR_TX_TIMEOUT
    | CAN_ERR_LOSTARB
    | CAN_ERR_CRTL
    | CAN_ERR_PROT
    | CAN_ERR_TRX
    | CAN_ERR_ACK
    | CAN_ERR_BUSOFF
    | CAN_ERR_BUSERROR
    | CAN_ERR_RESTARTED;

impl BusFaults {
    /// The empty set.
    pub const NONE: BusFaults = BusFaults(0);

    /// Decodes an error frame: `class` is the error-class bits of its CAN id, `data` its
    /// 8 data bytes. Unknown bits are ignored.
    pub fn decode(class: u32, data: &[u8; 8]) -> Self {
        let mut faults = Self::NONE;
        let mut flag = |bit: u32, fault: BusFault| {
            if class & bit != 0 {
                faults = faults.with(fault);
            }
        };
        flag(CAN_ERR_TX_TIMEOUT, BusFault::TxTimeout);
        flag(CAN_ERR_LOSTARB, BusFault::LostArbitration);
        flag(CAN_ERR_PROT, BusFault::Protocol);
        flag(CAN_ERR_TRX, BusFault::Transceiver);
        flag(CAN_ERR_ACK, BusFault::NoAck);
        flag(CAN_ERR_BUSOFF, BusFault::BusOff);
        flag(CAN_ERR_BUSERROR, BusFault::BusError);
        flag(CAN_ERR_RESTARTED, BusFault::Restarted);
        if class & CAN_ERR_CRTL != 0 {
            let ctrl = data[1];
            let mut status = |mask: u8, fault: BusFault| {
                if ctrl & mask != 0 {
                    faults = faults.with(fault);
                }
            };
            status(CAN_ERR_CRTL_RX_OVERFLOW, BusFault::RxOverflow);
            status(CAN_ERR_CRTL_TX_OVERFLOW, BusFault::TxBufferFull);
            status(CAN_ERR_CRTL_WARNING, BusFault::ErrorWarning);
            status(CAN_ERR_CRTL_PASSIVE, BusFault::ErrorPassive);
            status(CAN_ERR_CRTL_ACTIVE, BusFault::ErrorActive);
        }
        faults
    }

    /// Encodes the set as an error frame's class bits and data, the inverse of
    /// [`BusFaults::decode`]: what a simulator writes to inject the faults.
    pub fn encode(self) -> (u32, [u8; 8]) {
        let mut class = 0;
        let mut data = [0u8; 8];
        for fault in self.iter() {
            let (bit, ctrl) = match fault {
                BusFault::TxTimeout => (CAN_ERR_TX_TIMEOUT, 0),
                BusFault::LostArbitration => (CAN_ERR_LOSTARB, 0),
                BusFault::Protocol => (CAN_ERR_PROT, 0),
                BusFault::Transceiver => (CAN_ERR_TRX, 0),
                BusFault::NoAck => (CAN_ERR_ACK, 0),
                BusFault::BusOff => (CAN_ERR_BUSOFF, 0),
                BusFault::BusError => (CAN_ERR_BUSERROR, 0),
                BusFault::Restarted => (CAN_ERR_RESTARTED, 0),
                BusFault::RxOverflow => (CAN_ERR_CRTL, CAN_ERR_CRTL_RX_OVERFLOW),
                BusFault::TxBufferFull => (CAN_ERR_CRTL, CAN_ERR_CRTL_TX_OVERFLOW),
                BusFault::ErrorWarning => (CAN_ERR_CRTL, CAN_ERR_CRTL_WARNING),
                BusFault::ErrorPassive => (CAN_ERR_CRTL, CAN_ERR_CRTL_PASSIVE),
                BusFault::ErrorActive => (CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE),
            };
            class |= bit;
            data[1] |= ctrl;
        }
        (class, data)
    }

    /// The set with `fault` added.
    pub const fn with(self, fault: BusFault) -> Self {
        Self(self.0 | fault as u16)
    }

    /// Both sets together.
    pub const fn union(self, other: BusFaults) -> Self {
        Self(self.0 | other.0)
    }

    /// Whether `fault` is in the set.
    pub const fn contains(self, fault: BusFault) -> bool {
        self.0 & fault as u16 != 0
    }

    /// Whether the set is empty.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The faults in the set.
    pub fn iter(self) -> impl Iterator<Item = BusFault> {
        BusFault::ALL.into_iter().filter(move |f| self.contains(*f))
    }
}

impl From<BusFault> for BusFaults {
    fn from(fault: BusFault) -> Self {
        Self::NONE.with(fault)
    }
}

impl core::fmt::Debug for BusFaults {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_set().entries(self.iter()).finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_the_conditions_the_master_acts_on() {
        let none = [0u8; 8];
        assert!(BusFaults::decode(CAN_ERR_BUSOFF, &none).contains(BusFault::BusOff));
        assert!(BusFaults::decode(CAN_ERR_ACK, &none).contains(BusFault::NoAck));
        assert!(BusFaults::decode(CAN_ERR_RESTARTED, &none).contains(BusFault::Restarted));
        let passive = [0, 0x20, 0, 0, 0, 0, 0, 0];
        let f = BusFaults::decode(CAN_ERR_CRTL, &passive);
        assert!(f.contains(BusFault::ErrorPassive) && !f.contains(BusFault::BusOff));
        let txfull = [0, CAN_ERR_CRTL_TX_OVERFLOW, 0, 0, 0, 0, 0, 0];
        assert_eq!(BusFaults::decode(CAN_ERR_CRTL, &txfull).iter().collect::<Vec<_>>(), vec![BusFault::TxBufferFull]);
        // Controller status bits count only when the class says the controller reported.
        assert!(BusFaults::decode(0, &passive).is_empty());
    }

    #[test]
    fn encode_is_the_inverse_of_decode_for_every_fault() {
        for fault in BusFault::ALL {
            let set = BusFaults::NONE.with(fault);
            let (class, data) = set.encode();
            assert_eq!(BusFaults::decode(class, &data), set, "{fault:?}");
        }
        let all = BusFault::ALL.iter().fold(BusFaults::NONE, |s, f| s.with(*f));
        let (class, data) = all.encode();
        assert_eq!(BusFaults::decode(class, &data), all);
    }
}
