//! Model selection: nothing / diffuse / support / diffuse + support by a
//! nested chi-square test on the readings' noise.

use super::ctx::{finite, Ctx, PixelData};
use super::model::{Model, PixelFit};
use super::options::{Method, Step};
use crate::moments::Moments;
use crate::stats::PatchStats;
use crate::support::Support;
use crate::tuning::{DIFFUSE_SHARES, MIN_DIFFUSE_SHARE, TWO_TERM_EXPLAINS};

impl Ctx<'_> {
    /// Per-channel coefficients of `r_support * m_s + r_diffuse * m_whole`
    /// by least squares in reading space, clamped at zero.
    pub(super) fn two_term(&self, mc: &[Moments; 3], ms: &Moments) -> ([f32; 3], [f32; 3]) {
        let fs = self.f_of(ms);
        let fw = self.f_of(&self.whole_m);
        let dot = |a: &[f64; 6], b: &[f64; 6]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let (ss, sw, ww) = (dot(&fs, &fs), dot(&fs, &fw), dot(&fw, &fw));
        let det = ss * ww - sw * sw;
        let mut rs = [0.0f32; 3];
        let mut rd = [0.0f32; 3];
        for c in 0..3 {
            let fm = self.f_of(&mc[c]);
            let (bs, bw) = (dot(&fs, &fm), dot(&fw, &fm));
            let (mut a, mut b) = if det > 1e-12 * ss * ww {
                ((bs * ww - bw * sw) / det, (bw * ss - bs * sw) / det)
            } else {
                (mc[c][0], 0.0)
            };
            if a < 0.0 {
                a = 0.0;
                b = (bw / ww).max(0.0);
            }
            if b < 0.0 {
                b = 0.0;
                a = (bs / ss).max(0.0);
            }
            rs[c] = finite(a);
            rd[c] = finite(b);
        }
        (rs, rd)
    }

    pub(super) fn channel_moments(&self, stats: &PatchStats, p: usize) -> [Moments; 3] {
        std::array::from_fn(|c| self.basis.moments(&stats.channel(p, c)))
    }
}

/// Selection for one pixel-patch whose method gave `fit` (a support, or
/// the whole patch for the light stage) with error `support_e`: the chosen model's entry, or
/// `None` for [`Model::Nothing`].
pub(super) fn select(
    ctx: &Ctx<'_>,
    d: &PixelData,
    r_rgb: [f32; 3],
    mut fit: PixelFit,
    support_e: f64,
    (stats, p): (&PatchStats, usize),
    pixel: u32,
) -> Option<PixelFit> {
    let r_y = d.m[0];
    let base_model = fit.model;
    let diffuse_e = || ctx.residual(d, r_y, ctx.whole);
    let k = ctx.basis.n_patterns() as f64;
    let p_support = if ctx.basis.identifies_aspect() {
        5.0
    } else {
        4.0
    };
    let mut cands = vec![(d.yy, 0.0), (diffuse_e(), 1.0)];
    if base_model == Model::Support {
        cands.push((support_e, p_support));
    }
    let mut winner = choose(&cands, d.sigma2, ctx.opts.z);
    // The two-term model is tried only where the support leaves more than
    // noise unexplained.
    let dof = (k - p_support).max(1.0);
    let support_misfit = base_model == Model::Support
        && cands[2].0 > d.sigma2 * (dof + ctx.opts.z * (2.0 * dof).sqrt());
    // A support that already explains nearly everything the whole patch did
    // not (a mirror's compact lobe) is kept as it is: the leftover is its
    // shape error, and re-fitting it (a descent, or a diffuse term spread
    // over the patch) carries a sun into the pixel.
    let support_settled =
        support_misfit && cands[2].0 <= ctx.opts.support_gain * (cands[1].0 - cands[2].0);
    // (The descent moves rectangle sides; a sheared support is left as the
    // closed form gave it.)
    if support_misfit && !support_settled && ctx.opts.method == Method::Fast && fit.shear == 0.0 {
        // Before adding a term, let the support itself settle: the report's
        // 80-move descent from the closed form (a few steps at most).
        let (s, e) = ctx.paper_search(d, r_y, fit.support, Step::Pixels(1));
        if e < cands[2].0 {
            fit.support = s;
            fit.residual = finite(e);
            fit.identifiable = ctx.ridge_is_point(&s);
            cands[2].0 = e;
            winner = choose(&cands, d.sigma2, ctx.opts.z);
        }
    }
    if support_misfit {
        if let Some((two, e)) = diffuse_plus_support(ctx, d, stats, p, pixel) {
            // Where the support had settled, the two terms must remove most
            // of its leftover (a true diffuse + specular pixel), not a
            // fraction of a lobe's shape error.
            if !support_settled || e <= TWO_TERM_EXPLAINS * cands[2].0 {
                cands.push((e, p_support + 1.0));
                winner = choose(&cands, d.sigma2, ctx.opts.z);
                if winner == 3 {
                    fit = PixelFit {
                        residual: finite(e),
                        ..two
                    };
                }
            }
        }
    }
    match winner {
        0 => None,
        1 => {
            fit.model = Model::Diffuse;
            fit.support = ctx.whole;
            fit.shear = 0.0;
            fit.identifiable = true;
            fit.rd = [0.0; 3];
            fit.r = r_rgb;
            fit.residual = finite(cands[1].0);
            Some(fit)
        }
        _ => Some(fit),
    }
}

