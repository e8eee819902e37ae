//! The merge: a bracket of shots to one linear radiance image with a
//! per-pixel relative variance, using noise-aware weights (or the classic hat).
//!
//! For shot `i` with effective exposure `τ_i` and linear sample `y_i` (a
//! fraction of full scale), each unsaturated sample estimates the radiance
//! `x_i = y_i / τ_i`. With the noise-aware weights the merge is the
//! inverse-variance mean, `w_i = τ_i^2 / Var[y_i]`, where `Var[y_i]` is photon
//! plus read plus quantisation noise ([`crate::SensorNoise`]) evaluated at the
//! *predicted* signal `X τ_i` of the current estimate rather than the measured
//! one, which would favour samples that came out low (Granados et al. 2010,
//! Hanji et al. 2020). Its variance is `1 / Σ w_i`. The hat weights
//! (Debevec & Malik) are kept for comparison; their variance follows from the
//! same noise model.
//!
//! Radiance unit: fraction of full scale per second at the ISO and aperture
//! of the first shot given (the reference); shots at other ISO or aperture
//! are scaled to it.
//!
//! Pixels with no usable sample get a documented bound and a flag (see
//! [`Confidence`]); nothing non-finite is ever produced.
//!
//! Memory: the shots are read in place as their native samples (through
//! per-level tables for 8-bit input); blocks of rows are merged in parallel
//! straight into the output, which (17 bytes per pixel) is the only large
//! allocation. The result does not depend on the thread count.

use crate::error::{Error, Result};
pub use crate::options::{MergeOptions, Weighting};
use crate::prepared::{prepare, Prepared, Sample, State};
use crate::ratio::{self, ExposureDecision, ShotEstimate};
use crate::response::ResponseCurve;
use crate::shot::{Exposure, Shot};
use hemi::image::ExrPrecision;
use hemi::RgbImage;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Relative variance written for a pixel saturated in every shot: its value
/// is a lower bound (the saturation level over the shortest exposure).
pub const RELVAR_SATURATED: f32 = 1.0e6;
/// Relative variance written for a pixel below the noise floor in every
/// shot: its value is the clamped estimate, within `[0, floor / τ_max]`.
pub const RELVAR_DARK: f32 = 1.0e8;
/// Largest relative variance of a measured pixel (SNR 0.01); larger values
/// are clamped so that they never collide with the two flags above.
pub const RELVAR_MEASURED_MAX: f32 = 1.0e4;

/// Rows merged by one parallel task of [`merge_bracket`]: small enough that
/// two cores share out even a small image, large enough that the task
/// overhead is negligible.
const ROW_BLOCK: usize = 16;

/// Per-pixel confidence of a merge.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Confidence {
    /// At least one shot measured the pixel.
    Measured = 0,
    /// No shot saw any channel above the noise floor; the value is in
    /// `[0, floor / τ_max]` and its `relvar` is [`RELVAR_DARK`].
    Dark = 1,
    /// Some channel was saturated in every shot; that channel holds the
    /// lower bound `y_sat / τ_min` and `relvar` is [`RELVAR_SATURATED`].
    Saturated = 2,
}

/// What happened to one shot in a merge.
#[derive(Clone, Debug, PartialEq)]
pub struct ShotReport {
    /// The shot's file.
    pub path: PathBuf,
    /// Time from metadata or the caller (nominal).
    pub nominal_seconds: f64,
    /// Time used after ratio estimation.
    pub seconds: f64,
    /// `log2(seconds / nominal_seconds)`.
    pub correction_stops: f64,
    /// The measured correction, its uncertainty and the decision taken.
    pub estimate: ShotEstimate,
}

/// Summary of a merge.
#[derive(Clone, Debug, PartialEq)]
pub struct MergeReport {
    /// One entry per shot, in the order given.
    pub shots: Vec<ShotReport>,
    /// Id of the response curve used (`None` for linear input).
    pub curve_id: Option<String>,
    /// Whose noise the variances state: `measured` (the curve carries its
    /// camera's 8-bit noise), `sensor model` otherwise.
    pub noise_model: &'static str,
    /// The factor by which an 8-bit merge's variances were raised to the
    /// scatter its own samples show (1 when they show no more than stated;
    /// always 1 for linear input).
    pub noise_scale: f64,
    /// Weights used.
    pub weighting: Weighting,
    /// Pixels flagged [`Confidence::Saturated`].
    pub n_saturated: usize,
    /// Pixels flagged [`Confidence::Dark`].
    pub n_dark: usize,
}

