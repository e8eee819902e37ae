//! Camera response curves for 8-bit non-linear shots: recovery by
//! Debevec–Malik or Robertson, monotone filling of unobserved levels, and the
//! curve file a rig writes once per camera set-up.
//!
//! A curve holds, per channel, `g(z) = ln(y)` for each 8-bit level `z`: the
//! log of the linear signal (as a fraction of full scale) that the camera
//! maps to `z`. Each channel is scaled so that `g(255) = 0` (level 255 means
//! full scale); a per-channel scale is all a curve cannot know.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Number of 8-bit levels.
pub const N_LEVELS: usize = 256;
const CHANNELS: [&str; 3] = ["R", "G", "B"];

/// How a response curve was recovered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CurveMethod {
    /// Debevec & Malik 1997: least squares in log space with a smoothness term.
    Debevec,
    /// Robertson, Borman & Stevenson 2003: iterative maximum likelihood.
    Robertson,
    /// Given, not recovered (a known or identity curve).
    Given,
}

impl std::str::FromStr for CurveMethod {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "debevec" => Ok(CurveMethod::Debevec),
            "robertson" => Ok(CurveMethod::Robertson),
            _ => Err(Error::invalid(
                "method",
                format!("`{s}` is not `debevec` or `robertson`"),
            )),
        }
    }
}

/// Settings of [`ResponseCurve::recover`].
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrateOptions {
    /// Recovery method.
    pub method: CurveMethod,
    /// Pixels taken for each level of each channel of each shot, so that the
    /// samples cover the whole 0–255 range rather than a fixed grid.
    pub samples_per_level: usize,
    /// Debevec–Malik smoothness weight (relative to the data term). Strong
    /// (100): with exposures a constant step apart a ripple of the curve
    /// with that period is invisible to the data, and real curves (S-shapes,
    /// toes, shoulders) otherwise come out with ripples of 10-30 %.
    pub smoothness: f64,
    /// Weight of Robertson's smoothness prior (its own scale: the prior is
    /// linearised about a Debevec–Malik curve).
    pub robertson_smoothness: f64,
    /// Robertson iteration limit.
    pub max_iterations: usize,
    /// Curve id; `None` derives one from the method and the values.
    pub id: Option<String>,
    /// Rounds of re-estimating the exposure times from the images and
    /// solving again (0 trusts the nominal times).
    pub refine_rounds: usize,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        CalibrateOptions {
            method: CurveMethod::Debevec,
            samples_per_level: 30,
            smoothness: 100.0,
            robertson_smoothness: 4.0,
            max_iterations: 400,
            id: None,
            refine_rounds: 2,
        }
    }
}

/// A per-channel camera response: log linear signal for each 8-bit level.
#[derive(Clone, Debug, PartialEq)]
pub struct ResponseCurve {
    /// Identifier written into every merge that uses the curve.
    pub id: String,
    /// How it was obtained.
    pub method: CurveMethod,
    /// `g[c][z] = ln(y)`, strictly increasing in `z`, `g[c][255] = 0`.
    pub log_exposure: [Vec<f64>; 3],
    /// How many samples saw each level during recovery (0 = filled in).
    pub observed: [Vec<u32>; 3],
    /// Whether the curve's exponent is known: given curves, and curves
    /// recovered with times measured from a linear bracket. 8-bit data
    /// alone leave it free, so a merge with such a curve does not read a
    /// trend of the measured exposure ratios as shutter errors.
    pub exponent_pinned: bool,
    /// The noise of this camera's 8-bit shots, measured from a repeated
    /// photograph ([`crate::MeasuredNoise`]); without it a merge states
    /// the sensor model's noise plus `jpeg_noise_levels`.
    pub noise: Option<crate::MeasuredNoise>,
}

#[derive(Serialize, Deserialize)]
struct CurveFile {
    format: String,
    version: u32,
    id: String,
    method: CurveMethod,
    /// `ln(y)` per level, per channel.
    channels: std::collections::BTreeMap<String, Vec<f64>>,
    #[serde(default)]
    observed: std::collections::BTreeMap<String, Vec<u32>>,
    /// Whether the exponent was pinned by known times (see
    /// [`ResponseCurve::exponent_pinned`]); absent in older files.
    #[serde(default)]
    exponent_pinned: bool,
    /// Measured noise of the 8-bit shots; absent in older files and in
    /// curves recovered without a repeated photograph.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    noise: Option<crate::MeasuredNoise>,
}

impl ResponseCurve {
    /// A curve from a function `level -> linear value` (same for all
    /// channels), e.g. a known camera response or an identity ramp.
    pub fn from_fn(id: &str, f: impl Fn(u8) -> f64) -> Result<ResponseCurve> {
        let g: Vec<f64> = (0..=255u8).map(|z| f(z).ln()).collect();
        let mut curve = ResponseCurve {
            id: id.into(),
            method: CurveMethod::Given,
            log_exposure: [g.clone(), g.clone(), g],
            observed: [vec![1; N_LEVELS], vec![1; N_LEVELS], vec![1; N_LEVELS]],
            exponent_pinned: true,
            noise: None,
        };
        for c in 0..3 {
            curve.log_exposure[c] = make_monotone(&curve.log_exposure[c], &curve.observed[c])
                .ok_or_else(|| Error::Curve(format!("channel {}: no finite value", CHANNELS[c])))?;
        }
        Ok(curve)
    }

