//! The non-real-time side: the control socket (JSON lines, mode 0660), the telemetry pump
//! that feeds the status tracker and the recorder, and command dispatch to the control
//! thread with its replies routed back to the waiting client.

use crate::config::Config;
use crate::identify::{Collector, Ending, IdentifyReport};
use crate::messages::{ArmState, Command, Refusal, Reply, Request as RtRequest, Telemetry};
use crate::program::{self, Planned};
use crate::protocol::{
    Disable, Done, EStop, Enable, ErrorCode, ErrorObject, GetStatus, Home, IdentifyParams, IdentifyPlan, JogParams,
    LineParams, Method, MoveParams, PathParams, PlanIdentify, RecordAction, RecordParams, Recording, Request, Reset,
    Response, SdoReadParams, SdoValue, SdoWriteParams, SetModeParams, Status, Stop, SubscribeParams, TaughtZero,
    ZeroParams,
};
use crate::protocol::{EncoderZero, PathProgress, ProgramPlan, ProgramState, ProgramStatus, RunParams};
use crate::recording::{CreateError, Every, Recorder, RecordingDirectory};
use crate::requests::Validator;
use crate::service::{ServiceAccess, Transfer};
use crate::status::{BusBudget, Tracker};
use crate::zero::{self, TaughtZeros};
use anyhow::Context;
use scarad_control::identify::MeasurementChain;
use scarad_control::{JointVector, Mode, Motion};
use serde_json::{json, Value};
use std::collections::HashMap;
use std::future::Future;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::unix::OwnedReadHalf;
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{mpsc, oneshot, OwnedSemaphorePermit, Semaphore};
use tokio::task::JoinHandle;

/// The most cycles a recording's decimation skips between rows.
const MAX_DECIMATE: u32 = 10_000;
/// The longest recording a `duration_s` asks for (s): a day.
const MAX_RECORD_S: f64 = 86_400.0;

/// A joint whose count stays put (within one) this long is at rest for teaching its zero.
const ZERO_AT_REST_FOR: Duration = Duration::from_millis(100);

/// How long a command waits for the control thread.
const REPLY_TIMEOUT: Duration = Duration::from_secs(2);

/// State shared by the socket's connections and the telemetry pump.
pub struct Shared {
    validator: Validator,
    service: ServiceAccess,
    /// The configuration the zeros are taught under, and each joint's zero.
    config: Config,
    zero: Mutex<[EncoderZero; 2]>,
    recordings: RecordingDirectory,
    tracker: Mutex<Tracker>,
    commands: Mutex<rtrb::Producer<RtRequest>>,
    pending: Mutex<HashMap<u64, oneshot::Sender<Reply>>>,
    next_id: AtomicU64,
    recorder: Mutex<Option<Recorder>>,
    /// The identification in progress, fed from telemetry like the recorder.
    identification: Mutex<Option<Collector>>,
    /// The G-code program in progress, or the last one.
    program: Mutex<Option<ProgramStatus>>,
    /// A stop, disable or e-stop came while the program ran: it ends.
    program_cancelled: AtomicBool,
    /// A program is being checked and planned: one at a time, since that takes a core for up
    /// to seconds.
    planning: AtomicBool,
    /// This, for the tasks it starts (a program's runner).
    me: Weak<Shared>,
}

impl Shared {
    /// The shared state over the command queue's producer end.
    pub fn new(
        config: &Config,
        zeros: TaughtZeros,
        recordings: RecordingDirectory,
        bus: BusBudget,
        commands: rtrb::Producer<RtRequest>,
    ) -> anyhow::Result<Arc<Shared>> {
        let service = ServiceAccess::new(config)?;
        Ok(Arc::new_cyclic(|me| Shared {
            validator: Validator::new(config),
            service,
            config: config.clone(),
            zero: Mutex::new([0, 1].map(|j| EncoderZero {
                offset_counts: config.drives.offset_counts[j],
                taught: zeros.joint(j).is_some(),
                next_start_offset_counts: None,
            })),
            recordings,
            tracker: Mutex::new(Tracker::new(bus)),
            commands: Mutex::new(commands),
            pending: Mutex::new(HashMap::new()),
            next_id: AtomicU64::new(1),
            recorder: Mutex::new(None),
            identification: Mutex::new(None),
            program: Mutex::new(None),
            program_cancelled: AtomicBool::new(false),
            planning: AtomicBool::new(false),
            me: me.clone(),
        }))
    }

    /// Cycles observed so far (the watchdog checks that it advances).
    pub fn cycles_seen(&self) -> u64 {
        self.tracker.lock().expect("tracker lock").cycles_seen()
    }

    /// The latest telemetry.
    pub fn latest(&self) -> Option<Telemetry> {
        self.tracker.lock().expect("tracker lock").latest().copied()
    }

    fn status(&self) -> Status {
        let recording = self.recorder.lock().expect("recorder lock").as_ref().map(|r| r.path().display().to_string());
        let zero = *self.zero.lock().expect("zero lock");
        let program = self.program.lock().expect("program lock").clone();
        self.tracker.lock().expect("tracker lock").status(recording, zero, program)
    }

