//! The decision bands of model selection, derived from one false-alarm
//! rate and the chi-square and normal distributions of the readings'
//! noise; nothing in them is fitted to a scene.
//!
//! `z` ([`crate::FitOptions::z`]) states the rate: `alpha = 1 - Phi(z)`,
//! the one-sided normal tail (0.135 % for the default 3). Every test of
//! selection rejects its simpler hypothesis with probability `alpha` when
//! that hypothesis is true and the noise is the stated one (docs/fit.md,
//! "Selection's decision rules").

/// The bands of one pattern set and rate.
#[derive(Clone, Debug)]
pub(super) struct Bands {
    /// "Nothing" holds while the solid-reading estimate is at most this
    /// many zero-expectation noise sigmas of one reading (`z sqrt(G+_00)`).
    pub(super) nothing: f64,
    /// `nested[dp - 1]`: the upper `alpha` quantile of chi-square with `dp`
    /// degrees of freedom, for `dp = 1..=6` extra parameters; with
    /// [`crate::FitOptions::cp`], `2 dp` (Mallows' Cp).
    pub(super) nested: [f64; 6],
    /// The upper `alpha` quantile of chi-square with `n_patterns - p`
    /// degrees of freedom (`p` the support's parameters): the band of a
    /// support's own error.
    pub(super) fit: f64,
}

impl Bands {
    /// Bands for rate `1 - Phi(z)`, `g00 = (G^+)_00` and `dof` degrees of
    /// freedom left by a support; `cp`: the nested tests by the estimated
    /// prediction error instead.
    pub(super) fn new(z: f64, g00: f64, dof: f64, cp: bool) -> Bands {
        let z = if z.is_finite() { z.max(0.0) } else { 3.0 };
        let alpha = alpha_of(z);
        // Mallows' Cp: a model with p parameters fitted to n readings of
        // noise sigma^2 predicts the noise-free readings with expected
        // squared error E[e] - n sigma^2 + 2 p sigma^2, so the simpler model
        // is no worse while its error exceeds the richer one's by at most
        // 2 dp sigma^2.
        let nested = |dp: f64| {
            if cp {
                2.0 * dp
            } else {
                chi2_upper_quantile(dp, alpha)
            }
        };
        Bands {
            nothing: z * g00.max(0.0).sqrt(),
            nested: std::array::from_fn(|i| nested(i as f64 + 1.0)),
            fit: chi2_upper_quantile(dof.max(1.0), alpha),
        }
    }

    /// The band, in noise variances, for `dp` extra parameters (rounded,
    /// at least 1).
    pub(super) fn nested_band(&self, dp: f64) -> f64 {
        let i = (dp.round().clamp(1.0, 6.0) as usize) - 1;
        self.nested[i]
    }
}

/// The one-sided normal tail `alpha = 1 - Phi(z)` of a rate stated as `z`
/// (3 where `z` is not finite).
pub(super) fn alpha_of(z: f64) -> f64 {
    let z = if z.is_finite() { z.max(0.0) } else { 3.0 };
    // P(N > z) = P(chi2_1 > z^2) / 2.
    (0.5 * chi2_upper_tail(1.0, z * z)).clamp(1e-300, 0.5)
}

/// `Gamma(k / 2)` for a whole `k >= 1` (the degrees of freedom here are
/// whole): from `Gamma(1) = 1`, `Gamma(1/2) = sqrt(pi)`, `Gamma(x + 1) = x Gamma(x)`.
fn gamma_half(k: u32) -> f64 {
    let (mut g, mut x) = if k.is_multiple_of(2) {
        (1.0, 1.0)
    } else {
        (std::f64::consts::PI.sqrt(), 0.5)
    };
    while 2.0 * x < k as f64 - 0.5 {
        g *= x;
        x += 1.0;
    }
    g
}

/// `P(chi2_dof > x)` for whole `dof`, by the series of the regularised
/// lower incomplete gamma function: `P(a, t) = e^-t t^a / Gamma(a + 1)
/// sum_n t^n / ((a + 1) ... (a + n))` with `a = dof / 2`, `t = x / 2`. The
/// terms are positive, so the sum is accurate; for the few degrees of
/// freedom and tails selection uses it converges in under 200 terms.
pub(super) fn chi2_upper_tail(dof: f64, x: f64) -> f64 {
    // (Also a NaN x.)
    if x.is_nan() || x <= 0.0 {
        return 1.0;
    }
    let k = dof.round().max(1.0) as u32;
    let a = k as f64 / 2.0;
    let t = x / 2.0;
    let mut term = 1.0;
    let mut sum = 1.0;
    for n in 1..10_000 {
        term *= t / (a + n as f64);
        sum += term;
        if term < 1e-17 * sum {
            break;
        }
    }
    let lower = (-t + a * t.ln() - (a * gamma_half(k)).ln()).exp() * sum;
    (1.0 - lower).clamp(0.0, 1.0)
}

/// The `x` with `P(chi2_dof > x) = alpha`, by bisection.
pub(super) fn chi2_upper_quantile(dof: f64, alpha: f64) -> f64 {
    let mut hi = 1.0;
    while chi2_upper_tail(dof, hi) > alpha && hi < 1e6 {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if chi2_upper_tail(dof, mid) > alpha {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tails_match_tabulated_values() {
        // Standard tables: chi2_1 at 3.841 -> 0.05, chi2_4 at 13.277 ->
        // 0.01, chi2_5 at 20.515 -> 0.001; 1 - Phi(3) = 0.0013499.
        assert!((chi2_upper_tail(1.0, 3.841459) - 0.05).abs() < 1e-6);
        assert!((chi2_upper_tail(4.0, 13.2767) - 0.01).abs() < 1e-6);
        assert!((chi2_upper_tail(5.0, 20.5150) - 0.001).abs() < 1e-6);
        let alpha = 0.5 * chi2_upper_tail(1.0, 9.0);
        assert!((alpha - 0.0013499).abs() < 1e-7, "{alpha}");
        let b = Bands::new(3.0, 1.0, 6.0, false);
        assert!((b.nested[0] - 9.0).abs() > 1.0, "two-sided, not z^2");
        assert!((chi2_upper_tail(1.0, b.nested[0]) - alpha).abs() < 1e-9);
        assert!((chi2_upper_tail(6.0, b.fit) - alpha).abs() < 1e-9);
        assert!((b.nothing - 3.0).abs() < 1e-12);
        assert!((chi2_upper_quantile(2.0, 0.05) - 5.991465).abs() < 1e-5);
    }
}