    pub(crate) fn derived_id(&self) -> String {
        // FNV-1a over the rounded values: same data, same id.
        let mut h: u64 = 0xcbf29ce484222325;
        for v in self.log_exposure.iter().flatten() {
            for b in ((v * 1e6).round() as i64).to_le_bytes() {
                h ^= b as u64;
                h = h.wrapping_mul(0x100000001b3);
            }
        }
        let name = match self.method {
            CurveMethod::Debevec => "debevec",
            CurveMethod::Robertson => "robertson",
            CurveMethod::Given => "given",
        };
        format!("{name}-{:08x}", h >> 32)
    }

    /// Linear signal (fraction of full scale) of level `z` in channel `c`.
    pub fn linear(&self, c: usize, z: u8) -> f64 {
        self.log_exposure[c][z as usize].exp()
    }

    /// Per channel, the linear value of every level.
    pub fn linear_tables(&self) -> [[f32; N_LEVELS]; 3] {
        let mut t = [[0f32; N_LEVELS]; 3];
        for (c, row) in t.iter_mut().enumerate() {
            for (z, v) in row.iter_mut().enumerate() {
                *v = self.linear(c, z as u8) as f32;
            }
        }
        t
    }

    /// Per channel, the width in linear units of each level's quantisation
    /// interval (the distance between the midpoints to its neighbours).
    pub fn step_tables(&self) -> [[f32; N_LEVELS]; 3] {
        let mut t = [[0f32; N_LEVELS]; 3];
        for (c, row) in t.iter_mut().enumerate() {
            let y = |z: usize| self.log_exposure[c][z].exp();
            for (z, v) in row.iter_mut().enumerate() {
                let lo = if z == 0 {
                    y(0) - (y(1) - y(0)) / 2.0
                } else {
                    (y(z) + y(z - 1)) / 2.0
                };
                let hi = if z == 255 {
                    y(255) + (y(255) - y(254)) / 2.0
                } else {
                    (y(z) + y(z + 1)) / 2.0
                };
                *v = (hi - lo).max(0.0) as f32;
            }
        }
        t
    }

    /// Writes the curve as JSON (format `hdr-response-curve`, version 1).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut channels = std::collections::BTreeMap::new();
        let mut observed = std::collections::BTreeMap::new();
        for c in 0..3 {
            channels.insert(CHANNELS[c].to_string(), self.log_exposure[c].clone());
            observed.insert(CHANNELS[c].to_string(), self.observed[c].clone());
        }
        let file = CurveFile {
            format: "hdr-response-curve".into(),
            version: 1,
            id: self.id.clone(),
            method: self.method,
            channels,
            observed,
            exponent_pinned: self.exponent_pinned,
            noise: self.noise.clone(),
        };
        let text = serde_json::to_string_pretty(&file).map_err(|e| Error::Curve(e.to_string()))?;
        // A crash leaves the old curve or the new one, never half of one.
        Ok(hemi::files::write_atomically(path, text.as_bytes())?)
    }

    /// Reads a curve written by [`ResponseCurve::save`], checking every value.
    pub fn load(path: &Path) -> Result<ResponseCurve> {
        // A curve is a few kilobytes: bounded before it is read.
        let text = hemi::Limits::from_env().read_text(path)?;
        let file: CurveFile = serde_json::from_str(&text).map_err(|e| {
            Error::bad_field(
                path,
                "json",
                format!("line {}, column {}: {e}", e.line(), e.column()),
            )
        })?;
        if file.format != "hdr-response-curve" {
            return Err(Error::bad_field(
                path,
                "format",
                format!("`{}` is not `hdr-response-curve`", file.format),
            ));
        }
        if file.version != 1 {
            return Err(Error::bad_field(
                path,
                "version",
                format!("{} is not supported (1 is)", file.version),
            ));
        }
        let mut log_exposure: [Vec<f64>; 3] = Default::default();
        let mut observed: [Vec<u32>; 3] = Default::default();
        for c in 0..3 {
            let name = CHANNELS[c];
            let g = file
                .channels
                .get(name)
                .ok_or_else(|| Error::bad_field(path, format!("channels.{name}"), "missing"))?;
            if g.len() != N_LEVELS {
                return Err(Error::bad_field(
                    path,
                    format!("channels.{name}"),
                    format!("{} values, expected 256", g.len()),
                ));
            }
            for z in 0..N_LEVELS {
                if !g[z].is_finite() {
                    return Err(Error::bad_field(
                        path,
                        format!("channels.{name}[{z}]"),
                        "not a finite number",
                    ));
                }
                if z > 0 && g[z] <= g[z - 1] {
                    return Err(Error::bad_field(
                        path,
                        format!("channels.{name}[{z}]"),
                        "curve is not strictly increasing",
                    ));
                }
            }
            log_exposure[c] = g.clone();
            observed[c] = file
                .observed
                .get(name)
                .filter(|o| o.len() == N_LEVELS)
                .cloned()
                .unwrap_or_else(|| vec![1; N_LEVELS]);
        }
        if let Some(noise) = &file.noise {
            noise
                .validate()
                .map_err(|e| Error::bad_field(path, "noise", e.to_string()))?;
        }
        Ok(ResponseCurve {
            id: file.id,
            method: file.method,
            log_exposure,
            observed,
            exponent_pinned: file.exponent_pinned,
            noise: file.noise,
        })
    }

    /// Writes a picture of the curve: linear signal (log scale, 16 stops)
    /// against level, one line per channel.
    pub fn write_plot_png(&self, path: &Path) -> Result<()> {
        let (w, h) = (512u32, 384u32);
        let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
        let stops = 16.0;
        for s in 0..=16 {
            let y = ((s as f64 / stops) * (h - 1) as f64) as u32;
            for x in 0..w {
                img.put_pixel(x, y, image::Rgb([225, 225, 225]));
            }
        }
        let colours = [[220, 40, 40], [30, 160, 30], [40, 60, 220]];
        for c in 0..3 {
            for z in 0..N_LEVELS {
                let x = (z as f64 / 255.0 * (w - 1) as f64) as u32;
                let stop = -self.log_exposure[c][z] / std::f64::consts::LN_2;
                let y = (stop / stops * (h - 1) as f64).clamp(0.0, (h - 1) as f64) as u32;
                for dy in 0..2 {
                    for dx in 0..2 {
                        let (px, py) = ((x + dx).min(w - 1), (y + dy).min(h - 1));
                        img.put_pixel(px, py, image::Rgb(colours[c]));
                    }
                }
            }
        }
        img.save(path)
            .map_err(|e| Error::bad_shot(path, format!("writing PNG: {e}")))
    }
}