    /// Teaches a joint's zero where it is now, for the next start.
    async fn teach_zero(&self, p: ZeroParams) -> Result<TaughtZero, ErrorObject> {
        self.refuse_while_a_program_runs()?;
        let rejected = |m: String| ErrorObject::new(ErrorCode::Rejected, m);
        let j = match p.joint {
            1 | 2 => usize::from(p.joint - 1),
            other => return Err(rejected(format!("joint {other}: the joints are 1 and 2"))),
        };
        if self.config.drives.homing_of(j).is_some() {
            return Err(rejected(format!(
                "joint {}'s drive homes it (`drives.homing`): its zero is the home position, home_deg",
                p.joint
            )));
        }
        // At rest: the same count (within the encoder's last count) over a while, whatever the
        // controller estimates (it estimates nothing while disabled).
        let counts = |t: &Telemetry| t.position_counts[j];
        let first = self.latest().ok_or_else(not_run_yet)?;
        tokio::time::sleep(ZERO_AT_REST_FOR).await;
        let t = self.latest().ok_or_else(not_run_yet)?;
        let still = counts(&first).zip(counts(&t)).is_some_and(|(a, b)| a.abs_diff(b) <= 1);
        if !matches!(t.state, ArmState::Disabled | ArmState::Holding) || !still {
            return Err(ErrorObject::new(
                ErrorCode::WrongState,
                format!("the arm is {}; a zero is taught with the joint at rest, disabled or holding", t.state),
            ));
        }
        let raw_counts = counts(&t).expect("checked still");
        let (zero, file) =
            zero::teach(&self.config, j, raw_counts, p.at_deg).map_err(|e| rejected(format!("{e:#}")))?;
        let mut zeros = self.zero.lock().expect("zero lock");
        zeros[j].next_start_offset_counts = Some(zero.offset_counts);
        Ok(TaughtZero {
            joint: p.joint,
            raw_counts,
            offset_counts: zero.offset_counts,
            offset_counts_now: zeros[j].offset_counts,
            file,
        })
    }

    /// Drains the control thread's telemetry and replies.
    pub fn pump(&self, telemetry: &mut rtrb::Consumer<Telemetry>, replies: &mut rtrb::Consumer<Reply>) {
        let mut tracker = self.tracker.lock().expect("tracker lock");
        let mut recorder = self.recorder.lock().expect("recorder lock");
        let mut identification = self.identification.lock().expect("identification lock");
        while let Ok(t) = telemetry.pop() {
            tracker.observe(&t);
            if let Some(c) = identification.as_mut() {
                c.observe(&t);
            }
            if let Some(r) = recorder.as_mut() {
                if let Err(e) = r.write(&t) {
                    tracing::error!("recording to {} failed, stopped: {e}", r.path().display());
                    *recorder = None;
                } else if r.is_complete() {
                    match finish(recorder.take().expect("recording")) {
                        Ok(Recording { file, rows }) => {
                            tracing::info!("recording {} done, {} rows", file.display(), rows.unwrap_or(0));
                        }
                        Err(e) => tracing::error!("{e}"),
                    }
                }
            }
        }
        drop((tracker, recorder, identification));
        let mut pending = self.pending.lock().expect("pending lock");
        while let Ok(reply) = replies.pop() {
            if let Some(waiter) = pending.remove(&reply.id) {
                let _ = waiter.send(reply);
            }
        }
    }

    /// Sends a command to the control thread and waits for its reply.
    async fn ask(&self, command: Command) -> Result<Reply, ErrorObject> {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = oneshot::channel();
        self.pending.lock().expect("pending lock").insert(id, tx);
        if self.commands.lock().expect("command lock").push(RtRequest { id, command }).is_err() {
            self.pending.lock().expect("pending lock").remove(&id);
            return Err(ErrorObject::new(ErrorCode::Timeout, "the control thread's command queue is full; try again"));
        }
        match tokio::time::timeout(REPLY_TIMEOUT, rx).await {
            Ok(Ok(reply)) => Ok(reply),
            _ => {
                self.pending.lock().expect("pending lock").remove(&id);
                Err(ErrorObject::new(ErrorCode::Timeout, "the control thread did not answer"))
            }
        }
    }

