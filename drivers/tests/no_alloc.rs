//! The per-cycle path allocates nothing: a counting global allocator around
//! `begin_cycle`/`finish_cycle` on the in-memory bus, with two scripted drives answering.
//!
//! Only allocations made by the thread running the cycle are counted (the scripted drives
//! run on their own threads and allocate freely).

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering::SeqCst};
use std::time::Duration;

use common::{deadline, master_config, spawn_drive};
use scarad_drivers::bus::{BusEvent, BusFault, MemoryBus};
use scarad_drivers::Master;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn counted() {
    // `try_with`: the thread-local may be gone while a thread shuts down.
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, SeqCst);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        counted();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        counted();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        counted();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn count_allocations(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.load(SeqCst);
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCATIONS.load(SeqCst) - before
}

#[test]
fn the_counter_sees_allocations() {
    assert!(count_allocations(|| drop(std::hint::black_box(vec![1u8; 16]))) >= 1);
}

#[test]
fn cycles_do_not_allocate() {
    let bus = MemoryBus::new();
    let mut master = Master::new(bus.endpoint(), master_config()).unwrap();
    let drives = [spawn_drive(&bus, 1), spawn_drive(&bus, 2)];
    master.bring_up().unwrap();
    let mut complete = 0;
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
            let fb = master.begin_cycle(deadline_or_short(i)).unwrap();
            complete += usize::from(fb.missing().next().is_none());
            master.finish_cycle(&[0.5, -0.5]).unwrap();
        }
    });
    assert_eq!(n, 0, "allocations on the cycle path");
    assert!(complete > 250, "the drives answered ({complete} complete cycles)");
}

fn deadline_or_short(i: i32) -> std::time::Instant {
    if (150..155).contains(&i) {
        std::time::Instant::now() + Duration::from_millis(3)
    } else {
        deadline()
    }
}