/// A merged bracket.
#[derive(Clone, Debug, PartialEq)]
pub struct Merged {
    /// Linear radiance with `relvar` and `hdr.*` metadata.
    pub image: RgbImage,
    /// Per-pixel confidence, row-major.
    pub confidence: Vec<Confidence>,
    /// What was done.
    pub report: MergeReport,
}

impl Merged {
    /// Writes the EXR (float32 unless `precision` says half). Returns the
    /// number of values above the half range (clamped, with a warning, when
    /// writing half).
    pub fn write_exr(&self, path: &Path, precision: ExrPrecision) -> Result<usize> {
        let over = self.image.count_above_half_max();
        if precision == ExrPrecision::F16 && over > 0 {
            tracing::warn!(
                path = %path.display(),
                values = over,
                "values exceed the half-float maximum 65504 and are clamped; write float32 to keep them"
            );
        }
        self.image.write_exr(path, precision)?;
        Ok(over)
    }

    /// Writes the confidence as a PNG: black measured, blue dark, red saturated.
    pub fn write_confidence_png(&self, path: &Path) -> Result<()> {
        let img =
            image::RgbImage::from_fn(self.image.width as u32, self.image.height as u32, |x, y| {
                match self.confidence[y as usize * self.image.width + x as usize] {
                    Confidence::Measured => image::Rgb([0, 0, 0]),
                    Confidence::Dark => image::Rgb([40, 60, 255]),
                    Confidence::Saturated => image::Rgb([255, 40, 40]),
                }
            });
        img.save(path)
            .map_err(|e| Error::bad_shot(path, format!("writing PNG: {e}")))
    }
}

/// Merges a bracket (any order, any number of shots, same size and
/// encoding). 8-bit shots need `curve`.
pub fn merge_bracket(
    shots: &[Shot],
    curve: Option<&ResponseCurve>,
    options: &MergeOptions,
) -> Result<Merged> {
    let mut prepared = prepare(shots, curve, options)?;
    let nominal: Vec<f64> = prepared.iter().map(|p| p.tau).collect();
    let estimates = correct_exposures(&mut prepared, shots, curve, options);
    let (width, height) = (shots[0].width, shots[0].height);
    let tau_min = prepared.iter().map(|p| p.tau).fold(f64::INFINITY, f64::min);
    let tau_max = prepared.iter().map(|p| p.tau).fold(0.0, f64::max);
    let floor_radiance = prepared
        .iter()
        .map(|p| p.floor / p.tau)
        .fold(f64::INFINITY, f64::min);
    let mut pixels = merge_pixels(&prepared, width, height, options.weighting, floor_radiance);
    let noise_scale = state_the_scatter(&mut pixels);
    let report = MergeReport {
        shots: shot_reports(shots, &prepared, &nominal, &estimates),
        curve_id: curve
            .filter(|_| !prepared[0].data8.is_empty())
            .map(|c| c.id.clone()),
        noise_model: match curve.and_then(|c| c.noise.as_ref()) {
            Some(_) if !prepared[0].data8.is_empty() => "measured",
            _ => "sensor model",
        },
        noise_scale,
        weighting: options.weighting,
        n_saturated: pixels.n_saturated,
        n_dark: pixels.n_dark,
    };
    log_exposures(&report);
    // Built around the merged buffers: `RgbImage::new` would allocate (and
    // zero) a second full-size pixel array only to drop it.
    let mut image = RgbImage {
        width,
        height,
        data: pixels.data,
        relvar: Some(pixels.relvar),
        meta: Default::default(),
    };
    write_metadata(
        &mut image.meta,
        &report,
        &shots[0].exposure,
        floor_radiance,
        (tau_min, tau_max),
    );
    Ok(Merged {
        image,
        confidence: pixels.confidence,
        report,
    })
}

/// Measures the true exposure ratios when asked to (and there is more than
/// one shot) and applies the accepted corrections to the shots' effective
/// exposures; returns each shot's estimate and decision.
fn correct_exposures(
    prepared: &mut [Prepared],
    shots: &[Shot],
    curve: Option<&ResponseCurve>,
    options: &MergeOptions,
) -> Vec<ShotEstimate> {
    let mut estimates = vec![
        ShotEstimate {
            measured_stops: 0.0,
            sigma_stops: f64::INFINITY,
            decision: ExposureDecision::NotEstimated,
        };
        prepared.len()
    ];
    if options.estimate_ratios && prepared.len() > 1 {
        let remove_trend =
            curve.is_some_and(|c| !c.exponent_pinned) && !prepared[0].data8.is_empty();
        estimates =
            ratio::estimate_exposures(prepared, (shots[0].width, shots[0].height), remove_trend);
        for (p, e) in prepared.iter_mut().zip(&estimates) {
            p.set_tau(p.tau * e.applied_stops().exp2());
        }
    }
    estimates
}

