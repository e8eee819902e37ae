//! The sensor noise model behind the merge weights and the planner: photon
//! (shot) noise plus read noise, in units of the full-scale signal.
//!
//! A sample's linear value `y` is the signal as a fraction of full scale
//! (saturation = 1). With `F` electrons at full scale and read noise `r`
//! electrons, `Var[y] = y / F + (r / F)^2`, plus the quantisation of the
//! encoding (`step^2 / 12`). `F` falls with ISO (`F = full_well_e * 100 / iso`).

use serde::{Deserialize, Serialize};

/// Photon and read noise of a sensor, at ISO 100.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorNoise {
    /// Electrons at full scale (saturation) at ISO 100.
    pub full_well_e: f64,
    /// Read noise in electrons (taken as independent of ISO).
    pub read_noise_e: f64,
}

impl Default for SensorNoise {
    /// A typical APS-C DSLR at ISO 100: 25 000 e- full well, 4 e- read noise.
    fn default() -> Self {
        SensorNoise {
            full_well_e: 25_000.0,
            read_noise_e: 4.0,
        }
    }
}

impl SensorNoise {
    /// Electrons at full scale at `iso`.
    pub fn full_scale_e(&self, iso: Option<u32>) -> f64 {
        let iso = iso.unwrap_or(100).max(1) as f64;
        (self.full_well_e * 100.0 / iso).max(1.0)
    }

    /// Variance of a full-scale-fraction sample whose expected value is `y`
    /// (negative `y` counts as no signal).
    pub fn variance(&self, y: f64, iso: Option<u32>) -> f64 {
        let f = self.full_scale_e(iso);
        let r = self.read_noise_e / f;
        y.max(0.0) / f + r * r
    }

    /// Standard deviation of the read noise in full-scale units: the noise
    /// floor of a shot.
    pub fn floor(&self, iso: Option<u32>) -> f64 {
        self.read_noise_e / self.full_scale_e(iso)
    }

    /// Checks that both parameters are positive and finite.
    pub fn validate(&self) -> crate::Result<()> {
        for (name, v) in [
            ("full_well_e", self.full_well_e),
            ("read_noise_e", self.read_noise_e),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(crate::Error::invalid(
                    name,
                    format!("{v} is not a positive number"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variance_is_shot_plus_read() {
        let n = SensorNoise {
            full_well_e: 10_000.0,
            read_noise_e: 10.0,
        };
        assert!((n.variance(1.0, None) - (1e-4 + 1e-6)).abs() < 1e-12);
        assert!((n.variance(-1.0, None) - 1e-6).abs() < 1e-15);
        // ISO 400 has a quarter of the electrons at full scale.
        assert!((n.full_scale_e(Some(400)) - 2500.0).abs() < 1e-9);
        assert!(SensorNoise {
            full_well_e: 0.0,
            read_noise_e: 1.0
        }
        .validate()
        .is_err());
    }
}
