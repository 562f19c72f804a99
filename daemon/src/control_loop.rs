//! The real-time control cycle (DESIGN.md §5): SYNC, both TPDOs against a deadline, the
//! supervisor and the controller step, both RPDOs. Commands come in and replies and
//! telemetry go out through wait-free SPSC queues (`rtrb`); nothing here allocates, locks
//! or logs.

use crate::config::{FaultReaction, Pacing};
use crate::messages::{pair, ArmState, Command, Fault, Refusal, Reply, Request, Telemetry};
use crate::realtime::sleep_until;
use scarad_control::{
    Braking, BrakingReplan, Controller, JogSpace, JointVector, Mode, Modification, Motion, MotionKind, TwoLink,
    REPLAN_LATENCY_S,
};
use scarad_drivers::bus::{BusFault, CanBus};
use scarad_drivers::cia402::{DriveState, DriveTarget};
use scarad_drivers::{Feedback, Master, Traffic};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The drives must reach Operation Enabled within this many cycles of `enable`.
const ENABLE_TIMEOUT_CYCLES: u64 = 2000;
/// After a stop request, how many cycles the loop keeps running to disable the drives.
const SHUTDOWN_CYCLES: u32 = 200;
/// Both drives must report Operation Enabled this many cycles in a row before the arm is
/// Holding: longer than a command takes to reach a drive and its effect to come back in a
/// TPDO (RPDO applied at the next SYNC), so an earlier disable still in flight is seen.
const ENABLED_CONFIRM_CYCLES: u32 = 4;
/// A motion has ended when the arm has been in position this many cycles in a row (passing
/// through the target while still moving does not count).
const SETTLED_CYCLES: u32 = 20;

/// What the supervisor checks, in the control thread's units.
#[derive(Debug, Clone, Copy)]
pub struct Supervision {
    /// Soft limits (rad).
    pub joint_min_rad: JointVector<2>,
    /// Soft limits (rad).
    pub joint_max_rad: JointVector<2>,
    /// Following error limit (rad).
    pub following_error_rad: JointVector<2>,
    /// A motion has ended when every joint is this close to its final setpoint (rad).
    pub in_position_rad: JointVector<2>,
    /// Joint deceleration for jog braking (rad/s²).
    pub joint_accel_rad_s2: JointVector<2>,
    /// Tip deceleration for Cartesian jog braking (m/s²).
    pub tip_accel_m_s2: f64,
    /// Elbow distance from a singularity (rad).
    pub singularity_margin_rad: f64,
    /// Consecutive missing TPDO cycles that make a fault.
    pub missing_tpdo_fault_cycles: u32,
    /// Whether error-passive is a fault.
    pub error_passive_is_fault: bool,
    /// Torque off or quick stop.
    pub reaction: FaultReaction,
}

/// The queues' ends owned by the control thread.
pub struct Queues {
    /// Commands in.
    pub commands: rtrb::Consumer<Request>,
    /// Replies out.
    pub replies: rtrb::Producer<Reply>,
    /// Telemetry out.
    pub telemetry: rtrb::Producer<Telemetry>,
    /// Braking re-plans the controller asks for, out to the planner thread.
    pub replans: rtrb::Producer<BrakingReplan>,
    /// The planner thread's answers.
    pub brakings: rtrb::Consumer<Braking>,
    /// The planner thread, to wake when a request is pushed.
    pub planner: std::thread::Thread,
}

/// The control thread's state.
pub struct ControlLoop<B: CanBus> {
    master: Master<B, 2>,
    controller: Controller,
    kinematics: TwoLink,
    supervision: Supervision,
    period: Duration,
    pacing: Pacing,
    tpdo_deadline: Duration,
    state: ArmState,
    fault: Option<Fault>,
    cycle: u64,
    enable_started: u64,
    enabled_cycles: u32,
    missing_cycles: [u32; 2],
    last_position: JointVector<2>,
    /// The controller's last velocity estimate (rad/s), to bridge a missing TPDO.
    last_velocity: JointVector<2>,
    jog_lease: Option<Instant>,
    telemetry_drops: u64,
    settled_cycles: u32,
    /// The master's traffic when the loop took over (bring-up's SDOs are not the cycle's).
    traffic_at_start: Traffic,
    /// The cycle a braking re-plan was asked for in, while its answer is outstanding.
    replan_asked_in: Option<u64>,
    /// Lockstep: the cycles after its request that a re-plan is installed in
    /// ([`REPLAN_LATENCY_S`] of simulated time).
    lockstep_replan_cycles: u64,
}