/// Chooses, by a nested noise test, among fitted candidates
/// `(error, n_params)` ordered simplest first: the simplest whose error
/// exceeds the best candidate's by no more than noise would explain
/// (`sigma^2 (dp + z sqrt(2 dp))` for `dp` extra parameters).
pub(super) fn choose(candidates: &[(f64, f64)], sigma2: f64, z: f64) -> usize {
    let best = (0..candidates.len())
        .min_by(|&a, &b| candidates[a].0.total_cmp(&candidates[b].0))
        .unwrap_or(0);
    let (e_best, p_best) = candidates[best];
    for (i, &(e, p)) in candidates.iter().enumerate().take(best) {
        let dp = (p_best - p).max(1.0);
        if e - e_best <= sigma2 * (dp + z * (2.0 * dp).sqrt()) {
            return i;
        }
    }
    best
}

/// The diffuse + support model: for a grid of diffuse shares, the closed
/// form on the remaining moments; the best rectangle then gets per-channel
/// least-squares coefficients.
pub(super) fn diffuse_plus_support(
    ctx: &Ctx<'_>,
    d: &PixelData,
    stats: &PatchStats,
    p: usize,
    pixel: u32,
) -> Option<(PixelFit, f64)> {
    let r_y = d.m[0];
    // Each share's support is refined where refinement is on: refining only
    // the chosen share's (2.4x faster on the speed bench) left vlab 96x72
    // report9 mirror behind paper (0.0680 against 0.0677; 0.0668 this way).
    let mut best: Option<(Support, f32, f64, bool)> = None;
    for share in DIFFUSE_SHARES {
        let diffuse = ctx.whole_m.map(|x| x * share * r_y);
        let rest = Moments(std::array::from_fn(|i| d.m[i] - diffuse[i]));
        let r_rest = rest[0];
        if r_rest <= 0.0 {
            continue;
        }
        let n_rest = rest.map(|x| x / r_rest);
        let d_rest = PixelData {
            m: rest,
            fm: ctx.f_of(&rest),
            pure: d.pure,
            yy: d.yy,
            sigma2: d.sigma2,
        };
        let (s, shear, e, ident) = ctx.fast_support(&d_rest, r_rest, &n_rest);
        if best.is_none_or(|b| e < b.2) {
            best = Some((s, shear, e, ident));
        }
    }
    let (s, shear, _, identifiable) = best?;
    let ms = s.strips(shear, ctx.frame).moments(ctx.frame);
    let mc = ctx.channel_moments(stats, p);
    let (rs, rd) = ctx.two_term(&mc, &ms);
    let mean = |v: [f32; 3]| (v[0] as f64 + v[1] as f64 + v[2] as f64) / 3.0;
    let fs = ctx.f_of(&ms);
    let fw = ctx.f_of(&ctx.whole_m);
    let (a, b) = (mean(rs), mean(rd));
    // A diffuse term of a few percent is the rectangle's shape error, not a
    // diffuse surface; spread over the patch it would carry a sun into a
    // mirror pixel. Such pixels keep the single support.
    if b.is_nan() || b < MIN_DIFFUSE_SHARE * (a + b) {
        return None;
    }
    let e = d.pure
        + (0..6)
            .map(|i| (d.fm[i] - a * fs[i] - b * fw[i]).powi(2))
            .sum::<f64>();
    Some((
        PixelFit {
            pixel,
            model: Model::DiffuseSupport,
            identifiable,
            r: rs,
            rd,
            support: s,
            shear,
            residual: finite(e),
        },
        e,
    ))
}
