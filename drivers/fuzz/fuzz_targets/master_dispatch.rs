//! The master's receive path on arbitrary frame sequences: a cycle never panics and counts
//! what it ignores.
#![no_main]

use std::time::Instant;

use libfuzzer_sys::fuzz_target;
use scarad_drivers::bus::{CanBus, MemoryBus};
use scarad_drivers::canopen::NodeId;
use scarad_drivers::cia402::{Direction, DriveConfig, PositionScale, TorqueScale};
use scarad_drivers::{Frame, Master, MasterConfig};

fuzz_target!(|input: &[u8]| {
    let bus = MemoryBus::new();
    let pos = PositionScale::new(4096, 0, Direction::Normal).unwrap();
    let drive = |n| {
        DriveConfig::new(
            NodeId::new(n).unwrap(),
            pos,
            TorqueScale::new(1000, 1000).unwrap(),
        )
    };
    let config = MasterConfig::new(NodeId::new(127).unwrap(), [drive(1), drive(2)]);
    let mut master = Master::new(bus.endpoint(), config).unwrap();
    let mut other = bus.endpoint();
    // Records: id low, id high (3 bits), length nibble, then the data bytes.
    let mut rest = input;
    while let [lo, hi_len, tail @ ..] = rest {
        let id = u16::from(*lo) | u16::from(hi_len & 0x07) << 8;
        let len = usize::from(hi_len >> 4).min(8).min(tail.len());
        let frame = Frame::from_raw(id, &tail[..len]).unwrap();
        other.send(&frame).unwrap();
        rest = &tail[len..];
        // A cycle every few frames, so frames land both between and inside cycles.
        if id & 0x7 == 0 {
            let _ = master.begin_cycle(Instant::now());
            let _ = master.finish_cycle(&[0.0, 0.0]);
        }
    }
    let _ = master.begin_cycle(Instant::now());
    let _ = master.counters();
});