/// The merged pixels of a bracket with their flags counted.
struct MergedPixels {
    data: Vec<[f32; 3]>,
    relvar: Vec<f32>,
    confidence: Vec<Confidence>,
    n_saturated: usize,
    n_dark: usize,
    /// The consistency of the pixels measured by two samples.
    pair_chi2: Chi2Histogram,
}

/// Merges every pixel of the prepared shots: radiance, relative variance
/// and confidence, counting saturated and dark pixels.
fn merge_pixels(
    prepared: &[Prepared],
    width: usize,
    height: usize,
    weighting: Weighting,
    floor_radiance: f64,
) -> MergedPixels {
    let n = width * height;
    let mut data = vec![[0f32; 3]; n];
    let mut relvar = vec![0f32; n];
    let mut confidence = vec![Confidence::Measured; n];
    // Row blocks: each task merges `ROW_BLOCK` whole rows straight from the
    // shots' native samples into its slice of the output, counting its
    // flags on the way; no per-shot float copy of the bracket is ever made.
    let block = width.max(1) * ROW_BLOCK;
    // The consistency of the stated noise is judged for 8-bit input only
    // (linear input's noise is the sensor model's).
    let eight_bit = !prepared[0].data8.is_empty();
    // Per task: its counts and histogram, and the decoded samples of the
    // pixel at hand, reused from pixel to pixel.
    let task = || {
        (
            0usize,
            0usize,
            Chi2Histogram::new(eight_bit),
            Vec::with_capacity(prepared.len()),
        )
    };
    let (n_saturated, n_dark, pair_chi2, _) = data
        .par_chunks_mut(block)
        .zip(relvar.par_chunks_mut(block))
        .zip(confidence.par_chunks_mut(block))
        .enumerate()
        .fold(
            task,
            |(mut sat, mut dark, mut histogram, mut scratch), (b, ((d, v), k))| {
                let mut chi2 = [0f32; 3];
                for x in 0..d.len() {
                    let (value, rv, conf) = merge_pixel(
                        prepared,
                        b * block + x,
                        weighting,
                        floor_radiance,
                        &mut scratch,
                        &mut chi2,
                    );
                    d[x] = value;
                    v[x] = rv;
                    k[x] = conf;
                    match conf {
                        Confidence::Saturated => sat += 1,
                        Confidence::Dark => dark += 1,
                        Confidence::Measured => histogram.add(&chi2),
                    }
                }
                (sat, dark, histogram, scratch)
            },
        )
        .reduce(task, |a, b| (a.0 + b.0, a.1 + b.1, a.2.merged(b.2), a.3));
    MergedPixels {
        data,
        relvar,
        confidence,
        n_saturated,
        n_dark,
        pair_chi2,
    }
}

/// Low end of [`Chi2Histogram`]: its bins are the top 16 bits of a
/// positive f32 (128 per octave, 0.5 % wide), from 2^-40 to 2^40.
const CHI2_LOW: f32 = 9.094_947e-13;
const CHI2_HIGH: f32 = 1.099_511_6e12;
/// Median of χ² with one degree of freedom.
const CHI2_1_MEDIAN: f64 = 0.454_936_4;
/// Fewest pixel channels measured by two or more samples for the noise's
/// consistency to be judged.
const MIN_PAIRS_FOR_SCALE: u64 = 200;

/// Histogram of `χ² = (x₁ - x₂)² / (v₁ + v₂)` of the first two samples of
/// the channels measured by two or more: one degree of freedom each, so
/// its median is 0.455 when the stated variances are right.
pub(crate) struct Chi2Histogram {
    counts: Vec<u64>,
}

impl Chi2Histogram {
    /// An empty histogram; a disabled one counts nothing (and holds no
    /// bins).
    fn new(enabled: bool) -> Chi2Histogram {
        let bins = (Chi2Histogram::key(CHI2_HIGH) - Chi2Histogram::key(CHI2_LOW)) as usize + 1;
        Chi2Histogram {
            counts: if enabled { vec![0; bins] } else { Vec::new() },
        }
    }

