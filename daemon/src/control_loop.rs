//! The real-time control cycle (DESIGN.md §5): SYNC, both TPDOs against a deadline, the
//! supervisor and the controller step, both RPDOs. Commands come in and replies and
//! telemetry go out through wait-free SPSC queues (`rtrb`); nothing here allocates, locks
//! or logs.

use crate::config::Pacing;
use crate::messages::{pair, ArmState, Command, Fault, HomingError, Refusal, Reply, Request, Telemetry};
use crate::realtime::sleep_until;
use crate::supervisor::{Effects, MotionAction, Observation, Order, Supervisor, SupervisorConfig};
use anyhow::Context;
use scarad_control::{
    Braking, BrakingInstall, BrakingReplan, Controller, JointVector, Mode, Modification, Motion, MotionKind,
    StepOutput, TwoLink, REPLAN_LATENCY_S,
};
use scarad_drivers::bus::{BusFault, CanBus};
use scarad_drivers::cia402::{DriveState, DriveTarget, Statusword, HOMING_ATTAINED};
use scarad_drivers::service_sdo::ServiceRequest;
use scarad_drivers::{Feedback, HomingFailure, Master, Traffic};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A motion has ended when the arm has been in position this many cycles in a row after its
/// setpoint came to rest (tracking a moving setpoint inside the band does not count).
const SETTLED_CYCLES: u32 = 20;
/// How far (rad, 0.5°) the measured position may go past a soft limit before it is a fault:
/// motions are shaped to stop at the limits, so this is the tracking error's allowance while
/// they brake onto it, well inside the arm's hard stops.
pub const SOFT_LIMIT_OVERTRAVEL_RAD: f64 = 0.008_726_646_259_971_648;
/// A shutdown's controlled stop and brake engagement may take this long; then the torque
/// goes off whatever the arm does.
const SHUTDOWN_STOP_LIMIT: Duration = Duration::from_millis(1000);
/// ... and the drives have this long after that to confirm it, silent drives included.
const SHUTDOWN_LIMIT: Duration = Duration::from_millis(1500);
/// A stop whose speed has not fallen by [`SLOWING_FRACTION`] within this long no longer slows.
const SLOWING_WINDOW: Duration = Duration::from_millis(100);
/// ... by this fraction of the lowest speed seen.
const SLOWING_FRACTION: f64 = 0.02;
/// The main thread must take the telemetry at least this often while the arm is powered:
/// a daemon that no longer reads it neither answers clients nor records.
const TELEMETRY_CONSUMER_TIMEOUT: Duration = Duration::from_secs(1);

/// How long a shutdown has taken on the arm's clock, which its limits are for. Clock-paced
/// that is the wall clock. In lockstep it is the simulated time, which a loaded machine slows
/// down (a slow simulated stop is not cut short), but a cycle the drives did not answer in
/// counts the wall time it took (silent drives end the shutdown in time).
#[derive(Debug, Clone, Copy)]
struct ShutdownClock {
    asked: Instant,
    simulated: Duration,
    counted_to: Instant,
}

impl ShutdownClock {
    fn new(asked: Instant) -> Self {
        ShutdownClock { asked, simulated: Duration::ZERO, counted_to: asked }
    }

    /// Counts a cycle that ended `now`, in which the drives `answered` or not.
    fn count_cycle(&mut self, period: Duration, answered: bool, now: Instant) {
        self.simulated += if answered { period } else { now.saturating_duration_since(self.counted_to) };
        self.counted_to = now;
    }