/// One solve of all three channels for the given log exposure times.
pub(crate) fn solve_channels(
    planes: &[&[u8]],
    n_pixels: usize,
    per_level: usize,
    log_t: &[f64],
    options: &CalibrateOptions,
    previous: Option<&ResponseCurve>,
) -> Result<ResponseCurve> {
    let order = exposure_order(log_t);
    let results: Vec<Result<(Vec<f64>, Vec<u32>)>> = (0..3usize)
        .map(|c| {
            let samples = select_samples(planes, c, n_pixels, per_level.max(1));
            let z: Vec<Vec<u8>> = samples
                .iter()
                .map(|&p| {
                    let mut sample: Vec<u8> = planes.iter().map(|pl| pl[3 * p + c]).collect();
                    drop_clipped(&mut sample, &order);
                    if let Some(g) = previous.map(|p| &p.log_exposure[c]) {
                        drop_predicted_saturated(&mut sample, &order, g);
                    }
                    sample
                })
                .collect();
            check_determinable(&z, planes.len(), c)?;
            let (g, observed) = match options.method {
                CurveMethod::Debevec => debevec(&z, log_t, options.smoothness),
                _ => robertson(
                    &z,
                    log_t,
                    options.max_iterations,
                    options.robertson_smoothness,
                ),
            };
            let g = make_monotone(&g, &observed).ok_or_else(|| {
                Error::Curve(format!(
                    "channel {}: no usable samples (all shots clipped?)",
                    CHANNELS[c]
                ))
            })?;
            Ok((g, observed))
        })
        .collect();
    let mut log_exposure: [Vec<f64>; 3] = Default::default();
    let mut observed: [Vec<u32>; 3] = Default::default();
    for (c, r) in results.into_iter().enumerate() {
        let (g, o) = r?;
        log_exposure[c] = g;
        observed[c] = o;
    }
    Ok(ResponseCurve {
        id: String::new(),
        method: options.method,
        log_exposure,
        observed,
        exponent_pinned: false,
        noise: None,
    })
}

/// Width (levels) of the ranges in which the self-check counts coverage.
const CHECK_RANGE: usize = 8;
/// Fewest of the 32 ranges of 8 levels that must hold levels seen well
/// exposed in two or more exposures of the same pixels: fewer, and most of
/// the curve would be interpolation (a flat scene gives one cluster of
/// levels per exposure).
const MIN_LINKED_RANGES: usize = 8;

