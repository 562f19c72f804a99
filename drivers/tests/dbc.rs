//! `scarad.dbc` against the encoders, through an independent DBC parser (`can-dbc`): every
//! message the DBC defines is produced by an encoder here, and every signal decodes, by the
//! DBC's bit positions, to the value that was encoded.

mod common;

use common::dbc::{dbc, signal};
use scarad_drivers::canopen::emcy::Emergency;
use scarad_drivers::canopen::heartbeat::encode_heartbeat;
use scarad_drivers::canopen::nmt::{NmtCommand, NmtState, NmtTarget};
use scarad_drivers::canopen::pdo::{Rpdo1, Tpdo1, Tpdo2};
use scarad_drivers::canopen::sdo::{encode_abort, AbortCode, ObjectAddr};
use scarad_drivers::canopen::sync::SyncProducer;
use scarad_drivers::canopen::{Cob, NodeId};
use scarad_drivers::Frame;

#[test]
fn every_dbc_message_matches_the_encoders() {
    let dbc = dbc();
    let mut covered = Vec::new();
    let mut check = |frame: Frame, expected: &[(&str, i128)]| {
        for (name, value) in expected {
            assert_eq!(signal(&dbc, &frame, name), *value, "{name} in {frame:?}");
        }
        covered.push(frame.id().raw());
    };
    check(
        NmtCommand::ResetCommunication.encode(NmtTarget::Node(NodeId::new(2).unwrap())),
        &[("NMT_Command", 0x82), ("NMT_NodeId", 2)],
    );
    check(SyncProducer::new().next_frame(), &[]);
    let master = NodeId::new(127).unwrap();
    check(encode_heartbeat(master, NmtState::Operational), &[("Heartbeat_Master_NmtState", 5)]);
    for n in 1..=2u8 {
        let node = NodeId::new(n).unwrap();
        let t = Tpdo1 { statusword: 0x1637, position: -123_456_789 * i32::from(n), torque: -1500 };
        check(
            t.encode(node),
            &[
                (&format!("TPDO1_{n}_Statusword"), 0x1637),
                (&format!("TPDO1_{n}_PositionActual"), i128::from(t.position)),
                (&format!("TPDO1_{n}_TorqueActual"), -1500),
            ],
        );
        let r = Rpdo1 { controlword: 0x008F, target_torque: i16::MIN + i16::from(n), digital_outputs: None };
        let [cw, torque, outputs] = ["Controlword", "TargetTorque", "DigitalOutputs"].map(|s| format!("RPDO1_{n}_{s}"));
        let torque_value = i128::from(r.target_torque);
        check(r.encode(node), &[(&cw, 0x8F), (&torque, torque_value)]);
        // With a brake: 8 bytes, the digital outputs last.
        let braked = Rpdo1 { digital_outputs: Some(0x8000_0001), ..r };
        check(braked.encode(node), &[(&cw, 0x8F), (&torque, torque_value), (&outputs, 0x8000_0001)]);
        check(
            Tpdo2 { velocity: i32::MAX - i32::from(n) }.encode(node),
            &[(&format!("TPDO2_{n}_VelocityActual"), i128::from(i32::MAX - i32::from(n)))],
        );
        let e = Emergency { node, code: 0x8611, register: 0x21, vendor: [1, 2, 3, 4, 0xFF] };
        check(
            e.encode(),
            &[
                (&format!("EMCY_{n}_ErrorCode"), 0x8611),
                (&format!("EMCY_{n}_ErrorRegister"), 0x21),
                (&format!("EMCY_{n}_VendorData"), 0xFF_0403_0201),
            ],
        );
        check(encode_heartbeat(node, NmtState::PreOperational), &[(&format!("Heartbeat_{n}_NmtState"), 0x7F)]);
        let addr = ObjectAddr::new(0x1A00, 3);
        for (cob, name) in [(Cob::SdoRequest(node), "SDO_Request"), (Cob::SdoResponse(node), "SDO_Response")] {
            check(
                encode_abort(cob, addr, AbortCode::NO_OBJECT),
                &[
                    (&format!("{name}_{n}_Command"), 0x80),
                    (&format!("{name}_{n}_Index"), 0x1A00),
                    (&format!("{name}_{n}_SubIndex"), 3),
                    (&format!("{name}_{n}_Data"), 0x0602_0000),
                ],
            );
        }
    }
    let mut in_dbc: Vec<u16> = dbc.messages().iter().map(|m| m.id().raw() as u16).collect();
    in_dbc.sort_unstable();
    covered.sort_unstable();
    covered.dedup();
    assert_eq!(in_dbc, covered, "the DBC and the encoders describe the same frames");
}
