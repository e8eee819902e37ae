//! The run's state machine: where a capture stands, and which commands each
//! state allows.
//!
//! One definition, owned by the engine: the daemon shows it as it is and
//! forwards every command to [`RunState::permits`], so a command either
//! acts or is refused with the current state and the next step. The states:
//!
//! | state | meaning | allowed |
//! |---|---|---|
//! | `idle` | opened, nothing taken in this run | start |
//! | `running` | taking photographs | pause, abort |
//! | `paused` | paused on request or by the health watch | resume, abort |
//! | `waiting-for-operator` | a monitor move, an aim, a card, a camera check | confirm-side (moves), resume (others), pause, abort |
//! | `stopping` | abort or shutdown asked; the current photograph finishes | none |
//! | `finished` | every side captured | none |
//! | `failed` | stopped on a cause it names, resumable | none (resume the session) |
//! | `aborted` | stopped by the operator; photographs kept | none (resume the session) |
//! | `stopped` | stopped on shutdown (SIGTERM); resumable | none (resume the session) |

use hemi::Side;
use serde::{Deserialize, Serialize};

/// Something only a person (or the simulated lab) can do.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum OperatorRequest {
    /// Put the monitor on `side`.
    MoveMonitor {
        /// Where.
        side: Side,
    },
    /// Aim the camera at the monitor (calibration).
    AimAtMonitor {
        /// The monitor's side.
        side: Side,
    },
    /// Aim the camera at the object again.
    AimAtObject {
        /// The monitor's side.
        side: Side,
    },
    /// The card is full.
    ReplaceCard,
    /// The camera does not recover on its own.
    CheckCamera {
        /// What failed.
        detail: String,
    },
}

impl std::fmt::Display for OperatorRequest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OperatorRequest::MoveMonitor { side } => {
                write!(f, "move the monitor to the {side} side")
            }
            OperatorRequest::AimAtMonitor { side } => {
                write!(
                    f,
                    "aim the camera at the monitor on the {side} side (calibration)"
                )
            }
            OperatorRequest::AimAtObject { side } => {
                write!(
                    f,
                    "aim the camera at the object again (monitor on the {side} side)"
                )
            }
            OperatorRequest::ReplaceCard => write!(f, "free space on the camera's card"),
            OperatorRequest::CheckCamera { detail } => write!(f, "check the camera: {detail}"),
        }
    }
}

/// Where a run stands.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "name", rename_all = "kebab-case")]
pub enum RunState {
    /// Opened, nothing taken in this run yet.
    #[default]
    Idle,
    /// Taking photographs.
    Running,
    /// Paused on request (or by the health watch).
    Paused,
    /// Waiting for a person.
    WaitingForOperator {
        /// What they must do.
        request: OperatorRequest,
    },
    /// Abort or shutdown asked: the photograph under way finishes first.
    Stopping,
    /// Every side captured.
    Finished,
    /// Stopped on a cause the engine could not get past; resumable.
    Failed {
        /// What happened, and where.
        reason: String,
        /// What to do.
        next_step: String,
    },
    /// Stopped by the operator; what was taken stays on disk.
    Aborted,
    /// Stopped on shutdown after a photograph; resumable.
    Stopped,
}

/// A command to a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// Begin (or resume) the capture of an opened session.
    Start,
    /// Pause after the current photograph.
    Pause,
    /// Resume a pause, or go on after the operator did what was asked.
    Resume,
    /// Stop for good; photographs stay on disk.
    Abort,
    /// The monitor stands at `side` now.
    ConfirmSide(Side),
}

impl Command {
    /// The command's name, as `rigctl` spells it.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Start => "start",
            Command::Pause => "pause",
            Command::Resume => "resume",
            Command::Abort => "abort",
            Command::ConfirmSide(_) => "confirm-side",
        }
    }
}

/// A command the current state does not allow.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{command} refused: {reason} (state {state}); {next_step}")]
pub struct Refusal {
    /// The command refused.
    pub command: &'static str,
    /// The state's name.
    pub state: String,
    /// Why.
    pub reason: String,
    /// What to do instead.
    pub next_step: String,
}

