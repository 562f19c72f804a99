//! SocketCAN on a real `vcan0`: the same bring-up and cycles as on the in-memory bus, plus the
//! deadline-bounded receive. Skips (loudly) when there is no vcan0, as on kernels without
//! CONFIG_CAN; DESIGN.md §6 runs it inside User-Mode Linux.

mod common;

use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use common::{deadline, master_config, spawn_drive_on};
use scarad_drivers::bus::{BusEvent, CanBus, SocketCanBus};
use scarad_drivers::cia402::DriveState;
use scarad_drivers::frame::Frame;
use scarad_drivers::Master;

const IFACE: &str = "vcan0";

fn vcan0() -> bool {
    let present = Path::new("/sys/class/net").join(IFACE).exists();
    if !present {
        // Straight to stderr: libtest captures `eprintln!` of passing tests, and a skip must show.
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED: no {IFACE} on this kernel (no SocketCAN); this test checked NOTHING. Run it inside UML, DESIGN.md §6."
        );
    }
    present
}

#[test]
fn frames_cross_vcan0_and_receive_honours_the_deadline() {
    if !vcan0() {
        return;
    }
    let mut a = SocketCanBus::open(IFACE).unwrap();
    let mut b = SocketCanBus::open(IFACE).unwrap();
    while b.recv_until(Instant::now()).unwrap().is_some() {}
    let f = Frame::from_raw(0x181, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
    a.send(&f).unwrap();
    let got = b.recv_until(Instant::now() + Duration::from_secs(1)).unwrap();
    assert_eq!(got, Some(BusEvent::Frame(f)));
    // A socket does not receive its own frames.
    assert_eq!(a.recv_until(Instant::now() + Duration::from_millis(5)).unwrap(), None);
    let start = Instant::now();
    assert_eq!(b.recv_until(start + Duration::from_millis(20)).unwrap(), None);
    assert!(start.elapsed() >= Duration::from_millis(20));
}

#[test]
fn bring_up_and_cycles_over_vcan0() {
    if !vcan0() {
        return;
    }
    let _drives =
        [spawn_drive_on(SocketCanBus::open(IFACE).unwrap(), 1), spawn_drive_on(SocketCanBus::open(IFACE).unwrap(), 2)];
    let mut master = Master::new(SocketCanBus::open(IFACE).unwrap(), master_config()).unwrap();
    master.bring_up().unwrap();
    for _ in 0..50 {
        let fb = master.begin_cycle(deadline()).unwrap();
        assert!(fb.missing().next().is_none(), "{fb:?}");
        master.finish_cycle(&[1.0, -1.0]).unwrap();
    }
    let fb = master.begin_cycle(deadline()).unwrap();
    for d in fb.drives {
        let s = d.sample.unwrap();
        assert_eq!(s.state, Some(DriveState::OperationEnabled));
        assert_eq!(s.raw.torque.abs(), 100);
    }
}
