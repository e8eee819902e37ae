//! The smooth model: a quadratic weight over the whole patch, the one
//! function whose six moments the identifiable sets (`moments6`,
//! `moments11`) determine exactly.
//!
//! Moments are taken against `phi = [1, u, v, u^2, uv, v^2]` over the
//! patch's monitor pixels (`u`, `v` at pixel centres, as
//! [`crate::support`]). The weight `w(x) = sum_j c_j phi_j(x) / N` over the
//! patch's `N` pixels has moments `H c`, with `H_ij` the mean over the
//! pixels of `phi_i phi_j`; so `c = H^-1 M` gives the weight whose moments
//! are the measured `M`, and its light under a picture `E` is
//! `sum_x w(x) E(x) = sum_j c_j mean(phi_j E)`: exact for every picture
//! that is quadratic over the patch. Where a reflectance varies smoothly
//! across a patch (a diffuse or rough surface near the monitor, lit at
//! angles that change over the patch), this is what the readings say of
//! it; the diffuse model's uniform weight and a support's rectangle are not.
//!
//! A pixel-patch stores its shape as the normalised moments
//! `[E u, E v, E u^2, E uv, E v^2]` (shared by the channels, as a support
//! is) and its per-channel solid reading `r`. The weight is kept only where
//! it is nowhere negative on the patch ([`SmoothFrame::min_weight`]), so no
//! environment can make its light negative.

// Index loops read as the matrix formulas they implement.
#![allow(clippy::needless_range_loop)]

use crate::support::PatchFrame;

/// The smooth model's algebra on one patch frame.
#[derive(Clone, Debug)]
pub struct SmoothFrame {
    frame: PatchFrame,
    /// `H^-1`.
    h_inv: [[f64; 6]; 6],
}

/// Smallest weight, relative to the mean weight `1 / N`, that a stored
/// shape may have anywhere on its patch: the f32 rounding of a shape whose
/// weight touches zero at a corner.
pub const MIN_WEIGHT_TOLERANCE: f64 = 1e-3;

impl SmoothFrame {
    /// The algebra of `frame`; `None` where a quadratic is not determined
    /// by the pixel centres (fewer than 3 columns or rows).
    pub fn new(frame: PatchFrame) -> Option<SmoothFrame> {
        if frame.w < 3 || frame.h < 3 {
            return None;
        }
        // Means over the pixel centres of u^a and v^b, a, b = 0..=4.
        let powers = |len: u32| -> [f64; 5] {
            let mut s = [0.0f64; 5];
            for i in 0..len {
                let u = (i as f64 + 0.5) / len as f64;
                let mut p = 1.0;
                for k in 0..5 {
                    s[k] += p;
                    p *= u;
                }
            }
            s.map(|x| x / len as f64)
        };
        let (pu, pv) = (powers(frame.w), powers(frame.h));
        // phi_j = u^a v^b with (a, b) per monomial.
        const EXP: [(usize, usize); 6] = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)];
        let mut h = [[0.0f64; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                h[i][j] = pu[EXP[i].0 + EXP[j].0] * pv[EXP[i].1 + EXP[j].1];
            }
        }
        let h_inv = invert(h)?;
        Some(SmoothFrame { frame, h_inv })
    }

    /// The frame.
    pub fn frame(&self) -> PatchFrame {
        self.frame
    }

    /// `c = H^-1 [1, shape]`: the coefficients on `phi` of the weight with
    /// total 1 and normalised moments `shape`.
    pub fn coefficients(&self, shape: &[f64; 5]) -> [f64; 6] {
        let m = [1.0, shape[0], shape[1], shape[2], shape[3], shape[4]];
        std::array::from_fn(|i| (0..6).map(|j| self.h_inv[i][j] * m[j]).sum())
    }

    /// The least value of `sum_j c_j phi_j` over the rectangle of the
    /// patch's pixel centres (times `1 / N`, the weight of one pixel): at
    /// a corner, at an edge's stationary point or at the interior one. At
    /// most the least over the pixels themselves.
    pub fn min_weight(&self, c: &[f64; 6]) -> f64 {
        let (w, h) = (self.frame.w as f64, self.frame.h as f64);
        let (u0, u1) = (0.5 / w, 1.0 - 0.5 / w);
        let (v0, v1) = (0.5 / h, 1.0 - 0.5 / h);
        let q = |u: f64, v: f64| {
            c[0] + c[1] * u + c[2] * v + c[3] * u * u + c[4] * u * v + c[5] * v * v
        };
        let mut least = q(u0, v0).min(q(u0, v1)).min(q(u1, v0)).min(q(u1, v1));
        // Along an edge of fixed u: d/dv = c2 + c4 u + 2 c5 v.
        for u in [u0, u1] {
            if c[5] > 0.0 {
                let v = -(c[2] + c[4] * u) / (2.0 * c[5]);
                if (v0..=v1).contains(&v) {
                    least = least.min(q(u, v));
                }
            }
        }
        for v in [v0, v1] {
            if c[3] > 0.0 {
                let u = -(c[1] + c[4] * v) / (2.0 * c[3]);
                if (u0..=u1).contains(&u) {
                    least = least.min(q(u, v));
                }
            }
        }
        // Interior: [2 c3, c4; c4, 2 c5] (u, v) = -(c1, c2).
        let det = 4.0 * c[3] * c[5] - c[4] * c[4];
        if det > 0.0 && c[3] > 0.0 {
            let u = (-2.0 * c[5] * c[1] + c[4] * c[2]) / det;
            let v = (-2.0 * c[3] * c[2] + c[4] * c[1]) / det;
            if (u0..=u1).contains(&u) && (v0..=v1).contains(&v) {
                least = least.min(q(u, v));
            }
        }
        least / (w * h)
    }

    /// Whether the weight of `shape` is nowhere below `-tolerance` times
    /// the mean weight on the patch (and its values are finite).
    pub fn is_nonnegative(&self, shape: &[f64; 5], tolerance: f64) -> bool {
        let c = self.coefficients(shape);
        let n = (self.frame.w * self.frame.h) as f64;
        let least = self.min_weight(&c);
        least.is_finite() && c.iter().all(|x| x.is_finite()) && least * n >= -tolerance
    }
}

