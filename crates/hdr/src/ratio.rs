//! Exposure-ratio estimation: the true ratios between shots, measured from
//! pixels that both shots of a pair saw well exposed, with their
//! uncertainty, and applied only where they are significant and plausible.
//!
//! Each pair of nearby exposures gives a measured log ratio over their
//! overlap, taken separately per channel and per band of levels (the
//! "cells"). Pixels saturated, near black, or at levels the curve is not
//! sure of are left out, and so are 8-bit pixels in a JPEG block that holds
//! a clipped sample in either shot (a lamp's or a sun's halo rings there):
//! a pair seen only there is measured from them, if they fill enough cells
//! to be checked, with the bias that halo samples show against clean ones
//! in the same cells of other pairs added to its uncertainty.
//!
//! The cells disagree when the curve is wrong at some levels; that
//! disagreement is the pair's systematic uncertainty, on top of the
//! statistical one of the pixels used. A weighted least-squares fit of
//! all pairs gives each shot's correction and its standard error, in the
//! gauge where the median correction is zero (most shutters are right; a
//! common factor only scales the result).
//!
//! A correction is applied only when it is significant (more than
//! [`SIGNIFICANCE`] standard errors) and plausible (at most
//! [`MAX_CORRECTION_STOPS`]): a shutter off by more than that is an error to
//! report, not to absorb, and a measured ratio that large from an 8-bit
//! bracket usually means the curve is wrong, not the shutter. Every decision
//! and its evidence is kept ([`ShotEstimate`]) and written into the merge.

use crate::blocks::ClipBlocks;
use crate::options::MergeOptions;
use crate::prepared::Prepared;
use crate::response::ResponseCurve;
use crate::shot::Exposure;
use crate::shot::Shot;
use rayon::prelude::*;

/// Fewest overlapping samples for a cell of a pair's ratio to be used.
const MIN_CELL: usize = 50;
/// Most pixels looked at per pair (a regular subsample beyond that).
const MAX_PIXELS: usize = 250_000;
/// Level bands per channel in which a pair's ratio is measured apart.
const BANDS: usize = 4;
/// Neighbouring pixels are not independent (JPEG blocks, chroma
/// subsampling, demosaicing): the statistical error counts one in this many.
const CORRELATED_PIXELS: f64 = 16.0;
/// Floor of a pair's uncertainty (ln units): no measurement through a
/// curve is better than this.
const FLOOR_LN: f64 = 0.002;
/// Systematic uncertainty (ln units) assumed for a pair measured in fewer
/// than [`MIN_CHECKED_CELLS`] cells: with nothing to compare against, a curve
/// error of a few per cent at those levels cannot be ruled out.
const UNCHECKED_LN: f64 = 0.05;
/// Cells a pair needs for its cells' disagreement to stand for its
/// systematic uncertainty.
const MIN_CHECKED_CELLS: usize = 3;
/// Bias (ln units) assumed for samples next to clipped regions (see
/// [`ClipBlocks`]) when no cell of the bracket has both kinds to measure it
/// from.
const NEAR_CLIP_LN: f64 = 0.1;
/// A sample whose log ratio is farther than this (ln units, one stop) from
/// the nominal one is left out of its pair.
const SAMPLE_WINDOW_LN: f64 = std::f64::consts::LN_2;
/// A correction is applied when it exceeds this many standard errors.
pub const SIGNIFICANCE: f64 = 3.0;
/// Largest correction absorbed (stops); a shutter off by more is reported.
pub const MAX_CORRECTION_STOPS: f64 = 0.4;

/// What was decided for one shot's exposure time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExposureDecision {
    /// Ratio estimation was not asked for.
    NotEstimated,
    /// No overlap with any other shot: nothing measured, nominal kept.
    Unmeasured,
    /// The measured correction is within its uncertainty: nominal kept.
    Nominal,
    /// Significant and plausible: the measured time is used.
    Corrected,
    /// Significant but larger than [`MAX_CORRECTION_STOPS`]: nominal kept
    /// and reported (a wrong label, a faulty shutter, or a wrong curve).
    Implausible,
}

impl ExposureDecision {
    /// Short name, as printed and stored.
    pub fn name(self) -> &'static str {
        match self {
            ExposureDecision::NotEstimated => "not-estimated",
            ExposureDecision::Unmeasured => "unmeasured",
            ExposureDecision::Nominal => "nominal",
            ExposureDecision::Corrected => "corrected",
            ExposureDecision::Implausible => "implausible",
        }
    }
}

/// One shot's measured exposure correction and what was done with it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShotEstimate {
    /// Measured correction, `log2(measured / nominal)` (0 if unmeasured).
    pub measured_stops: f64,
    /// Its standard error in stops (infinite if unmeasured).
    pub sigma_stops: f64,
    /// The decision.
    pub decision: ExposureDecision,
}

