//! Every frame decoder on arbitrary frames: none may panic, and whatever decodes re-encodes to
//! the same frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use scarad_drivers::bus::BusFaults;
use scarad_drivers::canopen::emcy::Emergency;
use scarad_drivers::canopen::heartbeat::{decode_heartbeat, encode_heartbeat};
use scarad_drivers::canopen::nmt::NmtCommand;
use scarad_drivers::canopen::pdo::{Rpdo1, Tpdo1, Tpdo2};
use scarad_drivers::canopen::sync::decode_sync;
use scarad_drivers::canopen::Cob;
use scarad_drivers::cia402::Statusword;
use scarad_drivers::Frame;

fuzz_target!(|input: &[u8]| {
    let [a, b, rest @ ..] = input else { return };
    let id = u16::from_le_bytes([*a, *b]);
    let Ok(frame) = Frame::from_raw(id, &rest[..rest.len().min(9)]) else {
        return;
    };
    if let Some(cob) = Cob::classify(frame.id()) {
        assert_eq!(cob.id(), frame.id());
    }
    if let Ok((cmd, target)) = NmtCommand::decode(&frame) {
        assert_eq!(cmd.encode(target), frame);
    }
    let _ = decode_sync(&frame);
    if let Ok((node, state)) = decode_heartbeat(&frame) {
        // Bit 7 (the node-guarding toggle) is ignored, so compare the rest.
        assert_eq!(
            encode_heartbeat(node, state).data()[0],
            frame.data()[0] & 0x7F
        );
    }
    if let Ok(e) = Emergency::decode(&frame) {
        assert_eq!(e.encode(), frame);
        let _ = e.description();
    }
    if let Ok((node, t)) = Tpdo1::decode(&frame) {
        assert_eq!(t.encode(node), frame);
        let _ = Statusword(t.statusword).state();
    }
    if let Ok((node, r)) = Rpdo1::decode(&frame) {
        assert_eq!(r.encode(node), frame);
    }
    if let Ok((node, t)) = Tpdo2::decode(&frame) {
        assert_eq!(t.encode(node), frame);
    }
    // Error frames: the class bits come from the id field's bytes, data from the payload.
    let mut data = [0u8; 8];
    data[..frame.len()].copy_from_slice(frame.data());
    let faults = BusFaults::decode(u32::from(id) | u32::from(frame.len() as u8) << 16, &data);
    assert_eq!(faults.iter().count() == 0, faults.is_empty());
});