/// Lockstep: how long the control thread waits for the planner's answer once it is due; past
/// this the planner is taken to be stuck and its answer is installed whenever it comes.
const LOCKSTEP_REPLAN_WAIT: Duration = Duration::from_secs(2);

impl<B: CanBus> ControlLoop<B> {
    /// A loop over a brought-up master; the drives are disabled at the first cycles.
    pub fn new(
        master: Master<B, 2>,
        controller: Controller,
        supervision: Supervision,
        period: Duration,
        pacing: Pacing,
        tpdo_deadline: Duration,
    ) -> Self {
        let kinematics = controller.config().kinematics;
        let mut master = master;
        master.set_all_targets(DriveTarget::Disabled);
        let traffic_at_start = master.traffic();
        ControlLoop {
            master,
            controller,
            kinematics,
            supervision,
            period,
            pacing,
            tpdo_deadline,
            state: ArmState::Disabled,
            fault: None,
            cycle: 0,
            enable_started: 0,
            enabled_cycles: 0,
            missing_cycles: [0; 2],
            last_position: JointVector::zeros(),
            last_velocity: JointVector::zeros(),
            jog_lease: None,
            telemetry_drops: 0,
            settled_cycles: 0,
            traffic_at_start,
            replan_asked_in: None,
            lockstep_replan_cycles: (REPLAN_LATENCY_S / period.as_secs_f64()).ceil() as u64,
        }
    }

    /// The controller's configuration.
    pub fn controller_config(&self) -> &scarad_control::ControllerConfig {
        self.controller.config()
    }

    /// Runs cycles until `stop` is set, then disables the drives and returns the master (so
    /// the caller can stop the bus cleanly).
    pub fn run(mut self, queues: &mut Queues, stop: &AtomicBool) -> Master<B, 2> {
        let mut deadline = Instant::now() + self.period;
        let mut shutdown_cycles = 0;
        loop {
            let woke = match self.pacing {
                Pacing::Clock => {
                    sleep_until(deadline);
                    Instant::now()
                }
                Pacing::Lockstep => {
                    let now = Instant::now();
                    deadline = now;
                    now
                }
            };
            let latency = woke.saturating_duration_since(deadline);
            let stopping = stop.load(Ordering::Relaxed);
            if stopping {
                // SIGTERM: stop the motion and disable the drives, then leave.
                if self.state.is_powered() || self.state == ArmState::Enabling {
                    self.state = ArmState::Disabled;
                }
                self.master.set_all_targets(DriveTarget::Disabled);
                shutdown_cycles += 1;
            } else {
                self.handle_commands(queues);
            }
            let telemetry = self.cycle_once(woke, latency);
            self.exchange_replans(queues);
            if queues.telemetry.push(telemetry).is_err() {
                self.telemetry_drops += 1;
            }
            if stopping && (self.drives_disabled(&telemetry) || shutdown_cycles > SHUTDOWN_CYCLES) {
                return self.master;
            }
            match self.pacing {
                Pacing::Clock => {
                    deadline += self.period;
                    let now = Instant::now();
                    if now > deadline {
                        // Overran: skip the missed periods instead of bursting.
                        let behind = (now - deadline).as_nanos() / self.period.as_nanos().max(1);
                        deadline += self.period * (behind as u32 + 1);
                    }
                }
                Pacing::Lockstep => {}
            }
        }
    }