    fn elapsed(&self, pacing: Pacing, now: Instant) -> Duration {
        match pacing {
            Pacing::Clock => now.saturating_duration_since(self.asked),
            Pacing::Lockstep => self.simulated,
        }
    }
}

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
    /// Consecutive missing TPDO cycles that make a fault.
    pub missing_tpdo_fault_cycles: u32,
    /// Whether error-passive is a fault.
    pub error_passive_is_fault: bool,
    /// The state machine's timing and options.
    pub supervisor: SupervisorConfig,
    /// Each joint homed by its drive: how long its homing may take (`drives.homing`).
    pub homing_timeout: [Option<Duration>; 2],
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
    supervisor: Supervisor,
    period: Duration,
    pacing: Pacing,
    tpdo_deadline: Duration,
    cycle: u64,
    missing_cycles: [u32; 2],
    /// How far past its soft limits each joint may be (rad): how far it was when the drives
    /// were enabled, shrinking as a recovery jog brings it in.
    limit_excess_allowed: JointVector<2>,
    last_position: JointVector<2>,
    /// The controller's last velocity estimate (rad/s), to bridge a missing TPDO.
    last_velocity: JointVector<2>,
    jog_lease: Option<Instant>,
    telemetry_drops: u64,
    /// The telemetry queue's free slots after the last push, and when the main thread was
    /// last seen taking from it.
    telemetry_free: usize,
    telemetry_taken_at: Instant,
    settled_cycles: u32,
    /// The shutdown, once asked for.
    shutdown: Option<ShutdownClock>,
    /// During a stop: the lowest speed seen (rad/s, the faster joint's) and the cycle it was
    /// seen in.
    stop_progress: (f64, u64),
    /// The master's traffic when the loop took over (bring-up's SDOs are not the cycle's).
    traffic_at_start: Traffic,
    /// The cycle a braking re-plan was asked for in, while its answer is outstanding.
    replan_asked_in: Option<u64>,
    /// Lockstep: the cycles after its request that a re-plan is installed in
    /// ([`REPLAN_LATENCY_S`] of simulated time).
    lockstep_replan_cycles: u64,
    /// The request whose service SDO transfer is in progress.
    service_asked_by: Option<u64>,
    /// The joints still to home in the homing under way (`scaractl home`), and those homed.
    homing_pending: [bool; 2],
    homed: [bool; 2],
    /// Where the joint being homed was when its run started (rad, as its encoder read then).
    homing_from: f64,
    /// The last cycle left the arm at rest with nothing to follow: lockstep then keeps the
    /// wall clock.
    idle: bool,
}

/// Whether a drive reporting `state` has its power stage off, not only its torque (Switch On
/// Disabled, Fault, Not Ready).
fn power_stage_off(state: Option<DriveState>) -> bool {
    matches!(state, Some(DriveState::SwitchOnDisabled | DriveState::Fault | DriveState::NotReadyToSwitchOn))
}

/// Under lockstep pacing the loop starts once the drives have sent nothing for this long...
const LOCKSTEP_QUIET: Duration = Duration::from_millis(20);
/// ... or this long after the bring-up, whichever comes first.
const LOCKSTEP_QUIET_LIMIT: Duration = Duration::from_secs(1);

/// Lockstep: how long the control thread waits for the planner's answer once it is due; past
/// this the planner is taken to be stuck and its answer is installed whenever it comes.
const LOCKSTEP_REPLAN_WAIT: Duration = Duration::from_secs(2);

impl<B: CanBus> ControlLoop<B> {
    /// A loop over `master`, whose drives [`ControlLoop::bring_up`] brings up.
    pub fn new(
        master: Master<B, 2>,
        controller: Controller,
        supervision: Supervision,
        period: Duration,
        pacing: Pacing,
        tpdo_deadline: Duration,
    ) -> Self {
        let kinematics = controller.config().kinematics;
        let traffic_at_start = master.traffic();
        ControlLoop {
            master,
            controller,
            kinematics,
            supervisor: Supervisor::new(supervision.supervisor),
            supervision,
            period,
            pacing,
            tpdo_deadline,
            cycle: 0,
            missing_cycles: [0; 2],
            limit_excess_allowed: JointVector::zeros(),
            last_position: JointVector::zeros(),
            last_velocity: JointVector::zeros(),
            jog_lease: None,
            telemetry_drops: 0,
            telemetry_free: usize::MAX,
            telemetry_taken_at: Instant::now(),
            settled_cycles: 0,
            shutdown: None,
            stop_progress: (f64::INFINITY, 0),
            traffic_at_start,
            replan_asked_in: None,
            lockstep_replan_cycles: (REPLAN_LATENCY_S / period.as_secs_f64()).ceil() as u64,
            service_asked_by: None,
            homing_pending: [false; 2],
            homed: [false; 2],
            homing_from: 0.0,
            idle: false,
        }
    }

