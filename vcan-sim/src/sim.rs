//! The simulated arm behind its two drives, as the bus sees it: frames in, frames out, with
//! time passed in explicitly so that tests are deterministic. [`crate::runner`] connects it to
//! a real bus.
//!
//! Time modes: in [`TimeMode::Lockstep`] the plant advances exactly one configured cycle per
//! SYNC, so a run does not depend on wall-clock jitter; in [`TimeMode::RealTime`] the plant
//! follows the wall clock like a real arm. Heartbeats and the drives' watchdogs always run on
//! the wall clock, as on real drives.

use crate::drive::homing::HomingParams;
use crate::drive::{Actuals, Drive, DriveParams};
use crate::plant::{Encoder, HoldingBrake, Plant, Realism};
use crate::sim_config::SimConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scarad_control::{Cartesian, JointVector};
use scarad_drivers::canopen::sync::decode_sync;
use scarad_drivers::canopen::{Cob, NodeId};
use scarad_drivers::Frame;
use serde::Deserialize;
use std::f64::consts::TAU;
use std::time::{Duration, Instant};

/// The shortest wall-clock RPDO timeout of a drive in lockstep (ms): longer than a few of the
/// master's 200 ms waits for a dropped TPDO in a row. It catches a dead master whose heartbeat
/// the drive does not consume; one it consumes is caught by its consumer time, and restarts
/// this timeout while it lives.
pub const LOCKSTEP_MIN_RPDO_TIMEOUT_MS: u64 = 1000;

/// How simulated time relates to the wall clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeMode {
    /// One cycle per SYNC.
    Lockstep,
    /// The wall clock.
    RealTime,
}

/// A fault to inject, from the command line or the control socket (JSON, tagged by `fault`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "fault", rename_all = "snake_case", deny_unknown_fields)]
pub enum Injection {
    /// Drop each of the node's TPDOs with this probability (0 stops dropping).
    DropTpdo {
        /// Node id.
        node: u8,
        /// Probability in [0, 1].
        probability: f64,
    },
    /// Delay each of the node's TPDOs with this probability by `delay_ms`.
    DelayTpdo {
        /// Node id.
        node: u8,
        /// Probability in [0, 1].
        probability: f64,
        /// Delay (ms).
        delay_ms: u64,
    },
    /// Silence the node (no heartbeat, no PDOs, no SDO or EMCY: a dead transceiver), or
    /// bring it back.
    Silence {
        /// Node id.
        node: u8,
        /// Whether it is silent.
        silenced: bool,
    },
    /// Raise a drive fault with this EMCY code.
    DriveFault {
        /// Node id.
        node: u8,
        /// CiA 301/402 error code (e.g. 0x2310 over-current).
        code: u16,
    },
    /// Add this many counts to the node's encoder from now on.
    EncoderJump {
        /// Node id.
        node: u8,
        /// Counts.
        counts: i64,
    },
    /// Change the payload at the tip (kg).
    Payload {
        /// New payload (kg).
        kg: f64,
    },
    /// Put an error frame on the bus, as a failing CAN controller reports it (SocketCAN and
    /// vcan pass error frames to every socket that asks for them).
    ErrorFrame {
        /// Which error.
        error: ErrorFrameKind,
    },
}

/// The bus errors an injected error frame can report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorFrameKind {
    /// The controller went bus-off.
    BusOff,
    /// Error-passive.
    ErrorPassive,
    /// Error warning level.
    ErrorWarning,
    /// No acknowledgement of a transmitted frame.
    NoAck,
    /// The controller restarted after bus-off.
    Restarted,
}

impl ErrorFrameKind {
    /// As the drivers' fault set.
    pub fn faults(self) -> scarad_drivers::bus::BusFaults {
        use scarad_drivers::bus::{BusFault, BusFaults};
        BusFaults::NONE.with(match self {
            ErrorFrameKind::BusOff => BusFault::BusOff,
            ErrorFrameKind::ErrorPassive => BusFault::ErrorPassive,
            ErrorFrameKind::ErrorWarning => BusFault::ErrorWarning,
            ErrorFrameKind::NoAck => BusFault::NoAck,
            ErrorFrameKind::Restarted => BusFault::Restarted,
        })
    }
}

