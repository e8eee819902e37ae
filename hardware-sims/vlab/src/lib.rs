//! The virtual lab: the rig's test bench and its only source of ground truth.
//!
//! No camera or CRT exists where the project is built, so this crate stands
//! in for them, physically honestly:
//!
//! - [`scene`]: a [`Scene`] of BSDFs (a floor with diffuse coloured regions,
//!   a glossy gold box, a near-mirror sphere, a clear glass sphere).
//! - [`transport`]: [`Transport::precompute`] path-traces the scene once for
//!   a [`hemi::Hemicube`] rig; then [`Transport::render`] maps any picture on
//!   any side's monitor to the camera image (linear, in milliseconds), and
//!   [`Transport::ground_truth`] re-lights the scene under an environment map
//!   projected onto the monitors. Per-pixel [`Material`] masks name what each
//!   pixel shows, for per-material error reports.
//! - [`family`]: a randomised family of test scenes (floors plain, coloured
//!   or checkered; two to five objects from diffuse to mirror and glass),
//!   its odd members held out for reporting.
//! - [`envmaps`]: procedural HDR environment maps (sky with sun, studio,
//!   interior).
//! - [`Crt`]: the monitor: 8-bit drive levels to radiance, black level,
//!   edge falloff, and refresh flashes that short exposures catch partly.
//! - [`Dslr`]: the camera: exposure times from the 1/3-stop set, shot and
//!   read noise, full well, 14-bit raw, an S-shaped JPEG response, files with
//!   EXIF. The raw is a DNG written through
//!   `camera_raw`, the reader's own crate.
//! - [`DslrTiming`]: how long a slow DSLR takes per shot, on a
//!   [`devices::VirtualClock`].
//! - [`Lab`] puts transport, CRT and DSLR together: show an
//!   8-bit picture on a side, take a photograph at a clock time.
//! - [`grade`]: relative error of a relit picture against the ground truth
//!   after the one global scale that fits best.
//! - [`faults`]: camera faults on demand (busy, I/O error, hang, disconnect,
//!   card full, stale file, crash) and a memory-card model.
//!
//! A typical test: build a small rig, precompute, show a picture, photograph.
//!
//! ```
//! use vlab::{Scene, Transport, TransportOptions};
//! use hemi::{Hemicube, Side};
//! let mut cube = Hemicube::default().with_monitor_resolution(32, 24);
//! cube.camera.width = 16;
//! cube.camera.height = 12;
//! let opts = TransportOptions { samples: 1, specular_samples: 4, bounce_samples: 1,
//!     cells: [8, 6], progress: false, ..Default::default() };
//! let t = Transport::precompute(&Scene::default_scene(), &cube, &opts).unwrap();
//! let white = t.solid_picture(Side::Top, [1.0; 3]).unwrap();
//! let img = t.render(Side::Top, &white).unwrap();
//! assert!(img.data.iter().any(|p| p[1] > 0.0));
//! ```
#![deny(missing_docs)]
// RGB channel loops `for c in 0..3` read clearer with an index.
#![allow(clippy::needless_range_loop)]

mod crt;
mod dslr;
pub mod envmaps;
mod error;
pub mod family;
pub mod faults;
pub mod grade;
mod lab;
mod rng;
pub mod scene;
mod timing;
pub mod transport;

pub use crt::{Crt, CrtParams};
pub use dslr::{Dslr, DslrParams, Shot};
pub use error::{Error, Result};
pub use faults::{CameraOp, Card, FaultKind, FaultPlan};
pub use lab::{Lab, LabSpec};
pub use rng::Rng;
pub use scene::{Bsdf, Scene, Shape};
pub use timing::DslrTiming;
pub use transport::{Material, Transport, TransportOptions};
