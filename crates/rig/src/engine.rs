//! The capture engine: turns a session's plan into stored photographs,
//! recovering from camera faults, and can be driven from another thread.
//!
//! [`Engine::run`] walks the plan side by side. Before a side it asks the
//! [`Operator`] to move the monitor, waits for [`Control::confirm_side`]
//! (unless started with `auto_confirm`) and checks from a test photograph
//! that the light now comes from a new side. Then: calibration (camera aimed
//! at the monitor), the object's black image, and every patch with the
//! solid pattern first; adaptive capture skips the gradients of dark
//! patches and plans each patch's bracket from its solid image. After each
//! side it records `SideDone` and sends [`EngineEvent::SideCaptured`], so a
//! daemon can start `rig merge-side` and a fit worker while the next side
//! is captured.
//!
//! Photographs already in the journal are skipped, so running the engine on
//! a resumed session continues at the first missing photograph.

use crate::backends::Devices;
use crate::calibration::{flat_picture, ramp_picture, Calibration};
use crate::config::SideCheckMode;
use crate::journal::{store_atomically, JournalError, Record};
use crate::merge::{merge_files, net_of_black};
pub use crate::operator::{Operator, OperatorReply};
use crate::plan::{ShotKey, Stage};
use crate::recovery::{Ladder, Step};
pub use crate::run_state::{Command, OperatorRequest, Refusal, RunState, RESUME_HINT};
use crate::session::Session;
pub use crate::side_check::SideCheck;
use crate::supervise::SupervisedCamera;
use devices::{CameraHealth, CameraOp, ExposureSettings, Picture};
use hemi::{Pattern, ShutterSpeed, Side};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// What the engine reports as it goes.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum EngineEvent {
    /// Every photograph of a side is stored: its merge and fit can start.
    SideCaptured(Side),
    /// The engine waits for the operator.
    OperatorNeeded(OperatorRequest),
    /// The side check refused the confirmed side.
    SideRefused {
        /// The side confirmed.
        side: Side,
        /// Why it was refused.
        reason: String,
    },
    /// A recovery step was taken.
    Recovery {
        /// Step name.
        step: String,
        /// The error that caused it.
        error: String,
    },
    /// All sides are captured.
    Finished,
    /// Stopped in a resumable state.
    Stopped(String),
}

/// A snapshot of the engine for a status display.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Status {
    /// State.
    pub state: RunState,
    /// Photographs stored (including those of earlier runs).
    pub shots_done: u64,
    /// Photographs of the full plan (adaptive capture takes fewer).
    pub shots_planned: u64,
    /// Photographs adaptive capture decided not to take.
    pub shots_skipped: u64,
    /// Camera clock now, seconds.
    pub camera_clock_s: f64,
    /// Estimated camera seconds left (upper bound for adaptive capture).
    pub eta_s: f64,
    /// Current side.
    pub side: Option<Side>,
    /// Current patch.
    pub patch: Option<usize>,
    /// Current pattern (or calibration stage).
    pub stage: Option<String>,
    /// The photograph of the stage's exposure bracket being taken.
    pub bracket: Option<BracketShot>,
    /// Last error seen.
    pub last_error: Option<String>,
    /// Last camera health reading (the camera's own answer; see
    /// `health_reading` for what it means for the capture).
    pub health: Option<CameraHealth>,
    /// The last camera health reading, taken after every photograph, with
    /// the photographs that still fit and the alarm that pauses the
    /// capture before the battery or the card runs out.
    pub health_reading: Option<HealthReading>,
    /// Recovery steps taken in this run.
    pub recoveries: u64,
    /// The last side check's verdict.
    pub side_check: Option<SideCheck>,
    /// Each checked side's last verdict (this run's, else the journal's),
    /// in the order the sides were first checked.
    pub side_checks: Vec<SideCheck>,
    /// Free bytes on the disk holding the session, read after every
    /// photograph (the camera's card is in `health`).
    pub session_free_bytes: Option<u64>,
}

/// Where a photograph stands in its stage's exposure bracket.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct BracketShot {
    /// Position in the bracket, 0 = the first (shortest) exposure.
    pub index: usize,
    /// Exposures in the bracket (adaptive capture's may be shorter than the
    /// plan's).
    pub count: usize,
    /// This photograph's shutter speed.
    pub shutter: ShutterSpeed,
}

/// What every patch of a side is captured with.
struct PatchContext<'a> {
    side: Side,
    plan: &'a crate::plan::Plan,
    setup: &'a hemi::SideSetup,
    calibration: &'a Calibration,
    /// The object's black level (adaptive capture only).
    black: Option<&'a hemi::RgbImage>,
}

/// One reading of the camera's health and what it means for the capture.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HealthReading {
    /// The camera's answer.
    pub health: CameraHealth,
    /// Camera clock when it was read, seconds.
    pub clock_s: f64,
    /// Photographs that still fit: the camera's own count of available
    /// shots, else its free bytes over the plan's bytes per photograph.
    pub shots_fit: Option<u64>,
    /// Photographs the plan may still take (an upper bound: adaptive
    /// capture may skip some).
    pub shots_remaining: u64,
    /// Why the capture pauses now, if it does.
    pub alarm: Option<HealthAlarm>,
}

/// What runs out.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub enum HealthAlarm {
    /// The battery is at or below `camera.min_battery_percent`.
    Battery {
        /// Level reported, percent.
        percent: u8,
        /// The configured threshold.
        threshold: u8,
    },
    /// Fewer than `camera.min_shots_margin` photographs fit on the card and
    /// more remain.
    Card {
        /// Photographs that still fit.
        shots_fit: u64,
        /// Photographs that remain.
        shots_remaining: u64,
        /// The configured margin.
        margin: u32,
    },
}

impl std::fmt::Display for HealthAlarm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            HealthAlarm::Battery { percent, threshold } => write!(
                f,
                "camera battery at {percent} % (pause at {threshold} %): charge or replace it, then resume"
            ),
            HealthAlarm::Card {
                shots_fit,
                shots_remaining,
                margin,
            } => write!(
                f,
                "camera card nearly full: {shots_fit} more photographs fit, {shots_remaining} remain (margin {margin}): free space on the card, then resume"
            ),
        }
    }
}

/// The health watch's rule: an alarm when the battery is at or below
/// `min_battery_percent`, or when fewer than `min(margin, remaining)`
/// photographs fit (so that the pause comes while `margin - 1` still do,
/// and a nearly finished capture is not stopped for photographs it will not
/// take). `bytes_per_shot` turns free bytes into photographs when the
/// camera does not count its available shots. Returns the photographs that
/// fit, where known, and the alarm.
pub fn health_alarm(
    health: &CameraHealth,
    shots_remaining: u64,
    bytes_per_shot: u64,
    min_battery_percent: u8,
    margin: u32,
) -> (Option<u64>, Option<HealthAlarm>) {
    // The camera knows its own file sizes; the plan's bytes per photograph
    // are an estimate for cameras that report free bytes only.
    let shots_fit = health
        .available_shots
        .map(u64::from)
        .or_else(|| health.free_bytes.map(|b| b / bytes_per_shot.max(1)));
    if shots_remaining == 0 {
        return (shots_fit, None);
    }
    if let Some(percent) = health.battery_percent {
        if percent <= min_battery_percent {
            return (
                shots_fit,
                Some(HealthAlarm::Battery {
                    percent,
                    threshold: min_battery_percent,
                }),
            );
        }
    }
    if let Some(fit) = shots_fit {
        if fit < shots_remaining.min(margin as u64) {
            return (
                shots_fit,
                Some(HealthAlarm::Card {
                    shots_fit: fit,
                    shots_remaining,
                    margin,
                }),
            );
        }
    }
    (shots_fit, None)
}

