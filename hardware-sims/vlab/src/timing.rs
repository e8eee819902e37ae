//! How long a slow tethered DSLR takes per shot, on a virtual or real clock.
//!
//! One shot costs: applying the settings (when they change), the shutter's
//! real open time, a fixed per-shot overhead (mirror, shutter, in-camera
//! processing, card write) and the download of its files over USB. The
//! defaults make a 576-image scan with seven-exposure brackets (4032 shots)
//! spend about 6 hours in camera overhead; with brackets from 1/5 s to
//! 13 s in steps of one stop (25 s of shutter per image) it takes about
//! 10 hours in all.

use devices::{Clock, ExposureSettings, ImageFormat};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// Timing model of the camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DslrTiming {
    /// Applying new shutter/ISO/aperture settings, seconds.
    pub set_exposure_s: f64,
    /// Mirror, shutter, processing and card write per shot, seconds.
    pub per_shot_overhead_s: f64,
    /// Download of a JPEG, seconds.
    pub download_jpeg_s: f64,
    /// Download of a raw file, seconds.
    pub download_raw_s: f64,
}

impl Default for DslrTiming {
    fn default() -> Self {
        DslrTiming {
            set_exposure_s: 0.35,
            per_shot_overhead_s: 2.65,
            download_jpeg_s: 0.75,
            download_raw_s: 1.6,
        }
    }
}

impl DslrTiming {
    /// Download time for the files of `format`.
    pub fn download_s(&self, format: ImageFormat) -> f64 {
        match format {
            ImageFormat::Jpeg => self.download_jpeg_s,
            ImageFormat::Raw => self.download_raw_s,
            ImageFormat::RawPlusJpeg => self.download_jpeg_s + self.download_raw_s,
        }
    }

    /// Camera time of one shot beyond the shutter: overhead and download
    /// (and settings, if they changed).
    pub fn overhead_s(&self, format: ImageFormat, settings_changed: bool) -> f64 {
        self.per_shot_overhead_s
            + self.download_s(format)
            + if settings_changed {
                self.set_exposure_s
            } else {
                0.0
            }
    }

    /// Total time of one shot whose shutter is open `shutter_s` seconds.
    pub fn shot_s(&self, shutter_s: f64, format: ImageFormat, settings_changed: bool) -> f64 {
        shutter_s.max(0.0) + self.overhead_s(format, settings_changed)
    }

    /// Advances `clock` by the time of a shot with `settings` (nominal
    /// shutter time) and returns the duration.
    pub fn take_shot(
        &self,
        clock: &dyn Clock,
        settings: &ExposureSettings,
        format: ImageFormat,
        settings_changed: bool,
    ) -> Duration {
        let d = Duration::from_secs_f64(self.shot_s(
            settings.shutter.seconds(),
            format,
            settings_changed,
        ));
        clock.sleep(d);
        d
    }

    /// Time of a scan of `n_images` HDR images, each a bracket with the
    /// given shutter times (every shot changes settings): `(total, overhead)`.
    pub fn scan_estimate(
        &self,
        n_images: usize,
        bracket_s: &[f64],
        format: ImageFormat,
    ) -> (Duration, Duration) {
        let overhead = n_images as f64 * bracket_s.len() as f64 * self.overhead_s(format, true);
        let shutter: f64 = n_images as f64 * bracket_s.iter().map(|t| t.max(0.0)).sum::<f64>();
        (
            Duration::from_secs_f64(overhead + shutter),
            Duration::from_secs_f64(overhead),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use devices::VirtualClock;
    use hemi::ShutterSpeed;

    #[test]
    fn report_scan_takes_about_ten_hours_six_of_overhead() {
        let t = DslrTiming::default();
        let bracket: Vec<f64> = ["1/5", "0.4", "0.8", "1.6", "3.2", "6", "13"]
            .iter()
            .map(|l| ShutterSpeed::from_label(l).unwrap().seconds())
            .collect();
        let (total, overhead) = t.scan_estimate(576, &bracket, ImageFormat::RawPlusJpeg);
        let (h_total, h_over) = (
            total.as_secs_f64() / 3600.0,
            overhead.as_secs_f64() / 3600.0,
        );
        assert!((h_over - 6.0).abs() < 0.25, "overhead {h_over} h");
        assert!((h_total - 10.0).abs() < 0.5, "total {h_total} h");
    }

    #[test]
    fn shots_advance_the_virtual_clock() {
        let t = DslrTiming::default();
        let clock = VirtualClock::new();
        let s = ExposureSettings {
            shutter: ShutterSpeed::from_label("2").unwrap(),
            iso: 100,
            aperture: 8.0,
        };
        let wall = std::time::Instant::now();
        for _ in 0..1000 {
            t.take_shot(&clock, &s, ImageFormat::Jpeg, false);
        }
        let want = 1000.0 * (2.0 + 2.65 + 0.75);
        assert!((clock.now().as_secs_f64() - want).abs() < 1e-3);
        assert!(wall.elapsed().as_secs() < 1);
    }
}