impl ShotEstimate {
    /// `decision:measured+-sigma` (stops), as merges store it:
    /// `corrected:+0.2437+-0.0049`.
    pub fn describe(&self) -> String {
        format!(
            "{}:{:+.4}+-{:.4}",
            self.decision.name(),
            self.measured_stops,
            self.sigma_stops
        )
    }

    /// The correction applied (stops): the measured one if corrected, else 0.
    pub fn applied_stops(&self) -> f64 {
        if self.decision == ExposureDecision::Corrected {
            self.measured_stops
        } else {
            0.0
        }
    }
}

/// A measured log ratio between two shots with its variance.
struct PairRatio {
    a: usize,
    b: usize,
    /// `ln(τ_b / τ_a)` measured.
    log_ratio: f64,
    /// Variance of `log_ratio`.
    variance: f64,
}

/// Sums of one cell (channel and level band) of a pair.
#[derive(Clone, Copy, Default)]
struct Cell {
    sa: f64,
    sb: f64,
    saa: f64,
    sbb: f64,
    sab: f64,
    n: usize,
}

/// The cells of every pair of a bracket that ratio estimation measures:
/// each shot with the next two longer ones.
fn bracket_cells(shots: &[Prepared], (width, height): (usize, usize)) -> Vec<PairCells> {
    let n_pixels = width * height;
    let mut order: Vec<usize> = (0..shots.len()).collect();
    order.sort_by(|&a, &b| shots[a].tau.total_cmp(&shots[b].tau));
    let mut pairs = Vec::new();
    for (k, &a) in order.iter().enumerate() {
        for &b in order.iter().skip(k + 1).take(2) {
            pairs.push((a, b));
        }
    }
    let stride = n_pixels.div_ceil(MAX_PIXELS).max(1);
    let near_clip: Vec<ClipBlocks> = shots
        .par_iter()
        .map(|s| s.clip_blocks(width, height))
        .collect();
    pairs
        .par_iter()
        .map(|&(a, b)| {
            let shot = |i: usize| (&shots[i], &near_clip[i]);
            pair_cells(shot(a), shot(b), n_pixels, stride, (a, b))
        })
        .collect()
}

/// Measured corrections of the shots' effective exposures and the decision
/// on each, in the order of `shots` (relative to each shot's `tau`).
///
/// `remove_trend` takes out the part of the corrections linear in `ln τ`:
/// with a curve recovered from 8-bit data alone, that part measures the
/// curve's exponent error, not the shutter (`g -> a g` and `ln t -> a ln t`
/// fit 8-bit data equally well). Applying it would tilt the merge, while
/// nominal times leave each pixel measured near the same output level,
/// where an exponent error is only a constant factor.
pub(crate) fn estimate_exposures(
    shots: &[Prepared],
    (width, height): (usize, usize),
    remove_trend: bool,
) -> Vec<ShotEstimate> {
    let cells = bracket_cells(shots, (width, height));
    let log_tau: Vec<f64> = shots.iter().map(|s| s.tau.ln()).collect();
    let estimates = decide_cells(&cells, &log_tau, remove_trend);
    for (k, e) in estimates.iter().enumerate() {
        if e.decision == ExposureDecision::Implausible {
            tracing::warn!(
                shot = k,
                measured_stops = format!("{:+.3}", e.measured_stops),
                sigma_stops = format!("{:.3}", e.sigma_stops),
                "exposure differs from its label by more than {MAX_CORRECTION_STOPS} stops: \
                 not absorbed (check the shutter and the labels, or the curve)"
            );
        }
    }
    estimates
}

/// The decision on each exposure (indexed as `log_nominal`, the log of
/// each one's nominal exposure) from the cells of its measured pairs.
fn decide_cells<'a>(
    cells: impl IntoIterator<Item = &'a PairCells> + Clone,
    log_nominal: &[f64],
    remove_trend: bool,
) -> Vec<ShotEstimate> {
    let halo_var = halo_bias(cells.clone()).unwrap_or(NEAR_CLIP_LN * NEAR_CLIP_LN);
    tracing::debug!(halo_bias_ln = halo_var.sqrt(), "samples next to clipping");
    let ratios: Vec<PairRatio> = cells
        .into_iter()
        .filter_map(|c| pair_ratio(c, halo_var))
        .collect();
    let gap = |r: &PairRatio| r.log_ratio - (log_nominal[r.b] - log_nominal[r.a]);
    let mut fit = fit_corrections(log_nominal.len(), &ratios, gap);
    if remove_trend {
        remove_linear_part(log_nominal, &mut fit);
    }
    decide_all(&fit)
}