/// How to resume a session that stopped, for next steps.
pub const RESUME_HINT: &str = "resume the session by starting the capture on it again (`rig capture` with the same arguments, or `rigd run` on the session, then `rigctl start`)";

impl RunState {
    /// The state's name (`waiting-for-operator`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            RunState::Idle => "idle",
            RunState::Running => "running",
            RunState::Paused => "paused",
            RunState::WaitingForOperator { .. } => "waiting-for-operator",
            RunState::Stopping => "stopping",
            RunState::Finished => "finished",
            RunState::Failed { .. } => "failed",
            RunState::Aborted => "aborted",
            RunState::Stopped => "stopped",
        }
    }

    /// Whether the run has ended (nothing more happens in this process).
    pub fn is_terminal(&self) -> bool {
        matches!(
            self,
            RunState::Finished | RunState::Failed { .. } | RunState::Aborted | RunState::Stopped
        )
    }

    /// Waiting for the monitor to be moved to `side`.
    pub fn awaiting_side(side: Side) -> RunState {
        RunState::WaitingForOperator {
            request: OperatorRequest::MoveMonitor { side },
        }
    }

    /// The side whose monitor move is awaited, if one is.
    pub fn awaited_side(&self) -> Option<Side> {
        match self {
            RunState::WaitingForOperator {
                request: OperatorRequest::MoveMonitor { side },
            } => Some(*side),
            _ => None,
        }
    }

    /// Whether `command` may act now. `pause_pending`: a pause was asked and
    /// the photograph under way has not finished yet.
    pub fn permits(&self, command: Command, pause_pending: bool) -> Result<(), Refusal> {
        let refuse = |reason: String, next_step: String| {
            Err(Refusal {
                command: command.name(),
                state: self.name().to_string(),
                reason,
                next_step,
            })
        };
        match (self, command) {
            (RunState::Idle, Command::Start) => Ok(()),
            (RunState::Idle, _) => refuse(
                "the capture has not started".into(),
                "start it first (`rigctl start`)".into(),
            ),
            (
                RunState::Running | RunState::Paused | RunState::WaitingForOperator { .. },
                Command::Start,
            ) => refuse(
                "the capture is already started".into(),
                "see `rigctl status`".into(),
            ),
            (RunState::Stopping, _) => refuse(
                "the capture is stopping after the photograph under way".into(),
                "wait for it to stop, then resume the session".into(),
            ),
            (RunState::Finished, _) => refuse(
                "every side is captured".into(),
                "nothing left to do for the capture; see the workers in `rigctl status`".into(),
            ),
            (RunState::Failed { reason, next_step }, _) => {
                refuse(format!("the capture stopped: {reason}"), next_step.clone())
            }
            (RunState::Aborted, _) => refuse(
                "the capture was aborted (photographs taken stay on disk)".into(),
                format!("to go on with it, {RESUME_HINT}"),
            ),
            (RunState::Stopped, _) => refuse(
                "the capture stopped on shutdown".into(),
                format!("to go on with it, {RESUME_HINT}"),
            ),
            (_, Command::Abort) => Ok(()),
            (RunState::Running, Command::Pause) if pause_pending => refuse(
                "a pause is already asked for".into(),
                "the capture pauses after the photograph under way".into(),
            ),
            (RunState::Running | RunState::WaitingForOperator { .. }, Command::Pause) => Ok(()),
            (RunState::Paused, Command::Pause) => refuse(
                "the capture is already paused".into(),
                "resume it with `rigctl resume`".into(),
            ),
            (RunState::Paused, Command::Resume) => Ok(()),
            (RunState::Running, Command::Resume) if pause_pending => Ok(()),
            (RunState::Running, Command::Resume) => refuse(
                "the capture is running, not paused".into(),
                "nothing to resume".into(),
            ),
            (RunState::WaitingForOperator { request }, Command::Resume) => match request {
                OperatorRequest::MoveMonitor { side } => refuse(
                    format!("the monitor must be moved to the {side} side first"),
                    format!("move it, then `rigctl confirm-side {side}`"),
                ),
                _ => Ok(()),
            },
            (RunState::WaitingForOperator { request }, Command::ConfirmSide(side)) => match request
            {
                OperatorRequest::MoveMonitor { side: expected } if *expected == side => Ok(()),
                OperatorRequest::MoveMonitor { side: expected } => refuse(
                    format!("the monitor must go to the {expected} side, not {side}"),
                    format!(
                        "move it to the {expected} side, then `rigctl confirm-side {expected}`"
                    ),
                ),
                other => refuse(
                    "no monitor move is awaited".into(),
                    format!("{other}, then `rigctl resume`"),
                ),
            },
            (RunState::Running | RunState::Paused, Command::ConfirmSide(_)) => refuse(
                "no monitor move is awaited".into(),
                "the capture asks for the next move when a side is done".into(),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_states() -> Vec<RunState> {
        vec![
            RunState::Idle,
            RunState::Running,
            RunState::Paused,
            RunState::WaitingForOperator {
                request: OperatorRequest::MoveMonitor { side: Side::Left },
            },
            RunState::WaitingForOperator {
                request: OperatorRequest::ReplaceCard,
            },
            RunState::Stopping,
            RunState::Finished,
            RunState::Failed {
                reason: "camera gone".into(),
                next_step: "check it".into(),
            },
            RunState::Aborted,
            RunState::Stopped,
        ]
    }

    fn commands() -> Vec<Command> {
        vec![
            Command::Start,
            Command::Pause,
            Command::Resume,
            Command::Abort,
            Command::ConfirmSide(Side::Left),
            Command::ConfirmSide(Side::Top),
        ]
    }

    #[test]
    fn the_table_of_allowed_commands() {
        let allowed = |s: &RunState, c: Command| s.permits(c, false).is_ok();
        let mut table = Vec::new();
        for s in all_states() {
            let ok: Vec<&str> = commands()
                .into_iter()
                .filter(|&c| allowed(&s, c))
                .map(|c| match c {
                    Command::ConfirmSide(Side::Left) => "confirm-left",
                    Command::ConfirmSide(_) => "confirm-top",
                    c => c.name(),
                })
                .collect();
            table.push(format!("{}: {}", s.name(), ok.join(",")));
        }
        assert_eq!(
            table,
            [
                "idle: start",
                "running: pause,abort",
                "paused: resume,abort",
                "waiting-for-operator: pause,abort,confirm-left",
                "waiting-for-operator: pause,resume,abort",
                "stopping: ",
                "finished: ",
                "failed: ",
                "aborted: ",
                "stopped: ",
            ]
        );
    }

    #[test]
    fn a_pending_pause_is_not_asked_twice_and_can_be_resumed() {
        let r = RunState::Running.permits(Command::Pause, true).unwrap_err();
        assert!(r.reason.contains("already asked"), "{r}");
        RunState::Running.permits(Command::Resume, true).unwrap();
    }

    #[test]
    fn every_refusal_names_the_state_and_a_next_step() {
        for s in all_states() {
            for c in commands() {
                if let Err(r) = s.permits(c, false) {
                    let text = r.to_string();
                    assert!(text.contains(&format!("(state {})", s.name())), "{text}");
                    assert!(!r.next_step.is_empty(), "{text}");
                    assert!(!text.contains("refused: cannot"), "{text}");
                }
            }
        }
    }

    #[test]
    fn states_round_trip_through_json() {
        for s in all_states() {
            let text = serde_json::to_string(&s).unwrap();
            assert_eq!(
                serde_json::from_str::<RunState>(&text).unwrap(),
                s,
                "{text}"
            );
        }
        let text = serde_json::to_string(&RunState::WaitingForOperator {
            request: OperatorRequest::MoveMonitor { side: Side::Back },
        })
        .unwrap();
        assert!(text.contains("\"name\":\"waiting-for-operator\""), "{text}");
    }
}
