//! Property tests: scaling round trips and codec identities.

use std::time::Instant;

use proptest::prelude::*;
use scarad_drivers::bus::{CanBus, MemoryBus};
use scarad_drivers::canopen::emcy::Emergency;
use scarad_drivers::canopen::heartbeat::{decode_heartbeat, encode_heartbeat};
use scarad_drivers::canopen::nmt::{NmtCommand, NmtState, NmtTarget};
use scarad_drivers::canopen::pdo::{Rpdo1, Tpdo1, Tpdo2};
use scarad_drivers::canopen::NodeId;
use scarad_drivers::cia402::{Direction, DriveConfig, PositionScale, TorqueScale};
use scarad_drivers::{Frame, Master, MasterConfig};

fn node() -> impl Strategy<Value = NodeId> {
    (1u8..=127).prop_map(|n| NodeId::new(n).unwrap())
}

fn position_scale() -> impl Strategy<Value = PositionScale> {
    (1u32..=1 << 24, any::<i32>(), any::<bool>()).prop_map(|(cpr, offset, rev)| {
        let dir = if rev { Direction::Reversed } else { Direction::Normal };
        PositionScale::new(cpr, offset, dir).unwrap()
    })
}

fn torque_scale() -> impl Strategy<Value = TorqueScale> {
    (1u32..=1_000_000, 0u16..=i16::MAX as u16).prop_map(|(rated, max)| TorqueScale::new(rated, max).unwrap())
}

// Any id, biased towards the COB-IDs of drives 1 and 2 and their neighbours.
fn cob_id() -> impl Strategy<Value = u16> {
    let near = [
        0x000u16, 0x080, 0x081, 0x082, 0x083, 0x181, 0x182, 0x185, 0x201, 0x281, 0x282, 0x581, 0x582, 0x701, 0x702,
        0x77F,
    ];
    prop_oneof![0u16..=0x7FF, prop::sample::select(near.to_vec())]
}

