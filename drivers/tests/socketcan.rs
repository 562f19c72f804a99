//! SocketCAN on a real `vcan0`: the same bring-up and cycles as on the in-memory bus, plus the
//! deadline-bounded receive. Needs a vcan0; `scripts/test` runs it inside User-Mode Linux on
//! kernels without CONFIG_CAN (DESIGN.md §6).

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{deadline, master_config, spawn_drive_on};
use scarad_drivers::bus::{BusEvent, CanBus, SocketCanBus};
use scarad_drivers::cia402::DriveState;
use scarad_drivers::{Frame, Master};

const IFACE: &str = "vcan0";

/// The suite is `#[ignore]`d in a plain `cargo test`; `scripts/test` runs it where vcan0
/// exists (inside User-Mode Linux on kernels without SocketCAN).
fn require_vcan0() {
    assert!(
        Path::new("/sys/class/net").join(IFACE).exists(),
        "no {IFACE}: run through scripts/test, which provides one (User-Mode Linux where needed)"
    );
}

#[test]
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn frames_cross_vcan0_and_receive_honours_the_deadline() {
    require_vcan0();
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
#[ignore = "needs vcan0: run by scripts/test (inside User-Mode Linux where the kernel has no SocketCAN)"]
fn bring_up_and_cycles_over_vcan0() {
    require_vcan0();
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