/// The self-check of a bracket before a curve is recovered from it: enough
/// of the level range must be seen well exposed in two or more exposures
/// of the same pixels, since only such samples say anything about the
/// curve (with too little overlap between exposures, or too little range
/// in the scene, there are none or few). A bracket that fails gets an
/// error saying what is missing, not a poor curve.
fn check_determinable(z: &[Vec<u8>], n: usize, c: usize) -> Result<()> {
    // Above black and noise; the bright end is trusted as far as
    // `drop_clipped` left it (shoulders and knees live there).
    let well_exposed = |v: u8| v > CLIP_BOTTOM && v < 255;
    let mut linked_ranges = [false; N_LEVELS / CHECK_RANGE];
    for sample in z {
        let valid: Vec<usize> = (0..n).filter(|&i| well_exposed(sample[i])).collect();
        if valid.len() > 1 {
            for &i in &valid {
                linked_ranges[sample[i] as usize / CHECK_RANGE] = true;
            }
        }
    }
    let n_linked = linked_ranges.iter().filter(|&&l| l).count();
    if n_linked < MIN_LINKED_RANGES {
        return Err(Error::Curve(format!(
            "channel {}: only {n_linked} of {} ranges of {CHECK_RANGE} levels are seen well \
             exposed in two or more exposures of the same pixels (at least \
             {MIN_LINKED_RANGES} are needed): this bracket cannot determine the curve; use a \
             scene with more range of brightness or exposures closer together",
            CHANNELS[c],
            N_LEVELS / CHECK_RANGE
        )));
    }
    Ok(())
}

/// Levels at and above this may be clipped highlights (JPEG rings a
/// saturated region down by a few levels).
const CLIP_TOP: u8 = 230;
/// Levels at and below this may be clipped black (noise, black level).
const CLIP_BOTTOM: u8 = 25;
/// A pixel exposed at least this many times longer must rise by more than
/// [`CLIP_RISE`] levels unless it is clipped.
const CLIP_EXPOSURE_RATIO: f64 = 1.8;
/// Least rise (levels) of a real response over [`CLIP_EXPOSURE_RATIO`].
const CLIP_RISE: i32 = 6;

/// The shots' indices from the shortest exposure to the longest, with
/// their log times.
fn exposure_order(log_t: &[f64]) -> Vec<(usize, f64)> {
    let mut order: Vec<(usize, f64)> = log_t.iter().copied().enumerate().collect();
    order.sort_by(|a, b| a.1.total_cmp(&b.1));
    order
}

/// Marks the observations of one sample that are clipped, whatever their
/// level says: a bright value that a much shorter exposure already reached
/// (a saturated region, or the ringing JPEG leaves around a sun) becomes
/// 255, a dark value that a much longer exposure did not rise from becomes
/// 0. Both then carry no weight. A real response always rises when the
/// exposure nearly doubles, even in a knee or a toe; clipped values do not,
/// and left in they pull the curve's ends towards the clipped region.
fn drop_clipped(sample: &mut [u8], order: &[(usize, f64)]) {
    let original: Vec<u8> = sample.to_vec();
    let ratio = CLIP_EXPOSURE_RATIO.ln();
    for (k, &(i, lt)) in order.iter().enumerate() {
        let z = original[i] as i32;
        if z >= CLIP_TOP as i32 {
            let shorter_as_bright = order[..k]
                .iter()
                .any(|&(j, lj)| lt - lj >= ratio && original[j] as i32 >= z - CLIP_RISE);
            if shorter_as_bright {
                sample[i] = 255;
            }
        } else if z <= CLIP_BOTTOM as i32 {
            let longer_as_dark = order[k + 1..]
                .iter()
                .any(|&(j, lj)| lj - lt >= ratio && original[j] as i32 <= z + CLIP_RISE);
            if longer_as_dark {
                sample[i] = 0;
            }
        }
    }
}

/// With the curve of the previous round `g`, marks bright observations
/// (level ≥ [`CLIP_TOP`]) saturated when the longest well-exposed shorter
/// exposure predicts a signal at or above saturation (level 254): a pixel
/// just beyond full scale comes out anywhere from 245 to 255 after JPEG,
/// and a much shorter exposure need not be bright for it to be clipped.
/// The merge drops the same samples by the same prediction.
fn drop_predicted_saturated(sample: &mut [u8], order: &[(usize, f64)], g: &[f64]) {
    let ratio = CLIP_EXPOSURE_RATIO.ln();
    let saturation = g[254];
    for (k, &(i, lt)) in order.iter().enumerate() {
        if sample[i] < CLIP_TOP || sample[i] == 255 {
            continue;
        }
        let reference = order[..k]
            .iter()
            .rev()
            .find(|&&(j, lj)| lt - lj >= ratio && sample[j] > CLIP_BOTTOM && sample[j] < CLIP_TOP);
        if let Some(&(j, lj)) = reference {
            if g[sample[j] as usize] + lt - lj >= saturation {
                sample[i] = 255;
            }
        }
    }
}

