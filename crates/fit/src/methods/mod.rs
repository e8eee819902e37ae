//! The fitting methods and the model selection, per pixel and patch.
//!
//! All methods work on the same [`PatchStats`] and share one error measure:
//! the squared distance, in reading space, between the pixel's luminance
//! readings and those a model predicts (see [`crate::basis`]). What differs is
//! how the support is found:
//!
//! - [`Method::Paper`]: the report's Algorithm 1. `R` is the least-squares
//!   estimate of the solid reading; the initial rectangle is the previous
//!   pixel's (left neighbour in the row) when their normalised readings
//!   differ by less than `paper_threshold`, else the whole patch; each
//!   iteration tries the 80 moves that push each side of the rectangle one
//!   step in, out or not at all (`3^4 - 1`), keeps the best, and stops when
//!   none improves.
//! - [`Method::Lightstage`]: `R` only, the support is the whole patch.
//! - [`Method::Fast`]: closed form. The least-squares moments `M = G^+ b`
//!   give the centre (first moments) and, where the set identifies them, the
//!   two variances; the pixel widths follow from the exact discrete variance
//!   `(n^2 - 1) / (12 len^2)`. With `report9` only `var_u + var_v` is known:
//!   the canonical rectangle on that ridge is the squarest in monitor
//!   pixels (`var_u w^2 = var_v h^2`), moved along the ridge only as far as
//!   the patch border forces; the result says whether the ridge had any length
//!   ([`PixelFit::identifiable`]). Snapping to whole pixels and clipping at the
//!   border evaluate the few candidates exactly, then `polish` rounds of
//!   one-pixel single-side moves refine. [`FitOptions::refine`] instead
//!   polishes to convergence only where the closed form leaves more than
//!   noise, and keeps the result for broad supports or (on a ridge) where it
//!   pays by [`REFINE_GAIN`].
//!
//! Model selection ([`FitOptions::select`]) decides, per pixel and patch,
//! at one stated false-alarm rate `1 - Phi(z)`: "nothing" where the
//! least-squares solid reading is within `z` sigmas of zero for the noise
//! a zero reading would have (the additive part of the stated noise, never
//! its relative part, so a faint reading keeps its unbiased estimate);
//! then among diffuse / support / diffuse + support by a nested chi-square
//! test on the readings' noise (`relvar` from the HDR merge plus a floor):
//! the simplest model whose residual exceeds the best model's by no more
//! than the chi-square quantile of `dp` degrees of freedom (for `dp` extra
//! parameters) wins. Diffuse + support is fitted only where the support
//! alone leaves more than the `n - p` quantile unexplained; its two terms
//! sum to the same solid reading as the other models. On identifiable
//! sets a chosen support is then shrunk towards the whole patch by the
//! share of its shape deviation that the noise explains (the plug-in
//! Wiener share, stored as diffuse + support; [`FitOptions::shrink`]).
//!
//! Files: `options` (what a fit is asked), `model` (what it gives),
//! `ctx` (the per-patch tables every method shares), `search` (the
//! report's descent), `closed_form` (the fast method), `selection`, `pool`
//! (the joint fit over agreeing neighbours, [`FitOptions::pool`]); every
//! measured constant is in [`crate::tuning`].

mod bands;
mod closed_form;
mod ctx;
mod model;
mod options;
mod pool;
mod search;
mod selection;

pub use model::{Model, PixelFit};
pub use options::{FitOptions, Method, Step};

use crate::basis::PatternBasis;
use crate::moments::Moments;
use crate::stats::PatchStats;
use crate::support::{PatchFrame, Support};
use ctx::{finite, Ctx, PixelData};
use pool::{ShapeMap, ShapeSample};
use rayon::prelude::*;
use selection::select;