/// Per-node fault injection state.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct NodeFaults {
    drop_probability: f64,
    delay: Option<(f64, Duration)>,
    silenced: bool,
    encoder_offset: i64,
}

/// The true state of the arm at a SYNC: what `--record` writes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantSample {
    /// Simulated time (s).
    pub t_s: f64,
    /// Joint positions (rad).
    pub q_rad: [f64; 2],
    /// Joint velocities (rad/s).
    pub qd_rad_s: [f64; 2],
    /// Torque applied over the last cycle (N m).
    pub torque_nm: [f64; 2],
    /// Tip position (m).
    pub tip_m: [f64; 2],
}

/// Both drives and the arm.
#[derive(Debug)]
pub struct Sim {
    drives: [Drive; 2],
    plant: Plant,
    encoder: Encoder,
    mode: TimeMode,
    cycle_s: f64,
    time_s: f64,
    last_advance: Instant,
    faults: [NodeFaults; 2],
    rng: ChaCha8Rng,
    delayed: Vec<(Instant, Frame)>,
    scratch: Vec<Frame>,
    last_torque: [f64; 2],
}

impl Sim {
    /// Powers the drives on (their boot-up messages go to `out`) with the arm at rest at the
    /// configured start. `config` must have been validated.
    pub fn new(config: &SimConfig, mode: TimeMode, now: Instant, out: &mut Vec<Frame>) -> Sim {
        let model = config.arm.model();
        let q0 = model
            .kinematics()
            .inverse(&Cartesian::from(config.start.position_m), config.start.elbow)
            .expect("validated start position");
        let encoder = Encoder::of(&config.encoder, config.seed);
        let limit = config.arm.amplifier_limit_nm;
        let counts_per_rev = encoder.counts_per_rev();
        let d = &config.drives;
        let mut scratch = Vec::new();
        let descriptions = config.drive_descriptions();
        let rated_nm = config.motor_rated_torque_nm();
        let drives = std::array::from_fn(|j| {
            let gear_ratio = d.gear_ratio[j];
            let params = DriveParams {
                rated_torque_mnm: (rated_nm[j] * 1e3).round() as u32,
                // The amplifier's limit at the joint, in ‰ of the motor's rated torque.
                max_torque_permille: (limit[j] / (rated_nm[j] * gear_ratio) * 1e3)
                    .round()
                    .clamp(1.0, f64::from(i16::MAX)) as u16,
                // In lockstep a master's cycle waits out a dropped TPDO on the wall clock (scarad:
                // 200 ms), or a braking re-plan (up to 2 s); the drives judge it by the SYNCs, and
                // by the wall clock only as a backstop for a master that has died: one that has
                // stopped heartbeating too.
                rpdo_timeout: match mode {
                    TimeMode::Lockstep => Duration::from_millis(d.rpdo_timeout_ms.max(LOCKSTEP_MIN_RPDO_TIMEOUT_MS)),
                    TimeMode::RealTime => Duration::from_millis(d.rpdo_timeout_ms),
                },
                heartbeat_feeds_rpdo_timeout: mode == TimeMode::Lockstep,
                rpdo_timeout_syncs: d.rpdo_timeout_syncs,
                quick_stop_deceleration_counts_s2: (d.quick_stop_deceleration_rad_s2[j] * f64::from(counts_per_rev)
                    / TAU)
                    .round()
                    .clamp(1.0, f64::from(u32::MAX)) as u32,
                counts_per_rev,
                gear_ratio,
                quick_stop_damping_nms: d.quick_stop_damping_nms[j],
                quick_stop_done_rad_s: 0.01,
                power_on_counts: d.power_on_counts.filter(|_| d.incremental[j]).map(|counts| counts[j]),
                homing: HomingParams {
                    home_switch_counts: d.home_switch_rad.map(|edge| edge[j] * f64::from(counts_per_rev) / TAU),
                    index_phase_counts: d.index_phase_counts[j],
                    stiffness_nm_per_rad: d.homing_stiffness_nm_per_rad[j],
                },
            };
            let node = NodeId::new(config.drives.nodes[j]).expect("validated node id");
            Drive::power_on(node, params, descriptions[j].clone(), now, &mut scratch)
        });
        out.append(&mut scratch);
        let brakes = std::array::from_fn(|j| {
            (d.brake_torque_nm[j] > 0.0).then(|| HoldingBrake {
                torque_nm: d.brake_torque_nm[j],
                engage_s: d.brake_engage_ms[j] as f64 * 1e-3,
                release_s: d.brake_release_ms[j] as f64 * 1e-3,
            })
        });
        let plant = Plant::new(model, JointVector::<2>::from(limit), encoder.clone(), config.time.plant_substep_s, q0)
            .with_brakes(brakes)
            .with_realism(Realism::of(&config.arm, &config.amplifier));
        Sim {
            drives,
            plant,
            encoder,
            mode,
            cycle_s: 1.0 / config.time.cycle_hz,
            time_s: 0.0,
            last_advance: now,
            faults: [NodeFaults::default(); 2],
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            delayed: Vec::new(),
            scratch,
            last_torque: [0.0; 2],
        }
    }