    /// Hands the controller's braking re-plan to the planner thread, and the planner's answer
    /// to the controller (which ignores one for a motion that has ended). Once per cycle, after
    /// [`ControlLoop::cycle_once`].
    ///
    /// Clock-paced, an answer is installed in the cycle it arrives in. In lockstep simulated
    /// time runs as fast as the cycles do, so the planner's wall-clock milliseconds would be a
    /// random number of cycles: there the answer is installed [`REPLAN_LATENCY_S`] of simulated
    /// time after the request, as offline, and the cycle waits for it if it is late (a bounded
    /// wait: lockstep is for simulated arms only).
    pub fn exchange_replans(&mut self, queues: &mut Queues) {
        let answer = match (self.pacing, self.replan_asked_in) {
            (Pacing::Lockstep, Some(asked)) if self.cycle < asked + self.lockstep_replan_cycles => None,
            (Pacing::Lockstep, Some(_)) => {
                let waited = wait_for_answer(&mut queues.brakings, LOCKSTEP_REPLAN_WAIT);
                if waited.is_none() {
                    tracing::warn!("the planner did not answer a braking re-plan within {LOCKSTEP_REPLAN_WAIT:?}");
                    self.replan_asked_in = None;
                }
                waited
            }
            _ => queues.brakings.pop().ok(),
        };
        if let Some(braking) = answer {
            self.controller.install_braking(&braking);
            self.replan_asked_in = None;
        }
        if queues.replans.slots() > 0 {
            if let Some(replan) = self.controller.take_braking_replan() {
                // A slot is free and this thread is the only producer: the push succeeds.
                let _ = queues.replans.push(replan);
                // A futex wake, no allocation or lock; rare (a few per path).
                queues.planner.unpark();
                self.replan_asked_in = Some(self.cycle);
            }
        }
    }

    fn drives_disabled(&self, t: &Telemetry) -> bool {
        // Switch On Disabled: the power stage is off, not only the torque.
        t.drive_state.iter().all(|s| {
            matches!(s, Some(DriveState::SwitchOnDisabled | DriveState::Fault | DriveState::NotReadyToSwitchOn))
        })
    }

    fn handle_commands(&mut self, queues: &mut Queues) {
        while let Ok(request) = queues.commands.pop() {
            let result = self.apply(request.command);
            // Commands act in the coming cycle, whose telemetry is numbered cycle + 1.
            let _ = queues.replies.push(Reply { id: request.id, cycle: self.cycle + 1, result });
        }
    }

    fn latched(&self) -> Result<(), Refusal> {
        match self.state {
            ArmState::Fault | ArmState::EStop => Err(Refusal::Latched { state: self.state }),
            _ => Ok(()),
        }
    }

    /// Applies one command to the state machine.
    pub fn apply(&mut self, command: Command) -> Result<(), Refusal> {
        use ArmState::*;
        let wrong = |state, needs| Err(Refusal::WrongState { state, needs });
        match command {
            Command::EStop => {
                self.react(None);
                self.state = EStop;
                Ok(())
            }
            Command::Reset => match self.state {
                Fault | EStop => {
                    for axis in 0..2 {
                        self.master.request_fault_reset(axis);
                    }
                    self.fault = None;
                    self.missing_cycles = [0; 2];
                    self.master.set_all_targets(DriveTarget::Disabled);
                    self.state = Disabled;
                    Ok(())
                }
                state => wrong(state, "a fault or e-stop to reset"),
            },
            Command::Enable => {
                self.latched()?;
                match self.state {
                    Disabled => {
                        self.master.set_all_targets(DriveTarget::Enabled);
                        self.enable_started = self.cycle;
                        self.enabled_cycles = 0;
                        self.state = Enabling;
                        Ok(())
                    }
                    Enabling | Holding | Moving | Jogging | Stopping => Ok(()),
                    state => wrong(state, "Disabled"),
                }
            }
            Command::Disable => {
                self.latched()?;
                self.master.set_all_targets(DriveTarget::Disabled);
                self.controller.start(Motion::Hold);
                self.state = Disabled;
                Ok(())
            }
            Command::Start(motion) => {
                self.latched()?;
                if self.state != Holding {
                    return wrong(self.state, "Holding (enabled and at rest)");
                }
                if let Motion::Path(path) = &motion {
                    if !path.planned_for(self.controller.config().mode) {
                        return Err(Refusal::Unsupported(
                            "the path was planned for another controller mode; send it again",
                        ));
                    }
                }
                self.controller.start(motion);
                self.state = Moving;
                Ok(())
            }
            Command::Jog { motion, lease_until } => {
                self.latched()?;
                let Motion::Jog(jog) = motion else { return wrong(self.state, "a jog motion") };
                match (self.state, self.controller.jog()) {
                    (Jogging, Some(current)) if current.space == jog.space => {
                        self.controller.set_jog_target(jog.target);
                    }
                    (Holding, _) => {
                        self.controller.start(motion);
                        self.state = Jogging;
                    }
                    (state, _) => return wrong(state, "Holding, or jogging in the same space"),
                }
                self.jog_lease = Some(lease_until);
                Ok(())
            }
            Command::Stop => match self.state {
                Moving | Jogging => {
                    self.controller.stop();
                    self.state = Stopping;
                    Ok(())
                }
                Holding | Stopping | Disabled => Ok(()),
                state => wrong(state, "a motion to stop"),
            },
            Command::SetMode(Mode::Topp) if self.controller.config().nominal_model.is_none() => {
                Err(Refusal::Unsupported("topp needs a full rigid-body model of the arm, which scarad does not have"))
            }
            Command::SetMode(mode) => match self.state {
                Disabled | Holding => {
                    self.set_mode(mode);
                    Ok(())
                }
                state => wrong(state, "Disabled or Holding"),
            },
        }
    }

