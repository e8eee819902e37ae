//! What a fit is asked to do: the method, its step, and the options.

use crate::tuning::{NOISE_FLOOR, PAPER_THRESHOLD, SELECTION_Z, SUPPORT_GAIN};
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
    /// Choose per pixel and patch between nothing, diffuse, support, smooth and
    /// diffuse + support.
    pub select: bool,
    /// Standard deviation added to every reading's noise, in units of the
    /// monitor's full white (covers read noise where `relvar` is small).
    pub noise_floor: f64,
    /// The selection's false-alarm rate, as a one-sided normal quantile:
    /// every selection test rejects its simpler hypothesis with probability
    /// `1 - Phi(z)` where that hypothesis holds (0.135 % for 3). Also the
    /// width, in standard deviations, of the fast method's own misfit and
    /// shear bands and the dark-patch test.
    pub z: f64,
    /// The report's "pixel values differ less than a threshold", on the
    /// normalised readings (reading / solid reading).
    pub paper_threshold: f64,
    /// Rounds of one-pixel refinement after the closed form.
    pub polish: u32,
    /// Selection refines a support (80-move descent; diffuse + support
    /// unless that leaves at most [`TWO_TERM_EXPLAINS`](crate::tuning::TWO_TERM_EXPLAINS) of its error) only
    /// where its error is more than this fraction of its gain over the
    /// diffuse model ([`SUPPORT_GAIN`]).
    #[serde(default = "default_support_gain")]
    pub support_gain: f64,
    /// The fast method's guarded refinement (when `polish` is 0): where the
    /// closed form leaves more than noise, polish it to convergence and keep
    /// the result only for a broad support (at least [`REFINE_MIN_AREA`](crate::tuning::REFINE_MIN_AREA) of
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
    /// ([`crate::support::Support::strips`]) to match the `uv` moment an axis-aligned
    /// rectangle leaves out; kept only where it lowers the error by more
    /// than the noise explains.
    #[serde(default = "default_shear")]
    pub shear: bool,
    /// With selection and an identifiable set, the smooth weight over the
    /// patch ([`crate::smooth`]) is one of the models.
    #[serde(default = "default_smooth")]
    pub smooth: bool,
    /// Spatial coherence for the fast method: each pixel's support is the
    /// joint fit of the pixel and those of its eight neighbours whose lobe
    /// shape agrees with its own within their noise (where averaging them
    /// lowers the shape's expected squared error), each with its own
    /// amplitude ([`super::pool`]). Cuts
    /// the shape's noise where neighbours share a lobe; leaves edges, and
    /// every pixel whose neighbours differ, as they were.
    #[serde(default)]
    pub pool: bool,
    /// Selection's nested choice by the estimated prediction error
    /// (Mallows' Cp: the simpler model while its error exceeds the
    /// richer one's by at most `2 dp sigma^2`) instead of the test at
    /// rate `1 - Phi(z)`; "nothing" and the misfit bands keep `z`. Lower
    /// relit error on noisy report9 readings (docs/fit.md, "Choosing by
    /// prediction error"); its false-alarm rate is that of `chi2_dp > 2
    /// dp` (16 % for one extra parameter), not `z`'s.
    #[serde(default)]
    pub cp: bool,
    /// With selection and an identifiable set, a chosen support's shape is
    /// shrunk towards the whole patch by the share of its deviation that
    /// the noise explains (the plug-in Wiener share, stored as diffuse +
    /// support with the same solid reading; docs/fit.md, "Shrinking a noisy
    /// shape"). Readings whose only noise is the floor keep the support.
    #[serde(default = "default_shrink")]
    pub shrink: bool,
}

fn default_shrink() -> bool {
    true
}

fn default_shear() -> bool {
    true
}

fn default_smooth() -> bool {
    true
}

fn default_support_gain() -> f64 {
    SUPPORT_GAIN
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            method: Method::Fast,
            select: false,
            noise_floor: NOISE_FLOOR,
            z: SELECTION_Z,
            paper_threshold: PAPER_THRESHOLD,
            polish: 0,
            support_gain: default_support_gain(),
            refine: false,
            shear: default_shear(),
            smooth: default_smooth(),
            pool: false,
            cp: false,
            shrink: default_shrink(),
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