/// The decisions for the fitted corrections `(d, variance)` (ln units).
///
/// Only differences between shots are measured, so plausibility is judged
/// in the gauge that makes the largest correction smallest (the midrange),
/// dropping the farthest shot until the rest lie within
/// [`MAX_CORRECTION_STOPS`]; significance is judged in the gauge where the
/// median of the plausible shots is zero, so that right shutters are left
/// alone.
fn decide_all(fit: &[(f64, f64)]) -> Vec<ShotEstimate> {
    let ln2 = std::f64::consts::LN_2;
    let stops: Vec<f64> = fit.iter().map(|&(d, _)| d / ln2).collect();
    let mut plausible: Vec<usize> = (0..fit.len()).filter(|&i| stops[i].is_finite()).collect();
    let mut implausible = Vec::new();
    while plausible.len() > 1 {
        let (lo, hi) = plausible
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &i| {
                (lo.min(stops[i]), hi.max(stops[i]))
            });
        let centre = (lo + hi) / 2.0;
        if (hi - lo) / 2.0 <= MAX_CORRECTION_STOPS {
            break;
        }
        let Some(k) = (0..plausible.len()).max_by(|&a, &b| {
            let da = (stops[plausible[a]] - centre).abs();
            da.total_cmp(&(stops[plausible[b]] - centre).abs())
        }) else {
            break;
        };
        implausible.push(plausible.remove(k));
    }
    // More than one shutter far off is not a shutter fault but a
    // measurement (curve) that cannot be trusted: nothing is applied.
    let untrusted = implausible.len() > 1;
    let mut kept: Vec<f64> = plausible.iter().map(|&i| stops[i]).collect();
    kept.sort_by(f64::total_cmp);
    let median = match kept.len() {
        0 => 0.0,
        n if n % 2 == 1 => kept[n / 2],
        n => (kept[n / 2 - 1] + kept[n / 2]) / 2.0,
    };
    (0..fit.len())
        .map(|i| {
            let mut e = decide(stops[i] - median, fit[i].1.sqrt() / ln2);
            if implausible.contains(&i) && e.decision != ExposureDecision::Unmeasured {
                e.decision = ExposureDecision::Implausible;
            } else if e.decision == ExposureDecision::Implausible {
                // Within range of the others: only the gauge made it large.
                e.decision = ExposureDecision::Corrected;
            }
            if untrusted && e.decision == ExposureDecision::Corrected {
                e.decision = ExposureDecision::Nominal;
            }
            e
        })
        .collect()
}

/// The decision for a measured correction of `stops` with standard error
/// `sigma` (stops).
fn decide(stops: f64, sigma: f64) -> ShotEstimate {
    let decision = if !(stops.is_finite() && sigma.is_finite()) {
        ExposureDecision::Unmeasured
    } else if stops.abs() <= SIGNIFICANCE * sigma {
        ExposureDecision::Nominal
    } else if stops.abs() > MAX_CORRECTION_STOPS {
        ExposureDecision::Implausible
    } else {
        ExposureDecision::Corrected
    };
    let measured = decision != ExposureDecision::Unmeasured;
    ShotEstimate {
        measured_stops: if measured { stops } else { 0.0 },
        sigma_stops: if measured { sigma } else { f64::INFINITY },
        decision,
    }
}

/// Weighted least squares of `d_b - d_a = gap` over the pairs: per shot the
/// correction (ln) and its variance, in the gauge where each connected
/// group of shots has median correction zero. Unmeasured shots get
/// `(NaN, NaN)`.
fn fit_corrections(
    n: usize,
    ratios: &[PairRatio],
    gap: impl Fn(&PairRatio) -> f64,
) -> Vec<(f64, f64)> {
    let group = connected_groups(n, ratios);
    let w_max = ratios.iter().map(|r| 1.0 / r.variance).fold(0.0, f64::max);
    let mut m = vec![0f64; n * n];
    let mut rhs = vec![0f64; n];
    for r in ratios {
        let (a, b, w, g) = (r.a, r.b, 1.0 / r.variance, gap(r));
        m[a * n + a] += w;
        m[b * n + b] += w;
        m[a * n + b] -= w;
        m[b * n + a] -= w;
        rhs[b] += w * g;
        rhs[a] -= w * g;
    }
    // The data fix only differences: each group's sum is set to zero by a
    // rank-one term, which leaves every difference as the data say.
    let lambda = w_max.max(1.0);
    let size = |g: usize| group.iter().filter(|&&h| h == Some(g)).count() as f64;
    for i in 0..n {
        for j in 0..n {
            if group[i].is_some() && group[i] == group[j] {
                m[i * n + j] += lambda;
            }
        }
        if group[i].is_none() {
            m[i * n + i] += 1.0;
        }
    }
    let (Some(d), Some(inv)) = (solve(m.clone(), rhs, n), invert(&m, n)) else {
        return vec![(f64::NAN, f64::NAN); n];
    };
    let mut out = vec![(f64::NAN, f64::NAN); n];
    for g in group
        .iter()
        .flatten()
        .copied()
        .collect::<std::collections::BTreeSet<_>>()
    {
        let members: Vec<usize> = (0..n).filter(|&i| group[i] == Some(g)).collect();
        let mut sorted: Vec<f64> = members.iter().map(|&i| d[i]).collect();
        sorted.sort_by(f64::total_cmp);
        let median = if sorted.len() % 2 == 1 {
            sorted[sorted.len() / 2]
        } else {
            (sorted[sorted.len() / 2 - 1] + sorted[sorted.len() / 2]) / 2.0
        };
        let common = 1.0 / (lambda * size(g) * size(g));
        for &i in &members {
            out[i] = (d[i] - median, (inv[i * n + i] - common).max(0.0));
        }
    }
    out
}

