//! The SDO client against a server answering with arbitrary frames: uploads and downloads end
//! with a value or an error, never a panic or a hang.
#![no_main]

use std::time::{Duration, Instant};

use libfuzzer_sys::fuzz_target;
use scarad_drivers::bus::{BusError, BusEvent, BusFaults, CanBus};
use scarad_drivers::canopen::sdo::{ObjectAddr, SdoClient};
use scarad_drivers::canopen::NodeId;
use scarad_drivers::Frame;

/// Answers every request with the next fuzzed response (on 0x581), then falls silent.
struct Scripted<'a> {
    responses: std::slice::Chunks<'a, u8>,
}

impl CanBus for Scripted<'_> {
    fn send(&mut self, _frame: &Frame) -> Result<(), BusError> {
        Ok(())
    }
    fn recv_until(&mut self, _deadline: Instant) -> Result<Option<BusEvent>, BusError> {
        Ok(self.responses.next().map(|chunk| {
            // The first byte's top bit picks a wrong COB-ID now and then; the rest is the payload.
            let id = if chunk[0] & 0x80 != 0 { 0x582 } else { 0x581 };
            BusEvent::Frame(Frame::from_raw(id, &chunk[1..]).unwrap())
        }))
    }
    fn send_error_report(&mut self, _faults: BusFaults) -> Result<(), BusError> {
        Ok(())
    }
}

fuzz_target!(|input: &[u8]| {
    let Some((&mode, script)) = input.split_first() else {
        return;
    };
    let client = SdoClient {
        timeout: Duration::ZERO,
        retries: mode >> 6,
    };
    let node = NodeId::new(1).unwrap();
    let addr = ObjectAddr::new(0x1008, 0);
    let mut bus = Scripted {
        responses: script.chunks(9),
    };
    if mode & 1 == 0 {
        if let Ok(v) = client.upload(&mut bus, node, addr) {
            // At most what the responses could carry.
            assert!(v.len() <= script.len());
        }
    } else {
        let value: Vec<u8> = (0..mode / 2).collect();
        let _ = client.download(&mut bus, node, addr, &value);
    }
});
