//! The arm's state machine, pure: it is told the operator's orders ([`Supervisor::on_command`]),
//! the faults the control loop found ([`Supervisor::on_fault`]) and what each cycle's feedback
//! says ([`Supervisor::on_feedback`]), and returns the [`Effects`] for the loop to carry out on
//! the drives, their brakes and the controller. It reads no clock and touches no bus, so every
//! transition is a unit test (`tests`, the whole table).
//!
//! Fault reactions follow the stop categories of IEC 60204-1 §9.2.2 (DESIGN.md §5.4):
//! - category 0 where the drives may no longer take torque (a drive fault, a lost drive, bus-off,
//!   missing TPDOs): torque off at once and the brakes closed;
//! - category 1 where they still do (following error, soft limit, a motion that does not settle,
//!   a lost telemetry consumer, a planner failure, shutdown): a controlled stop at the largest
//!   admissible deceleration, then hold (`faults.after_stop = "hold"`, category 2 in effect) or
//!   close the brakes and take the torque off (`"disable"`). A category-1 stop that has not come
//!   to rest by its deadline becomes a category-0 stop.
//!
//! A fault and an e-stop are latched until `reset`.

pub use crate::config::AfterStop;
use crate::messages::{ArmState, Fault, Refusal, StopCategory};
use scarad_drivers::cia402::DriveTarget;

/// The supervisor's timing and options, in cycles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorConfig {
    /// The drives must reach Operation Enabled within this many cycles of `enable`.
    pub enable_timeout_cycles: u64,
    /// ... and report it this many cycles in a row (an earlier disable may still be in flight).
    pub enabled_confirm_cycles: u32,
    /// The joints have holding brakes.
    pub brakes: bool,
    /// A brake closes this many cycles after it is told to (its engage delay).
    pub brake_engage_cycles: u64,
    /// ... and opens this many cycles after it is told to (its release delay).
    pub brake_release_cycles: u64,
    /// After a category-1 stop for a fault.
    pub after_stop: AfterStop,
    /// A motion must be in position this many cycles after its planned end.
    pub settle_timeout_cycles: u64,
    /// A stop (commanded, or category 1) must have come to rest this many cycles after it
    /// began: the braking time from the speed limits, plus the settle timeout.
    pub stop_timeout_cycles: u64,
}

/// An order from a client, as the state machine sees it (the motion it carries stays with the
/// control loop).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Enable the drives and hold.
    Enable,
    /// Stop whatever moves, close the brakes, take the torque off.
    Disable,
    /// Start a validated motion planned to take `planned_cycles`.
    Start {
        /// Its planned duration (cycles).
        planned_cycles: u64,
    },
    /// Start a jog (`renew`: the one running in the same space), or a recovery jog.
    Jog {
        /// A renewal of the jog being followed.
        renew: bool,
        /// A recovery jog, the only motion allowed while a joint is outside its soft limits.
        recover: bool,
    },
    /// A controlled stop of the motion at its own deceleration.
    Stop,
    /// Emergency stop: category 0, latched.
    EStop,
    /// Clear a latched fault or e-stop.
    Reset,
    /// Switch the controller's mode.
    SetMode,
}

/// What the controller is to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionAction {
    /// Start the ordered motion.
    Follow,
    /// Renew the jog with the ordered target.
    RenewJog,
    /// Forget all state and hold where the arm is (the drives have just been enabled).
    Reset,
    /// Hold the current setpoint.
    Hold,
    /// Stop the motion at its own deceleration (a client's `stop`).
    Stop,
    /// Stop at the largest admissible deceleration (category 1): along the path for a path,
    /// unless the arm is off it (`along_path` false), per joint otherwise.
    ControlledStop {
        /// Brake along the path, if the motion is one.
        along_path: bool,
    },
}

/// What the control loop is to do after an event. Everything `None` (the default) changes
/// nothing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Effects {
    /// The drives' new CiA 402 target.
    pub drives: Option<DriveTarget>,
    /// Close (`true`) or open the holding brakes.
    pub brakes_engaged: Option<bool>,
    /// What the controller is to do.
    pub motion: Option<MotionAction>,
    /// Send the drives a fault reset.
    pub reset_drives: bool,
}

