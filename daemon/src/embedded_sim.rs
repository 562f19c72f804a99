//! The embedded simulated arm (cargo feature `sim`): vcan-sim's arm and drives on the
//! daemon's in-memory bus, in a thread of their own, for `[bus] kind = "sim"`, `scarad demo`
//! and the measurements.

use crate::config::{Config, Pacing};
use crate::realtime::{last_allowed_cpu, make_current_thread_realtime};
use anyhow::Context;
use scarad_drivers::bus::{BusError, BusEvent, BusFaults, CanBus, MemoryBus, MemoryEndpoint};
use scarad_drivers::Frame;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;
use vcan_sim::sim::{Sim, TimeMode};

/// The CPU the simulated drives and the control thread share, clock-paced: `realtime.cpu`, or
/// the last CPU the process may use. Each cycle hands frames from one thread to the other and
/// back; on one CPU a hand-off is a context switch, across two it wakes the other CPU, which
/// on a virtual machine can take milliseconds (measured here: 180 overrun cycles a second and
/// a quarter of the CPU time stolen by the host across CPUs, 1 a second on one). In lockstep
/// both sides spin for the answer and must not share one.
pub fn shared_cpu(config: &Config) -> Option<usize> {
    match config.cycle.pacing {
        Pacing::Clock => config.realtime.cpu.or_else(last_allowed_cpu),
        Pacing::Lockstep => None,
    }
}

/// The simulated arm and its drives on the in-memory bus, in their own thread.
pub struct EmbeddedSim {
    stop: Arc<AtomicBool>,
    /// Gives the bus error frames the drives saw, unless the arm stopped on an error.
    thread: std::thread::JoinHandle<Option<u64>>,
}

impl EmbeddedSim {
    /// Starts the simulated arm on its own endpoint of `bus`.
    pub fn start(config: &Config, bus: &MemoryBus) -> anyhow::Result<EmbeddedSim> {
        let mut endpoint = bus.endpoint();
        let mut sim_config = config.bus.sim.clone().unwrap_or_default();
        sim_config.time.cycle_hz = config.cycle.rate_hz;
        sim_config.drives.nodes = config.drives.nodes;
        // One step of the plant per SYNC, whatever the pacing: clock-paced SYNCs then keep
        // it on the wall clock, and the drives never answer late the way a simulated drive on
        // the wall clock would when the PC is busy (real drives answer in microseconds).
        let mode = TimeMode::Lockstep;
        let stop = Arc::new(AtomicBool::new(false));
        let stop_thread = Arc::clone(&stop);
        let (requests, injections) = std::sync::mpsc::channel();
        let socket = match &config.bus.sim_control_socket {
            Some(path) => Some(
                vcan_sim::control_socket::serve(path, requests)
                    .with_context(|| format!("binding the simulated arm's control socket {}", path.display()))?,
            ),
            None => None,
        };
        // Clock-paced, the simulated drives stand in for hardware, which answers on time
        // whatever else the controller PC does: just below the control thread's priority.
        let priority = (config.cycle.pacing == Pacing::Clock).then(|| (config.realtime.priority - 1).max(1));
        let cpu = shared_cpu(config);
        let thread = std::thread::Builder::new()
            .name("embedded-sim".into())
            .spawn(move || {
                if let Some(priority) = priority {
                    let report = make_current_thread_realtime(priority, cpu, false);
                    if !report.is_complete() {
                        tracing::warn!("simulated drives without real-time priority: {}", report.problems().join("; "));
                    }
                }
                let _socket = socket;
                let mut boot = Vec::new();
                let mut sim = Sim::new(&sim_config, mode, Instant::now(), &mut boot);
                vcan_sim::runner::run::<_, std::io::Sink>(
                    &mut sim,
                    &mut endpoint,
                    boot,
                    &stop_thread,
                    &injections,
                    None,
                )
                .inspect_err(|e| tracing::error!("embedded simulated arm stopped: {e}"))
                .ok()
            })
            .context("spawning the simulated arm's thread")?;
        Ok(EmbeddedSim { stop, thread })
    }

    /// Stops it and waits for its thread; how many bus error frames the drives saw, unless it
    /// stopped on an error of its own (logged).
    pub fn stop(self) -> Option<u64> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().ok().flatten()
    }
}

