//! The per-cycle path allocates nothing: assert_no_alloc's counting allocator around
//! `begin_cycle`/`finish_cycle` (and service SDO transfers between them) on the in-memory bus,
//! with two scripted drives answering.
//!
//! Only allocations made by the thread running the cycle are counted (the scripted drives
//! run on their own threads and allocate freely).

mod common;

use std::sync::atomic::Ordering::SeqCst;
use std::time::Duration;

use common::{deadline, master_config, spawn_drive};
use scarad_drivers::bus::{BusEvent, BusFault, MemoryBus};
use scarad_drivers::canopen::sdo::ObjectAddr;
use scarad_drivers::cia402::{HoldingBrake, SdoWrite};
use scarad_drivers::service_sdo::ServiceRequest;
use scarad_drivers::Master;

use assert_no_alloc::{assert_no_alloc, reset_violation_count, violation_count, AllocDisabler};

#[global_allocator]
static ALLOCATOR: AllocDisabler = AllocDisabler;

/// (De)allocations made by this thread while `f` runs.
fn count_allocations(f: impl FnOnce()) -> u32 {
    reset_violation_count();
    assert_no_alloc(f);
    violation_count()
}

#[test]
fn the_counter_sees_allocations() {
    assert!(count_allocations(|| drop(std::hint::black_box(vec![1u8; 16]))) >= 1);
}

#[test]
fn cycles_do_not_allocate() {
    let bus = MemoryBus::new();
    let mut config = master_config();
    // A brake on axis 1 only: both RPDO1 layouts are on the path.
    config.drives[0].brake =
        Some(HoldingBrake { engage: Duration::from_millis(30), release: Duration::from_millis(60) });
    let mut master = Master::new(bus.endpoint(), config).unwrap();
    let drives = [spawn_drive(&bus, 1), spawn_drive(&bus, 2)];
    master.bring_up().unwrap();
    let mut complete = 0;
    let mut outcomes = [None, None];
    let n = count_allocations(|| {
        for i in 0..300 {
            // Exercise the other paths too: a bus fault, a missing TPDO, an EMCY.
            if i == 100 {
                bus.inject(BusEvent::Fault(BusFault::ErrorPassive.into()));
            }
            drives[1].controls.mute_tpdo.store((150..155).contains(&i), SeqCst);
            if i == 200 {
                drives[0].controls.inject_fault.store(true, SeqCst);
            }
            for axis in 0..2 {
                master.set_brake(axis, i % 50 < 25);
                std::hint::black_box(master.brake_engaged(axis));
            }
            // Service access: a segmented upload (the device name) and a write, cycles apart.
            if i == 20 {
                assert!(master.start_service(1, ServiceRequest::Read(ObjectAddr::new(0x1008, 0))));
            }
            if i == 60 {
                let write = SdoWrite::new(ObjectAddr::new(0x2F10, 0), &[7, 0]).unwrap();
                assert!(master.start_service(0, ServiceRequest::Write(write)));
            }
            let fb = master.begin_cycle(deadline_or_short(i)).unwrap();
            complete += usize::from(fb.missing().next().is_none());
            if let Some(outcome) = master.take_service_outcome() {
                outcomes[usize::from(i >= 60)] = Some(outcome);
            }
            master.finish_cycle(&[0.5, -0.5]).unwrap();
        }
    });
    assert_eq!(n, 0, "allocations on the cycle path");
    assert!(complete > 250, "the drives answered ({complete} complete cycles)");
    let [read, write] = outcomes.map(|o| o.expect("each service transfer ended").expect("and succeeded"));
    assert_eq!(read.unwrap().as_bytes(), b"scripted CiA 402 drive");
    assert_eq!(write, None);
    assert_eq!(drives[0].od(0x2F10, 0), Some(vec![7, 0]));
    let outputs = drives[0].observed.lock().unwrap().digital_outputs.clone();
    assert!(outputs.contains(&Some(0)) && outputs.contains(&Some(1)), "the brake commands went out");
}

fn deadline_or_short(i: i32) -> std::time::Instant {
    if (150..155).contains(&i) {
        std::time::Instant::now() + Duration::from_millis(3)
    } else {
        deadline()
    }
}