    /// Sends a command to the control thread and waits for its verdict.
    pub async fn command(&self, command: Command) -> Result<(), ErrorObject> {
        match self.ask(command).await? {
            Reply { result: Ok(()), cycle, .. } => {
                // Answer once the status shows the command's effect, so that a client's next
                // `status` never sees the state from before it.
                let deadline = Instant::now() + REPLY_TIMEOUT;
                while self.latest().is_none_or(|t| t.cycle < cycle) && Instant::now() < deadline {
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                Ok(())
            }
            Reply { result: Err(refusal), .. } => Err(refusal_error(&refusal)),
        }
    }

    /// Runs a service SDO transfer in the control cycle: the value read (`None` for a write).
    async fn transfer(&self, checked: Result<Transfer, String>) -> Result<Option<SdoValue>, ErrorObject> {
        let transfer = checked.map_err(|m| ErrorObject::new(ErrorCode::Rejected, m))?;
        let Transfer { axis, request, moves_the_arm } = transfer;
        let reply = self.ask(Command::Sdo { axis, request, moves_the_arm }).await?;
        let outcome = match reply {
            Reply { result: Err(refusal), .. } => return Err(refusal_error(&refusal)),
            Reply { service: Some(outcome), .. } => outcome,
            Reply { service: None, .. } => {
                return Err(ErrorObject::new(ErrorCode::Internal, "the SDO transfer did not report"))
            }
        };
        let addr = request.addr();
        let failed = |e| ErrorObject::new(ErrorCode::Rejected, format!("node {} {addr}: {e}", self.service.node(axis)));
        Ok(outcome.map_err(failed)?.map(|value| self.service.value(&transfer, &value)))
    }

    /// A command that answers `{}` once the control thread took it.
    async fn order(&self, command: Command) -> Result<Done, ErrorObject> {
        self.command(command).await.map(|()| Done {})
    }

    /// A stop, disable or e-stop: it also ends the program in progress.
    async fn order_ending_the_program(&self, command: Command) -> Result<Done, ErrorObject> {
        self.cancel_program();
        self.order(command).await
    }

    /// [`Shared::order`], refused while a program runs.
    async fn order_unless_a_program_runs(&self, command: Command) -> Result<Done, ErrorObject> {
        self.refuse_while_a_program_runs()?;
        self.order(command).await
    }

    /// Sends a validated motion, or says why validation rejected it. (Its caller took `from`
    /// with [`Shared::motion_from`], which refuses while a program runs, with no await since.)
    async fn start(&self, validated: Result<Command, String>) -> Result<Done, ErrorObject> {
        self.start_motion(validated.map_err(|m| ErrorObject::new(ErrorCode::Rejected, m))?).await.map(|()| Done {})
    }

    /// Sends a motion; the status follows a path motion from its first cycle.
    pub async fn start_motion(&self, command: Command) -> Result<(), ErrorObject> {
        if let Command::Start(Motion::Path(m)) = &command {
            self.tracker.lock().expect("tracker lock").follow(m.route.path);
        }
        self.command(command).await
    }

    /// While a program runs, nothing else moves the arm or changes how: a program's next step
    /// starts from where the last one ended, planned for the mode it was planned for.
    fn refuse_while_a_program_runs(&self) -> Result<(), ErrorObject> {
        match self.program.lock().expect("program lock").as_ref() {
            Some(p) if p.state == ProgramState::Running => Err(ErrorObject::new(
                ErrorCode::WrongState,
                format!("program {} is running (line {}); `scaractl stop` ends it", p.name, p.line),
            )),
            _ => Ok(()),
        }
    }

    /// Ends the program in progress, if any: the arm is being stopped.
    fn cancel_program(&self) {
        self.program_cancelled.store(true, Ordering::SeqCst);
    }

    /// Whether a stop, disable or e-stop came since the program started.
    pub fn program_cancelled(&self) -> bool {
        self.program_cancelled.load(Ordering::SeqCst)
    }

    /// Changes the program's status.
    pub fn update_program(&self, change: impl FnOnce(&mut ProgramStatus)) {
        if let Some(p) = self.program.lock().expect("program lock").as_mut() {
            change(p);
        }
    }

    /// The path motion's progress, as the status shows it.
    pub fn path_progress(&self) -> Option<PathProgress> {
        self.tracker.lock().expect("tracker lock").path_progress()
    }

    /// Checks and plans a program, and unless `check_only` starts it.
    async fn run_program(&self, p: RunParams) -> Result<ProgramPlan, ErrorObject> {
        let (from, mode) = (self.motion_from(true)?, self.current_mode()?);
        let validator = self.validator;
        // Planning takes milliseconds a motion: off the runtime's thread, which pumps telemetry.
        let check_only = p.check_only;
        let Some(_planning) = Flag::raise(&self.planning) else {
            return Err(ErrorObject::new(ErrorCode::WrongState, "another program is being planned; try again"));
        };
        let planned = tokio::task::spawn_blocking(move || program::plan(&validator, &p, &from, mode))
            .await
            .map_err(|e| ErrorObject::new(ErrorCode::Internal, format!("planning the program: {e}")))?
            .map_err(|m| ErrorObject::new(ErrorCode::Rejected, m))?;
        let plan = planned.plan;
        if check_only {
            return Ok(plan);
        }
        {
            // No other program started meanwhile (only this holds `planning`), but a motion
            // may have.
            let t = self.latest().ok_or_else(not_run_yet)?;
            if t.state != ArmState::Holding || JointVector::from(t.setpoint_rad) != from || t.mode != mode {
                return Err(ErrorObject::new(
                    ErrorCode::WrongState,
                    "the arm moved or changed mode while the program was planned; run it again",
                ));
            }
            let line = planned.steps.first().map_or(0, Planned::line);
            *self.program.lock().expect("program lock") = Some(ProgramStatus {
                name: planned.name.clone(),
                step: 1,
                steps: planned.steps.len(),
                line,
                state: ProgramState::Running,
                message: None,
                max_deviation_m: 0.0,
            });
            self.program_cancelled.store(false, Ordering::SeqCst);
        }
        let me = self.me.upgrade().expect("the shared state outlives its requests");
        tracing::info!("program {}: {} steps, {:.3} m, started", planned.name, plan.steps, plan.length_m);
        tokio::spawn(program::execute(me, planned));
        Ok(plan)
    }

    /// The current joint setpoint, for validating a motion from where the arm is.
    fn current_setpoint(&self, needs_holding: bool) -> Result<JointVector<2>, ErrorObject> {
        let t = self.latest().ok_or_else(not_run_yet)?;
        if needs_holding && t.state != ArmState::Holding {
            return Err(ErrorObject::new(
                ErrorCode::WrongState,
                format!(
                    "the arm is {}; motions start from holding (`enable`, and wait for the motion to end)",
                    t.state
                ),
            ));
        }
        Ok(JointVector::from(t.setpoint_rad))
    }

    /// Where a motion asked for now starts: refused while a program runs.
    fn motion_from(&self, needs_holding: bool) -> Result<JointVector<2>, ErrorObject> {
        self.refuse_while_a_program_runs()?;
        self.current_setpoint(needs_holding)
    }

    /// The controller's mode now: paths are planned for it.
    fn current_mode(&self) -> Result<Mode, ErrorObject> {
        let t = self.latest().ok_or_else(not_run_yet)?;
        Ok(t.mode)
    }

    /// The response to one request.
    async fn respond(&self, request: Request) -> Response {
        match self.dispatch(&request.method, request.params).await {
            Ok(result) => Response::ok(request.id, result),
            Err(error) => Response::err(request.id, error),
        }
    }

    /// Answers one request.
    pub async fn dispatch(&self, method: &str, params: Value) -> Result<Value, ErrorObject> {
        match method {
            GetStatus::NAME => answer(params, |GetStatus {}| async { Ok(self.status()) }).await,
            Enable::NAME => answer(params, |Enable {}| self.order(Command::Enable)).await,
            Disable::NAME => answer(params, |Disable {}| self.order_ending_the_program(Command::Disable)).await,
            Stop::NAME => answer(params, |Stop {}| self.order_ending_the_program(Command::Stop)).await,
            EStop::NAME => answer(params, |EStop {}| self.order_ending_the_program(Command::EStop)).await,
            Reset::NAME => answer(params, |Reset {}| self.order(Command::Reset)).await,
            Home::NAME => answer(params, |Home {}| self.order_unless_a_program_runs(Command::Home)).await,
            SetModeParams::NAME => {
                answer(params, |p: SetModeParams| self.order_unless_a_program_runs(Command::SetMode(p.mode))).await
            }
            RunParams::NAME => answer(params, |p: RunParams| self.run_program(p)).await,
            MoveParams::NAME => {
                answer(params, |p: MoveParams| async move {
                    let from = self.motion_from(true)?;
                    self.start(self.validator.move_to(&p, &from)).await
                })
                .await
            }
            LineParams::NAME => {
                answer(params, |p: LineParams| async move {
                    let (from, mode) = (self.motion_from(true)?, self.current_mode()?);
                    self.start(self.validator.line(&p, &from, mode)).await
                })
                .await
            }
            PathParams::NAME => {
                answer(params, |p: PathParams| async move {
                    let (from, mode) = (self.motion_from(true)?, self.current_mode()?);
                    self.start(self.validator.path(&p, &from, mode)).await
                })
                .await
            }
            JogParams::NAME => {
                answer(params, |p: JogParams| async move {
                    // A continuous jog is renewed while it jogs: only a step needs Holding.
                    let from = self.motion_from(p.velocity.is_none())?;
                    self.start(self.validator.jog(&p, &from, Instant::now())).await
                })
                .await
            }
            RecordParams::NAME => answer(params, |p: RecordParams| async { self.record(p) }).await,
            IdentifyParams::NAME => answer(params, |p: IdentifyParams| self.identify(p)).await,
            PlanIdentify::NAME => answer(params, |p: PlanIdentify| async move { self.plan_identify(&p.0) }).await,
            ZeroParams::NAME => answer(params, |p: ZeroParams| self.teach_zero(p)).await,
            SdoReadParams::NAME => {
                answer(params, |p: SdoReadParams| async move {
                    let value = self.transfer(self.service.read(&p)).await?;
                    value.ok_or_else(|| ErrorObject::new(ErrorCode::Internal, "the read returned no value"))
                })
                .await
            }
            SdoWriteParams::NAME => {
                answer(params, |p: SdoWriteParams| async move {
                    self.transfer(self.service.write(&p)).await.map(|_| Done {})
                })
                .await
            }
            _ => Err(ErrorObject::new(
                ErrorCode::MethodNotFound,
                format!("unknown method `{method}` (see `scaractl --help` for the methods)"),
            )),
        }
    }

    /// What an identification would do, from where the arm holds.
    fn plan_identify(&self, p: &IdentifyParams) -> Result<IdentifyPlan, ErrorObject> {
        let id = self
            .validator
            .identify(p, &self.motion_from(true)?)
            .map_err(|m| ErrorObject::new(ErrorCode::Rejected, m))?;
        let inertia = self.validator.controller().dob.nominal_inertia_kgm2[id.joint];
        Ok(IdentifyPlan {
            joint: p.joint,
            band_hz: id.band_hz,
            duration_s: id.duration_s(),
            peak_torque_nm: id.excitation.peak_nm(),
            excursion_bound_deg: id.excitation.excursion_bound_rad(inertia).to_degrees(),
            allowed_deg: id.allowed_rad.map(f64::to_degrees),
        })
    }

    /// Runs an identification from Holding and answers with its report.
    async fn identify(&self, p: IdentifyParams) -> Result<IdentifyReport, ErrorObject> {
        let id = self
            .validator
            .identify(&p, &self.motion_from(true)?)
            .map_err(|m| ErrorObject::new(ErrorCode::Rejected, m))?;
        {
            let mut slot = self.identification.lock().expect("identification lock");
            if slot.is_some() {
                return Err(ErrorObject::new(ErrorCode::WrongState, "an identification is already running"));
            }
            // Armed before the start, so it sees the cycle before the first.
            *slot = Some(Collector::new(id.joint, id.samples()));
        }
        let take = || self.identification.lock().expect("identification lock").take();
        if let Err(e) = self.command(Command::Start(Motion::Identify(id))).await {
            take();
            return Err(e);
        }
        // Generous: a lockstep simulation on a loaded machine may run slower than the clock.
        let deadline = Instant::now() + Duration::from_secs_f64(3.0 * id.duration_s()) + 5 * REPLY_TIMEOUT;
        let ending = loop {
            tokio::time::sleep(Duration::from_millis(20)).await;
            let ending = self.identification.lock().expect("identification lock").as_ref().and_then(Collector::ending);
            if let Some(ending) = ending {
                break ending;
            }
            if Instant::now() > deadline {
                take();
                return Err(ErrorObject::new(
                    ErrorCode::Timeout,
                    "identify: the control thread stopped reporting; see `scaractl status`",
                ));
            }
        };
        let samples = take().expect("armed above").into_samples();
        let c = self.validator.controller();
        let joint = id.joint + 1;
        let ran = format!("after {:.2} s of {:.2} s", samples.t_s.len() as f64 / c.pd_rate_hz, id.duration_s());
        let refused = |why: String| Err(ErrorObject::new(ErrorCode::Rejected, why));
        match ending {
            Ending::Completed => {}
            Ending::Guard => {
                return refused(format!(
                    "identify joint {joint}: stopped {ran}: the joint neared its soft limit or its following-error \
                     limit; it holds where it was. Lower --amplitude or raise the band's lower edge"
                ))
            }
            Ending::Stopped(state) => {
                return refused(format!("identify joint {joint}: stopped {ran}; the arm is {state}"))
            }
            Ending::Gap => {
                return Err(ErrorObject::new(
                    ErrorCode::Internal,
                    format!("identify joint {joint}: telemetry was lost {ran} (the daemon was too busy); run it again"),
                ))
            }
        }
        let chain =
            MeasurementChain { sample_period_s: 1.0 / c.pd_rate_hz, delay_samples: c.actuation_delay_cycles as u32 };
        let mut report = IdentifyReport::analyse(id.joint, &samples, id.band_hz, &chain)
            .map_err(|m| ErrorObject::new(ErrorCode::Rejected, m))?;
        report.configured_inertia_kgm2 = Some(c.dob.nominal_inertia_kgm2[id.joint]);
        Ok(report)
    }

    fn record(&self, p: RecordParams) -> Result<Recording, ErrorObject> {
        let mut recorder = self.recorder.lock().expect("recorder lock");
        match p.action {
            RecordAction::Start => {
                if let Some(r) = recorder.as_ref() {
                    return Err(ErrorObject::new(
                        ErrorCode::WrongState,
                        format!("already recording to {}", r.path().display()),
                    ));
                }
                let every = Every { decimate: p.decimate.unwrap_or(1), duration_s: p.duration_s };
                if !(1..=MAX_DECIMATE).contains(&every.decimate) {
                    let message = format!("decimate {} is outside 1..={MAX_DECIMATE}", every.decimate);
                    return Err(ErrorObject::new(ErrorCode::InvalidParams, message));
                }
                if every.duration_s.is_some_and(|d| !(d > 0.0 && d <= MAX_RECORD_S)) {
                    let message = format!("duration_s {:?} is outside (0, {MAX_RECORD_S}] s", every.duration_s);
                    return Err(ErrorObject::new(ErrorCode::InvalidParams, message));
                }
                let name = p.name.unwrap_or_else(|| {
                    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH);
                    format!("scarad-{}.csv", now.map_or(0, |d| d.as_secs()))
                });
                let r = self.recordings.create(&name).map_err(|e| {
                    let code = match e {
                        CreateError::Name(_) => ErrorCode::InvalidParams,
                        CreateError::Exists(_) => ErrorCode::Rejected,
                        CreateError::Io(..) => ErrorCode::Internal,
                    };
                    ErrorObject::new(code, e.to_string())
                })?;
                let file = r.path().into();
                *recorder = Some(r.keeping(every));
                Ok(Recording { file, rows: None })
            }
            RecordAction::Stop => {
                let r = recorder.take().ok_or_else(|| ErrorObject::new(ErrorCode::WrongState, "not recording"))?;
                finish(r).map_err(|e| ErrorObject::new(ErrorCode::Internal, e))
            }
        }
    }