    /// The arm.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Whether joint `axis`'s brake grips now; `None` without a brake.
    pub fn brake_holds(&self, axis: usize) -> Option<bool> {
        self.plant.brake_holds(axis)
    }

    /// Drive of joint `axis` (0 or 1).
    pub fn drive(&self, axis: usize) -> &Drive {
        &self.drives[axis]
    }

    /// Simulated time (s).
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    fn axis_of(&self, node: u8) -> Result<usize, String> {
        self.drives.iter().position(|d| d.node().raw() == node).ok_or_else(|| format!("no drive with node id {node}"))
    }

    /// Applies a fault injection; an unknown node or an out-of-range value is refused.
    pub fn inject(&mut self, injection: &Injection, out: &mut Vec<Frame>) -> Result<(), String> {
        let probability = |p: f64| {
            if (0.0..=1.0).contains(&p) {
                Ok(p)
            } else {
                Err(format!("probability {p} is not in [0, 1]"))
            }
        };
        match *injection {
            Injection::DropTpdo { node, probability: p } => {
                self.faults[self.axis_of(node)?].drop_probability = probability(p)?;
            }
            Injection::DelayTpdo { node, probability: p, delay_ms } => {
                let p = probability(p)?;
                self.faults[self.axis_of(node)?].delay = (p > 0.0).then(|| (p, Duration::from_millis(delay_ms)));
            }
            Injection::Silence { node, silenced } => self.faults[self.axis_of(node)?].silenced = silenced,
            Injection::DriveFault { node, code } => {
                let axis = self.axis_of(node)?;
                self.drives[axis].raise(code, 0, &mut self.scratch);
                self.update_brakes();
                self.emit(out, None);
            }
            Injection::EncoderJump { node, counts } => self.faults[self.axis_of(node)?].encoder_offset += counts,
            Injection::Payload { kg } => {
                if !(kg.is_finite() && kg >= 0.0) {
                    return Err(format!("payload {kg} kg must be zero or positive"));
                }
                self.plant.model_mut().payload_kg = kg;
            }
            Injection::ErrorFrame { .. } => {
                return Err("an error frame goes on the bus, not into the arm: the runner sends it".into())
            }
        }
        Ok(())
    }

    /// Handles a frame from the master. Returns the plant's true state when the frame was a
    /// SYNC (the recording's row).
    pub fn handle(&mut self, frame: &Frame, now: Instant, out: &mut Vec<Frame>) -> Option<PlantSample> {
        if self.mode == TimeMode::RealTime {
            self.advance_to(now);
        }
        let sample = if Cob::classify(frame.id()) == Some(Cob::Sync) && decode_sync(frame).is_ok() {
            Some(self.sync())
        } else {
            for drive in &mut self.drives {
                drive.handle(frame, now, &mut self.scratch);
            }
            None
        };
        self.update_brakes();
        self.emit(out, Some(now));
        sample
    }

