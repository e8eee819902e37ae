//! Monitor calibration through a photometer: measure all 256 grey levels,
//! fit a monotone response, invert it.
//!
//! The screen is filled with each grey level in turn; the photometer reads
//! the luminance of the spot it faces. The black level (drive 0) is taken
//! off and the result divided by the white's, which gives the response
//! `r(d)` in `[0, 1]` that the fit assumes is linear radiance. Noise can make
//! neighbouring levels cross; a pool-adjacent-violators fit makes the
//! response non-decreasing without smoothing away its shape. The inverse
//! table maps a wanted linear step `k / 255` to the drive level whose
//! response is closest: the calibration table the display or the pattern
//! drawing applies.

use devices::{Display, DisplayError, Photometer, Picture, SensorError};
use std::path::Path;

/// A calibration failure.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The display failed.
    #[error("monitor calibration: {0}")]
    Display(#[from] DisplayError),
    /// The photometer failed.
    #[error("monitor calibration, level {level}: {source}")]
    Sensor {
        /// The drive level being measured.
        level: u8,
        /// The photometer's error.
        source: SensorError,
    },
    /// The measurements cannot be a monitor's response.
    #[error("monitor calibration: {0}")]
    Implausible(String),
    /// The PNG could not be written.
    #[error("monitor calibration plot {path}: {reason}")]
    Plot {
        /// File.
        path: String,
        /// Why.
        reason: String,
    },
}

/// How to measure.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationOptions {
    /// Photometer readings averaged per level.
    pub reads_per_level: u32,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        CalibrationOptions { reads_per_level: 3 }
    }
}

/// The measured response of a monitor and its inverse.
#[derive(Clone, Debug, PartialEq)]
pub struct MonitorCalibration {
    /// Mean luminance at each drive level, cd/m^2.
    pub measured_cd_m2: Vec<f64>,
    /// Normalised, non-decreasing response: 0 at drive 0, 1 at drive 255.
    pub response: Vec<f64>,
    /// Exponent of the power law closest to the response over levels
    /// 16..=255 (for reports; the tables do not use it).
    pub gamma: f64,
    /// Drive level for each wanted linear step.
    pub inverse: [u8; 256],
}

