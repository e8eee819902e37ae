//! The per-patch context every method shares: the pattern basis in moment
//! space, the tables that make a support's moments a few lookups, and one
//! pixel's readings in moment space.

use super::bands::Bands;
use super::options::FitOptions;
use crate::basis::PatternBasis;
use crate::moments::Moments;
use crate::smooth::SmoothFrame;
use crate::stats::PatchStats;
use crate::support::{axis_variance, axis_width, PatchFrame, Support};

/// Pixels the fast method's row loop sums at once ([`Ctx::pixel_data_block`]).
pub(super) const PIXEL_BLOCK: usize = 256;

/// What one pixel's readings say, in moment space.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct PixelData {
    /// Luminance moments `G^+ b_Y`.
    pub(super) m: Moments,
    /// `F M` (reading-space coordinates of `M`).
    pub(super) fm: [f64; 6],
    /// Residual no model can remove.
    pub(super) pure: f64,
    /// `sum_k Y_k^2`.
    pub(super) yy: f64,
    /// Mean noise variance per reading.
    pub(super) sigma2: f64,
}

pub(super) struct Ctx<'a> {
    pub(super) basis: &'a PatternBasis,
    pub(super) frame: PatchFrame,
    pub(super) opts: &'a FitOptions,
    pub(super) whole: Support,
    pub(super) whole_m: Moments,
    /// `F` times the whole patch's moments (its shape in reading space).
    pub(super) whole_f: [f64; 6],
    /// Per axis (u, then v): `sum_{i < n} (i + 1/2)^2 / len^2` for
    /// `n = 0..=len`, so a support's moments need no division.
    pub(super) sq_u: Vec<f64>,
    pub(super) sq_v: Vec<f64>,
    /// `1 / n` for `n = 0..=max(w, h)` (entry 0 unused).
    pub(super) recip: Vec<f64>,
    /// `1 / (2 w)`, `1 / (2 h)`.
    pub(super) half_inv: [f64; 2],
    /// Per pattern `G^+ a_k`: the least-squares moments are `sum_k Y_k G^+ a_k`,
    /// so readings in memory go to moments without the 18 sums of `A^T L`.
    pub(super) lum_w: Vec<Moments>,
    /// The factor `F` transposed (columns), for [`Ctx::f_of`].
    pub(super) factor_t: [[f64; 6]; 6],
    /// The chi-square band of a support's error, in noise variances
    /// ([`Ctx::misfit`]).
    pub(super) misfit_band: f64,
    /// Whether the fast method tries sheared supports (option on and an
    /// identifiable set).
    pub(super) shear: bool,
    /// Whether the fast method's guarded refinement runs: asked for, or
    /// implied by selection on an aspect-free set ([`FitOptions::refine`]).
    pub(super) refine: bool,
    /// Selection's decision bands (with [`FitOptions::select`]).
    pub(super) bands: Option<Bands>,
    /// The smooth model's algebra, where selection may choose it: an
    /// identifiable set and a patch of at least 3x3 pixels.
    pub(super) smooth: Option<SmoothFrame>,
}