    /// Brings the drives from power-on to Operation Enabled ([`Master::bring_up`]), then asks
    /// them to disable at the first cycles: enabling is the operator's. Call it right before
    /// [`ControlLoop::run`], on the thread that runs it: the drives are then enabled, and a
    /// drive's RPDO watchdog or heartbeat consumer faults it if the cycles do not follow at once
    /// (inside a loaded User-Mode Linux, the set-up of the control thread between the two took
    /// longer than the simulated drives' 100 ms). Blocks for up to the bring-up's timeouts.
    pub fn bring_up(&mut self) -> anyhow::Result<()> {
        let report = |step: scarad_drivers::BringUpStep| tracing::info!("bring-up: {step}");
        self.master.bring_up_reporting(report).context("bringing up the drives")?;
        if self.pacing == Pacing::Lockstep {
            // Bring-up runs its cycles on the wall clock: a simulated arm slower than that answers
            // their SYNCs late, and lockstep must start on its answer to its own SYNC.
            let quiet =
                self.master.await_quiet(LOCKSTEP_QUIET, LOCKSTEP_QUIET_LIMIT).context("bringing up the drives")?;
            if !quiet {
                tracing::warn!("the simulated drives did not go quiet after the bring-up");
            }
        }
        self.master.set_all_targets(DriveTarget::Disabled);
        self.traffic_at_start = self.master.traffic();
        Ok(())
    }

    /// The controller's configuration.
    pub fn controller_config(&self) -> &scarad_control::ControllerConfig {
        self.controller.config()
    }

    /// Runs cycles until `stop` is set, then stops the motion under control, closes the
    /// brakes, disables the drives and returns the master (so the caller can stop the bus
    /// cleanly): within `SHUTDOWN_LIMIT`, the drives silent or not.
    pub fn run(mut self, queues: &mut Queues, stop: &AtomicBool) -> Master<B, 2> {
        let mut deadline = Instant::now() + self.period;
        loop {
            let woke = match self.pacing {
                Pacing::Clock => {
                    sleep_until(deadline);
                    Instant::now()
                }
                Pacing::Lockstep => {
                    // While nothing moves, simulated time keeps the wall clock: an idle
                    // lockstep daemon does not spin.
                    if self.idle {
                        sleep_until(deadline);
                    }
                    let now = Instant::now();
                    deadline = now;
                    now
                }
            };
            let latency = woke.saturating_duration_since(deadline);
            if stop.load(Ordering::Relaxed) && self.shutdown.is_none() {
                self.shutdown = Some(ShutdownClock::new(woke));
            }
            self.handle_commands(queues);
            let shutting_down = self.shutdown.map(|s| s.elapsed(self.pacing, woke));
            if shutting_down.is_some_and(|t| t > SHUTDOWN_STOP_LIMIT) && !self.supervisor.is_shut_down() {
                // The stop takes too long: torque off now.
                let effects = self.supervisor.power_off();
                self.carry_out(effects, None);
            }
            let telemetry = self.cycle_once(woke, latency);
            if let Some(shutdown) = self.shutdown.as_mut() {
                shutdown.count_cycle(self.period, telemetry.missing.iter().all(|m| !m), Instant::now());
            }
            self.idle = telemetry.motion == MotionKind::Hold
                && matches!(
                    telemetry.state,
                    ArmState::Disabled | ArmState::Holding | ArmState::Fault | ArmState::EStop
                );
            self.exchange_replans(queues);
            self.push_telemetry(queues, telemetry, woke);
            if let Some(t) = shutting_down {
                let off = self.supervisor.is_shut_down() && self.drives_disabled(&telemetry);
                if off || t > SHUTDOWN_LIMIT {
                    return self.master;
                }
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
                Pacing::Lockstep => deadline += self.period,
            }
        }
    }