    fn set_mode(&mut self, mode: Mode) {
        let mut config = *self.controller.config();
        config.mode = mode;
        let hold = self.controller.setpoint().position;
        // The configuration was accepted with another mode; the mode changes nothing it checks.
        self.controller = Controller::new(config, hold).expect("validated configuration");
        if self.state == ArmState::Holding {
            self.controller.reset(self.last_position);
        }
    }

    /// Takes the torque off (or quick-stops) and latches `fault`.
    fn react(&mut self, fault: Option<Fault>) {
        let target = match self.supervision.reaction {
            FaultReaction::TorqueOff => DriveTarget::Disabled,
            FaultReaction::QuickStop => DriveTarget::QuickStop,
        };
        self.master.set_all_targets(target);
        self.controller.start(Motion::Hold);
        self.jog_lease = None;
        if fault.is_some() {
            self.fault = fault;
            self.state = ArmState::Fault;
        }
    }

    fn raise(&mut self, fault: Fault) {
        if !matches!(self.state, ArmState::Fault | ArmState::EStop) {
            self.react(Some(fault));
        }
    }

    /// Faults seen in this cycle's feedback.
    fn supervise_feedback(&mut self, feedback: &Feedback<2>) {
        if feedback.faults.contains(BusFault::BusOff) {
            self.raise(Fault::BusOff);
        }
        if self.supervision.error_passive_is_fault && feedback.faults.contains(BusFault::ErrorPassive) {
            self.raise(Fault::ErrorPassive);
        }
        for (axis, drive) in feedback.drives.iter().enumerate() {
            let node = drive.node.raw();
            if let Some(emcy) = drive.emergency.filter(|e| !e.is_reset()) {
                self.raise(Fault::DriveFault { node, code: emcy.code });
            }
            if drive.lost {
                self.raise(Fault::DriveLost { node });
            }
            self.missing_cycles[axis] = if drive.missing { self.missing_cycles[axis] + 1 } else { 0 };
            if self.missing_cycles[axis] >= self.supervision.missing_tpdo_fault_cycles {
                self.raise(Fault::MissingTpdo { node, cycles: self.missing_cycles[axis] });
            }
            let in_fault = drive.sample.is_some_and(|s| s.state == Some(DriveState::Fault));
            if in_fault && self.state != ArmState::Disabled {
                self.raise(Fault::DriveFault { node, code: 0 });
            }
        }
    }

