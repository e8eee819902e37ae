//! A rehearsal engine: walks a capture plan's photographs on a virtual
//! camera clock without camera or monitor.
//!
//! Operators use it (`rigd run --dry-run`) to rehearse the operator flow
//! and check the control setup, systemd unit and worker commands before a
//! ten-hour capture; the daemon's tests use it to drive every control path
//! quickly. It keeps its progress in `dryrun-progress.json` (written
//! atomically after every photograph), so a restarted daemon resumes where
//! it stopped, and it simulates camera health running down so the health
//! watch can be exercised. Where the monitor "really" stands is unknown
//! until [`CaptureEngine::sim_move_monitor`] sets it; from then on the test
//! photograph of [`CaptureEngine::confirm_side`] compares against it.

use crate::engine::{
    BracketPosition, CaptureEngine, CommandError, EngineEvent, EngineSnapshot, RunState,
    SessionPaths, SideVerdict,
};
use crate::health::HealthWatch;
use devices::CameraHealth;
use hemi::Side;
use rig::Command;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// The plan the rehearsal walks through.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DryRunPlan {
    /// Sides in capture order.
    pub sides: Vec<Side>,
    /// Patches per side.
    pub n_patches: usize,
    /// Patterns per patch.
    pub n_patterns: usize,
    /// Exposures per pattern (the bracket).
    pub exposures_per_pattern: usize,
    /// Camera time per photograph, in seconds of the camera's clock.
    pub camera_s_per_photograph: f64,
    /// Wall time per photograph, in milliseconds (0 runs as fast as possible).
    pub wall_ms_per_photograph: u64,
    /// Bytes one photograph takes on the card.
    pub bytes_per_photograph: u64,
    /// Battery level at photograph zero, in percent.
    pub battery_start_percent: f64,
    /// Battery used per photograph, in percent.
    pub battery_per_photograph_percent: f64,
    /// Free bytes on the card at photograph zero.
    pub card_free_bytes: u64,
    /// Pause when the battery is at or below this level, in percent (the
    /// rig configuration's `[camera] min_battery_percent` in a real run).
    pub min_battery_percent: u8,
    /// Pause when fewer photographs than this fit on the card and more
    /// remain (`[camera] min_shots_margin` in a real run).
    pub min_shots_margin: u32,
}

impl Default for DryRunPlan {
    fn default() -> DryRunPlan {
        let health = crate::health::HealthThresholds::default();
        DryRunPlan {
            sides: Side::ALL.to_vec(),
            n_patches: 16,
            n_patterns: 9,
            exposures_per_pattern: 5,
            camera_s_per_photograph: 12.0,
            wall_ms_per_photograph: 1,
            bytes_per_photograph: 25_000_000,
            battery_start_percent: 100.0,
            battery_per_photograph_percent: 0.02,
            card_free_bytes: 128_000_000_000,
            min_battery_percent: health.min_battery_percent,
            min_shots_margin: health.min_shots_margin,
        }
    }
}

/// Where one photograph of a dry run is taken.
struct DryRunPosition {
    side: Side,
    patch: usize,
    pattern: String,
    bracket: BracketPosition,
}

/// The rehearsal's bracket: from 1/1000 s, two stops apart, held at the
/// longest speed the camera has.
fn dry_run_shutter(index: usize) -> hemi::ShutterSpeed {
    let fastest = hemi::ShutterSpeed::from_label("1/1000").expect("1/1000 is a shutter speed");
    let at = (fastest.index() + 6 * index).min(hemi::exposure::N_SHUTTER_SPEEDS - 1);
    hemi::ShutterSpeed::from_index(at).expect("index clamped to the set")
}

impl DryRunPlan {
    /// Photographs per side.
    pub fn per_side(&self) -> u64 {
        (self.n_patches * self.n_patterns * self.exposures_per_pattern) as u64
    }

    /// Photographs in the whole plan.
    pub fn total(&self) -> u64 {
        self.per_side() * self.sides.len() as u64
    }