    /// Queues the cycle's telemetry, and faults (category 1) if the main thread has not taken
    /// any for [`TELEMETRY_CONSUMER_TIMEOUT`] while the arm is powered.
    fn push_telemetry(&mut self, queues: &mut Queues, telemetry: Telemetry, now: Instant) {
        let free = queues.telemetry.slots();
        if free > self.telemetry_free || free == queues.telemetry.buffer().capacity() {
            self.telemetry_taken_at = now;
        }
        if queues.telemetry.push(telemetry).is_err() {
            self.telemetry_drops += 1;
        }
        self.telemetry_free = queues.telemetry.slots();
        let lost = now.saturating_duration_since(self.telemetry_taken_at) > TELEMETRY_CONSUMER_TIMEOUT;
        // Shutting down, the main thread stops taking it on purpose while this thread stops.
        if lost && self.supervisor.is_powered() && self.shutdown.is_none() {
            self.raise(Fault::TelemetryLost);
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
                let waited = wait_for_answer(&mut queues.brakings, &mut self.master, LOCKSTEP_REPLAN_WAIT);
                if waited.is_none() {
                    tracing::warn!("the planner did not answer a braking re-plan within {LOCKSTEP_REPLAN_WAIT:?}");
                    self.replan_asked_in = None;
                }
                waited
            }
            _ => queues.brakings.pop().ok(),
        };
        if let Some(braking) = answer {
            if self.controller.install_braking(&braking) == BrakingInstall::Unbrakeable {
                // The path cannot be braked on as the arm was identified: it is stopping along
                // itself; the fault stops it at the admissible deceleration and latches.
                self.raise(Fault::Planner);
            }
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
        t.drive_state.iter().all(|s| power_stage_off(*s))
    }

    fn handle_commands(&mut self, queues: &mut Queues) {
        if let Some(id) = self.service_asked_by {
            if let Some(outcome) = self.master.take_service_outcome() {
                self.service_asked_by = None;
                let reply = Reply { id, cycle: self.cycle, result: Ok(()), service: Some(outcome) };
                let _ = queues.replies.push(reply);
            }
        }
        while let Ok(request) = queues.commands.pop() {
            if let Command::Sdo { axis, request: transfer, moves_the_arm } = request.command {
                match self.start_service(axis, transfer, moves_the_arm) {
                    Ok(()) => self.service_asked_by = Some(request.id),
                    Err(refusal) => {
                        let reply = Reply { id: request.id, cycle: self.cycle, result: Err(refusal), service: None };
                        let _ = queues.replies.push(reply);
                    }
                }
                continue;
            }
            let result = self.apply(request.command);
            // Commands act in the coming cycle, whose telemetry is numbered cycle + 1.
            let _ = queues.replies.push(Reply { id: request.id, cycle: self.cycle + 1, result, service: None });
        }
    }

    /// Starts a service SDO transfer; a write that could move the arm only while every drive's
    /// power stage is off, as the drives report it, and the supervisor keeps it off.
    fn start_service(&mut self, axis: usize, request: ServiceRequest, moves_the_arm: bool) -> Result<(), Refusal> {
        let drives_off = (0..2).all(|a| power_stage_off(self.master.drive_state(a)));
        if moves_the_arm && !(self.supervisor.is_off() && drives_off) {
            return Err(Refusal::WrongState {
                state: self.supervisor.state(),
                needs: "every drive disabled: this object could move the arm",
            });
        }
        if self.service_asked_by.is_some() || !self.master.start_service(axis, request) {
            return Err(Refusal::Unsupported("another SDO transfer is in progress; try again"));
        }
        Ok(())
    }

