//! What the daemon needs from a capture engine, as a trait.
//!
//! The daemon drives an engine that runs on its own thread and answers
//! through a handle: start, pause, resume, abort, confirm a monitor move,
//! stop after the current photograph, a status snapshot, and events. The
//! adapter over the `rig` crate's engine ([`crate::rig_engine::RigEngine`])
//! implements [`CaptureEngine`] for a capture and for its rehearsal alike
//! (the rehearsal is the same engine on the simulated devices), so the
//! daemon's operator flow, control socket and worker supervision never
//! depend on which runs.

use devices::CameraHealth;
use hemi::Side;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// What a person must do when the run waits for one.
pub use rig::OperatorRequest;
/// Where the engine stands: the rig's own state machine, shown as it is
/// (see [`rig::run_state`] for the states and the commands each allows).
pub use rig::RunState;

/// One status snapshot of the engine.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EngineSnapshot {
    /// Where the engine stands.
    pub state: RunState,
    /// Photographs taken so far (including those of earlier runs resumed).
    pub photographs_done: u64,
    /// Photographs the plan holds.
    pub photographs_total: u64,
    /// Camera time spent so far, on the camera's clock, in seconds.
    pub camera_elapsed_s: f64,
    /// Camera time the rest of the plan needs, in seconds.
    pub camera_remaining_s: f64,
    /// The side being captured.
    pub side: Option<Side>,
    /// The patch being captured on that side.
    pub patch: Option<usize>,
    /// The pattern being shown.
    pub pattern: Option<String>,
    /// The photograph of that pattern's exposure bracket being taken.
    #[serde(default)]
    pub bracket: Option<BracketPosition>,
    /// The last error, recovered from or not.
    pub last_error: Option<String>,
    /// The camera's last reported health.
    pub health: Option<CameraHealth>,
    /// Free bytes on the disk holding the session (the camera's card is
    /// in `health`).
    #[serde(default)]
    pub session_free_bytes: Option<u64>,
    /// The engine's own health watch: why it paused before the battery or
    /// the card runs out, while its last reading still says so (the rig's
    /// engine reads the camera's health after every photograph).
    #[serde(default)]
    pub health_alarm: Option<String>,
    /// Bytes one photograph takes on the camera's target, for the health
    /// watch's estimate of how many more fit.
    pub bytes_per_photograph: Option<u64>,
    /// Sides whose photographs are complete.
    pub sides_captured: Vec<Side>,
    /// Each checked side's last side-check verdict, in the order checked.
    #[serde(default)]
    pub side_checks: Vec<SideVerdict>,
}

/// What the daemon's adapter knows beside the rig's own status: the sides
/// whose `SideCaptured` event it has seen, and the bytes one photograph
/// takes on the camera's target.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AdapterFacts {
    /// Sides reported captured, in any order.
    pub sides_captured: Vec<Side>,
    /// Bytes per photograph, if known.
    pub bytes_per_photograph: Option<u64>,
}

impl EngineSnapshot {
    /// The snapshot of the rig's engine, field for field from its own
    /// [`rig::Status`]: the state as it is; photographs to take are the
    /// plan's less those adaptive capture skipped (never fewer than those
    /// taken); the last error is the failure's reason while the run has
    /// failed; the health alarm is the one of the rig's last health
    /// reading; captured sides are listed in [`Side::ALL`]'s order.
    pub fn of_rig(status: &rig::Status, facts: &AdapterFacts) -> EngineSnapshot {
        let last_error = match &status.state {
            RunState::Failed { reason, .. } => Some(reason.clone()),
            _ => status.last_error.clone(),
        };
        let total = status.shots_planned.saturating_sub(status.shots_skipped);
        EngineSnapshot {
            state: status.state.clone(),
            photographs_done: status.shots_done,
            photographs_total: total.max(status.shots_done),
            camera_elapsed_s: status.camera_clock_s,
            camera_remaining_s: status.eta_s,
            side: status.side,
            patch: status.patch,
            pattern: status.stage.clone(),
            bracket: status.bracket.as_ref().map(|b| BracketPosition {
                index: b.index,
                count: b.count,
                shutter: b.shutter.label().to_string(),
            }),
            last_error,
            health: status.health,
            session_free_bytes: status.session_free_bytes,
            health_alarm: status
                .health_reading
                .as_ref()
                .and_then(|r| r.alarm.as_ref())
                .map(|a| a.to_string()),
            bytes_per_photograph: facts.bytes_per_photograph,
            sides_captured: Side::ALL
                .iter()
                .copied()
                .filter(|s| facts.sides_captured.contains(s))
                .collect(),
            side_checks: status.side_checks.iter().map(SideVerdict::of).collect(),
        }
    }
}

/// The side check's verdict on one side: whether the light came from the
/// side the operator confirmed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SideVerdict {
    /// The side confirmed.
    pub side: Side,
    /// Whether the side was accepted.
    pub accepted: bool,
    /// The verdict in words: the apparent side and scores, or the reason
    /// for the refusal.
    pub detail: String,
}

