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
//!   the canonical rectangle on that ridge is the squarest in patch
//!   coordinates (`var_u = var_v`), moved along the ridge only as far as the
//!   patch border forces; the result says whether the ridge had any length
//!   ([`PixelFit::identifiable`]). Snapping to whole pixels and clipping at the
//!   border evaluate the few candidates exactly, then `polish` rounds of
//!   one-pixel single-side moves refine. [`FitOptions::refine`] instead
//!   polishes to convergence only where the closed form leaves more than
//!   noise, and keeps the result for broad supports or (on a ridge) where it
//!   pays by [`REFINE_GAIN`].
//!
//! Model selection ([`FitOptions::select`]) compares, per pixel and patch,
//! nothing / diffuse / support / diffuse + support by a nested chi-square
//! test on the readings' noise (`relvar` from the HDR merge plus a floor):
//! the simplest model whose residual exceeds the best model's by no more
//! than `dp + z sqrt(2 dp)` noise variances (for `dp` extra parameters)
//! wins. Diffuse + support is fitted only where the support alone leaves
//! more than `dof + z sqrt(2 dof)` noise variances unexplained.

use crate::basis::PatternBasis;
use crate::stats::PatchStats;
use crate::support::{axis_variance, axis_width, PatchFrame, Strips, Support};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Step of the report's search.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Step {
    /// A fixed number of monitor pixels.
    Pixels(u32),
    /// A fraction of the patch's width (and height, for vertical sides).
    Fraction(f64),
}

impl Step {
    /// Step in pixels along an axis `len` pixels long (at least 1).
    pub fn pixels(self, len: u32) -> u32 {
        match self {
            Step::Pixels(n) => n.max(1),
            Step::Fraction(f) => ((f * len as f64).round() as u32).max(1),
        }
    }
}

/// A fitting method.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Method {
    /// The report's Algorithm 1 with the given step.
    Paper(Step),
    /// `R` only, support = whole patch.
    Lightstage,
    /// Closed-form moment matching on exact pixel sums.
    Fast,
}

impl Method {
    /// Short name (`paper`, `paper-5%`, `lightstage`, `fast`).
    pub fn name(&self) -> String {
        match self {
            Method::Paper(Step::Pixels(1)) => "paper".into(),
            Method::Paper(Step::Pixels(n)) => format!("paper-{n}px"),
            Method::Paper(Step::Fraction(f)) => format!("paper-{}%", (f * 100.0).round()),
            Method::Lightstage => "lightstage".into(),
            Method::Fast => "fast".into(),
        }
    }

    /// Parses `paper`, `paper-<n>px`, `paper-<p>%`, `lightstage`, `fast`.
    pub fn from_name(s: &str) -> Option<Method> {
        match s {
            "paper" => Some(Method::Paper(Step::Pixels(1))),
            "lightstage" => Some(Method::Lightstage),
            "fast" => Some(Method::Fast),
            _ => {
                let rest = s.strip_prefix("paper-")?;
                if let Some(n) = rest.strip_suffix("px") {
                    n.parse()
                        .ok()
                        .filter(|&n| n > 0)
                        .map(|n| Method::Paper(Step::Pixels(n)))
                } else if let Some(p) = rest.strip_suffix('%') {
                    p.parse::<f64>()
                        .ok()
                        .filter(|p| *p > 0.0 && *p <= 100.0)
                        .map(|p| Method::Paper(Step::Fraction(p / 100.0)))
                } else {
                    None
                }
            }
        }
    }
}

/// Options of a fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitOptions {
    /// The method.
    pub method: Method,
    /// Choose per pixel and patch between nothing, diffuse, support and
    /// diffuse + support.
    pub select: bool,
    /// Standard deviation added to every reading's noise, in units of the
    /// monitor's full white (covers read noise where `relvar` is small).
    pub noise_floor: f64,
    /// Width of the acceptance band of the selection test, in standard
    /// deviations of the chi-square statistic.
    pub z: f64,
    /// The report's "pixel values differ less than a threshold", on the
    /// normalised readings (reading / solid reading).
    pub paper_threshold: f64,
    /// Rounds of one-pixel refinement after the closed form.
    pub polish: u32,
    /// Selection refines a support (80-move descent; diffuse + support
    /// unless that leaves at most [`TWO_TERM_EXPLAINS`] of its error) only
    /// where its error is more than this fraction of its gain over the
    /// diffuse model. 0.07 is measured on the virtual lab's scene
    /// (`vlab_acceptance`): lower lets mirror pixels take a diffuse term.
    #[serde(default = "default_support_gain")]
    pub support_gain: f64,
    /// The fast method's guarded refinement (when `polish` is 0): where the
    /// closed form leaves more than noise, polish it to convergence and keep
    /// the result only for a broad support (at least [`REFINE_MIN_AREA`] of
    /// the patch) or, on a ridge (`report9`), where it removes at least
    /// `1 - REFINE_GAIN` of the error. A compact lobe whose error polish
    /// lowers by little keeps the closed form (a mirror's: the descent walks
    /// it along the ridge towards a sun). With `select` and an identifiable
    /// set it does nothing (selection's descent follows); with `select` and
    /// an aspect-free set (`report9`) it is always on, since selection
    /// alone moves mirror lobes along the ridge (vlab 192x144 mirror 0.0921
    /// against 0.0699 with it). Off by default for plain fast: it costs
    /// about 40 % of the fast fit's rate where most pixels are not
    /// rectangles.
    #[serde(default)]
    pub refine: bool,
    /// With an identifiable set, the fast method's support may be sheared
    /// ([`Support::strips`]) to match the `uv` moment an axis-aligned
    /// rectangle leaves out; kept only where it lowers the error by more
    /// than the noise explains.
    #[serde(default = "default_shear")]
    pub shear: bool,
}