    /// Time-driven duties (heartbeats, watchdogs, delayed frames). Returns when to call again.
    pub fn poll(&mut self, now: Instant, out: &mut Vec<Frame>) -> Option<Instant> {
        if self.mode == TimeMode::RealTime {
            self.advance_to(now);
        }
        let mut next: Option<Instant> = None;
        for drive in &mut self.drives {
            if let Some(t) = drive.poll(now, &mut self.scratch) {
                next = Some(next.map_or(t, |n| n.min(t)));
            }
        }
        self.update_brakes();
        self.emit(out, Some(now));
        let (due, later): (Vec<_>, Vec<_>) = self.delayed.drain(..).partition(|(t, _)| *t <= now);
        self.delayed = later;
        out.extend(due.into_iter().map(|(_, f)| f));
        if let Some(t) = self.delayed.iter().map(|(t, _)| *t).min() {
            next = Some(next.map_or(t, |n| n.min(t)));
        }
        next
    }

    // Each drive's brake output to its joint's brake.
    fn update_brakes(&mut self) {
        for (j, drive) in self.drives.iter().enumerate() {
            self.plant.set_brake(j, drive.brake_engaged());
        }
    }

    fn advance_to(&mut self, now: Instant) {
        let dt = now.saturating_duration_since(self.last_advance).as_secs_f64();
        self.last_advance = now;
        if dt > 0.0 {
            self.advance(dt);
        }
    }

    // The plant under the drives' torques, recomputed at every sub-step as the drives' own
    // loops run; then the drives see where the joints have come to.
    fn advance(&mut self, dt_s: f64) {
        let drives = &mut self.drives;
        let torque = self.plant.advance_with(dt_s, |state, h| {
            JointVector::<2>::from_fn(|j, _| drives[j].motor_torque(state.position[j], state.velocity[j], h))
        });
        self.last_torque = torque.into();
        self.time_s += dt_s;
        let velocity = self.plant.state().velocity;
        for (j, drive) in self.drives.iter_mut().enumerate() {
            drive.settle(velocity[j]);
        }
        self.update_brakes();
    }

    /// A SYNC: (lockstep) advance one cycle, then every drive samples its encoder at this
    /// instant and sends its TPDOs.
    fn sync(&mut self) -> PlantSample {
        if self.mode == TimeMode::Lockstep {
            self.advance(self.cycle_s);
        }
        let counts = self.plant.encoder_counts();
        let state = *self.plant.state();
        let scale = f64::from(self.encoder.counts_per_rev()) / TAU;
        for (j, drive) in self.drives.iter_mut().enumerate() {
            let position = counts[j] + self.faults[j].encoder_offset;
            let actuals = Actuals {
                position_counts: position as i32,
                velocity_counts_s: (state.velocity[j] * scale).round() as i32,
            };
            drive.sync(actuals, &mut self.scratch);
        }
        let tip = self.plant.model().kinematics().forward(&state.position);
        PlantSample {
            t_s: self.time_s,
            q_rad: state.position.into(),
            qd_rad_s: state.velocity.into(),
            torque_nm: self.last_torque,
            tip_m: tip.into(),
        }
    }

    /// Moves the drives' output into `out`, through the injected faults: a silenced node says
    /// nothing; TPDOs may be dropped, or delayed (only with a `now` to delay from).
    fn emit(&mut self, out: &mut Vec<Frame>, now: Option<Instant>) {
        for frame in self.scratch.drain(..) {
            let (node, is_tpdo) = match Cob::classify(frame.id()) {
                Some(Cob::Tpdo1(n) | Cob::Tpdo2(n)) => (n, true),
                Some(Cob::Heartbeat(n) | Cob::Emcy(n) | Cob::SdoResponse(n)) => (n, false),
                _ => {
                    out.push(frame);
                    continue;
                }
            };
            let Some(axis) = self.drives.iter().position(|d| d.node() == node) else {
                out.push(frame);
                continue;
            };
            let faults = self.faults[axis];
            if faults.silenced {
                continue;
            }
            if is_tpdo {
                if faults.drop_probability > 0.0 && self.rng.random::<f64>() < faults.drop_probability {
                    continue;
                }
                if let (Some((p, delay)), Some(now)) = (faults.delay, now) {
                    if self.rng.random::<f64>() < p {
                        self.delayed.push((now + delay, frame));
                        continue;
                    }
                }
            }
            out.push(frame);
        }
    }
}
