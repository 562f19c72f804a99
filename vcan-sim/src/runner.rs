//! Runs a [`Sim`] on a CAN bus until told to stop: receives with a deadline, serves the
//! drives' timers, applies fault injections, records the true plant state.

use crate::sim::{Injection, PlantSample, Sim};
use scarad_drivers::bus::{BusError, BusEvent, CanBus};
use scarad_drivers::Frame;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender};
use std::time::{Duration, Instant};

/// The longest the loop blocks, so that stop requests and injections are seen promptly.
const MAX_WAIT: Duration = Duration::from_millis(5);
/// Longer than this between two polls, the simulator itself has stalled.
const STALL: Duration = Duration::from_millis(20);
/// After a stall at most this many queued events are taken before the watchdogs run.
const MAX_BACKLOG: usize = 32;

/// What the control socket asks of the running simulation.
#[derive(Debug, Clone, PartialEq)]
pub enum ControlRequest {
    /// Inject a fault.
    Inject(Injection),
    /// Report each drive's CiA 402 state, latched fault, applied torque and whether its
    /// joint's brake grips (null without one).
    Drives,
}

/// A control request with the channel its answer goes back on.
pub type InjectionRequest = (ControlRequest, Sender<Result<serde_json::Value, String>>);

/// Writes `--record`'s CSV: one row per SYNC.
pub struct Recorder<W: Write> {
    writer: csv::Writer<W>,
}

impl<W: Write> Recorder<W> {
    /// A recorder writing the header now.
    pub fn new(sink: W) -> csv::Result<Self> {
        let mut writer = csv::Writer::from_writer(sink);
        writer.write_record([
            "t_s",
            "q1_rad",
            "q2_rad",
            "qd1_rad_s",
            "qd2_rad_s",
            "tau1_nm",
            "tau2_nm",
            "tip_x_m",
            "tip_y_m",
        ])?;
        Ok(Recorder { writer })
    }

    /// One row.
    pub fn write(&mut self, s: &PlantSample) -> csv::Result<()> {
        let values = [
            s.t_s,
            s.q_rad[0],
            s.q_rad[1],
            s.qd_rad_s[0],
            s.qd_rad_s[1],
            s.torque_nm[0],
            s.torque_nm[1],
            s.tip_m[0],
            s.tip_m[1],
        ];
        self.writer.write_record(values.map(|v| v.to_string()))
    }

    /// Flushes what was written.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.writer.flush()
    }
}

fn drives_report(sim: &Sim) -> serde_json::Value {
    let drives: Vec<_> = (0..2)
        .map(|axis| {
            let d = sim.drive(axis);
            serde_json::json!({
                "node": d.node().raw(),
                "state": format!("{:?}", d.state()),
                "fault": d.fault().map(|f| f.code),
                "torque_nm": d.torque_nm(),
                "rated_torque_mnm": d.od().int(0x6076, 0),
                "max_torque_permille": d.od().int(0x6072, 0),
                "brake_holds": sim.brake_holds(axis),
            })
        })
        .collect();
    serde_json::json!({ "ok": true, "time_s": sim.time_s(), "drives": drives })
}

fn send_all<B: CanBus>(bus: &mut B, out: &mut Vec<Frame>) {
    for frame in out.drain(..) {
        if let Err(e) = bus.send(&frame) {
            // A drive whose transmit queue is full loses the frame, as on a real bus.
            tracing::warn!("could not send {frame:?}: {e}");
        }
    }
}

/// Runs until `stop` is set, or the bus has no other endpoint left; returns how many bus error
/// frames reached the drives. `out` holds frames already due (the drives' boot-up messages).
pub fn run<B: CanBus, W: Write>(
    sim: &mut Sim,
    bus: &mut B,
    mut out: Vec<Frame>,
    stop: &AtomicBool,
    injections: &Receiver<InjectionRequest>,
    mut recorder: Option<&mut Recorder<W>>,
) -> Result<u64, BusError> {
    let mut faults_seen = 0u64;
    let mut last_poll = None;
    'run: while !stop.load(Ordering::Relaxed) {
        while let Ok((request, reply)) = injections.try_recv() {
            let result = match request {
                ControlRequest::Inject(Injection::ErrorFrame { error }) => {
                    tracing::info!("injecting an error frame: {error:?}");
                    bus.send_error_report(error.faults())
                        .map(|()| serde_json::json!({ "ok": true }))
                        .map_err(|e| e.to_string())
                }
                ControlRequest::Inject(injection) => {
                    let result = sim.inject(&injection, &mut out);
                    match &result {
                        Ok(()) => tracing::info!("injected {injection:?}"),
                        Err(e) => tracing::warn!("refused injection {injection:?}: {e}"),
                    }
                    result.map(|()| serde_json::json!({ "ok": true }))
                }
                ControlRequest::Drives => Ok(drives_report(sim)),
            };
            let _ = reply.send(result);
        }
        // At the start and after a stall of its own (a loaded machine, a slow disk under the
        // recording), what is queued is taken before the watchdogs judge the master on it: a heartbeat
        // waiting in the queue is a master alive, not one lost. (Only then: in lockstep the
        // master answers at once, and a queue taken to the end would starve the watchdogs and
        // the drives' own heartbeats.)
        if last_poll.is_none_or(|at: Instant| at.elapsed() > STALL) {
            for _ in 0..MAX_BACKLOG {
                match bus.recv_until(Instant::now()) {
                    Ok(Some(event)) => take(sim, bus, event, &mut out, &mut recorder, &mut faults_seen),
                    Ok(None) => break,
                    Err(BusError::Disconnected) => break 'run,
                    Err(e) => return Err(e),
                }
            }
        }
        let now = Instant::now();
        last_poll = Some(now);
        let next = sim.poll(now, &mut out).map_or(now + MAX_WAIT, |t| t.min(now + MAX_WAIT));
        send_all(bus, &mut out);
        match bus.recv_until(next) {
            Ok(Some(event)) => take(sim, bus, event, &mut out, &mut recorder, &mut faults_seen),
            Ok(None) => {}
            Err(BusError::Disconnected) => break 'run,
            Err(e) => return Err(e),
        }
    }
    if !stop.load(Ordering::Relaxed) {
        tracing::info!("the bus has no other endpoint left; stopping");
    }
    if let Some(r) = recorder {
        if let Err(e) = r.flush() {
            tracing::error!("flushing the recording failed: {e}");
        }
    }
    tracing::info!("stopped after {:.3} s of simulated time ({faults_seen} bus error frames)", sim.time_s());
    Ok(faults_seen)
}

/// Hands one received event to the simulator, records the sample a SYNC gives and sends the
/// simulator's answers.
fn take<B: CanBus, W: Write>(
    sim: &mut Sim,
    bus: &mut B,
    event: BusEvent,
    out: &mut Vec<Frame>,
    recorder: &mut Option<&mut Recorder<W>>,
    faults_seen: &mut u64,
) {
    match event {
        BusEvent::Frame(frame) => {
            if let Some(sample) = sim.handle(&frame, Instant::now(), out) {
                if let Some(r) = recorder.as_deref_mut() {
                    if let Err(e) = r.write(&sample) {
                        tracing::error!("recording failed: {e}");
                    }
                }
            }
        }
        BusEvent::Fault(faults) => {
            *faults_seen += 1;
            tracing::warn!("bus error frame: {faults:?}");
        }
    }
    send_all(bus, out);
}