/// The normalised moments `[E u, E v, E u^2, E uv, E v^2]` of a weight
/// given at the pixel centres of `frame` (the shape a smooth entry stores
/// for it).
pub fn shape_of(frame: PatchFrame, weight: impl Fn(f64, f64) -> f64) -> [f64; 5] {
    let mut m = [0.0f64; 6];
    for y in 0..frame.h {
        for x in 0..frame.w {
            let u = (x as f64 + 0.5) / frame.w as f64;
            let v = (y as f64 + 0.5) / frame.h as f64;
            let q = weight(u, v);
            for (k, phi) in [1.0, u, v, u * u, u * v, v * v].iter().enumerate() {
                m[k] += q * phi;
            }
        }
    }
    [
        m[1] / m[0],
        m[2] / m[0],
        m[3] / m[0],
        m[4] / m[0],
        m[5] / m[0],
    ]
}

/// Gauss–Jordan inverse with partial pivoting; `None` when singular.
fn invert(mut a: [[f64; 6]; 6]) -> Option<[[f64; 6]; 6]> {
    let mut inv = [[0.0f64; 6]; 6];
    for i in 0..6 {
        inv[i][i] = 1.0;
    }
    let scale = a.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
    for col in 0..6 {
        let pivot = (col..6).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))?;
        if a[pivot][col].abs() <= 1e-14 * scale {
            return None;
        }
        a.swap(col, pivot);
        inv.swap(col, pivot);
        let p = a[col][col];
        for j in 0..6 {
            a[col][j] /= p;
            inv[col][j] /= p;
        }
        for row in 0..6 {
            if row != col {
                let f = a[row][col];
                if f != 0.0 {
                    for j in 0..6 {
                        a[row][j] -= f * a[col][j];
                        inv[row][j] -= f * inv[col][j];
                    }
                }
            }
        }
    }
    Some(inv)
}