impl Ctx<'_> {
    #[inline(always)]
    pub(super) fn f_of(&self, x: &Moments) -> [f64; 6] {
        // Column by column: six independent lanes the compiler vectorises.
        let mut out = [0.0f64; 6];
        for (col, xi) in self.factor_t.iter().zip(x.as_array()) {
            for k in 0..6 {
                out[k] += col[k] * xi;
            }
        }
        out
    }

    pub(super) fn pixel_data(&self, stats: &PatchStats, p: usize) -> (PixelData, [f32; 3]) {
        let (by, yy, noise) = stats.luminance(p);
        let r_rgb: [f32; 3] = std::array::from_fn(|c| {
            let b = stats.channel(p, c);
            let m0: f64 = (0..6).map(|j| self.basis.gram_pinv[0][j] * b[j]).sum();
            finite(m0.max(0.0))
        });
        (
            self.pixel_data_of(self.basis.moments(&by), yy, noise),
            r_rgb,
        )
    }

    /// [`Ctx::pixel_data`] straight from the readings of pixel `p` (one
    /// slice per pattern): one pass, f64 sums, no per-channel moments.
    #[inline]
    pub(super) fn pixel_data_readings(
        &self,
        images: &[&[[f32; 3]]],
        relvars: &[Option<&[f32]>],
        p: usize,
    ) -> (PixelData, [f32; 3]) {
        let mut one = [(PixelData::default(), [0.0f32; 3])];
        self.pixel_data_block::<1>(images, relvars, p, &mut one);
        one[0]
    }

    /// [`Ctx::pixel_data_readings`] for the pixels `start..start + out.len()`
    /// (at most `B`) at once, pattern by pattern over contiguous pixels (so
    /// the sums vectorise across pixels); each pixel's sums run over the
    /// patterns in the same order whatever `B`, so every block length gives
    /// the same results to the last bit.
    #[inline(always)]
    pub(super) fn pixel_data_block<const B: usize>(
        &self,
        images: &[&[[f32; 3]]],
        relvars: &[Option<&[f32]>],
        start: usize,
        out: &mut [(PixelData, [f32; 3])],
    ) {
        let n = out.len().min(B);
        let mut m = [[0.0f64; B]; 6];
        let mut rgb = [[0.0f64; B]; 3];
        let mut yy = [0.0f64; B];
        let mut noise = [0.0f64; B];
        for ((img, rv), w) in images.iter().zip(relvars).zip(&self.lum_w) {
            let img = &img[start..start + n];
            let mut y = [0.0f64; B];
            for (i, px) in img.iter().enumerate() {
                let l = px.map(|c| if c.is_finite() { c as f64 } else { 0.0 });
                y[i] = (l[0] + l[1] + l[2]) * (1.0 / 3.0);
                for c in 0..3 {
                    rgb[c][i] += w[0] * l[c];
                }
            }
            for j in 0..6 {
                let wj = w[j];
                for i in 0..n {
                    m[j][i] += wj * y[i];
                }
            }
            for i in 0..n {
                yy[i] += y[i] * y[i];
            }
            if let Some(rv) = rv {
                for (i, &r) in rv[start..start + n].iter().enumerate() {
                    // As in [`PatchStats::add`]: a huge or non-finite relvar
                    // is "very noisy", not infinity.
                    let r = if r.is_finite() {
                        r.clamp(0.0, 1e6)
                    } else {
                        1e6
                    };
                    noise[i] += r as f64 * y[i] * y[i];
                }
            }
        }
        for (i, o) in out.iter_mut().enumerate().take(n) {
            let mi = Moments(std::array::from_fn(|j| m[j][i]));
            *o = (
                self.pixel_data_of(mi, yy[i], noise[i]),
                std::array::from_fn(|c| finite(rgb[c][i].max(0.0))),
            );
        }
    }

    #[inline]
    pub(super) fn pixel_data_of(&self, m: Moments, yy: f64, noise: f64) -> PixelData {
        let fm = self.f_of(&m);
        let explained: f64 = fm.iter().map(|x| x * x).sum();
        let k = self.basis.n_patterns() as f64;
        let sigma2 = (noise + k * self.opts.noise_floor * self.opts.noise_floor) / k;
        PixelData {
            m,
            fm,
            pure: (yy - explained).max(0.0),
            yy,
            sigma2: sigma2.max(1e-30),
        }
    }

    /// [`Support::moments`] from the tables (the searches' inner loop:
    /// multiplications and lookups only).
    #[inline]
    pub(super) fn support_moments(&self, s: Support) -> Moments {
        let (x0, x1, y0, y1) = (s.x0 as usize, s.x1 as usize, s.y0 as usize, s.y1 as usize);
        let mu = (x0 + x1) as f64 * self.half_inv[0];
        let mv = (y0 + y1) as f64 * self.half_inv[1];
        let muu = (self.sq_u[x1] - self.sq_u[x0]) * self.recip[x1 - x0];
        let mvv = (self.sq_v[y1] - self.sq_v[y0]) * self.recip[y1 - y0];
        Moments([1.0, mu, mv, muu, mu * mv, mvv])
    }

    /// Residual of `r` times the support's moments.
    #[inline]
    pub(super) fn residual(&self, d: &PixelData, r: f64, s: Support) -> f64 {
        self.residual_of(d, r, &self.support_moments(s))
    }

    /// Residual of `r` times the normalised moments `ms` of any support.
    #[inline]
    pub(super) fn residual_of(&self, d: &PixelData, r: f64, ms: &Moments) -> f64 {
        let fs = self.f_of(ms);
        let e: f64 = d.fm.iter().zip(&fs).map(|(a, b)| (a - r * b).powi(2)).sum();
        d.pure + e
    }

    /// Whether a support's error `e` exceeds what the noise explains (the
    /// chi-square band of the selection test).
    #[inline(always)]
    pub(super) fn misfit(&self, d: &PixelData, e: f64) -> bool {
        e > d.sigma2 * self.misfit_band
    }

    /// Whether a rectangle is the only one with its readings under a set
    /// that sees `var_u + var_v` only: no other split fits in the patch.
    pub(super) fn ridge_is_point(&self, s: &Support) -> bool {
        if self.basis.identifies_aspect() {
            return true;
        }
        let (w, h) = (self.frame.w as f64, self.frame.h as f64);
        // Moments from the tables (no divisions): this runs for every pixel.
        let [_, mu, mv, muu, _, mvv] = self.support_moments(*s).0;
        let total = (muu - mu * mu) + (mvv - mv * mv);
        let cu = mu * w;
        let cv = mv * h;
        let max_var = |c: f64, len: f64| axis_variance((2.0 * c.min(len - c)).max(1.0), len);
        let (xu, xv) = (max_var(cu, w), max_var(cv, h));
        let lo = (total - xv).max(0.0);
        let hi = xu.min(total);
        hi <= lo || axis_width(hi, w) - axis_width(lo, w) < 1.0
    }
}