/// Picks pixels so that every level of channel `c` seen in any shot gets up
/// to `per_level` samples, visiting pixels in a scrambled order so the
/// samples spread over the frame.
pub(crate) fn select_samples(
    planes: &[&[u8]],
    c: usize,
    n_pixels: usize,
    per_level: usize,
) -> Vec<usize> {
    let mut chosen = Vec::new();
    if n_pixels == 0 {
        return chosen;
    }
    // A large prime step coprime with n_pixels visits every pixel once.
    let mut step = 2_654_435_761usize % n_pixels.max(2);
    while gcd(step.max(1), n_pixels) != 1 {
        step += 1;
    }
    let step = step.max(1);
    for plane in planes {
        let mut counts = [0usize; N_LEVELS];
        let mut missing = N_LEVELS;
        let mut p = 0usize;
        for _ in 0..n_pixels {
            let z = plane[3 * p + c] as usize;
            if counts[z] < per_level {
                counts[z] += 1;
                chosen.push(p);
                if counts[z] == per_level {
                    missing -= 1;
                    if missing == 0 {
                        break;
                    }
                }
            }
            p = (p + step) % n_pixels;
        }
    }
    chosen.sort_unstable();
    chosen.dedup();
    chosen
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Debevec's hat: zero at the clipped ends.
fn hat(z: u8) -> f64 {
    (z.min(255 - z)) as f64
}

/// Debevec–Malik for one channel. `z[j][i]` is sample `j` in shot `i`.
/// The per-sample log radiances are eliminated (Schur complement), leaving
/// a 256 x 256 positive definite system.
fn debevec(z: &[Vec<u8>], log_t: &[f64], smoothness: f64) -> (Vec<f64>, Vec<u32>) {
    let n = N_LEVELS;
    let mut a = vec![0f64; n * n];
    let mut b = vec![0f64; n];
    let mut observed = vec![0u32; n];
    let mut data_weight = 0.0;
    for sample in z {
        let d: f64 = sample.iter().map(|&zi| hat(zi).powi(2)).sum();
        if d <= 0.0 {
            continue;
        }
        let mut be = 0.0;
        for (i, &zi) in sample.iter().enumerate() {
            let w2 = hat(zi).powi(2);
            if w2 == 0.0 {
                continue;
            }
            observed[zi as usize] += 1;
            data_weight += w2;
            a[zi as usize * n + zi as usize] += w2;
            b[zi as usize] += w2 * log_t[i];
            be -= w2 * log_t[i];
        }
        // Subtract v v^T / d and v * be / d, where v[z] = -sum of w^2 at z.
        for (i, &zi) in sample.iter().enumerate() {
            let wi = hat(zi).powi(2);
            if wi == 0.0 {
                continue;
            }
            b[zi as usize] -= -wi * be / d;
            for (k, &zk) in sample.iter().enumerate() {
                let wk = hat(zk).powi(2);
                if wk == 0.0 {
                    continue;
                }
                let _ = (i, k);
                a[zi as usize * n + zk as usize] -= wi * wk / d;
            }
        }
    }
    let hat_sq: f64 = (1..255u8).map(|z| hat(z).powi(2)).sum();
    let lambda2 = smoothness.powi(2) * data_weight / hat_sq.max(1.0);
    for zc in 1..n - 1 {
        let w2 = lambda2 * hat(zc as u8).powi(2);
        let idx = [zc - 1, zc, zc + 1];
        let coef = [1.0, -2.0, 1.0];
        for p in 0..3 {
            for q in 0..3 {
                a[idx[p] * n + idx[q]] += w2 * coef[p] * coef[q];
            }
        }
    }
    // Pin g(128) = 0; the final scale is set later.
    let pin = data_weight.max(1.0);
    a[128 * n + 128] += pin;
    for i in 0..n {
        a[i * n + i] += 1e-9 * pin;
    }
    let g = cholesky_solve(&mut a, &b, n).unwrap_or_else(|| vec![f64::NAN; n]);
    (g, observed)
}

fn cholesky_solve(a: &mut [f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if d <= 0.0 || !d.is_finite() {
            return None;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    let mut y = vec![0f64; n];
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i * n + k] * y[k];
        }
        y[i] = s / a[i * n + i];
    }
    let mut x = vec![0f64; n];
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= a[k * n + i] * x[k];
        }
        x[i] = s / a[i * n + i];
    }
    Some(x)
}

/// Robertson's weight: a bell over the level range, zero at the clipped ends.
fn bell(z: u8) -> f64 {
    // Levels next to the clipped ends mix clipped and unclipped samples
    // (JPEG ringing), which would pull the estimates.
    if !(3..=250).contains(&z) {
        return 0.0;
    }
    let d = (z as f64 - 127.5) / 127.5;
    (-4.0 * d * d).exp()
}