/// Per channel, `mean over the patch's pixels of phi_j E` for the pixels
/// of `rect` in a monitor picture `px_w` wide (f64 sums with the patch's
/// own origin, as the summed-area tables).
pub fn picture_moments(picture: &[[f32; 3]], px_w: usize, rect: &hemi::PixelRect) -> [[f64; 3]; 6] {
    let (w, h) = (rect.width() as usize, rect.height() as usize);
    let mut acc = [[0.0f64; 3]; 6];
    for y in 0..h {
        let v = (y as f64 + 0.5) / h as f64;
        // Per row: sums of E, u E, u^2 E.
        let mut row = [[0.0f64; 3]; 3];
        let src = &picture[(rect.y0 as usize + y) * px_w + rect.x0 as usize..][..w];
        for (x, p) in src.iter().enumerate() {
            let u = (x as f64 + 0.5) / w as f64;
            for c in 0..3 {
                let e = p[c] as f64;
                row[0][c] += e;
                row[1][c] += u * e;
                row[2][c] += u * u * e;
            }
        }
        for c in 0..3 {
            acc[0][c] += row[0][c];
            acc[1][c] += row[1][c];
            acc[2][c] += v * row[0][c];
            acc[3][c] += row[2][c];
            acc[4][c] += v * row[1][c];
            acc[5][c] += v * v * row[0][c];
        }
    }
    let inv = 1.0 / (w * h).max(1) as f64;
    acc.map(|m| m.map(|x| x * inv))
}