/// What one cycle's feedback says, digested by the control loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Observation {
    /// The cycle's number.
    pub cycle: u64,
    /// Both drives report Operation Enabled.
    pub drives_enabled: bool,
    /// The controller's motion has ended (it holds) and the arm has been in position for a
    /// while.
    pub settled: bool,
    /// The controller is braking its motion by itself (a path it can no longer brake on).
    pub motion_stopping: bool,
    /// A joint is outside its soft limits.
    pub outside_limits: bool,
    /// The arm is still slowing down: a stop past its deadline that makes progress goes on
    /// (a heavy load takes longer to brake, and taking the torque off would let it coast).
    pub slowing: bool,
    /// The daemon is shutting down (a signal).
    pub shutdown: bool,
}

/// The activity of an enabled arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Activity {
    Holding,
    /// A motion that must have settled by `deadline` (a cycle).
    Moving {
        deadline: u64,
    },
    Jogging,
    Stopping {
        deadline: u64,
    },
}

/// Where the power stage is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Torque off.
    Off,
    /// The drives switching on.
    Enabling { since: u64, confirmed: u32 },
    /// Enabled, the brakes opening until `until`.
    Releasing { until: u64 },
    /// Enabled.
    On(Activity),
    /// A category-1 stop, to rest by `deadline`, then `then`.
    Braking { deadline: u64, then: AfterStop },
    /// The brakes closing, torque holding, until `until`; then torque off.
    Engaging { until: u64 },
}

/// What is latched.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Latch {
    Fault(Fault),
    EStop,
}

/// The state machine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Supervisor {
    config: SupervisorConfig,
    phase: Phase,
    latch: Option<Latch>,
    /// The stop category in force since the last fault.
    category: Option<StopCategory>,
    outside_limits: bool,
    shutdown: bool,
    cycle: u64,
}

impl Supervisor {
    /// Disabled, nothing latched.
    pub fn new(config: SupervisorConfig) -> Self {
        Supervisor {
            config,
            phase: Phase::Off,
            latch: None,
            category: None,
            outside_limits: false,
            shutdown: false,
            cycle: 0,
        }
    }

    /// The state as clients see it.
    pub fn state(&self) -> ArmState {
        match (self.latch, self.phase) {
            (Some(Latch::EStop), _) => ArmState::EStop,
            (Some(Latch::Fault(_)), _) => ArmState::Fault,
            (None, Phase::Off) => ArmState::Disabled,
            (None, Phase::Enabling { .. } | Phase::Releasing { .. }) => ArmState::Enabling,
            (None, Phase::On(Activity::Holding)) => ArmState::Holding,
            (None, Phase::On(Activity::Moving { .. })) => ArmState::Moving,
            (None, Phase::On(Activity::Jogging)) => ArmState::Jogging,
            (None, Phase::On(Activity::Stopping { .. }) | Phase::Braking { .. }) => ArmState::Stopping,
            (None, Phase::Engaging { .. }) => ArmState::Disabling,
        }
    }

    /// The latched fault.
    pub fn fault(&self) -> Option<Fault> {
        match self.latch {
            Some(Latch::Fault(f)) => Some(f),
            _ => None,
        }
    }

    /// The stop category of the reaction in force (since the last fault or e-stop, until reset).
    pub fn stop_category(&self) -> Option<StopCategory> {
        self.category
    }

    /// Whether the controller drives the arm (the drives are to be enabled and take its torque).
    pub fn is_powered(&self) -> bool {
        !matches!(self.phase, Phase::Off | Phase::Enabling { .. })
    }

    /// Whether the drives are to be off: disabled, faulted or e-stopped, and not enabling.
    pub fn is_off(&self) -> bool {
        self.phase == Phase::Off
    }

    /// Whether the motion may move the arm (the brakes are open).
    pub fn brakes_open(&self) -> bool {
        matches!(self.phase, Phase::On(_) | Phase::Braking { .. })
    }

    /// Shutting down, and the torque is off: the loop may leave once the drives confirm it.
    pub fn is_shut_down(&self) -> bool {
        self.shutdown && self.phase == Phase::Off
    }