/// Measures the monitor's response with `photometer` while `display` shows
/// each grey level; `progress(done, total)` is called after each level.
pub fn calibrate_monitor(
    display: &mut dyn Display,
    photometer: &mut dyn Photometer,
    options: &CalibrationOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<MonitorCalibration, CalibrationError> {
    let info = display.info();
    let reads = options.reads_per_level.max(1);
    let mut measured = Vec::with_capacity(256);
    for level in 0..=255u8 {
        let picture = Picture {
            width: info.width,
            height: info.height,
            data: vec![[level; 3]; info.width as usize * info.height as usize],
        };
        display.show(&picture)?;
        let mut sum = 0.0;
        for _ in 0..reads {
            let y = photometer
                .measure()
                .map_err(|source| CalibrationError::Sensor { level, source })?;
            if !y.is_finite() {
                return Err(CalibrationError::Implausible(format!(
                    "the photometer gave {y} at level {level}"
                )));
            }
            sum += y;
        }
        measured.push(sum / reads as f64);
        progress(level as usize + 1, 256);
    }
    tracing::info!(
        black = measured[0],
        white = measured[255],
        "monitor levels measured"
    );
    MonitorCalibration::from_measurements(measured)
}

/// Non-decreasing least-squares fit (pool adjacent violators).
pub fn monotone_fit(values: &[f64]) -> Vec<f64> {
    // Blocks of (sum, count), merged while a block's mean exceeds the next's.
    let mut blocks: Vec<(f64, usize)> = Vec::with_capacity(values.len());
    for &v in values {
        blocks.push((v, 1));
        while blocks.len() > 1 {
            let (s2, n2) = blocks[blocks.len() - 1];
            let (s1, n1) = blocks[blocks.len() - 2];
            if s1 / n1 as f64 <= s2 / n2 as f64 {
                break;
            }
            blocks.pop();
            *blocks.last_mut().expect("two blocks") = (s1 + s2, n1 + n2);
        }
    }
    blocks
        .into_iter()
        .flat_map(|(s, n)| std::iter::repeat_n(s / n as f64, n))
        .collect()
}

impl MonitorCalibration {
    /// Fits and inverts 256 measured luminances (drive 0 to 255).
    pub fn from_measurements(
        measured_cd_m2: Vec<f64>,
    ) -> Result<MonitorCalibration, CalibrationError> {
        if measured_cd_m2.len() != 256 {
            return Err(CalibrationError::Implausible(format!(
                "{} levels measured, expected 256",
                measured_cd_m2.len()
            )));
        }
        if let Some(i) = measured_cd_m2.iter().position(|y| !y.is_finite()) {
            return Err(CalibrationError::Implausible(format!(
                "level {i} measured {}",
                measured_cd_m2[i]
            )));
        }
        let black = measured_cd_m2[0];
        let white = measured_cd_m2[255];
        if white <= black * 1.01 || white <= 0.0 {
            return Err(CalibrationError::Implausible(format!(
                "white ({white:.4} cd/m^2) is not brighter than black ({black:.4} cd/m^2): \
                 is the photometer on the screen, is the monitor on?"
            )));
        }
        let normalised: Vec<f64> = measured_cd_m2
            .iter()
            .map(|y| (y - black) / (white - black))
            .collect();
        let mut response = monotone_fit(&normalised);
        // The end points define the scale.
        for r in &mut response {
            *r = r.clamp(0.0, 1.0);
        }
        response[0] = 0.0;
        response[255] = 1.0;
        let inverse = invert(&response);
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (d, &r) in response.iter().enumerate().skip(16) {
            if r > 0.0 {
                let x = (d as f64 / 255.0).ln();
                sxy += x * r.ln();
                sxx += x * x;
            }
        }
        let gamma = if sxx > 0.0 { sxy / sxx } else { 1.0 };
        Ok(MonitorCalibration {
            measured_cd_m2,
            response,
            gamma,
            inverse,
        })
    }

    /// Luminance at drive 0.
    pub fn black_cd_m2(&self) -> f64 {
        self.measured_cd_m2[0]
    }

    /// Luminance at drive 255.
    pub fn white_cd_m2(&self) -> f64 {
        self.measured_cd_m2[255]
    }

    /// The response as a table (drive level to linear fraction of white).
    pub fn response_table(&self) -> [f64; 256] {
        let mut t = [0.0; 256];
        t.copy_from_slice(&self.response);
        t
    }

    /// Writes a 512x512 PNG of the response (dots) and the power-law fit
    /// (line) against drive level.
    pub fn write_png(&self, path: &Path) -> Result<(), CalibrationError> {
        const N: u32 = 512;
        const M: u32 = 32;
        let mut img = image::RgbImage::from_pixel(N, N, image::Rgb([255, 255, 255]));
        let plot = N - 2 * M;
        let to_px = |x: f64, y: f64| -> (u32, u32) {
            let px = M as f64 + x.clamp(0.0, 1.0) * plot as f64;
            let py = (N - M) as f64 - y.clamp(0.0, 1.0) * plot as f64;
            (px.round() as u32, py.round() as u32)
        };
        for i in 0..=4 {
            let t = i as f64 / 4.0;
            for k in 0..=plot {
                let s = k as f64 / plot as f64;
                for (x, y) in [to_px(t, s), to_px(s, t)] {
                    img.put_pixel(x.min(N - 1), y.min(N - 1), image::Rgb([215, 215, 215]));
                }
            }
        }
        for k in 0..=4 * plot {
            let x = k as f64 / (4 * plot) as f64;
            let (px, py) = to_px(x, x.powf(self.gamma));
            img.put_pixel(px.min(N - 1), py.min(N - 1), image::Rgb([40, 90, 200]));
        }
        for (d, &r) in self.response.iter().enumerate() {
            let (px, py) = to_px(d as f64 / 255.0, r);
            for dx in 0..3 {
                for dy in 0..3 {
                    let (x, y) = ((px + dx).saturating_sub(1), (py + dy).saturating_sub(1));
                    img.put_pixel(x.min(N - 1), y.min(N - 1), image::Rgb([200, 40, 40]));
                }
            }
        }
        img.save(path).map_err(|e| CalibrationError::Plot {
            path: path.display().to_string(),
            reason: e.to_string(),
        })
    }
}

/// For each wanted step `k / 255`, the drive level with the closest response
/// (the lower one on a tie); `response` must be non-decreasing.
pub fn invert(response: &[f64]) -> [u8; 256] {
    let mut out = [0u8; 256];
    for (k, slot) in out.iter_mut().enumerate() {
        let want = k as f64 / 255.0;
        let hi = response
            .partition_point(|&r| r < want)
            .min(response.len() - 1);
        let best = if hi > 0 && (want - response[hi - 1]) <= (response[hi] - want) {
            hi - 1
        } else {
            hi
        };
        *slot = best as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gamma_levels(gamma: f64, black: f64, white: f64) -> Vec<f64> {
        (0..256)
            .map(|d| black + (white - black) * (d as f64 / 255.0).powf(gamma))
            .collect()
    }

    #[test]
    fn a_power_law_is_recovered_and_inverted() {
        let cal = MonitorCalibration::from_measurements(gamma_levels(2.4, 0.5, 100.0)).unwrap();
        assert!((cal.gamma - 2.4).abs() < 1e-9, "{}", cal.gamma);
        for d in 0..256 {
            assert!((cal.response[d] - (d as f64 / 255.0).powf(2.4)).abs() < 1e-12);
        }
        assert_eq!(cal.inverse[0], 0);
        assert_eq!(cal.inverse[255], 255);
        // The inverse of a gamma-2.4 monitor lifts the mid-tones.
        let mid = cal.inverse[128] as f64 / 255.0;
        assert!((mid - (128.0f64 / 255.0).powf(1.0 / 2.4)).abs() < 2.0 / 255.0);
        // Inverse is non-decreasing.
        assert!(cal.inverse.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn monotone_fit_pools_violators_and_keeps_the_mean() {
        let fit = monotone_fit(&[0.0, 0.3, 0.2, 0.5, 0.4, 0.4, 1.0]);
        assert!(fit.windows(2).all(|w| w[0] <= w[1]), "{fit:?}");
        assert!((fit[1] - 0.25).abs() < 1e-12 && (fit[2] - 0.25).abs() < 1e-12);
        let (a, b): (f64, f64) = (
            fit.iter().sum(),
            [0.0, 0.3, 0.2, 0.5, 0.4, 0.4, 1.0].iter().sum(),
        );
        assert!((a - b).abs() < 1e-12);
    }

    #[test]
    fn implausible_measurements_are_errors() {
        let flat = vec![1.0; 256];
        let e = MonitorCalibration::from_measurements(flat)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not brighter"), "{e}");
        let mut nan = gamma_levels(2.2, 0.1, 90.0);
        nan[17] = f64::NAN;
        let e = MonitorCalibration::from_measurements(nan)
            .unwrap_err()
            .to_string();
        assert!(e.contains("level 17"), "{e}");
        assert!(MonitorCalibration::from_measurements(vec![1.0; 10]).is_err());
    }

    #[test]
    fn the_plot_is_a_png() {
        let cal = MonitorCalibration::from_measurements(gamma_levels(2.2, 0.3, 80.0)).unwrap();
        let path = std::env::temp_dir().join(format!("hemi-cal-{}.png", std::process::id()));
        cal.write_png(&path).unwrap();
        let img = image::open(&path).unwrap();
        assert_eq!((img.width(), img.height()), (512, 512));
        std::fs::remove_file(&path).unwrap();
    }
}