/// The light of a smooth entry with solid reading `r` and coefficients
/// `c` ([`SmoothFrame::coefficients`]) under a patch's
/// [`picture_moments`], clamped at zero per channel.
#[inline]
pub fn light(r: [f32; 3], c: &[f64; 6], moments: &[[f64; 3]; 6]) -> [f64; 3] {
    std::array::from_fn(|ch| {
        let s: f64 = (0..6).map(|j| c[j] * moments[j][ch]).sum();
        (r[ch] as f64 * s).max(0.0)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use hemi::PixelRect;

    fn rect(w: u32, h: u32) -> PixelRect {
        PixelRect {
            x0: 0,
            y0: 0,
            x1: w,
            y1: h,
        }
    }

    #[test]
    fn a_quadratic_weight_is_recovered_and_relit_exactly() {
        let (w, h) = (23u32, 17u32);
        let sf = SmoothFrame::new(PatchFrame { w, h }).unwrap();
        let weight = |u: f64, v: f64| 1.0 + 0.8 * u - 0.3 * v + 0.5 * u * v + 0.2 * v * v;
        let shape = shape_of(PatchFrame { w, h }, weight);
        let c = sf.coefficients(&shape);
        // A picture with a hot pixel and a gradient: the exact light is the
        // weighted sum over pixels.
        let mut pic = vec![[0.0f32; 3]; (w * h) as usize];
        let (mut exact, mut total) = ([0.0f64; 3], 0.0f64);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = ((x as f64 + 0.5) / w as f64, (y as f64 + 0.5) / h as f64);
                let e = if (x, y) == (20, 3) { 1e5 } else { 0.2 + u };
                pic[(y * w + x) as usize] = [e as f32, (2.0 * e) as f32, 0.5];
                total += weight(u, v);
            }
        }
        for y in 0..h {
            for x in 0..w {
                let (u, v) = ((x as f64 + 0.5) / w as f64, (y as f64 + 0.5) / h as f64);
                let p = pic[(y * w + x) as usize];
                for ch in 0..3 {
                    exact[ch] += weight(u, v) / total * p[ch] as f64;
                }
            }
        }
        let got = light(
            [1.0; 3],
            &c,
            &picture_moments(&pic, w as usize, &rect(w, h)),
        );
        for ch in 0..3 {
            assert!(
                (got[ch] - exact[ch]).abs() <= 1e-9 * exact[ch],
                "channel {ch}: {} against {}",
                got[ch],
                exact[ch]
            );
        }
        assert!(sf.is_nonnegative(&shape, 0.0));
    }

    #[test]
    fn a_uniform_weight_has_the_patch_mean() {
        let (w, h) = (8u32, 6u32);
        let sf = SmoothFrame::new(PatchFrame { w, h }).unwrap();
        let shape = shape_of(PatchFrame { w, h }, |_, _| 1.0);
        let c = sf.coefficients(&shape);
        let n = (w * h) as f64;
        assert!((sf.min_weight(&c) * n - 1.0).abs() < 1e-9);
        assert!((c[0] - 1.0).abs() < 1e-9 && c[1..].iter().all(|x| x.abs() < 1e-9));
    }

    #[test]
    fn weights_negative_anywhere_are_found() {
        let (w, h) = (16u32, 12u32);
        let sf = SmoothFrame::new(PatchFrame { w, h }).unwrap();
        // Zero on the line u = 0.3 inside, negative left of it.
        let line = shape_of(PatchFrame { w, h }, |u, _| u - 0.3);
        assert!(!sf.is_nonnegative(&line, 1e-3));
        // A bowl whose minimum is inside the patch and below zero.
        let bowl = shape_of(PatchFrame { w, h }, |u, v| {
            (u - 0.6).powi(2) + (v - 0.4).powi(2) - 0.01
        });
        assert!(!sf.is_nonnegative(&bowl, 1e-3));
        // A saddle negative at one corner only.
        let saddle = shape_of(PatchFrame { w, h }, |u, v| 0.2 + u * v - 0.5 * u * u);
        let c = sf.coefficients(&saddle);
        let corner = {
            let (u, v) = (1.0 - 0.5 / w as f64, 0.5 / h as f64);
            c[0] + c[1] * u + c[2] * v + c[3] * u * u + c[4] * u * v + c[5] * v * v
        };
        assert!(corner < 0.0 && !sf.is_nonnegative(&saddle, 1e-3));
        // A weight touching zero at a corner passes at the tolerance.
        let touch = shape_of(PatchFrame { w, h }, |u, _| u - 0.5 / w as f64);
        assert!(sf.is_nonnegative(&touch, 1e-3));
    }

    proptest::proptest! {
        /// Any weight quadratic and positive over any frame from 3x3 up:
        /// its stored shape relights any picture as the weighted sum over
        /// the pixels does, and passes the reader's check.
        #[test]
        fn any_quadratic_weight_relights_as_its_pixel_sum(
            w in 3u32..40,
            h in 3u32..40,
            k in proptest::array::uniform5(-0.19f64..0.19),
            seed in 0u64..1000,
        ) {
            let frame = PatchFrame { w, h };
            let sf = SmoothFrame::new(frame).unwrap();
            let weight = |u: f64, v: f64| 1.0 + k[0] * u + k[1] * v + k[2] * u * u + k[3] * u * v + k[4] * v * v;
            let shape = shape_of(frame, weight);
            proptest::prop_assert!(sf.is_nonnegative(&shape, 0.0));
            let mut rng = hemi::rng::SplitMix64::new(seed);
            let pic: Vec<[f32; 3]> = (0..w * h)
                .map(|_| {
                    let e = if rng.uniform() < 0.02 { 1e5 } else { rng.uniform() };
                    [e as f32, (0.5 * e) as f32, 1.0]
                })
                .collect();
            let (mut want, mut total) = ([0.0f64; 3], 0.0f64);
            for y in 0..h {
                for x in 0..w {
                    let q = weight((x as f64 + 0.5) / w as f64, (y as f64 + 0.5) / h as f64);
                    total += q;
                    for c in 0..3 {
                        want[c] += q * pic[(y * w + x) as usize][c] as f64;
                    }
                }
            }
            let got = light([1.0; 3], &sf.coefficients(&shape), &picture_moments(&pic, w as usize, &rect(w, h)));
            for c in 0..3 {
                let want = want[c] / total;
                proptest::prop_assert!((got[c] - want).abs() <= 1e-8 * want.max(1e-3), "{} against {}", got[c], want);
            }
        }
    }

    #[test]
    fn frames_too_narrow_for_a_quadratic_have_none() {
        assert!(SmoothFrame::new(PatchFrame { w: 2, h: 10 }).is_none());
        assert!(SmoothFrame::new(PatchFrame { w: 10, h: 2 }).is_none());
        assert!(SmoothFrame::new(PatchFrame { w: 3, h: 3 }).is_some());
    }
}
