//! The exposure planner: the fewest shutter speeds from the camera's set
//! whose merge reaches a target signal-to-noise ratio over a radiance range.
//!
//! The range comes from a metering shot or the previous merge
//! ([`RadianceStats`]). Under the noise model of [`SensorNoise`], a merge of
//! exposures `τ_i` has at radiance `X` the SNR
//! `X * sqrt(Σ τ_i^2 / Var[y](X τ_i))` over the shots that do not saturate.
//! Adding a shot never lowers it, so a greedy choice of the speed that
//! covers the most still-uncovered radiance levels gives a short bracket.

use crate::error::{Error, Result};
use crate::merge::{merge_bracket, Confidence, MergeOptions};
use crate::noise::SensorNoise;
use crate::response::ResponseCurve;
use crate::shot::Shot;
use hemi::{RgbImage, ShutterSpeed};
use serde::Serialize;

/// The radiance range a bracket must cover, in the merge's unit
/// (full-scale fraction per second).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RadianceStats {
    /// Lowest radiance that must be measured.
    pub min: f64,
    /// Highest radiance that must be measured.
    pub max: f64,
    /// Whether the source saturated, so that `max` is a guess
    /// (the bound plus headroom).
    pub top_clipped: bool,
    /// Radiance deciles (10 %, 20 %, … 90 %) of the source, for reports.
    pub deciles: Vec<f64>,
}

impl RadianceStats {
    /// A range given directly.
    pub fn new(min: f64, max: f64) -> Result<RadianceStats> {
        if !(min.is_finite() && max.is_finite() && min > 0.0 && max >= min) {
            return Err(Error::invalid(
                "radiance range",
                format!("[{min}, {max}] is not a positive range"),
            ));
        }
        Ok(RadianceStats {
            min,
            max,
            top_clipped: false,
            deciles: Vec::new(),
        })
    }

    /// The range of a merged image: the `low_quantile` of its positive
    /// channel values up to the `high_quantile`. Pixels flagged dark are
    /// left out; pixels flagged saturated (relvar [`crate::RELVAR_SATURATED`])
    /// raise the top by `headroom_stops` above their bound.
    pub fn from_image(
        image: &RgbImage,
        low_quantile: f64,
        high_quantile: f64,
        headroom_stops: f64,
    ) -> Result<RadianceStats> {
        let flags = image.relvar.as_deref();
        let mut values = Vec::with_capacity(image.data.len() * 3);
        let mut clipped_top = 0f64;
        for (i, p) in image.data.iter().enumerate() {
            let rv = flags.map(|f| f[i]).unwrap_or(0.0);
            if rv >= crate::merge::RELVAR_DARK {
                continue;
            }
            if rv >= crate::merge::RELVAR_SATURATED {
                clipped_top = clipped_top.max(p.iter().copied().fold(0.0, f32::max) as f64);
            }
            values.extend(
                p.iter()
                    .map(|&v| v as f64)
                    .filter(|v| v.is_finite() && *v > 0.0),
            );
        }
        if values.is_empty() {
            return Err(Error::invalid(
                "radiance",
                "the image has no positive measured value",
            ));
        }
        values.sort_unstable_by(f64::total_cmp);
        let q = |f: f64| values[((values.len() - 1) as f64 * f.clamp(0.0, 1.0)).round() as usize];
        let min = q(low_quantile);
        let mut max = q(high_quantile);
        let top_clipped = clipped_top > 0.0;
        if top_clipped {
            max = max.max(clipped_top * 2f64.powf(headroom_stops.max(0.0)));
        }
        let mut stats = RadianceStats::new(min, max.max(min))?;
        stats.top_clipped = top_clipped;
        stats.deciles = (1..10).map(|k| q(k as f64 / 10.0)).collect();
        Ok(stats)
    }