/// Per-level weights of the Robertson iteration: `bell(z) / step(z)²`,
/// normalised to a maximum of 1; the bell alone if no reference curve can
/// be made.
fn robertson_weights(z: &[Vec<u8>], log_t: &[f64], smoothness: f64) -> Vec<f64> {
    let n = N_LEVELS;
    let plain: Vec<f64> = (0..=255u8).map(bell).collect();
    let (g0, obs0) = debevec(z, log_t, smoothness.max(0.5));
    let Some(g0) = make_monotone(&g0, &obs0) else {
        return plain;
    };
    let r: Vec<f64> = g0.iter().map(|v| v.exp()).collect();
    let mut w: Vec<f64> = (0..n)
        .map(|m| {
            let (lo, hi) = (m.saturating_sub(1), (m + 1).min(n - 1));
            let step = (r[hi] - r[lo]) / (hi - lo) as f64;
            if step > 0.0 && step.is_finite() {
                plain[m] / (step * step)
            } else {
                0.0
            }
        })
        .collect();
    let top = w.iter().cloned().fold(0.0, f64::max);
    if top <= 0.0 || !top.is_finite() {
        return plain;
    }
    for v in &mut w {
        *v /= top;
    }
    w
}

/// Robertson et al. for one channel. Robertson's alternation (radiance of
/// each sample, then the linear value of each level as the mean of `t x`
/// over its samples) is coordinate descent on
/// `Σ_ij w(z_ij) (I[z_ij] - t_i x_j)²`. With the weights a function of the
/// level only, eliminating `x_j` leaves a quadratic form `Iᵀ A I`, whose
/// minimum with a well-observed middle level pinned to 1 is one 256 x 256
/// solve. It lies within a fraction of a percent of the alternation's fixed
/// point, which from a linear guess is reached only after many rounds (its
/// smooth modes converge slowly).
///
/// The weight of a level is the maximum-likelihood one, the inverse of its
/// variance in linear units: 8-bit quantisation spreads a level over the
/// width of its interval, `g'`, so `w(z) = bell(z) / step(z)²`, with the
/// step taken from a Debevec–Malik curve (`smoothness`) of the same
/// samples. The bell alone (equal absolute variance at every level) lets
/// the bright levels' coarse steps decide the dark samples' radiances.
/// The direct solution is polished by up to `max_iterations` (at most 8)
/// alternation rounds.
fn robertson(
    z: &[Vec<u8>],
    log_t: &[f64],
    max_iterations: usize,
    smoothness: f64,
) -> (Vec<f64>, Vec<u32>) {
    let n = N_LEVELS;
    let t: Vec<f64> = log_t.iter().map(|l| l.exp()).collect();
    let weight = robertson_weights(z, log_t, smoothness);
    let bell = |m: u8| weight[m as usize];
    let mut observed = vec![0u32; n];
    let mut a = vec![0f64; n * n];
    for sample in z {
        let d: f64 = sample
            .iter()
            .zip(&t)
            .map(|(&zi, ti)| bell(zi) * ti * ti)
            .sum();
        if d <= 0.0 {
            continue;
        }
        for (i, &zi) in sample.iter().enumerate() {
            let wi = bell(zi);
            if wi == 0.0 {
                continue;
            }
            observed[zi as usize] += 1;
            a[zi as usize * n + zi as usize] += wi;
            for (k, &zk) in sample.iter().enumerate() {
                let wk = bell(zk);
                if wk == 0.0 {
                    continue;
                }
                a[zi as usize * n + zk as usize] -= wi * t[i] * wk * t[k] / d;
            }
        }
    }
    let mut b = vec![0f64; n];
    let mut reference = vec![1.0; n];
    let mut polish = max_iterations;
    if smoothness > 0.0 {
        // With exposures a constant step apart, a ripple of the curve with
        // that period (in log signal) is invisible to the data term; the
        // Debevec–Malik smoothness prior on the second difference of ln I,
        // linearised about the Debevec–Malik curve r (ln I ≈ ln r + I/r - 1)
        // so the system stays quadratic, removes it.
        let (g0, obs0) = debevec(z, log_t, smoothness);
        if let Some(g0) = make_monotone(&g0, &obs0) {
            let r: Vec<f64> = g0.iter().map(|v| v.exp()).collect();
            let data: f64 = (0..n).map(|m| a[m * n + m] * r[m] * r[m]).sum();
            let hat_sq: f64 = (1..255u8).map(|m| hat(m).powi(2)).sum();
            let lambda2 = smoothness.powi(2) * data / hat_sq.max(1.0);
            for m in 1..n - 1 {
                let w2 = lambda2 * hat(m as u8).powi(2);
                let idx = [m - 1, m, m + 1];
                let coef = [1.0, -2.0, 1.0];
                // Σ c_k I_k / r_k = -D(ln r) makes D(ln I) = 0.
                let rhs: f64 = -idx.iter().zip(coef).map(|(&k, c)| c * g0[k]).sum::<f64>();
                for p in 0..3 {
                    b[idx[p]] += w2 * coef[p] / r[idx[p]] * rhs;
                    for q in 0..3 {
                        a[idx[p] * n + idx[q]] += w2 * coef[p] * coef[q] / (r[idx[p]] * r[idx[q]]);
                    }
                }
            }
            reference = r;
            // Alternation rounds would undo the prior.
            polish = 0;
        }
    }
    robertson_solve(z, &t, (a, b), observed, polish, &weight, &reference)
}

