//! The fast method: closed-form rectangles from the least-squares moments,
//! sheared supports for tilted lobes, and the guarded refinement.

use super::ctx::{Ctx, PixelData};
use crate::moments::Moments;
use crate::support::{axis_variance, axis_width, Strips, Support};
use crate::tuning::{REFINE_GAIN, REFINE_MIN_AREA, REFINE_ROUNDS, SHEAR_GAIN};

impl Ctx<'_> {
    /// One axis of the closed form: candidate `(start, width)` pairs for a
    /// centre `c` and wanted width `wd`, both in pixels.
    #[inline(always)]
    pub(super) fn axis_candidates(c: f64, wd: f64, len: u32) -> ([(u32, u32); 2], usize) {
        let len_f = len as f64;
        let c = c.clamp(0.0, len_f);
        // `(x + 0.5) as i64` rounds like `x.round()` wherever the clamp
        // keeps the result (x >= -0.5), without a call into libm.
        let place = |nw: f64| {
            let nw = ((nw + 0.5) as i64).clamp(1, len as i64) as u32;
            let a = ((c - nw as f64 / 2.0 + 0.5) as i64).clamp(0, (len - nw) as i64) as u32;
            (a, a + nw)
        };
        let keep_width = place(wd);
        let clipped = c - wd / 2.0 < 0.0 || c + wd / 2.0 > len_f;
        if clipped {
            let keep_mean = place(2.0 * c.min(len_f - c));
            (
                [keep_width, keep_mean],
                if keep_mean == keep_width { 1 } else { 2 },
            )
        } else {
            ([keep_width, keep_width], 1)
        }
    }

    /// The closed-form rectangle for normalised moments `n` (centre and
    /// widths in pixels), and the length in pixels of the ridge of equally
    /// good rectangles through it (0 where the readings determine it).
    #[inline(always)]
    pub(super) fn closed_form(&self, n: &Moments) -> (f64, f64, f64, f64, f64) {
        let (w, h) = (self.frame.w as f64, self.frame.h as f64);
        let (cu, cv) = (n.centre().0 * w, n.centre().1 * h);
        let max_var = |c: f64, len: f64| {
            let half = c.clamp(0.0, len).min(len - c.clamp(0.0, len));
            axis_variance((2.0 * half).max(1.0), len)
        };
        if self.basis.identifies_aspect() {
            let (var_u, var_v) = (n.var_u(), n.var_v());
            (cu, cv, axis_width(var_u, w), axis_width(var_v, h), 0.0)
        } else {
            let s = n.spread().max(0.0);
            let (mu, mv) = (max_var(cu, w), max_var(cv, h));
            // The squarest rectangle in monitor pixels (`var_u w^2 = var_v
            // h^2`): a lobe's footprint has no reason to follow the patch's
            // aspect. (Squarest in patch coordinates, `var_u = var_v`, made
            // lobes 4:3 on 64x48 patches: vlab member 2's report9 mirror
            // 1.15x paper.)
            let mut var_u = (s * (h * h) / (w * w + h * h)).min(mu);
            let var_v = (s - var_u).min(mv);
            var_u = (s - var_v).min(mu);
            // Ends of the ridge var_u + var_v = s inside the patch.
            let lo = (s - mv).max(0.0);
            let hi = mu.min(s);
            let ridge = if hi <= lo {
                0.0
            } else {
                axis_width(hi, w) - axis_width(lo, w)
            };
            (cu, cv, axis_width(var_u, w), axis_width(var_v, h), ridge)
        }
    }

    /// Residual of `r` times a sheared support's moments (exact strip sums,
    /// from the tables).
    pub(super) fn residual_strips(&self, d: &PixelData, r: f64, strips: &Strips) -> f64 {
        self.residual_of(
            d,
            r,
            &Moments(strips.area_weighted(|st| self.support_moments(st).0)),
        )
    }

    /// The error of `r` times a support with `shear` (0: the rectangle).
    pub(super) fn own_error(&self, d: &PixelData, r: f64, s: Support, shear: f32) -> f64 {
        if shear == 0.0 {
            self.residual(d, r, s)
        } else {
            self.residual_strips(d, r, &s.strips(shear, self.frame))
        }
    }

    /// [`Ctx::residual`] and the projection of the unexplained moments
    /// `dm` on the uv direction, `e_uv^T G dm`.
    #[inline]
    pub(super) fn residual_uv(&self, d: &PixelData, r: f64, s: Support) -> (f64, f64) {
        let ms = self.support_moments(s);
        let g = &self.basis.gram[4];
        let along: f64 = (0..6).map(|j| g[j] * (d.m[j] - r * ms[j])).sum();
        (self.residual_of(d, r, &ms), along)
    }

    /// The sheared closed form for an identifiable set: rows from the
    /// rectangle `rect` already chosen, shear `cov(u,v) / var v` (in
    /// pixels per row), strip width from the variance left across the
    /// shear, `var u - cov^2 / var v` (never negative). Returns the support,
    /// its shear and error where the shear moves strips at all. Out of
    /// line: the closed form's hot path stays small.
    #[inline(never)]
    pub(super) fn sheared_support(
        &self,
        d: &PixelData,
        r: f64,
        n: &Moments,
        rect: Support,
    ) -> Option<(Support, f32, f64)> {
        let (w, h) = (self.frame.w as f64, self.frame.h as f64);
        let (var_u, var_v, cov) = (n.var_u(), n.var_v(), n.cov_uv());
        if !(var_v > 0.0 && var_u > 0.0 && cov.is_finite()) {
            return None;
        }
        let shear = cov / var_v * (w / h);
        // Offset of the outermost strips from the middle one.
        if !shear.is_finite() || shear.abs() * (rect.height() as f64) < 1.0 {
            return None;
        }
        let across = (var_u - cov * cov / var_v).max(0.0);
        let (xs, nx) = Self::axis_candidates(n[1] * w, axis_width(across, w), self.frame.w);
        let mut best: Option<(Support, f32, f64)> = None;
        for &(x0, x1) in &xs[..nx] {
            let s = Support {
                x0: x0 as u16,
                x1: x1 as u16,
                ..rect
            };
            let strips = s.strips(shear as f32, self.frame);
            if strips.n == 0 {
                continue;
            }
            let e = self.residual_strips(d, r, &strips);
            if best.is_none_or(|b| e < b.2) {
                best = Some((s, shear as f32, e));
            }
        }
        best
    }

    /// The fast method's support for normalised moments `n` with amplitude
    /// `r`: the support, its shear, its error and whether it is identifiable.
    #[inline(always)]
    pub(super) fn fast_support(
        &self,
        d: &PixelData,
        r: f64,
        n: &Moments,
    ) -> (Support, f32, f64, bool) {
        let (cu, cv, wu, wv, ridge) = self.closed_form(n);
        let (xs, nx) = Self::axis_candidates(cu, wu, self.frame.w);
        let (ys, ny) = Self::axis_candidates(cv, wv, self.frame.h);
        let mut best = (self.whole, f64::INFINITY);
        // With shears on, each candidate's unexplained moments also give the
        // projection the shear's pre-test needs (`uv_along`).
        let mut uv_along = 0.0;
        for &(x0, x1) in &xs[..nx] {
            for &(y0, y1) in &ys[..ny] {
                let s = Support {
                    x0: x0 as u16,
                    x1: x1 as u16,
                    y0: y0 as u16,
                    y1: y1 as u16,
                };
                let (e, along) = if self.shear {
                    self.residual_uv(d, r, s)
                } else {
                    (self.residual(d, r, s), 0.0)
                };
                if e < best.1 {
                    best = (s, e);
                    uv_along = along;
                }
            }
        }
        let (mut cur, mut cur_e) = best;
        // With selection and an identifiable set, selection's own descent
        // and two-term fit follow; refining first moved broad shadowed
        // lobes away from them (vlab moments11 shadowed 0.041 -> 0.063).
        let refine = self.refine
            && self.opts.polish == 0
            && !(self.opts.select && self.basis.identifies_aspect())
            && self.misfit(d, cur_e);
        let broad = {
            let area = (cur.x1 - cur.x0) as f64 * (cur.y1 - cur.y0) as f64;
            area >= REFINE_MIN_AREA * (self.frame.w as f64 * self.frame.h as f64)
        };
        // With an identifiable set a compact support's polish is never kept:
        // skip it.
        let rounds = if !refine {
            self.opts.polish
        } else if broad || !self.basis.identifies_aspect() {
            REFINE_ROUNDS
        } else {
            0
        };
        for _ in 0..rounds {
            let mut next = (cur, cur_e);
            for side in 0..4 {
                for delta in [-1i32, 1] {
                    let mut c = [cur.x0 as i32, cur.x1 as i32, cur.y0 as i32, cur.y1 as i32];
                    c[side] += delta;
                    let s = Support {
                        x0: c[0].max(0) as u16,
                        x1: c[1].max(0) as u16,
                        y0: c[2].max(0) as u16,
                        y1: c[3].max(0) as u16,
                    };
                    if c.iter().any(|&v| v < 0) || !s.is_valid(self.frame) {
                        continue;
                    }
                    let e = self.residual(d, r, s);
                    if e < next.1 {
                        next = (s, e);
                    }
                }
            }
            if next.0 == cur {
                break;
            }
            (cur, cur_e) = next;
        }
        if refine && !broad && cur_e > REFINE_GAIN * best.1 {
            (cur, cur_e) = best;
        }
        let identifiable = if self.basis.identifies_aspect() {
            true
        } else {
            // Snapping moves the ridge's ends by a pixel or two at most: a
            // long ridge stays a ridge without checking the snapped one.
            ridge < 1.0 || (ridge < 4.0 && self.ridge_is_point(&cur))
        };
        // A tilted lobe: the shear adds one parameter, so it must remove
        // more error than noise would (the selection test's band, dp = 1),
        // and the tilt must be the main part of the rectangle's misfit
        // ([`SHEAR_GAIN`]). The shear keeps the rectangle's other moments
        // and matches the uv one, so the best it can do is the error less
        // its projection on that direction, `(e_uv^T G dm)^2 / G_uv,uv`:
        // where even that cannot pass the gate, the strips are not cut.
        let uv_g = self.basis.gram[4][4];
        if self.shear
            && cur == best.0
            && self.misfit(d, cur_e)
            && uv_g > 0.0
            && cur_e - uv_along * uv_along / uv_g <= SHEAR_GAIN * cur_e
        {
            if let Some((s, shear, e)) = self.sheared_support(d, r, n, cur) {
                if cur_e - e > d.sigma2 * (1.0 + self.opts.z * std::f64::consts::SQRT_2)
                    && e <= SHEAR_GAIN * cur_e
                {
                    return (s, shear, e, true);
                }
            }
        }
        (cur, 0.0, cur_e, identifiable)
    }
}