fn default_shear() -> bool {
    true
}

/// Smallest share of the patch a support must cover for the refinement to
/// keep its polished rectangle regardless of the gain (measured on the
/// virtual lab's scene: 0.3 lets mirror lobes move, 0.5 leaves diffuse
/// ones short).
pub const REFINE_MIN_AREA: f64 = 0.4;

/// On a ridge, the refinement keeps a compact support's polished rectangle
/// only where its error is at most this share of the closed form's.
pub const REFINE_GAIN: f64 = 0.9;

/// Most rounds of the refinement (it stops when no one-pixel move helps).
pub const REFINE_ROUNDS: u32 = 64;

/// A sheared support replaces the rectangle only where it leaves at most
/// this share of the rectangle's error: where the tilt is the main misfit
/// (a tilted specular lobe), not one part of a smooth diffuse one's.
/// Measured on the virtual lab (`vlab_acceptance`, moments11): without
/// it the shear also takes diffuse and shadowed pixels and relights them
/// 1-2 % worse; at 0.5 every class is at least as good as without shear
/// at 192x144; 0.25 keeps too few.
pub const SHEAR_GAIN: f64 = 0.5;

fn default_support_gain() -> f64 {
    0.07
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            method: Method::Fast,
            select: false,
            noise_floor: 1e-5,
            z: 3.0,
            paper_threshold: 0.02,
            polish: 0,
            support_gain: default_support_gain(),
            refine: false,
            shear: default_shear(),
        }
    }
}

impl FitOptions {
    /// Defaults with `method`.
    pub fn with_method(method: Method) -> FitOptions {
        FitOptions {
            method,
            ..FitOptions::default()
        }
    }
}

/// Which model a pixel-patch got.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[repr(u8)]
pub enum Model {
    /// Sees nothing of the patch (no parameters stored).
    Nothing = 0,
    /// `R` times the patch average.
    Diffuse = 1,
    /// `R` times the support average.
    Support = 2,
    /// A diffuse term plus a support.
    DiffuseSupport = 3,
}

impl Model {
    /// All models, simplest first.
    pub const ALL: [Model; 4] = [
        Model::Nothing,
        Model::Diffuse,
        Model::Support,
        Model::DiffuseSupport,
    ];

    /// Decodes the stored byte.
    pub fn from_u8(v: u8) -> Option<Model> {
        Model::ALL.get(v as usize).copied()
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Model::Nothing => "nothing",
            Model::Diffuse => "diffuse",
            Model::Support => "support",
            Model::DiffuseSupport => "diffuse+support",
        }
    }
}

/// The fit of one pixel for one patch. Relighting adds
/// `r * mean(env over support) + rd * mean(env over patch)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelFit {
    /// Camera pixel index (row-major).
    pub pixel: u32,
    /// The model.
    pub model: Model,
    /// Whether the support is determined by the readings (false on the
    /// report set's ridge of equally good rectangles).
    pub identifiable: bool,
    /// Coefficient of the support (for [`Model::Diffuse`], of the whole patch).
    pub r: [f32; 3],
    /// Diffuse coefficient of [`Model::DiffuseSupport`], else zero.
    pub rd: [f32; 3],
    /// The support (the whole patch for [`Model::Diffuse`]).
    pub support: Support,
    /// Horizontal offset per row (pixels) of the support's strips
    /// ([`Support::strips`]); 0 for an axis-aligned rectangle.
    pub shear: f32,
    /// Squared luminance residual over the patterns.
    pub residual: f32,
}

impl PixelFit {
    /// Whether the entry's support is sheared (a shear on a model with a
    /// support).
    pub fn is_sheared(&self) -> bool {
        self.shear != 0.0 && matches!(self.model, Model::Support | Model::DiffuseSupport)
    }
}

/// What one pixel's readings say, in moment space.
struct PixelData {
    /// Luminance moments `G^+ b_Y`.
    m: [f64; 6],
    /// `F M` (reading-space coordinates of `M`).
    fm: [f64; 6],
    /// Residual no model can remove.
    pure: f64,
    /// `sum_k Y_k^2`.
    yy: f64,
    /// Mean noise variance per reading.
    sigma2: f64,
}

