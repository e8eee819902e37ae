//! Supports: axis-aligned rectangles of whole monitor pixels inside a patch,
//! and their exact pattern averages.
//!
//! A support is given in patch-local pixel coordinates, `x0 <= x < x1`,
//! `y0 <= y < y1`, with `(0, 0)` the patch's first pixel. Pixel `i` of a
//! patch `w` pixels wide has `u = (i + 1/2) / w` ([`hemi::PixelRect::uv_of_pixel`]).
//! The average of a quadratic pattern over the support's pixels is then a
//! closed-form sum of powers, so [`Support::moments`] is exact on the
//! discrete monitor, not an approximation by the continuous integral.

use crate::moments::Moments;
use serde::{Deserialize, Serialize};

/// A rectangle of patch pixels (patch-local, half-open).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct Support {
    /// First column.
    pub x0: u16,
    /// First row.
    pub y0: u16,
    /// One past the last column.
    pub x1: u16,
    /// One past the last row.
    pub y1: u16,
}

impl Support {
    /// The whole `w x h` patch.
    pub fn whole(frame: PatchFrame) -> Support {
        Support {
            x0: 0,
            y0: 0,
            x1: frame.w as u16,
            y1: frame.h as u16,
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.x1 as u32 - self.x0 as u32
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.y1 as u32 - self.y0 as u32
    }

    /// Whether the rectangle is non-empty and inside `frame`.
    pub fn is_valid(&self, frame: PatchFrame) -> bool {
        self.x0 < self.x1
            && self.y0 < self.y1
            && self.x1 as u32 <= frame.w
            && self.y1 as u32 <= frame.h
    }

    /// The normalised moments `[1, E u, E v, E u^2, E uv, E v^2]` of the
    /// uniform distribution over the support's pixel centres.
    pub fn moments(&self, frame: PatchFrame) -> Moments {
        let (mu, muu) = axis_moments(self.x0 as u32, self.x1 as u32, frame.w);
        let (mv, mvv) = axis_moments(self.y0 as u32, self.y1 as u32, frame.h);
        Moments([1.0, mu, mv, muu, mu * mv, mvv])
    }
}

/// Most strips a sheared support is cut into (relighting costs one
/// summed-area lookup per strip).
pub const MAX_STRIPS: usize = 8;

/// The strips of a sheared support: `n` rectangles, the first `n` of `rects`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Strips {
    /// Number of non-empty strips.
    pub n: usize,
    /// The strips (patch-local), rows in increasing order.
    pub rects: [Support; MAX_STRIPS],
}

impl Strips {
    /// The non-empty strips.
    pub fn as_slice(&self) -> &[Support] {
        &self.rects[..self.n]
    }

    /// Total number of pixels.
    pub fn area(&self) -> f64 {
        self.as_slice()
            .iter()
            .map(|s| s.width() as f64 * s.height() as f64)
            .sum()
    }

    /// The normalised moments of the uniform distribution over the strips'
    /// pixel centres (exact sums, like [`Support::moments`]).
    pub fn moments(&self, frame: PatchFrame) -> Moments {
        Moments(self.area_weighted(|s| s.moments(frame).0))
    }

    /// The area-weighted mean over the strips of a per-strip quantity
    /// (moments, or means of a picture): the quantity of their union.
    pub fn area_weighted<const N: usize>(
        &self,
        per_strip: impl Fn(Support) -> [f64; N],
    ) -> [f64; N] {
        let inv_total = 1.0 / self.area().max(1.0);
        let mut out = [0.0; N];
        for s in self.as_slice() {
            let a = s.width() as f64 * s.height() as f64 * inv_total;
            for (acc, v) in out.iter_mut().zip(per_strip(*s)) {
                *acc += a * v;
            }
        }
        out
    }
}

impl Support {
    /// The support sheared by `shear` (pixels of horizontal offset per row):
    /// its rows are cut into `min(height, MAX_STRIPS)` bands of (nearly)
    /// equal height; band `b` is moved right by `round(shear * (c_b - c))`
    /// pixels, `c_b` and `c` being the band's and the support's middle row,
    /// and clipped to the patch. `shear = 0` gives the rectangle itself as
    /// one strip. A band moved wholly outside the patch is dropped.
    pub fn strips(&self, shear: f32, frame: PatchFrame) -> Strips {
        let mut out = Strips {
            n: 0,
            rects: [*self; MAX_STRIPS],
        };
        if shear == 0.0 || !shear.is_finite() {
            out.n = 1;
            return out;
        }
        let h = self.height() as usize;
        let k = h.clamp(1, MAX_STRIPS);
        let mid = (self.y0 as f64 + self.y1 as f64) / 2.0;
        let w = frame.w as i64;
        for b in 0..k {
            let ya = self.y0 as usize + b * h / k;
            let yb = self.y0 as usize + (b + 1) * h / k;
            let shift = (shear as f64 * ((ya + yb) as f64 / 2.0 - mid))
                .round()
                .clamp(-(w as f64), w as f64) as i64;
            let x0 = (self.x0 as i64 + shift).clamp(0, w);
            let x1 = (self.x1 as i64 + shift).clamp(0, w);
            if x1 > x0 && yb > ya {
                out.rects[out.n] = Support {
                    x0: x0 as u16,
                    x1: x1 as u16,
                    y0: ya as u16,
                    y1: yb as u16,
                };
                out.n += 1;
            }
        }
        out
    }
}

impl std::fmt::Display for Support {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}..{}) x [{}..{})", self.x0, self.x1, self.y0, self.y1)
    }
}

/// The size of a patch in monitor pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PatchFrame {
    /// Width in pixels.
    pub w: u32,
    /// Height in pixels.
    pub h: u32,
}