    /// The ordered bin key of a positive finite value: a float's bits
    /// order like its value, and the top 16 hold the exponent and 7
    /// bits of mantissa.
    fn key(v: f32) -> u32 {
        v.to_bits() >> 16
    }

    fn add(&mut self, chi2: &[f32; 3]) {
        let Some(last) = self.counts.len().checked_sub(1) else {
            return;
        };
        let low = Chi2Histogram::key(CHI2_LOW);
        for &v in chi2 {
            if !(v >= 0.0 && v.is_finite()) {
                continue;
            }
            let bin = (Chi2Histogram::key(v.clamp(CHI2_LOW, CHI2_HIGH)) - low) as usize;
            self.counts[bin.min(last)] += 1;
        }
    }

    fn merged(mut self, other: Chi2Histogram) -> Chi2Histogram {
        if self.counts.is_empty() {
            return other;
        }
        for (a, b) in self.counts.iter_mut().zip(other.counts) {
            *a += b;
        }
        self
    }

    /// How much larger the scatter of two-sample pixels is than their
    /// stated variances say (median χ² over its expected median); `None`
    /// with too few such pixels.
    pub(crate) fn excess(&self) -> Option<f64> {
        let total: u64 = self.counts.iter().sum();
        if total < MIN_PAIRS_FOR_SCALE {
            return None;
        }
        let mut seen = 0;
        for (bin, &n) in self.counts.iter().enumerate() {
            seen += n;
            if 2 * seen >= total {
                // The middle of the bin.
                let key = bin as u32 + Chi2Histogram::key(CHI2_LOW);
                let middle = f32::from_bits((key << 16) | 0x8000);
                return Some(middle as f64 / CHI2_1_MEDIAN);
            }
        }
        None
    }
}

/// Raises the variances of an 8-bit merge to the scatter of its own
/// samples: two shots' samples of one pixel have `χ² = (x₁ - x₂)² / (v₁ +
/// v₂)` with median 0.455 when the stated noise is right, and a JPEG's
/// encoding error grows with the picture's detail, which no per-camera
/// model foresees. Never lowers them (what the model states is the least
/// noise there is); linear input, whose sensor model is the noise, is left
/// alone. Returns the factor applied.
fn state_the_scatter(pixels: &mut MergedPixels) -> f64 {
    // A linear merge's histogram is disabled: no excess.
    let scale = match pixels.pair_chi2.excess() {
        Some(k) if k > 1.0 => k,
        _ => return 1.0,
    };
    pixels
        .relvar
        .par_iter_mut()
        .zip(pixels.confidence.par_iter())
        .filter(|(_, c)| **c == Confidence::Measured)
        .for_each(|(rv, _)| *rv = (*rv as f64 * scale).min(RELVAR_MEASURED_MAX as f64) as f32);
    tracing::debug!(scale, "8-bit variances raised to the samples' scatter");
    scale
}

/// Per shot, the nominal and the used exposure time, the correction
/// between them and the estimate behind it.
fn shot_reports(
    shots: &[Shot],
    prepared: &[Prepared],
    nominal: &[f64],
    estimates: &[ShotEstimate],
) -> Vec<ShotReport> {
    shots
        .iter()
        .zip(prepared.iter().zip(nominal).zip(estimates))
        .map(|(s, ((p, nom), e))| {
            let scale = p.tau / nom;
            ShotReport {
                path: s.path.clone(),
                nominal_seconds: s.exposure.seconds,
                seconds: s.exposure.seconds * scale,
                correction_stops: scale.log2(),
                estimate: *e,
            }
        })
        .collect()
}

/// Logs each shot's exposure: nominal and used time, the measured
/// correction, its uncertainty and the decision taken.
fn log_exposures(report: &MergeReport) {
    for r in &report.shots {
        tracing::info!(
            shot = %r.path.display(),
            nominal_s = r.nominal_seconds,
            used_s = r.seconds,
            correction_stops = format!("{:+.4}", r.correction_stops),
            measured_stops = format!("{:+.4}", r.estimate.measured_stops),
            sigma_stops = format!("{:.4}", r.estimate.sigma_stops),
            decision = r.estimate.decision.name(),
            "exposure"
        );
    }
}

