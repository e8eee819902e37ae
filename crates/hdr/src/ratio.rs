//! Exposure-ratio estimation: the true ratios between shots, measured from
//! pixels that both shots of a pair saw well exposed.
//!
//! Shutter labels are nominal and shutters are not exact, so each pair of
//! neighbouring exposures gives a measured ratio `Σ y_b / Σ y_a` over their
//! well-exposed overlap. The log exposures are then the least-squares fit to
//! all measured ratios (weighted by overlap size), with a weak pull towards
//! the nominal times that fixes the overall scale: the corrected times keep
//! the nominal times' geometric mean.

use crate::merge::{MergeOptions, Prepared};
use crate::response::ResponseCurve;
use crate::shot::Shot;
use rayon::prelude::*;

/// Fewest overlapping samples for a pair's ratio to be used.
const MIN_OVERLAP: usize = 200;
/// Most pixels looked at per pair (a regular subsample beyond that).
const MAX_PIXELS: usize = 250_000;

/// A measured ratio between two shots.
struct PairRatio {
    a: usize,
    b: usize,
    log_ratio: f64,
    weight: f64,
}

/// Corrected effective exposures, in the order of `shots`.
pub(crate) fn estimate_exposures(shots: &[Prepared], n_pixels: usize) -> Vec<f64> {
    let n = shots.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| shots[a].tau.total_cmp(&shots[b].tau));
    let mut pairs = Vec::new();
    for (k, &a) in order.iter().enumerate() {
        for &b in order.iter().skip(k + 1).take(2) {
            pairs.push((a, b));
        }
    }
    let stride = n_pixels.div_ceil(MAX_PIXELS).max(1);
    let ratios: Vec<PairRatio> = pairs
        .par_iter()
        .filter_map(|&(a, b)| {
            pair_ratio(&shots[a], &shots[b], n_pixels, stride).map(|(r, w)| PairRatio {
                a,
                b,
                log_ratio: r.ln(),
                weight: w,
            })
        })
        .collect();
    let log_nominal: Vec<f64> = shots.iter().map(|s| s.tau.ln()).collect();
    if ratios.is_empty() {
        tracing::warn!("no well-exposed overlap between shots: nominal exposure times kept");
        return shots.iter().map(|s| s.tau).collect();
    }
    let w_max = ratios.iter().map(|r| r.weight).fold(0.0, f64::max);
    let prior = 1e-4 * w_max;
    // Normal equations of: sum w (u_b - u_a - r)^2 + prior sum (u_i - l_i)^2.
    let mut m = vec![0f64; n * n];
    let mut rhs = vec![0f64; n];
    for i in 0..n {
        m[i * n + i] += prior;
        rhs[i] += prior * log_nominal[i];
    }
    for r in &ratios {
        let (a, b, w) = (r.a, r.b, r.weight);
        m[a * n + a] += w;
        m[b * n + b] += w;
        m[a * n + b] -= w;
        m[b * n + a] -= w;
        rhs[b] += w * r.log_ratio;
        rhs[a] -= w * r.log_ratio;
    }
    let Some(u) = solve(m, rhs, n) else {
        return shots.iter().map(|s| s.tau).collect();
    };
    u.iter()
        .zip(shots)
        .map(|(u, s)| {
            let t = u.exp();
            let stops = (t / s.tau).log2();
            if stops.abs() > 0.5 {
                tracing::warn!(
                    stops,
                    "exposure differs from its label by more than half a stop"
                );
            }
            if t.is_finite() && t > 0.0 {
                t
            } else {
                s.tau
            }
        })
        .collect()
}

/// The exposure times of a bracket (seconds, in the order of `shots`) as
/// measured from the images: what the merge uses when
/// [`MergeOptions::estimate_ratios`] is set. 8-bit shots need `curve`.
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
    let prepared = crate::merge::prepare(shots, curve, options)?;
    let n_pixels = shots[0].width * shots[0].height;
    let taus = if prepared.len() > 1 {
        estimate_exposures(&prepared, n_pixels)
    } else {
        prepared.iter().map(|p| p.tau).collect()
    };
    // Back from effective exposure (scaled to the reference ISO and
    // aperture) to each shot's own seconds.
    Ok(taus
        .iter()
        .zip(&prepared)
        .zip(shots)
        .map(|((t, p), s)| s.exposure.seconds * t / p.tau)
        .collect())
}

/// `Σ y_b / Σ y_a` over samples well exposed in both, with the count.
fn pair_ratio(a: &Prepared, b: &Prepared, n_pixels: usize, stride: usize) -> Option<(f64, f64)> {
    let (mut sa, mut sb, mut count) = (0f64, 0f64, 0usize);
    for p in (0..n_pixels).step_by(stride) {
        for c in 0..3 {
            let (Some(ya), Some(yb)) = (a.valid(p, c), b.valid(p, c)) else {
                continue;
            };
            let (ya, yb) = (ya as f64, yb as f64);
            let lo_a = (20.0 * a.floor).max(0.02);
            let lo_b = (20.0 * b.floor).max(0.02);
            if ya > lo_a && yb > lo_b && ya < 0.8 * a.y_sat[c] && yb < 0.8 * b.y_sat[c] {
                sa += ya;
                sb += yb;
                count += 1;
            }
        }
    }
    (count >= MIN_OVERLAP && sa > 0.0 && sb > 0.0).then(|| {
        let r = (sb / sa) * 1.0;
        (r, count as f64)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_small_system() {
        let x = solve(vec![2.0, 1.0, 1.0, 3.0], vec![3.0, 5.0], 2).unwrap();
        assert!((x[0] - 0.8).abs() < 1e-12 && (x[1] - 1.4).abs() < 1e-12);
        assert!(solve(vec![0.0; 4], vec![1.0, 1.0], 2).is_none());
    }
}