proptest! {
    #[test]
    fn counts_to_rad_and_back_is_within_one_count(s in position_scale(), counts in any::<i32>()) {
        let back = s.to_counts(s.to_rad(counts)).unwrap();
        prop_assert!((i64::from(back) - i64::from(counts)).abs() <= 1, "{counts} -> {back}");
    }

    #[test]
    fn rad_to_counts_and_back_is_within_half_a_count(s in position_scale(), turns in -100.0f64..100.0) {
        let rad = turns * std::f64::consts::TAU;
        // Out of the i32 range is an error (checked in the unit tests); in range, the nearest count.
        if let Ok(c) = s.to_counts(rad) {
            let rad_per_count = (s.to_rad(1) - s.to_rad(0)).abs();
            prop_assert!((s.to_rad(c) - rad).abs() <= rad_per_count * (0.5 + 1e-9));
        }
    }

    #[test]
    fn velocity_round_trip_is_within_one_count(s in position_scale(), v in any::<i32>()) {
        let back = s.velocity_to_counts(s.velocity_to_rad_s(v)).unwrap();
        prop_assert!((i64::from(back) - i64::from(v)).abs() <= 1);
    }

    #[test]
    fn permille_to_nm_and_back_is_within_one_permille(t in torque_scale(), frac in -1.0f64..=1.0) {
        let p = (frac * f64::from(t.max_permille())).round() as i16;
        let back = t.to_permille(t.to_nm(p)).unwrap();
        prop_assert!((i32::from(back) - i32::from(p)).abs() <= 1, "{p} -> {back}");
    }

    #[test]
    fn nm_out_of_range_is_an_error_never_a_wrap(t in torque_scale(), over in 1.0f64..1e6) {
        let nm = t.limit_nm() + over * f64::from(t.rated_mnm()) * 1e-6;
        prop_assert!(t.to_permille(nm).is_err());
        prop_assert!(t.to_permille(-nm).is_err());
    }

    #[test]
    fn tpdo1_encode_decode_is_identity(n in node(), statusword in any::<u16>(), position in any::<i32>(), torque in any::<i16>()) {
        let t = Tpdo1 { statusword, position, torque };
        prop_assert_eq!(Tpdo1::decode(&t.encode(n)), Ok((n, t)));
    }

    #[test]
    fn rpdo1_encode_decode_is_identity(
        n in node(),
        controlword in any::<u16>(),
        target_torque in any::<i16>(),
        digital_outputs in any::<Option<u32>>(),
    ) {
        let r = Rpdo1 { controlword, target_torque, digital_outputs };
        prop_assert_eq!(Rpdo1::decode(&r.encode(n)), Ok((n, r)));
    }

    #[test]
    fn tpdo2_encode_decode_is_identity(n in node(), velocity in any::<i32>()) {
        let t = Tpdo2 { velocity };
        prop_assert_eq!(Tpdo2::decode(&t.encode(n)), Ok((n, t)));
    }

    #[test]
    fn emcy_heartbeat_nmt_encode_decode_are_identities(
        n in node(), code in any::<u16>(), register in any::<u8>(), vendor in any::<[u8; 5]>(),
        state in prop::sample::select(vec![NmtState::BootUp, NmtState::Stopped, NmtState::Operational, NmtState::PreOperational]),
        cmd in prop::sample::select(vec![NmtCommand::Start, NmtCommand::Stop, NmtCommand::EnterPreOperational, NmtCommand::ResetNode, NmtCommand::ResetCommunication]),
        all in any::<bool>(),
    ) {
        let e = Emergency { node: n, code, register, vendor };
        prop_assert_eq!(Emergency::decode(&e.encode()), Ok(e));
        prop_assert_eq!(decode_heartbeat(&encode_heartbeat(n, state)), Ok((n, state)));
        let target = if all { NmtTarget::All } else { NmtTarget::Node(n) };
        prop_assert_eq!(NmtCommand::decode(&cmd.encode(target)), Ok((cmd, target)));
    }

    #[test]
    fn the_master_survives_any_frames(frames in prop::collection::vec((cob_id(), prop::collection::vec(any::<u8>(), 0..=8)), 0..40)) {
        let bus = MemoryBus::new();
        let pos = PositionScale::new(4096, 0, Direction::Normal).unwrap();
        let drive = |n| DriveConfig::new(NodeId::new(n).unwrap(), pos, TorqueScale::new(1000, 1000).unwrap());
        let mut master = Master::new(bus.endpoint(), MasterConfig::new(NodeId::new(127).unwrap(), [drive(1), drive(2)])).unwrap();
        let mut other = bus.endpoint();
        for (id, data) in &frames {
            other.send(&Frame::from_raw(*id, data).unwrap()).unwrap();
        }
        let fb = master.begin_cycle(Instant::now()).unwrap();
        let c = master.counters();
        let counted = c.unexpected_cob_id + c.unknown_node + c.wrong_length + c.invalid_value + c.late_tpdo;
        // Only well-formed heartbeats and EMCYs of drives 1 and 2 are taken in between cycles;
        // everything else (TPDOs as late) is counted.
        let accepted = frames.iter().filter(|(id, d)| match id {
            0x701 | 0x702 => d.len() == 1 && matches!(d[0] & 0x7F, 0x00 | 0x04 | 0x05 | 0x7F),
            0x081 | 0x082 => d.len() == 8,
            _ => false,
        }).count();
        prop_assert_eq!(counted as usize, frames.len() - accepted);
        master.finish_cycle(&[0.0, 0.0]).unwrap();
        prop_assert_eq!(fb.drives.len(), 2);
    }
}

/// One line of something like an EDS: object and list sections, the keys CiA 306 defines with
/// values of the shapes it allows (and some it does not), and noise.
fn eds_line() -> impl Strategy<Value = String> {
    prop_oneof![
        "\\[[0-9A-Fa-f]{1,5}(sub[0-9A-Fa-f]{1,3}|Value|Name)?\\]",
        "\\[(DeviceInfo|MandatoryObjects|OptionalObjects|ManufacturerObjects)\\]",
        "(ParameterName|ObjectType|DataType|AccessType|DefaultValue|PDOMapping|SubNumber|CompactSubObj|SupportedObjects|NrOfEntries|VendorNumber|[0-9]{1,3})=(0x[0-9A-F]{1,9}|0[0-7]{1,4}|[0-9]{1,6}|-[0-9]{1,4}|ro|rw|rww|const|\\$NODEID\\+0x180|\\$NODEID)?",
        ".{0,24}",
    ]
}

proptest! {
    #[test]
    fn the_eds_parser_takes_any_text_and_what_it_accepts_is_whole(
        lines in prop::collection::vec(eds_line(), 0..80)
    ) {
        let text = lines.join("\n");
        if let Ok(eds) = scarad_drivers::canopen::eds::Eds::parse(&text) {
            for index in [0x1000, 0x1001, 0x1018] {
                prop_assert!(eds.object(index).is_some());
            }
            for object in eds.objects() {
                prop_assert!(!object.entries.is_empty());
            }
        }
    }
}