    /// The range seen by one metering shot (merged on its own).
    pub fn from_shot(
        shot: &Shot,
        curve: Option<&ResponseCurve>,
        options: &MergeOptions,
        headroom_stops: f64,
    ) -> Result<RadianceStats> {
        let single = MergeOptions {
            estimate_ratios: false,
            ..options.clone()
        };
        let merged = merge_bracket(std::slice::from_ref(shot), curve, &single)?;
        let n_sat = merged
            .confidence
            .iter()
            .filter(|c| **c == Confidence::Saturated)
            .count();
        tracing::debug!(n_sat, "metering shot");
        RadianceStats::from_image(&merged.image, 0.01, 0.9999, headroom_stops)
    }
}

/// Settings of the planner beyond the target SNR.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanOptions {
    /// ISO the bracket will be shot at (`None`: 100).
    pub iso: Option<u32>,
    /// Fraction of full scale treated as saturated.
    pub saturation: f64,
    /// Upper limit on the number of shots.
    pub max_shots: usize,
    /// Radiance levels checked per stop.
    pub levels_per_stop: usize,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            iso: None,
            saturation: 0.98,
            max_shots: 24,
            levels_per_stop: 4,
        }
    }
}

/// Expected SNR at one radiance level.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlannedLevel {
    /// Radiance (full-scale fraction per second).
    pub radiance: f64,
    /// Expected SNR of the merge there.
    pub snr: f64,
    /// Shots of the plan that do not saturate there.
    pub n_shots: usize,
}

/// A planned bracket.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BracketPlan {
    /// Shutter speeds to shoot, shortest first (a speed may repeat, to
    /// average when one exposure cannot reach the SNR).
    pub speeds: Vec<ShutterSpeed>,
    /// Expected SNR over the range, lowest radiance first.
    pub levels: Vec<PlannedLevel>,
    /// Whether every level reaches the target.
    pub covered: bool,
    /// The target asked for.
    pub target_snr: f64,
    /// The lowest expected SNR over the range.
    pub min_snr: f64,
}

/// Expected SNR at `radiance` of a merge of `speeds`.
pub fn expected_snr(
    radiance: f64,
    speeds: &[ShutterSpeed],
    noise: &SensorNoise,
    options: &PlanOptions,
) -> (f64, usize) {
    let mut info = 0.0;
    let mut used = 0;
    for s in speeds {
        let t = s.seconds();
        let y = radiance * t;
        if y >= options.saturation {
            continue;
        }
        used += 1;
        info += t * t / noise.variance(y, options.iso);
    }
    (radiance * info.sqrt(), used)
}

/// Plans a bracket with [`PlanOptions::default`].
pub fn plan_bracket(
    stats: &RadianceStats,
    noise: &SensorNoise,
    target_snr: f64,
    allowed: &[ShutterSpeed],
) -> Result<BracketPlan> {
    plan_bracket_with(stats, noise, target_snr, allowed, &PlanOptions::default())
}

