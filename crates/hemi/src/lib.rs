//! Shared vocabulary of the hemicube re-lighting rig.
//!
//! Every other crate speaks in these terms, so each concept has exactly one
//! definition here:
//!
//! - [`geometry`]: the four [`Side`]s of the hemicube, each side's
//!   [`MonitorPose`] (where the monitor stands, which way its pixels run), the
//!   camera pose, and the [`PatchGrid`] that divides a monitor into patches.
//! - [`patterns`]: the illumination [`Pattern`]s shown inside a patch, as
//!   polynomials in patch coordinates `(u, v)`, grouped into [`PatternSet`]s.
//! - [`exposure`]: the DSLR's 1/3-stop shutter labels and their true times.
//! - [`image`]: linear RGB float images with an optional per-pixel relative
//!   variance, read from and written to OpenEXR.
//! - [`envmap`]: lat-long HDR environment maps and their projection onto the
//!   monitors' pixels as seen from the object.
//! - [`dataset`]: the on-disk layout of a captured (or rendered) scan.
//! - [`lock`]: one owner per directory (session, dataset, field file), an
//!   advisory lock whose refusal names the holder.
//! - [`limits`]: the size limits every reader checks before it allocates.
//!
//! Architecture invariant: this crate knows nothing about devices, sockets,
//! fitting or merging. It holds definitions and their validation only.
//!
//! ```
//! use hemi::{Hemicube, Side, PatternSet};
//! let cube = Hemicube::default();
//! let back = cube.side(Side::Back).unwrap();
//! assert_eq!(back.grid.n_patches(), 16);
//! assert_eq!(PatternSet::Report9.patterns().len(), 9);
//! ```
#![deny(missing_docs)]

pub mod crt;
pub mod dataset;
pub mod envmap;
pub mod error;
pub mod exposure;
pub mod files;
pub mod geometry;
pub mod image;
pub mod limits;
pub mod lock;
pub mod patterns;
pub mod rng;

pub use dataset::{DatasetManifest, DatasetReader, DatasetWriter, SideEntry};
pub use envmap::EnvMap;
pub use error::{Error, Result};
pub use exposure::{ShutterSpeed, UnknownShutterSpeed};
pub use geometry::{CameraPose, Hemicube, MonitorPose, PatchGrid, PixelRect, Side, SideSetup};
pub use image::RgbImage;
pub use limits::Limits;
pub use patterns::{Monomial, Pattern, PatternSet};
