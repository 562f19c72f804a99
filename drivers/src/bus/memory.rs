//! An in-process broadcast CAN bus.
//!
//! Every endpoint receives every frame the *other* endpoints send, in send order, as on a
//! real bus. Each endpoint has a fixed-capacity inbox allocated when it attaches, so sending
//! and receiving never allocate. Synchronisation is a `Mutex` + `Condvar` per inbox, and a
//! receiver spins on an atomic delivery count for up to [`SPIN`] before it blocks (unless the
//! bus is [`MemoryBus::blocking`]): that is
//! fine for tests and the no-hardware default, but it is a lock on the cycle path, so the
//! real-time guarantees of DESIGN.md §5 hold only on SocketCAN.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use super::{BusError, BusEvent, BusFault, BusFaults, CanBus};
use crate::frame::Frame;

/// Inbox capacity per endpoint when none is given: about 60 cycles of a 2-axis bus.
const DEFAULT_CAPACITY: usize = 256;

/// How long a receiver spins for a frame before it blocks.
const SPIN: Duration = Duration::from_micros(30);

/// A handle on one shared in-memory bus; clone it freely, attach endpoints with
/// [`MemoryBus::endpoint`].
///
/// ```
/// use scarad_drivers::bus::{BusEvent, CanBus, MemoryBus};
/// use scarad_drivers::Frame;
/// use std::time::{Duration, Instant};
///
/// let bus = MemoryBus::new();
/// let mut master = bus.endpoint();
/// let mut drive = bus.endpoint();
/// master.send(&Frame::from_raw(0x080, &[]).unwrap()).unwrap();
/// let got = drive.recv_until(Instant::now() + Duration::from_millis(10)).unwrap();
/// assert!(matches!(got, Some(BusEvent::Frame(f)) if f.id().raw() == 0x080));
/// // The sender does not hear itself.
/// assert_eq!(master.recv_until(Instant::now()).unwrap(), None);
/// ```
#[derive(Clone)]
pub struct MemoryBus {
    hub: Arc<Hub>,
}

struct Hub {
    endpoints: Mutex<Vec<(u64, Arc<Inbox>)>>,
    next_id: AtomicU64,
    capacity: usize,
    /// How long a receiver spins before it blocks.
    spin: Duration,
}

struct Inbox {
    state: Mutex<InboxState>,
    ready: Condvar,
    /// Deliveries so far, readable without the lock: a receiver spins on it for a moment
    /// before it blocks.
    delivered: AtomicU64,
}

struct InboxState {
    events: VecDeque<BusEvent>,
    // Set when a delivery found the inbox full; reported once as `RxOverflow`, like a
    // controller whose receive FIFO overran.
    overflowed: bool,
    // Whether the owner is blocked in `recv_until` and not yet woken: only then does a
    // delivery notify it (a notification costs a system call even when nobody waits).
    waiting: bool,
}

/// One node's attachment to a [`MemoryBus`]. `Send`: move it to the thread that uses it.
pub struct MemoryEndpoint {
    id: u64,
    hub: Arc<Hub>,
    inbox: Arc<Inbox>,
}

// A panic elsewhere while holding a lock must not take the bus down with it: the protected
// data (a queue of `Copy` events) is always consistent.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Inbox {
    fn deliver(&self, event: BusEvent, capacity: usize) {
        let mut st = lock(&self.state);
        if st.events.len() >= capacity {
            st.overflowed = true;
        } else {
            st.events.push_back(event);
        }
        self.delivered.fetch_add(1, Ordering::Release);
        // One wake-up per wait: a waiter that was woken takes every event queued meanwhile.
        let waiting = std::mem::take(&mut st.waiting);
        drop(st);
        if waiting {
            self.ready.notify_one();
        }
    }
}

impl MemoryBus {
    /// A new bus with the default inbox capacity.
    pub fn new() -> Self {
        Self::with_capacity(DEFAULT_CAPACITY)
    }

    /// A new bus whose endpoints each buffer up to `capacity` undelivered events
    /// (at least 1); further frames are dropped and reported as [`BusFault::RxOverflow`].
    pub fn with_capacity(capacity: usize) -> Self {
        Self::built(capacity, SPIN)
    }

    /// A new bus, with the default inbox capacity, whose receivers block at once instead of
    /// spinning first: for clock-paced cycles, which have their period to wait in, where the
    /// spin would only burn the CPU the waiting side leaves idle.
    pub fn blocking() -> Self {
        Self::built(DEFAULT_CAPACITY, Duration::ZERO)
    }

    fn built(capacity: usize, spin: Duration) -> Self {
        let hub =
            Hub { endpoints: Mutex::new(Vec::new()), next_id: AtomicU64::new(0), capacity: capacity.max(1), spin };
        Self { hub: Arc::new(hub) }
    }

    /// Attaches a new endpoint. It receives frames sent after this call.
    pub fn endpoint(&self) -> MemoryEndpoint {
        let inbox = Arc::new(Inbox {
            state: Mutex::new(InboxState {
                events: VecDeque::with_capacity(self.hub.capacity),
                overflowed: false,
                waiting: false,
            }),
            ready: Condvar::new(),
            delivered: AtomicU64::new(0),
        });
        let id = self.hub.next_id.fetch_add(1, Ordering::Relaxed);
        lock(&self.hub.endpoints).push((id, Arc::clone(&inbox)));
        MemoryEndpoint { id, hub: Arc::clone(&self.hub), inbox }
    }

