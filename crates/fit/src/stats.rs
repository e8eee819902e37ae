//! Per-pixel sufficient statistics of one patch's readings, accumulated one
//! photograph at a time.
//!
//! Every method's error for every candidate model is a function of
//! `b_c = A^T L_c` (six numbers per colour channel), `sum_k Y_k^2` and the
//! readings' noise, so the worker never holds more than one photograph and
//! these 92 bytes per camera pixel: a side of a 24 MP camera is fitted one
//! patch at a time in about 2 GB plus one image. `Y` is the mean of the
//! three channels; the support is fitted to `Y`, the reflection coefficient
//! per channel.

use crate::basis::PatternBasis;

/// Statistics of one patch for every camera pixel.
#[derive(Clone, Debug)]
pub struct PatchStats {
    /// Camera pixels.
    pub n_pixels: usize,
    /// `A^T L` per pixel: six moments for R, then G, then B.
    pub b: Vec<[f32; 18]>,
    /// `sum_k Y_k^2` per pixel (f64: the residual is a difference of it).
    pub yy: Vec<f64>,
    /// `sum_k relvar_k Y_k^2` per pixel: the readings' variance from the HDR merge.
    pub noise: Vec<f32>,
    /// `sum_k |Y_k|` per pixel, and `sum_k relvar_k Y_k^2 |Y_k|`: with
    /// `yy` and `noise`, the line through the readings' stated variances
    /// against their size ([`PatchStats::zero_noise`]).
    pub abs_y: Vec<f32>,
    /// See [`PatchStats::abs_y`].
    pub noise_abs_y: Vec<f32>,
    /// Number of photographs added.
    pub n_added: usize,
}

impl PatchStats {
    /// Empty statistics for `n_pixels` camera pixels.
    pub fn new(n_pixels: usize) -> PatchStats {
        PatchStats {
            n_pixels,
            b: vec![[0.0; 18]; n_pixels],
            yy: vec![0.0; n_pixels],
            noise: vec![0.0; n_pixels],
            abs_y: vec![0.0; n_pixels],
            noise_abs_y: vec![0.0; n_pixels],
            n_added: 0,
        }
    }

    /// Adds the photograph of pattern `pattern_idx` (index into the set's
    /// patterns). `relvar`, if given, is the relative variance per pixel.
    /// Non-finite values are treated as unknown (zero reading, no weight
    /// change) rather than spread into the fit.
    pub fn add(
        &mut self,
        basis: &PatternBasis,
        pattern_idx: usize,
        data: &[[f32; 3]],
        relvar: Option<&[f32]>,
    ) {
        let row = basis.rows[pattern_idx].map(|c| c as f32);
        let nz: Vec<usize> = (0..6).filter(|&i| row[i] != 0.0).collect();
        for (p, l) in data.iter().enumerate() {
            let l = l.map(|c| if c.is_finite() { c } else { 0.0 });
            let b = &mut self.b[p];
            for &i in &nz {
                b[i] += row[i] * l[0];
                b[6 + i] += row[i] * l[1];
                b[12 + i] += row[i] * l[2];
            }
            let y = (l[0] + l[1] + l[2]) / 3.0;
            self.yy[p] += (y as f64) * (y as f64);
            self.abs_y[p] += y.abs();
            if let Some(rv) = relvar {
                let r = rv[p];
                // A huge relvar marks a pixel with no valid sample: cap it so
                // the test sees "very noisy", not infinity.
                let r = if r.is_finite() {
                    r.clamp(0.0, 1e6)
                } else {
                    1e6
                };
                self.noise[p] += r * y * y;
                self.noise_abs_y[p] += r * y * y * y.abs();
            }
        }
        self.n_added += 1;
    }

