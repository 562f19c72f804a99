//! The embedded simulated arm (cargo feature `sim`): vcan-sim's arm and drives on the
//! daemon's in-memory bus, in a thread of their own, for `[bus] kind = "sim"`, `scarad demo`
//! and the measurements.

use crate::config::{Config, Pacing};
use crate::realtime::{last_allowed_cpu, make_current_thread_realtime};
use anyhow::Context;
use scarad_drivers::bus::MemoryBus;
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
    thread: std::thread::JoinHandle<()>,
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
                if let Err(e) = vcan_sim::runner::run::<_, std::io::Sink>(
                    &mut sim,
                    &mut endpoint,
                    boot,
                    &stop_thread,
                    &injections,
                    None,
                ) {
                    tracing::error!("embedded simulated arm stopped: {e}");
                }
            })
            .context("spawning the simulated arm's thread")?;
        Ok(EmbeddedSim { stop, thread })
    }

    /// Stops it and waits for its thread.
    pub fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scarad_drivers::bus::{BusEvent, CanBus};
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
        sim.stop();
    }
}