    /// Applies one command: the supervisor decides, the loop carries it out.
    pub fn apply(&mut self, command: Command) -> Result<(), Refusal> {
        if let Some(answer) = self.homing_command(&command) {
            return answer;
        }
        let order = match &command {
            Command::Enable if self.unhomed().is_some() => {
                return Err(Refusal::Unsupported("a joint homed by its drive is not homed yet: `scaractl home` first"));
            }
            Command::Enable => Order::Enable,
            Command::Disable => Order::Disable,
            Command::Start(motion) => {
                if let Motion::Path(path) = motion {
                    if !path.planned_for(self.controller.config().mode) {
                        return Err(Refusal::Unsupported(
                            "the path was planned for another controller mode; send it again",
                        ));
                    }
                }
                let planned_s = motion.planned_duration_s().unwrap_or(0.0);
                Order::Start { planned_cycles: (planned_s / self.period.as_secs_f64()).ceil() as u64 }
            }
            Command::Jog { motion: Motion::Jog(jog), recover, .. } => Order::Jog {
                renew: self.controller.jog().is_some_and(|current| current.space == jog.space),
                recover: *recover,
            },
            Command::Jog { .. } => return Err(Refusal::Unsupported("a jog command carries a jog")),
            Command::Stop => Order::Stop,
            Command::EStop => Order::EStop,
            Command::Reset => Order::Reset,
            Command::SetMode(Mode::Topp) if self.controller.config().nominal_model.is_none() => {
                return Err(Refusal::Unsupported(
                    "topp needs a full rigid-body model of the arm, which scarad does not have",
                ));
            }
            Command::SetMode(_) => Order::SetMode,
            Command::Sdo { .. } => return Err(Refusal::Unsupported("an SDO transfer is answered when it ends")),
            Command::Home => unreachable!("homing_command answers it"),
        };
        let effects = self.supervisor.on_command(order)?;
        self.carry_out(effects, Some(&command));
        match command {
            Command::SetMode(mode) => self.set_mode(mode),
            Command::Jog { lease_until, .. } => self.jog_lease = Some(lease_until),
            _ => {}
        }
        Ok(())
    }

    /// Whether a homing is under way.
    fn homing(&self) -> bool {
        self.homing_pending.contains(&true) || self.master.homing_axis().is_some()
    }

    /// A joint homed by its drive that is not homed.
    fn unhomed(&self) -> Option<usize> {
        (0..2).find(|&j| self.supervision.homing_timeout[j].is_some() && !self.homed[j])
    }

    /// `home` starts a homing from Disabled; while one runs, stop, disable and e-stop end it
    /// (an e-stop also takes the torque off at once) and nothing else is taken.
    fn homing_command(&mut self, command: &Command) -> Option<Result<(), Refusal>> {
        if !self.homing() {
            return match command {
                Command::Home if !self.supervision.homing_timeout.iter().any(Option::is_some) => {
                    Some(Err(Refusal::Unsupported("no joint is homed by its drive (`drives.homing`)")))
                }
                Command::Home if self.supervisor.state() != ArmState::Disabled => {
                    Some(Err(Refusal::WrongState { state: self.supervisor.state(), needs: "disabled" }))
                }
                Command::Home => {
                    self.homing_pending = self.supervision.homing_timeout.map(|t| t.is_some());
                    self.homed = [false; 2];
                    Some(Ok(()))
                }
                _ => None,
            };
        }
        match command {
            Command::Stop | Command::Disable => {
                self.end_homing();
                Some(Ok(()))
            }
            Command::EStop => {
                self.end_homing();
                self.master.set_all_targets(DriveTarget::Disabled);
                None
            }
            _ => Some(Err(Refusal::WrongState { state: ArmState::Homing, needs: "the homing to end (or `stop`)" })),
        }
    }

    fn end_homing(&mut self) {
        self.homing_pending = [false; 2];
        self.master.abort_homing();
    }

    /// Moves the homing on by one cycle: the next joint's run, and each run's end. A failed
    /// run is a fault (the run has left its drive disabled).
    fn run_homing(&mut self, now: Instant, statuswords: &[Option<Statusword>; 2]) {
        let stopping = self.supervisor.fault().is_some() || self.supervisor.state() == ArmState::EStop;
        if stopping || self.shutdown.is_some() {
            self.end_homing();
        }
        if self.master.homing_axis().is_none() {
            if let Some(axis) = (0..2).find(|&a| self.homing_pending[a]) {
                let timeout = self.supervision.homing_timeout[axis].expect("pending joints have one");
                self.master.start_homing(axis, timeout);
                self.homing_from = self.last_position[axis];
            }
        }
        let Some(axis) = self.master.homing_axis() else { return };
        // Searching (homing not attained: the drive's count has not been re-referenced), the
        // joint may not travel further than its whole soft-limit range: a switch or index it
        // does not find is not searched for into the hard stops.
        let searching = statuswords[axis].is_some_and(|s| s.0 & HOMING_ATTAINED == 0);
        let range = self.supervision.joint_max_rad[axis] - self.supervision.joint_min_rad[axis];
        let too_far = (self.last_position[axis] - self.homing_from).abs() > range;
        if searching && too_far && self.supervisor.fault().is_none() {
            self.end_homing();
            let node = self.master.drive_config(axis).map_or(0, |c| c.node.raw());
            self.raise(Fault::Homing { node, error: HomingError::Travel });
        }
        // Also after an abort: the run ends the drive disabled and back in CST.
        match self.master.poll_homing(now) {
            None => {}
            Some(Ok(())) => {
                self.homed[axis] = true;
                self.homing_pending[axis] = false;
            }
            Some(Err(HomingFailure::Aborted { .. })) => {}
            Some(Err(failure)) => {
                self.homing_pending = [false; 2];
                let node = self.master.drive_config(axis).map_or(0, |c| c.node.raw());
                self.raise(Fault::Homing { node, error: HomingError::of(&failure) });
            }
        }
    }

