//! Illumination patterns shown inside one patch, and the sets they come in.
//!
//! A pattern is a function `P(u, v)` with values in `[0, 1]` over patch
//! coordinates (see [`crate::geometry`]): the fraction of the monitor's full
//! (calibrated, linear) radiance shown at that point. Every pattern here is a
//! quadratic polynomial, given by its coefficients on the basis
//! `[1, u, v, u^2, uv, v^2]` ([`Pattern::coefficients`]), so exact averages
//! over rectangles have closed forms.
//!
//! Formulas (all clamp-free, values already in `[0, 1]`):
//!
//! | name        | P(u, v) |
//! |-------------|---------|
//! | `solid`     | 1 |
//! | `grad045`   | `((u + v) / 2)^2` |
//! | `grad135`   | `((1 - u + v) / 2)^2` |
//! | `grad225`   | `((2 - u - v) / 2)^2` |
//! | `grad315`   | `((1 + u - v) / 2)^2` |
//! | `inv045` .. | `1 - grad045` .. |
//! | `u`, `v`    | `u`, `v` |
//! | `uu`, `uv`, `vv` | `u^2`, `uv`, `v^2` |
//! | `inv_u` ..  | `1 - u` .. |
//!
//! Angles are measured in patch coordinates from `+u` towards `+v`; the
//! gradient rises towards the corner its angle points at (`grad045` is
//! brightest at `(1, 1)`).
//!
//! The report's set ([`PatternSet::Report9`]) spans only
//! `{1, u, v, u^2 + v^2, uv}`: it does not see the difference between
//! `u^2` and `v^2`, so a rectangle's aspect ratio is not identifiable from it.
//! [`PatternSet::Moments6`] spans all six monomials; [`PatternSet::Moments11`]
//! adds the five inverses for noise averaging and to rebuild a lost photograph.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// A monomial of degree one or two in `(u, v)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Monomial {
    /// `u`
    U,
    /// `v`
    V,
    /// `u^2`
    Uu,
    /// `u v`
    Uv,
    /// `v^2`
    Vv,
}

impl Monomial {
    const ALL: [Monomial; 5] = [
        Monomial::U,
        Monomial::V,
        Monomial::Uu,
        Monomial::Uv,
        Monomial::Vv,
    ];

    fn name(self) -> &'static str {
        match self {
            Monomial::U => "u",
            Monomial::V => "v",
            Monomial::Uu => "uu",
            Monomial::Uv => "uv",
            Monomial::Vv => "vv",
        }
    }

    fn basis_index(self) -> usize {
        match self {
            Monomial::U => 1,
            Monomial::V => 2,
            Monomial::Uu => 3,
            Monomial::Uv => 4,
            Monomial::Vv => 5,
        }
    }
}

/// One illumination pattern inside a patch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Pattern {
    /// The whole patch at full radiance.
    Solid,
    /// Quadratic gradient along a diagonal; `angle_deg` is 45, 135, 225 or 315.
    Gradient {
        /// Direction of increase in patch coordinates, degrees from `+u` towards `+v`.
        angle_deg: u16,
    },
    /// `1 -` the gradient of the same angle.
    InverseGradient {
        /// As for [`Pattern::Gradient`].
        angle_deg: u16,
    },
    /// A monomial.
    Moment(Monomial),
    /// `1 -` a monomial.
    InverseMoment(Monomial),
}

/// Basis of the coefficient vectors: `[1, u, v, u^2, uv, v^2]`.
pub const BASIS: [&str; 6] = ["1", "u", "v", "u^2", "uv", "v^2"];

impl Pattern {
    /// File-friendly name (`solid`, `grad045`, `inv135`, `uu`, `inv_uv`, ...).
    pub fn name(&self) -> String {
        match *self {
            Pattern::Solid => "solid".into(),
            Pattern::Gradient { angle_deg } => format!("grad{angle_deg:03}"),
            Pattern::InverseGradient { angle_deg } => format!("inv{angle_deg:03}"),
            Pattern::Moment(m) => m.name().into(),
            Pattern::InverseMoment(m) => format!("inv_{}", m.name()),
        }
    }

    /// Parses a name produced by [`Pattern::name`].
    pub fn from_name(name: &str) -> Result<Pattern> {
        let all = PatternSet::all_patterns();
        all.iter()
            .copied()
            .find(|p| p.name() == name)
            .ok_or_else(|| Error::UnknownName {
                what: "pattern",
                name: name.into(),
                expected: all.iter().map(|p| p.name()).collect::<Vec<_>>().join(", "),
            })
    }

