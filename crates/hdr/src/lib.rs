//! Bracketed exposures to linear radiance.
//!
//! The fit is only as good as the radiance it receives, so this crate turns a
//! bracket of photographs of one pattern into one linear HDR image whose every
//! pixel carries its uncertainty. The pieces, in the order a rig uses them:
//!
//! - [`shot`]: a [`Shot`] is one photograph — pixels plus [`Exposure`] (time,
//!   ISO, aperture). [`read_shot`] / [`read_bracket`] read JPEG (EXIF),
//!   camera raws (CR2, CR3, DNG... through `camera_raw`, each 2x2 CFA cell
//!   one RGB sample), or plain 16-bit TIFF/PNG with explicit times. Shutter labels become nominal times
//!   (`1/125` is 2^-7 s, see [`hemi::ShutterSpeed`]).
//! - [`response`]: for 8-bit shots, a [`ResponseCurve`] per channel, recovered
//!   by Debevec–Malik or Robertson ([`ResponseCurve::recover`]) from samples
//!   covering all 256 levels, with unobserved levels filled monotonically.
//!   Saved and loaded as JSON with a curve id, so a rig calibrates once.
//!   8-bit data leave the curve's exponent free (it trades against a trend
//!   of the shutter errors in `ln t`);
//!   [`ResponseCurve::recover_with_linear_reference`] pins it with times
//!   measured from a raw bracket of the same scene.
//! - [`ratio`]: true exposure ratios estimated from the well-exposed overlap
//!   of shots, each correction with its standard error, applied only where
//!   significant and plausible ([`exposure_estimates`],
//!   [`estimate_exposure_times`]).
//! - [`merge`]: [`merge_bracket`] averages the shots in linear radiance with
//!   noise-aware weights (photon + read + quantisation noise of
//!   [`SensorNoise`], evaluated at the predicted signal), or the classic hat
//!   for comparison. Saturated samples get no weight; pixels with no usable
//!   sample get a bound and a [`Confidence`] flag. The result is a
//!   [`hemi::RgbImage`] with a `relvar` channel and `hdr.*` metadata, written
//!   with [`Merged::write_exr`] (float32, or half with an overflow warning).
//!   Shots stay as their native 8- or 16-bit samples; the merge runs over
//!   row blocks in parallel and allocates little beyond its output.
//! - [`plan`]: [`plan_bracket`] picks the fewest shutter speeds that reach a
//!   target SNR over a radiance range measured from a metering shot or the
//!   previous merge ([`RadianceStats`]), and reports the expected SNR per level.
//! - `synth` (cargo feature `testing`): a synthetic camera (known radiance,
//!   S-shaped response, Poisson + Gaussian noise, JPEG or raw) for tests and
//!   benchmarks. No product build needs it; the tests, benchmarks and
//!   examples of this crate and of the crates above it enable the feature
//!   in their dev-dependencies.
//!
//! ```
//! use hdr::{merge_bracket, MergeOptions, Shot, Exposure, Pixels};
//! // Two linear 1-pixel shots, 1/4 s and 1 s, of radiance 0.5 full scale/s.
//! let shot = |t: f64, dn: u16| Shot {
//!     path: format!("{t}s").into(), width: 1, height: 1,
//!     exposure: Exposure::explicit(t),
//!     pixels: Pixels::Linear16 { data: vec![dn; 3], black: 0.0, white: 1000.0 },
//! };
//! let shots = [shot(1.0, 500), shot(0.25, 125)];
//! let opts = MergeOptions { estimate_ratios: false, ..Default::default() };
//! let merged = merge_bracket(&shots, None, &opts).unwrap();
//! assert!((merged.image.data[0][0] - 0.5).abs() < 1e-3);
//! ```
//!
//! Architecture invariant: this crate never touches devices, sockets or
//! simulators; it reads files (or in-memory shots) and writes files.
#![deny(missing_docs)]
// Per-channel, per-level numerics read clearest with explicit indices.
#![allow(clippy::needless_range_loop)]

mod blocks;
pub mod error;
pub mod measured;
pub mod merge;
pub mod noise;
mod options;
pub mod plan;
mod prepared;
pub mod ratio;
mod recover;
pub mod response;
pub mod shot;
#[cfg(any(test, feature = "testing"))]
pub mod synth;
mod tiff_check;

pub use error::{Error, Result};
pub use measured::MeasuredNoise;
pub use merge::{
    merge_bracket, Confidence, MergeOptions, MergeReport, Merged, ShotReport, Weighting,
    RELVAR_DARK, RELVAR_MEASURED_MAX, RELVAR_SATURATED,
};
pub use noise::SensorNoise;
pub use plan::{
    plan_bracket, plan_bracket_with, BracketPlan, PlanOptions, PlannedLevel, RadianceStats,
};
pub use ratio::{
    estimate_exposure_times, exposure_estimates, ExposureDecision, ShotEstimate, ShutterSurvey,
    ShutterTimes, SpeedEstimate, MAX_CORRECTION_STOPS,
};
pub use response::{CalibrateOptions, CurveMethod, ResponseCurve};
pub use shot::{read_bracket, read_shot, Exposure, Pixels, ReadOptions, Shot, TimeSource};