    /// Statistics of camera pixels `range` from all of a patch's
    /// photographs at once (one per pattern, in the set's order), pixel by
    /// pixel so that the sums stay in registers: the fast path when the
    /// images fit in memory. Pixel `range.start` becomes index 0.
    pub fn from_images(
        basis: &PatternBasis,
        images: &[&[[f32; 3]]],
        relvars: &[Option<&[f32]>],
        range: std::ops::Range<usize>,
    ) -> PatchStats {
        let n = range.len();
        let rows: Vec<[f32; 6]> = basis.rows.iter().map(|r| r.map(|c| c as f32)).collect();
        let mut st = PatchStats {
            n_pixels: n,
            b: Vec::with_capacity(n),
            yy: Vec::with_capacity(n),
            noise: Vec::with_capacity(n),
            abs_y: Vec::with_capacity(n),
            noise_abs_y: Vec::with_capacity(n),
            n_added: images.len(),
        };
        for p in range {
            let mut b = [0.0f32; 18];
            let mut yy = 0.0f64;
            let mut noise = 0.0f32;
            let (mut abs_y, mut noise_abs_y) = (0.0f32, 0.0f32);
            for (k, img) in images.iter().enumerate() {
                let l = img[p].map(|c| if c.is_finite() { c } else { 0.0 });
                let a = &rows[k];
                for j in 0..6 {
                    b[j] += a[j] * l[0];
                    b[6 + j] += a[j] * l[1];
                    b[12 + j] += a[j] * l[2];
                }
                let y = (l[0] + l[1] + l[2]) / 3.0;
                yy += (y as f64) * (y as f64);
                abs_y += y.abs();
                if let Some(rv) = relvars[k] {
                    let r = rv[p];
                    let r = if r.is_finite() {
                        r.clamp(0.0, 1e6)
                    } else {
                        1e6
                    };
                    noise += r * y * y;
                    noise_abs_y += r * y * y * y.abs();
                }
            }
            st.b.push(b);
            st.yy.push(yy);
            st.noise.push(noise);
            st.abs_y.push(abs_y);
            st.noise_abs_y.push(noise_abs_y);
        }
        st
    }

    /// The luminance statistics of pixel `p`: `(b_Y, yy, noise)`.
    pub fn luminance(&self, p: usize) -> ([f64; 6], f64, f64) {
        let b = &self.b[p];
        let mut by = [0.0; 6];
        for (i, v) in by.iter_mut().enumerate() {
            *v = (b[i] as f64 + b[6 + i] as f64 + b[12 + i] as f64) / 3.0;
        }
        (by, self.yy[p], self.noise[p] as f64)
    }

    /// The variance a reading of pixel `p` would have if its expectation
    /// were zero, from the readings' own stated variances `v_k = relvar_k
    /// Y_k^2`: the intercept `a` of the least-squares line `v ~ a + c |Y|`
    /// through the pixel's readings (additive noise plus noise that grows
    /// with the signal, as photon noise does), clamped to `[0, mean v]`.
    /// Where the stated noise grows faster than `|Y|` (a constant relative
    /// variance) the line underestimates `a`, so a test built on it keeps
    /// a reading rather than drops it. Zero where the readings' sizes are
    /// all alike (no line), without `relvar`, or before any photograph.
    pub fn zero_noise(&self, p: usize) -> f64 {
        let k = self.n_added as f64;
        let (sx, sxx) = (self.abs_y[p] as f64, self.yy[p]);
        let (sv, sxv) = (self.noise[p] as f64, self.noise_abs_y[p] as f64);
        let det = k * sxx - sx * sx;
        if det.is_nan() || det <= 1e-6 * k * sxx {
            return 0.0;
        }
        let a = (sv * sxx - sx * sxv) / det;
        if a.is_finite() {
            a.clamp(0.0, sv / k)
        } else {
            0.0
        }
    }

    /// `b` of channel `c` (0 = R) at pixel `p`.
    pub fn channel(&self, p: usize, c: usize) -> [f64; 6] {
        let b = &self.b[p];
        std::array::from_fn(|i| b[6 * c + i] as f64)
    }
}