impl<'a> Ctx<'a> {
    pub(super) fn new(basis: &'a PatternBasis, frame: PatchFrame, opts: &'a FitOptions) -> Ctx<'a> {
        let whole = Support::whole(frame);
        let mut ctx = Ctx {
            basis,
            frame,
            opts,
            whole,
            whole_m: whole.moments(frame),
            whole_f: [0.0; 6],
            sq_u: axis_sq_table(frame.w),
            sq_v: axis_sq_table(frame.h),
            recip: (0..=frame.w.max(frame.h))
                .map(|n| 1.0 / (n as f64).max(1.0))
                .collect(),
            half_inv: [0.5 / frame.w.max(1) as f64, 0.5 / frame.h.max(1) as f64],
            lum_w: basis.rows.iter().map(|a| basis.moments(a)).collect(),
            factor_t: std::array::from_fn(|i| std::array::from_fn(|k| basis.factor[k][i])),
            misfit_band: {
                let p = if basis.identifies_aspect() { 5.0 } else { 4.0 };
                let dof = (basis.n_patterns() as f64 - p).max(1.0);
                dof + opts.z * (2.0 * dof).sqrt()
            },
            shear: opts.shear && basis.identifies_aspect(),
            refine: opts.refine || (opts.select && !basis.identifies_aspect()),
            bands: opts.select.then(|| {
                let p = if basis.identifies_aspect() { 5.0 } else { 4.0 };
                Bands::new(
                    opts.z,
                    basis.gram_pinv[0][0],
                    basis.n_patterns() as f64 - p,
                    opts.cp,
                )
            }),
            smooth: (opts.select && opts.smooth && basis.identifies_aspect())
                .then(|| SmoothFrame::new(frame))
                .flatten(),
        };
        ctx.whole_f = ctx.f_of(&ctx.whole_m);
        ctx
    }
}

pub(super) fn finite(x: f64) -> f32 {
    let x = x as f32;
    if x.is_finite() {
        x
    } else {
        0.0
    }
}

/// `sum_{i < n} (i + 1/2)^2 / len^2` for `n = 0..=len`.
pub(super) fn axis_sq_table(len: u32) -> Vec<f64> {
    let l2 = (len as f64).max(1.0).powi(2);
    (0..=len)
        .map(|n| {
            let n = n as f64;
            (n * n * n / 3.0 - n / 12.0) / l2
        })
        .collect()
}
