//! The moment vector: what the pattern sets measure of a pixel's light
//! distribution over a patch.

use std::ops::{Index, IndexMut};

/// Moments of a weight over a patch in patch coordinates `(u, v)` in
/// `[0, 1]^2`, against `[1, u, v, u^2, uv, v^2]` (the polynomials the pattern
/// sets are made of, [`hemi::PatternSet`]). A support's moments are those of
/// its uniform weight; a pixel's least-squares moments are `R` times those
/// of its lobe, so [`Moments::normalised`] gives the lobe's centre and
/// (co)variances.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(transparent)]
pub struct Moments(pub [f64; 6]);

impl Moments {
    /// All six zero.
    pub const ZERO: Moments = Moments([0.0; 6]);

    /// The zeroth moment: the total weight (`R` for a pixel's readings, 1 for
    /// a support's normalised weight).
    #[inline]
    pub fn mass(&self) -> f64 {
        self.0[0]
    }

    /// Every moment divided by the mass (a lobe's moments as a
    /// distribution). Multiplies by the reciprocal, like every caller did.
    #[inline]
    pub fn normalised(&self) -> Moments {
        let inv = 1.0 / self.0[0];
        self.map(|x| x * inv)
    }

    /// Each moment through `f`.
    #[inline]
    pub fn map(&self, f: impl FnMut(f64) -> f64) -> Moments {
        Moments(self.0.map(f))
    }

    /// Centre `(E u, E v)` of normalised moments.
    #[inline]
    pub fn centre(&self) -> (f64, f64) {
        (self.0[1], self.0[2])
    }

    /// `Var u` of normalised moments.
    #[inline]
    pub fn var_u(&self) -> f64 {
        self.0[3] - self.0[1] * self.0[1]
    }

    /// `Var v` of normalised moments.
    #[inline]
    pub fn var_v(&self) -> f64 {
        self.0[5] - self.0[2] * self.0[2]
    }

    /// `Cov(u, v)` of normalised moments.
    #[inline]
    pub fn cov_uv(&self) -> f64 {
        self.0[4] - self.0[1] * self.0[2]
    }

    /// `Var u + Var v` of normalised moments: all an aspect-free set
    /// (`report9`) sees of the spread.
    #[inline]
    pub fn spread(&self) -> f64 {
        self.0[3] + self.0[5] - self.0[1] * self.0[1] - self.0[2] * self.0[2]
    }

    /// The six values.
    #[inline]
    pub fn as_array(&self) -> &[f64; 6] {
        &self.0
    }
}

impl Index<usize> for Moments {
    type Output = f64;
    #[inline]
    fn index(&self, i: usize) -> &f64 {
        &self.0[i]
    }
}

impl IndexMut<usize> for Moments {
    #[inline]
    fn index_mut(&mut self, i: usize) -> &mut f64 {
        &mut self.0[i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalised_moments_give_the_uniform_squares_statistics() {
        // Uniform weight 2 over [0, 1]^2: E u = 1/2, E u^2 = 1/3, E uv = 1/4.
        let m = Moments([2.0, 1.0, 1.0, 2.0 / 3.0, 0.5, 2.0 / 3.0]);
        let n = m.normalised();
        assert_eq!(n.mass(), 1.0);
        assert_eq!(n.centre(), (0.5, 0.5));
        assert!((n.var_u() - 1.0 / 12.0).abs() < 1e-15);
        assert!((n.var_v() - 1.0 / 12.0).abs() < 1e-15);
        assert!(n.cov_uv().abs() < 1e-15);
        assert!((n.spread() - 1.0 / 6.0).abs() < 1e-15);
    }
}