    /// An operator's order.
    pub fn on_command(&mut self, order: Order) -> Result<Effects, Refusal> {
        let wrong = |state, needs| Err(Refusal::WrongState { state, needs });
        let state = self.state();
        if self.shutdown && order != Order::EStop {
            return Err(Refusal::Unsupported("the daemon is shutting down"));
        }
        match order {
            Order::EStop => {
                self.latch = Some(Latch::EStop);
                Ok(self.torque_off())
            }
            Order::Reset => match (self.latch, self.phase) {
                (None, _) => wrong(state, "a fault or e-stop to reset"),
                (Some(_), Phase::Off) => {
                    self.clear();
                    Ok(Effects { drives: Some(DriveTarget::Disabled), reset_drives: true, ..Effects::default() })
                }
                (Some(_), Phase::On(Activity::Holding)) => {
                    self.clear();
                    Ok(Effects::default())
                }
                (Some(_), _) => wrong(state, "the stop to end first"),
            },
            Order::Disable => Ok(self.disable()),
            _ if self.latch.is_some() => Err(Refusal::Latched { state }),
            Order::Enable => match self.phase {
                Phase::Off => {
                    self.phase = Phase::Enabling { since: self.cycle, confirmed: 0 };
                    Ok(Effects { drives: Some(DriveTarget::Enabled), ..Effects::default() })
                }
                Phase::Enabling { .. } | Phase::Releasing { .. } | Phase::On(_) => Ok(Effects::default()),
                Phase::Braking { .. } | Phase::Engaging { .. } => wrong(state, "disabled"),
            },
            Order::Start { planned_cycles } => match self.phase {
                Phase::On(Activity::Holding) if self.outside_limits => Err(OUTSIDE),
                Phase::On(Activity::Holding) => {
                    let deadline = self.cycle + planned_cycles.saturating_add(self.config.settle_timeout_cycles);
                    self.phase = Phase::On(Activity::Moving { deadline });
                    Ok(motion(MotionAction::Follow))
                }
                _ => wrong(state, "holding (enabled and at rest)"),
            },
            Order::Jog { renew, recover } => match self.phase {
                Phase::On(Activity::Jogging) if renew => Ok(motion(MotionAction::RenewJog)),
                Phase::On(Activity::Holding) if self.outside_limits && !recover => Err(OUTSIDE),
                Phase::On(Activity::Holding) if recover && !self.outside_limits => {
                    Err(Refusal::Unsupported("no joint is outside its soft limits: jog without `recover`"))
                }
                Phase::On(Activity::Holding) => {
                    self.phase = Phase::On(Activity::Jogging);
                    Ok(motion(MotionAction::Follow))
                }
                _ => wrong(state, "holding, or jogging in the same space"),
            },
            Order::Stop => match self.phase {
                Phase::On(Activity::Moving { .. } | Activity::Jogging) => {
                    self.phase = Phase::On(Activity::Stopping { deadline: self.stop_deadline() });
                    Ok(motion(MotionAction::Stop))
                }
                Phase::Off | Phase::On(Activity::Holding | Activity::Stopping { .. }) | Phase::Braking { .. } => {
                    Ok(Effects::default())
                }
                _ => wrong(state, "a motion to stop"),
            },
            Order::SetMode => match self.phase {
                Phase::Off | Phase::On(Activity::Holding) => Ok(Effects::default()),
                _ => wrong(state, "disabled or holding"),
            },
        }
    }

    /// A fault the control loop found this cycle. The first fault is latched; a later one only
    /// escalates the reaction (a category-0 fault during a category-1 stop).
    pub fn on_fault(&mut self, fault: Fault) -> Effects {
        if self.latch == Some(Latch::EStop) {
            return Effects::default();
        }
        if self.latch.is_none() {
            self.latch = Some(Latch::Fault(fault));
        }
        match fault.category() {
            StopCategory::Zero if self.phase == Phase::Off => {
                self.category = Some(StopCategory::Zero);
                Effects::default()
            }
            StopCategory::Zero => self.torque_off(),
            StopCategory::One if self.category.is_some() => Effects::default(),
            StopCategory::One => {
                self.category = Some(StopCategory::One);
                self.controlled_stop(self.config.after_stop, fault.stops_along_path())
            }
        }
    }

