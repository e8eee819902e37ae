//! The unattended capture daemon of the re-lighting rig.
//!
//! Lab operators start `rigd` for a capture that can take ten hours and
//! check on it with `rigctl`. The daemon wraps a capture engine and adds
//! what an unattended run needs:
//!
//! - [`engine`]: the [`CaptureEngine`] trait the daemon drives (start,
//!   pause, resume, abort, confirm a monitor move, stop after the current
//!   photograph, snapshots and events), and [`rig_engine::RigEngine`], the
//!   `rig` crate's engine behind it: the capture, and its rehearsal
//!   (`rigd run --dry-run`, the same plan on the simulated devices).
//! - [`daemon`]: the event loop ([`daemon::run`]): the operator flow (after
//!   each side, wait for the monitor to be moved and the move confirmed),
//!   the [`health`] watch that pauses before the camera's battery, card or
//!   shot count runs out, the hand-off of each finished side to its merge
//!   and fit [`workers`], and SIGTERM handling that leaves the session
//!   resumable.
//! - [`control`] and [`protocol`]: the Unix control socket (mode 0600 or
//!   0660, peers checked by their credentials) speaking JSON lines, and the
//!   blocking [`control::Client`] that `rigctl` uses.
//! - [`notify`]: `sd_notify` readiness, watchdog and status for
//!   `Type=notify` units; [`logs`]: tracing to stderr (text or JSON) and a
//!   ring of recent lines for `rigctl logs`.
//! - [`status`]: the [`DaemonStatus`] snapshot and its terminal rendering.
//! - `demo` (with the `sim` feature, on by default): the whole simulated
//!   scan of `rigd demo` in the virtual lab, graded against its ground
//!   truth.
//! - [`web`]: the live dashboard (`rigd run --web`) and the relighting
//!   viewer (`rigd view`), over HTTP on loopback.
//!
//! Architecture invariant: only this crate knows about the control socket,
//! systemd and worker processes. It never takes photographs, merges or fits
//! itself: the engine and the worker programs do.
#![deny(missing_docs)]

pub mod config;
pub mod control;
pub mod daemon;
#[cfg(feature = "sim")]
pub mod demo;
pub mod engine;
pub mod health;
pub mod logs;
pub mod notify;
pub mod protocol;
pub mod rig_engine;
pub mod status;
pub mod steps;
pub mod web;
pub mod workers;

pub use engine::{
    CaptureEngine, CommandError, EngineEvent, EngineSnapshot, OperatorRequest, RunState,
    SessionPaths,
};
pub use protocol::{Request, Response};
pub use status::DaemonStatus;
