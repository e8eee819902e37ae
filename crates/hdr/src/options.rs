//! The settings of a merge: how samples are weighted, the sensor noise,
//! whether exposure ratios are estimated, and where samples count as
//! saturated or clipped. Shared by the preparation of shots, ratio
//! estimation and the merge itself.

use crate::error::{Error, Result};
use crate::noise::SensorNoise;

/// How samples are weighted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Weighting {
    /// Inverse variance from photon, read and quantisation noise.
    Noise,
    /// Debevec–Malik hat over the level range (for comparison).
    Hat,
}

impl std::str::FromStr for Weighting {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "noise" => Ok(Weighting::Noise),
            "hat" => Ok(Weighting::Hat),
            _ => Err(Error::invalid(
                "weights",
                format!("`{s}` is not `noise` or `hat`"),
            )),
        }
    }
}

impl Weighting {
    pub(crate) fn name(self) -> &'static str {
        match self {
            Weighting::Noise => "noise",
            Weighting::Hat => "hat",
        }
    }
}

/// Settings of [`crate::merge_bracket`].
#[derive(Clone, Debug, PartialEq)]
pub struct MergeOptions {
    /// Sample weights.
    pub weighting: Weighting,
    /// Sensor noise model used by the weights and the variance.
    pub noise: SensorNoise,
    /// Estimate the true exposure ratios from the images (else trust the
    /// nominal times).
    pub estimate_ratios: bool,
    /// Linear input: fraction of the black-to-white range at and above which
    /// a sample counts as saturated.
    pub raw_saturation: f32,
    /// 8-bit input: levels at and above this are saturated.
    pub jpeg_saturation_level: u8,
    /// 8-bit input: levels at and below this are clipped black (no weight).
    pub jpeg_dark_level: u8,
    /// 8-bit input: extra noise of the encoding (JPEG), in levels (std).
    pub jpeg_noise_levels: f32,
    /// A sample is above the noise floor when its signal exceeds this many
    /// read-noise standard deviations.
    pub dark_floor_sigmas: f64,
}

impl Default for MergeOptions {
    fn default() -> Self {
        MergeOptions {
            weighting: Weighting::Noise,
            noise: SensorNoise::default(),
            estimate_ratios: true,
            raw_saturation: 0.98,
            jpeg_saturation_level: 254,
            jpeg_dark_level: 0,
            jpeg_noise_levels: 0.5,
            dark_floor_sigmas: 3.0,
        }
    }
}