    /// One cycle's feedback.
    pub fn on_feedback(&mut self, seen: &Observation) -> Effects {
        self.cycle = seen.cycle;
        self.outside_limits = seen.outside_limits;
        if seen.shutdown && !self.shutdown {
            self.shutdown = true;
            return self.disable();
        }
        match self.phase {
            Phase::Off => Effects::default(),
            Phase::Enabling { since, confirmed } => {
                let confirmed = if seen.drives_enabled { confirmed + 1 } else { 0 };
                if confirmed >= self.config.enabled_confirm_cycles {
                    if self.config.brakes {
                        self.phase = Phase::Releasing { until: self.cycle + self.config.brake_release_cycles };
                        Effects { brakes_engaged: Some(false), motion: Some(MotionAction::Reset), ..Effects::default() }
                    } else {
                        self.phase = Phase::On(Activity::Holding);
                        motion(MotionAction::Reset)
                    }
                } else if self.cycle.saturating_sub(since) > self.config.enable_timeout_cycles {
                    self.on_fault(Fault::EnableTimeout)
                } else {
                    self.phase = Phase::Enabling { since, confirmed };
                    Effects::default()
                }
            }
            Phase::Releasing { until } if self.cycle >= until => {
                self.phase = Phase::On(Activity::Holding);
                Effects::default()
            }
            Phase::Releasing { .. } => Effects::default(),
            Phase::On(Activity::Moving { deadline } | Activity::Stopping { deadline }) => {
                if seen.settled {
                    self.phase = Phase::On(Activity::Holding);
                    Effects::default()
                } else if self.cycle > deadline {
                    self.on_fault(Fault::NotSettled)
                } else {
                    if seen.motion_stopping {
                        self.phase = Phase::On(Activity::Stopping { deadline });
                    }
                    Effects::default()
                }
            }
            Phase::On(Activity::Jogging) if seen.settled => {
                self.phase = Phase::On(Activity::Holding);
                Effects::default()
            }
            Phase::On(Activity::Jogging | Activity::Holding) => Effects::default(),
            Phase::Braking { then, .. } if seen.settled => match then {
                AfterStop::Hold => {
                    self.phase = Phase::On(Activity::Holding);
                    Effects::default()
                }
                AfterStop::Disable => self.engage(),
            },
            Phase::Braking { deadline, .. } if self.cycle > deadline && !seen.slowing => {
                // The controlled stop did not come to rest and no longer slows: take the power.
                self.category = Some(StopCategory::Zero);
                self.torque_off()
            }
            Phase::Braking { .. } => Effects::default(),
            Phase::Engaging { until } if self.cycle >= until => {
                self.phase = Phase::Off;
                Effects { drives: Some(DriveTarget::Disabled), ..Effects::default() }
            }
            Phase::Engaging { .. } => Effects::default(),
        }
    }

    /// Takes the torque off at once, whatever the arm does (a shutdown whose stop takes too
    /// long): category 0.
    pub fn power_off(&mut self) -> Effects {
        self.torque_off()
    }

    fn clear(&mut self) {
        self.latch = None;
        self.category = None;
    }

    fn stop_deadline(&self) -> u64 {
        self.cycle + self.config.stop_timeout_cycles
    }

    /// Category 0: torque off, brakes closed.
    fn torque_off(&mut self) -> Effects {
        if self.latch.is_some() {
            self.category = Some(StopCategory::Zero);
        }
        self.phase = Phase::Off;
        Effects {
            drives: Some(DriveTarget::Disabled),
            brakes_engaged: Some(true),
            motion: Some(MotionAction::Hold),
            reset_drives: false,
        }
    }

    /// A controlled stop ending in `then`. An arm at rest brakes too, from where it is: after a
    /// following error it is not where its setpoint is, and holding the setpoint would pull it
    /// there.
    fn controlled_stop(&mut self, then: AfterStop, along_path: bool) -> Effects {
        match self.phase {
            Phase::On(_) | Phase::Releasing { .. } => {
                self.phase = Phase::Braking { deadline: self.stop_deadline(), then };
                motion(MotionAction::ControlledStop { along_path })
            }
            Phase::Braking { deadline, then: before } => {
                // A disable during a stop: the stop goes on, then the brakes close.
                let then = if before == AfterStop::Disable { before } else { then };
                self.phase = Phase::Braking { deadline, then };
                Effects::default()
            }
            Phase::Enabling { .. } => {
                self.phase = Phase::Off;
                Effects { drives: Some(DriveTarget::Disabled), ..Effects::default() }
            }
            Phase::Off | Phase::Engaging { .. } => Effects::default(),
        }
    }

    /// `disable` (or shutdown): a moving arm stops under control first; the brakes close with
    /// the torque on; then the torque goes off.
    fn disable(&mut self) -> Effects {
        match self.phase {
            Phase::On(Activity::Holding) | Phase::Releasing { .. } => self.engage(),
            _ => self.controlled_stop(AfterStop::Disable, true),
        }
    }

    fn engage(&mut self) -> Effects {
        if !self.config.brakes {
            self.phase = Phase::Off;
            return Effects {
                drives: Some(DriveTarget::Disabled),
                motion: Some(MotionAction::Hold),
                ..Effects::default()
            };
        }
        self.phase = Phase::Engaging { until: self.cycle + self.config.brake_engage_cycles };
        Effects { brakes_engaged: Some(true), motion: Some(MotionAction::Hold), ..Effects::default() }
    }
}

const OUTSIDE: Refusal = Refusal::Unsupported(
    "a joint is outside its soft limits: only a recovery jog (`jog --recover`) may move it, inward",
);