    /// Flushes and closes the recording in progress, if any (the daemon is stopping).
    pub fn finish_recording(&self) {
        if let Some(r) = self.recorder.lock().expect("recorder lock").take() {
            match finish(r) {
                Ok(Recording { file, rows }) => {
                    tracing::info!("recording {} closed, {} rows", file.display(), rows.unwrap_or(0));
                }
                Err(e) => tracing::error!("{e}"),
            }
        }
    }
}

/// A flag raised while its guard lives, however the holder ends (a dropped request too).
struct Flag<'a>(&'a AtomicBool);

impl<'a> Flag<'a> {
    /// Raises `flag`, unless it is up already.
    fn raise(flag: &'a AtomicBool) -> Option<Flag<'a>> {
        (!flag.swap(true, Ordering::SeqCst)).then_some(Flag(flag))
    }
}

impl Drop for Flag<'_> {
    fn drop(&mut self) {
        self.0.store(false, Ordering::SeqCst);
    }
}

/// Flushes a recording to its file: whole rows only.
fn finish(mut r: Recorder) -> Result<Recording, String> {
    r.flush().map_err(|e| format!("recording {}: {e}", r.path().display()))?;
    Ok(Recording { file: r.path().into(), rows: Some(r.rows()) })
}

/// Reads a request's params as method `M`'s, answers them with `handle`, and writes its reply
/// as the result.
async fn answer<M: Method, F: Future<Output = Result<M::Reply, ErrorObject>>>(
    params: Value,
    handle: impl FnOnce(M) -> F,
) -> Result<Value, ErrorObject> {
    Ok(result::<M>(handle(parse(params)?).await?))
}

