//! The rig's capture engine: from a configuration to a complete,
//! trustworthy dataset, on real or simulated hardware.
//!
//! - [`config`]: [`RigConfig::load`] reads the TOML configuration; every
//!   error names the file, the field and the reason.
//! - [`plan`]: the [`Plan`] of a configuration (calibration, black image,
//!   patches x patterns x bracket), with its estimated camera time and disk
//!   space; [`Plan::check_disk`] refuses a plan the disk cannot hold.
//! - [`curve`]: the camera's response curve calibrated by the plan when
//!   the body shoots JPEG and no curve is configured.
//! - [`calibration`]: the monitor's measured response and its inverse,
//!   through which every pattern picture is drawn.
//! - [`backends`]: the registry from configuration names (`sim`, later
//!   `gphoto2`, `x11`) to devices.
//! - [`x11_backend`]: the `x11` display (the pattern window of
//!   `display_x11`), and the X framebuffer as the simulated camera's screen.
//! - `photodiode` (private): `[photodiode]` wraps every display so that a pattern
//!   counts as shown once the photodiode confirms it (lag measured once).
//! - [`supervise`]: camera calls with deadlines that exceed the backend's own
//!   retry budget, on a worker that is interrupted, stopped and replaced
//!   when it hangs or dies (never two sessions on the camera at once).
//! - `recovery` (private): the recovery ladder.
//! - [`journal`]: the crash-safe journal and atomic photograph storage.
//! - [`session`]: a session directory, opened or resumed.
//! - [`side_check`]: the rule that judges, from test photographs, whether
//!   the light comes from the side the operator confirmed ([`SideCheck`]).
//! - [`run_state`]: the run's state machine ([`RunState`]) and the
//!   commands each state allows.
//! - [`engine`]: the [`Engine`] that captures a session, steered through
//!   its [`Control`] handle (pause, resume, abort, confirm_side, status,
//!   events).
//! - `merge` (private): [`merge_side`] turns a captured side into hemi's dataset
//!   layout (HDR merge by the `hdr` crate, net of black, in units of the
//!   calibrated white).
//!
//! The private modules (`merge`, `operator`, `photodiode`, `recovery`,
//! `stored`, `build_context`) are the engine's own; what of them is API is
//! re-exported here or from [`engine`] and [`backends`].
//!
//! ```no_run
//! use rig::{RigConfig, Session, Engine};
//! let cfg = RigConfig::load(std::path::Path::new("config/rig.sim.toml")).unwrap();
//! let session = Session::open(std::path::Path::new("/tmp/scan"), &cfg).unwrap();
//! let devices = rig::backends::build(&cfg).unwrap();
//! let mut engine = Engine::new(session, devices, true);
//! let control = engine.control();
//! let outcome = engine.run().unwrap();
//! println!("{outcome:?}, {:?}", control.status());
//! ```
//!
//! Architecture invariant: the engine talks to devices only through the
//! `devices` traits; which backend runs is decided by configuration, never
//! by `cfg(test)`. The engine never merges or fits on its own: merging is
//! the `hdr` crate's, fitting the `fit` crate's.
#![deny(missing_docs)]
// Per-channel colour arithmetic reads best with an explicit channel index.
#![allow(clippy::needless_range_loop)]

pub mod backends;
mod build_context;
pub use ::calibration;
pub mod config;
pub mod curve;
pub mod engine;
#[cfg(feature = "gphoto2")]
pub mod gphoto2_backend;
pub mod journal;
#[cfg(feature = "sim")]
pub mod lab_model;
mod merge;
mod operator;
mod photodiode;
pub mod plan;
mod recovery;
pub mod run_state;
pub mod session;
pub mod side_check;
mod stored;
pub mod supervise;
#[cfg(feature = "x11")]
pub mod x11_backend;

pub use config::{ConfigError, RigConfig};
pub use engine::{
    BracketShot, Control, Engine, EngineEvent, HealthAlarm, HealthReading, Outcome, Status,
};
pub use merge::{merge_side, MergeError};
pub use plan::{Estimate, Plan};
pub use run_state::{Command, OperatorRequest, Refusal, RunState, RESUME_HINT};
pub use session::Session;
pub use side_check::SideCheck;
pub use stored::StoredPhotos;

/// Every shutter speed a plan may photograph with (full and calibration
/// brackets), shortest first.
pub fn config_speeds(plan: &Plan) -> Vec<hemi::ShutterSpeed> {
    let mut v: Vec<_> = plan
        .bracket
        .iter()
        .chain(&plan.calibration_bracket)
        .copied()
        .collect();
    v.sort();
    v.dedup();
    v
}