#[derive(Default)]
struct ControlState {
    paused: bool,
    abort: bool,
    shutdown: bool,
    confirmed: Option<Side>,
    operator_done: bool,
    status: Status,
    subscribers: Vec<mpsc::Sender<EngineEvent>>,
}

impl ControlState {
    fn check(&self, command: Command) -> Result<(), Refusal> {
        self.status.state.permits(command, self.paused)
    }
    fn stop_asked(&self) -> bool {
        self.abort || self.shutdown
    }
}

/// A handle to steer a running engine from another thread. Every command
/// is checked against the run's state ([`RunState::permits`]) and either
/// acts or is refused with the state and the next step.
#[derive(Clone, Default)]
pub struct Control {
    inner: Arc<(Mutex<ControlState>, Condvar)>,
}

impl Control {
    fn lock(&self) -> std::sync::MutexGuard<'_, ControlState> {
        self.inner.0.lock().unwrap_or_else(|e| e.into_inner())
    }
    fn notify(&self) {
        self.inner.1.notify_all();
    }
    /// Whether `command` may act now.
    pub fn check(&self, command: Command) -> Result<(), Refusal> {
        self.lock().check(command)
    }
    /// Pauses before the next photograph.
    pub fn pause(&self) -> Result<(), Refusal> {
        let mut st = self.lock();
        st.check(Command::Pause)?;
        st.paused = true;
        drop(st);
        self.notify();
        Ok(())
    }
    /// Resumes after a pause (or cancels one not yet in force), or goes on
    /// after the operator did what was asked.
    pub fn resume(&self) -> Result<(), Refusal> {
        let mut st = self.lock();
        st.check(Command::Resume)?;
        st.paused = false;
        st.operator_done = true;
        drop(st);
        self.notify();
        Ok(())
    }
    /// Stops before the next photograph; the run ends `aborted`, its
    /// photographs kept.
    pub fn abort(&self) -> Result<(), Refusal> {
        let mut st = self.lock();
        st.check(Command::Abort)?;
        st.abort = true;
        st.status.state = RunState::Stopping;
        drop(st);
        self.notify();
        Ok(())
    }
    /// Stops before the next photograph, resumable (SIGTERM); never refused.
    /// A run not yet started never starts.
    pub fn shutdown(&self) {
        let mut st = self.lock();
        st.shutdown = true;
        if !st.status.state.is_terminal() && st.status.state != RunState::Idle {
            st.status.state = RunState::Stopping;
        }
        drop(st);
        self.notify();
    }
    /// The operator says the monitor now stands on `side`.
    pub fn confirm_side(&self, side: Side) -> Result<(), Refusal> {
        let mut st = self.lock();
        st.check(Command::ConfirmSide(side))?;
        st.confirmed = Some(side);
        drop(st);
        self.notify();
        Ok(())
    }
    /// A snapshot of the engine.
    pub fn status(&self) -> Status {
        self.lock().status.clone()
    }
    /// Events from now on.
    pub fn subscribe(&self) -> mpsc::Receiver<EngineEvent> {
        let (tx, rx) = mpsc::channel();
        self.lock().subscribers.push(tx);
        rx
    }
    fn emit(&self, e: EngineEvent) {
        self.lock()
            .subscribers
            .retain(|s| s.send(e.clone()).is_ok());
    }
    fn update(&self, f: impl FnOnce(&mut Status)) {
        f(&mut self.lock().status);
    }
    /// Sets the state unless a stop was asked meanwhile (then `stopping`
    /// stays until the run ends).
    fn set_state(&self, state: RunState) {
        let mut st = self.lock();
        if st.stop_asked() && !state.is_terminal() {
            st.status.state = RunState::Stopping;
        } else {
            st.status.state = state;
        }
    }
}

/// How a run ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Every side captured.
    Complete,
    /// Stopped in a resumable state, with the reason.
    Stopped(String),
}

