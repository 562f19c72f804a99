//! SDO client against the scripted drive: expedited, segmented, aborts, toggle and timeout.

mod common;

use std::sync::atomic::Ordering::SeqCst;
use std::time::{Duration, Instant};

use common::{node, spawn_drive};
use scarad_drivers::bus::{BusEvent, CanBus, MemoryBus};
use scarad_drivers::canopen::sdo::{AbortCode, ObjectAddr, SdoClient, SdoError};

fn client() -> SdoClient {
    SdoClient { timeout: Duration::from_millis(200), retries: 0 }
}

#[test]
fn expedited_download_and_upload() {
    let bus = MemoryBus::new();
    let mut master = bus.endpoint();
    let drive = spawn_drive(&bus, 1);
    let sdo = client();
    for (value, index) in [(&[0x01u8][..], 0x2001u16), (&[1, 2], 0x2002), (&[1, 2, 3], 0x2003), (&[1, 2, 3, 4], 0x2004)]
    {
        sdo.download(&mut master, node(1), ObjectAddr::new(index, 0), value).unwrap();
        assert_eq!(drive.od(index, 0).as_deref(), Some(value));
        assert_eq!(sdo.upload(&mut master, node(1), ObjectAddr::new(index, 0)).unwrap(), value);
    }
    let v: [u8; 2] = sdo.upload_exact(&mut master, node(1), ObjectAddr::new(0x2002, 0)).unwrap();
    assert_eq!(v, [1, 2]);
    let err = sdo.upload_exact::<_, 4>(&mut master, node(1), ObjectAddr::new(0x2002, 0)).unwrap_err();
    assert!(matches!(err, SdoError::WrongSize { expected: 4, got: 2, .. }), "{err}");
}

#[test]
fn segmented_upload_and_download() {
    let bus = MemoryBus::new();
    let mut master = bus.endpoint();
    let drive = spawn_drive(&bus, 2);
    let sdo = client();
    // Device name: 22 bytes, 4 segments.
    let name = sdo.upload(&mut master, node(2), ObjectAddr::new(0x1008, 0)).unwrap();
    assert_eq!(name, b"scripted CiA 402 drive");
    // 5 bytes (1 segment), 14 bytes (exactly 2 full segments) and 30 bytes (5 segments).
    for len in [5usize, 14, 30] {
        let value: Vec<u8> = (0..len as u8).map(|b| b.wrapping_mul(37)).collect();
        sdo.download(&mut master, node(2), ObjectAddr::new(0x2100, 1), &value).unwrap();
        assert_eq!(drive.od(0x2100, 1), Some(value.clone()));
        assert_eq!(sdo.upload(&mut master, node(2), ObjectAddr::new(0x2100, 1)).unwrap(), value);
    }
}

#[test]
fn server_abort_is_decoded() {
    let bus = MemoryBus::new();
    let mut master = bus.endpoint();
    let _drive = spawn_drive(&bus, 1);
    let err = client().upload(&mut master, node(1), ObjectAddr::new(0x5FFF, 3)).unwrap_err();
    match &err {
        SdoError::Aborted { node: n, addr, code } => {
            assert_eq!((*n, *addr, *code), (node(1), ObjectAddr::new(0x5FFF, 3), AbortCode::NO_OBJECT));
        }
        other => panic!("expected an abort, got {other}"),
    }
    assert_eq!(
        err.to_string(),
        "SDO node 1 0x5fff:03: aborted by the drive: 0x06020000 (object does not exist in the object dictionary)"
    );
}

#[test]
fn toggle_bit_error_aborts_the_transfer() {
    let bus = MemoryBus::new();
    let mut master = bus.endpoint();
    let mut spy = bus.endpoint();
    let drive = spawn_drive(&bus, 1);
    drive.controls.bad_toggle.store(true, SeqCst);
    let err = client().upload(&mut master, node(1), ObjectAddr::new(0x1008, 0)).unwrap_err();
    assert!(matches!(err, SdoError::ClientAbort { code: AbortCode::TOGGLE_BIT, .. }), "{err}");
    // The client told the server: the last request on 0x601 is an abort 0x05030000.
    let mut last_request = None;
    while let Some(BusEvent::Frame(f)) = spy.recv_until(Instant::now()).unwrap() {
        if f.id().raw() == 0x601 {
            last_request = Some(f);
        }
    }
    assert_eq!(last_request.unwrap().data(), &[0x80, 0x08, 0x10, 0x00, 0x00, 0x00, 0x03, 0x05]);
}

#[test]
fn silent_server_times_out() {
    let bus = MemoryBus::new();
    let mut master = bus.endpoint();
    let drive = spawn_drive(&bus, 1);
    drive.controls.mute_sdo.store(true, SeqCst);
    let sdo = SdoClient { timeout: Duration::from_millis(30), retries: 0 };
    let start = Instant::now();
    let err = sdo.download(&mut master, node(1), ObjectAddr::new(0x6060, 0), &[10]).unwrap_err();
    assert!(matches!(err, SdoError::ClientAbort { code: AbortCode::TIMEOUT, .. }), "{err}");
    assert!(start.elapsed() >= Duration::from_millis(30));
}

#[test]
fn a_transfer_that_times_out_is_tried_again_as_often_as_configured() {
    let bus = MemoryBus::new();
    let mut master = bus.endpoint();
    let drive = spawn_drive(&bus, 1);
    let addr = ObjectAddr::new(0x6060, 0);
    for (retries, ignored, succeeds) in [(2, 2, true), (1, 2, false), (0, 1, false)] {
        drive.controls.ignore_sdo_requests.store(ignored, SeqCst);
        let sdo = SdoClient { timeout: Duration::from_millis(30), retries };
        let result = sdo.download(&mut master, node(1), addr, &[10]);
        assert_eq!(result.is_ok(), succeeds, "{retries} retries, {ignored} requests lost: {result:?}");
        if !succeeds {
            assert!(matches!(result, Err(SdoError::ClientAbort { code: AbortCode::TIMEOUT, .. })));
        }
        drive.controls.ignore_sdo_requests.store(0, SeqCst);
    }
    // An abort by the drive is an answer, not tried again: an upload of a missing object.
    let sdo = SdoClient { timeout: Duration::from_millis(30), retries: 3 };
    let start = Instant::now();
    let e = sdo.upload(&mut master, node(1), ObjectAddr::new(0x2FFF, 9)).unwrap_err();
    assert!(matches!(e, SdoError::Aborted { .. }), "{e}");
    assert!(start.elapsed() < Duration::from_millis(30));
}
