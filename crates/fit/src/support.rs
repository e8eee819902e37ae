//! Supports: axis-aligned rectangles of whole monitor pixels inside a patch,
//! and their exact pattern averages.
//!
//! A support is given in patch-local pixel coordinates, `x0 <= x < x1`,
//! `y0 <= y < y1`, with `(0, 0)` the patch's first pixel. Pixel `i` of a
//! patch `w` pixels wide has `u = (i + 1/2) / w` ([`hemi::PixelRect::uv_of_pixel`]).
//! The average of a quadratic pattern over the support's pixels is then a
//! closed-form sum of powers, so [`Support::moments`] is exact on the
//! discrete monitor, not an approximation by the continuous integral.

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
    pub fn moments(&self, frame: PatchFrame) -> [f64; 6] {
        let (mu, muu) = axis_moments(self.x0 as u32, self.x1 as u32, frame.w);
        let (mv, mvv) = axis_moments(self.y0 as u32, self.y1 as u32, frame.h);
        [1.0, mu, mv, muu, mu * mv, mvv]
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
}