/// A request's params as method `M`'s; none given (`null`) are none, `{}`.
fn parse<M: Method>(params: Value) -> Result<M, ErrorObject> {
    let params = if params.is_null() { json!({}) } else { params };
    serde_json::from_value(params).map_err(|e| ErrorObject::new(ErrorCode::InvalidParams, e.to_string()))
}

/// A reply of method `M` as a response's result.
fn result<M: Method>(reply: M::Reply) -> Value {
    serde_json::to_value(reply).expect("replies serialise")
}

fn not_run_yet() -> ErrorObject {
    ErrorObject::new(ErrorCode::WrongState, "the control thread has not run yet")
}

fn refusal_error(refusal: &Refusal) -> ErrorObject {
    ErrorObject::new(ErrorCode::WrongState, refusal.to_string())
}

/// The connections served at once. Beyond them a connection gets an e-stop window.
pub const MAX_CONNECTIONS: usize = 32;
/// A connection that completes no line and takes no reply for this long is closed (a
/// `subscribe` stream only needs its replies taken).
pub const IDLE_TIMEOUT: Duration = Duration::from_secs(60);
/// Over [`MAX_CONNECTIONS`], a new connection is served one `estop` if it sends it within this
/// long, and then closed; any other request is refused.
pub const ESTOP_WINDOW: Duration = Duration::from_secs(1);
/// E-stop windows open at once. The newest connections get them: a new one closes the oldest
/// still waiting for its line, so a flood of connections cannot keep the next
/// `scaractl estop` out.
pub const ESTOP_WINDOWS: usize = 16;