/// Writes the `hdr.*` metadata of a merge: the shots and their exposure
/// corrections with the evidence, the curve and weights, the radiance unit
/// (from the `reference` shot), the meaning of `relvar` and its flags, the
/// flag counts, the dark bound and the range of effective exposures.
fn write_metadata(
    m: &mut BTreeMap<String, String>,
    report: &MergeReport,
    reference: &Exposure,
    floor_radiance: f64,
    (tau_min, tau_max): (f64, f64),
) {
    let name = |p: &Path| {
        p.file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    m.insert(
        "hdr.shots".into(),
        report
            .shots
            .iter()
            .map(|r| format!("{}@{:.9}s", ascii(&name(&r.path)), r.nominal_seconds))
            .collect::<Vec<_>>()
            .join(","),
    );
    m.insert(
        "hdr.exposure_corrections_stops".into(),
        report
            .shots
            .iter()
            .map(|r| format!("{:+.5}", r.correction_stops))
            .collect::<Vec<_>>()
            .join(","),
    );
    // The evidence behind each correction: decision, measured correction
    // and its standard error (stops).
    m.insert(
        "hdr.exposure_decision".into(),
        report
            .shots
            .iter()
            .map(|r| r.estimate.describe())
            .collect::<Vec<_>>()
            .join(","),
    );
    m.insert(
        "hdr.curve".into(),
        report.curve_id.clone().unwrap_or_else(|| "linear".into()),
    );
    m.insert("hdr.weighting".into(), report.weighting.name().into());
    m.insert("hdr.noise".into(), report.noise_model.into());
    m.insert(
        "hdr.noise_scale".into(),
        format!("{:.4}", report.noise_scale),
    );
    m.insert(
        "hdr.unit".into(),
        format!(
            "full-scale fraction per second at ISO {} f/{}",
            reference.iso.map(|i| i.to_string()).unwrap_or("?".into()),
            reference
                .aperture
                .map(|a| a.to_string())
                .unwrap_or("?".into())
        ),
    );
    m.insert(
        "hdr.relvar".into(),
        "variance of the channel mean over its square".into(),
    );
    m.insert(
        "hdr.relvar_saturated".into(),
        format!("{RELVAR_SATURATED:e}"),
    );
    m.insert("hdr.relvar_dark".into(), format!("{RELVAR_DARK:e}"));
    m.insert("hdr.n_saturated".into(), report.n_saturated.to_string());
    m.insert("hdr.n_dark".into(), report.n_dark.to_string());
    m.insert(
        "hdr.dark_upper_bound".into(),
        format!("{:e}", floor_radiance),
    );
    m.insert(
        "hdr.tau_range_s".into(),
        format!("{tau_min:e}..{tau_max:e}"),
    );
}

fn ascii(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_ascii() && c != ',' { c } else { '_' })
        .collect()
}

/// A channel's refined estimate: radiance, its variance, and the χ² of its
/// first two samples (negative with fewer).
struct Refined {
    x: f64,
    v: f64,
    chi2: f32,
}

/// Refines the first estimate `x` of channel `c`: variances at the
/// predicted signal; samples the estimate says should be saturated are
/// dropped too (unless the pixel has one sample only), so that noise just
/// below saturation does not bias the bright end low. `None` when no
/// sample is left.
#[inline]
fn refine(
    shots: &[Prepared],
    scratch: &[Sample],
    c: usize,
    x: f64,
    several: bool,
    weighting: Weighting,
) -> Option<Refined> {
    let (mut sw, mut swx, mut sw2v) = (0f64, 0f64, 0f64);
    // The radiance and variance of the first two samples used: their
    // difference measures the consistency of the stated noise whatever the
    // number of samples.
    let mut used = 0usize;
    let mut first = [(0f64, 0f64); 2];
    for (s, &Sample { y, q, state, h, .. }) in shots.iter().zip(scratch.iter()) {
        if state != State::Valid {
            continue;
        }
        let pred = x * s.tau;
        // A sample near the top that the estimate puts at or above it is
        // taken for a clipped one.
        let clipped = pred >= s.y_sat[c] * 1.02 || (y as f64 >= s.y_clip[c] && pred >= s.y_clip[c]);
        if clipped && several {
            continue;
        }
        let var_y = s.variance(c, pred, q);
        if used < 2 {
            first[used] = (y as f64 * s.inv_tau, var_y * s.inv_tau * s.inv_tau);
        }
        used += 1;
        match weighting {
            // Inverse variance: the variance of the mean is 1 / Σw, so only
            // one division per sample is needed.
            Weighting::Noise => {
                let w = s.tau * s.tau / var_y;
                sw += w;
                swx += w * y as f64 * s.inv_tau;
            }
            Weighting::Hat => {
                let w = h as f64;
                sw += w;
                swx += w * y as f64 * s.inv_tau;
                sw2v += w * w * var_y * s.inv_tau * s.inv_tau;
            }
        }
    }
    if sw <= 0.0 {
        return None;
    }
    let (d, vd) = (first[0].0 - first[1].0, first[0].1 + first[1].1);
    let chi2 = if used >= 2 && vd > 0.0 {
        (d * d / vd) as f32
    } else {
        -1.0
    };
    Some(Refined {
        x: swx / sw,
        v: match weighting {
            Weighting::Noise => 1.0 / sw,
            Weighting::Hat => sw2v / (sw * sw),
        },
        chi2,
    })
}