    /// Where photograph `i` of the plan (counted from 0) is taken.
    fn position(&self, i: u64) -> DryRunPosition {
        let per_side = self.per_side();
        let exposures = self.exposures_per_pattern as u64;
        let in_side = i % per_side;
        let per_patch = self.n_patterns as u64 * exposures;
        let index = (in_side % exposures) as usize;
        DryRunPosition {
            side: self.sides[(i / per_side) as usize],
            patch: (in_side / per_patch) as usize,
            pattern: format!("pattern-{}", (in_side % per_patch) / exposures),
            bracket: BracketPosition {
                index,
                count: self.exposures_per_pattern,
                shutter: dry_run_shutter(index).label().to_string(),
            },
        }
    }

    fn check(&self) -> Result<(), DryRunError> {
        if self.sides.is_empty() || self.per_side() == 0 {
            return Err(DryRunError::NoPhotographs);
        }
        for (i, &side) in self.sides.iter().enumerate() {
            if self.sides[..i].contains(&side) {
                return Err(DryRunError::SideTwice { side });
            }
        }
        if !(self.camera_s_per_photograph.is_finite() && self.camera_s_per_photograph >= 0.0) {
            return Err(DryRunError::CameraTime {
                value: self.camera_s_per_photograph,
            });
        }
        Ok(())
    }

    /// The simulated camera's health after `done` photographs: the battery
    /// and the card run down by a fixed amount per photograph.
    pub fn health_after(&self, done: u64) -> CameraHealth {
        let battery = (self.battery_start_percent
            - self.battery_per_photograph_percent * done as f64)
            .clamp(0.0, 100.0);
        let free = self
            .card_free_bytes
            .saturating_sub(self.bytes_per_photograph.saturating_mul(done));
        let shots = free
            .checked_div(self.bytes_per_photograph)
            .unwrap_or(u64::MAX);
        CameraHealth {
            battery_percent: Some(battery.floor() as u8),
            free_bytes: Some(free),
            available_shots: Some(shots.min(u64::from(u32::MAX)) as u32),
        }
    }
}

