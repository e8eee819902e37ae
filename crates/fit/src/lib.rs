//! Reflectance fields per side: fitting, the field file, and relighting.
//!
//! Per camera pixel `p` and light patch `j`, the fit finds a reflection
//! coefficient `R` (RGB) and an axis-aligned rectangular support inside the
//! patch (Peers & Dutré); relighting sums over patches `R` times the
//! environment's mean over the support. How the pieces fit:
//!
//! - [`basis::PatternBasis`]: a pattern set's design matrix on the moment
//!   basis `[1, u, v, u^2, uv, v^2]`, its Gram matrix and pseudo-inverse. The
//!   report's nine patterns have rank 5 (aspect ratio invisible).
//! - [`support::Support`]: a rectangle of patch pixels with its *exact*
//!   discrete moments (closed-form sums of powers over pixel centres).
//! - [`stats::PatchStats`]: per pixel, the readings reduced to sufficient
//!   statistics one photograph at a time (92 bytes per camera pixel).
//! - `methods` (private; its API re-exported here): [`Method::Paper`] (the report's Algorithm 1, 80 moves),
//!   [`Method::Lightstage`] (whole patch) and [`Method::Fast`] (closed-form
//!   moment matching with a canonical rectangle, square in monitor pixels, on the report set's
//!   ridge), plus noise-aware [model selection](FitOptions::select) between
//!   nothing, diffuse, support, diffuse + support and (identifiable sets)
//!   the [`smooth`] weight. Output: [`PixelFit`].
//! - [`field::ReflectanceField`]: a side's fit and its versioned binary file.
//! - [`worker`]: [`fit_side`] / [`fit_side_to_file`] stream a dataset side
//!   from EXR, tile by tile (one patch per tile), resumable after a crash.
//! - [`relight()`]: fields x environment map -> image, through
//!   [`hemi::EnvMap::project_onto`] and per-patch f64 summed-area tables;
//!   [`RelightLayout`] is a field laid out once for many maps.
//! - `synth` (cargo feature `testing`): synthetic scenes (non-rectangular
//!   lobes) for tests and benchmarks; no product build needs them, the
//!   tests and benchmarks of this crate and of the crates above it enable
//!   the feature in their dev-dependencies.
//!
//! Architecture invariant: this crate never touches devices or sockets; it
//! reads datasets and writes fields and images.
//!
//! ```
//! use fit::{basis::PatternBasis, stats::PatchStats, support::{PatchFrame, Support}};
//! use fit::{fit_patch, FitOptions};
//! use hemi::PatternSet;
//! // One camera pixel that sees a 6x4 rectangle of a 32x24 patch.
//! let frame = PatchFrame { w: 32, h: 24 };
//! let truth = Support { x0: 3, x1: 9, y0: 10, y1: 14 };
//! let basis = PatternBasis::new(PatternSet::Moments6);
//! let mu = truth.moments(frame);
//! let mut stats = PatchStats::new(1);
//! for (k, l) in basis.readings(&mu).iter().enumerate() {
//!     stats.add(&basis, k, &[[*l as f32; 3]], None);
//! }
//! let fits = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
//! assert_eq!(fits[0].support, truth);
//! ```
#![deny(missing_docs)]

pub mod basis;
mod error;
pub mod field;
mod methods;
mod moments;
pub mod relight;
pub mod smooth;
pub mod stats;
pub mod support;
#[cfg(any(test, feature = "testing"))]
pub mod synth;
pub mod tuning;
pub mod worker;

pub use error::{Error, Result};
pub use field::{FieldHeader, Histogram, ReflectanceField};
pub use methods::{fit_patch, fit_patch_readings, FitOptions, Method, Model, PixelFit, Step};
pub use moments::Moments;
pub use relight::{relight, RelightLayout};
pub use worker::{fit_side, fit_side_to_file, validate_dataset, FitReport};