/// Merges one pixel: value, relative variance, confidence.
#[inline]
fn merge_pixel(
    shots: &[Prepared],
    p: usize,
    weighting: Weighting,
    floor_radiance: f64,
    scratch: &mut Vec<Sample>,
    pair_chi2: &mut [f32; 3],
) -> ([f32; 3], f32, Confidence) {
    *pair_chi2 = [-1.0; 3];
    let mut value = [0f32; 3];
    let mut var = [0f64; 3];
    let mut any_saturated_channel = false;
    let mut any_above_floor = false;
    for c in 0..3 {
        // Decode each shot's sample once; the passes below reuse them.
        scratch.clear();
        scratch.extend(shots.iter().map(|s| s.merge_sample(p, c)));
        // First estimate: weights from the measured values.
        // Samples near the top (possibly clipped) count only when no
        // other sample is valid: a clipped sample of a long exposure would
        // otherwise outweigh the short exposure that measures the pixel.
        let (mut sw, mut swx) = (0f64, 0f64);
        let mut n_top = 0;
        let mut top_bound = 0f64;
        let mut n_valid = 0;
        let mut saturated_bound = 0f64;
        for (s, m) in shots.iter().zip(scratch.iter()) {
            match m.state {
                State::Valid => {
                    n_valid += 1;
                    if m.y as f64 > s.floor {
                        any_above_floor = true;
                    }
                    if m.y as f64 >= s.y_clip[c] {
                        n_top += 1;
                        top_bound = top_bound.max(m.y as f64 * s.inv_tau);
                    } else {
                        sw += m.w1;
                        swx += m.wx1;
                    }
                }
                State::Saturated => saturated_bound = saturated_bound.max(s.y_sat[c] / s.tau),
                State::Clipped => {}
            }
        }
        if sw <= 0.0 && n_top > 0 {
            // Every sample lies in the band just below saturation where a
            // JPEG rings a clipped region down (the shortest exposure
            // included): the pixel may be clipped in every shot, so its
            // samples bound it from below and measure nothing.
            any_saturated_channel = true;
            value[c] = saturated_bound.max(top_bound) as f32;
            var[c] = 0.0;
            continue;
        }
        if n_valid == 0 || sw <= 0.0 {
            if saturated_bound > 0.0 {
                any_saturated_channel = true;
                value[c] = saturated_bound as f32;
            } else {
                value[c] = 0.0;
            }
            var[c] = 0.0;
            continue;
        }
        match refine(shots, scratch, c, swx / sw, n_valid > 1, weighting) {
            Some(Refined { x, v, chi2 }) => {
                value[c] = x as f32;
                var[c] = v;
                pair_chi2[c] = chi2;
            }
            None => {
                // Every sample lies where the estimate says the shot is
                // saturated (8-bit levels ringing just below the
                // saturation level): saturated in every shot, a lower
                // bound, not a measurement.
                any_saturated_channel = true;
                let bound = shots.iter().map(|s| s.y_sat[c] / s.tau).fold(0.0, f64::max);
                value[c] = bound as f32;
            }
        }
    }
    if any_saturated_channel {
        return (value, RELVAR_SATURATED, Confidence::Saturated);
    }
    if !any_above_floor {
        for v in &mut value {
            *v = v.clamp(0.0, floor_radiance as f32);
        }
        return (value, RELVAR_DARK, Confidence::Dark);
    }
    let mean = (value[0] as f64 + value[1] as f64 + value[2] as f64) / 3.0;
    let var_mean = (var[0] + var[1] + var[2]) / 9.0;
    let rv = if mean > 0.0 {
        (var_mean / (mean * mean)).min(RELVAR_MEASURED_MAX as f64) as f32
    } else {
        RELVAR_MEASURED_MAX
    };
    let rv = if rv.is_finite() {
        rv
    } else {
        RELVAR_MEASURED_MAX
    };
    for v in &mut value {
        if !v.is_finite() {
            *v = 0.0;
        }
    }
    (value, rv, Confidence::Measured)
}