/// Solves `(A + pin) I = b + pin` for the level values, the pinned level
/// held at its `reference` value (1 without a prior; the prior's
/// linearisation point with one), with the per-level `weight`s, then polishes by
/// up to `polish` Robertson alternation rounds (none with a prior: they
/// would undo it).
fn robertson_solve(
    z: &[Vec<u8>],
    t: &[f64],
    (mut a, mut b): (Vec<f64>, Vec<f64>),
    observed: Vec<u32>,
    polish: usize,
    weight: &[f64],
    reference: &[f64],
) -> (Vec<f64>, Vec<u32>) {
    let n = N_LEVELS;
    let bell = |m: u8| weight[m as usize];
    // Pin the best-observed middle level (scale is set later anyway).
    let Some(pin) = (96..160)
        .filter(|&m| observed[m] > 0)
        .max_by_key(|&m| observed[m])
    else {
        return (vec![f64::NAN; n], observed);
    };
    let scale: f64 = (0..n).map(|m| a[m * n + m]).sum::<f64>().max(1.0);
    a[pin * n + pin] += scale;
    b[pin] += scale * reference[pin];
    for m in 0..n {
        // Unobserved levels have empty rows: keep the system definite; they
        // come out 0 and are filled in by `make_monotone`.
        a[m * n + m] += 1e-12 * scale;
    }
    let Some(mut inv) = cholesky_solve(&mut a, &b, n) else {
        return (vec![f64::NAN; n], observed);
    };
    // A few alternation rounds from the direct solution take it the rest of
    // the way to Robertson's fixed point (the pin row's residual).
    let mut e = vec![0f64; z.len()];
    for iteration in 0..polish.min(8) {
        for (j, sample) in z.iter().enumerate() {
            let (mut num, mut den) = (0.0, 0.0);
            for (i, &zi) in sample.iter().enumerate() {
                let w = bell(zi);
                num += w * t[i] * inv[zi as usize];
                den += w * t[i] * t[i];
            }
            e[j] = if den > 0.0 { num / den } else { -1.0 };
        }
        let mut sum = vec![0f64; n];
        let mut cnt = vec![0f64; n];
        for (j, sample) in z.iter().enumerate() {
            if e[j] <= 0.0 {
                continue;
            }
            for (i, &zi) in sample.iter().enumerate() {
                if bell(zi) > 0.0 {
                    sum[zi as usize] += t[i] * e[j];
                    cnt[zi as usize] += 1.0;
                }
            }
        }
        let mut change = 0f64;
        let k = if sum[pin] > 0.0 {
            cnt[pin] / sum[pin]
        } else {
            1.0
        };
        for m in 0..n {
            if cnt[m] > 0.0 {
                let v = k * sum[m] / cnt[m];
                if v > 0.0 && inv[m] > 0.0 {
                    change = change.max((v / inv[m]).ln().abs());
                }
                inv[m] = v;
            }
        }
        tracing::debug!(iteration, change, "Robertson polish");
        if change < 1e-7 {
            break;
        }
    }
    let g = inv
        .iter()
        .zip(&observed)
        .map(|(v, o)| if *o > 0 && *v > 0.0 { v.ln() } else { f64::NAN })
        .collect();
    (g, observed)
}

