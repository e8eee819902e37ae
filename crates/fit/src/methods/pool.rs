//! Spatial coherence ([`super::FitOptions::pool`]): neighbouring camera
//! pixels of one surface see one lobe, each with its own amplitude (the
//! texture). Their joint fit, a shared support with per-pixel amplitudes,
//! minimises `sum_q e_q(S) / sigma_q^2` with `e_q(S) = pure_q + |F M_q -
//! R_q F m_S|^2`, which is, up to a constant, `W |f_bar - F m_S|^2` with
//! `f_bar` the mean of the neighbours' normalised `F M_q / R_q` weighted by
//! their precisions `w_q = R_q^2 / sigma_q^2` and `W = sum_q w_q`. So the
//! joint fit is the fast method's closed form on the pooled normalised
//! moments, with noise `1 / W`: nothing is blurred but the lobe's shape,
//! and the amplitude stays the pixel's own.
//!
//! Edges: who joins is a bias-variance rule on the stated noise. Averaging
//! a neighbour's shape into the pixel's lowers the expected squared error
//! of the shape if and only if their true shapes differ by less than the
//! noise of the difference, `dof (1 / w_p + 1 / w_q)` with `dof = rank -
//! 1` (normalising removes the solid reading's direction); `|f_q - f_p|^2`
//! less that noise estimates the squared difference without bias, so a
//! neighbour joins where `|f_q - f_p|^2 <= 2 dof (1 / w_p + 1 / w_q)`, and
//! the pooled shape is kept only where, by the same rule, it is nearer the
//! pixel's true shape than its own estimate. A mirror pixel beside the
//! floor, or a lobe that moves across the pixels of a curved surface
//! faster than the noise, is fitted alone.

use super::ctx::{Ctx, PixelData};
use crate::moments::Moments;

/// One camera pixel's lobe shape: its normalised moments `M / R`, their
/// reading-space coordinates `F M / R`, and their precision `R^2 /
/// sigma^2` (zero where the pixel has no positive solid reading). `f32`:
/// the pooled shape needs no more, and a side's samples stay small.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct ShapeSample {
    n: [f32; 6],
    f: [f32; 6],
    w: f32,
}

impl ShapeSample {
    pub(super) fn of(d: &PixelData) -> ShapeSample {
        let r = d.m[0];
        let w = r * r / d.sigma2;
        if !(r > 0.0 && r.is_finite() && w.is_finite() && w > 0.0) {
            return ShapeSample::default();
        }
        let inv = 1.0 / r;
        ShapeSample {
            n: d.m.0.map(|x| (x * inv) as f32),
            f: d.fm.map(|x| (x * inv) as f32),
            w: w as f32,
        }
    }
}

/// The shapes of every camera pixel of one patch, row-major.
pub(super) struct ShapeMap {
    samples: Vec<ShapeSample>,
    width: usize,
    /// The agreement band in units of the difference's variance per
    /// degree of freedom: `2 dof`.
    band: f64,
}

impl ShapeMap {
    /// `sample(p)` for every pixel `p < n_pixels` of an image `width` wide.
    pub(super) fn new(
        ctx: &Ctx<'_>,
        n_pixels: usize,
        width: usize,
        sample: impl Fn(usize) -> ShapeSample + Sync + Send,
    ) -> ShapeMap {
        use rayon::prelude::*;
        let samples = (0..n_pixels)
            .into_par_iter()
            .with_min_len(4096)
            .map(sample)
            .collect();
        // The shape's degrees of freedom: the rank less the solid reading.
        let dof = (ctx.basis.rank as f64 - 1.0).max(1.0);
        ShapeMap {
            samples,
            width: width.max(1),
            band: 2.0 * dof,
        }
    }

    /// The joint data of pixel `p` and its agreeing neighbours in the 3x3
    /// window, in normalised units (solid reading 1, noise `1 / W`), and
    /// their pooled normalised moments; `None` where no neighbour agrees
    /// (the pixel is fitted alone, as without pooling).
    pub(super) fn joint(&self, ctx: &Ctx<'_>, p: usize, own: &PixelData) -> Option<PixelData> {
        let c = self.samples.get(p)?;
        if c.w <= 0.0 {
            return None;
        }
        let (x, y) = (p % self.width, p / self.width);
        let rows = self.samples.len().div_ceil(self.width);
        let var_c = 1.0 / c.w as f64;
        let own_f = c.f.map(|v| v as f64);
        let mut sum_w = c.w as f64;
        let mut sum_n = c.n.map(|v| v as f64 * sum_w);
        let mut joined = 0;
        for qy in y.saturating_sub(1)..(y + 2).min(rows) {
            for qx in x.saturating_sub(1)..(x + 2).min(self.width) {
                let q = qy * self.width + qx;
                let Some(s) = self.samples.get(q).filter(|_| q != p) else {
                    continue;
                };
                if s.w <= 0.0 {
                    continue;
                }
                let d2: f64 = (0..6).map(|j| (own_f[j] - s.f[j] as f64).powi(2)).sum();
                if d2 <= self.band * (var_c + 1.0 / s.w as f64) {
                    let w = s.w as f64;
                    sum_w += w;
                    for (acc, v) in sum_n.iter_mut().zip(s.n) {
                        *acc += w * v as f64;
                    }
                    joined += 1;
                }
            }
        }
        if joined == 0 {
            return None;
        }
        let n = Moments(sum_n.map(|v| v / sum_w));
        let fm = ctx.f_of(&n);
        // The pooled shape as a whole must be nearer the pixel's true one
        // than its own estimate: its estimated squared bias below the
        // variance it removes, `dof (1 / w_p - 1 / W)`.
        let d2: f64 = (0..6).map(|j| (fm[j] - own_f[j]).powi(2)).sum();
        if d2 > self.band * (var_c - 1.0 / sum_w) {
            return None;
        }
        // The pixel's own unexplainable part, in the joint noise's units.
        let pure = own.pure / own.sigma2 / sum_w;
        let explained: f64 = fm.iter().map(|v| v * v).sum();
        Some(PixelData {
            m: n,
            fm,
            pure,
            yy: pure + explained,
            sigma2: 1.0 / sum_w,
        })
    }
}
