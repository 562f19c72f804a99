//! The non-real-time side: the control socket (JSON lines, mode 0660), the telemetry pump
//! that feeds the status tracker and the recorder, and command dispatch to the control
//! thread with its replies routed back to the waiting client.

use crate::config::Config;
use crate::identify::{Collector, Ending, IdentifyReport};
use crate::messages::{ArmState, Command, Refusal, Reply, Request as RtRequest, Telemetry};
use crate::protocol::{
    Disable, Done, EStop, Enable, ErrorCode, ErrorObject, GetStatus, IdentifyParams, JogParams, LineParams, Method,
    MoveParams, PathParams, RecordAction, RecordParams, Recording, Request, Reset, Response, SetModeParams, Status,
    Stop, SubscribeParams,
};
use crate::recording::Recorder;
use crate::requests::Validator;
use crate::status::{BusBudget, Tracker};
use scarad_control::identify::MeasurementChain;
use scarad_control::{JointVector, Mode, Motion};
use serde_json::{json, Value};
use std::collections::HashMap;
use std::future::Future;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{mpsc, oneshot};

/// How long a command waits for the control thread.
const REPLY_TIMEOUT: Duration = Duration::from_secs(2);

/// State shared by the socket's connections and the telemetry pump.
pub struct Shared {
    validator: Validator,
    recording_dir: std::path::PathBuf,
    tracker: Mutex<Tracker>,
    commands: Mutex<rtrb::Producer<RtRequest>>,
    pending: Mutex<HashMap<u64, oneshot::Sender<Reply>>>,
    next_id: AtomicU64,
    recorder: Mutex<Option<Recorder>>,
    /// The identification in progress, fed from telemetry like the recorder.
    identification: Mutex<Option<Collector>>,
}