impl SideVerdict {
    /// The verdict of the rig's side check.
    pub fn of(check: &rig::SideCheck) -> SideVerdict {
        let scores: Vec<String> = check
            .scores
            .iter()
            .map(|(s, v)| format!("{} {v:.2}", s.name()))
            .collect();
        let detail = match (&check.refusal, check.apparent) {
            (Some(reason), _) => reason.clone(),
            (None, Some(apparent)) => format!(
                "the light comes from the {} side (agreement: {})",
                apparent.name(),
                scores.join(", ")
            ),
            (None, None) => "the light comes from the monitor (judged by the light alone)".into(),
        };
        SideVerdict {
            side: check.expected,
            accepted: check.accepted(),
            detail,
        }
    }

    /// `accepted: ...` or `refused: ...`.
    pub fn describe(&self) -> String {
        let word = if self.accepted { "accepted" } else { "refused" };
        format!("{word}: {}", self.detail)
    }
}

/// Where a photograph stands in its stage's exposure bracket.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BracketPosition {
    /// Position in the bracket, 0 = the first (shortest) exposure.
    pub index: usize,
    /// Exposures in the bracket.
    pub count: usize,
    /// The shutter speed's label, e.g. `1/125`.
    pub shutter: String,
}

impl BracketPosition {
    /// `2/4 at 1/125`: the photograph counted from 1, and its shutter speed.
    pub fn describe(&self) -> String {
        format!("{}/{} at {}", self.index + 1, self.count, self.shutter)
    }
}

/// Something the engine reports once.
#[derive(Clone, Debug, PartialEq)]
pub enum EngineEvent {
    /// Every photograph of this side is on disk: its workers may start.
    SideCaptured(Side),
}

/// Where a session's files are, as the workers need them.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionPaths {
    /// The session directory (journal, photographs).
    pub session: PathBuf,
    /// The dataset directory the merge writes and the fit reads
    /// (`dataset.toml` and one EXR per side, patch and pattern).
    pub dataset: PathBuf,
    /// The configuration file the session was opened with.
    pub config: PathBuf,
}

/// Why an engine did not carry out a command.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    /// The run's state does not allow the command (the rig's state
    /// machine says why and what to do instead).
    #[error(transparent)]
    Refused(#[from] rig::Refusal),
    /// This daemon's engine has run its capture already.
    #[error(
        "start refused: this daemon has run its capture already (state {state}); \
         restart rigd on the session to resume it"
    )]
    AlreadyRan {
        /// The run's state now.
        state: &'static str,
    },
    /// The engine's thread cannot be started.
    #[error("cannot start the engine thread: {0}")]
    Thread(#[source] std::io::Error),
    /// The rig's test photograph refused the monitor move.
    #[error("test photograph: {reason}")]
    TestPhotograph {
        /// The side check's reason.
        reason: String,
    },
    /// The test photograph gave no verdict in time.
    #[error("no verdict from the test photograph within {timeout:?}; see `rigctl logs`")]
    NoVerdict {
        /// How long the engine waited.
        timeout: std::time::Duration,
    },
    /// Only the simulated lab's monitor can be moved by a command.
    #[error("this rig has real hardware: move the monitor to the {side} side by hand")]
    RealHardware {
        /// Where the monitor was to go.
        side: Side,
    },
}

/// A capture engine running on its own thread, seen through its handle.
///
/// Every method returns promptly except [`CaptureEngine::confirm_side`],
/// which may take a test photograph; the daemon calls it off its event loop.
pub trait CaptureEngine: Send + Sync {
    /// Begins (or, after a restart, resumes) the capture.
    fn start(&self) -> Result<(), CommandError>;
    /// Pauses after the current photograph.
    fn pause(&self) -> Result<(), CommandError>;
    /// Resumes a paused capture.
    fn resume(&self) -> Result<(), CommandError>;
    /// Stops for good; photographs taken stay on disk.
    fn abort(&self) -> Result<(), CommandError>;
    /// The operator says the monitor stands at `side`; the engine checks
    /// from a test photograph that the light comes from there, and refuses
    /// with a message for the operator when it does not.
    fn confirm_side(&self, side: Side) -> Result<(), CommandError>;
    /// Finishes the current photograph, then stops leaving the session
    /// resumable (SIGTERM).
    fn shutdown(&self);
    /// The current snapshot.
    fn snapshot(&self) -> EngineSnapshot;
    /// The next event, if one is waiting.
    fn next_event(&self) -> Option<EngineEvent>;
    /// The session's paths.
    fn paths(&self) -> SessionPaths;
    /// The camera health thresholds the capture runs with (the rig
    /// configuration's `[camera]` ones): the daemon's watch uses them too.
    fn health_thresholds(&self) -> crate::health::HealthThresholds;
    /// Simulated lab only: the simulated operator's hands move the monitor
    /// to `side` (what a person does before `confirm-side` on a real rig).
    fn sim_move_monitor(&self, side: Side) -> Result<(), CommandError> {
        Err(CommandError::RealHardware { side })
    }
}