/// Takes the weighted least-squares line in `x` out of the measured
/// corrections (over the measured shots, weights their inverse variances,
/// so that a poorly measured end shot does not set the slope), then sets
/// their median back to zero.
fn remove_linear_part(x: &[f64], fit: &mut [(f64, f64)]) {
    let idx: Vec<usize> = (0..fit.len())
        .filter(|&i| fit[i].0.is_finite() && fit[i].1 > 0.0)
        .collect();
    if idx.len() < 3 {
        return;
    }
    let w = |i: usize| 1.0 / fit[i].1;
    let k: f64 = idx.iter().map(|&i| w(i)).sum();
    let mx = idx.iter().map(|&i| w(i) * x[i]).sum::<f64>() / k;
    let md = idx.iter().map(|&i| w(i) * fit[i].0).sum::<f64>() / k;
    let sxx: f64 = idx.iter().map(|&i| w(i) * (x[i] - mx).powi(2)).sum();
    let sxd: f64 = idx
        .iter()
        .map(|&i| w(i) * (x[i] - mx) * (fit[i].0 - md))
        .sum();
    let slope = if sxx > 0.0 { sxd / sxx } else { 0.0 };
    for &i in &idx {
        fit[i].0 -= md + slope * (x[i] - mx);
    }
    let mut rest: Vec<f64> = idx.iter().map(|&i| fit[i].0).collect();
    rest.sort_by(f64::total_cmp);
    let median = rest[rest.len() / 2];
    for &i in &idx {
        fit[i].0 -= median;
    }
}

/// Per shot, the index of its group of shots linked by measured pairs
/// (`None` for a shot in no pair).
fn connected_groups(n: usize, ratios: &[PairRatio]) -> Vec<Option<usize>> {
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut linked = vec![false; n];
    for r in ratios {
        let (a, b) = (root(&mut parent, r.a), root(&mut parent, r.b));
        parent[a] = b;
        linked[r.a] = true;
        linked[r.b] = true;
    }
    (0..n)
        .map(|i| linked[i].then(|| root(&mut parent, i)))
        .collect()
}

/// The exposure times of a bracket (seconds, in the order of `shots`) as
/// measured from the images and decided on: what the merge uses when
/// [`MergeOptions::estimate_ratios`] is set. 8-bit shots need `curve`.
/// A time differs from the nominal one only where the measured correction
/// is significant and plausible (see [`exposure_estimates`]).
///
/// With linear (raw) shots the ratios are exact up to noise; this is how a
/// RAW+JPEG calibration bracket gives the JPEG curve recovery true times
/// (see [`ResponseCurve::recover`]): 8-bit data alone cannot tell a trend of
/// the shutter errors in `ln t` from the curve's exponent.
pub fn estimate_exposure_times(
    shots: &[Shot],
    curve: Option<&ResponseCurve>,
    options: &MergeOptions,
) -> crate::Result<Vec<f64>> {
    let estimates = exposure_estimates(shots, curve, options)?;
    Ok(shots
        .iter()
        .zip(&estimates)
        .map(|(s, e)| s.exposure.seconds * e.applied_stops().exp2())
        .collect())
}

/// Per shot, the measured exposure correction, its standard error and the
/// decision taken (see the module documentation).
pub fn exposure_estimates(
    shots: &[Shot],
    curve: Option<&ResponseCurve>,
    options: &MergeOptions,
) -> crate::Result<Vec<ShotEstimate>> {
    let prepared = crate::prepared::prepare(shots, curve, options)?;
    let size = (shots[0].width, shots[0].height);
    let remove_trend = curve.is_some_and(|c| !c.exponent_pinned)
        && matches!(shots[0].pixels, crate::shot::Pixels::Nonlinear8(_));
    Ok(if prepared.len() > 1 {
        estimate_exposures(&prepared, size, remove_trend)
    } else {
        vec![decide(f64::NAN, f64::NAN)]
    })
}

