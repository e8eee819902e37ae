//! The daemon's event loop: control requests, engine events, worker
//! hand-off, the health watch, systemd notifications and shutdown.
//!
//! One task owns the decisions. It wakes on a control request, on a signal
//! and on a short tick; on each tick it drains the engine's events (a
//! finished side starts its workers), runs the health watch, pings the
//! watchdog and refreshes systemd's status line. Slow engine calls (the
//! test photograph behind `confirm-side`) run on blocking threads so the
//! loop, and with it the watchdog, never stalls.

use crate::control::{self, AccessPolicy, Envelope};
use crate::engine::{CaptureEngine, EngineEvent, EngineSnapshot, OperatorRequest, RunState};
use crate::health::{HealthAlarm, HealthWatch};
use crate::logs::LogRing;
use crate::notify::Notifier;
use crate::protocol::{Request, Response};
use crate::status::DaemonStatus;
use crate::workers::{Supervisor, WorkerConfig, WorkerStage};
use hemi::Side;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// How the daemon runs, beyond the engine it drives.
#[derive(Clone, Debug)]
pub struct DaemonOptions {
    /// The control socket's path.
    pub socket: PathBuf,
    /// Who may use the control socket.
    pub policy: AccessPolicy,
    /// The merge and fit worker commands.
    pub workers: WorkerConfig,
    /// Where fit workers write reflectance fields (default `<session>/fields`).
    pub fields_dir: Option<PathBuf>,
    /// Start capturing without waiting for `rigctl start`.
    pub auto_start: bool,
    /// Exit once capture is over and every worker has finished.
    pub exit_when_done: bool,
    /// How often the loop looks at the engine.
    pub tick: Duration,
    /// The longest wait for the current photograph on shutdown.
    pub shutdown_grace: Duration,
    /// How often a request nobody answered is repeated in the log and
    /// systemd's status.
    pub remind_every: Duration,
    /// The web dashboard, if it is served.
    pub web: Option<crate::web::WebOptions>,
}

impl DaemonOptions {
    /// Defaults with the control socket at `socket`.
    pub fn new(socket: PathBuf) -> DaemonOptions {
        DaemonOptions {
            socket,
            policy: AccessPolicy::default(),
            workers: WorkerConfig::default(),
            fields_dir: None,
            auto_start: false,
            exit_when_done: false,
            tick: Duration::from_millis(50),
            shutdown_grace: Duration::from_secs(60),
            remind_every: Duration::from_secs(600),
            web: None,
        }
    }
}

