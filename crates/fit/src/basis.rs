//! The linear algebra of a pattern set: its design matrix on the moment
//! basis, the Gram matrix, its pseudo-inverse and a square-root factor.
//!
//! A reading is `L_k = a_k . mu`, where `a_k` are the pattern's coefficients
//! on `[1, u, v, u^2, uv, v^2]` and `mu` the pixel's reflectance summed
//! over the patch's monitor pixels with those monomials as weights. With the
//! readings reduced to `b = A^T L` (see [`crate::stats`]), the least-squares
//! moments are `M = G^+ b` with `G = A^T A`, and the residual of any model
//! `mu` is `pure + (M - mu)^T G (M - mu)`. For `report9`, `G` has rank 5:
//! its null direction is `u^2 - v^2`, the one the set cannot see.

// Index loops read as the matrix formulas they implement.
#![allow(clippy::needless_range_loop)]

use crate::moments::Moments;
use hemi::PatternSet;

/// Design matrix and derived factors of one pattern set.
#[derive(Clone, Debug)]
pub struct PatternBasis {
    /// The set.
    pub set: PatternSet,
    /// One row of coefficients per pattern, in capture order.
    pub rows: Vec<[f64; 6]>,
    /// `G = A^T A`.
    pub gram: [[f64; 6]; 6],
    /// Moore–Penrose pseudo-inverse of `G`.
    pub gram_pinv: [[f64; 6]; 6],
    /// `F` with `F^T F = G` (rows with zero eigenvalue are zero), so that
    /// `x^T G x = |F x|^2`.
    pub factor: [[f64; 6]; 6],
    /// Rank of `G` (5 for `report9`, 6 otherwise).
    pub rank: usize,
}

impl PatternBasis {
    /// Builds the basis of `set`.
    pub fn new(set: PatternSet) -> PatternBasis {
        let rows: Vec<[f64; 6]> = set.patterns().iter().map(|p| p.coefficients()).collect();
        let mut gram = [[0.0; 6]; 6];
        for r in &rows {
            for i in 0..6 {
                for j in 0..6 {
                    gram[i][j] += r[i] * r[j];
                }
            }
        }
        let (vals, vecs) = jacobi_eigen(gram);
        let scale = vals.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut gram_pinv = [[0.0; 6]; 6];
        let mut factor = [[0.0; 6]; 6];
        let mut rank = 0;
        for k in 0..6 {
            // Eigenvalues below this are the set's blind directions.
            if vals[k] > 1e-10 * scale {
                rank += 1;
                for i in 0..6 {
                    factor[k][i] = vals[k].sqrt() * vecs[i][k];
                    for j in 0..6 {
                        gram_pinv[i][j] += vecs[i][k] * vecs[j][k] / vals[k];
                    }
                }
            }
        }
        PatternBasis {
            set,
            rows,
            gram,
            gram_pinv,
            factor,
            rank,
        }
    }

    /// Number of patterns.
    pub fn n_patterns(&self) -> usize {
        self.rows.len()
    }

    /// Whether the set sees all six moments (so a rectangle's aspect ratio
    /// follows from the readings).
    pub fn identifies_aspect(&self) -> bool {
        self.rank == 6
    }

    /// `G^+ b`.
    pub fn moments(&self, b: &[f64; 6]) -> Moments {
        Moments(mat_vec(&self.gram_pinv, b))
    }

    /// `x^T G x`, the squared reading-space length of a moment difference.
    pub fn gram_norm2(&self, x: &Moments) -> f64 {
        let mut s = 0.0;
        for row in &self.factor[..] {
            let d: f64 = row.iter().zip(x.as_array()).map(|(a, b)| a * b).sum();
            s += d * d;
        }
        s
    }

    /// The readings `A mu` a moment vector would give.
    pub fn readings(&self, mu: &Moments) -> Vec<f64> {
        self.rows
            .iter()
            .map(|r| r.iter().zip(mu.as_array()).map(|(a, b)| a * b).sum())
            .collect()
    }
}

fn mat_vec(m: &[[f64; 6]; 6], x: &[f64; 6]) -> [f64; 6] {
    let mut out = [0.0; 6];
    for i in 0..6 {
        out[i] = (0..6).map(|j| m[i][j] * x[j]).sum();
    }
    out
}

/// Eigenvalues and eigenvectors (columns) of a symmetric 6x6 matrix by
/// cyclic Jacobi rotations; exact enough for these small, well-scaled sets.
fn jacobi_eigen(mut a: [[f64; 6]; 6]) -> ([f64; 6], [[f64; 6]; 6]) {
    let mut v = [[0.0; 6]; 6];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..100 {
        let off: f64 = (0..6)
            .flat_map(|i| (0..6).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        if off < 1e-30 {
            break;
        }
        for p in 0..6 {
            for q in p + 1..6 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..6 {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..6 {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut vals = [0.0; 6];
    for i in 0..6 {
        vals[i] = a[i][i];
    }
    (vals, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_match_the_sets() {
        assert_eq!(PatternBasis::new(PatternSet::Report9).rank, 5);
        assert_eq!(PatternBasis::new(PatternSet::Moments6).rank, 6);
        assert_eq!(PatternBasis::new(PatternSet::Moments11).rank, 6);
    }

    #[test]
    fn pseudo_inverse_recovers_visible_moments() {
        for set in PatternSet::ALL {
            let basis = PatternBasis::new(set);
            let mu = Moments([0.7, 0.3, 0.4, 0.12, 0.11, 0.2]);
            let l = basis.readings(&mu);
            let mut b = [0.0; 6];
            for (row, lk) in basis.rows.iter().zip(&l) {
                for i in 0..6 {
                    b[i] += row[i] * lk;
                }
            }
            let m = basis.moments(&b);
            // The readings of the recovered moments equal the readings.
            for (x, y) in basis.readings(&m).iter().zip(&l) {
                assert!((x - y).abs() < 1e-9, "{set}: {x} vs {y}");
            }
            if basis.identifies_aspect() {
                for i in 0..6 {
                    assert!((m[i] - mu[i]).abs() < 1e-9);
                }
            } else {
                // Only u^2 + v^2 is seen: both come back as its half.
                assert!((m[3] - 0.16).abs() < 1e-9 && (m[5] - 0.16).abs() < 1e-9);
                assert!((m[0] - 0.7).abs() < 1e-9 && (m[4] - 0.11).abs() < 1e-9);
            }
            // |F x|^2 = x^T G x.
            let x = Moments([0.1, -0.2, 0.3, 0.05, -0.4, 0.25]);
            let direct: f64 = (0..6)
                .map(|i| (0..6).map(|j| x[i] * basis.gram[i][j] * x[j]).sum::<f64>())
                .sum();
            assert!((basis.gram_norm2(&x) - direct).abs() < 1e-9);
        }
    }
}
