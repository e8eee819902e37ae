//! The noise of 8-bit shots measured, not assumed: two photographs of one
//! still picture at one exposure differ by noise alone, so the variance of
//! their difference at each level is the noise a merge of that camera's
//! JPEGs must state.
//!
//! The sensor model ([`crate::SensorNoise`]) describes a raw sensor; what a
//! JPEG carries is that noise after the camera's tone curve, plus
//! quantisation, plus the encoder's block and chroma errors, which no
//! sensor parameter predicts. Per channel the variance of a linear sample
//! `y` at level `z` (quantisation step `step(z)`) is modelled as
//! `encoding * step(z)^2 + read + shot * y`: noise of the encoding in
//! levels, read noise and photon noise in linear units. The three
//! coefficients are fitted, non-negative, to the pair's variance per level.

use crate::{Error, Pixels, ResponseCurve, Result, Shot};
use serde::{Deserialize, Serialize};

/// Noise of a camera's 8-bit shots, measured from a repeated photograph.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeasuredNoise {
    /// ISO of the measurement (read and photon noise scale with the ISO of
    /// a shot against it).
    pub iso: Option<u32>,
    /// Per channel, encoding noise (quantisation included) in levels².
    pub encoding: [f64; 3],
    /// Per channel, read noise variance in linear units (white = 1).
    pub read: [f64; 3],
    /// Per channel, photon noise: variance per unit of linear signal.
    pub shot: [f64; 3],
    /// Per channel, how many groups of levels the fit used.
    pub levels_used: [u32; 3],
}

/// Fewest pixel pairs a group of neighbouring half-levels needs to enter
/// the fit.
const MIN_PAIRS_PER_BIN: u64 = 20;
/// Fewest bins per channel: below this the pair cannot tell the three
/// terms apart.
const MIN_BINS: usize = 8;

/// Per bin sums of one channel: pairs, difference, difference², signal,
/// step².
#[derive(Clone, Copy, Default)]
struct Bin {
    n: u64,
    d: f64,
    d2: f64,
    y: f64,
    step2: f64,
}

impl MeasuredNoise {
    /// Measures the noise from two 8-bit shots of one still picture taken
    /// with the same exposure, through `curve`. Levels at or below
    /// `dark_level` and at or above `saturation_level` are left out (their
    /// noise is clipped). A global change of brightness between the two
    /// (a monitor's refresh phase) is not noise of a shot and is removed
    /// first.
    pub fn measure(
        a: &Shot,
        b: &Shot,
        curve: &ResponseCurve,
        dark_level: u8,
        saturation_level: u8,
    ) -> Result<MeasuredNoise> {
        let (Pixels::Nonlinear8(da), Pixels::Nonlinear8(db)) = (&a.pixels, &b.pixels) else {
            return Err(Error::Bracket(format!(
                "noise measurement: {} and {} must both be 8-bit shots",
                a.path.display(),
                b.path.display()
            )));
        };
        crate::shot::check_pair(a, b)?;
        let (ea, eb) = (&a.exposure, &b.exposure);
        if !ea.alike(eb) {
            return Err(Error::Bracket(format!(
                "noise measurement: {} and {} are not exposed alike ({} s vs {} s)",
                a.path.display(),
                b.path.display(),
                ea.seconds,
                eb.seconds
            )));
        }
        let lin = curve.linear_tables();
        let steps = curve.step_tables();
        let mut noise = MeasuredNoise {
            iso: ea.iso,
            encoding: [0.0; 3],
            read: [0.0; 3],
            shot: [0.0; 3],
            levels_used: [0; 3],
        };
        for c in 0..3 {
            let levels = Levels {
                lin: &lin[c],
                steps: &steps[c],
                dark: dark_level,
                saturation: saturation_level,
            };
            let rows = levels.rows(da, db, c);
            if rows.len() < MIN_BINS {
                return Err(Error::Bracket(format!(
                    "noise measurement: channel {} of {} and {} has {} groups of levels with {} or more pixels, {} are needed; photograph a picture with a wider range of levels",
                    ["R", "G", "B"][c],
                    a.path.display(),
                    b.path.display(),
                    rows.len(),
                    MIN_PAIRS_PER_BIN,
                    MIN_BINS
                )));
            }
            let coef = fit_nonnegative(&rows);
            if coef.iter().all(|&k| k <= 0.0) {
                return Err(Error::Bracket(format!(
                    "noise measurement: {} and {} are identical in channel {}: not two photographs",
                    a.path.display(),
                    b.path.display(),
                    ["R", "G", "B"][c]
                )));
            }
            noise.encoding[c] = coef[0];
            noise.read[c] = coef[1];
            noise.shot[c] = coef[2];
            noise.levels_used[c] = rows.len() as u32;
        }
        tracing::info!(
            encoding_levels = ?noise.encoding.map(f64::sqrt),
            read = ?noise.read.map(f64::sqrt),
            shot = ?noise.shot,
            "8-bit noise measured"
        );
        Ok(noise)
    }

