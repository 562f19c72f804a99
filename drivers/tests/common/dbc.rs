//! `scarad.dbc` through an independent DBC parser (`can-dbc`), to decode frames by the DBC's
//! bit positions rather than with the crate's own codecs.

use can_dbc::{ByteOrder, Dbc, MessageId, ValueType};
use scarad_drivers::Frame;

/// The project's DBC, parsed.
pub fn dbc() -> Dbc {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scarad.dbc")).unwrap();
    Dbc::try_from(text.as_str()).expect("scarad.dbc parses")
}

/// Decodes one signal from the frame using only the DBC's definition. A frame may be shorter
/// than its message (RPDO1 without a brake's digital outputs), but the signal must lie in it.
pub fn signal(dbc: &Dbc, frame: &Frame, name: &str) -> i128 {
    let id = MessageId::Standard(frame.id().raw());
    let msg = dbc.messages().iter().find(|m| *m.id() == id).unwrap_or_else(|| panic!("no message {id:?}"));
    assert!(frame.len() <= *msg.size() as usize, "{}: DLC {} beyond the message", msg.name(), frame.len());
    let sig = msg.signals().iter().find(|s| s.name() == name).unwrap_or_else(|| panic!("no signal {name}"));
    assert!(sig.start_bit + sig.size <= 8 * frame.len() as u64, "{name} lies beyond the frame's {} bytes", frame.len());
    assert_eq!(*sig.byte_order(), ByteOrder::LittleEndian, "{name}: CANopen is little-endian");
    assert_eq!((sig.factor, sig.offset), (1.0, 0.0), "{name}: raw units");
    let mut bytes = [0u8; 8];
    bytes[..frame.len()].copy_from_slice(frame.data());
    let raw = u64::from_le_bytes(bytes);
    let size = sig.size as u32;
    let value = (raw >> sig.start_bit) & (u64::MAX >> (64 - size));
    match sig.value_type() {
        ValueType::Unsigned => i128::from(value),
        // Sign-extend from `size` bits.
        ValueType::Signed => i128::from(((value << (64 - size)) as i64) >> (64 - size)),
    }
}