/// How many connections the server serves, and for how long (the constants above; tests
/// shorten them).
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// [`MAX_CONNECTIONS`].
    pub connections: usize,
    /// [`IDLE_TIMEOUT`].
    pub idle: Duration,
    /// [`ESTOP_WINDOW`].
    pub estop_window: Duration,
    /// [`ESTOP_WINDOWS`].
    pub estop_windows: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            connections: MAX_CONNECTIONS,
            idle: IDLE_TIMEOUT,
            estop_window: ESTOP_WINDOW,
            estop_windows: ESTOP_WINDOWS,
        }
    }
}

/// Binds the control socket with mode 0660 (a stale socket file is replaced; anything else
/// at the path, or a daemon answering there, is refused). The socket is bound and made
/// listening under a temporary name and renamed into place, so that it appears ready: a
/// client that sees the file between `bind` and `listen` would be refused. Call it within
/// the runtime.
pub fn bind(path: &Path) -> anyhow::Result<UnixListener> {
    let context = || format!("binding the control socket {} (socket.path)", path.display());
    if std::os::unix::net::UnixStream::connect(path).is_ok() {
        return Err(anyhow::anyhow!("a daemon is serving there already")).with_context(context);
    }
    let mut binding = path.as_os_str().to_owned();
    binding.push(".binding");
    let binding = std::path::PathBuf::from(binding);
    for stale in [path, &binding] {
        remove_stale_socket(stale).with_context(context)?;
    }
    let listener = UnixListener::bind(&binding).with_context(context)?;
    std::fs::set_permissions(&binding, std::fs::Permissions::from_mode(0o660)).with_context(context)?;
    std::fs::rename(&binding, path).with_context(context)?;
    Ok(listener)
}

/// Removes a socket file nobody serves; refuses to remove anything else.
fn remove_stale_socket(path: &Path) -> anyhow::Result<()> {
    match std::fs::symlink_metadata(path) {
        Ok(meta) if meta.file_type().is_socket() => Ok(std::fs::remove_file(path)?),
        Ok(_) => anyhow::bail!("{} exists and is not a socket; not replaced", path.display()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e.into()),
    }
}