struct Ctx<'a> {
    basis: &'a PatternBasis,
    frame: PatchFrame,
    opts: &'a FitOptions,
    whole: Support,
    whole_m: [f64; 6],
    /// Per axis (u, then v): `sum_{i < n} (i + 1/2)^2 / len^2` for
    /// `n = 0..=len`, so a support's moments need no division.
    sq_u: Vec<f64>,
    sq_v: Vec<f64>,
    /// `1 / n` for `n = 0..=max(w, h)` (entry 0 unused).
    recip: Vec<f64>,
    /// `1 / (2 w)`, `1 / (2 h)`.
    half_inv: [f64; 2],
    /// Per pattern `G^+ a_k`: the least-squares moments are `sum_k Y_k G^+ a_k`,
    /// so readings in memory go to moments without the 18 sums of `A^T L`.
    lum_w: Vec<[f64; 6]>,
    /// The factor `F` transposed (columns), for [`Ctx::f_of`].
    factor_t: [[f64; 6]; 6],
    /// The chi-square band of a support's error, in noise variances
    /// ([`Ctx::misfit`]).
    misfit_band: f64,
    /// Whether the fast method tries sheared supports (option on and an
    /// identifiable set).
    shear: bool,
    /// Whether the fast method's guarded refinement runs: asked for, or
    /// implied by selection on an aspect-free set ([`FitOptions::refine`]).
    refine: bool,
}

