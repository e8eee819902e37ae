//! Model selection: nothing / diffuse / support / diffuse + support /
//! smooth.
//!
//! "Nothing" is a one-sided test of the solid-reading estimate against the
//! noise a zero reading would have ([`PatchStats::zero_noise`]); the other
//! models by a nested chi-square test on the readings' noise. Every band is
//! a quantile at one stated false-alarm rate ([`super::bands`]). Every
//! model's coefficients sum to the same least-squares solid reading, so the
//! choice moves relit light between supports but never adds or drops it.

use super::bands::Bands;
use super::ctx::{finite, Ctx, PixelData};
use super::model::{Model, PixelFit};
use super::options::{Method, Step};
use crate::moments::Moments;
use crate::stats::PatchStats;
use crate::support::Support;
use crate::tuning::{DIFFUSE_SHARES, MIN_DIFFUSE_SHARE, SHRINK_MIN_SHARE, TWO_TERM_EXPLAINS};

/// Parameters of the smooth model: the six moments.
const SMOOTH_PARAMETERS: f64 = 6.0;

impl Ctx<'_> {
    /// Per-channel coefficients of `r_support * m_s + r_diffuse * m_whole`
    /// by least squares in reading space with their sum held at the
    /// channel's least-squares solid reading `R_c` (the one the diffuse and
    /// support models use), so the split moves light between the terms but
    /// never changes its total: `r_support = <F M - R_c f_w, f_s - f_w> /
    /// |f_s - f_w|^2`, clamped to `[0, R_c]`.
    /// The error of luminance coefficients `a` on a support of moments `ms`
    /// and `b` on the whole patch.
    fn two_term_error(&self, d: &PixelData, a: f64, ms: &Moments, b: f64) -> f64 {
        let fs = self.f_of(ms);
        d.pure
            + (0..6)
                .map(|i| (d.fm[i] - a * fs[i] - b * self.whole_f[i]).powi(2))
                .sum::<f64>()
    }

    pub(super) fn two_term(&self, mc: &[Moments; 3], ms: &Moments) -> ([f32; 3], [f32; 3]) {
        let fs = self.f_of(ms);
        let fw = self.whole_f;
        let diff: [f64; 6] = std::array::from_fn(|i| fs[i] - fw[i]);
        let dd: f64 = diff.iter().map(|x| x * x).sum();
        let mut rs = [0.0f32; 3];
        let mut rd = [0.0f32; 3];
        for c in 0..3 {
            let total = mc[c][0].max(0.0);
            let fm = self.f_of(&mc[c]);
            // A support no different from the whole patch: all diffuse.
            let a = if dd > 1e-12 * fw.iter().map(|x| x * x).sum::<f64>() {
                let num: f64 = (0..6).map(|i| (fm[i] - total * fw[i]) * diff[i]).sum();
                (num / dd).clamp(0.0, total)
            } else {
                0.0
            };
            rs[c] = finite(a);
            rd[c] = finite(total - a);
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
    let Some(bands) = ctx.bands.as_ref() else {
        return Some(fit);
    };
    if is_nothing(ctx, bands, d.m[0], stats.zero_noise(p)) {
        return None;
    }
    let base_model = fit.model;
    let p_support = if ctx.basis.identifies_aspect() {
        5.0
    } else {
        4.0
    };
    // Candidates (error, parameters), simplest first: diffuse, support,
    // diffuse + support.
    // (At most four, so no allocation per pixel.)
    let mut cands = arrayvec::ArrayVec::<(f64, f64), 4>::new();
    cands.push((ctx.residual(d, d.m[0], ctx.whole), 1.0));
    if base_model == Model::Support {
        cands.push((support_e, p_support));
    }
    let mut winner = choose(&cands, d.sigma2, bands);
    // The two-term model is tried only where the support leaves more than
    // noise unexplained.
    let support_misfit = base_model == Model::Support && cands[1].0 > d.sigma2 * bands.fit;
    // A support that already explains nearly everything the whole patch did
    // not (a mirror's compact lobe) is kept as it is: the leftover is its
    // shape error, and re-fitting it (a descent, or a diffuse term spread
    // over the patch) carries a sun into the pixel.
    let support_settled =
        support_misfit && cands[1].0 <= ctx.opts.support_gain * (cands[0].0 - cands[1].0);
    // (The descent moves rectangle sides; a sheared support is left as the
    // closed form gave it.)
    if support_misfit && !support_settled && ctx.opts.method == Method::Fast && fit.shear == 0.0 {
        // Before adding a term, let the support itself settle: the report's
        // 80-move descent from the closed form (a few steps at most).
        let (s, e) = ctx.paper_search(d, d.m[0], fit.support, Step::Pixels(1));
        if e < cands[1].0 {
            fit.support = s;
            fit.residual = finite(e);
            fit.identifiable = ctx.ridge_is_point(&s);
            cands[1].0 = e;
            winner = choose(&cands, d.sigma2, bands);
        }
    }
    // The smooth weight, where the set determines it and it is nowhere
    // negative on the patch; never where a compact support has settled (a
    // support over more than half the patch that explains most of the
    // diffuse model's misfit is a falloff across it, not a lobe).
    let broad = |s: &Support| 2 * s.width() * s.height() > ctx.frame.w * ctx.frame.h;
    // Both uses below need a misfit: of the support (the two-term model's
    // place) or of the model chosen so far.
    let misfit_so_far = support_misfit || cands[winner].0 > d.sigma2 * bands.fit;
    let smooth_shape = (misfit_so_far && (!support_settled || broad(&fit.support)))
        .then(|| nonnegative_smooth_shape(ctx, d))
        .flatten();
    if support_misfit {
        if let Some((two, e)) = diffuse_plus_support(ctx, d, stats, p, pixel) {
            // Where the support had settled, the two terms must remove most
            // of its leftover (a true diffuse + specular pixel), not a
            // fraction of a lobe's shape error.
            let settled_ok = !support_settled || e <= TWO_TERM_EXPLAINS * cands[1].0;
            // Both the two terms and the smooth weight match the six
            // moments: a lobe over more than half the patch on a constant is
            // a step drawn through a gradient, and the smooth weight is that
            // gradient; where the two terms leave more than noise, the
            // smooth weight (which leaves none) is tried in their place.
            let step = smooth_shape.is_some() && (broad(&two.support) || e > d.sigma2 * bands.fit);
            if settled_ok && !step {
                cands.push((e, p_support + 1.0));
                winner = choose(&cands, d.sigma2, bands);
                if winner == 2 {
                    fit = PixelFit {
                        residual: finite(e),
                        ..two
                    };
                }
            }
        }
    }
    // Only where neither the diffuse model nor a lobe explains the readings
    // within the noise: a lobe that does extrapolates a sun better than a
    // polynomial.
    if let Some(shape) = smooth_shape {
        if cands[winner].0 > d.sigma2 * bands.fit {
            cands.push((d.pure, SMOOTH_PARAMETERS));
            // Chosen, or the choice among the others stands as it was.
            if choose(&cands, d.sigma2, bands) == cands.len() - 1 {
                return Some(PixelFit::smooth(
                    pixel,
                    r_rgb,
                    shape,
                    ctx.frame,
                    finite(d.pure),
                ));
            }
        }
    }
    if winner == 1 {
        shrink_towards_diffuse(ctx, d, &mut fit);
    }
    if winner == 0 {
        fit.model = Model::Diffuse;
        fit.support = ctx.whole;
        fit.shear = 0.0;
        fit.identifiable = true;
        fit.rd = [0.0; 3];
        fit.r = r_rgb;
        fit.residual = finite(cands[0].0);
    }
    Some(fit)
}

/// The normalised moments of `d`'s smooth weight, where the set determines
/// one ([`Ctx::smooth`]) and it is nowhere negative on the patch.
fn nonnegative_smooth_shape(ctx: &Ctx<'_>, d: &PixelData) -> Option<[f64; 5]> {
    let sf = ctx.smooth.as_ref()?;
    let n = d.m.normalised();
    let shape = [n[1], n[2], n[3], n[4], n[5]];
    sf.is_nonnegative(&shape, 0.0).then_some(shape)
}

/// Whether a pixel-patch is "nothing": its least-squares solid reading
/// `r_y` is within the band of zero at the stated false-alarm rate, for the
/// noise its readings would have at zero expectation (`zero_var` from their
/// stated variances, plus the floor). `r_y = sum_k w_k Y_k` with
/// `sum_k w_k^2 = (G^+)_00`, so under zero expectation it is normal with
/// variance `(G^+)_00 sigma_0^2` and passes the band `z sqrt((G^+)_00)
/// sigma_0` with probability `1 - Phi(z)`. The relative part of the noise
/// is left out of `sigma_0` (it vanishes with the signal): a faint but
/// certain reading is kept with its unbiased estimate, never dropped.
pub(super) fn is_nothing(ctx: &Ctx<'_>, bands: &Bands, r_y: f64, zero_var: f64) -> bool {
    let floor = ctx.opts.noise_floor;
    let sigma0 = (zero_var.max(0.0) + floor * floor).sqrt();
    // A NaN estimate is nothing too.
    r_y.is_nan() || r_y <= bands.nothing * sigma0
}

/// Chooses, by a nested noise test, among fitted candidates
/// `(error, n_params)` ordered simplest first: the simplest whose error
/// exceeds the best candidate's by no more than noise would explain at the
/// stated false-alarm rate (`sigma^2` times the chi-square quantile of
/// `dp` degrees of freedom, for `dp` extra parameters).
pub(super) fn choose(candidates: &[(f64, f64)], sigma2: f64, bands: &Bands) -> usize {
    let best = (0..candidates.len())
        .min_by(|&a, &b| candidates[a].0.total_cmp(&candidates[b].0))
        .unwrap_or(0);
    let (e_best, p_best) = candidates[best];
    for (i, &(e, p)) in candidates.iter().enumerate().take(best) {
        if e - e_best <= sigma2 * bands.nested_band(p_best - p) {
            return i;
        }
    }
    best
}

/// The diffuse share at which what is left has no covariance, as an
/// axis-aligned support has none: the mixture of the patch (weight `s`,
/// centre `W`) and a support centred at `c` has centre `E = s W + (1 - s)
/// c` and covariance `s / (1 - s) (E_u - W_u)(E_v - W_v)`, so `s = cov /
/// ((E_u - W_u)(E_v - W_v) + cov)`. Only inside `[MIN_DIFFUSE_SHARE, 1)`;
/// none where the readings' covariance has the other sign (no such
/// mixture) or the centre is on a midline (any share). Only on sets that
/// identify the aspect: on report9 it gave mirror pixels a diffuse term
/// (vlab 192x144 mirror 0.0699 -> 0.0859, paper 0.0724).
fn uncorrelated_share(ctx: &Ctx<'_>, d: &PixelData) -> Option<f64> {
    if !ctx.basis.identifies_aspect() {
        return None;
    }
    let n = d.m.normalised();
    let w = ctx.whole_m;
    let cov = n.cov_uv();
    let s = cov / ((n[1] - w[1]) * (n[2] - w[2]) + cov);
    (s.is_finite() && (MIN_DIFFUSE_SHARE..1.0).contains(&s)).then_some(s)
}

/// The diffuse + support model: for a grid of diffuse shares and the
/// share that leaves no covariance ([`uncorrelated_share`]), the closed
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
    for share in DIFFUSE_SHARES.into_iter().chain(uncorrelated_share(ctx, d)) {
        let diffuse = ctx.whole_m.map(|x| x * share * r_y);
        let rest = Moments(std::array::from_fn(|i| d.m[i] - diffuse[i]));
        let r_rest = rest[0];
        if r_rest <= 0.0 {
            continue;
        }
        let n_rest = rest.map(|x| x / r_rest);
        // No weight over the patch has a negative spread (one monitor pixel
        // has zero): a share that leaves one is too large, and the closed
        // form would clamp the remainder to a one-pixel spike that carries
        // a lamp into the pixel (a broad rough lobe taken as diffuse +
        // spike). Only where the set sees the spread alone: with both axes
        // seen, keeping such shares measured better on the floor
        // (docs/fit.md, "A remainder with a negative spread").
        if !ctx.basis.identifies_aspect() && n_rest.spread() < 0.0 {
            continue;
        }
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
    let (a, b) = (mean(rs), mean(rd));
    // A diffuse term of a few percent is the rectangle's shape error, not a
    // diffuse surface; spread over the patch it would carry a sun into a
    // mirror pixel. Such pixels keep the single support.
    if b.is_nan() || b < MIN_DIFFUSE_SHARE * (a + b) {
        return None;
    }
    let e = ctx.two_term_error(d, a, &ms, b);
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
            shape: [0.0; 5],
        },
        e,
    ))
}