impl PatchFrame {
    /// The frame of a monitor pixel rectangle.
    pub fn of(rect: &hemi::PixelRect) -> PatchFrame {
        PatchFrame {
            w: rect.width(),
            h: rect.height(),
        }
    }
}

/// `sum_{i < n} (i + 1/2)^2 = n^3 / 3 - n / 12`.
fn sum_sq(n: f64) -> f64 {
    n * n * n / 3.0 - n / 12.0
}

/// Mean of `u` and of `u^2` over pixels `a..b` of an axis `len` pixels long.
pub fn axis_moments(a: u32, b: u32, len: u32) -> (f64, f64) {
    let (a, b, len) = (a as f64, b as f64, len as f64);
    let n = b - a;
    let mean = (a + b) / (2.0 * len);
    let mean_sq = (sum_sq(b) - sum_sq(a)) / (n * len * len);
    (mean, mean_sq)
}

/// Variance of `u` over `n` consecutive pixels of an axis `len` long.
pub fn axis_variance(n: f64, len: f64) -> f64 {
    (n * n - 1.0) / (12.0 * len * len)
}

/// Number of consecutive pixels whose `u` has variance `var` (inverse of
/// [`axis_variance`]), at least 1.
pub fn axis_width(var: f64, len: f64) -> f64 {
    (12.0 * var.max(0.0) * len * len + 1.0).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_are_exact_pixel_sums() {
        let frame = PatchFrame { w: 37, h: 23 };
        let s = Support {
            x0: 3,
            y0: 5,
            x1: 20,
            y1: 6,
        };
        let m = s.moments(frame);
        let mut direct = [0.0; 6];
        let mut n = 0.0;
        for y in s.y0..s.y1 {
            for x in s.x0..s.x1 {
                let u = (x as f64 + 0.5) / 37.0;
                let v = (y as f64 + 0.5) / 23.0;
                for (d, val) in direct.iter_mut().zip([1.0, u, v, u * u, u * v, v * v]) {
                    *d += val;
                }
                n += 1.0;
            }
        }
        for i in 0..6 {
            assert!((m[i] - direct[i] / n).abs() < 1e-12, "{i}");
        }
        let (mu, muu) = axis_moments(3, 20, 37);
        assert!((muu - mu * mu - axis_variance(17.0, 37.0)).abs() < 1e-12);
        assert!((axis_width(axis_variance(17.0, 37.0), 37.0) - 17.0).abs() < 1e-9);
        assert!(Support::whole(frame).is_valid(frame));
        assert!(!Support { x1: 38, ..s }.is_valid(frame));
    }

    /// Pixels of a support's strips, enumerated.
    fn strip_pixels(s: &Support, shear: f32, frame: PatchFrame) -> Vec<(u32, u32)> {
        let mut px = Vec::new();
        for st in s.strips(shear, frame).as_slice() {
            for y in st.y0 as u32..st.y1 as u32 {
                for x in st.x0 as u32..st.x1 as u32 {
                    px.push((x, y));
                }
            }
        }
        px
    }

    #[test]
    fn strips_shear_the_rows_and_their_moments_are_exact() {
        let frame = PatchFrame { w: 64, h: 48 };
        let s = Support {
            x0: 20,
            y0: 4,
            x1: 30,
            y1: 40,
        };
        // No shear: the rectangle itself.
        let st = s.strips(0.0, frame);
        assert_eq!(st.as_slice(), &[s]);
        assert_eq!(st.moments(frame), s.moments(frame));
        for shear in [0.6f32, -1.0, 0.25] {
            let st = s.strips(shear, frame);
            assert_eq!(st.n, MAX_STRIPS);
            // Every row once, each strip as wide as the rectangle (nothing
            // clipped here), offsets growing with the row.
            let px = strip_pixels(&s, shear, frame);
            assert_eq!(px.len() as f64, st.area());
            assert_eq!(st.area(), (s.width() * s.height()) as f64);
            let mut rows: Vec<u32> = px.iter().map(|p| p.1).collect();
            rows.dedup();
            assert_eq!(rows, (4..40).collect::<Vec<_>>());
            let first = st.as_slice()[0].x0 as f64;
            let last = st.as_slice()[st.n - 1].x0 as f64;
            assert_eq!((last - first).signum(), shear.signum() as f64);
            // Moments are exact sums over the pixels, and the covariance
            // has the shear's sign.
            let n = px.len() as f64;
            let mut direct = [0.0; 6];
            for &(x, y) in &px {
                let u = (x as f64 + 0.5) / 64.0;
                let v = (y as f64 + 0.5) / 48.0;
                for (d, val) in direct.iter_mut().zip([1.0, u, v, u * u, u * v, v * v]) {
                    *d += val / n;
                }
            }
            let m = st.moments(frame);
            for k in 0..6 {
                assert!((m[k] - direct[k]).abs() < 1e-12, "{shear} {k}");
            }
            assert_eq!((m[4] - m[1] * m[2]).signum(), shear.signum() as f64);
        }
        // Against the border strips are clipped; a shear that moves every
        // strip out of the patch leaves none, and nothing panics.
        let edge = Support {
            x0: 60,
            y0: 0,
            x1: 64,
            y1: 48,
        };
        let st = edge.strips(1.0, frame);
        assert!(st.n > 0 && st.n <= MAX_STRIPS);
        assert!(st.as_slice().iter().all(|r| r.is_valid(frame)));
        assert!(st.area() < (edge.width() * edge.height()) as f64);
        let thin = Support {
            x0: 0,
            y0: 0,
            x1: 1,
            y1: 48,
        };
        for shear in [1e30f32, -1e30, f32::NAN] {
            let st = thin.strips(shear, frame);
            assert!(st.as_slice().iter().all(|r| r.is_valid(frame)), "{shear}");
        }
    }
}