/// Serves connections until the listener fails: up to `limits.connections` in full, and
/// beyond them e-stop windows.
pub async fn serve(listener: UnixListener, shared: Arc<Shared>, limits: Limits) {
    let slots = Arc::new(Semaphore::new(limits.connections));
    let windows = Arc::new(Windows::new(limits.estop_windows));
    loop {
        match listener.accept().await {
            Ok((stream, _)) => match Arc::clone(&slots).try_acquire_owned() {
                Ok(slot) => {
                    let shared = Arc::clone(&shared);
                    tokio::spawn(async move {
                        connection(stream, shared, limits).await;
                        drop(slot);
                    });
                }
                Err(_) => {
                    let window = windows.open().await;
                    tokio::spawn(estop_window(stream, window, Arc::clone(&shared), Arc::clone(&windows), limits));
                }
            },
            Err(e) => {
                tracing::error!("control socket accept failed: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// A line read from a connection.
enum Line {
    /// A complete line, without its newline (the last line may lack one).
    Complete,
    /// More than [`Request::MAX_LINE_BYTES`] without a newline; not read further.
    TooLong,
    /// The client has closed its end.
    End,
}

/// Reads the next line into `buf`, buffering at most [`Request::MAX_LINE_BYTES`] and its
/// newline.
async fn read_line(reader: &mut BufReader<OwnedReadHalf>, buf: &mut Vec<u8>) -> std::io::Result<Line> {
    buf.clear();
    let n = (&mut *reader).take(Request::MAX_LINE_BYTES as u64 + 1).read_until(b'\n', buf).await?;
    Ok(if buf.last() == Some(&b'\n') {
        buf.pop();
        Line::Complete
    } else if n > Request::MAX_LINE_BYTES {
        Line::TooLong
    } else if n == 0 {
        Line::End
    } else {
        Line::Complete
    })
}

fn too_long() -> Response {
    let error = ErrorObject::new(
        ErrorCode::InvalidRequest,
        format!("the line is longer than {} bytes; closing the connection", Request::MAX_LINE_BYTES),
    );
    Response::err(Value::Null, error)
}

fn line_of(response: &Response) -> String {
    serde_json::to_string(response).expect("responses serialise")
}

/// One connection: its requests in turn, the replies and any `subscribe` stream through one
/// writer task, which gives up on a client that takes no reply for `limits.idle`.
async fn connection(stream: UnixStream, shared: Arc<Shared>, limits: Limits) {
    let (read, mut write) = stream.into_split();
    let (tx, mut rx) = mpsc::channel::<String>(64);
    let writer = tokio::spawn(async move {
        while let Some(line) = rx.recv().await {
            let sent = async { write.write_all(line.as_bytes()).await.and(write.write_all(b"\n").await) };
            if !matches!(tokio::time::timeout(limits.idle, sent).await, Ok(Ok(()))) {
                break;
            }
        }
    });
    let mut reader = BufReader::new(read);
    let mut buf = Vec::new();
    // A stream of `subscribe` replies; ended with the connection.
    let mut subscription: Option<JoinHandle<()>> = None;
    loop {
        let subscribed = subscription.is_some();
        let next = async {
            if subscribed {
                Ok(read_line(&mut reader, &mut buf).await)
            } else {
                tokio::time::timeout(limits.idle, read_line(&mut reader, &mut buf)).await
            }
        };
        let line = tokio::select! {
            line = next => line,
            // The writer gave up: nobody takes the replies.
            () = tx.closed() => break,
        };
        let response = match line {
            Ok(Ok(Line::Complete)) if buf.trim_ascii().is_empty() => continue,
            Ok(Ok(Line::Complete)) => match Request::from_line(&buf) {
                Err(e) => Response::err(Value::Null, e),
                Ok(request) if request.method == SubscribeParams::NAME && subscribed => {
                    Response::err(request.id, ErrorObject::new(ErrorCode::WrongState, "already subscribed"))
                }
                Ok(request) if request.method == SubscribeParams::NAME => {
                    match subscribe(&shared, &request, tx.clone()) {
                        Ok(stream) => {
                            subscription = Some(stream);
                            continue;
                        }
                        Err(e) => Response::err(request.id, e),
                    }
                }
                Ok(request) => shared.respond(request).await,
            },
            Ok(Ok(Line::TooLong)) => {
                let _ = tx.send(line_of(&too_long())).await;
                break;
            }
            // The client went, the socket failed, or it sent no line for `limits.idle`.
            Ok(Ok(Line::End) | Err(_)) | Err(_) => break,
        };
        if tx.send(line_of(&response)).await.is_err() {
            break;
        }
    }
    if let Some(stream) = subscription {
        stream.abort();
    }
    drop(tx);
    let _ = writer.await;
}

/// The e-stop windows: at most `max` connections (and so file descriptors) at once, those
/// still waiting for their line oldest first, each with the sender that keeps it waiting.
struct Windows {
    slots: Arc<Semaphore>,
    waiting: Mutex<std::collections::VecDeque<(u64, oneshot::Sender<()>)>>,
    next: AtomicU64,
}

/// An open e-stop window.
struct Window {
    id: u64,
    _slot: OwnedSemaphorePermit,
    /// Fails when a newer connection takes the window.
    taken: oneshot::Receiver<()>,
}

impl Windows {
    fn new(max: usize) -> Windows {
        Windows {
            slots: Arc::new(Semaphore::new(max)),
            waiting: Mutex::new(std::collections::VecDeque::new()),
            next: AtomicU64::new(0),
        }
    }

    /// A window for a new connection. If all are open, the oldest still waiting for its line
    /// is closed, and this waits until it is gone (if every window is serving its `estop`,
    /// until one is done).
    async fn open(&self) -> Window {
        let slot = match Arc::clone(&self.slots).try_acquire_owned() {
            Ok(slot) => slot,
            Err(_) => {
                drop(self.waiting.lock().expect("windows lock").pop_front());
                Arc::clone(&self.slots).acquire_owned().await.expect("the semaphore is never closed")
            }
        };
        let id = self.next.fetch_add(1, Ordering::Relaxed);
        let (keep, taken) = oneshot::channel();
        self.waiting.lock().expect("windows lock").push_back((id, keep));
        Window { id, _slot: slot, taken }
    }

    /// The window's line is in: it is no longer taken by a newer connection.
    fn read(&self, id: u64) {
        self.waiting.lock().expect("windows lock").retain(|(i, _)| *i != id);
    }
}

/// A connection over [`MAX_CONNECTIONS`]: its first line, if it comes within the window and is
/// an `estop`, is served; anything else is refused, and the connection closed.
async fn estop_window(
    stream: UnixStream,
    mut window: Window,
    shared: Arc<Shared>,
    windows: Arc<Windows>,
    limits: Limits,
) {
    let (read, mut write) = stream.into_split();
    let mut reader = BufReader::new(read);
    let mut buf = Vec::new();
    let line = tokio::select! {
        line = tokio::time::timeout(limits.estop_window, read_line(&mut reader, &mut buf)) => line.ok(),
        _ = &mut window.taken => None,
    };
    windows.read(window.id);
    let busy = |id: Value| {
        let error = ErrorObject::new(
            ErrorCode::WrongState,
            format!(
                "the daemon serves {} connections at once; over that only `estop` is served, sent within {:?} of \
                 connecting",
                limits.connections, limits.estop_window
            ),
        );
        Response::err(id, error)
    };
    let response = match line {
        Some(Ok(Line::Complete)) => match Request::from_line(&buf) {
            Ok(request) if request.method == EStop::NAME => shared.respond(request).await,
            Ok(request) => busy(request.id),
            Err(e) => Response::err(Value::Null, e),
        },
        Some(Ok(Line::TooLong)) => too_long(),
        _ => busy(Value::Null),
    };
    let reply = format!("{}\n", line_of(&response));
    let _ = tokio::time::timeout(limits.estop_window, write.write_all(reply.as_bytes())).await;
}

/// `subscribe {"rate_hz": N}`: status lines at N Hz (1..=100) until the connection ends.
fn subscribe(shared: &Arc<Shared>, request: &Request, tx: mpsc::Sender<String>) -> Result<JoinHandle<()>, ErrorObject> {
    let p: SubscribeParams = parse(request.params.clone())?;
    if !(1.0..=100.0).contains(&p.rate_hz) {
        return Err(ErrorObject::new(ErrorCode::InvalidParams, format!("rate_hz {} must be in 1..=100", p.rate_hz)));
    }
    let shared = Arc::clone(shared);
    let id = request.id.clone();
    Ok(tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / p.rate_hz));
        loop {
            tick.tick().await;
            let status = result::<SubscribeParams>(shared.status());
            if tx.send(line_of(&Response::ok(id.clone(), status))).await.is_err() {
                break;
            }
        }
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use scarad_drivers::FrameSet;
    use tokio::io::AsyncReadExt;

    /// A server with `limits` on a socket in `dir`, no control thread behind it.
    fn server(dir: &Path, limits: Limits) -> std::path::PathBuf {
        let config = Config::parse(include_str!("../../systemd/scarad.toml"), Path::new("scarad.toml")).unwrap();
        let recordings = RecordingDirectory::open(dir).unwrap();
        let budget = BusBudget { bitrate: 500_000, frames: FrameSet::default(), period: Duration::from_millis(1) };
        let (commands, _) = rtrb::RingBuffer::new(1);
        let socket = dir.join("scarad.sock");
        tokio::spawn(serve(
            bind(&socket).unwrap(),
            Shared::new(&config, TaughtZeros::default(), recordings, budget, commands).unwrap(),
            limits,
        ));
        socket
    }

    /// All the daemon writes until it closes the connection, and when it closed it.
    async fn until_closed(mut stream: UnixStream) -> (String, Instant) {
        let mut text = String::new();
        stream.read_to_string(&mut text).await.unwrap();
        (text, Instant::now())
    }

    #[tokio::test]
    async fn a_quiet_connection_is_closed_after_the_idle_time_and_a_subscribed_one_is_not() {
        let dir = tempfile::tempdir().unwrap();
        let idle = Duration::from_millis(200);
        let socket = server(dir.path(), Limits { idle, ..Limits::default() });
        let started = Instant::now();
        let quiet = UnixStream::connect(&socket).await.unwrap();
        let mut subscribed = UnixStream::connect(&socket).await.unwrap();
        subscribed.write_all(b"{\"method\":\"subscribe\",\"params\":{\"rate_hz\":20}}\n").await.unwrap();
        let (said, closed) = until_closed(quiet).await;
        let after = closed - started;
        assert!(said.is_empty() && after >= idle && after < 5 * idle, "closed after {after:?}: {said}");
        let mut lines = BufReader::new(subscribed).lines();
        while started.elapsed() < 4 * idle {
            let line = tokio::time::timeout(idle, lines.next_line()).await.expect("the stream goes on");
            assert!(line.unwrap().unwrap().contains("\"result\""));
        }
    }

    #[tokio::test]
    async fn over_the_bound_a_connection_may_only_estop_and_the_newest_windows_stay_open() {
        let dir = tempfile::tempdir().unwrap();
        let window = Duration::from_millis(300);
        let limits = Limits { connections: 1, estop_window: window, estop_windows: 2, ..Limits::default() };
        let socket = server(dir.path(), limits);
        let _served = UnixStream::connect(&socket).await.unwrap();
        let mut asks = UnixStream::connect(&socket).await.unwrap();
        asks.write_all(b"{\"id\":5,\"method\":\"status\"}\n").await.unwrap();
        let (said, _) = until_closed(asks).await;
        assert!(said.contains("\"id\":5") && said.contains("serves 1 connections at once"), "{said}");

        // Three quiet ones over the bound: the third closes the first's window at once.
        let started = Instant::now();
        let mut quiet = Vec::new();
        for _ in 0..3 {
            quiet.push(UnixStream::connect(&socket).await.unwrap());
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let closed: Vec<Duration> = {
            let mut closed = Vec::new();
            for stream in quiet {
                let (said, at) = until_closed(stream).await;
                assert!(said.contains("only `estop` is served"), "{said}");
                closed.push(at - started);
            }
            closed
        };
        assert!(closed[0] < window / 2, "the oldest window closed after {:?}", closed[0]);
        assert!(closed[1] >= window && closed[2] >= window, "{closed:?}");
    }
}