/// Exposure corrections per shutter speed, pooled over many brackets shot
/// at the same speeds (every bracket of a captured side): one set of times
/// for all of them. A speed used at another ISO or aperture counts as
/// another speed (its gain is not the same).
///
/// A bracket measured alone has its corrections in the gauge where the
/// median of its measured shots is zero, so a shot that is measurable in
/// one bracket and not in the next (dark or clipped) moves a whole merge
/// by half of a shutter's error; and a pair measured in one bracket only
/// has that bracket's noise. Pooling the pairs' sums over the brackets
/// measures each speed once, in one gauge, with the evidence of all.
#[derive(Default)]
pub struct ShutterSurvey {
    /// Each speed (with its ISO and aperture) seen, in the order first seen.
    speeds: Vec<Speed>,
    /// Pooled cells per pair of speeds (indices into `speeds`, the
    /// shorter first).
    pairs: std::collections::BTreeMap<(usize, usize), PairCells>,
    /// Brackets added.
    brackets: usize,
    /// Whether the trend in `ln t` is taken out (8-bit with an unpinned
    /// curve, as for a single bracket).
    remove_trend: bool,
}

/// A shutter speed at one ISO and aperture: shots that share all three
/// share a shutter and a gain.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Speed {
    seconds: f64,
    iso: Option<u32>,
    aperture: Option<f32>,
}

impl Speed {
    fn of(e: &Exposure) -> Speed {
        Speed {
            seconds: e.seconds,
            iso: e.iso,
            aperture: e.aperture,
        }
    }

    /// Whether `e` was taken at this speed, ISO and aperture (times within
    /// 0.1 %).
    fn matches(&self, e: &Exposure) -> bool {
        (self.seconds / e.seconds - 1.0).abs() < 1e-3
            && self.iso == e.iso
            && self.aperture == e.aperture
    }

    /// The nominal exposure, `t * ISO / N^2` (ISO 100 and f/1 when unknown).
    fn exposure(&self) -> f64 {
        let n = self.aperture.map_or(1.0, f64::from);
        self.seconds * f64::from(self.iso.unwrap_or(100)) / (n * n)
    }
}

/// What a [`ShutterSurvey`] found for one shutter speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpeedEstimate {
    /// The speed's nominal time, in seconds.
    pub nominal_s: f64,
    /// The ISO it was used at, when known.
    pub iso: Option<u32>,
    /// The aperture it was used at, when known.
    pub aperture: Option<f32>,
    /// The measured correction and the decision on it.
    pub estimate: ShotEstimate,
}

impl SpeedEstimate {
    /// Whether a shot of exposure `e` was taken at this speed, ISO and
    /// aperture.
    pub fn matches(&self, e: &Exposure) -> bool {
        Speed {
            seconds: self.nominal_s,
            iso: self.iso,
            aperture: self.aperture,
        }
        .matches(e)
    }
}

impl ShutterSurvey {
    /// An empty survey.
    pub fn new() -> ShutterSurvey {
        ShutterSurvey::default()
    }

    /// Brackets added so far.
    pub fn brackets(&self) -> usize {
        self.brackets
    }

    /// The index of the speed that `e` was taken at.
    fn speed(&mut self, e: &Exposure) -> usize {
        match self.speeds.iter().position(|s| s.matches(e)) {
            Some(k) => k,
            None => {
                self.speeds.push(Speed::of(e));
                self.speeds.len() - 1
            }
        }
    }

    /// Adds the evidence of one bracket (8-bit shots need `curve`).
    pub fn add(
        &mut self,
        shots: &[Shot],
        curve: Option<&ResponseCurve>,
        options: &MergeOptions,
    ) -> crate::Result<()> {
        let prepared = crate::prepared::prepare(shots, curve, options)?;
        if self.brackets == 0 {
            self.remove_trend = curve.is_some_and(|c| !c.exponent_pinned)
                && matches!(shots[0].pixels, crate::shot::Pixels::Nonlinear8(_));
        }
        self.brackets += 1;
        let speed: Vec<usize> = shots.iter().map(|s| self.speed(&s.exposure)).collect();
        for cells in bracket_cells(&prepared, (shots[0].width, shots[0].height)) {
            let (a, b) = (speed[cells.a], speed[cells.b]);
            if a == b {
                continue;
            }
            let key = (a, b);
            let pooled = self.pairs.entry(key).or_insert_with(|| PairCells {
                a,
                b,
                clean: [[Cell::default(); BANDS]; 3],
                halo: [[Cell::default(); BANDS]; 3],
            });
            pooled.add(&cells);
        }
        Ok(())
    }

    /// Each speed's measured correction and the decision on it: what
    /// every bracket of the survey is to be merged with.
    pub fn times(&self) -> ShutterTimes {
        let log_exposure: Vec<f64> = self.speeds.iter().map(|s| s.exposure().ln()).collect();
        let decided = decide_cells(self.pairs.values(), &log_exposure, self.remove_trend);
        ShutterTimes {
            speeds: self
                .speeds
                .iter()
                .zip(decided)
                .map(|(s, estimate)| SpeedEstimate {
                    nominal_s: s.seconds,
                    iso: s.iso,
                    aperture: s.aperture,
                    estimate,
                })
                .collect(),
            brackets: self.brackets,
        }
    }
}