    /// Stops a jog whose lease lapsed or that would coast past a limit.
    fn guard_jog(&mut self, now: Instant) {
        let Some(&jog) = self.controller.jog() else { return };
        if self.jog_lease.is_some_and(|lease| now > lease) {
            self.controller.set_jog_target(JointVector::zeros());
            self.jog_lease = None;
            return;
        }
        let s = &self.supervision;
        let setpoint = self.controller.setpoint();
        let ok = match jog.space {
            JogSpace::Joint => {
                let v = setpoint.velocity;
                let stop = setpoint.position + v.component_mul(&v.abs()).component_div(&(s.joint_accel_rad_s2 * 2.0));
                (0..2).all(|j| stop[j] >= s.joint_min_rad[j] && stop[j] <= s.joint_max_rad[j])
            }
            JogSpace::Cartesian => {
                let tip = self.kinematics.forward(&setpoint.position);
                let v = self.kinematics.jacobian(&setpoint.position) * setpoint.velocity;
                let stop = tip + v * (v.norm() / (2.0 * s.tip_accel_m_s2));
                self.kinematics
                    .inverse(&stop, scarad_control::Elbow::of(&setpoint.position))
                    .and_then(|q| self.kinematics.check_away_from_singularity(&q, s.singularity_margin_rad).map(|_| q))
                    .is_ok_and(|q| (0..2).all(|j| q[j] >= s.joint_min_rad[j] && q[j] <= s.joint_max_rad[j]))
            }
        };
        if !ok {
            self.controller.set_jog_target(JointVector::zeros());
        }
    }