    /// Coefficients on [`BASIS`].
    pub fn coefficients(&self) -> [f64; 6] {
        match *self {
            Pattern::Solid => [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            Pattern::Gradient { angle_deg } => gradient_coefficients(angle_deg),
            Pattern::InverseGradient { angle_deg } => invert(gradient_coefficients(angle_deg)),
            Pattern::Moment(m) => {
                let mut c = [0.0; 6];
                c[m.basis_index()] = 1.0;
                c
            }
            Pattern::InverseMoment(m) => invert(Pattern::Moment(m).coefficients()),
        }
    }

    /// The value at `(u, v)`, in `[0, 1]` for `(u, v)` in `[0, 1]^2`.
    pub fn value(&self, u: f64, v: f64) -> f64 {
        let c = self.coefficients();
        c[0] + c[1] * u + c[2] * v + c[3] * u * u + c[4] * u * v + c[5] * v * v
    }

    /// The pattern whose values add up with this one's to `solid`, if any.
    pub fn inverse(&self) -> Option<Pattern> {
        match *self {
            Pattern::Solid => None,
            Pattern::Gradient { angle_deg } => Some(Pattern::InverseGradient { angle_deg }),
            Pattern::InverseGradient { angle_deg } => Some(Pattern::Gradient { angle_deg }),
            Pattern::Moment(m) => Some(Pattern::InverseMoment(m)),
            Pattern::InverseMoment(m) => Some(Pattern::Moment(m)),
        }
    }
}

fn invert(c: [f64; 6]) -> [f64; 6] {
    let mut out = c.map(|x| -x);
    out[0] += 1.0;
    out
}

/// `s = ((u - 1/2) cos a + (v - 1/2) sin a) / (|cos a| + |sin a|) + 1/2`,
/// pattern `s^2`, expanded on the basis.
fn gradient_coefficients(angle_deg: u16) -> [f64; 6] {
    let (su, sv): (f64, f64) = match angle_deg {
        45 => (1.0, 1.0),
        135 => (-1.0, 1.0),
        225 => (-1.0, -1.0),
        315 => (1.0, -1.0),
        _ => unreachable!("gradients are built only at diagonal angles"),
    };
    // s = a + b u + c v with b = su/2, c = sv/2 and s(1/2, 1/2) = 1/2.
    let (b, c) = (su / 2.0, sv / 2.0);
    let a = 0.5 - (b + c) / 2.0;
    [a * a, 2.0 * a * b, 2.0 * a * c, b * b, 2.0 * b * c, c * c]
}

impl std::fmt::Display for Pattern {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name())
    }
}

impl TryFrom<String> for Pattern {
    type Error = Error;
    fn try_from(s: String) -> Result<Pattern> {
        Pattern::from_name(&s)
    }
}

impl From<Pattern> for String {
    fn from(p: Pattern) -> String {
        p.name()
    }
}

/// A named set of patterns photographed for every patch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PatternSet {
    /// The report's nine: solid, four diagonal quadratic gradients and their
    /// inverses. Spans `{1, u, v, u^2 + v^2, uv}`: aspect ratio not identifiable.
    Report9,
    /// Solid plus the five monomials: spans all six quadratic monomials.
    Moments6,
    /// [`PatternSet::Moments6`] plus the five inverses.
    Moments11,
}

impl PatternSet {
    /// All sets.
    pub const ALL: [PatternSet; 3] = [
        PatternSet::Report9,
        PatternSet::Moments6,
        PatternSet::Moments11,
    ];

    /// Name used in configuration and manifests.
    pub fn name(self) -> &'static str {
        match self {
            PatternSet::Report9 => "report9",
            PatternSet::Moments6 => "moments6",
            PatternSet::Moments11 => "moments11",
        }
    }

    /// Parses a set name.
    pub fn from_name(name: &str) -> Result<PatternSet> {
        PatternSet::ALL
            .into_iter()
            .find(|s| s.name() == name)
            .ok_or_else(|| Error::UnknownName {
                what: "pattern set",
                name: name.into(),
                expected: "report9, moments6, moments11".into(),
            })
    }

    /// The patterns in capture order; `solid` is always first.
    pub fn patterns(self) -> Vec<Pattern> {
        let angles = [45u16, 135, 225, 315];
        match self {
            PatternSet::Report9 => std::iter::once(Pattern::Solid)
                .chain(angles.iter().map(|&a| Pattern::Gradient { angle_deg: a }))
                .chain(
                    angles
                        .iter()
                        .map(|&a| Pattern::InverseGradient { angle_deg: a }),
                )
                .collect(),
            PatternSet::Moments6 => std::iter::once(Pattern::Solid)
                .chain(Monomial::ALL.iter().map(|&m| Pattern::Moment(m)))
                .collect(),
            PatternSet::Moments11 => PatternSet::Moments6
                .patterns()
                .into_iter()
                .chain(Monomial::ALL.iter().map(|&m| Pattern::InverseMoment(m)))
                .collect(),
        }
    }

    /// Dimension of the span of the set's coefficient vectors (5 for
    /// `report9`, 6 for the moment sets).
    pub fn rank(self) -> usize {
        rank(
            &self
                .patterns()
                .iter()
                .map(|p| p.coefficients())
                .collect::<Vec<_>>(),
        )
    }

    /// Whether the set spans all six quadratic monomials, so that a
    /// rectangle's centre and both half-widths follow from its readings.
    pub fn identifies_aspect(self) -> bool {
        self.rank() == 6
    }

    fn all_patterns() -> Vec<Pattern> {
        let mut all = PatternSet::Report9.patterns();
        all.extend(PatternSet::Moments11.patterns().into_iter().skip(1));
        all
    }
}