/// What a [`ShutterSurvey`] measured, per speed: the times its brackets
/// are merged with.
#[derive(Clone, Debug, PartialEq)]
pub struct ShutterTimes {
    speeds: Vec<SpeedEstimate>,
    brackets: usize,
}

impl ShutterTimes {
    /// Each speed seen, in the order first seen.
    pub fn speeds(&self) -> &[SpeedEstimate] {
        &self.speeds
    }

    /// Brackets the survey pooled.
    pub fn brackets(&self) -> usize {
        self.brackets
    }

    /// What the survey found for the speed (ISO, aperture) of `e`.
    pub fn estimate_of(&self, e: &Exposure) -> Option<&SpeedEstimate> {
        self.speeds.iter().find(|s| s.matches(e))
    }

    /// The exposure times (seconds) of `shots`, in their order: each
    /// speed's nominal time with its applied correction; a speed the survey
    /// has not seen keeps its nominal time.
    pub fn of(&self, shots: &[Shot]) -> Vec<f64> {
        shots
            .iter()
            .map(|s| {
                let t = s.exposure.seconds;
                self.estimate_of(&s.exposure)
                    .map_or(t, |e| t * e.estimate.applied_stops().exp2())
            })
            .collect()
    }
}

/// The cells of one pair: per channel and band of the shorter shot's
/// levels, the samples away from either shot's clipped regions and those
/// next to them.
struct PairCells {
    a: usize,
    b: usize,
    clean: [[Cell; BANDS]; 3],
    halo: [[Cell; BANDS]; 3],
}

impl Cell {
    fn add(&mut self, other: &Cell) {
        self.sa += other.sa;
        self.sb += other.sb;
        self.saa += other.saa;
        self.sbb += other.sbb;
        self.sab += other.sab;
        self.n += other.n;
    }

    fn usable(&self) -> bool {
        self.n >= MIN_CELL && self.sa > 0.0 && self.sb > 0.0
    }

    fn log_ratio(&self) -> f64 {
        (self.sb / self.sa).ln()
    }
}

impl PairCells {
    /// Adds another measurement of the same pair, cell by cell.
    fn add(&mut self, other: &PairCells) {
        for (mine, theirs) in [
            (&mut self.clean, &other.clean),
            (&mut self.halo, &other.halo),
        ] {
            for (m, t) in mine.iter_mut().flatten().zip(theirs.iter().flatten()) {
                m.add(t);
            }
        }
    }
}

/// Sums the samples both shots of a pair saw well exposed, at levels the
/// curve is sure of, into their cells.
fn pair_cells(
    (a, clip_a): (&Prepared, &ClipBlocks),
    (b, clip_b): (&Prepared, &ClipBlocks),
    n_pixels: usize,
    stride: usize,
    (ia, ib): (usize, usize),
) -> PairCells {
    let mut cells = PairCells {
        a: ia,
        b: ib,
        clean: [[Cell::default(); BANDS]; 3],
        halo: [[Cell::default(); BANDS]; 3],
    };
    // The window on each sample's ratio, `nominal / 2 ..= nominal * 2`.
    let nominal = b.tau / a.tau;
    let window = SAMPLE_WINDOW_LN.exp();
    let (r_lo, r_hi) = (nominal / window, nominal * window);
    for p in (0..n_pixels).step_by(stride) {
        let near_clip = clip_a.near(p) || clip_b.near(p);
        for c in 0..3 {
            let (Some(ya), Some(yb)) = (a.reliable(p, c), b.reliable(p, c)) else {
                continue;
            };
            let (ya, yb) = (ya as f64, yb as f64);
            if yb < r_lo * ya || yb > r_hi * ya {
                // Not a shutter's doing: a clipped or ringing sample (a
                // lamp's halo, a sun's edge) or one of the curve's mistakes.
                continue;
            }
            let (lo, hi) = a.reliable_range[c];
            let band = ((((ya.ln() - lo) / (hi - lo)) * BANDS as f64) as usize).min(BANDS - 1);
            let cell = if near_clip {
                &mut cells.halo[c][band]
            } else {
                &mut cells.clean[c][band]
            };
            cell.sa += ya;
            cell.sb += yb;
            cell.saa += ya * ya;
            cell.sbb += yb * yb;
            cell.sab += ya * yb;
            cell.n += 1;
        }
    }
    tracing::debug!(
        pair = ?(ia, ib),
        clean = ?cells.clean.iter().flatten().map(|k| (k.n, k.usable().then(|| k.log_ratio()))).collect::<Vec<_>>(),
        halo = ?cells.halo.iter().flatten().map(|k| (k.n, k.usable().then(|| k.log_ratio()))).collect::<Vec<_>>(),
        "pair ratio cells"
    );
    cells
}

