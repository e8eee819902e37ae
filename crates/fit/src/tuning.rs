//! Every constant of the fit that a measurement set, in one place, each with
//! the measurement that set it. [`crate::FitOptions`] defaults and the
//! `fit` command's defaults are these values.
//!
//! The measurements are the benchmarks of docs/fit.md: `vlab_acceptance`
//! (relit error per material class over three maps and 16 turns, camera
//! 48x36 / 96x72 / 192x144) and `speed`. A constant marked "not tuned" is a
//! conventional choice no benchmark moved. `scripts/tuning-sweep.sh`
//! re-measures them on members of the scene family (docs/fit.md, "The
//! constants on the tuning half").

/// Standard deviation added to every reading's noise, in units of the
/// monitor's full white: covers read noise where the merge's `relvar` is
/// small. Not tuned: about the quantisation step of a 16-bit merge.
pub const NOISE_FLOOR: f64 = 1e-5;

/// The selection's false-alarm rate as a one-sided normal quantile: each
/// of its tests rejects a true simpler hypothesis with probability
/// `alpha = 1 - Phi(3) = 0.135 %`. The bands follow from it and the noise
/// statistics, not from a scene (docs/fit.md, "Selection's decision
/// rules"): "nothing" while the least-squares solid reading is at most
/// `z sqrt((G^+)_00) sigma_0` (`sigma_0` the noise of a zero reading), the
/// nested tests at the upper `alpha` quantile of chi-square with `dp`
/// degrees of freedom. Not tuned: the conventional three sigma.
pub const SELECTION_Z: f64 = 3.0;

/// The report's "pixel values differ less than a threshold" for the
/// search's warm start, on the normalised readings (reading / solid
/// reading). Not tuned.
pub const PAPER_THRESHOLD: f64 = 0.02;

/// Selection refines a support only where its error is more than this
/// fraction of its gain over the diffuse model. Measured on the virtual
/// lab (`vlab_acceptance`): lower lets mirror pixels take a diffuse term.
pub const SUPPORT_GAIN: f64 = 0.07;

/// Smallest share of the patch a support must cover for the refinement to
/// keep its polished rectangle regardless of the gain. Measured on the
/// virtual lab: 0.3 lets mirror lobes move, 0.5 leaves diffuse ones short.
pub const REFINE_MIN_AREA: f64 = 0.4;

/// On a ridge, the refinement keeps a compact support's polished rectangle
/// only where its error is at most this share of the closed form's.
/// Measured on the virtual lab (`vlab_acceptance`, report9).
pub const REFINE_GAIN: f64 = 0.9;

/// Most rounds of the refinement (it stops when no one-pixel move helps).
/// Not tuned: a bound no benchmark reached.
pub const REFINE_ROUNDS: u32 = 64;

/// A sheared support replaces the rectangle only where it leaves at most
/// this share of the rectangle's error: where the tilt is the main misfit
/// (a tilted specular lobe), not one part of a smooth diffuse one's.
/// Measured on the virtual lab (`vlab_acceptance`, moments11): without
/// it the shear also takes diffuse and shadowed pixels and relights them
/// 1-2 % worse; at 0.5 every class is at least as good as without shear
/// at 192x144; 0.25 keeps too few.
pub const SHEAR_GAIN: f64 = 0.5;

/// Where a support has settled (see [`SUPPORT_GAIN`]), the diffuse +
/// support model must leave at most this share of its error: a true
/// diffuse + specular pixel, not a fraction of a lobe's shape error.
/// Measured on the virtual lab (`vlab_acceptance`).
pub const TWO_TERM_EXPLAINS: f64 = 0.1;

/// Smallest diffuse share of the diffuse + support model: a diffuse term of
/// a few percent is the rectangle's shape error, and spread over the patch
/// it would carry a sun into a mirror pixel. Measured on the virtual lab.
pub const MIN_DIFFUSE_SHARE: f64 = 0.25;

/// The diffuse shares the diffuse + support model tries (each with the
/// closed form on the remaining moments), beside the share the readings
/// fix where the set identifies the aspect (the one that leaves no
/// covariance). Starts at [`MIN_DIFFUSE_SHARE`]; not tuned beyond that.
pub const DIFFUSE_SHARES: [f64; 6] = [MIN_DIFFUSE_SHARE, 0.35, 0.5, 0.65, 0.8, 0.9];

/// The least diffuse share selection's shrinkage stores
/// (`FitOptions::shrink`): a smaller one would turn almost every support of
/// noise-free readings (whose only noise is the floor) into a two-term
/// entry for a change far below any relit error. A storage floor, not
/// tuned: no other value was tried.
pub const SHRINK_MIN_SHARE: f64 = 0.01;