fn motion(action: MotionAction) -> Effects {
    Effects { motion: Some(action), ..Effects::default() }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONFIG: SupervisorConfig = SupervisorConfig {
        enable_timeout_cycles: 2000,
        enabled_confirm_cycles: 4,
        brakes: true,
        brake_engage_cycles: 30,
        brake_release_cycles: 50,
        after_stop: AfterStop::Hold,
        settle_timeout_cycles: 1000,
        stop_timeout_cycles: 1500,
    };
    const FAULT_0: Fault = Fault::DriveLost { node: 1 };
    const FAULT_1: Fault = Fault::FollowingError { joint: 1, error_rad: 0.6 };

    /// The states the table covers, each with the way to reach it.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    enum At {
        Disabled,
        Enabling,
        Releasing,
        Holding,
        /// Holding with a joint outside its soft limits.
        Outside,
        Moving,
        Jogging,
        Stopping,
        /// A controlled stop before the brakes close (a disable of a moving arm).
        Braking,
        FaultBraking,
        FaultHolding,
        /// The brakes closing before the torque goes off.
        Disabling,
        FaultEngaging,
        FaultOff,
        EStop,
    }

    const ALL: [At; 15] = [
        At::Disabled,
        At::Enabling,
        At::Releasing,
        At::Holding,
        At::Outside,
        At::Moving,
        At::Jogging,
        At::Stopping,
        At::Braking,
        At::FaultBraking,
        At::FaultHolding,
        At::Disabling,
        At::FaultEngaging,
        At::FaultOff,
        At::EStop,
    ];

    /// What happens to a state.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    enum Input {
        Order(Order),
        Fault0,
        Fault1,
        /// Both drives Operation Enabled for the confirmation cycles.
        DrivesEnabled,
        /// The motion has ended, in position.
        Settled,
        /// Far past every deadline, nothing settled.
        Overdue,
        Shutdown,
    }

    const INPUTS: [Input; 16] = [
        Input::Order(Order::Enable),
        Input::Order(Order::Disable),
        Input::Order(Order::Start { planned_cycles: 100 }),
        Input::Order(Order::Jog { renew: false, recover: false }),
        Input::Order(Order::Jog { renew: true, recover: false }),
        Input::Order(Order::Jog { renew: false, recover: true }),
        Input::Order(Order::Stop),
        Input::Order(Order::EStop),
        Input::Order(Order::Reset),
        Input::Order(Order::SetMode),
        Input::Fault0,
        Input::Fault1,
        Input::DrivesEnabled,
        Input::Settled,
        Input::Overdue,
        Input::Shutdown,
    ];

    /// How a command was answered (events are always taken).
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    enum Answer {
        Done,
        Wrong,
        Latched,
        Unsupported,
    }

    fn feedback(s: &mut Supervisor, seen: Observation) -> Effects {
        let seen = Observation { cycle: seen.cycle.max(s.cycle + 1), outside_limits: s.outside_limits, ..seen };
        s.on_feedback(&seen)
    }

    fn order(s: &mut Supervisor, o: Order) {
        s.on_command(o).unwrap_or_else(|e| panic!("{o:?} refused: {e}"));
    }

    fn reach(at: At) -> Supervisor {
        let mut s = Supervisor::new(CONFIG);
        let enabled = Observation { drives_enabled: true, ..Observation::default() };
        let holding = |s: &mut Supervisor| {
            order(s, Order::Enable);
            for _ in 0..CONFIG.enabled_confirm_cycles {
                feedback(s, enabled);
            }
            assert_eq!(classify(s), At::Releasing);
            feedback(s, Observation { cycle: s.cycle + CONFIG.brake_release_cycles, ..enabled });
        };
        match at {
            At::Disabled => {}
            At::Enabling => order(&mut s, Order::Enable),
            At::Releasing => {
                order(&mut s, Order::Enable);
                for _ in 0..CONFIG.enabled_confirm_cycles {
                    feedback(&mut s, enabled);
                }
            }
            At::Holding => holding(&mut s),
            At::Outside => {
                holding(&mut s);
                s.on_feedback(&Observation { cycle: s.cycle + 1, outside_limits: true, ..enabled });
            }
            At::Moving | At::Stopping | At::Braking | At::FaultBraking => {
                holding(&mut s);
                order(&mut s, Order::Start { planned_cycles: 100 });
                match at {
                    At::Stopping => order(&mut s, Order::Stop),
                    At::Braking => order(&mut s, Order::Disable),
                    At::FaultBraking => drop(s.on_fault(FAULT_1)),
                    _ => {}
                }
            }
            At::Jogging => {
                holding(&mut s);
                order(&mut s, Order::Jog { renew: false, recover: false });
            }
            At::FaultHolding | At::FaultEngaging => {
                holding(&mut s);
                s.on_fault(FAULT_1);
                feedback(&mut s, Observation { settled: true, ..enabled });
                if at == At::FaultEngaging {
                    order(&mut s, Order::Disable);
                }
            }
            At::Disabling => {
                holding(&mut s);
                order(&mut s, Order::Disable);
            }
            At::FaultOff => {
                holding(&mut s);
                s.on_fault(FAULT_0);
            }
            At::EStop => order(&mut s, Order::EStop),
        }
        assert_eq!(classify(&s), at, "reaching {at:?}: {s:?}");
        s
    }

    fn classify(s: &Supervisor) -> At {
        match (s.latch, s.phase) {
            (Some(Latch::EStop), Phase::Off) => At::EStop,
            (Some(Latch::Fault(_)), Phase::Off) => At::FaultOff,
            (Some(Latch::Fault(_)), Phase::Braking { .. }) => At::FaultBraking,
            (Some(Latch::Fault(_)), Phase::On(Activity::Holding)) => At::FaultHolding,
            (Some(Latch::Fault(_)), Phase::Engaging { .. }) => At::FaultEngaging,
            (Some(latch), phase) => panic!("{latch:?} in {phase:?}"),
            (None, Phase::Off) => At::Disabled,
            (None, Phase::Enabling { .. }) => At::Enabling,
            (None, Phase::Releasing { .. }) => At::Releasing,
            (None, Phase::On(Activity::Holding)) if s.outside_limits => At::Outside,
            (None, Phase::On(Activity::Holding)) => At::Holding,
            (None, Phase::On(Activity::Moving { .. })) => At::Moving,
            (None, Phase::On(Activity::Jogging)) => At::Jogging,
            (None, Phase::On(Activity::Stopping { .. })) => At::Stopping,
            (None, Phase::Braking { .. }) => At::Braking,
            (None, Phase::Engaging { .. }) => At::Disabling,
        }
    }

    fn apply(s: &mut Supervisor, input: Input) -> Option<Answer> {
        match input {
            Input::Order(o) => Some(match s.on_command(o) {
                Ok(_) => Answer::Done,
                Err(Refusal::WrongState { .. }) => Answer::Wrong,
                Err(Refusal::Latched { .. }) => Answer::Latched,
                Err(Refusal::Unsupported(_)) => Answer::Unsupported,
            }),
            Input::Fault0 => {
                s.on_fault(FAULT_0);
                None
            }
            Input::Fault1 => {
                s.on_fault(FAULT_1);
                None
            }
            Input::DrivesEnabled => {
                for _ in 0..CONFIG.enabled_confirm_cycles {
                    feedback(s, Observation { drives_enabled: true, ..Observation::default() });
                }
                None
            }
            Input::Settled => {
                feedback(s, Observation { drives_enabled: true, settled: true, ..Observation::default() });
                None
            }
            Input::Overdue => {
                feedback(s, Observation { cycle: s.cycle + 1_000_000, ..Observation::default() });
                None
            }
            Input::Shutdown => {
                feedback(s, Observation { drives_enabled: true, shutdown: true, ..Observation::default() });
                None
            }
        }
    }

    /// The table: what each input does in each state. Written out state by state, from the
    /// rules in the module's documentation, independently of the code.
    fn expected(at: At, input: Input) -> (Option<Answer>, At) {
        use At::*;
        use Input::Order as O;
        let latched = matches!(at, FaultBraking | FaultHolding | FaultEngaging | FaultOff | EStop);
        let event = |to| (None, to);
        let done = |to| (Some(Answer::Done), to);
        let refused = |answer| (Some(answer), at);
        match input {
            O(Order::EStop) => done(EStop),
            O(Order::Disable) => done(match at {
                Disabled | Enabling => Disabled,
                Releasing | Holding | Outside | Disabling => Disabling,
                Moving | Jogging | Stopping | Braking => Braking,
                FaultHolding | FaultEngaging => FaultEngaging,
                FaultBraking | FaultOff | EStop => at,
            }),
            O(Order::Reset) => match at {
                FaultOff | EStop => done(Disabled),
                FaultHolding => done(Holding),
                _ => refused(Answer::Wrong),
            },
            O(_) if latched => refused(Answer::Latched),
            O(Order::Enable) => match at {
                Disabled => done(Enabling),
                Braking | Disabling => refused(Answer::Wrong),
                _ => done(at),
            },
            O(Order::Start { .. }) => match at {
                Holding => done(Moving),
                Outside => refused(Answer::Unsupported),
                _ => refused(Answer::Wrong),
            },
            O(Order::Jog { renew, recover }) => match at {
                Holding if recover => refused(Answer::Unsupported),
                Holding => done(Jogging),
                Outside if recover => done(Jogging),
                Outside => refused(Answer::Unsupported),
                Jogging if renew => done(Jogging),
                _ => refused(Answer::Wrong),
            },
            O(Order::Stop) => match at {
                Moving | Jogging => done(Stopping),
                Disabled | Holding | Outside | Stopping | Braking => done(at),
                _ => refused(Answer::Wrong),
            },
            O(Order::SetMode) => match at {
                Disabled | Holding | Outside => done(at),
                _ => refused(Answer::Wrong),
            },
            Input::Fault0 => event(if at == EStop { EStop } else { FaultOff }),
            Input::Fault1 => event(match at {
                Disabled | Enabling => FaultOff,
                // At rest too: braking holds the arm where it is, not where its setpoint was.
                Releasing | Holding | Outside | Moving | Jogging | Stopping | Braking => FaultBraking,
                Disabling => FaultEngaging,
                FaultBraking | FaultHolding | FaultEngaging | FaultOff | EStop => at,
            }),
            Input::DrivesEnabled => event(if at == Enabling { Releasing } else { at }),
            Input::Settled => event(match at {
                Moving | Jogging | Stopping => Holding,
                Braking => Disabling,
                FaultBraking => FaultHolding,
                _ => at,
            }),
            Input::Overdue => event(match at {
                Enabling | Moving | Stopping => {
                    if at == Enabling {
                        FaultOff
                    } else {
                        FaultBraking
                    }
                }
                Releasing => Holding,
                Braking | Disabling => Disabled,
                FaultBraking | FaultEngaging => FaultOff,
                _ => at,
            }),
            Input::Shutdown => event(match at {
                Enabling => Disabled,
                Releasing | Holding | Outside => Disabling,
                Moving | Jogging | Stopping => Braking,
                FaultHolding => FaultEngaging,
                _ => at,
            }),
        }
    }

    #[test]
    fn every_input_in_every_state_does_what_the_table_says() {
        let mut rows = 0;
        for at in ALL {
            for input in INPUTS {
                let mut s = reach(at);
                let answer = apply(&mut s, input);
                assert_eq!((answer, classify(&s)), expected(at, input), "{input:?} in {at:?}");
                rows += 1;
            }
        }
        assert_eq!(rows, ALL.len() * INPUTS.len());
    }

    #[test]
    fn a_category_0_fault_takes_the_torque_off_and_closes_the_brakes_at_once() {
        let mut s = reach(At::Moving);
        let effects = s.on_fault(FAULT_0);
        assert_eq!(effects.drives, Some(DriveTarget::Disabled));
        assert_eq!(effects.brakes_engaged, Some(true));
        assert!(!s.is_powered());
        assert_eq!(
            (s.state(), s.fault(), s.stop_category()),
            (ArmState::Fault, Some(FAULT_0), Some(StopCategory::Zero))
        );
    }

    #[test]
    fn a_category_1_fault_stops_under_control_then_holds_or_disables_as_configured() {
        for after_stop in [AfterStop::Hold, AfterStop::Disable] {
            let mut s = reach(At::Moving);
            s.config.after_stop = after_stop;
            let effects = s.on_fault(FAULT_1);
            assert_eq!(effects.motion, Some(MotionAction::ControlledStop { along_path: false }), "off the path");
            assert_eq!((effects.drives, effects.brakes_engaged), (None, None), "the torque stays on");
            assert_eq!(s.stop_category(), Some(StopCategory::One));
            let effects = feedback(&mut s, Observation { settled: true, ..Observation::default() });
            match after_stop {
                AfterStop::Hold => assert_eq!((classify(&s), effects), (At::FaultHolding, Effects::default())),
                AfterStop::Disable => {
                    assert_eq!(effects.brakes_engaged, Some(true));
                    assert_eq!(effects.drives, None, "the torque holds while the brakes close");
                    let until = s.cycle + CONFIG.brake_engage_cycles;
                    assert_eq!(
                        feedback(&mut s, Observation { cycle: until - 1, ..Observation::default() }).drives,
                        None
                    );
                    let off = feedback(&mut s, Observation { cycle: until, ..Observation::default() });
                    assert_eq!(off.drives, Some(DriveTarget::Disabled));
                    assert_eq!(classify(&s), At::FaultOff);
                }
            }
            assert_eq!(s.fault(), Some(FAULT_1), "latched");
        }
        let mut s = reach(At::Moving);
        let along = s.on_fault(Fault::TelemetryLost);
        assert_eq!(along.motion, Some(MotionAction::ControlledStop { along_path: true }), "on the path");
    }

    #[test]
    fn a_category_1_stop_that_does_not_come_to_rest_in_time_becomes_category_0() {
        let mut s = reach(At::FaultBraking);
        let deadline = s.cycle + CONFIG.stop_timeout_cycles;
        let not_yet = feedback(&mut s, Observation { cycle: deadline, ..Observation::default() });
        assert_eq!(not_yet, Effects::default());
        let off = feedback(&mut s, Observation { cycle: deadline + 1, ..Observation::default() });
        assert_eq!((off.drives, off.brakes_engaged), (Some(DriveTarget::Disabled), Some(true)));
        assert_eq!((s.fault(), s.stop_category()), (Some(FAULT_1), Some(StopCategory::Zero)));
    }

    #[test]
    fn a_category_1_stop_past_its_deadline_goes_on_while_the_arm_still_slows() {
        let mut s = reach(At::FaultBraking);
        let late = s.cycle + CONFIG.stop_timeout_cycles + 100;
        assert_eq!(
            feedback(&mut s, Observation { cycle: late, slowing: true, ..Observation::default() }),
            Effects::default()
        );
        assert_eq!(classify(&s), At::FaultBraking);
        feedback(&mut s, Observation { cycle: late + 1, ..Observation::default() });
        assert_eq!(classify(&s), At::FaultOff);
    }

    #[test]
    fn a_motion_that_has_not_settled_by_its_planned_end_plus_the_settle_timeout_faults() {
        let mut s = reach(At::Holding);
        let start = s.cycle;
        order(&mut s, Order::Start { planned_cycles: 100 });
        let deadline = start + 100 + CONFIG.settle_timeout_cycles;
        feedback(&mut s, Observation { cycle: deadline, ..Observation::default() });
        assert_eq!(s.state(), ArmState::Moving);
        let effects = feedback(&mut s, Observation { cycle: deadline + 1, ..Observation::default() });
        assert_eq!(effects.motion, Some(MotionAction::ControlledStop { along_path: false }));
        assert_eq!(s.fault(), Some(Fault::NotSettled));
    }

    #[test]
    fn enabling_releases_the_brakes_and_moves_only_once_they_are_open() {
        let mut s = reach(At::Enabling);
        let mut released = None;
        for _ in 0..CONFIG.enabled_confirm_cycles {
            released = feedback(&mut s, Observation { drives_enabled: true, ..Observation::default() }).brakes_engaged;
        }
        assert_eq!(released, Some(false));
        assert!(s.is_powered() && !s.brakes_open());
        assert!(s.on_command(Order::Start { planned_cycles: 1 }).unwrap_err().to_string().contains("holding"));
        let open = s.cycle + CONFIG.brake_release_cycles;
        feedback(&mut s, Observation { cycle: open, ..Observation::default() });
        assert!(s.brakes_open());
        assert_eq!(s.state(), ArmState::Holding);
    }

    #[test]
    fn without_brakes_a_disable_takes_the_torque_off_at_once() {
        let mut s = reach(At::Holding);
        s.config.brakes = false;
        let effects = s.on_command(Order::Disable).unwrap();
        assert_eq!(effects.drives, Some(DriveTarget::Disabled));
        assert_eq!(s.state(), ArmState::Disabled);
    }

    #[test]
    fn a_shutdown_refuses_everything_but_the_e_stop_and_ends_with_the_torque_off() {
        let mut s = reach(At::Moving);
        let stop = feedback(&mut s, Observation { shutdown: true, ..Observation::default() });
        assert_eq!(stop.motion, Some(MotionAction::ControlledStop { along_path: true }));
        assert!(matches!(s.on_command(Order::Enable), Err(Refusal::Unsupported(_))));
        feedback(&mut s, Observation { settled: true, shutdown: true, ..Observation::default() });
        assert!(!s.is_shut_down(), "the brakes are closing");
        let closed = s.cycle + CONFIG.brake_engage_cycles;
        feedback(&mut s, Observation { cycle: closed, ..Observation::default() });
        assert!(s.is_shut_down());
        assert_eq!(s.on_command(Order::EStop).map(|e| e.drives), Ok(Some(DriveTarget::Disabled)));
    }
}