/// Replaces unobserved (or non-finite) levels by interpolation between
/// observed neighbours in log space, extrapolates the ends with the slope of
/// the nearest observed levels, forces the curve strictly increasing
/// (pool-adjacent-violators), and scales it so that `g(255) = 0`.
/// `None` if no level is usable.
pub(crate) fn make_monotone(g: &[f64], observed: &[u32]) -> Option<Vec<f64>> {
    let n = g.len();
    let good: Vec<usize> = (0..n)
        .filter(|&z| observed[z] > 0 && g[z].is_finite())
        .collect();
    if good.is_empty() {
        return None;
    }
    // Isotonic regression on the observed levels, weighted by observations.
    let mut blocks: Vec<(f64, f64, usize)> = Vec::new(); // (mean, weight, count)
    for &z in &good {
        blocks.push((g[z], observed[z] as f64, 1));
        while blocks.len() > 1 {
            let (m2, w2, c2) = blocks[blocks.len() - 1];
            let (m1, w1, c1) = blocks[blocks.len() - 2];
            if m1 < m2 {
                break;
            }
            blocks.pop();
            let last = blocks.last_mut().expect("two blocks");
            *last = ((m1 * w1 + m2 * w2) / (w1 + w2), w1 + w2, c1 + c2);
        }
    }
    let mut fitted = Vec::with_capacity(good.len());
    for (m, _, c) in blocks {
        fitted.extend(std::iter::repeat_n(m, c));
    }
    let mut out = vec![f64::NAN; n];
    for (k, &z) in good.iter().enumerate() {
        out[z] = fitted[k];
    }
    // Interpolate inside; extrapolate outside with a robust end slope.
    let (lo, hi) = (good[0], *good.last().expect("non-empty"));
    for w in good.windows(2) {
        let (a, b) = (w[0], w[1]);
        for z in a + 1..b {
            let f = (z - a) as f64 / (b - a) as f64;
            out[z] = out[a] + f * (out[b] - out[a]);
        }
    }
    let slope = |out: &[f64], from: usize, to: usize| -> f64 {
        let s = (out[to] - out[from]) / (to as f64 - from as f64);
        if s.is_finite() && s > 1e-4 {
            s
        } else {
            // A flat or unknown end still must rise: assume a gentle slope.
            0.02
        }
    };
    let s_lo = slope(&out, lo, (lo + 8).min(hi));
    for z in 0..lo {
        out[z] = out[lo] - s_lo * (lo - z) as f64;
    }
    let s_hi = slope(&out, hi.saturating_sub(8).max(lo), hi);
    for z in hi + 1..n {
        out[z] = out[hi] + s_hi * (z - hi) as f64;
    }
    // Strictly increasing, so that no two levels claim the same signal.
    for z in 1..n {
        if out[z] <= out[z - 1] {
            out[z] = out[z - 1] + 1e-6;
        }
    }
    let top = out[n - 1];
    for v in &mut out {
        *v -= top;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotone_fill_covers_gaps_and_ends() {
        let mut g = vec![f64::NAN; 256];
        let mut o = vec![0u32; 256];
        for z in (40..200).step_by(10) {
            g[z] = (z as f64 / 255.0).ln();
            o[z] = 3;
        }
        // A noisy dip that violates monotonicity.
        g[100] = g[90] - 0.01;
        let f = make_monotone(&g, &o).unwrap();
        assert!(f.iter().all(|v| v.is_finite()));
        assert!(f.windows(2).all(|w| w[1] > w[0]));
        assert_eq!(f[255], 0.0);
        assert!(make_monotone(&[f64::NAN; 256], &[0; 256]).is_none());
    }

    #[test]
    fn sampling_reaches_every_present_level() {
        let plane: Vec<u8> = (0..3 * 4096).map(|i| ((i / 3) % 256) as u8).collect();
        let s = select_samples(&[&plane], 0, 4096, 2);
        let mut seen = [0; 256];
        for p in &s {
            seen[plane[3 * p] as usize] += 1;
        }
        assert!(seen.iter().all(|&k| k == 2), "{seen:?}");
    }

    /// Samples of a gamma camera (with a little noise) over 5 exposures.
    fn gamma_samples() -> (Vec<Vec<u8>>, Vec<f64>) {
        let log_t: Vec<f64> = (0..5)
            .map(|i| (i as f64 * 2.0 - 6.0) * std::f64::consts::LN_2)
            .collect();
        let mut state = 12345u64;
        let mut noise = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 33) as f64 / (1u64 << 31) as f64) - 0.5
        };
        let z = (0..3000)
            .map(|j| {
                let x = (2f64).powf(-1.0 + 10.0 * j as f64 / 3000.0);
                log_t
                    .iter()
                    .map(|lt| {
                        let y = (x * lt.exp()).min(1.0);
                        (255.0 * y.powf(1.0 / 2.2) + noise())
                            .round()
                            .clamp(0.0, 255.0) as u8
                    })
                    .collect()
            })
            .collect();
        (z, log_t)
    }

    #[test]
    fn robertson_direct_solve_is_near_the_fixed_point() {
        let (z, log_t) = gamma_samples();
        let (direct, _) = robertson(&z, &log_t, 0, 0.0);
        let (polished, obs) = robertson(&z, &log_t, 8, 0.0);
        let mut worst = 0f64;
        for m in 0..N_LEVELS {
            if obs[m] > 0 && direct[m].is_finite() {
                worst = worst.max((direct[m] - polished[m]).abs());
            }
        }
        assert!(
            worst < 0.01,
            "alternation moved the direct solution by {worst}"
        );
    }

    #[test]
    fn robertson_recovers_a_gamma_curve() {
        let (z, log_t) = gamma_samples();
        for smoothness in [4.0] {
            let (g, obs) = robertson(&z, &log_t, 8, smoothness);
            let g = make_monotone(&g, &obs).unwrap();
            // Compare ln y relative to level 128 with the true gamma curve
            // (about 20 noisy samples per level; without the prior the
            // exposure-period ripple reaches 0.4).
            let truth = |m: usize| 2.2 * (m as f64 / 255.0).ln();
            let mut worst = 0f64;
            for m in 40..250 {
                worst = worst.max(((g[m] - g[128]) - (truth(m) - truth(128))).abs());
            }
            assert!(
                worst < 0.15,
                "smoothness {smoothness}: worst log error {worst}"
            );
        }
    }

    #[test]
    fn cholesky_solves_small_system() {
        let mut a = vec![4.0, 2.0, 2.0, 3.0];
        let x = cholesky_solve(&mut a, &[2.0, 1.0], 2).unwrap();
        assert!((x[0] - 0.5).abs() < 1e-12 && x[1].abs() < 1e-12);
    }
}