    /// Does what the supervisor decided; `command` is the one it decided on, if any.
    fn carry_out(&mut self, effects: Effects, command: Option<&Command>) {
        if effects.reset_drives {
            for axis in 0..2 {
                self.master.request_fault_reset(axis);
            }
            self.missing_cycles = [0; 2];
        }
        if let Some(target) = effects.drives {
            self.master.set_all_targets(target);
        }
        if let Some(engaged) = effects.brakes_engaged {
            self.set_brakes(engaged);
        }
        let Some(action) = effects.motion else { return };
        match (action, command) {
            (MotionAction::Follow, Some(Command::Start(motion) | Command::Jog { motion, .. })) => {
                self.controller.start(*motion);
            }
            (MotionAction::RenewJog, Some(Command::Jog { motion: Motion::Jog(jog), .. })) => {
                self.controller.set_jog_target(jog.target);
            }
            (MotionAction::Reset, _) => {
                self.controller.reset(self.last_position);
                self.limit_excess_allowed = self.limit_excess(&self.last_position);
            }
            (MotionAction::Hold, _) => {
                self.controller.start(Motion::Hold);
                self.jog_lease = None;
            }
            (MotionAction::Stop, _) => self.controller.stop(),
            (MotionAction::ControlledStop { along_path }, _) => {
                self.controller.controlled_stop(along_path);
                self.jog_lease = None;
            }
            // The supervisor only follows or renews what a command carries.
            (MotionAction::Follow | MotionAction::RenewJog, _) => {}
        }
    }

    /// Closes or opens the holding brakes (the master ignores a joint without one).
    fn set_brakes(&mut self, engaged: bool) {
        for axis in 0..2 {
            self.master.set_brake(axis, engaged);
        }
    }

    /// Whether the arm, while it stops, has slowed down lately ([`SLOWING_WINDOW`]).
    fn slowing(&mut self, stopping: bool) -> bool {
        if !stopping {
            self.stop_progress = (f64::INFINITY, self.cycle);
            return false;
        }
        let speed = self.last_velocity.amax();
        if speed < self.stop_progress.0 * (1.0 - SLOWING_FRACTION) {
            self.stop_progress = (speed, self.cycle);
        }
        let window = (SLOWING_WINDOW.as_secs_f64() / self.period.as_secs_f64()).ceil() as u64;
        self.cycle.saturating_sub(self.stop_progress.1) <= window
    }

    /// Whether a joint is outside its soft limits where motions start from, as the requests'
    /// validation sees it: the setpoint, or the arm before the drives are enabled (the
    /// controller then starts from it).
    fn outside_limits(&self, q: &JointVector<2>) -> bool {
        let from = if self.supervisor.is_powered() { &self.controller.setpoint().position } else { q };
        self.limit_excess(from).iter().any(|e| *e > 0.0)
    }

    /// How far each joint is past its soft limits (rad; zero inside).
    fn limit_excess(&self, q: &JointVector<2>) -> JointVector<2> {
        let s = &self.supervision;
        JointVector::from_fn(|j, _| (s.joint_min_rad[j] - q[j]).max(q[j] - s.joint_max_rad[j]).max(0.0))
    }

    fn set_mode(&mut self, mode: Mode) {
        let mut config = *self.controller.config();
        config.mode = mode;
        let hold = self.controller.setpoint().position;
        // The configuration was accepted with another mode; the mode changes nothing it checks.
        self.controller = Controller::new(config, hold).expect("validated configuration");
        if self.supervisor.is_powered() {
            self.controller.reset(self.last_position);
        }
    }