impl std::fmt::Display for PatternSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for PatternSet {
    type Err = Error;
    fn from_str(s: &str) -> Result<PatternSet> {
        PatternSet::from_name(s)
    }
}

/// Rank of a set of 6-vectors by Gaussian elimination with partial pivoting.
fn rank(rows: &[[f64; 6]]) -> usize {
    let mut m: Vec<[f64; 6]> = rows.to_vec();
    let mut r = 0;
    for col in 0..6 {
        let Some(piv) = (r..m.len()).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))
        else {
            break;
        };
        if m[piv][col].abs() < 1e-9 {
            continue;
        }
        m.swap(r, piv);
        let pivot_row = m[r];
        for (i, row) in m.iter_mut().enumerate() {
            if i != r {
                let f = row[col] / pivot_row[col];
                for (x, p) in row.iter_mut().zip(pivot_row) {
                    *x -= f * p;
                }
            }
        }
        r += 1;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradients_match_their_formulas() {
        let f = |a: u16, u: f64, v: f64| Pattern::Gradient { angle_deg: a }.value(u, v);
        for (u, v) in [(0.0, 0.0), (0.3, 0.8), (1.0, 1.0), (0.1, 0.9)] {
            assert!((f(45, u, v) - ((u + v) / 2.0).powi(2)).abs() < 1e-12);
            assert!((f(135, u, v) - ((1.0 - u + v) / 2.0).powi(2)).abs() < 1e-12);
            assert!((f(225, u, v) - ((2.0 - u - v) / 2.0).powi(2)).abs() < 1e-12);
            assert!((f(315, u, v) - ((1.0 + u - v) / 2.0).powi(2)).abs() < 1e-12);
            let g = Pattern::Gradient { angle_deg: 135 };
            assert!((g.value(u, v) + g.inverse().unwrap().value(u, v) - 1.0).abs() < 1e-12);
        }
        assert_eq!(f(45, 1.0, 1.0), 1.0);
        assert_eq!(f(45, 0.0, 0.0), 0.0);
    }

    #[test]
    fn values_stay_in_unit_range() {
        for set in PatternSet::ALL {
            for p in set.patterns() {
                for i in 0..=10 {
                    for j in 0..=10 {
                        let x = p.value(i as f64 / 10.0, j as f64 / 10.0);
                        assert!((-1e-12..=1.0 + 1e-12).contains(&x), "{p} = {x}");
                    }
                }
            }
        }
    }

    #[test]
    fn report_set_misses_one_dimension() {
        assert_eq!(PatternSet::Report9.rank(), 5);
        assert!(!PatternSet::Report9.identifies_aspect());
        assert!(PatternSet::Moments6.identifies_aspect());
        assert!(PatternSet::Moments11.identifies_aspect());
        // u^2 - v^2 is orthogonal to everything the report's set measures:
        // adding it to the set raises the rank.
        let mut rows: Vec<[f64; 6]> = PatternSet::Report9
            .patterns()
            .iter()
            .map(|p| p.coefficients())
            .collect();
        rows.push([0.0, 0.0, 0.0, 1.0, 0.0, -1.0]);
        assert_eq!(rank(&rows), 6);
    }

    #[test]
    fn names_roundtrip() {
        for set in PatternSet::ALL {
            assert_eq!(PatternSet::from_name(set.name()).unwrap(), set);
            for p in set.patterns() {
                assert_eq!(Pattern::from_name(&p.name()).unwrap(), p);
            }
        }
        assert_eq!(PatternSet::Report9.patterns()[0], Pattern::Solid);
        let e = Pattern::from_name("grad046").unwrap_err().to_string();
        assert!(e.contains("grad046") && e.contains("grad045"), "{e}");
    }
}