/// How far (ln units, squared) samples next to clipped regions read from
/// those away from them, measured in the cells (same pair, channel and
/// band) that have enough of both, weighted by the smaller count; `None`
/// when no cell has both.
fn halo_bias<'a>(pairs: impl IntoIterator<Item = &'a PairCells>) -> Option<f64> {
    let (mut sum, mut weight) = (0.0, 0.0);
    for p in pairs {
        for (clean, halo) in p.clean.iter().flatten().zip(p.halo.iter().flatten()) {
            if clean.usable() && halo.usable() {
                let w = clean.n.min(halo.n) as f64;
                sum += w * (halo.log_ratio() - clean.log_ratio()).powi(2);
                weight += w;
            }
        }
    }
    (weight > 0.0).then(|| sum / weight)
}

/// The log ratio `ln(τ_b / τ_a)` of a pair with its variance, from its
/// cells away from clipping; from those next to it when it has no other,
/// with `halo_var` (the squared bias measured by [`halo_bias`]) added to
/// its systematic uncertainty.
fn pair_ratio(cells: &PairCells, halo_var: f64) -> Option<PairRatio> {
    let usable = |cells: &[[Cell; BANDS]; 3]| -> Vec<Cell> {
        cells
            .iter()
            .flatten()
            .filter(|k| k.usable())
            .copied()
            .collect()
    };
    let mut used = usable(&cells.clean);
    let near_clip = used.is_empty();
    if near_clip {
        used = usable(&cells.halo);
        // Halo samples in too few cells to show whether they agree across
        // levels and channels: a lamp's edge, not a measurement.
        if used.len() < MIN_CHECKED_CELLS {
            return None;
        }
    }
    let total: f64 = used.iter().map(|k| k.n as f64).sum();
    let mean = used.iter().map(|k| k.n as f64 * k.log_ratio()).sum::<f64>() / total;
    // Disagreement between channels and level bands: the curve's error at
    // these levels, which more pixels do not average away.
    let scatter = used
        .iter()
        .map(|k| k.n as f64 * (k.log_ratio() - mean).powi(2))
        .sum::<f64>()
        / total;
    let mut systematic = if used.len() >= MIN_CHECKED_CELLS {
        scatter
    } else {
        scatter.max(UNCHECKED_LN * UNCHECKED_LN)
    };
    if near_clip {
        systematic += halo_var;
    }
    // Relative variance of each cell's ratio of sums r = Σb / Σa: the
    // residuals of b ≈ r a over (Σb)², combined over the cells as their
    // mean is.
    let statistical = used
        .iter()
        .map(|k| {
            let r = k.sb / k.sa;
            let resid = (k.sbb - 2.0 * r * k.sab + r * r * k.saa).max(0.0);
            (k.n as f64 / total).powi(2) * resid / (k.sb * k.sb)
        })
        .sum::<f64>()
        * CORRELATED_PIXELS;
    let variance = statistical + systematic + FLOOR_LN * FLOOR_LN;
    variance.is_finite().then_some(PairRatio {
        a: cells.a,
        b: cells.b,
        log_ratio: mean,
        variance,
    })
}

/// Gaussian elimination with partial pivoting (the system is tiny).
fn solve(mut m: Vec<f64>, mut b: Vec<f64>, n: usize) -> Option<Vec<f64>> {
    for col in 0..n {
        let piv =
            (col..n).max_by(|&i, &j| m[i * n + col].abs().total_cmp(&m[j * n + col].abs()))?;
        if m[piv * n + col].abs() < 1e-300 {
            return None;
        }
        for k in 0..n {
            m.swap(col * n + k, piv * n + k);
        }
        b.swap(col, piv);
        for i in col + 1..n {
            let f = m[i * n + col] / m[col * n + col];
            for k in col..n {
                m[i * n + k] -= f * m[col * n + k];
            }
            b[i] -= f * b[col];
        }
    }
    let mut x = vec![0f64; n];
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= m[i * n + k] * x[k];
        }
        x[i] = s / m[i * n + i];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The inverse of a small matrix, column by column.