/// Shrinks the chosen support's shape towards the whole patch's by the
/// share of its deviation that the noise explains, as the two-term model.
/// The shape estimate `f = F M / R` (reading space, where `F` whitens the
/// readings) carries noise of variance `sigma^2 / R^2` in each of its `dof
/// = rank - 1` coordinates (normalising removes the solid reading's). The
/// mixture `(1 - l) f + l f_W` (`f_W` the whole patch's) has expected
/// squared error `(1 - l)^2 dof sigma^2 / R^2 + l^2 |f_true - f_W|^2`,
/// least at `l = noise / (|f_true - f_W|^2 + noise)`; with the unbiased
/// estimate `|f - f_W|^2 - noise` of the true deviation that is `l = dof
/// sigma^2 / (R^2 |f - f_W|^2)`, clipped to `[0, 1]` (the plug-in Wiener
/// share). The support stays where the closed form put it; its
/// coefficients become `(1 - l) R`, the diffuse term's `l R`, so the solid
/// reading is unchanged. Shares under [`SHRINK_MIN_SHARE`] leave the
/// support as it is.
///
/// Only with [`FitOptions::shrink`](super::FitOptions::shrink), on a
/// support model, where the set identifies the aspect: on an aspect-free
/// set the support's error is mostly the ridge the readings cannot see,
/// not their noise, and a diffuse share carries a sun into mirror pixels
/// (vlab noise 0.1, member 2 report9 mirror 1.21 -> 1.55x paper).
fn shrink_towards_diffuse(ctx: &Ctx<'_>, d: &PixelData, fit: &mut PixelFit) {
    if !(fit.model == Model::Support && ctx.opts.shrink && ctx.basis.identifies_aspect()) {
        return;
    }
    let r = d.m[0];
    let deviation: f64 = (0..6).map(|i| (d.fm[i] / r - ctx.whole_f[i]).powi(2)).sum();
    let dof = ctx.basis.rank as f64 - 1.0;
    let share = (dof * d.sigma2 / (r * r) / deviation).min(1.0);
    // A NaN share (no deviation at all) leaves the support too.
    if share.is_nan() || share < SHRINK_MIN_SHARE {
        return;
    }
    let keep = (1.0 - share) as f32;
    fit.model = Model::DiffuseSupport;
    fit.rd = fit.r.map(|c| c * share as f32);
    fit.r = fit.r.map(|c| c * keep);
    let ms = fit.support.strips(fit.shear, ctx.frame).moments(ctx.frame);
    fit.residual = finite(ctx.two_term_error(d, r * (1.0 - share), &ms, r * share));
}