impl Shared {
    /// The shared state over the command queue's producer end.
    pub fn new(config: &Config, bus: BusBudget, commands: rtrb::Producer<RtRequest>) -> Arc<Shared> {
        Arc::new(Shared {
            validator: Validator::new(config),
            recording_dir: config.recording.directory.clone(),
            tracker: Mutex::new(Tracker::new(bus)),
            commands: Mutex::new(commands),
            pending: Mutex::new(HashMap::new()),
            next_id: AtomicU64::new(1),
            recorder: Mutex::new(None),
            identification: Mutex::new(None),
        })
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
        self.tracker.lock().expect("tracker lock").status(recording)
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

    /// Sends a command to the control thread and waits for its verdict.
    pub async fn command(&self, command: Command) -> Result<(), ErrorObject> {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = oneshot::channel();
        self.pending.lock().expect("pending lock").insert(id, tx);
        if self.commands.lock().expect("command lock").push(RtRequest { id, command }).is_err() {
            self.pending.lock().expect("pending lock").remove(&id);
            return Err(ErrorObject::new(ErrorCode::Timeout, "the control thread's command queue is full; try again"));
        }
        match tokio::time::timeout(REPLY_TIMEOUT, rx).await {
            Ok(Ok(Reply { result: Ok(()), cycle, .. })) => {
                // Answer once the status shows the command's effect, so that a client's next
                // `status` never sees the state from before it.
                let deadline = Instant::now() + REPLY_TIMEOUT;
                while self.latest().is_none_or(|t| t.cycle < cycle) && Instant::now() < deadline {
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                Ok(())
            }
            Ok(Ok(Reply { result: Err(refusal), .. })) => Err(refusal_error(&refusal)),
            _ => {
                self.pending.lock().expect("pending lock").remove(&id);
                Err(ErrorObject::new(ErrorCode::Timeout, "the control thread did not answer"))
            }
        }
    }

    /// A command that answers `{}` once the control thread took it.
    async fn order(&self, command: Command) -> Result<Done, ErrorObject> {
        self.command(command).await.map(|()| Done {})
    }

    /// Sends a validated motion, or says why validation rejected it.
    async fn start(&self, validated: Result<Command, String>) -> Result<Done, ErrorObject> {
        self.order(validated.map_err(|m| ErrorObject::new(ErrorCode::Rejected, m))?).await
    }

    /// The current joint setpoint, for validating a motion from where the arm is.
    fn current_setpoint(&self, needs_holding: bool) -> Result<JointVector<2>, ErrorObject> {
        let t = self.latest().ok_or_else(not_run_yet)?;
        if needs_holding && t.state != ArmState::Holding {
            return Err(ErrorObject::new(
                ErrorCode::WrongState,
                format!(
                    "the arm is {:?}; motions start from Holding (`enable`, and wait for the motion to end)",
                    t.state
                ),
            ));
        }
        Ok(JointVector::from(t.setpoint_rad))
    }

    /// The controller's mode now: paths are planned for it.
    fn current_mode(&self) -> Result<Mode, ErrorObject> {
        let t = self.latest().ok_or_else(not_run_yet)?;
        Ok(t.mode)
    }

    /// Answers one request.
    pub async fn dispatch(&self, method: &str, params: Value) -> Result<Value, ErrorObject> {
        match method {
            GetStatus::NAME => answer(params, |GetStatus {}| async { Ok(self.status()) }).await,
            Enable::NAME => answer(params, |Enable {}| self.order(Command::Enable)).await,
            Disable::NAME => answer(params, |Disable {}| self.order(Command::Disable)).await,
            Stop::NAME => answer(params, |Stop {}| self.order(Command::Stop)).await,
            EStop::NAME => answer(params, |EStop {}| self.order(Command::EStop)).await,
            Reset::NAME => answer(params, |Reset {}| self.order(Command::Reset)).await,
            SetModeParams::NAME => answer(params, |p: SetModeParams| self.order(Command::SetMode(p.mode))).await,
            MoveParams::NAME => {
                answer(params, |p: MoveParams| async move {
                    let from = self.current_setpoint(true)?;
                    self.start(self.validator.move_to(&p, &from)).await
                })
                .await
            }
            LineParams::NAME => {
                answer(params, |p: LineParams| async move {
                    let (from, mode) = (self.current_setpoint(true)?, self.current_mode()?);
                    self.start(self.validator.line(&p, &from, mode)).await
                })
                .await
            }
            PathParams::NAME => {
                answer(params, |p: PathParams| async move {
                    let (from, mode) = (self.current_setpoint(true)?, self.current_mode()?);
                    self.start(self.validator.path(&p, &from, mode)).await
                })
                .await
            }
            JogParams::NAME => {
                answer(params, |p: JogParams| async move {
                    // A continuous jog is renewed while it jogs: only a step needs Holding.
                    let from = self.current_setpoint(p.velocity.is_none())?;
                    self.start(self.validator.jog(&p, &from, Instant::now())).await
                })
                .await
            }
            RecordParams::NAME => answer(params, |p: RecordParams| async { self.record(p) }).await,
            IdentifyParams::NAME => answer(params, |p: IdentifyParams| self.identify(p)).await,
            _ => Err(ErrorObject::new(
                ErrorCode::MethodNotFound,
                format!("unknown method `{method}` (see `scaractl --help` for the methods)"),
            )),
        }
    }

    /// Runs an identification from Holding and answers with its report.
    async fn identify(&self, p: IdentifyParams) -> Result<IdentifyReport, ErrorObject> {
        let id = self
            .validator
            .identify(&p, &self.current_setpoint(true)?)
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
                return refused(format!("identify joint {joint}: stopped {ran}; the arm is {state:?}"))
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
                let name = match p.name {
                    Some(n) if n.is_empty() || n.contains('/') || n.starts_with('.') => {
                        return Err(ErrorObject::new(
                            ErrorCode::InvalidParams,
                            format!("`{n}` is not a plain file name"),
                        ))
                    }
                    Some(n) => n,
                    None => format!(
                        "scarad-{}.csv",
                        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
                    ),
                };
                let path = self.recording_dir.join(name);
                let r = Recorder::create(&path)
                    .map_err(|e| ErrorObject::new(ErrorCode::Internal, format!("{}: {e}", path.display())))?;
                *recorder = Some(r);
                Ok(Recording { file: path, rows: None })
            }
            RecordAction::Stop => {
                let mut r = recorder.take().ok_or_else(|| ErrorObject::new(ErrorCode::WrongState, "not recording"))?;
                r.flush().map_err(|e| ErrorObject::new(ErrorCode::Internal, e.to_string()))?;
                Ok(Recording { file: r.path().into(), rows: Some(r.rows()) })
            }
        }
    }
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

/// Binds the control socket with mode 0660 (a stale socket file is replaced). The socket is
/// bound and made listening under a temporary name and renamed into place, so that it appears
/// ready: a client that sees the file between `bind` and `listen` would be refused.
pub fn bind(path: &Path) -> std::io::Result<UnixListener> {
    let mut binding = path.as_os_str().to_owned();
    binding.push(".binding");
    let binding = std::path::PathBuf::from(binding);
    if binding.exists() {
        std::fs::remove_file(&binding)?;
    }
    let listener = UnixListener::bind(&binding)?;
    std::fs::set_permissions(&binding, std::fs::Permissions::from_mode(0o660))?;
    std::fs::rename(&binding, path)?;
    Ok(listener)
}

/// Serves connections until the listener fails.
pub async fn serve(listener: UnixListener, shared: Arc<Shared>) {
    loop {
        match listener.accept().await {
            Ok((stream, _)) => {
                tokio::spawn(connection(stream, Arc::clone(&shared)));
            }
            Err(e) => {
                tracing::error!("control socket accept failed: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

async fn connection(stream: UnixStream, shared: Arc<Shared>) {
    let (read, mut write) = stream.into_split();
    let (tx, mut rx) = mpsc::channel::<String>(64);
    let writer = tokio::spawn(async move {
        while let Some(line) = rx.recv().await {
            if write.write_all(line.as_bytes()).await.is_err() || write.write_all(b"\n").await.is_err() {
                break;
            }
        }
    });
    let mut lines = BufReader::new(read).lines();
    while let Ok(Some(line)) = lines.next_line().await {
        if line.trim().is_empty() {
            continue;
        }
        let response = match serde_json::from_str::<Value>(&line) {
            Err(e) => Response::err(Value::Null, ErrorObject::new(ErrorCode::ParseError, format!("not JSON: {e}"))),
            Ok(value) => match serde_json::from_value::<Request>(value) {
                Err(e) => Response::err(
                    Value::Null,
                    ErrorObject::new(ErrorCode::InvalidRequest, format!("not a request: {e}")),
                ),
                Ok(request) if request.method == SubscribeParams::NAME => {
                    match subscribe(&shared, &request, tx.clone()) {
                        Ok(()) => continue,
                        Err(e) => Response::err(request.id, e),
                    }
                }
                Ok(request) => {
                    let id = request.id.clone();
                    match shared.dispatch(&request.method, request.params).await {
                        Ok(result) => Response::ok(id, result),
                        Err(error) => Response::err(id, error),
                    }
                }
            },
        };
        if tx.send(serde_json::to_string(&response).expect("responses serialise")).await.is_err() {
            break;
        }
    }
    drop(tx);
    let _ = writer.await;
}

/// `subscribe {"rate_hz": N}`: status lines at N Hz (1..=100) until the client goes.
fn subscribe(shared: &Arc<Shared>, request: &Request, tx: mpsc::Sender<String>) -> Result<(), ErrorObject> {
    let p: SubscribeParams = parse(request.params.clone())?;
    if !(1.0..=100.0).contains(&p.rate_hz) {
        return Err(ErrorObject::new(ErrorCode::InvalidParams, format!("rate_hz {} must be in 1..=100", p.rate_hz)));
    }
    let shared = Arc::clone(shared);
    let id = request.id.clone();
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / p.rate_hz));
        loop {
            tick.tick().await;
            let status = result::<SubscribeParams>(shared.status());
            let line = serde_json::to_string(&Response::ok(id.clone(), status)).expect("serialises");
            if tx.send(line).await.is_err() {
                break;
            }
        }
    });
    Ok(())
}