fn invert(m: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut inv = vec![0f64; n * n];
    for j in 0..n {
        let mut e = vec![0f64; n];
        e[j] = 1.0;
        let col = solve(m.to_vec(), e, n)?;
        for i in 0..n {
            inv[i * n + j] = col[i];
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_small_system() {
        let x = solve(vec![2.0, 1.0, 1.0, 3.0], vec![3.0, 5.0], 2).unwrap();
        assert!((x[0] - 0.8).abs() < 1e-12 && (x[1] - 1.4).abs() < 1e-12);
        assert!(solve(vec![0.0; 4], vec![1.0, 1.0], 2).is_none());
    }

    fn pair(a: usize, b: usize, log_ratio: f64, sigma: f64) -> PairRatio {
        PairRatio {
            a,
            b,
            log_ratio,
            variance: sigma * sigma,
        }
    }

    #[test]
    fn one_long_shutter_is_found_and_the_others_left_alone() {
        // Shot 2 of 5 runs 0.2 stops long; the ratios are exact to 0.003.
        let off = 0.2 * std::f64::consts::LN_2;
        let truth = [0.0, 0.0, off, 0.0, 0.0];
        let ratios: Vec<PairRatio> = (0..4)
            .map(|k| pair(k, k + 1, truth[k + 1] - truth[k], 0.003))
            .collect();
        let e = decide_all(&fit_corrections(5, &ratios, |r| r.log_ratio));
        assert_eq!(e[2].decision, ExposureDecision::Corrected, "{e:?}");
        assert!((e[2].applied_stops() - 0.2).abs() < 1e-9, "{e:?}");
        for k in [0, 1, 3, 4] {
            assert_eq!(e[k].applied_stops(), 0.0, "{e:?}");
        }
    }

    #[test]
    fn uncertain_or_implausible_corrections_are_not_applied() {
        assert_eq!(decide(0.05, 0.03).decision, ExposureDecision::Nominal);
        assert_eq!(decide(0.6, 0.01).decision, ExposureDecision::Implausible);
        assert_eq!(decide(0.6, 0.01).applied_stops(), 0.0);
        assert_eq!(decide(-0.1, 0.01).decision, ExposureDecision::Corrected);
        assert_eq!(
            decide(f64::NAN, 0.01).decision,
            ExposureDecision::Unmeasured
        );
    }

    #[test]
    fn a_large_spread_is_judged_in_the_gauge_that_makes_it_smallest() {
        // -0.3 and +0.3 stops are both plausible; -1.0 is not.
        let l = std::f64::consts::LN_2;
        let fit = [(0.3 * l, 1e-6), (-0.3 * l, 1e-6), (0.0, 1e-6), (-l, 1e-6)];
        let e = decide_all(&fit);
        let d: Vec<ExposureDecision> = e.iter().map(|e| e.decision).collect();
        use ExposureDecision::*;
        assert_eq!(d, [Corrected, Corrected, Nominal, Implausible], "{e:?}");
    }

    fn cell(n: usize, ratio: f64) -> Cell {
        // n samples of a = 1, b = ratio.
        let n_f = n as f64;
        Cell {
            sa: n_f,
            sb: n_f * ratio,
            saa: n_f,
            sbb: n_f * ratio * ratio,
            sab: n_f * ratio,
            n,
        }
    }

    fn cells(clean: &[(usize, usize, Cell)], halo: &[(usize, usize, Cell)]) -> PairCells {
        let mut p = PairCells {
            a: 0,
            b: 1,
            clean: [[Cell::default(); BANDS]; 3],
            halo: [[Cell::default(); BANDS]; 3],
        };
        for &(c, band, k) in clean {
            p.clean[c][band] = k;
        }
        for &(c, band, k) in halo {
            p.halo[c][band] = k;
        }
        p
    }

    #[test]
    fn the_halo_bias_is_measured_where_both_kinds_of_sample_exist() {
        let e = std::f64::consts::E;
        // One cell with both: halo reads 0.1 ln high; weighted by the
        // smaller count. A halo cell without a clean twin says nothing.
        let p = cells(
            &[(0, 0, cell(400, e)), (1, 0, cell(400, e))],
            &[(0, 0, cell(100, e * 0.1f64.exp())), (2, 1, cell(500, 1.0))],
        );
        let bias = halo_bias(&[p]).unwrap();
        assert!((bias - 0.01).abs() < 1e-9, "{bias}");
        assert!(halo_bias(&[cells(&[(0, 0, cell(400, e))], &[])]).is_none());
    }

    #[test]
    fn a_pair_seen_only_next_to_clipping_needs_cells_that_can_check_it() {
        let r = 4.0f64;
        // Clean cells win over halo ones.
        let both = cells(&[(0, 0, cell(60, r))], &[(0, 1, cell(900, 2.0 * r))]);
        let m = pair_ratio(&both, 0.0).unwrap();
        assert!((m.log_ratio - r.ln()).abs() < 1e-9);
        // Halo only, in one cell: a lamp's edge, not a measurement.
        assert!(pair_ratio(&cells(&[], &[(0, 1, cell(900, r))]), 0.0).is_none());
        // Halo only, in three cells: measured, with the halo's bias added.
        let halo = cells(
            &[],
            &[
                (0, 1, cell(900, r)),
                (1, 1, cell(900, r)),
                (2, 1, cell(900, r)),
            ],
        );
        let m = pair_ratio(&halo, 0.04).unwrap();
        assert!((m.log_ratio - r.ln()).abs() < 1e-9);
        assert!(m.variance >= 0.04, "{}", m.variance);
    }

    #[test]
    fn a_shot_without_overlap_is_unmeasured() {
        let ratios = vec![pair(0, 1, 0.1, 0.001)];
        let fit = fit_corrections(3, &ratios, |r| r.log_ratio);
        assert!(fit[2].0.is_nan());
        // Two linked shots split their difference.
        assert!((fit[1].0 - fit[0].0 - 0.1).abs() < 1e-9, "{fit:?}");
    }
}