/// Errors that stop the daemon from starting.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The control socket could not be set up.
    #[error(transparent)]
    Control(#[from] control::ControlError),
    /// The web dashboard could not be set up.
    #[error(transparent)]
    Web(#[from] crate::web::WebError),
    /// The daemon's state file could not be read or written.
    #[error("daemon state {path}: {reason}")]
    State {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

/// How the daemon ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// A signal asked it to stop; the session is resumable.
    Signalled,
    /// Capture and workers were done (with `exit_when_done`).
    Done {
        /// The engine's final state.
        state: RunState,
        /// Sides whose workers failed.
        failed_workers: Vec<Side>,
    },
}

/// What the daemon remembers across restarts, in `<session>/rigd-state.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct PersistedState {
    /// Whether the operator has started the capture.
    started: bool,
    /// Sides whose workers finished.
    workers_done: Vec<Side>,
}

const STATE_FILE: &str = "rigd-state.json";

impl PersistedState {
    fn load(session: &Path) -> Result<PersistedState, DaemonError> {
        let path = session.join(STATE_FILE);
        match std::fs::read_to_string(&path) {
            Ok(text) => serde_json::from_str(&text).map_err(|e| DaemonError::State {
                path,
                reason: e.to_string(),
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(PersistedState::default()),
            Err(e) => Err(DaemonError::State {
                path,
                reason: e.to_string(),
            }),
        }
    }

    fn save(&self, session: &Path) -> std::io::Result<()> {
        let path = session.join(STATE_FILE);
        let tmp = session.join(format!("{STATE_FILE}.tmp"));
        {
            let mut f = std::fs::File::create(&tmp)?;
            std::io::Write::write_all(&mut f, serde_json::to_string_pretty(self)?.as_bytes())?;
            f.sync_all()?;
        }
        std::fs::rename(tmp, path)
    }
}

struct Daemon {
    engine: Arc<dyn CaptureEngine>,
    opts: DaemonOptions,
    supervisor: Supervisor,
    notifier: Notifier,
    logs: LogRing,
    started_at: Instant,
    persisted: PersistedState,
    health: HealthWatch,
    last_state: Option<String>,
    /// When the engine entered its current state.
    state_since: Instant,
    /// When the operator was last reminded of a request.
    last_reminder: Instant,
}

/// Runs the daemon until `shutdown` resolves (a signal) or, with
/// `exit_when_done`, until capture and workers are done.
pub async fn run(
    engine: Arc<dyn CaptureEngine>,
    opts: DaemonOptions,
    notifier: Notifier,
    logs: LogRing,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<Outcome, DaemonError> {
    let paths = engine.paths();
    let persisted = PersistedState::load(&paths.session)?;
    let fields_dir = opts
        .fields_dir
        .clone()
        .unwrap_or_else(|| paths.session.join("fields"));
    let supervisor = Supervisor::new(opts.workers.clone(), paths.clone(), fields_dir.clone());
    let listener = control::bind(&opts.socket, &opts.policy)?;
    let (tx, mut rx) = mpsc::channel::<Envelope>(16);
    let web = match &opts.web {
        Some(web) => {
            Some(start_web(web, &opts.policy, &paths.session, &fields_dir, tx.clone()).await?)
        }
        None => None,
    };
    let server = tokio::spawn(control::serve(listener, opts.policy.clone(), tx));

    // The capture's own thresholds: one rule, configured in one place.
    let health = HealthWatch::new(engine.health_thresholds());
    let mut d = Daemon {
        engine,
        opts,
        supervisor,
        notifier,
        logs,
        started_at: Instant::now(),
        persisted,
        health,
        last_state: None,
        state_since: Instant::now(),
        last_reminder: Instant::now(),
    };
    d.recover_workers();
    if d.persisted.started || d.opts.auto_start {
        if d.engine.snapshot().state == RunState::Idle {
            match d.engine.start() {
                Ok(()) => tracing::info!(
                    resumed = d.persisted.started,
                    "capture {}",
                    if d.persisted.started {
                        "resumed after restart"
                    } else {
                        "started"
                    }
                ),
                Err(e) => tracing::error!("could not start the capture: {e}"),
            }
        }
        d.persisted.started = true;
        d.save_state();
    }
    let status = d.status();
    if let Err(e) = d.notifier.ready(&status.summary()) {
        tracing::warn!("sd_notify READY failed: {e}");
    }
    tracing::info!(socket = %d.opts.socket.display(), session = %paths.session.display(), "rigd ready");

    let mut tick = tokio::time::interval(d.opts.tick);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_ping = Instant::now();
    let mut last_status = Instant::now();
    tokio::pin!(shutdown);
    let outcome = loop {
        tokio::select! {
            _ = &mut shutdown => break Outcome::Signalled,
            Some((req, reply)) = rx.recv() => d.handle(req, reply),
            _ = tick.tick() => {
                d.on_tick();
                if let Some(period) = d.notifier.watchdog_period() {
                    if last_ping.elapsed() >= period {
                        let _ = d.notifier.watchdog();
                        last_ping = Instant::now();
                    }
                }
                if last_status.elapsed() >= Duration::from_secs(2) {
                    let _ = d.notifier.status(&d.status().summary());
                    last_status = Instant::now();
                }
                if d.opts.exit_when_done {
                    let st = d.status();
                    if st.all_done() {
                        break Outcome::Done {
                            state: st.engine.state.clone(),
                            failed_workers: st.workers.iter().filter(|w| w.stage == WorkerStage::Failed).map(|w| w.side).collect(),
                        };
                    }
                }
            }
        }
    };
    if outcome == Outcome::Signalled {
        d.stop_engine(&mut rx).await;
    }
    server.abort();
    if let Some(web) = web {
        web.abort();
        let _ = std::fs::remove_file(paths.session.join(WEB_URL_FILE));
        if let Some(crate::web::WebAddress::Unix(path)) = d.opts.web.as_ref().map(|w| &w.addr) {
            let _ = std::fs::remove_file(path);
        }
    }
    d.supervisor.kill_all();
    d.save_state();
    let _ = std::fs::remove_file(&d.opts.socket);
    let summary = d.status().summary();
    tracing::info!("rigd stopping: {summary}");
    let _ = d.notifier.stopping(&summary);
    Ok(outcome)
}

/// The file holding the dashboard's URL with its token (mode 0600).
pub const WEB_URL_FILE: &str = "rigd-web.url";

/// Binds the dashboard (TCP, or a Unix socket under the control socket's
/// policy), writes its URL to the session and serves it with the control
/// socket's request channel.
async fn start_web(
    web: &crate::web::WebOptions,
    policy: &AccessPolicy,
    session: &Path,
    fields_dir: &Path,
    requests: mpsc::Sender<Envelope>,
) -> Result<tokio::task::JoinHandle<()>, DaemonError> {
    use crate::web::{dashboard, WebAddress};
    let ctx = dashboard::DashboardContext {
        requests,
        session: session.to_path_buf(),
        fields_dir: fields_dir.to_path_buf(),
        token: web.token.clone(),
        allow_remote: web.allow_remote,
    };
    let url_file = session.join(WEB_URL_FILE);
    match &web.addr {
        WebAddress::Tcp(addr) => {
            let listener = crate::web::bind(*addr, web.allow_remote).await?;
            let local = listener
                .local_addr()
                .map_err(|source| crate::web::WebError::Bind {
                    addr: *addr,
                    source,
                })?;
            let url = crate::web::url(local, &web.token);
            crate::web::write_private(&url_file, &format!("{url}\n"))?;
            tracing::info!(address = %local, "dashboard at http://{local}/ (control URL with token in {})", url_file.display());
            Ok(tokio::spawn(dashboard::serve(listener, ctx)))
        }
        WebAddress::Unix(path) => {
            let listener = crate::web::local::bind(path, policy)?;
            let url = crate::web::unix_url(path, &web.token);
            crate::web::write_private(&url_file, &format!("{url}\n"))?;
            tracing::info!(socket = %path.display(), "dashboard on unix:{} (control URL with token in {})", path.display(), url_file.display());
            Ok(tokio::spawn(dashboard::serve_local(
                listener,
                ctx,
                policy.clone(),
            )))
        }
    }
}

/// Builds the status from its parts (shared by the loop and by tasks that
/// answer after a slow engine call).
fn build_status(
    engine: &dyn CaptureEngine,
    supervisor: &Supervisor,
    health_alarm: Option<String>,
    started_at: Instant,
) -> DaemonStatus {
    let snapshot = engine.snapshot();
    let workers = supervisor.statuses();
    // The daemon's watch, else the engine's own.
    let health_alarm = health_alarm.or_else(|| snapshot.health_alarm.clone());
    let operator_action = operator_action(&snapshot.state, health_alarm.as_deref(), &workers);
    DaemonStatus {
        version: crate::status::STATUS_FORMAT,
        pid: std::process::id(),
        uptime_s: started_at.elapsed().as_secs_f64(),
        session: engine.paths().session.display().to_string(),
        engine: snapshot,
        health_alarm,
        operator_action,
        workers,
    }
}

/// What the operator has to do now, if anything.
fn operator_action(
    state: &RunState,
    health_alarm: Option<&str>,
    workers: &[crate::workers::WorkerStatus],
) -> Option<String> {
    if let Some(alarm) = health_alarm {
        return Some(format!("{alarm} (`rigctl resume`)"));
    }
    match state {
        RunState::Idle => Some("check the plan, then `rigctl start`".into()),
        RunState::WaitingForOperator {
            request: OperatorRequest::MoveMonitor { side },
        } => Some(format!(
            "move the monitor to the {} side, then `rigctl confirm-side {}`",
            side.name(),
            side.name()
        )),
        RunState::WaitingForOperator { request } => {
            Some(format!("{request}, then `rigctl resume`"))
        }
        RunState::Failed { reason, next_step } => {
            Some(format!("the capture stopped: {reason}; next: {next_step}"))
        }
        _ => workers
            .iter()
            .find(|w| w.stage == WorkerStage::Failed)
            .map(|w| {
                format!(
                    "the {} side's workers failed; `rigctl rerun-worker {}`",
                    w.side.name(),
                    w.side.name()
                )
            }),
    }
}

impl Daemon {
    fn status(&self) -> DaemonStatus {
        build_status(
            self.engine.as_ref(),
            &self.supervisor,
            self.health.alarm().map(|a| a.reason),
            self.started_at,
        )
    }

    fn save_state(&self) {
        if let Err(e) = self.persisted.save(&self.engine.paths().session) {
            tracing::error!("cannot save the daemon state: {e}");
        }
    }

    /// Sides captured in an earlier run whose workers never finished get
    /// them started again; finished ones are shown as done.
    fn recover_workers(&mut self) {
        let snapshot = self.engine.snapshot();
        for side in snapshot.sides_captured {
            if self.persisted.workers_done.contains(&side) {
                self.supervisor.mark_done(side);
            } else {
                tracing::info!(
                    side = side.name(),
                    "side captured in an earlier run; starting its workers"
                );
                if let Err(e) = self.supervisor.submit(side) {
                    tracing::warn!("{e}");
                }
            }
        }
        // Events for those sides may still be queued; they are recovered now.
        while self.engine.next_event().is_some() {}
    }

    fn on_tick(&mut self) {
        while let Some(event) = self.engine.next_event() {
            match event {
                EngineEvent::SideCaptured(side) => {
                    tracing::info!(
                        side = side.name(),
                        "side captured; starting its merge and fit workers"
                    );
                    if let Err(e) = self.supervisor.submit(side) {
                        tracing::warn!("{e}");
                    }
                }
            }
        }
        let mut changed = false;
        for w in self.supervisor.statuses() {
            if w.stage == WorkerStage::Done && !self.persisted.workers_done.contains(&w.side) {
                self.persisted.workers_done.push(w.side);
                changed = true;
            }
        }
        if changed {
            self.save_state();
        }
        let snapshot = self.engine.snapshot();
        let name = snapshot.state.name();
        if self.last_state.as_deref() != Some(name) {
            self.state_since = Instant::now();
            self.last_reminder = Instant::now();
            match &snapshot.state {
                RunState::WaitingForOperator { request } => tracing::warn!(
                    %request,
                    "the capture waits for the operator: {}",
                    operator_action(&snapshot.state, None, &[]).unwrap_or_default()
                ),
                RunState::Failed { reason, next_step } => {
                    tracing::error!(%reason, %next_step, "capture stopped on an error")
                }
                s => {
                    tracing::info!(state = %s.name(), done = snapshot.photographs_done, total = snapshot.photographs_total, "capture state")
                }
            }
            self.last_state = Some(name.to_string());
        } else if matches!(snapshot.state, RunState::WaitingForOperator { .. })
            && self.last_reminder.elapsed() >= self.opts.remind_every
        {
            // Nobody answered yet: say it again, in the journal and in
            // systemd's status line.
            self.last_reminder = Instant::now();
            let action = operator_action(&snapshot.state, None, &[]).unwrap_or_default();
            let waited = crate::status::format_duration(self.state_since.elapsed().as_secs_f64());
            tracing::warn!("still waiting for the operator after {waited}: {action}");
            let _ = self
                .notifier
                .status(&format!("waiting {waited} for the operator: {action}"));
        }
        // The engine pauses itself before the photograph; this is the second
        // line, on the status the daemon shows (a real camera takes seconds
        // per shot, far more than a tick).
        if snapshot.state == RunState::Running {
            if let Some(alarm) = self.health_alarm(&snapshot) {
                tracing::warn!(reason = %alarm.reason, "camera health: pausing the capture");
                if let Err(e) = self.engine.pause() {
                    tracing::error!("health watch could not pause: {e}");
                }
            }
        }
    }

    /// The health watch's verdict on the snapshot's camera health, for the
    /// photographs still to take (raises the alarm when it fires).
    fn health_alarm(&self, snapshot: &EngineSnapshot) -> Option<HealthAlarm> {
        let remaining = snapshot
            .photographs_total
            .saturating_sub(snapshot.photographs_done);
        self.health.check(
            snapshot.health.as_ref()?,
            remaining,
            snapshot.bytes_per_photograph,
        )
    }

    fn handle(&mut self, req: Request, reply: tokio::sync::oneshot::Sender<Response>) {
        match req {
            Request::Status | Request::Logs { .. } => {
                tracing::debug!(request = req.name(), "control request")
            }
            _ => tracing::info!(request = req.name(), "control request"),
        }
        let resp = match req {
            Request::Status => Response::ok("status"),
            Request::Logs { n } => {
                let mut r = Response::ok(format!("last {n} log lines"));
                r.logs = Some(self.logs.tail(n));
                r
            }
            Request::Start => match self.engine.start() {
                Ok(()) => {
                    self.persisted.started = true;
                    self.save_state();
                    Response::ok("capture started")
                }
                Err(e) => Response::refused(e.to_string()),
            },
            Request::Pause => match self.engine.pause() {
                Ok(()) => Response::ok("pausing after the current photograph"),
                Err(e) => Response::refused(e.to_string()),
            },
            Request::Resume => self.resume(),
            Request::Abort => match self.engine.abort() {
                Ok(()) => {
                    tracing::warn!("capture aborted by the operator");
                    // A restart must not carry on with an aborted capture.
                    self.persisted.started = false;
                    self.save_state();
                    Response::ok("capture aborted; photographs taken stay on disk")
                }
                Err(e) => Response::refused(e.to_string()),
            },
            Request::ConfirmSide { side } => {
                self.confirm_side(side, reply);
                return;
            }
            Request::SimMoveMonitor { side } => match self.engine.sim_move_monitor(side) {
                Ok(()) => Response::ok(format!(
                    "simulated monitor moved to the {} side",
                    side.name()
                )),
                Err(e) => Response::refused(e.to_string()),
            },
            Request::RerunWorker { side } => {
                if !self.engine.snapshot().sides_captured.contains(&side) {
                    Response::refused(format!(
                        "the {} side is not captured yet; its workers start when it is",
                        side.name()
                    ))
                } else {
                    self.persisted.workers_done.retain(|s| *s != side);
                    self.save_state();
                    match self.supervisor.submit(side) {
                        Ok(()) => Response::ok(format!(
                            "the {} side's workers started again",
                            side.name()
                        )),
                        Err(e) => Response::refused(e.to_string()),
                    }
                }
            }
        };
        if !resp.ok {
            tracing::warn!(
                error = resp.error.as_deref().unwrap_or(""),
                "request refused"
            );
        }
        let _ = reply.send(resp.with_status(self.status()));
    }

    fn resume(&mut self) -> Response {
        let snapshot = self.engine.snapshot();
        // Only a paused or waiting run is resumed; the engine refuses the
        // rest itself, naming its state.
        let resumable = matches!(
            snapshot.state,
            RunState::Paused | RunState::WaitingForOperator { .. }
        );
        if let Some(alarm) = self.health_alarm(&snapshot).filter(|_| resumable) {
            return Response::refused(format!(
                "resume refused: {} (state {}); deal with it first, then `rigctl resume`",
                alarm.reason,
                snapshot.state.name()
            ));
        }
        // Cleared first: an alarm the engine raises once resumed must stay.
        self.health.clear();
        match self.engine.resume() {
            Ok(()) => Response::ok("capture resumed"),
            Err(e) => Response::refused(e.to_string()),
        }
    }

    fn confirm_side(&self, side: Side, reply: tokio::sync::oneshot::Sender<Response>) {
        let engine = self.engine.clone();
        let supervisor = self.supervisor.clone();
        let (health, started_at) = (self.health.clone(), self.started_at);
        // The test photograph takes camera time: off the event loop.
        tokio::spawn(async move {
            let confirming = engine.clone();
            let result = tokio::task::spawn_blocking(move || confirming.confirm_side(side)).await;
            let resp = match result {
                Ok(Ok(())) => {
                    tracing::info!(
                        side = side.name(),
                        "monitor move confirmed; capture continues"
                    );
                    Response::ok(format!(
                        "the light comes from the {} side; capture continues",
                        side.name()
                    ))
                }
                Ok(Err(e)) => {
                    tracing::warn!(side = side.name(), "monitor move refused: {e}");
                    Response::refused(e.to_string())
                }
                Err(e) => Response::refused(format!("confirm-side {} failed: {e}", side.name())),
            };
            let alarm = health.alarm().map(|a| a.reason);
            let status = build_status(engine.as_ref(), &supervisor, alarm, started_at);
            let _ = reply.send(resp.with_status(status));
        });
    }

    /// Asks the engine to stop after the current photograph and waits for it,
    /// answering control requests meanwhile with a refusal.
    async fn stop_engine(&mut self, rx: &mut mpsc::Receiver<Envelope>) {
        tracing::info!("stopping after the current photograph");
        let _ = self.notifier.stopping("finishing the current photograph");
        self.engine.shutdown();
        let deadline = Instant::now() + self.opts.shutdown_grace;
        loop {
            let state = self.engine.snapshot().state;
            if state.is_terminal() || state == RunState::Idle {
                break;
            }
            if Instant::now() >= deadline {
                tracing::error!(
                    "the engine did not stop within {:?}",
                    self.opts.shutdown_grace
                );
                break;
            }
            tokio::select! {
                Some((_, reply)) = rx.recv() => {
                    let _ = reply.send(Response::refused("rigd is shutting down"));
                }
                _ = tokio::time::sleep(Duration::from_millis(20)) => {}
            }
        }
        // Sides finished by the last photograph get their workers on restart
        // (see `recover_workers`).
    }
}