    /// Delivers an event to every endpoint, as if the controllers had reported it
    /// (for testing fault handling, e.g. a bus-off).
    pub fn inject(&self, event: BusEvent) {
        for (_, inbox) in lock(&self.hub.endpoints).iter() {
            inbox.deliver(event, self.hub.capacity);
        }
    }
}

impl Default for MemoryBus {
    fn default() -> Self {
        Self::new()
    }
}

impl MemoryEndpoint {
    /// Delivers `event` to every other endpoint; whether there was one.
    fn broadcast(&self, event: BusEvent) -> bool {
        let endpoints = lock(&self.hub.endpoints);
        let mut delivered = false;
        for (_, inbox) in endpoints.iter().filter(|(id, _)| *id != self.id) {
            inbox.deliver(event, self.hub.capacity);
            delivered = true;
        }
        delivered
    }
}

impl CanBus for MemoryEndpoint {
    fn send_error_report(&mut self, faults: BusFaults) -> Result<(), BusError> {
        self.broadcast(BusEvent::Fault(faults));
        Ok(())
    }

    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        if !self.broadcast(BusEvent::Frame(*frame)) {
            // Alone on the bus nobody acknowledges: a real controller reports exactly this.
            self.inbox.deliver(BusEvent::Fault(BusFault::NoAck.into()), self.hub.capacity);
        }
        Ok(())
    }

    fn recv_until(&mut self, deadline: Instant) -> Result<Option<BusEvent>, BusError> {
        let mut st = lock(&self.inbox.state);
        loop {
            if st.overflowed {
                st.overflowed = false;
                return Ok(Some(BusEvent::Fault(BusFault::RxOverflow.into())));
            }
            if let Some(event) = st.events.pop_front() {
                return Ok(Some(event));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            // The other side of a bus cycle usually answers within microseconds: spin for that
            // long before blocking, so that neither side pays a wake-up (a futex call, and an
            // inter-processor interrupt on another CPU) for it.
            let seen = self.inbox.delivered.load(Ordering::Acquire);
            drop(st);
            let spin_until = deadline.min(now + self.hub.spin);
            while self.inbox.delivered.load(Ordering::Acquire) == seen && Instant::now() < spin_until {
                std::hint::spin_loop();
            }
            st = lock(&self.inbox.state);
            if !st.events.is_empty() || st.overflowed {
                continue;
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            st.waiting = true;
            st = self.inbox.ready.wait_timeout(st, deadline - now).unwrap_or_else(PoisonError::into_inner).0;
            st.waiting = false;
        }
    }
}

impl Drop for MemoryEndpoint {
    fn drop(&mut self) {
        lock(&self.hub.endpoints).retain(|(id, _)| *id != self.id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn frame(id: u16) -> Frame {
        Frame::from_raw(id, &[id as u8]).unwrap()
    }

    #[test]
    fn broadcasts_to_every_other_endpoint_in_order() {
        let bus = MemoryBus::new();
        let mut a = bus.endpoint();
        let mut b = bus.endpoint();
        let mut c = bus.endpoint();
        a.send(&frame(1)).unwrap();
        b.send(&frame(2)).unwrap();
        let now = Instant::now();
        assert_eq!(c.recv_until(now).unwrap(), Some(BusEvent::Frame(frame(1))));
        assert_eq!(c.recv_until(now).unwrap(), Some(BusEvent::Frame(frame(2))));
        assert_eq!(b.recv_until(now).unwrap(), Some(BusEvent::Frame(frame(1))));
        assert_eq!(a.recv_until(now).unwrap(), Some(BusEvent::Frame(frame(2))));
        assert_eq!(a.recv_until(now).unwrap(), None);
    }

    #[test]
    fn receive_waits_for_another_thread_and_times_out() {
        let bus = MemoryBus::new();
        let mut a = bus.endpoint();
        let mut b = bus.endpoint();
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            b.send(&frame(7)).unwrap();
            b
        });
        let got = a.recv_until(Instant::now() + Duration::from_secs(5)).unwrap();
        assert_eq!(got, Some(BusEvent::Frame(frame(7))));
        let _b = t.join().unwrap();
        let start = Instant::now();
        assert_eq!(a.recv_until(start + Duration::from_millis(30)).unwrap(), None);
        assert!(start.elapsed() >= Duration::from_millis(30));
    }

    #[test]
    fn overflow_drops_and_reports_once() {
        let bus = MemoryBus::with_capacity(2);
        let mut a = bus.endpoint();
        let mut b = bus.endpoint();
        for id in 1..=3 {
            a.send(&frame(id)).unwrap();
        }
        let now = Instant::now();
        let fault = BusEvent::Fault(BusFault::RxOverflow.into());
        assert_eq!(b.recv_until(now).unwrap(), Some(fault));
        assert_eq!(b.recv_until(now).unwrap(), Some(BusEvent::Frame(frame(1))));
        assert_eq!(b.recv_until(now).unwrap(), Some(BusEvent::Frame(frame(2))));
        assert_eq!(b.recv_until(now).unwrap(), None);
    }

    #[test]
    fn alone_on_the_bus_reports_no_ack_and_dropped_endpoints_detach() {
        let bus = MemoryBus::new();
        let mut a = bus.endpoint();
        drop(bus.endpoint());
        a.send(&frame(1)).unwrap();
        let got = a.recv_until(Instant::now()).unwrap();
        assert_eq!(got, Some(BusEvent::Fault(BusFault::NoAck.into())));
    }
}