impl Ctx<'_> {
    fn f_of(&self, x: &[f64; 6]) -> [f64; 6] {
        // Column by column: six independent lanes the compiler vectorises.
        let mut out = [0.0f64; 6];
        for (col, xi) in self.factor_t.iter().zip(x) {
            for k in 0..6 {
                out[k] += col[k] * xi;
            }
        }
        out
    }

    fn pixel_data(&self, stats: &PatchStats, p: usize) -> (PixelData, [f32; 3]) {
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
    fn pixel_data_readings(
        &self,
        images: &[&[[f32; 3]]],
        relvars: &[Option<&[f32]>],
        p: usize,
    ) -> (PixelData, [f32; 3]) {
        let mut m = [0.0f64; 6];
        let mut rgb = [0.0f64; 3];
        let (mut yy, mut noise) = (0.0f64, 0.0f64);
        for ((img, rv), w) in images.iter().zip(relvars).zip(&self.lum_w) {
            let l = img[p].map(|c| if c.is_finite() { c as f64 } else { 0.0 });
            let y = (l[0] + l[1] + l[2]) * (1.0 / 3.0);
            for j in 0..6 {
                m[j] += w[j] * y;
            }
            for c in 0..3 {
                rgb[c] += w[0] * l[c];
            }
            yy += y * y;
            if let Some(rv) = rv {
                // As in [`PatchStats::add`]: a huge or non-finite relvar is
                // "very noisy", not infinity.
                let r = rv[p];
                let r = if r.is_finite() {
                    r.clamp(0.0, 1e6)
                } else {
                    1e6
                };
                noise += r as f64 * y * y;
            }
        }
        (
            self.pixel_data_of(m, yy, noise),
            rgb.map(|x| finite(x.max(0.0))),
        )
    }

    #[inline]
    fn pixel_data_of(&self, m: [f64; 6], yy: f64, noise: f64) -> PixelData {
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
    fn support_moments(&self, s: Support) -> [f64; 6] {
        let (x0, x1, y0, y1) = (s.x0 as usize, s.x1 as usize, s.y0 as usize, s.y1 as usize);
        let mu = (x0 + x1) as f64 * self.half_inv[0];
        let mv = (y0 + y1) as f64 * self.half_inv[1];
        let muu = (self.sq_u[x1] - self.sq_u[x0]) * self.recip[x1 - x0];
        let mvv = (self.sq_v[y1] - self.sq_v[y0]) * self.recip[y1 - y0];
        [1.0, mu, mv, muu, mu * mv, mvv]
    }

    /// Residual of `r` times the support's moments.
    #[inline]
    fn residual(&self, d: &PixelData, r: f64, s: Support) -> f64 {
        self.residual_of(d, r, &self.support_moments(s))
    }

    /// Residual of `r` times the normalised moments `ms` of any support.
    #[inline]
    fn residual_of(&self, d: &PixelData, r: f64, ms: &[f64; 6]) -> f64 {
        let fs = self.f_of(ms);
        let e: f64 = d.fm.iter().zip(&fs).map(|(a, b)| (a - r * b).powi(2)).sum();
        d.pure + e
    }

    /// The squared-error rectangle search of the report from `start`.
    fn paper_search(&self, d: &PixelData, r: f64, start: Support, step: Step) -> (Support, f64) {
        let (sx, sy) = (
            step.pixels(self.frame.w) as i32,
            step.pixels(self.frame.h) as i32,
        );
        let (w, h) = (self.frame.w as i32, self.frame.h as i32);
        let mut cur = start;
        let mut cur_e = self.residual(d, r, cur);
        let max_iter = 4 * (w / sx + h / sy) + 16;
        for _ in 0..max_iter {
            let mut best = (cur, cur_e);
            for code in 1..81 {
                // Each side moves by -1, 0 or +1 steps: base-3 digits of `code`.
                let dir = |k: u32| (code / 3i32.pow(k)) % 3 - 1;
                let x0 = (cur.x0 as i32 + dir(0) * sx).clamp(0, w);
                let x1 = (cur.x1 as i32 + dir(1) * sx).clamp(0, w);
                let y0 = (cur.y0 as i32 + dir(2) * sy).clamp(0, h);
                let y1 = (cur.y1 as i32 + dir(3) * sy).clamp(0, h);
                if x0 >= x1 || y0 >= y1 {
                    continue;
                }
                let cand = Support {
                    x0: x0 as u16,
                    x1: x1 as u16,
                    y0: y0 as u16,
                    y1: y1 as u16,
                };
                if cand == cur {
                    continue;
                }
                let e = self.residual(d, r, cand);
                if e < best.1 {
                    best = (cand, e);
                }
            }
            if best.0 == cur {
                break;
            }
            (cur, cur_e) = best;
        }
        (cur, cur_e)
    }

    /// One axis of the closed form: candidate `(start, width)` pairs for a
    /// centre `c` and wanted width `wd`, both in pixels.
    fn axis_candidates(c: f64, wd: f64, len: u32) -> ([(u32, u32); 2], usize) {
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
    fn closed_form(&self, n: &[f64; 6]) -> (f64, f64, f64, f64, f64) {
        let (w, h) = (self.frame.w as f64, self.frame.h as f64);
        let (cu, cv) = (n[1] * w, n[2] * h);
        let max_var = |c: f64, len: f64| {
            let half = c.clamp(0.0, len).min(len - c.clamp(0.0, len));
            axis_variance((2.0 * half).max(1.0), len)
        };
        if self.basis.identifies_aspect() {
            let var_u = n[3] - n[1] * n[1];
            let var_v = n[5] - n[2] * n[2];
            (cu, cv, axis_width(var_u, w), axis_width(var_v, h), 0.0)
        } else {
            let s = (n[3] + n[5] - n[1] * n[1] - n[2] * n[2]).max(0.0);
            let (mu, mv) = (max_var(cu, w), max_var(cv, h));
            let mut var_u = (s / 2.0).min(mu);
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
    fn residual_strips(&self, d: &PixelData, r: f64, strips: &Strips) -> f64 {
        self.residual_of(d, r, &strips.area_weighted(|st| self.support_moments(st)))
    }

    /// [`Ctx::residual`] and the projection of the unexplained moments
    /// `dm` on the uv direction, `e_uv^T G dm`.
    #[inline]
    fn residual_uv(&self, d: &PixelData, r: f64, s: Support) -> (f64, f64) {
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
    fn sheared_support(
        &self,
        d: &PixelData,
        r: f64,
        n: &[f64; 6],
        rect: Support,
    ) -> Option<(Support, f32, f64)> {
        let (w, h) = (self.frame.w as f64, self.frame.h as f64);
        let var_u = n[3] - n[1] * n[1];
        let var_v = n[5] - n[2] * n[2];
        let cov = n[4] - n[1] * n[2];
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
    fn fast_support(&self, d: &PixelData, r: f64, n: &[f64; 6]) -> (Support, f32, f64, bool) {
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

    /// Whether a support's error `e` exceeds what the noise explains (the
    /// chi-square band of the selection test).
    fn misfit(&self, d: &PixelData, e: f64) -> bool {
        e > d.sigma2 * self.misfit_band
    }

    /// Whether a rectangle is the only one with its readings under a set
    /// that sees `var_u + var_v` only: no other split fits in the patch.
    fn ridge_is_point(&self, s: &Support) -> bool {
        if self.basis.identifies_aspect() {
            return true;
        }
        let (w, h) = (self.frame.w as f64, self.frame.h as f64);
        // Moments from the tables (no divisions): this runs for every pixel.
        let [_, mu, mv, muu, _, mvv] = self.support_moments(*s);
        let total = (muu - mu * mu) + (mvv - mv * mv);
        let cu = mu * w;
        let cv = mv * h;
        let max_var = |c: f64, len: f64| axis_variance((2.0 * c.min(len - c)).max(1.0), len);
        let (xu, xv) = (max_var(cu, w), max_var(cv, h));
        let lo = (total - xv).max(0.0);
        let hi = xu.min(total);
        hi <= lo || axis_width(hi, w) - axis_width(lo, w) < 1.0
    }

    /// Per-channel coefficients of `r_support * m_s + r_diffuse * m_whole`
    /// by least squares in reading space, clamped at zero.
    fn two_term(&self, mc: &[[f64; 6]; 3], ms: &[f64; 6]) -> ([f32; 3], [f32; 3]) {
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

    fn channel_moments(&self, stats: &PatchStats, p: usize) -> [[f64; 6]; 3] {
        std::array::from_fn(|c| self.basis.moments(&stats.channel(p, c)))
    }
}

fn finite(x: f64) -> f32 {
    let x = x as f32;
    if x.is_finite() {
        x
    } else {
        0.0
    }
}

/// Chooses, by a nested noise test, among fitted candidates
/// `(error, n_params)` ordered simplest first: the simplest whose error
/// exceeds the best candidate's by no more than noise would explain
/// (`sigma^2 (dp + z sqrt(2 dp))` for `dp` extra parameters).
fn choose(candidates: &[(f64, f64)], sigma2: f64, z: f64) -> usize {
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

/// Fits one pixel; `prev` is the left neighbour's normalised moments and
/// support (the paper's warm start).
/// `stats` (with the pixel's index in it) is needed only by selection.
fn fit_pixel(
    ctx: &Ctx<'_>,
    (d, r_rgb): (PixelData, [f32; 3]),
    stats: Option<(&PatchStats, usize)>,
    pixel: u32,
    prev: Option<&([f64; 6], Support)>,
) -> Option<(PixelFit, [f64; 6])> {
    let r_y = d.m[0];
    if !(r_y > 0.0 && r_y.is_finite()) {
        return None;
    }
    let inv_r = 1.0 / r_y;
    let n: [f64; 6] = d.m.map(|x| x * inv_r);
    let diffuse_e = || ctx.residual(&d, r_y, ctx.whole);
    let (support, shear, support_e, identifiable) = match ctx.opts.method {
        Method::Lightstage => (ctx.whole, 0.0, diffuse_e(), true),
        Method::Fast => ctx.fast_support(&d, r_y, &n),
        Method::Paper(step) => {
            let start = match prev {
                Some((np, sp)) => {
                    let diff = n.iter().zip(np).map(|(a, b)| a - b).collect::<Vec<_>>();
                    let max_diff = ctx
                        .basis
                        .rows
                        .iter()
                        .map(|row| row.iter().zip(&diff).map(|(a, b)| a * b).sum::<f64>().abs())
                        .fold(0.0, f64::max);
                    if max_diff < ctx.opts.paper_threshold {
                        *sp
                    } else {
                        ctx.whole
                    }
                }
                None => ctx.whole,
            };
            let (s, e) = ctx.paper_search(&d, r_y, start, step);
            (s, 0.0, e, ctx.ridge_is_point(&s))
        }
    };
    let base_model = if ctx.opts.method == Method::Lightstage {
        Model::Diffuse
    } else {
        Model::Support
    };
    let mut fit = PixelFit {
        pixel,
        model: base_model,
        identifiable,
        r: r_rgb,
        rd: [0.0; 3],
        support,
        shear,
        residual: finite(support_e),
    };
    let Some((stats, p)) = stats.filter(|_| ctx.opts.select) else {
        return Some((fit, n));
    };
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
        let (s, e) = ctx.paper_search(&d, r_y, fit.support, Step::Pixels(1));
        if e < cands[2].0 {
            fit.support = s;
            fit.residual = finite(e);
            fit.identifiable = ctx.ridge_is_point(&s);
            cands[2].0 = e;
            winner = choose(&cands, d.sigma2, ctx.opts.z);
        }
    }
    if support_misfit {
        if let Some((two, e)) = diffuse_plus_support(ctx, &d, stats, p, pixel) {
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
            Some((fit, n))
        }
        _ => Some((fit, n)),
    }
}

/// Where a support has settled (see [`FitOptions::support_gain`]), the
/// diffuse + support model must leave at most this share of its error.
pub const TWO_TERM_EXPLAINS: f64 = 0.1;

/// Smallest diffuse share of the diffuse + support model.
pub const MIN_DIFFUSE_SHARE: f64 = 0.25;

/// The diffuse + support model: for a grid of diffuse shares, the closed
/// form on the remaining moments; the best rectangle then gets per-channel
/// least-squares coefficients.
fn diffuse_plus_support(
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
    for share in [0.25, 0.35, 0.5, 0.65, 0.8, 0.9] {
        let diffuse: [f64; 6] = ctx.whole_m.map(|x| x * share * r_y);
        let rest: [f64; 6] = std::array::from_fn(|i| d.m[i] - diffuse[i]);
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
    let rows: Vec<Vec<PixelFit>> = (0..n_rows)
        .into_par_iter()
        .map(|row| {
            let start = row * row_len;
            let end = (start + row_len).min(stats.n_pixels);
            fit_row(&ctx, stats, start..end, start)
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
    let rows: Vec<Vec<PixelFit>> = (0..n_rows)
        .into_par_iter()
        .map(|row| {
            let start = row * row_len;
            let end = (start + row_len).min(n_pixels);
            if opts.select {
                let stats = PatchStats::from_images(basis, images, relvars, start..end);
                fit_row(&ctx, &stats, 0..end - start, start)
            } else {
                fit_row_readings(&ctx, images, relvars, start..end)
            }
        })
        .collect();
    concat_rows(rows)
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
fn fit_row(
    ctx: &Ctx<'_>,
    stats: &PatchStats,
    range: std::ops::Range<usize>,
    first_pixel: usize,
) -> Vec<PixelFit> {
    let mut out = Vec::new();
    let mut prev: Option<([f64; 6], Support)> = None;
    let base = range.start;
    for p in range {
        let pixel = (first_pixel + p - base) as u32;
        let input = ctx.pixel_data(stats, p);
        match fit_pixel(ctx, input, Some((stats, p)), pixel, prev.as_ref()) {
            Some((fit, n)) => {
                prev = Some((n, fit.support));
                out.push(fit);
            }
            None => prev = None,
        }
    }
    out
}

/// [`fit_row`] without selection, straight from the readings of camera
/// pixels `range`.
fn fit_row_readings(
    ctx: &Ctx<'_>,
    images: &[&[[f32; 3]]],
    relvars: &[Option<&[f32]>],
    range: std::ops::Range<usize>,
) -> Vec<PixelFit> {
    let mut out = Vec::with_capacity(range.len());
    let mut prev: Option<([f64; 6], Support)> = None;
    for p in range {
        let input = ctx.pixel_data_readings(images, relvars, p);
        match fit_pixel(ctx, input, None, p as u32, prev.as_ref()) {
            Some((fit, n)) => {
                prev = Some((n, fit.support));
                out.push(fit);
            }
            None => prev = None,
        }
    }
    out
}

impl<'a> Ctx<'a> {
    fn new(basis: &'a PatternBasis, frame: PatchFrame, opts: &'a FitOptions) -> Ctx<'a> {
        let whole = Support::whole(frame);
        Ctx {
            basis,
            frame,
            opts,
            whole,
            whole_m: whole.moments(frame),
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
        }
    }
}

/// `sum_{i < n} (i + 1/2)^2 / len^2` for `n = 0..=len`.
fn axis_sq_table(len: u32) -> Vec<f64> {
    let l2 = (len as f64).max(1.0).powi(2);
    (0..=len)
        .map(|n| {
            let n = n as f64;
            (n * n * n / 3.0 - n / 12.0) / l2
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use hemi::PatternSet;

    #[test]
    fn table_moments_match_the_closed_form() {
        let frame = PatchFrame { w: 37, h: 23 };
        let basis = PatternBasis::new(PatternSet::Report9);
        let opts = FitOptions::default();
        let ctx = Ctx::new(&basis, frame, &opts);
        for s in [
            Support {
                x0: 0,
                x1: 37,
                y0: 0,
                y1: 23,
            },
            Support {
                x0: 3,
                x1: 4,
                y0: 22,
                y1: 23,
            },
            Support {
                x0: 10,
                x1: 30,
                y0: 5,
                y1: 6,
            },
        ] {
            let (a, b) = (ctx.support_moments(s), s.moments(frame));
            for i in 0..6 {
                assert!((a[i] - b[i]).abs() < 1e-12, "{s} {i}: {} vs {}", a[i], b[i]);
            }
        }
    }

    fn stats_of(set: PatternSet, mus: &[[f64; 6]]) -> (PatternBasis, PatchStats) {
        let basis = PatternBasis::new(set);
        let mut stats = PatchStats::new(mus.len());
        for k in 0..basis.n_patterns() {
            let data: Vec<[f32; 3]> = mus
                .iter()
                .map(|mu| {
                    let l = basis.readings(mu)[k] as f32;
                    [l, l, l]
                })
                .collect();
            stats.add(&basis, k, &data, None);
        }
        (basis, stats)
    }

    fn rect_mu(s: Support, frame: PatchFrame, r: f64) -> [f64; 6] {
        s.moments(frame).map(|x| x * r)
    }

    #[test]
    fn method_names_roundtrip() {
        for m in [
            Method::Fast,
            Method::Lightstage,
            Method::Paper(Step::Pixels(1)),
            Method::Paper(Step::Pixels(4)),
            Method::Paper(Step::Fraction(0.05)),
        ] {
            assert_eq!(Method::from_name(&m.name()), Some(m), "{}", m.name());
        }
        assert_eq!(Method::from_name("paper-0px"), None);
        assert_eq!(Method::from_name("quick"), None);
    }

    #[test]
    fn fast_recovers_rectangles_exactly_with_moment_sets() {
        let frame = PatchFrame { w: 64, h: 48 };
        let truth = [
            Support {
                x0: 10,
                x1: 30,
                y0: 5,
                y1: 9,
            },
            Support {
                x0: 0,
                x1: 1,
                y0: 0,
                y1: 1,
            },
            Support {
                x0: 63,
                x1: 64,
                y0: 20,
                y1: 48,
            },
            Support::whole(frame),
        ];
        let mus: Vec<_> = truth.iter().map(|&s| rect_mu(s, frame, 0.8)).collect();
        for set in [PatternSet::Moments6, PatternSet::Moments11] {
            let (basis, stats) = stats_of(set, &mus);
            let fits = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
            assert_eq!(fits.len(), truth.len());
            for (f, t) in fits.iter().zip(&truth) {
                assert_eq!(f.support, *t, "{set}");
                assert!(f.identifiable);
                assert!((f.r[0] - 0.8).abs() < 1e-5);
                assert!(f.residual < 1e-6, "{}", f.residual);
            }
        }
    }

    #[test]
    fn fast_shears_tilted_lobes_and_leaves_rectangles_axis_aligned() {
        let frame = PatchFrame { w: 64, h: 48 };
        // Tilted lobes built as sheared supports (leaning right and left,
        // one reaching the bottom row) and one plain rectangle.
        let cases = [
            (
                Support {
                    x0: 20,
                    x1: 26,
                    y0: 8,
                    y1: 40,
                },
                1.0f32,
            ),
            (
                Support {
                    x0: 30,
                    x1: 34,
                    y0: 4,
                    y1: 28,
                },
                -0.75,
            ),
            (
                Support {
                    x0: 40,
                    x1: 48,
                    y0: 16,
                    y1: 48,
                },
                0.5,
            ),
            (
                Support {
                    x0: 10,
                    x1: 30,
                    y0: 5,
                    y1: 9,
                },
                0.0,
            ),
        ];
        let mus: Vec<_> = cases
            .iter()
            .map(|(s, shear)| s.strips(*shear, frame).moments(frame).map(|x| x * 0.6))
            .collect();
        for set in [PatternSet::Moments6, PatternSet::Moments11] {
            let (basis, stats) = stats_of(set, &mus);
            let sheared = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
            let plain = fit_patch(
                &stats,
                &basis,
                frame,
                &FitOptions {
                    shear: false,
                    ..FitOptions::default()
                },
                1,
            );
            assert_eq!(sheared.len(), cases.len());
            for ((f, p), (truth, shear)) in sheared.iter().zip(&plain).zip(&cases) {
                assert_eq!(p.shear, 0.0, "{set}: shear off");
                assert!(f.residual <= p.residual, "{set}: {f:?} vs {p:?}");
                if *shear == 0.0 {
                    assert_eq!((f.support, f.shear), (*truth, 0.0), "{set}");
                    continue;
                }
                // The sheared closed form matches every moment, the
                // rectangle cannot match the uv one.
                assert_eq!(f.shear.signum(), shear.signum(), "{set}: {f:?}");
                assert!(
                    f.residual <= SHEAR_GAIN as f32 * p.residual,
                    "{set}: {f:?} vs {p:?}"
                );
                let got = f.support.strips(f.shear, frame).moments(frame);
                let want = truth.strips(*shear, frame).moments(frame);
                // Within a pixel: the strips' rounding makes the across
                // width a whole number of pixels.
                for k in 1..6 {
                    assert!(
                        (got[k] - want[k]).abs() < 1.0 / 48.0,
                        "{set} moment {k}: {got:?} vs {want:?}"
                    );
                }
            }
        }
        // The report set cannot tell var u from var v: no shear there.
        let (basis, stats) = stats_of(PatternSet::Report9, &mus);
        for f in fit_patch(&stats, &basis, frame, &FitOptions::default(), 1) {
            assert_eq!(f.shear, 0.0);
        }
    }

    #[test]
    fn refinement_never_raises_the_error_and_leaves_rectangles_alone() {
        let frame = PatchFrame { w: 64, h: 48 };
        // Lobes that are no rectangle (two overlapping ones, broad and
        // compact) and one exact rectangle.
        let lobe = |a: Support, b: Support| {
            let (ma, mb) = (rect_mu(a, frame, 0.5), rect_mu(b, frame, 0.3));
            std::array::from_fn(|j| ma[j] + mb[j])
        };
        let rect = |x0, x1, y0, y1| Support { x0, x1, y0, y1 };
        let mus = vec![
            lobe(rect(2, 60, 3, 40), rect(10, 50, 20, 46)),
            lobe(rect(20, 26, 10, 14), rect(22, 30, 11, 13)),
            lobe(rect(0, 8, 0, 30), rect(0, 3, 20, 48)),
            rect_mu(rect(12, 40, 6, 30), frame, 0.7),
        ];
        for set in [PatternSet::Report9, PatternSet::Moments11] {
            let (basis, stats) = stats_of(set, &mus);
            let closed = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
            let refine = FitOptions {
                refine: true,
                ..FitOptions::default()
            };
            let refined = fit_patch(&stats, &basis, frame, &refine, 1);
            assert_eq!(closed.len(), refined.len());
            let mut moved = 0;
            for (c, r) in closed.iter().zip(&refined) {
                assert!(r.residual <= c.residual * (1.0 + 1e-6), "{set}");
                moved += usize::from(c.support != r.support);
            }
            // With an identifiable set the exact rectangle is no misfit: left
            // as the closed form gave it (with report9 snapping on the ridge
            // leaves a misfit that a move may lower).
            if set == PatternSet::Moments11 {
                assert_eq!(closed[3].support, refined[3].support, "{set}");
            }
            // The broad two-rectangle lobe is polished.
            assert!(moved >= 1, "{set}: nothing refined");
            assert!(refined[0].residual < closed[0].residual, "{set}");
            // With selection the flag changes nothing: on report9 selection
            // refines anyway, on moments11 never.
            let select = FitOptions {
                select: true,
                ..FitOptions::default()
            };
            let select_refine = FitOptions {
                refine: true,
                ..select.clone()
            };
            let a = fit_patch(&stats, &basis, frame, &select, 1);
            let b = fit_patch(&stats, &basis, frame, &select_refine, 1);
            assert_eq!(a, b, "{set}");
        }
        // Without selection report9's refinement stays opt-in: the closed
        // form differs from the refined fit above.
        let (basis, stats) = stats_of(PatternSet::Report9, &mus);
        let plain = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
        let refined = fit_patch(
            &stats,
            &basis,
            frame,
            &FitOptions {
                refine: true,
                ..FitOptions::default()
            },
            1,
        );
        assert_ne!(plain, refined);
    }

    #[test]
    fn report_set_lands_on_the_ridge_and_says_so() {
        // A square and a sliver with the same centre and w^2 + h^2 give the
        // same readings; the canonical answer is the squarest.
        let frame = PatchFrame { w: 100, h: 100 };
        let square = Support {
            x0: 40,
            x1: 60,
            y0: 40,
            y1: 60,
        };
        let sliver = Support {
            x0: 36,
            x1: 64,
            y0: 49,
            y1: 51,
        };
        let (basis, _) = stats_of(PatternSet::Report9, &[]);
        let ra = basis.readings(&rect_mu(square, frame, 1.0));
        let rb = basis.readings(&rect_mu(sliver, frame, 1.0));
        let max_diff = ra
            .iter()
            .zip(&rb)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(max_diff < 1e-3, "{max_diff}");
        let (basis, stats) = stats_of(
            PatternSet::Report9,
            &[rect_mu(sliver, frame, 1.0), rect_mu(square, frame, 1.0)],
        );
        let fits = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
        for f in &fits {
            assert!(!f.identifiable);
            let (w, h) = (f.support.width() as i32, f.support.height() as i32);
            assert!((w - h).abs() <= 2, "{}", f.support);
        }
        // A single-pixel support has no ridge.
        let dot = Support {
            x0: 10,
            x1: 11,
            y0: 70,
            y1: 71,
        };
        let (basis, stats) = stats_of(PatternSet::Report9, &[rect_mu(dot, frame, 2.0)]);
        let fits = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
        assert_eq!(fits[0].support, dot);
        assert!(fits[0].identifiable);
    }

    #[test]
    fn paper_search_finds_a_rectangle_from_the_whole_patch() {
        let frame = PatchFrame { w: 40, h: 30 };
        let truth = Support {
            x0: 5,
            x1: 17,
            y0: 20,
            y1: 26,
        };
        let (basis, stats) = stats_of(PatternSet::Moments6, &[rect_mu(truth, frame, 1.5)]);
        let opts = FitOptions::with_method(Method::Paper(Step::Pixels(1)));
        let fits = fit_patch(&stats, &basis, frame, &opts, 1);
        assert_eq!(fits[0].support, truth);
        let lightstage = fit_patch(
            &stats,
            &basis,
            frame,
            &FitOptions::with_method(Method::Lightstage),
            1,
        );
        assert_eq!(lightstage[0].support, Support::whole(frame));
        assert_eq!(lightstage[0].model, Model::Diffuse);
        assert!(lightstage[0].residual > fits[0].residual);
    }

    #[test]
    fn selection_picks_the_simplest_adequate_model() {
        let frame = PatchFrame { w: 32, h: 32 };
        let whole = Support::whole(frame);
        let spot = Support {
            x0: 4,
            x1: 8,
            y0: 20,
            y1: 23,
        };
        let diffuse = rect_mu(whole, frame, 1.0);
        let specular = rect_mu(spot, frame, 1.0);
        let both: [f64; 6] = std::array::from_fn(|i| diffuse[i] * 0.5 + specular[i] * 0.5);
        let mus = [[0.0; 6], diffuse, specular, both];
        let (basis, stats) = stats_of(PatternSet::Moments11, &mus);
        let opts = FitOptions {
            select: true,
            ..FitOptions::default()
        };
        let fits = fit_patch(&stats, &basis, frame, &opts, 4);
        let models: Vec<_> = fits.iter().map(|f| (f.pixel, f.model)).collect();
        assert_eq!(
            models,
            vec![
                (1, Model::Diffuse),
                (2, Model::Support),
                (3, Model::DiffuseSupport)
            ]
        );
        let ds = fits[2];
        assert!(
            (ds.rd[0] - 0.5).abs() < 0.1 && (ds.r[0] - 0.5).abs() < 0.1,
            "{ds:?}"
        );
    }
}