/// Fits one pixel; `prev` is the left neighbour's normalised moments and
/// support (the paper's warm start).
/// `stats` (with the pixel's index in it) is needed only by selection;
/// `shapes`, only with [`FitOptions::pool`].
#[inline(always)]
fn fit_pixel(
    ctx: &Ctx<'_>,
    (d, r_rgb): (PixelData, [f32; 3]),
    stats: Option<(&PatchStats, usize)>,
    pixel: u32,
    prev: Option<&(Moments, Support)>,
    shapes: Option<&ShapeMap>,
) -> Option<(PixelFit, Moments)> {
    let r_y = d.m[0];
    if !(r_y > 0.0 && r_y.is_finite()) {
        return None;
    }
    let inv_r = 1.0 / r_y;
    let n = d.m.map(|x| x * inv_r);
    let diffuse_e = || ctx.residual(&d, r_y, ctx.whole);
    let joint = shapes.and_then(|m| m.joint(ctx, pixel as usize, &d));
    let (support, shear, support_e, identifiable) = match ctx.opts.method {
        Method::Lightstage => (ctx.whole, 0.0, diffuse_e(), true),
        Method::Fast => match &joint {
            // The neighbourhood's shape, each pixel's error its own.
            Some(j) => {
                let (s, shear, _, identifiable) = ctx.fast_support(j, 1.0, &j.m);
                (s, shear, ctx.own_error(&d, r_y, s, shear), identifiable)
            }
            None => ctx.fast_support(&d, r_y, &n),
        },
        Method::Paper(step) => {
            let start = ctx.paper_start(&n, prev);
            let (s, e) = ctx.paper_search(&d, r_y, start, step);
            (s, 0.0, e, ctx.ridge_is_point(&s))
        }
    };
    let base_model = if ctx.opts.method == Method::Lightstage {
        Model::Diffuse
    } else {
        Model::Support
    };
    let fit = PixelFit {
        pixel,
        model: base_model,
        identifiable,
        r: r_rgb,
        rd: [0.0; 3],
        support,
        shear,
        residual: finite(support_e),
        shape: [0.0; 5],
    };
    let Some((stats, p)) = stats.filter(|_| ctx.opts.select) else {
        return Some((fit, n));
    };
    select(ctx, &d, r_rgb, fit, support_e, (stats, p), pixel).map(|fit| (fit, n))
}

/// Fits every camera pixel of an image `camera_width` wide for one patch
/// of size `frame`. Returns the pixel-patches whose model is not
/// [`Model::Nothing`], sorted by pixel.
pub fn fit_patch(
    stats: &PatchStats,
    basis: &PatternBasis,
    frame: PatchFrame,
    opts: &FitOptions,
    camera_width: usize,
) -> Vec<PixelFit> {
    let ctx = Ctx::new(basis, frame, opts);
    let row_len = camera_width.max(1);
    let n_rows = stats.n_pixels.div_ceil(row_len);
    let shapes = pooled(&ctx).then(|| {
        ShapeMap::new(&ctx, stats.n_pixels, row_len, |p| {
            ShapeSample::of(&ctx.pixel_data(stats, p).0)
        })
    });
    let rows: Vec<Vec<PixelFit>> = (0..n_rows)
        .into_par_iter()
        .map(|row| {
            let start = row * row_len;
            let end = (start + row_len).min(stats.n_pixels);
            fit_row(&ctx, stats, start..end, start, shapes.as_ref())
        })
        .collect();
    concat_rows(rows)
}

/// Like [`fit_patch`], from the patch's photographs in memory (one pixel
/// slice per pattern, optional `relvar` each): statistics are built row by
/// row and never stored for the whole image.
pub fn fit_patch_readings(
    images: &[&[[f32; 3]]],
    relvars: &[Option<&[f32]>],
    basis: &PatternBasis,
    frame: PatchFrame,
    opts: &FitOptions,
    camera_width: usize,
) -> Vec<PixelFit> {
    let ctx = Ctx::new(basis, frame, opts);
    let n_pixels = images.first().map_or(0, |i| i.len());
    let row_len = camera_width.max(1);
    let n_rows = n_pixels.div_ceil(row_len);
    let shapes = pooled(&ctx).then(|| {
        ShapeMap::new(&ctx, n_pixels, row_len, |p| {
            ShapeSample::of(&ctx.pixel_data_readings(images, relvars, p).0)
        })
    });
    let readings = RowReadings {
        images,
        relvars,
        shapes: shapes.as_ref(),
    };
    let rows: Vec<Vec<PixelFit>> = (0..n_rows)
        .into_par_iter()
        .map(|row| {
            let start = row * row_len;
            let end = (start + row_len).min(n_pixels);
            fit_row_readings(&ctx, readings, start..end)
        })
        .collect();
    concat_rows(rows)
}

/// Whether the fit pools lobe shapes over neighbours (the fast method
/// only: the others have no closed form to give the joint data).
fn pooled(ctx: &Ctx<'_>) -> bool {
    ctx.opts.pool && ctx.opts.method == Method::Fast
}