    /// One cycle: SYNC and TPDOs, supervision, the controller, RPDOs. Returns the telemetry.
    pub fn cycle_once(&mut self, woke: Instant, latency: Duration) -> Telemetry {
        let feedback = match self.master.begin_cycle(woke + self.tpdo_deadline) {
            Ok(f) => Some(f),
            Err(_) => {
                self.raise(Fault::BusSend);
                None
            }
        };
        let tpdo_wait = feedback.as_ref().map_or(Duration::ZERO, |f| f.tpdo_wait);
        let mut drive_state = [None; 2];
        let mut missing = [true; 2];
        if let Some(feedback) = &feedback {
            self.supervise_feedback(feedback);
            for (axis, drive) in feedback.drives.iter().enumerate() {
                missing[axis] = drive.missing;
                if let Some(sample) = drive.sample {
                    self.last_position[axis] = sample.position_rad;
                    drive_state[axis] = sample.state;
                } else {
                    // A missed sample (tolerated up to missing_tpdo_fault_cycles): carry the
                    // joint on at its last velocity, so that the DOB and the modifier do not
                    // see a stop followed by a double step.
                    self.last_position[axis] += self.last_velocity[axis] * self.period.as_secs_f64();
                }
            }
        }
        let q = self.last_position;
        let both_enabled = drive_state.iter().all(|s| *s == Some(DriveState::OperationEnabled));

        if self.state == ArmState::Enabling {
            self.enabled_cycles = if both_enabled { self.enabled_cycles + 1 } else { 0 };
            if self.enabled_cycles >= ENABLED_CONFIRM_CYCLES {
                self.controller.reset(q);
                self.state = ArmState::Holding;
            } else if self.cycle - self.enable_started > ENABLE_TIMEOUT_CYCLES {
                self.raise(Fault::EnableTimeout);
            }
        }
        if self.state.is_powered() {
            // A drive that reports anything but Operation Enabled left it by itself (its own
            // safety reaction); a missing report is the missing-TPDO counter's business.
            let left = (0..2).find(|&a| drive_state[a].is_some_and(|s| s != DriveState::OperationEnabled));
            if let Some(axis) = left {
                let node = self.master.drive_config(axis).map_or(0, |c| c.node.raw());
                self.raise(Fault::DriveFault { node, code: 0 });
            }
        }

        let mut torque = JointVector::<2>::zeros();
        let mut step = None;
        if self.state.is_powered() {
            self.guard_jog(woke);
            let out = self.controller.step(&q);
            self.last_velocity = out.velocity_rad_s;
            let s = self.supervision;
            for j in 0..2 {
                let error = (out.setpoint.position[j] - q[j]).abs();
                if error > s.following_error_rad[j] {
                    self.raise(Fault::FollowingError { joint: j as u8 + 1, error_rad: error });
                } else if q[j] < s.joint_min_rad[j] || q[j] > s.joint_max_rad[j] {
                    self.raise(Fault::SoftLimit { joint: j as u8 + 1, position_rad: q[j] });
                }
            }
            if self.state.is_powered() {
                torque = out.torque_nm;
                let error = (out.setpoint.position - q).abs();
                let in_position = (0..2).all(|j| error[j] <= s.in_position_rad[j]);
                self.settled_cycles = if in_position { self.settled_cycles + 1 } else { 0 };
                let in_position = self.settled_cycles >= SETTLED_CYCLES;
                self.state = match out.motion {
                    // A motion ends when the arm is in position, not when its setpoint stops.
                    MotionKind::Hold if self.state != ArmState::Holding && !in_position => self.state,
                    MotionKind::Hold => ArmState::Holding,
                    MotionKind::Stopping => ArmState::Stopping,
                    MotionKind::Jog if self.state == ArmState::Stopping => ArmState::Stopping,
                    MotionKind::Jog => ArmState::Jogging,
                    MotionKind::Path | MotionKind::Joint | MotionKind::Identify => ArmState::Moving,
                };
            }
            step = Some(out);
        }
        if self.master.finish_cycle(&[torque[0], torque[1]]).is_err() {
            self.raise(Fault::BusSend);
        }
        let compute = woke.elapsed();
        self.cycle += 1;
        let kin = &self.kinematics;
        let tip = kin.forward(&q);
        let rest = scarad_control::TaskSample::at_rest(tip);
        let correction = step.and_then(|o| o.serd_correction).map(|e| e.correction);
        let guard_stop = step.is_some_and(|o| o.guard_stop);
        let (setpoint, reference, modified, disturbance, velocity, modification, at_limit) = match &step {
            Some(o) => (
                o.setpoint.position,
                o.reference,
                o.modified,
                o.disturbance_nm,
                o.velocity_rad_s,
                o.modification,
                o.at_limit,
            ),
            None => (q, rest, rest, JointVector::zeros(), JointVector::zeros(), Modification::Nominal, [false; 2]),
        };
        Telemetry {
            cycle: self.cycle,
            t_s: self.cycle as f64 * self.period.as_secs_f64(),
            state: self.state,
            fault: self.fault,
            mode: self.controller.config().mode,
            motion: self.controller.motion_kind(),
            q_rad: pair(&q),
            qd_rad_s: pair(&velocity),
            torque_nm: pair(&torque),
            disturbance_nm: pair(&disturbance),
            setpoint_rad: pair(&setpoint),
            reference_m: pair(&reference.position),
            modified_m: pair(&modified.position),
            modified_speed_m_s: modified.velocity.norm(),
            reference_speed_m_s: reference.velocity.norm(),
            modified_accel_m_s2: pair(&modified.acceleration),
            tip_m: pair(&tip),
            alpha: modification.alpha(),
            saturated: modification.is_saturated(),
            at_limit,
            guard_stop,
            drive_state,
            missing,
            latency_us: latency.as_secs_f64() * 1e6,
            compute_us: compute.as_secs_f64() * 1e6,
            tpdo_wait_us: tpdo_wait.as_secs_f64() * 1e6,
            bus_bits: self.master.traffic().since(&self.traffic_at_start).bits(),
            overrun: self.pacing == Pacing::Clock && compute > self.period,
            telemetry_drops: self.telemetry_drops,
            identified_tip_mass_kg: correction.map(|c| c.tip_mass_kg),
            identified_coupling_kgm2: correction.map(|c| c.coupling_kgm2),
        }
    }
}

/// The planner's next answer, waiting for it up to `limit` (lockstep only: yields the CPU to
/// the planner and the simulated drives meanwhile, allocates nothing).
fn wait_for_answer(brakings: &mut rtrb::Consumer<Braking>, limit: Duration) -> Option<Braking> {
    let until = Instant::now() + limit;
    loop {
        if let Ok(braking) = brakings.pop() {
            return Some(braking);
        }
        if Instant::now() >= until {
            return None;
        }
        std::thread::sleep(Duration::from_micros(50));
    }
}