/// Why a rehearsal cannot be opened.
#[derive(Debug, thiserror::Error)]
pub enum DryRunError {
    /// The plan holds no photograph.
    #[error("dry-run plan has no photographs (sides, n_patches, n_patterns and exposures_per_pattern must be positive)")]
    NoPhotographs,
    /// A side is listed twice in `sides`.
    #[error("dry-run plan field sides: lists side {side} twice")]
    SideTwice {
        /// The side.
        side: Side,
    },
    /// `camera_s_per_photograph` is negative or not a number.
    #[error("dry-run plan field camera_s_per_photograph: {value} is not a non-negative number")]
    CameraTime {
        /// The value given.
        value: f64,
    },
    /// Another engine holds the session.
    #[error(transparent)]
    Locked(#[from] hemi::lock::LockError),
    /// The recorded progress cannot be read.
    #[error("{}: {source}", path.display())]
    ReadProgress {
        /// The progress file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The recorded progress is not valid JSON of its form.
    #[error("{}: {source}", path.display())]
    ParseProgress {
        /// The progress file.
        path: PathBuf,
        /// What is wrong, with line and column.
        source: serde_json::Error,
    },
    /// The recorded progress is beyond the plan: the plan changed.
    #[error("{}: {done} photographs done but the plan holds {total}; the plan changed, use a new session directory", path.display())]
    PlanChanged {
        /// The progress file.
        path: PathBuf,
        /// Photographs recorded as done.
        done: u64,
        /// Photographs in the plan now.
        total: u64,
    },
}

#[derive(Serialize, Deserialize)]
struct Progress {
    done: u64,
    /// Whether the last finished side's monitor move was confirmed.
    confirmed_through: usize,
}

struct Inner {
    state: RunState,
    done: u64,
    confirmed_through: usize,
    stop_requested: bool,
    pause_requested: bool,
    last_error: Option<String>,
    /// The rehearsal's side checks: each side's last verdict.
    side_checks: Vec<SideVerdict>,
    events: VecDeque<EngineEvent>,
    /// The daemon's health watch, run before every photograph.
    health_watch: Option<HealthWatch>,
}

/// The rehearsal engine. Its thread starts on [`CaptureEngine::start`].
pub struct DryRunEngine {
    plan: DryRunPlan,
    paths: SessionPaths,
    shared: Arc<(Mutex<Inner>, Condvar)>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
    monitor_at: Mutex<Option<Side>>,
    /// One engine per session, rehearsal or not.
    _lock: hemi::lock::DirLock,
}

impl Inner {
    /// Whether `command` may act now: the rig's own rules.
    fn check(&self, command: Command) -> Result<(), rig::Refusal> {
        self.state.permits(command, self.pause_requested)
    }
}

const PROGRESS_FILE: &str = "dryrun-progress.json";

impl DryRunEngine {
    /// Opens (or resumes) a rehearsal in `session`.
    pub fn open(plan: DryRunPlan, session: &Path) -> Result<DryRunEngine, DryRunError> {
        plan.check()?;
        let lock = hemi::lock::DirLock::acquire(session, rig::session::LOCK_FILE, "session")?;
        let path = session.join(PROGRESS_FILE);
        let (done, confirmed_through) = match std::fs::read_to_string(&path) {
            Ok(text) => {
                let p: Progress = match serde_json::from_str(&text) {
                    Ok(p) => p,
                    Err(source) => return Err(DryRunError::ParseProgress { path, source }),
                };
                if p.done > plan.total() {
                    return Err(DryRunError::PlanChanged {
                        path,
                        done: p.done,
                        total: plan.total(),
                    });
                }
                (p.done, p.confirmed_through)
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => (0, 0),
            Err(source) => return Err(DryRunError::ReadProgress { path, source }),
        };
        let paths = SessionPaths {
            session: session.to_path_buf(),
            dataset: session.join("dataset"),
            config: session.join("dryrun.toml"),
        };
        let inner = Inner {
            state: if done == plan.total() {
                RunState::Finished
            } else {
                RunState::Idle
            },
            done,
            confirmed_through,
            stop_requested: false,
            pause_requested: false,
            last_error: None,
            side_checks: Vec::new(),
            events: VecDeque::new(),
            health_watch: None,
        };
        Ok(DryRunEngine {
            plan,
            paths,
            shared: Arc::new((Mutex::new(inner), Condvar::new())),
            thread: Mutex::new(None),
            monitor_at: Mutex::new(None),
            _lock: lock,
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.shared.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// State to enter when (re)starting with `done` photographs taken.
    fn resume_state(plan: &DryRunPlan, done: u64, confirmed_through: usize) -> RunState {
        let per_side = plan.per_side();
        if done == plan.total() {
            return RunState::Finished;
        }
        let sides_done = (done / per_side) as usize;
        if done.is_multiple_of(per_side) && sides_done > 0 && confirmed_through < sides_done {
            RunState::awaiting_side(plan.sides[sides_done])
        } else {
            RunState::Running
        }
    }
}

fn save_progress(session: &Path, done: u64, confirmed_through: usize) -> std::io::Result<()> {
    let tmp = session.join(format!("{PROGRESS_FILE}.tmp"));
    let text = serde_json::to_string(&Progress {
        done,
        confirmed_through,
    })?;
    {
        let mut f = std::fs::File::create(&tmp)?;
        std::io::Write::write_all(&mut f, text.as_bytes())?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, session.join(PROGRESS_FILE))
}

fn run_thread(plan: DryRunPlan, session: PathBuf, shared: Arc<(Mutex<Inner>, Condvar)>) {
    let (lock, cvar) = &*shared;
    let per_side = plan.per_side();
    loop {
        let mut g = lock.lock().unwrap_or_else(|e| e.into_inner());
        // Requests take effect between photographs only.
        if g.stop_requested && !g.state.is_terminal() {
            g.state = RunState::Stopped;
        }
        if g.pause_requested && g.state == RunState::Running {
            g.pause_requested = false;
            g.state = RunState::Paused;
        }
        match g.state {
            RunState::Running => {}
            ref s if s.is_terminal() => return,
            _ => {
                let _unused = cvar
                    .wait_timeout(g, Duration::from_millis(50))
                    .unwrap_or_else(|e| e.into_inner());
                continue;
            }
        }
        // The health watch, before the photograph rather than after.
        if let Some(watch) = &g.health_watch {
            let health = plan.health_after(g.done);
            if let Some(alarm) = watch.check(
                &health,
                plan.total() - g.done,
                Some(plan.bytes_per_photograph),
            ) {
                tracing::warn!(reason = %alarm.reason, done = g.done, "camera health: pausing before the next photograph");
                g.state = RunState::Paused;
                cvar.notify_all();
                continue;
            }
        }
        drop(g);
        if plan.wall_ms_per_photograph > 0 {
            std::thread::sleep(Duration::from_millis(plan.wall_ms_per_photograph));
        }
        let mut g = lock.lock().unwrap_or_else(|e| e.into_inner());
        g.done += 1;
        let done = g.done;
        let side_finished = done.is_multiple_of(per_side);
        if let Err(e) = save_progress(&session, done, g.confirmed_through) {
            let reason = format!("cannot record progress in {}: {e}", session.display());
            g.last_error = Some(reason.clone());
            g.state = RunState::Failed {
                reason,
                next_step: format!(
                    "free space on the disk holding {}, then restart rigd on the session",
                    session.display()
                ),
            };
            return;
        }
        if side_finished {
            let side_idx = (done / per_side) as usize - 1;
            g.events
                .push_back(EngineEvent::SideCaptured(plan.sides[side_idx]));
            if done == plan.total() {
                g.state = RunState::Finished;
            } else if !matches!(g.state, RunState::Aborted | RunState::Stopped) {
                g.state = RunState::awaiting_side(plan.sides[side_idx + 1]);
            }
        }
        cvar.notify_all();
    }
}

impl CaptureEngine for DryRunEngine {
    fn start(&self) -> Result<(), CommandError> {
        let mut g = self.lock();
        g.check(Command::Start)?;
        g.state = DryRunEngine::resume_state(&self.plan, g.done, g.confirmed_through);
        let (plan, session, shared) = (
            self.plan.clone(),
            self.paths.session.clone(),
            self.shared.clone(),
        );
        let handle = std::thread::Builder::new()
            .name("dryrun-engine".into())
            .spawn(move || run_thread(plan, session, shared))
            .map_err(CommandError::Thread)?;
        *self.thread.lock().unwrap_or_else(|e| e.into_inner()) = Some(handle);
        self.shared.1.notify_all();
        Ok(())
    }

    fn pause(&self) -> Result<(), CommandError> {
        let mut g = self.lock();
        g.check(Command::Pause)?;
        // The photograph in flight is finished first.
        g.pause_requested = true;
        self.shared.1.notify_all();
        Ok(())
    }

    fn resume(&self) -> Result<(), CommandError> {
        let mut g = self.lock();
        g.check(Command::Resume)?;
        g.pause_requested = false;
        if g.state == RunState::Paused {
            g.state = RunState::Running;
        }
        self.shared.1.notify_all();
        Ok(())
    }

    fn abort(&self) -> Result<(), CommandError> {
        let mut g = self.lock();
        g.check(Command::Abort)?;
        g.state = RunState::Aborted;
        self.shared.1.notify_all();
        Ok(())
    }

    fn confirm_side(&self, side: Side) -> Result<(), CommandError> {
        self.lock().check(Command::ConfirmSide(side))?;
        // The rehearsal's test photograph: where the monitor really stands.
        let monitor_at = *self.monitor_at.lock().unwrap_or_else(|e| e.into_inner());
        let verdict = match monitor_at.filter(|&a| a != side) {
            Some(actual) => SideVerdict {
                side,
                accepted: false,
                detail: format!(
                    "test photograph: the light comes from the {} side, not the {} side",
                    actual.name(),
                    side.name()
                ),
            },
            None => SideVerdict {
                side,
                accepted: true,
                detail: format!("the light comes from the {} side", side.name()),
            },
        };
        let mut g = self.lock();
        g.side_checks.retain(|v| v.side != side);
        g.side_checks.push(verdict.clone());
        if !verdict.accepted {
            return Err(CommandError::WrongSide {
                side,
                detail: verdict.detail,
            });
        }
        g.confirmed_through = (g.done / self.plan.per_side()) as usize;
        save_progress(&self.paths.session, g.done, g.confirmed_through)
            .map_err(CommandError::Record)?;
        g.state = RunState::Running;
        self.shared.1.notify_all();
        Ok(())
    }

    fn shutdown(&self) {
        let mut g = self.lock();
        g.stop_requested = true;
        let thread_running = self
            .thread
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .as_ref()
            .is_some_and(|h| !h.is_finished());
        if !thread_running && !g.state.is_terminal() {
            g.state = RunState::Stopped;
        }
        self.shared.1.notify_all();
    }

    fn snapshot(&self) -> EngineSnapshot {
        let g = self.lock();
        let plan = &self.plan;
        let per_side = plan.per_side();
        let total = plan.total();
        let at = if g.done < total { Some(g.done) } else { None };
        let (side, patch, pattern, bracket) = match at.map(|i| plan.position(i)) {
            Some(p) => (
                Some(p.side),
                Some(p.patch),
                Some(p.pattern),
                Some(p.bracket),
            ),
            None => (None, None, None, None),
        };
        EngineSnapshot {
            state: g.state.clone(),
            photographs_done: g.done,
            photographs_total: total,
            camera_elapsed_s: g.done as f64 * plan.camera_s_per_photograph,
            camera_remaining_s: (total - g.done) as f64 * plan.camera_s_per_photograph,
            side,
            patch,
            pattern,
            bracket,
            last_error: g.last_error.clone(),
            health: Some(plan.health_after(g.done)),
            session_free_bytes: rig::plan::free_bytes(&self.paths.session).ok(),
            // Raised in the daemon's watch, which this engine runs.
            health_alarm: None,
            bytes_per_photograph: Some(plan.bytes_per_photograph),
            sides_captured: plan.sides[..(g.done / per_side) as usize].to_vec(),
            side_checks: g.side_checks.clone(),
        }
    }

    fn next_event(&self) -> Option<EngineEvent> {
        self.lock().events.pop_front()
    }

    fn paths(&self) -> SessionPaths {
        self.paths.clone()
    }

    fn health_thresholds(&self) -> crate::health::HealthThresholds {
        crate::health::HealthThresholds {
            min_battery_percent: self.plan.min_battery_percent,
            min_shots_margin: self.plan.min_shots_margin,
        }
    }

    fn watch_health(&self, watch: HealthWatch) -> bool {
        self.lock().health_watch = Some(watch);
        true
    }

    fn sim_move_monitor(&self, side: Side) -> Result<(), CommandError> {
        *self.monitor_at.lock().unwrap_or_else(|e| e.into_inner()) = Some(side);
        Ok(())
    }
}

impl Drop for DryRunEngine {
    fn drop(&mut self) {
        self.shutdown();
        if let Some(h) = self.thread.lock().unwrap_or_else(|e| e.into_inner()).take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> DryRunPlan {
        DryRunPlan {
            sides: vec![Side::Top, Side::Left],
            n_patches: 2,
            n_patterns: 2,
            exposures_per_pattern: 1,
            camera_s_per_photograph: 10.0,
            wall_ms_per_photograph: 0,
            ..DryRunPlan::default()
        }
    }

    fn wait_for(e: &DryRunEngine, f: impl Fn(&EngineSnapshot) -> bool) -> EngineSnapshot {
        for _ in 0..1000 {
            let s = e.snapshot();
            if f(&s) {
                return s;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        panic!("timed out: {:?}", e.snapshot());
    }

    #[test]
    fn walks_sides_with_a_confirmed_move_between() {
        let dir = tempfile::tempdir().unwrap();
        let e = DryRunEngine::open(tiny(), dir.path()).unwrap();
        e.start().unwrap();
        let s = wait_for(&e, |s| s.state.awaited_side().is_some());
        assert_eq!(s.state, RunState::awaiting_side(Side::Left));
        assert_eq!((s.photographs_done, s.camera_elapsed_s), (4, 40.0));
        assert_eq!(e.next_event(), Some(EngineEvent::SideCaptured(Side::Top)));
        let err = e.confirm_side(Side::Top).unwrap_err();
        assert!(matches!(err, CommandError::Refused(_)), "{err:?}");
        assert!(
            err.to_string().contains("must go to the left side"),
            "{err}"
        );
        e.sim_move_monitor(Side::Top).unwrap();
        let err = e.confirm_side(Side::Left).unwrap_err();
        assert!(matches!(err, CommandError::WrongSide { .. }), "{err:?}");
        assert!(
            err.to_string().contains("light comes from the top side"),
            "{err}"
        );
        e.sim_move_monitor(Side::Left).unwrap();
        e.confirm_side(Side::Left).unwrap();
        let s = wait_for(&e, |s| s.state == RunState::Finished);
        assert_eq!(s.sides_captured, vec![Side::Top, Side::Left]);
        assert_eq!(s.camera_remaining_s, 0.0);
    }

    #[test]
    fn resumes_from_recorded_progress() {
        let dir = tempfile::tempdir().unwrap();
        {
            let e = DryRunEngine::open(tiny(), dir.path()).unwrap();
            e.start().unwrap();
            wait_for(&e, |s| s.state.awaited_side().is_some());
            e.shutdown();
        }
        let e = DryRunEngine::open(tiny(), dir.path()).unwrap();
        assert_eq!(e.snapshot().photographs_done, 4);
        e.start().unwrap();
        // Still awaiting the move that was never confirmed.
        assert_eq!(e.snapshot().state, RunState::awaiting_side(Side::Left));
        // One engine per session: a second one is refused while it runs.
        let err = DryRunEngine::open(tiny(), dir.path()).err().unwrap();
        assert!(matches!(err, DryRunError::Locked(_)), "{err:?}");
        assert!(err.to_string().contains("is in use by PID"), "{err}");
        e.shutdown();
        drop(e);
        let mut smaller = tiny();
        smaller.sides = vec![Side::Top];
        smaller.n_patches = 1;
        let err = DryRunEngine::open(smaller, dir.path()).err().unwrap();
        assert!(
            matches!(
                err,
                DryRunError::PlanChanged {
                    done: 4,
                    total: 2,
                    ..
                }
            ),
            "{err:?}"
        );
        assert!(err.to_string().contains("plan changed"), "{err}");
    }

    #[test]
    fn a_bad_plan_names_its_field() {
        let dir = tempfile::tempdir().unwrap();
        let mut twice = tiny();
        twice.sides = vec![Side::Top, Side::Left, Side::Top];
        let err = DryRunEngine::open(twice, dir.path()).err().unwrap();
        assert!(
            matches!(err, DryRunError::SideTwice { side: Side::Top }),
            "{err:?}"
        );
        assert!(
            err.to_string().contains("sides: lists side top twice"),
            "{err}"
        );
        let mut slow = tiny();
        slow.camera_s_per_photograph = f64::NAN;
        let err = DryRunEngine::open(slow, dir.path()).err().unwrap();
        assert!(
            err.to_string().contains("camera_s_per_photograph: NaN"),
            "{err}"
        );
        let mut empty = tiny();
        empty.n_patches = 0;
        let err = DryRunEngine::open(empty, dir.path()).err().unwrap();
        assert!(matches!(err, DryRunError::NoPhotographs), "{err:?}");
    }

    #[test]
    fn damaged_progress_is_named_with_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(PROGRESS_FILE);
        std::fs::write(&path, "{\n\"done\": \"four\"}").unwrap();
        let err = DryRunEngine::open(tiny(), dir.path()).err().unwrap();
        assert!(
            matches!(&err, DryRunError::ParseProgress { path: p, .. } if *p == path),
            "{err:?}"
        );
        assert!(
            err.to_string()
                .starts_with(&format!("{}: ", path.display()))
                && err.to_string().contains("line 2"),
            "{err}"
        );
    }
}