/// The controller's endpoint of the embedded arm's bus, which takes the arm off the bus before
/// it leaves: alone on it, the drives' last frames would find nobody to acknowledge them, and
/// the arm would log a bus error on some shutdowns.
pub struct ControllerEndpoint {
    endpoint: MemoryEndpoint,
    arm: Option<EmbeddedSim>,
}

impl ControllerEndpoint {
    /// The controller's endpoint of `bus`, and the arm started on it; the endpoint comes first,
    /// so that the drives' boot-up messages find it.
    pub fn start(config: &Config, bus: &MemoryBus) -> anyhow::Result<ControllerEndpoint> {
        let endpoint = bus.endpoint();
        let arm = EmbeddedSim::start(config, bus)?;
        Ok(ControllerEndpoint { endpoint, arm: Some(arm) })
    }

    /// Stops the arm, then leaves the bus; how many bus error frames the drives saw.
    pub fn leave(mut self) -> Option<u64> {
        self.arm.take().and_then(EmbeddedSim::stop)
    }
}

impl Drop for ControllerEndpoint {
    fn drop(&mut self) {
        if let Some(arm) = self.arm.take() {
            arm.stop();
        }
    }
}

impl CanBus for ControllerEndpoint {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        self.endpoint.send(frame)
    }

    fn recv_until(&mut self, deadline: Instant) -> Result<Option<BusEvent>, BusError> {
        self.endpoint.recv_until(deadline)
    }

    fn send_error_report(&mut self, faults: BusFaults) -> Result<(), BusError> {
        self.endpoint.send_error_report(faults)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scarad_drivers::canopen::nmt::{NmtCommand, NmtTarget};
    use scarad_drivers::canopen::{Cob, NodeId};
    use std::time::Duration;

    #[test]
    fn the_configured_drives_boot_on_the_bus_and_the_thread_stops() {
        let mut config = crate::inprocess::sim_config().unwrap();
        config.drives.nodes = [5, 9];
        let bus = MemoryBus::new();
        let mut master = bus.endpoint();
        let sim = EmbeddedSim::start(&config, &bus).unwrap();
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut booted = Vec::new();
        while booted.len() < 2 && Instant::now() < deadline {
            if let Ok(Some(BusEvent::Frame(frame))) = master.recv_until(deadline) {
                // A boot-up message: 0x700 + node, one byte 0x00.
                if let Some(Cob::Heartbeat(node)) = Cob::classify(frame.id()) {
                    if frame.data() == [0] && !booted.contains(&node) {
                        booted.push(node);
                    }
                }
            }
        }
        booted.sort();
        assert_eq!(booted, [NodeId::new(5).unwrap(), NodeId::new(9).unwrap()], "the drives take the daemon's node ids");
        assert_eq!(sim.stop(), Some(0));
    }

    /// The controller leaves the bus only after the arm: the drives' answers to its last SYNC
    /// still find it, as they would on a real bus, where its CAN controller acknowledges them.
    #[test]
    fn the_arm_leaves_the_bus_before_the_controller_and_sees_no_bus_error() {
        let config = crate::inprocess::sim_config().unwrap();
        for _ in 0..20 {
            let bus = MemoryBus::new();
            let mut controller = ControllerEndpoint::start(&config, &bus).unwrap();
            controller.send(&NmtCommand::Start.encode(NmtTarget::All)).unwrap();
            let deadline = Instant::now() + Duration::from_secs(5);
            let mut answered = false;
            while !answered && Instant::now() < deadline {
                controller.send(&Frame::new(Cob::Sync.id(), &[]).unwrap()).unwrap();
                let wait = Instant::now() + Duration::from_millis(20);
                while let Ok(Some(event)) = controller.recv_until(wait) {
                    if let BusEvent::Frame(frame) = event {
                        answered |= matches!(Cob::classify(frame.id()), Some(Cob::Tpdo1(_)));
                    }
                }
            }
            assert!(answered, "the drives answer a SYNC once operational");
            // The last SYNC, answered while the arm stops.
            controller.send(&Frame::new(Cob::Sync.id(), &[]).unwrap()).unwrap();
            assert_eq!(controller.leave(), Some(0));
        }
    }
}