/// Plans the fewest exposures from `allowed` that give at least
/// `target_snr` at every radiance in `stats` (greedy), or, when that cannot
/// be reached, the best found within `max_shots` with `covered = false`.
pub fn plan_bracket_with(
    stats: &RadianceStats,
    noise: &SensorNoise,
    target_snr: f64,
    allowed: &[ShutterSpeed],
    options: &PlanOptions,
) -> Result<BracketPlan> {
    noise.validate()?;
    if !(target_snr.is_finite() && target_snr > 0.0) {
        return Err(Error::invalid(
            "snr",
            format!("{target_snr} is not a positive SNR"),
        ));
    }
    if allowed.is_empty() {
        return Err(Error::invalid("speeds", "no shutter speed allowed"));
    }
    RadianceStats::new(stats.min, stats.max)?;
    let stops = (stats.max / stats.min).log2();
    let n_levels = ((stops * options.levels_per_stop.max(1) as f64).ceil() as usize + 1).max(2);
    let levels: Vec<f64> = (0..n_levels)
        .map(|k| stats.min * 2f64.powf(stops * k as f64 / (n_levels - 1) as f64))
        .collect();
    let mut candidates = allowed.to_vec();
    candidates.sort();
    candidates.dedup();
    let score = |speeds: &[ShutterSpeed]| -> (usize, f64) {
        let mut covered = 0;
        let mut partial = 0.0;
        for &x in &levels {
            let snr = expected_snr(x, speeds, noise, options).0;
            if snr >= target_snr {
                covered += 1;
            }
            partial += (snr / target_snr).min(1.0);
        }
        (covered, partial)
    };
    let mut chosen: Vec<ShutterSpeed> = Vec::new();
    let mut best = score(&chosen);
    while best.0 < levels.len() && chosen.len() < options.max_shots {
        let mut step_best: Option<(ShutterSpeed, (usize, f64))> = None;
        for &c in &candidates {
            let mut trial = chosen.clone();
            trial.push(c);
            let s = score(&trial);
            let better = match &step_best {
                None => true,
                Some((_, b)) => s.0 > b.0 || (s.0 == b.0 && s.1 > b.1 + 1e-12),
            };
            if better {
                step_best = Some((c, s));
            }
        }
        match step_best {
            Some((c, s)) if s.0 > best.0 || s.1 > best.1 + 1e-9 => {
                chosen.push(c);
                best = s;
            }
            _ => break,
        }
    }
    // Greedy picks can become redundant once later shots arrive: drop them.
    if best.0 == levels.len() {
        for k in (0..chosen.len()).rev() {
            let mut fewer = chosen.clone();
            fewer.remove(k);
            if score(&fewer).0 == levels.len() {
                chosen = fewer;
            }
        }
    }
    chosen.sort();
    let planned: Vec<PlannedLevel> = levels
        .iter()
        .map(|&x| {
            let (snr, n_shots) = expected_snr(x, &chosen, noise, options);
            PlannedLevel {
                radiance: x,
                snr,
                n_shots,
            }
        })
        .collect();
    let min_snr = planned.iter().map(|l| l.snr).fold(f64::INFINITY, f64::min);
    Ok(BracketPlan {
        covered: best.0 == levels.len(),
        speeds: chosen,
        levels: planned,
        target_snr,
        min_snr,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all() -> Vec<ShutterSpeed> {
        ShutterSpeed::all().collect()
    }

    #[test]
    fn narrow_range_needs_one_shot_wide_range_more() {
        let noise = SensorNoise::default();
        let narrow = RadianceStats::new(10.0, 40.0).unwrap();
        let p = plan_bracket(&narrow, &noise, 20.0, &all()).unwrap();
        assert!(p.covered);
        assert_eq!(p.speeds.len(), 1, "{:?}", p.speeds);
        let wide = RadianceStats::new(0.01, 1000.0).unwrap();
        let q = plan_bracket(&wide, &noise, 20.0, &all()).unwrap();
        assert!(q.covered && q.speeds.len() > 1 && q.min_snr >= 20.0);
        // Each shot is needed: dropping any one leaves a level uncovered.
        for k in 0..q.speeds.len() {
            let mut fewer = q.speeds.clone();
            fewer.remove(k);
            let low = q.levels.iter().any(|l| {
                expected_snr(l.radiance, &fewer, &noise, &PlanOptions::default()).0 < 20.0
            });
            assert!(low, "shot {k} is redundant in {:?}", q.speeds);
        }
    }

    #[test]
    fn unreachable_target_is_reported_not_hidden() {
        let noise = SensorNoise::default();
        let stats = RadianceStats::new(1e-6, 1.0).unwrap();
        let only_fast = [ShutterSpeed::from_label("1/4000").unwrap()];
        let p = plan_bracket(&stats, &noise, 10.0, &only_fast).unwrap();
        assert!(!p.covered);
        assert!(p.min_snr < 10.0);
        assert!(plan_bracket(&stats, &noise, -1.0, &only_fast).is_err());
        assert!(RadianceStats::new(2.0, 1.0).is_err());
    }
}