    /// Variance of a linear sample `y` of channel `c` whose level has the
    /// quantisation step `step`, in a shot at `iso`.
    pub fn variance(&self, c: usize, y: f64, step: f64, iso: Option<u32>) -> f64 {
        let s = self.iso_scale(iso);
        self.encoding[c] * step * step + self.read[c] * s * s + self.shot[c] * s * y.max(0.0)
    }

    /// How much more gain a shot at `iso` has than the measurement.
    pub fn iso_scale(&self, iso: Option<u32>) -> f64 {
        match (iso, self.iso) {
            (Some(a), Some(b)) if a > 0 && b > 0 => a as f64 / b as f64,
            _ => 1.0,
        }
    }

    /// Checks that every coefficient is finite and non-negative, and that
    /// each channel has some noise.
    pub fn validate(&self) -> Result<()> {
        for c in 0..3 {
            let k = [self.encoding[c], self.read[c], self.shot[c]];
            if k.iter().any(|v| !(v.is_finite() && *v >= 0.0)) || k.iter().all(|&v| v == 0.0) {
                return Err(Error::invalid(
                    "noise",
                    format!(
                        "channel {}: {k:?} is not a noise model (finite, non-negative, not all zero)",
                        ["R", "G", "B"][c]
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// One channel's decoding tables and the levels a measurement leaves out.
struct Levels<'a> {
    lin: &'a [f32; crate::response::N_LEVELS],
    steps: &'a [f32; crate::response::N_LEVELS],
    dark: u8,
    saturation: u8,
}

impl Levels<'_> {
    /// Per group of neighbouring levels of channel `c`: the sample variance
    /// of one shot, its regressors `[step², 1, y]` and its degrees of
    /// freedom, from the pairs of samples both shots measured.
    fn rows(&self, da: &[u8], db: &[u8], c: usize) -> Vec<([f64; 3], f64, f64)> {
        let clipped = |z: u8| z <= self.dark || z >= self.saturation;
        let pairs = || {
            da.chunks_exact(3)
                .zip(db.chunks_exact(3))
                .map(move |(pa, pb)| (pa[c], pb[c]))
                .filter(|&(za, zb)| !clipped(za) && !clipped(zb))
        };
        let y = |z: u8| self.lin[z as usize] as f64;
        // A change of the whole picture's brightness between the two (a
        // monitor's refresh phase, a flicker) is a gain, not noise: `b` is
        // scaled to `a` before they are compared.
        let (sa, sb) = pairs().fold((0.0, 0.0), |(sa, sb), (za, zb)| (sa + y(za), sb + y(zb)));
        let gain = if sa > 0.0 && sb > 0.0 { sa / sb } else { 1.0 };
        let mut bins = vec![Bin::default(); 511];
        for (za, zb) in pairs() {
            let (ya, yb) = (y(za), y(zb));
            let (qa, qb) = (
                self.steps[za as usize] as f64,
                self.steps[zb as usize] as f64,
            );
            let bin = &mut bins[za as usize + zb as usize];
            let d = ya - gain * yb;
            bin.n += 1;
            bin.d += d;
            bin.d2 += d * d;
            bin.y += 0.5 * (ya + yb);
            bin.step2 += 0.5 * (qa * qa + qb * qb);
        }
        // Neighbouring half-levels pooled until each group holds enough
        // pairs (small pictures spread few pixels over many levels).
        let mut groups = Vec::new();
        let mut acc = Bin::default();
        for b in bins.iter().filter(|b| b.n > 0) {
            acc.n += b.n;
            acc.d += b.d;
            acc.d2 += b.d2;
            acc.y += b.y;
            acc.step2 += b.step2;
            if acc.n >= MIN_PAIRS_PER_BIN {
                groups.push(acc);
                acc = Bin::default();
            }
        }
        // The difference holds `1 + gain²` of one shot's variance.
        groups
            .iter()
            .map(|b| {
                let n = b.n as f64;
                let mean = b.d / n;
                let var = ((b.d2 / n - mean * mean) * n / (n - 1.0)).max(0.0) / (1.0 + gain * gain);
                ([b.step2 / n, 1.0, b.y / n], var, n - 1.0)
            })
            .collect()
    }
}

/// Weighted least squares of `var ~ k . x` with `k >= 0`, iterated so that
/// each bin is weighted by the inverse variance of its sample variance
/// (`2 v^2 / dof`) at the model's value: every subset of the three terms
/// is solved and the best non-negative solution kept.
fn fit_nonnegative(rows: &[([f64; 3], f64, f64)]) -> [f64; 3] {
    let mut model: Vec<f64> = rows.iter().map(|r| r.1).collect();
    let floor = {
        let mut v: Vec<f64> = model.iter().copied().filter(|&v| v > 0.0).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 10).copied().unwrap_or(1e-30) * 1e-3
    };
    let mut best = [0.0; 3];
    for _ in 0..4 {
        let weights: Vec<f64> = rows
            .iter()
            .zip(&model)
            .map(|(r, &m)| r.2 / (2.0 * m.max(floor).powi(2)))
            .collect();
        let mut best_cost = f64::INFINITY;
        for mask in 1u8..8 {
            let Some(k) = solve_subset(rows, &weights, mask) else {
                continue;
            };
            if k.iter().any(|&v| v < 0.0) {
                continue;
            }
            let cost: f64 = rows
                .iter()
                .zip(&weights)
                .map(|(r, w)| w * (dot(&k, &r.0) - r.1).powi(2))
                .sum();
            if cost < best_cost {
                best_cost = cost;
                best = k;
            }
        }
        model = rows.iter().map(|r| dot(&best, &r.0)).collect();
    }
    best
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The weighted least-squares coefficients of the terms in `mask` (others
/// zero), by the normal equations; `None` when they are singular.
fn solve_subset(rows: &[([f64; 3], f64, f64)], weights: &[f64], mask: u8) -> Option<[f64; 3]> {
    let terms: Vec<usize> = (0..3).filter(|t| mask & (1 << t) != 0).collect();
    let m = terms.len();
    // Columns scaled to unit size so that step² (~1e-6) and 1 sit in one
    // well-conditioned system.
    let scale: Vec<f64> = terms
        .iter()
        .map(|&t| {
            let s = rows.iter().map(|r| r.0[t].abs()).fold(0.0, f64::max);
            if s > 0.0 {
                1.0 / s
            } else {
                0.0
            }
        })
        .collect();
    if scale.contains(&0.0) {
        return None;
    }
    let mut a = vec![vec![0.0; m + 1]; m];
    for (r, &w) in rows.iter().zip(weights) {
        for i in 0..m {
            let xi = r.0[terms[i]] * scale[i];
            for j in 0..m {
                a[i][j] += w * xi * r.0[terms[j]] * scale[j];
            }
            a[i][m] += w * xi * r.1;
        }
    }
    // Gaussian elimination with partial pivoting on an m x m system.
    for col in 0..m {
        let pivot = (col..m).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, pivot);
        for row in 0..m {
            if row != col {
                let f = a[row][col] / a[col][col];
                for k in col..=m {
                    a[row][k] -= f * a[col][k];
                }
            }
        }
    }
    let mut k = [0.0; 3];
    for (i, &t) in terms.iter().enumerate() {
        k[t] = a[i][m] / a[i][i] * scale[i];
        if !k[t].is_finite() {
            return None;
        }
    }
    Some(k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Exposure, TimeSource};

    /// A gamma-2.2 camera's two 8-bit shots of a ramp, with the given
    /// noise: photon (per unit of linear signal), read (linear std) and
    /// encoding (levels std), drawn by a generator of this test's own.
    fn pair(shot: f64, read: f64, levels: f64) -> (Shot, Shot, ResponseCurve) {
        let curve =
            ResponseCurve::from_fn("gamma", |z| ((z as f64 + 0.5) / 256.0).powf(2.2)).unwrap();
        let (w, h) = (512usize, 256usize);
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut gauss = move || {
            // Box-Muller over a xorshift generator.
            let mut u = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (u1, u2) = (u(), u());
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let mut shots = Vec::new();
        for name in ["a", "b"] {
            let mut data = Vec::with_capacity(w * h * 3);
            for _y in 0..h {
                for x in 0..w {
                    let truth = 0.002 + 0.9 * (x as f64 / w as f64).powi(2);
                    for _c in 0..3 {
                        let y = truth + (shot * truth + read * read).sqrt() * gauss();
                        let level = 256.0 * y.max(0.0).powf(1.0 / 2.2) - 0.5 + levels * gauss();
                        data.push(level.round().clamp(0.0, 255.0) as u8);
                    }
                }
            }
            shots.push(Shot {
                path: name.into(),
                width: w,
                height: h,
                exposure: Exposure {
                    seconds: 0.25,
                    label: None,
                    iso: Some(100),
                    aperture: Some(8.0),
                    source: TimeSource::Exif,
                },
                pixels: Pixels::Nonlinear8(data),
            });
        }
        let b = shots.pop().unwrap();
        let a = shots.pop().unwrap();
        (a, b, curve)
    }

    #[test]
    fn the_three_terms_are_recovered_from_a_pair() {
        let (shot, read, levels) = (2e-4, 2e-3, 0.8);
        let (a, b, curve) = pair(shot, read, levels);
        let n = MeasuredNoise::measure(&a, &b, &curve, 0, 254).unwrap();
        n.validate().unwrap();
        let steps = curve.step_tables();
        let lin = curve.linear_tables();
        // The stated variance at mid and high levels within 15 % of the
        // truth (quantisation adds 1/12 level² to the encoding term).
        for z in [60usize, 128, 200, 240] {
            let (y, s) = (lin[1][z] as f64, steps[1][z] as f64);
            let truth = shot * y + read * read + (levels * levels + 1.0 / 12.0) * s * s;
            let got = n.variance(1, y, s, Some(100));
            assert!(
                (got / truth - 1.0).abs() < 0.15,
                "z {z}: {got:e} vs {truth:e}, {n:?}"
            );
        }
        // Twice the ISO: photon and read noise grow, encoding does not.
        assert!(n.variance(1, 0.5, 0.0, Some(200)) > 1.9 * n.variance(1, 0.5, 0.0, Some(100)));
    }

    #[test]
    fn identical_or_unlike_shots_are_refused_with_the_reason() {
        let (a, mut b, curve) = pair(2e-4, 2e-3, 0.8);
        let e = MeasuredNoise::measure(&a, &a, &curve, 0, 254).unwrap_err();
        assert!(e.to_string().contains("identical"), "{e}");
        b.exposure.seconds = 0.5;
        let e = MeasuredNoise::measure(&a, &b, &curve, 0, 254).unwrap_err();
        assert!(e.to_string().contains("not exposed alike"), "{e}");
        let flat = Shot {
            pixels: Pixels::Nonlinear8(vec![128; a.width * a.height * 3]),
            ..a.clone()
        };
        let e = MeasuredNoise::measure(&flat, &flat, &curve, 0, 254).unwrap_err();
        assert!(e.to_string().contains("wider range of levels"), "{e}");
    }
}