    fn raise(&mut self, fault: Fault) {
        if let Fault::DriveLost { node } = fault {
            // A drive that went away may have restarted: its incremental encoder no longer
            // knows where it is.
            let lost = (0..2).filter(|&a| self.master.drive_config(a).is_some_and(|c| c.node.raw() == node));
            lost.for_each(|a| self.homed[a] = false);
        }
        let effects = self.supervisor.on_fault(fault);
        self.carry_out(effects, None);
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
            if in_fault && self.supervisor.state() != ArmState::Disabled {
                self.raise(Fault::DriveFault { node, code: 0 });
            }
        }
    }

    /// The following error and the soft limits after a step. Motions are shaped to stay within
    /// the limits (a jog stops on them), so a setpoint outside them is a fault, and so is an arm
    /// more than [`SOFT_LIMIT_OVERTRAVEL_RAD`] outside them. A joint found outside its limits
    /// when the drives were enabled may stay as far out as it was: a recovery jog brings it in,
    /// and the allowance shrinks with it.
    fn supervise_motion(&mut self, out: &StepOutput, q: &JointVector<2>) {
        let commanded = self.limit_excess(&out.setpoint.position);
        self.limit_excess_allowed = self.limit_excess_allowed.zip_map(&commanded, f64::min);
        let measured = self.limit_excess(q);
        // A jog ends at the edge of reach by itself; anything else was validated not to get there.
        if out.reference_unreachable && out.motion != MotionKind::Jog {
            self.raise(Fault::Unreachable);
        }
        for j in 0..2 {
            let joint = j as u8 + 1;
            let error = (out.setpoint.position[j] - q[j]).abs();
            let allowed = self.limit_excess_allowed[j];
            if error > self.supervision.following_error_rad[j] {
                self.raise(Fault::FollowingError { joint, error_rad: error });
            } else if commanded[j] > allowed || measured[j] > allowed + SOFT_LIMIT_OVERTRAVEL_RAD {
                self.raise(Fault::SoftLimit { joint, position_rad: q[j] });
            }
        }
    }

    /// Brings a jog whose lease lapsed to rest. (The jog itself stops at the soft limits.)
    fn expire_jog_lease(&mut self, now: Instant) {
        if self.jog_lease.is_some_and(|lease| now > lease) {
            self.controller.set_jog_target(JointVector::zeros());
            self.jog_lease = None;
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
        let mut position_counts = [None; 2];
        let mut drive_velocity_rad_s = [None; 2];
        let mut statuswords = [None; 2];
        let mut missing = [true; 2];
        if let Some(feedback) = &feedback {
            self.supervise_feedback(feedback);
            for (axis, drive) in feedback.drives.iter().enumerate() {
                missing[axis] = drive.missing;
                if let Some(sample) = drive.sample {
                    self.last_position[axis] = sample.position_rad;
                    drive_state[axis] = sample.state;
                    position_counts[axis] = Some(sample.raw.position);
                    drive_velocity_rad_s[axis] = sample.velocity_rad_s;
                    statuswords[axis] = Some(sample.statusword);
                } else {
                    // A missed sample (tolerated up to missing_tpdo_fault_cycles): carry the
                    // joint on at its last velocity, so that the DOB and the modifier do not
                    // see a stop followed by a double step.
                    self.last_position[axis] += self.last_velocity[axis] * self.period.as_secs_f64();
                }
            }
        }
        self.run_homing(woke, &statuswords);
        let q = self.last_position;
        let both_enabled = drive_state.iter().all(|s| *s == Some(DriveState::OperationEnabled));

        if self.supervisor.is_powered() {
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
        let mut settled = false;
        if self.supervisor.is_powered() {
            self.expire_jog_lease(woke);
            let out = self.controller.step(&q);
            self.last_velocity = out.velocity_rad_s;
            self.supervise_motion(&out, &q);
            if self.supervisor.is_powered() {
                torque = out.torque_nm;
                let error = (out.setpoint.position - q).abs();
                // A motion ends when the arm has been in position for a while after its setpoint
                // stopped, not when the setpoint stops: a stiff servo tracks a moving setpoint
                // inside the band, and the stop's last torque step can still push a joint out.
                let in_position =
                    out.motion == MotionKind::Hold && (0..2).all(|j| error[j] <= self.supervision.in_position_rad[j]);
                self.settled_cycles = if in_position { self.settled_cycles + 1 } else { 0 };
                settled = self.settled_cycles >= SETTLED_CYCLES;
            }
            step = Some(out);
        } else {
            self.settled_cycles = 0;
        }
        let stopping = step.is_some_and(|o| o.motion == MotionKind::Stopping);
        let seen = Observation {
            cycle: self.cycle,
            drives_enabled: both_enabled,
            settled,
            motion_stopping: stopping,
            outside_limits: self.outside_limits(&q),
            slowing: self.slowing(stopping),
            shutdown: self.shutdown.is_some(),
        };
        let effects = self.supervisor.on_feedback(&seen);
        self.carry_out(effects, None);
        if !self.supervisor.is_powered() {
            // The torque went off in this cycle's feedback (a disable's brakes have closed): no
            // torque is commanded, and the telemetry says so.
            torque = JointVector::zeros();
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
        let (setpoint, reference, modified, disturbance, estimated, velocity, holding, modification, at_limit) =
            match &step {
                Some(o) => (
                    o.setpoint.position,
                    o.reference,
                    o.modified,
                    o.disturbance_nm,
                    o.position_rad,
                    o.velocity_rad_s,
                    o.holding,
                    o.modification,
                    o.at_limit,
                ),
                None => (
                    q,
                    rest,
                    rest,
                    JointVector::zeros(),
                    q,
                    JointVector::zeros(),
                    [false; 2],
                    Modification::Nominal,
                    [false; 2],
                ),
            };
        Telemetry {
            cycle: self.cycle,
            t_s: self.cycle as f64 * self.period.as_secs_f64(),
            state: if self.homing() { ArmState::Homing } else { self.supervisor.state() },
            fault: self.supervisor.fault(),
            stop_category: self.supervisor.stop_category(),
            mode: self.controller.config().mode,
            motion: self.controller.motion_kind(),
            q_rad: pair(&q),
            q_est_rad: pair(&estimated),
            qd_rad_s: pair(&velocity),
            holding,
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
            position_counts,
            drive_velocity_rad_s,
            homed: [0, 1].map(|j| self.supervision.homing_timeout[j].map(|_| self.homed[j])),
            missing,
            brake_engaged: [0, 1].map(|axis| self.master.brake_engaged(axis)),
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
/// the planner and the simulated drives meanwhile, allocates nothing). The master's heartbeat
/// goes on, so the drives do not take a master that is waiting for its planner for lost.
fn wait_for_answer<B: CanBus>(
    brakings: &mut rtrb::Consumer<Braking>,
    master: &mut Master<B, 2>,
    limit: Duration,
) -> Option<Braking> {
    const SLICE: Duration = Duration::from_millis(1);
    let until = Instant::now() + limit;
    loop {
        if let Ok(braking) = brakings.pop() {
            return Some(braking);
        }
        let now = Instant::now();
        if now >= until {
            return None;
        }
        // A bus error here is the next cycle's to meet and report.
        if master.idle(now + SLICE).is_err() {
            std::thread::sleep(SLICE);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lockstep_shutdown_counts_simulated_time_and_the_wall_time_of_unanswered_cycles() {
        let asked = Instant::now();
        let period = Duration::from_millis(1);
        let mut clock = ShutdownClock::new(asked);
        // Three answered cycles on a machine so loaded each took 50 ms.
        for i in 1..=3 {
            clock.count_cycle(period, true, asked + Duration::from_millis(50 * i));
        }
        let now = asked + Duration::from_millis(150);
        assert_eq!(clock.elapsed(Pacing::Lockstep, now), Duration::from_millis(3));
        assert_eq!(clock.elapsed(Pacing::Clock, now), Duration::from_millis(150));
        // A cycle that waited 200 ms for silent drives counts those 200 ms.
        clock.count_cycle(period, false, now + Duration::from_millis(200));
        assert_eq!(clock.elapsed(Pacing::Lockstep, now), Duration::from_millis(203));
    }
}