/// The rows' entries in one vector, allocated once (growing it row by row
/// would copy and page-fault the side's entries several times).
fn concat_rows(rows: Vec<Vec<PixelFit>>) -> Vec<PixelFit> {
    let mut out = Vec::with_capacity(rows.iter().map(Vec::len).sum());
    for r in rows {
        out.extend_from_slice(&r);
    }
    out
}

/// Fits stats indices `range`, whose first is camera pixel `first_pixel`.
#[inline]
fn fit_row(
    ctx: &Ctx<'_>,
    stats: &PatchStats,
    range: std::ops::Range<usize>,
    first_pixel: usize,
    shapes: Option<&ShapeMap>,
) -> Vec<PixelFit> {
    let mut out = Vec::with_capacity(range.len());
    let mut prev: Option<(Moments, Support)> = None;
    let base = range.start;
    for p in range {
        let pixel = (first_pixel + p - base) as u32;
        let input = ctx.pixel_data(stats, p);
        match fit_pixel(ctx, input, Some((stats, p)), pixel, prev.as_ref(), shapes) {
            Some((fit, n)) => {
                prev = Some((n, fit.support));
                out.push(fit);
            }
            None => prev = None,
        }
    }
    out
}

/// One row's readings: a pixel slice per pattern, its optional `relvar`,
/// and the neighbours' shapes where the fit pools them.
#[derive(Clone, Copy)]
struct RowReadings<'a> {
    images: &'a [&'a [[f32; 3]]],
    relvars: &'a [Option<&'a [f32]>],
    shapes: Option<&'a ShapeMap>,
}

/// Fits camera pixels `range` straight from their readings: with selection
/// through the row's statistics ([`fit_row`]), without it by the fast path
/// of every plain fit. Where the CPU has AVX2 and FMA it runs a copy
/// compiled for them (the build targets plain x86-64): wider vectors and
/// single-instruction rounding, the same arithmetic (Rust never fuses or
/// reorders floating-point operations), so both copies give the same fits
/// to the last bit.
fn fit_row_readings(
    ctx: &Ctx<'_>,
    row: RowReadings<'_>,
    range: std::ops::Range<usize>,
) -> Vec<PixelFit> {
    #[cfg(target_arch = "x86_64")]
    if wide_vectors() {
        // SAFETY: the CPU has every feature the copy was compiled for.
        return unsafe { fit_row_readings_avx2(ctx, row, range) };
    }
    fit_row_readings_body(ctx, row, range)
}

/// Whether this CPU runs [`fit_row_readings_avx2`]; `FIT_NO_AVX2` set
/// forces the portable copy (for comparing the two).
#[cfg(target_arch = "x86_64")]
fn wide_vectors() -> bool {
    static WIDE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *WIDE.get_or_init(|| {
        std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && std::env::var_os("FIT_NO_AVX2").is_none()
    })
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,sse4.1,sse4.2,popcnt,bmi1,bmi2,lzcnt")]
fn fit_row_readings_avx2(
    ctx: &Ctx<'_>,
    row: RowReadings<'_>,
    range: std::ops::Range<usize>,
) -> Vec<PixelFit> {
    fit_row_readings_body(ctx, row, range)
}

#[inline(always)]
fn fit_row_readings_body(
    ctx: &Ctx<'_>,
    row: RowReadings<'_>,
    range: std::ops::Range<usize>,
) -> Vec<PixelFit> {
    let RowReadings {
        images,
        relvars,
        shapes,
    } = row;
    if ctx.opts.select {
        let stats = PatchStats::from_images(ctx.basis, images, relvars, range.clone());
        return fit_row(ctx, &stats, 0..range.len(), range.start, shapes);
    }
    let mut out = Vec::with_capacity(range.len());
    let mut prev: Option<(Moments, Support)> = None;
    let mut block = [(PixelData::default(), [0.0f32; 3]); ctx::PIXEL_BLOCK];
    let mut start = range.start;
    while start < range.end {
        let n = (range.end - start).min(ctx::PIXEL_BLOCK);
        ctx.pixel_data_block::<{ ctx::PIXEL_BLOCK }>(images, relvars, start, &mut block[..n]);
        for (i, &input) in block[..n].iter().enumerate() {
            let p = start + i;
            match fit_pixel(ctx, input, None, p as u32, prev.as_ref(), shapes) {
                Some((fit, n)) => {
                    prev = Some((n, fit.support));
                    out.push(fit);
                }
                None => prev = None,
            }
        }
        start += n;
    }
    out
}

#[cfg(test)]
mod tests;