/// A failure that ends a run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EngineError {
    /// Stopped in a resumable state (aborted, disk full) during a call
    /// made outside [`Engine::run`].
    #[error("stopped: {0}")]
    Stopped(String),
    /// Journal or file problem.
    #[error(transparent)]
    Journal(#[from] JournalError),
    /// The display failed.
    #[error(transparent)]
    Display(#[from] devices::DisplayError),
    /// A merge failed.
    #[error("merging {what}: {reason}")]
    Merge {
        /// Which bracket.
        what: String,
        /// Why.
        reason: String,
    },
    /// The side check refused and no operator can be asked.
    #[error("side check for {side}: {reason}")]
    SideCheck {
        /// Side.
        side: Side,
        /// Why.
        reason: String,
    },
    /// The response-curve calibration gave no curve.
    #[error("response-curve calibration: {0}")]
    Curve(#[from] crate::curve::CurveError),
    /// Calibration failed.
    #[error("calibration of {side}: {reason}")]
    Calibration {
        /// Side.
        side: Side,
        /// Why.
        reason: String,
    },
}

enum Halt {
    /// A resumable stop on a cause the run names.
    Stop {
        reason: String,
        next_step: String,
    },
    /// The operator aborted.
    Abort,
    /// Shutdown asked (SIGTERM).
    Shutdown,
    Error(EngineError),
}

impl Halt {
    fn stop(reason: impl Into<String>, next_step: impl Into<String>) -> Halt {
        Halt::Stop {
            reason: reason.into(),
            next_step: next_step.into(),
        }
    }

    /// The stop of a session's disk being full (`dir` on it), whatever
    /// write found it: the camera's card is not the cause.
    fn session_disk_full(reason: String, dir: &Path) -> Halt {
        Halt::stop(
            reason,
            format!(
                "free space on the disk holding {} (the camera's card is not the cause), then {RESUME_HINT}",
                dir.display()
            ),
        )
    }

    /// A resumable end: the state it leaves and what to say of it; an
    /// error stays an error.
    fn ending(self) -> Result<(RunState, String), EngineError> {
        match self {
            Halt::Stop { reason, next_step } => {
                let text = format!("{reason}; {next_step}");
                Ok((RunState::Failed { reason, next_step }, text))
            }
            Halt::Abort => Ok((RunState::Aborted, "aborted by the operator".into())),
            Halt::Shutdown => Ok((RunState::Stopped, "stopped on shutdown".into())),
            Halt::Error(e) => Err(e),
        }
    }
}

impl From<EngineError> for Halt {
    fn from(e: EngineError) -> Halt {
        Halt::Error(e)
    }
}
impl From<JournalError> for Halt {
    fn from(e: JournalError) -> Halt {
        match &e {
            JournalError::Io { path, source } if source.raw_os_error() == Some(libc::ENOSPC) => {
                Halt::session_disk_full(
                    format!(
                        "the session disk is full: writing {} failed: {source}",
                        path.display()
                    ),
                    path,
                )
            }
            _ => Halt::Error(e.into()),
        }
    }
}

/// The capture engine of one session.
pub struct Engine {
    session: Session,
    devices: Devices,
    camera: SupervisedCamera,
    control: Control,
    auto_confirm: bool,
    shown: Option<(Side, String)>,
    settings: Option<(ExposureSettings, u64)>,
    last_hash: Option<String>,
    shots_this_run: u64,
    /// When the body was last power-cycled (the engine's clock).
    last_power_cycle: Option<Duration>,
}

/// Camera seconds the plan still needs with `accounted` of its `planned`
/// photographs taken or skipped: its estimate in proportion.
fn camera_time_left(plan: &crate::plan::Plan, accounted: u64, planned: u64) -> f64 {
    let frac = (accounted as f64 / planned.max(1) as f64).min(1.0);
    plan.estimate().camera_time.as_secs_f64() * (1.0 - frac)
}

impl Engine {
    /// An engine for `session` on `devices`. With `auto_confirm` the run is
    /// unattended: the engine confirms every side itself (the simulated
    /// lab's operator moves the monitor), and whatever else only a person
    /// could do stops the run resumably, with the reason and the next step.
    /// Without it the run is attended: requests wait for the [`Control`]
    /// handle, at most `recovery.operator_timeout_s`, then stop the same way.
    pub fn new(session: Session, devices: Devices, auto_confirm: bool) -> Engine {
        if let (Some(vc), Some(t)) = (&devices.virtual_clock, session.journal.last_clock()) {
            // The camera clock continues where the last run stopped.
            vc.set(t);
        }
        let camera = SupervisedCamera::new(
            devices.camera.clone(),
            devices.clock.clone(),
            Duration::from_secs_f64(session.config.camera.call_timeout_s),
        );
        let control = Control::default();
        // Photographs stored, not the side checks' test photographs: the
        // count of those taken reaches it at the end.
        let planned = session.plan.stored_photos();
        let done = session.stored.len() as u64;
        // Verdicts of earlier runs, so a resumed run still shows them.
        let side_checks = session.side_checks();
        // Where the camera clock stands and what is left, from the first
        // status on (a resumed run waits for its side's confirmation
        // before its first photograph updates them).
        let clock_s = session
            .journal
            .last_clock()
            .map_or(0.0, |t| t.as_secs_f64());
        let eta_s = camera_time_left(&session.plan, done, planned);
        let free = crate::plan::free_bytes(&session.dir).ok();
        control.update(|s| {
            s.shots_planned = planned;
            s.shots_done = done;
            s.side_checks = side_checks;
            s.camera_clock_s = clock_s;
            s.eta_s = eta_s;
            s.session_free_bytes = free;
        });
        Engine {
            session,
            devices,
            camera,
            control,
            auto_confirm,
            shown: None,
            settings: None,
            last_hash: None,
            last_power_cycle: None,
            shots_this_run: 0,
        }
    }

    /// The control handle.
    pub fn control(&self) -> Control {
        self.control.clone()
    }

    /// The session.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The devices (tests look into the simulated lab).
    pub fn devices(&self) -> &Devices {
        &self.devices
    }

    /// Photographs taken in this run.
    pub fn shots_this_run(&self) -> u64 {
        self.shots_this_run
    }

    /// Runs until every side is captured or the run stops. Refused unless
    /// the run is `idle`.
    pub fn run(&mut self) -> Result<Outcome, EngineError> {
        {
            let mut st = self.control.lock();
            if st.shutdown {
                st.status.state = RunState::Stopped;
                return Ok(Outcome::Stopped("shut down before it started".into()));
            }
            st.check(Command::Start)
                .map_err(|r| EngineError::Stopped(r.to_string()))?;
            st.status.state = RunState::Running;
        }
        let res = self.run_sides();
        let (outcome, state, event) = match res {
            Ok(()) => {
                self.control.update(|s| {
                    // Adaptive capture decided the rest: nothing is left.
                    s.shots_skipped = s.shots_planned.saturating_sub(s.shots_done);
                    s.eta_s = 0.0;
                });
                (
                    Ok(Outcome::Complete),
                    RunState::Finished,
                    EngineEvent::Finished,
                )
            }
            Err(halt) => match halt.ending() {
                Ok((state, text)) => {
                    tracing::warn!(state = state.name(), %text, "capture stopped; the session can be resumed");
                    (
                        Ok(Outcome::Stopped(text.clone())),
                        state,
                        EngineEvent::Stopped(text),
                    )
                }
                Err(e) => {
                    let msg = e.to_string();
                    let next_step =
                        format!("see the log for the cause, fix it, then {RESUME_HINT}");
                    (
                        Err(e),
                        RunState::Failed {
                            reason: msg.clone(),
                            next_step,
                        },
                        EngineEvent::Stopped(msg),
                    )
                }
            },
        };
        self.control.update(|s| s.state = state);
        self.control.emit(event);
        outcome
    }

    fn run_sides(&mut self) -> Result<(), Halt> {
        let sides = self.session.plan.sides.clone();
        let done = self.session.sides_done();
        if done.len() < sides.len() {
            // A run started on a flat battery or a full card pauses at once.
            self.watch_health()?;
        }
        for side in sides {
            if done.contains(&side) {
                continue;
            }
            self.control.update(|s| s.side = Some(side));
            self.capture_side(side)?;
            self.session.journal.append(Record::SideDone { side })?;
            tracing::info!(%side, "side captured");
            self.control.emit(EngineEvent::SideCaptured(side));
        }
        Ok(())
    }

    fn ask(&mut self, request: OperatorRequest) -> Result<(), Halt> {
        if self.devices.operator.request(&request) == OperatorReply::Done {
            return Ok(());
        }
        if self.auto_confirm {
            return Err(Self::nobody_to_ask(&request));
        }
        tracing::warn!(%request, "waiting for the operator");
        self.control.lock().operator_done = false;
        self.control.set_state(RunState::WaitingForOperator {
            request: request.clone(),
        });
        self.control
            .emit(EngineEvent::OperatorNeeded(request.clone()));
        self.wait_for_operator(&request, |st| st.operator_done)?;
        self.control.set_state(RunState::Running);
        Ok(())
    }

    /// The stop of an unattended run at `request`.
    fn nobody_to_ask(request: &OperatorRequest) -> Halt {
        Halt::stop(
            format!("the run is unattended and needs a person: {request}"),
            format!("{request}, then {RESUME_HINT}"),
        )
    }

    /// Waits until `done` holds, a stop is asked, or the operator timeout
    /// passes (on the wall clock: people do not run on the camera's).
    fn wait_for_operator(
        &self,
        request: &OperatorRequest,
        done: impl Fn(&ControlState) -> bool,
    ) -> Result<(), Halt> {
        let timeout = Duration::from_secs_f64(self.session.config.recovery.operator_timeout_s);
        let deadline = std::time::Instant::now() + timeout;
        let (lock, cv) = &*self.control.inner;
        let mut st = lock.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if st.shutdown {
                return Err(Halt::Shutdown);
            }
            if st.abort {
                return Err(Halt::Abort);
            }
            if done(&st) {
                return Ok(());
            }
            let now = std::time::Instant::now();
            if now >= deadline {
                return Err(Halt::stop(
                    format!(
                        "nobody answered within {} (recovery.operator_timeout_s): {request}",
                        human_duration(timeout)
                    ),
                    format!("{request}, then {RESUME_HINT}"),
                ));
            }
            st = cv
                .wait_timeout(st, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Blocks while paused; stops when aborted or shut down.
    fn checkpoint(&mut self) -> Result<(), Halt> {
        let (lock, cv) = &*self.control.inner;
        let mut st = lock.lock().unwrap_or_else(|e| e.into_inner());
        if st.paused && !st.stop_asked() {
            st.status.state = RunState::Paused;
            while st.paused && !st.stop_asked() {
                st = cv.wait(st).unwrap_or_else(|e| e.into_inner());
            }
            if !st.stop_asked() {
                st.status.state = RunState::Running;
            }
        }
        if st.shutdown {
            return Err(Halt::Shutdown);
        }
        if st.abort {
            return Err(Halt::Abort);
        }
        Ok(())
    }

    fn capture_side(&mut self, side: Side) -> Result<(), Halt> {
        self.begin_side(side)?;
        let plan = self.session.plan.clone();
        let setup = plan
            .cube
            .side(side)
            .expect("plan sides have geometry")
            .clone();
        let size = (setup.monitor.px_w, setup.monitor.px_h);
        let calibration = self.calibrate_side(side, &plan, size)?;
        self.ask(OperatorRequest::AimAtObject { side })?;

        // The object's black level.
        let black_picture = Picture::black(size.0, size.1);
        self.shoot_bracket(side, Stage::Black, &plan.bracket, &black_picture)?;
        let black = if plan.adaptive {
            Some(self.merge_stage(side, Stage::Black, &plan.bracket)?)
        } else {
            None
        };
        let patches = PatchContext {
            side,
            plan: &plan,
            setup: &setup,
            calibration: &calibration,
            black: black.as_ref(),
        };
        for patch in 0..setup.grid.n_patches() {
            self.capture_patch(&patches, patch)?;
        }
        Ok(())
    }

    /// The side's monitor calibration: the stored one when every
    /// calibration photograph is stored too, else photographed (camera
    /// aimed at the monitor), measured and saved.
    fn calibrate_side(
        &mut self,
        side: Side,
        plan: &crate::plan::Plan,
        size: (u32, u32),
    ) -> Result<Calibration, Halt> {
        let cal_path = self
            .session
            .dir
            .join("calibration")
            .join(format!("{side}.json"));
        if let Ok(c) = Calibration::load(&cal_path) {
            if plan
                .calibration_shots(side)
                .iter()
                .all(|k| self.session.stored.contains_shot(k))
            {
                return Ok(c);
            }
        }
        self.ask(OperatorRequest::AimAtMonitor { side })?;
        let shots = plan.calibration_shots(side);
        for key in &shots {
            let picture = match key.stage {
                Stage::CalBlack => flat_picture(size, 0),
                Stage::CalWhite => flat_picture(size, 255),
                Stage::Ramp { place, picture } => {
                    ramp_picture(size, plan.tiles, plan.places, place, picture)
                }
                _ => unreachable_stage(),
            };
            let index = plan
                .calibration_bracket
                .iter()
                .position(|&s| s == key.shutter)
                .unwrap_or(0);
            let at = BracketShot {
                index,
                count: plan.calibration_bracket.len(),
                shutter: key.shutter,
            };
            self.shoot(key, &picture, at)?;
        }
        let merge = |s: &Self, stage: Stage| s.merge_stage(side, stage, &plan.calibration_bracket);
        let black = merge(self, Stage::CalBlack)?;
        let white = merge(self, Stage::CalWhite)?;
        let mut ramps = Vec::new();
        for place in 0..plan.places {
            for picture in 0..plan.ramp_pictures() {
                ramps.push((
                    (place, picture),
                    merge(self, Stage::Ramp { place, picture })?,
                ));
            }
        }
        let cal =
            Calibration::from_images(side, size, plan.tiles, plan.places, &black, &white, &ramps)
                .map_err(|e| EngineError::Calibration {
                side,
                reason: e.to_string(),
            })?;
        cal.save(&cal_path).map_err(|e| match e {
            calibration::CalibrationError::File(f) => Halt::from(JournalError::from_file_error(f)),
            other => Halt::Error(EngineError::Calibration {
                side,
                reason: other.to_string(),
            }),
        })?;
        tracing::info!(%side, white = ?cal.white, "monitor calibrated");
        Ok(cal)
    }

    /// One patch of the side: its solid pattern, then (unless adaptive
    /// capture finds the patch dark) the gradients, each over its bracket.
    fn capture_patch(&mut self, at: &PatchContext<'_>, patch: usize) -> Result<(), Halt> {
        let (side, plan, calibration) = (at.side, at.plan, at.calibration);
        let size = (at.setup.monitor.px_w, at.setup.monitor.px_h);
        let grid = &at.setup.grid;
        let patterns = plan.pattern_set.patterns();
        let dither = self.session.config.capture.dither;
        self.control.update(|s| s.patch = Some(patch));
        let solid = Stage::Pattern {
            patch,
            pattern: Pattern::Solid,
        };
        let picture = calibration.pattern_picture(grid, patch, Pattern::Solid, size, dither);
        self.shoot_bracket(side, solid, &plan.bracket, &picture)?;
        let bracket = match at.black {
            Some(black) => {
                let solid_img = self.merge_stage(side, solid, &plan.bracket)?;
                let net = net_of_black(&solid_img, black);
                match self.adaptive_bracket(&net, calibration) {
                    None => {
                        tracing::info!(%side, patch, "dark patch: gradients skipped");
                        let n = (patterns.len() as u64 - 1) * plan.bracket.len() as u64;
                        self.control.update(|s| s.shots_skipped += n);
                        return Ok(());
                    }
                    Some(b) => b,
                }
            }
            None => plan.bracket.clone(),
        };
        let skipped = (patterns.len() as u64 - 1)
            * (plan.bracket.len() as u64).saturating_sub(bracket.len() as u64);
        self.control.update(|s| s.shots_skipped += skipped);
        for &pattern in &patterns[1..] {
            let picture = calibration.pattern_picture(grid, patch, pattern, size, dither);
            let stage = Stage::Pattern { patch, pattern };
            self.shoot_bracket(side, stage, &bracket, &picture)?;
        }
        Ok(())
    }

    /// The bracket for the other patterns of a patch whose solid image (net
    /// of black) is `net`, or `None` when the patch lights no pixel above
    /// the noise floor.
    fn adaptive_bracket(
        &self,
        net: &hemi::RgbImage,
        cal: &Calibration,
    ) -> Option<Vec<ShutterSpeed>> {
        let cfg = &self.session.config.capture;
        let floor = cfg.noise_floor;
        let rv = net.relvar.as_deref();
        let mut max = 0.0f64;
        let mut brightest = 0usize;
        for (i, p) in net.data.iter().enumerate() {
            let measured = rv.is_none_or(|v| v[i] < hdr::RELVAR_SATURATED);
            // Above the floor by five standard deviations, not by chance.
            let rel_ok = rv.is_none_or(|v| v[i] < 1.0 / 25.0);
            for k in 0..3 {
                let x = p[k] as f64;
                if measured && rel_ok && x / cal.white[k] > floor && x > max {
                    max = x;
                    brightest = i;
                }
            }
        }
        tracing::debug!(
            max,
            brightest,
            relvar = rv.map(|v| v[brightest]),
            "solid image, net of black"
        );
        if max <= 0.0 {
            return None;
        }
        // Patterns range from the solid's brightest pixel down to the
        // noise floor (gradients reach zero at a corner).
        let white_min = cal.white.iter().copied().fold(f64::INFINITY, f64::min);
        let lo = (floor * white_min).min(max);
        let stats = hdr::RadianceStats::new(lo, max).ok()?;
        let allowed: Vec<ShutterSpeed> = self.session.plan.bracket.clone();
        let noise = hdr::SensorNoise::default();
        match hdr::plan_bracket(&stats, &noise, cfg.target_snr, &allowed) {
            Ok(p) if !p.speeds.is_empty() => {
                let mut speeds = p.speeds;
                speeds.sort();
                speeds.dedup();
                Some(speeds)
            }
            _ => Some(allowed),
        }
    }

    fn merge_stage(
        &self,
        side: Side,
        stage: Stage,
        bracket: &[ShutterSpeed],
    ) -> Result<hemi::RgbImage, Halt> {
        let what = || format!("{side}/{}", stage.dir_name());
        let mut files = Vec::new();
        for &shutter in bracket {
            let key = ShotKey {
                side,
                stage,
                shutter,
            }
            .id();
            match self.session.image_files(&key) {
                Some(f) => files.extend(f),
                None => {
                    return Err(EngineError::Merge {
                        what: what(),
                        reason: format!("{key} is not stored"),
                    }
                    .into())
                }
            }
        }
        let curve = self.session.response_curve();
        merge_files(&files, curve.as_deref()).map_err(|e| {
            EngineError::Merge {
                what: what(),
                reason: e.to_string(),
            }
            .into()
        })
    }

    /// The plan's response-curve calibration, with the monitor on `side`:
    /// the bracket of [`crate::curve::curve_picture`] photographed (each
    /// photograph journaled, so a resumed run does not take it again), the
    /// curve recovered and stored in the session. Nothing to do when the
    /// plan has no such step or the session's curve is already there.
    fn calibrate_curve(&mut self, side: Side) -> Result<(), Halt> {
        let shots = self.session.plan.curve_shots();
        let Some(path) = self.session.response_curve().filter(|_| !shots.is_empty()) else {
            return Ok(());
        };
        let stored = shots.iter().all(|k| self.session.stored.contains_shot(k));
        if stored && hdr::ResponseCurve::load(&path).is_ok() {
            return Ok(());
        }
        if !stored {
            self.ask(OperatorRequest::AimAtMonitor { side })?;
            let m = &self
                .session
                .plan
                .cube
                .side(side)
                .expect("plan sides have geometry")
                .monitor;
            let picture = crate::curve::curve_picture((m.px_w, m.px_h));
            // The curve's shots are the calibration bracket, keyed to the
            // plan's first side.
            let bracket = self.session.plan.calibration_bracket.clone();
            self.shoot_bracket(shots[0].side, Stage::ResponseCurve, &bracket, &picture)?;
            // The same picture again at one speed: the pair measures the
            // noise that merges of this camera's JPEGs state.
            let repeat: Vec<ShutterSpeed> =
                self.session.plan.curve_repeat_speed().into_iter().collect();
            self.shoot_bracket(shots[0].side, Stage::CurveRepeat, &repeat, &picture)?;
        }
        let (mut files, mut repeat) = (Vec::new(), Vec::new());
        for key in &shots {
            let found = self.session.image_files(&key.id()).unwrap_or_default();
            match key.stage {
                Stage::CurveRepeat => repeat.extend(found),
                _ => files.extend(found),
            }
        }
        let curve = crate::curve::recover(&files, &repeat).map_err(EngineError::from)?;
        crate::curve::save(&curve, &path).map_err(EngineError::from)?;
        tracing::info!(id = %curve.id, pinned = curve.exponent_pinned, noise_measured = curve.noise.is_some(), path = %path.display(), "response curve calibrated");
        Ok(())
    }

    /// Confirms the monitor's move to `side` and checks it from a test
    /// photograph.
    fn begin_side(&mut self, side: Side) -> Result<(), Halt> {
        let reply = self
            .devices
            .operator
            .request(&OperatorRequest::MoveMonitor { side });
        loop {
            if !self.auto_confirm {
                let request = OperatorRequest::MoveMonitor { side };
                self.control.set_state(RunState::WaitingForOperator {
                    request: request.clone(),
                });
                self.control
                    .emit(EngineEvent::OperatorNeeded(request.clone()));
                self.wait_for_operator(&request, |st| st.confirmed == Some(side))?;
                self.control.lock().confirmed = None;
                self.control.set_state(RunState::Running);
            } else if reply == OperatorReply::Pending {
                return Err(Self::nobody_to_ask(&OperatorRequest::MoveMonitor { side }));
            }
            // The side check's photographs are merged with the curve.
            self.calibrate_curve(side)?;
            self.ask(OperatorRequest::AimAtObject { side })?;
            match self.side_check(side)?.refusal {
                None => {
                    // A refusal of an earlier try is no longer the news.
                    self.control.update(|s| {
                        if s.last_error
                            .as_deref()
                            .is_some_and(|e| e.starts_with("side check: "))
                        {
                            s.last_error = None;
                        }
                    });
                    return Ok(());
                }
                Some(reason) => {
                    tracing::warn!(%side, %reason, "side check refused");
                    self.control
                        .update(|s| s.last_error = Some(format!("side check: {reason}")));
                    if !self.auto_confirm {
                        // Waiting again before the refusal is told, so that
                        // a confirmation sent on hearing it is not refused.
                        self.control.set_state(RunState::WaitingForOperator {
                            request: OperatorRequest::MoveMonitor { side },
                        });
                    }
                    self.control.emit(EngineEvent::SideRefused {
                        side,
                        reason: reason.clone(),
                    });
                    if self.auto_confirm {
                        return Err(EngineError::SideCheck { side, reason }.into());
                    }
                }
            }
        }
    }

    /// Takes the side check's test photographs with the monitor on `side`
    /// (as the operator confirmed) and judges them ([`SideCheck`]): the
    /// monitor must light the object, the light must differ from that of
    /// the sides already captured, and with `capture.side_check` in
    /// `direction` mode it must come from `side` ([`crate::side_check`]).
    /// The verdict is also in [`Status::side_check`].
    pub fn check_side(&mut self, side: Side) -> Result<SideCheck, EngineError> {
        match self.side_check(side) {
            Ok(c) => Ok(c),
            Err(halt) => Err(halt
                .ending()
                .map_or_else(|e| e, |(_, text)| EngineError::Stopped(text))),
        }
    }

    fn side_check(&mut self, side: Side) -> Result<SideCheck, Halt> {
        let check = self.judge_side(side)?;
        tracing::info!(
            %side,
            apparent = ?check.apparent,
            scores = ?check.scores,
            refusal = ?check.refusal,
            "side check"
        );
        self.session.journal.append(Record::SideCheck {
            side,
            apparent: check.apparent,
            scores: check.scores.clone(),
            refusal: check.refusal.clone(),
            clock_ns: self.devices.clock.now().as_nanos() as u64,
        })?;
        let c = check.clone();
        self.control.update(|s| {
            SideCheck::keep_latest(&mut s.side_checks, c.clone());
            s.side_check = Some(c);
        });
        Ok(check)
    }

    fn judge_side(&mut self, side: Side) -> Result<SideCheck, Halt> {
        // The monitor may have moved since it last showed anything.
        self.shown = None;
        let plan = self.session.plan.clone();
        let m = &plan
            .cube
            .side(side)
            .expect("plan sides have geometry")
            .monitor;
        let size = (m.px_w, m.px_h);
        let mode = self.session.config.side_check();
        // The shortest speed: the whole monitor lit must not saturate.
        let shutter = plan.bracket[0];
        let dir = self.session.dir.join("checks");
        let mut imgs = Vec::new();
        for (name, level) in crate::side_check::pictures(mode) {
            let picture = check_picture(size, *level);
            self.show(side, &format!("check-{name}"), &picture)?;
            let image = self.photograph(
                &format!("check {side}"),
                &dir.join(format!("{side}-{name}")),
                shutter,
            )?;
            let curve = self.session.response_curve();
            imgs.push(
                merge_files(&image, curve.as_deref()).map_err(|e| EngineError::Merge {
                    what: format!("check {side}"),
                    reason: e.to_string(),
                })?,
            );
        }
        let light_only = |refusal: Option<String>| SideCheck {
            expected: side,
            apparent: None,
            scores: Vec::new(),
            measurement: None,
            refusal,
        };
        let net = net_of_black(&imgs[1], &imgs[0]);
        let lum: Vec<f64> = net
            .data
            .iter()
            .map(|p| (p[0] + p[1] + p[2]) as f64)
            .collect();
        let peak = lum.iter().copied().fold(0.0, f64::max);
        let noise = 30.0 * hdr::SensorNoise::default().floor(None) / shutter.seconds();
        if peak <= noise {
            return Ok(light_only(Some(format!("no light from the monitor reaches the object (peak {peak:.3e} <= {noise:.3e}): is it on and on the {side} side?"))));
        }
        let path = dir.join(format!("{side}.exr"));
        net.write_exr(&path, hemi::image::ExrPrecision::F32)
            .map_err(|e| EngineError::Merge {
                what: format!("check {side}"),
                reason: e.to_string(),
            })?;
        if mode != SideCheckMode::Light {
            let six: [hemi::RgbImage; 6] = imgs.try_into().map_err(|_| EngineError::Merge {
                what: format!("check {side}"),
                reason: "test photographs missing".into(),
            })?;
            let Some(measurement) = crate::side_check::measure(&six) else {
                return Ok(light_only(Some(
                    "the test photographs differ in size: is one camera taking them all?".into(),
                )));
            };
            return Ok(crate::side_check::judge(&plan.cube, side, measurement));
        }
        for other in plan.sides.iter().filter(|&&o| o != side) {
            let Ok(prev) = hemi::RgbImage::read_exr(&dir.join(format!("{other}.exr"))) else {
                continue;
            };
            if prev.data.len() != net.data.len() {
                continue;
            }
            let p: Vec<f64> = prev
                .data
                .iter()
                .map(|p| (p[0] + p[1] + p[2]) as f64)
                .collect();
            let dot: f64 = p.iter().zip(&lum).map(|(a, b)| a * b).sum();
            let na = p.iter().map(|a| a * a).sum::<f64>().sqrt();
            let nb = lum.iter().map(|a| a * a).sum::<f64>().sqrt();
            let cos = dot / (na * nb).max(1e-30);
            if cos > 0.9995 {
                return Ok(light_only(Some(format!(
                    "the light looks like that of the {other} side (similarity {cos:.5}): has the monitor been moved to {side}?"
                ))));
            }
        }
        Ok(light_only(None))
    }

    fn show(&mut self, side: Side, tag: &str, picture: &Picture) -> Result<(), Halt> {
        if self
            .shown
            .as_ref()
            .is_some_and(|(s, t)| *s == side && t == tag)
        {
            return Ok(());
        }
        let on = self
            .devices
            .display
            .show(picture)
            .map_err(EngineError::from)?;
        let now = self.devices.clock.now();
        if on.steady_at > now {
            self.devices.clock.sleep(on.steady_at - now);
        }
        self.shown = Some((side, tag.to_string()));
        Ok(())
    }

    /// Takes a stage's bracket, one photograph per shutter speed.
    fn shoot_bracket(
        &mut self,
        side: Side,
        stage: Stage,
        bracket: &[ShutterSpeed],
        picture: &Picture,
    ) -> Result<(), Halt> {
        for (index, &shutter) in bracket.iter().enumerate() {
            let key = ShotKey {
                side,
                stage,
                shutter,
            };
            let at = BracketShot {
                index,
                count: bracket.len(),
                shutter,
            };
            self.shoot(&key, picture, at)?;
        }
        Ok(())
    }

    /// Takes one photograph and stores it, unless the journal has it.
    fn shoot(&mut self, key: &ShotKey, picture: &Picture, at: BracketShot) -> Result<(), Halt> {
        let id = key.id();
        if self.session.stored.contains_shot(key) {
            return Ok(());
        }
        self.checkpoint()?;
        let stage = key.stage.dir_name();
        // The stage and the bracket position in one update of the status.
        self.control.update(|s| {
            s.stage = Some(stage.clone());
            s.bracket = Some(at);
        });
        self.show(key.side, &stage, picture)?;
        let (rel_dir, stem) = key.location();
        let dest = self.session.dir.join(&rel_dir);
        let files = self.photograph(&id, &dest.join(&stem), key.shutter)?;
        let mut stored = Vec::with_capacity(files.len());
        for f in &files {
            stored.push(crate::journal::StoredFile {
                path: f.strip_prefix(&self.session.dir).unwrap_or(f).to_path_buf(),
                blake3: crate::journal::hash_file(f)?.0,
                bytes: std::fs::metadata(f).map(|m| m.len()).unwrap_or(0),
            });
        }
        let clock_ns = self.devices.clock.now().as_nanos() as u64;
        let paths: Vec<PathBuf> = stored.iter().map(|f| f.path.clone()).collect();
        self.session.journal.append(Record::Shot {
            key: id.clone(),
            files: stored,
            clock_ns,
        })?;
        self.session.stored.insert(&id, &paths);
        self.shots_this_run += 1;
        let done = self.session.stored.len() as u64;
        let free = crate::plan::free_bytes(&self.session.dir).ok();
        let plan = &self.session.plan;
        self.control.update(|s| {
            s.session_free_bytes = free;
            s.shots_done = done;
            s.camera_clock_s = clock_ns as f64 / 1e9;
            s.eta_s = camera_time_left(plan, done + s.shots_skipped, s.shots_planned);
        });
        // Before the next photograph, not after the battery or card failed it.
        self.watch_health()
    }

    /// Reads the camera's health into the status; `None` (logged and
    /// journalled) when the camera does not answer: the next photograph
    /// meets the fault again if it lasts.
    fn read_health(&mut self) -> Result<Option<HealthReading>, Halt> {
        match self
            .camera
            .call(CameraOp::Health, Duration::from_secs(1), |c| c.health())
        {
            Ok(health) => {
                let cfg = &self.session.config.camera;
                let st = self.control.status();
                let remaining = st
                    .shots_planned
                    .saturating_sub(st.shots_done + st.shots_skipped);
                let (shots_fit, alarm) = health_alarm(
                    &health,
                    remaining,
                    self.session.plan.bytes_per_shot,
                    cfg.min_battery_percent,
                    cfg.min_shots_margin,
                );
                let reading = HealthReading {
                    health,
                    clock_s: self.devices.clock.now().as_secs_f64(),
                    shots_fit,
                    shots_remaining: remaining,
                    alarm,
                };
                let r = reading.clone();
                self.control.update(|s| {
                    s.health = Some(r.health);
                    s.health_reading = Some(r);
                });
                Ok(Some(reading))
            }
            Err(e) => {
                tracing::warn!(error = %e, "camera health unavailable");
                let clock_ns = self.devices.clock.now().as_nanos() as u64;
                self.session.journal.append(Record::Incident {
                    kind: "health-unavailable".into(),
                    detail: e.to_string(),
                    clock_ns,
                })?;
                Ok(None)
            }
        }
    }

    /// Reads the camera's health and, when the battery or the card is about
    /// to run out, pauses for the operator (charge the battery, free the
    /// card, then resume) or, in an unattended run, stops resumably.
    fn watch_health(&mut self) -> Result<(), Halt> {
        loop {
            let Some(reading) = self.read_health()? else {
                return Ok(());
            };
            let Some(alarm) = reading.alarm else {
                return Ok(());
            };
            let msg = alarm.to_string();
            tracing::warn!(alarm = %msg, "camera health: pausing before it runs out");
            let clock_ns = self.devices.clock.now().as_nanos() as u64;
            self.session.journal.append(Record::Incident {
                kind: "health-pause".into(),
                detail: msg.clone(),
                clock_ns,
            })?;
            self.control.update(|s| s.last_error = Some(msg.clone()));
            let request = match alarm {
                HealthAlarm::Battery { .. } => OperatorRequest::CheckCamera {
                    detail: msg.clone(),
                },
                HealthAlarm::Card { .. } => OperatorRequest::ReplaceCard,
            };
            if self.auto_confirm {
                let action = match alarm {
                    HealthAlarm::Battery { .. } => "charge or replace the camera's battery",
                    HealthAlarm::Card { .. } => "free space on the camera's card",
                };
                return Err(Halt::stop(msg, format!("{action}, then {RESUME_HINT}")));
            }
            self.ask(request)?;
        }
    }

    /// Takes a photograph at `shutter`, recovering from faults, and moves
    /// its files to `dest_stem.<ext>` durably. Returns the stored paths.
    fn photograph(
        &mut self,
        what: &str,
        dest_stem: &Path,
        shutter: ShutterSpeed,
    ) -> Result<Vec<PathBuf>, Halt> {
        let cfg = &self.session.config;
        let settings = ExposureSettings {
            shutter,
            iso: cfg.capture.iso,
            aperture: cfg.capture.aperture,
        };
        let incoming = self.session.dir.join("incoming");
        let overhead = Duration::from_secs_f64(cfg.camera.overhead_s);
        let mut ladder =
            Ladder::new(&cfg.recovery).with_power_cycle(cfg.camera.power_cycle.is_some());
        loop {
            clear_dir(&incoming)?;
            let res = match self.try_photograph(&settings, &incoming, overhead) {
                Ok((shot, corrections)) => {
                    self.journal_corrections(what, &corrections)?;
                    shot.map(|files| files.into_iter().map(|f| f.path).collect::<Vec<_>>())
                }
                Err(e) => Err(e),
            };
            let err = match res {
                Ok(files) => {
                    let main = files.first().cloned();
                    // The whole shot (raw and JPEG) identifies it.
                    let mut hasher = blake3::Hasher::new();
                    let mut sorted = files.clone();
                    sorted.sort();
                    for f in &sorted {
                        hasher.update(crate::journal::hash_file(f)?.0.as_bytes());
                    }
                    let hash = main
                        .as_ref()
                        .map(|_| hasher.finalize().to_hex().to_string());
                    if hash.is_none() {
                        devices::CameraError::new(
                            devices::CameraErrorKind::WrongFile,
                            "capture",
                            "no image file came back",
                        )
                    } else if hash == self.last_hash {
                        devices::CameraError::new(
                            devices::CameraErrorKind::WrongFile,
                            "capture",
                            "the camera handed back the previous photograph",
                        )
                    } else {
                        self.last_hash = hash;
                        ladder.reset();
                        let mut out = Vec::new();
                        std::fs::create_dir_all(dest_stem.parent().expect("has a parent"))
                            .map_err(|source| JournalError::Io {
                                path: dest_stem.into(),
                                source,
                            })?;
                        for f in files {
                            let ext = f
                                .extension()
                                .map(|e| e.to_string_lossy().to_string())
                                .unwrap_or_default();
                            // Appended, not `with_extension`: stems such as
                            // `0.3s` have a dot of their own.
                            let mut name = dest_stem.as_os_str().to_owned();
                            if !ext.is_empty() {
                                name.push(".");
                                name.push(&ext);
                            }
                            let dest = PathBuf::from(name);
                            store_atomically(&f, &dest, &self.session.dir)?;
                            out.push(dest);
                        }
                        return Ok(out);
                    }
                }
                Err(e) => e,
            };
            if let Some(halt) = self.session_disk_full(&err) {
                return Err(halt);
            }
            let step = ladder.next(&err);
            self.recover(what, &err, step)?;
        }
    }

    /// Records each setting the camera was found to have changed (and was
    /// set back) in the journal, as it came with the photograph `what`.
    fn journal_corrections(
        &mut self,
        what: &str,
        corrections: &[devices::SettingCorrection],
    ) -> Result<(), Halt> {
        for c in corrections {
            tracing::warn!(
                shot = what,
                setting = c.setting,
                found = c.found,
                restored = c.restored,
                "camera setting drifted; set back"
            );
            let clock_ns = self.devices.clock.now().as_nanos() as u64;
            self.session.journal.append(Record::Incident {
                kind: "setting-corrected".into(),
                detail: format!("{what}: {c}"),
                clock_ns,
            })?;
        }
        Ok(())
    }

    /// The last rung: runs `camera.power_cycle`, waits for the body to boot
    /// (`power_cycle_settle_s`), then reopens it until it answers
    /// (`power_cycle_wait_s`). At most once per
    /// `power_cycle_min_interval_s`: a body that drops off again sooner is
    /// failing, and the operator is asked.
    fn power_cycle(&mut self, what: &str) -> Result<(), Halt> {
        let cam = self.session.config.camera.clone();
        let Some(cmd) = cam.power_cycle.clone() else {
            return self.ask(OperatorRequest::CheckCamera {
                detail: "the camera does not come back; switch it off and on".into(),
            });
        };
        let now = self.devices.clock.now();
        let interval = Duration::from_secs_f64(cam.power_cycle_min_interval_s);
        if let Some(last) = self.last_power_cycle {
            let since = now.saturating_sub(last);
            if since < interval {
                self.camera.abandon();
                return self.ask(OperatorRequest::CheckCamera {
                    detail: format!(
                        "the camera dropped off again {} after its last power cycle (camera.power_cycle_min_interval_s = {}): check its power supply, battery and cable",
                        human_duration(since),
                        cam.power_cycle_min_interval_s
                    ),
                });
            }
        }
        self.last_power_cycle = Some(now);
        // The body is switched off under the camera host: let go of it first.
        self.camera.abandon();
        let line = cmd.join(" ");
        let status = run_power_cycle(&cmd);
        let clock_ns = self.devices.clock.now().as_nanos() as u64;
        self.session.journal.append(Record::Incident {
            kind: "power-cycle-command".into(),
            detail: format!("{what}: `{line}`: {status}"),
            clock_ns,
        })?;
        tracing::warn!(command = line, status, "camera power-cycled");
        self.devices
            .clock
            .sleep(Duration::from_secs_f64(cam.power_cycle_settle_s));
        let wait = Duration::from_secs_f64(cam.power_cycle_wait_s);
        let started = self.devices.clock.now();
        let mut last_err;
        loop {
            match self.camera.restart() {
                Ok(()) => {
                    let took = self.devices.clock.now().saturating_sub(now);
                    let clock_ns = self.devices.clock.now().as_nanos() as u64;
                    self.session.journal.append(Record::Incident {
                        kind: "camera-back".into(),
                        detail: format!(
                            "{what}: the camera answers again {} after `{line}`",
                            human_duration(took)
                        ),
                        clock_ns,
                    })?;
                    return Ok(());
                }
                Err(e) => last_err = e,
            }
            if self.devices.clock.now().saturating_sub(started) >= wait {
                break;
            }
            self.devices.clock.sleep(Duration::from_secs(1));
        }
        self.camera.abandon();
        self.ask(OperatorRequest::CheckCamera {
            detail: format!(
                "the camera did not come back within {} after power-cycling it with `{line}` ({status}; last: {last_err}): check the command, the camera's power and its cable",
                human_duration(wait + Duration::from_secs_f64(cam.power_cycle_settle_s))
            ),
        })
    }

    fn try_photograph(
        &mut self,
        settings: &ExposureSettings,
        incoming: &Path,
        overhead: Duration,
    ) -> Result<ShotWithCorrections, devices::CameraError> {
        let worker = self.camera.n_started;
        if self.settings != Some((*settings, worker)) || self.camera.n_started == 0 {
            let s = *settings;
            self.camera
                .call(CameraOp::SetExposure, Duration::from_secs(2), move |c| {
                    c.set_exposure(&s)
                })?;
            self.settings = Some((*settings, self.camera.n_started));
        }
        let dir = incoming.to_path_buf();
        let expected = overhead + Duration::from_secs_f64(settings.shutter.seconds());
        // The corrections come back with a shot that failed too: the
        // camera was set back either way.
        let (files, corrections) = self.camera.call(CameraOp::Capture, expected, move |c| {
            let files = c.capture(&dir, "shot");
            Ok((files, c.take_corrections()))
        })?;
        Ok((files, corrections))
    }

    /// A camera call that failed because the session's own disk is full
    /// (the photograph could not be written there) is not the camera's
    /// fault: no rung of the ladder helps, and the operator must free the
    /// right disk.
    fn session_disk_full(&self, err: &devices::CameraError) -> Option<Halt> {
        let dir = &self.session.dir;
        let free = crate::plan::free_bytes(dir).ok();
        self.control.update(|s| s.session_free_bytes = free);
        let text = err.to_string();
        let enospc = text.contains("No space left on device") || text.contains("os error 28");
        let low = free.is_some_and(|f| f < 2 * self.session.plan.bytes_per_shot.max(1));
        if !(enospc || low) {
            return None;
        }
        Some(Halt::session_disk_full(
            format!(
                "the session disk is full ({} free in {}): the photograph could not be stored ({text})",
                free.map(|f| format!("{:.1} MB", f as f64 / 1e6))
                    .unwrap_or_else(|| "unknown".into()),
                dir.display()
            ),
            dir,
        ))
    }

    fn recover(&mut self, what: &str, err: &devices::CameraError, step: Step) -> Result<(), Halt> {
        let name = step.name();
        tracing::warn!(shot = what, error = %err, step = name, "camera recovery");
        let clock_ns = self.devices.clock.now().as_nanos() as u64;
        self.session.journal.append(Record::Incident {
            kind: name.into(),
            detail: format!("{what}: {err}"),
            clock_ns,
        })?;
        self.control.update(|s| {
            s.recoveries += 1;
            s.last_error = Some(err.to_string());
        });
        self.control.emit(EngineEvent::Recovery {
            step: name.into(),
            error: err.to_string(),
        });
        self.settings = None;
        match step {
            Step::Backoff(d) => self.devices.clock.sleep(d),
            Step::DrainEvents => {
                let _ = self
                    .camera
                    .call(CameraOp::DrainEvents, Duration::from_secs(1), |c| {
                        c.drain_events()
                    });
            }
            Step::Reopen | Step::RestartWorker => {
                self.devices.clock.sleep(Duration::from_secs(1));
                if let Err(e) = self.camera.restart() {
                    tracing::warn!(error = %e, "reopening the camera failed");
                }
            }
            Step::UsbReset => {
                let _ = self
                    .camera
                    .call(CameraOp::UsbReset, Duration::from_secs(5), |c| {
                        c.usb_reset()
                    });
                self.camera.abandon();
            }
            Step::PowerCycle => self.power_cycle(what)?,
            Step::AskOperator(detail) => {
                self.ask(OperatorRequest::CheckCamera { detail })?;
                self.camera.abandon();
            }
            Step::Stop(reason) => {
                self.control
                    .emit(EngineEvent::OperatorNeeded(OperatorRequest::ReplaceCard));
                return Err(Halt::stop(
                    reason,
                    format!("free space on the camera's card (or put in an empty one), then {RESUME_HINT}"),
                ));
            }
        }
        // Not a step of its own: the next photograph meets the fault again
        // if it lasts; a failed reading is logged so that none is silent.
        self.read_health()?;
        Ok(())
    }
}

/// A capture's outcome and the settings the camera set back during it.
type ShotWithCorrections = (
    Result<Vec<devices::CapturedFile>, devices::CameraError>,
    Vec<devices::SettingCorrection>,
);

/// Runs the power-cycle command, at most two minutes; what became of it.
fn run_power_cycle(cmd: &[String]) -> String {
    let Some((program, args)) = cmd.split_first() else {
        return "no command".into();
    };
    let mut child = match std::process::Command::new(program)
        .args(args)
        .stdin(std::process::Stdio::null())
        .spawn()
    {
        Ok(c) => c,
        Err(e) => return format!("could not start {program}: {e}"),
    };
    let started = std::time::Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(st)) if st.success() => return "done".into(),
            Ok(Some(st)) => return format!("failed ({st})"),
            Ok(None) if started.elapsed() > Duration::from_secs(120) => {
                let _ = child.kill();
                let _ = child.wait();
                return "killed after 120 s".into();
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => return format!("lost: {e}"),
        }
    }
}

/// `0.3 s`, `12 min`, `12.0 h`: a wait as people say it.
fn human_duration(d: Duration) -> String {
    let s = d.as_secs_f64();
    if s < 60.0 {
        format!("{s:.1} s")
    } else if s < 3600.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

/// A full-screen test picture whose level at `(u, v)` is `level(u, v)` of
/// white.
fn check_picture(size: (u32, u32), level: crate::side_check::Level) -> Picture {
    let mut pic = Picture::black(size.0, size.1);
    for y in 0..size.1 {
        for x in 0..size.0 {
            let u = (x as f64 + 0.5) / size.0 as f64;
            let v = (y as f64 + 0.5) / size.1 as f64;
            let l = (level(u, v) * 255.0).round().clamp(0.0, 255.0) as u8;
            pic.data[(y * size.0 + x) as usize] = [l; 3];
        }
    }
    pic
}

fn unreachable_stage() -> Picture {
    // Calibration shots are only ramp, white and black stages.
    Picture::black(1, 1)
}

fn clear_dir(dir: &Path) -> Result<(), JournalError> {
    let io = |source| JournalError::Io {
        path: dir.into(),
        source,
    };
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries {
            let e = e.map_err(io)?;
            let _ = std::fs::remove_file(e.path());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn health(battery: Option<u8>, free: Option<u64>, shots: Option<u32>) -> CameraHealth {
        CameraHealth {
            battery_percent: battery,
            free_bytes: free,
            available_shots: shots,
        }
    }

    #[test]
    fn health_alarm_comes_before_the_battery_or_the_card_runs_out() {
        // Battery at the threshold: pause; one above: go on.
        let (_, a) = health_alarm(&health(Some(10), None, None), 100, 1000, 10, 5);
        assert_eq!(
            a,
            Some(HealthAlarm::Battery {
                percent: 10,
                threshold: 10
            })
        );
        assert!(a.unwrap().to_string().contains("battery at 10 %"));
        assert_eq!(
            health_alarm(&health(Some(11), None, None), 100, 1000, 10, 5).1,
            None
        );
        // The camera's own count wins over free bytes.
        let (fit, a) = health_alarm(&health(None, Some(100_000), Some(4)), 100, 1000, 10, 5);
        assert_eq!(fit, Some(4));
        assert!(matches!(a, Some(HealthAlarm::Card { shots_fit: 4, .. })));
        // Free bytes alone: 5 fit, margin 5: fine; 4 fit: pause.
        assert_eq!(
            health_alarm(&health(None, Some(5_000), None), 100, 1000, 10, 5),
            (Some(5), None)
        );
        assert!(
            health_alarm(&health(None, Some(4_999), None), 100, 1000, 10, 5)
                .1
                .is_some()
        );
        // Only three photographs remain and four fit: no pause.
        assert_eq!(
            health_alarm(&health(Some(50), None, Some(4)), 3, 1000, 10, 5).1,
            None
        );
        // Nothing left to take: never an alarm, even on a flat battery.
        assert_eq!(
            health_alarm(&health(Some(1), None, Some(0)), 0, 1000, 10, 5).1,
            None
        );
        // A camera that says nothing raises nothing.
        assert_eq!(
            health_alarm(&health(None, None, None), 10, 1000, 10, 5),
            (None, None)
        );
    }
}
