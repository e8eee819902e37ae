//! A small synthetic camera for tests and benchmarks: a known radiance
//! field, a known S-shaped response, photon (Poisson) and read (Gaussian)
//! noise, saturation, 8-bit quantisation and JPEG with EXIF, or 14-bit raw as
//! a DNG (each pixel one 2x2 Bayer cell, written by [`camera_raw`]).
//!
//! It exists so that the merge can be checked against ground truth without
//! any device or simulator; it is deterministic for a given seed.

use crate::error::{Error, Result};
use crate::noise::SensorNoise;
use hemi::ShutterSpeed;
use std::io::Cursor;
use std::path::{Path, PathBuf};

/// Deterministic random numbers: the house's one SplitMix64.
pub use hemi::rng::SplitMix64 as Rng;

/// The known S-shaped response: linear signal (fraction of full scale) to
/// encoded value in [0, 1] (a 2.2 gamma with a gentle S on top).
pub fn s_curve(y: f64) -> f64 {
    let u = y.clamp(0.0, 1.0).powf(1.0 / 2.2);
    0.3 * u * u * (3.0 - 2.0 * u) + 0.7 * u
}

/// The inverse of [`s_curve`]: the linear signal whose encoded value is
/// `level` (in [0, 1]), by bisection to full f64 precision.
pub fn inverse_s_curve(level: f64) -> f64 {
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if s_curve(mid) < level {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// A smooth radiance field: log-uniform from `min` to `max` left to right,
/// with a mild colour change top to bottom (smooth, so JPEG keeps it).
pub fn radiance_ramp(width: usize, height: usize, min: f64, max: f64) -> Vec<[f64; 3]> {
    let stops = (max / min).log2();
    let mut out = Vec::with_capacity(width * height);
    for y in 0..height {
        let v = if height > 1 {
            y as f64 / (height - 1) as f64
        } else {
            0.5
        };
        let tint = [1.0, 0.8 + 0.3 * v, 1.1 - 0.4 * v];
        for x in 0..width {
            let u = if width > 1 {
                x as f64 / (width - 1) as f64
            } else {
                0.5
            };
            let l = min * 2f64.powf(stops * u);
            out.push([l * tint[0], l * tint[1], l * tint[2]]);
        }
    }
    out
}

/// A synthetic camera.
#[derive(Clone, Debug)]
pub struct SynthCamera {
    /// Width of its pictures.
    pub width: usize,
    /// Height of its pictures.
    pub height: usize,
    /// Photon and read noise.
    pub noise: SensorNoise,
    /// Raw black level (DN).
    pub black_level: u16,
    /// Raw white level (DN at saturation).
    pub white_level: u16,
    /// JPEG quality (1–100).
    pub jpeg_quality: u8,
    /// Seed of the noise.
    pub seed: u64,
}

impl SynthCamera {
    /// A camera of the given size with default noise and a 14-bit raw.
    pub fn new(width: usize, height: usize) -> SynthCamera {
        SynthCamera {
            width,
            height,
            noise: SensorNoise::default(),
            black_level: 512,
            white_level: 16383,
            jpeg_quality: 95,
            seed: 1,
        }
    }

    /// Noisy linear signal per sample (fraction of full scale, clipped to
    /// [.., 1]) for an exposure of `seconds` (the true time).
    pub fn expose(&self, radiance: &[[f64; 3]], seconds: f64, shot_seed: u64) -> Vec<[f64; 3]> {
        let mut rng = Rng::new(self.seed.wrapping_mul(1_000_003) ^ shot_seed);
        let f = self.noise.full_scale_e(None);
        radiance
            .iter()
            .map(|p| {
                p.map(|l| {
                    let e = rng.poisson((l * seconds).clamp(0.0, 2.0) * f);
                    ((e + self.noise.read_noise_e * rng.normal()) / f).min(1.0)
                })
            })
            .collect()
    }

    /// An 8-bit JPEG through [`s_curve`], with EXIF `ExposureTime` set to the
    /// label's face value (`1/125`), ISO 100 and f/8.
    pub fn jpeg(
        &self,
        radiance: &[[f64; 3]],
        shutter: ShutterSpeed,
        true_seconds: f64,
        shot_seed: u64,
    ) -> Result<Vec<u8>> {
        let y = self.expose(radiance, true_seconds, shot_seed);
        let bytes: Vec<u8> = y
            .iter()
            .flat_map(|p| p.map(|v| (s_curve(v) * 255.0).round().clamp(0.0, 255.0) as u8))
            .collect();
        let mut out = Vec::new();
        let encoder =
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, self.jpeg_quality);
        image::ImageEncoder::write_image(
            encoder,
            &bytes,
            self.width as u32,
            self.height as u32,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| Error::bad_shot("synthetic.jpg", e.to_string()))?;
        Ok(insert_exif(&out, shutter, 100, 8.0))
    }

    /// Raw DN: black level plus signal, 14-bit, clipped at the white level.
    pub fn raw(&self, radiance: &[[f64; 3]], true_seconds: f64, shot_seed: u64) -> Vec<u16> {
        let range = (self.white_level - self.black_level) as f64;
        self.expose(radiance, true_seconds, shot_seed)
            .iter()
            .flat_map(|p| {
                p.map(|v| {
                    (self.black_level as f64 + v * range)
                        .round()
                        .clamp(0.0, self.white_level as f64) as u16
                })
            })
            .collect()
    }

    /// Writes a raw shot as the DNG `<dir>/<stem>.dng`: each pixel one
    /// RGGB cell, black and white levels, exposure time as the label's
    /// fraction, ISO 100, f/8.
    pub fn write_raw(
        &self,
        radiance: &[[f64; 3]],
        shutter: ShutterSpeed,
        true_seconds: f64,
        shot_seed: u64,
        dir: &Path,
        stem: &str,
    ) -> Result<PathBuf> {
        let data = self.raw(radiance, true_seconds, shot_seed);
        let rgb: Vec<[u16; 3]> = data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let cfa = camera_raw::mosaic(self.width, self.height, &rgb, camera_raw::RGGB);
        let path = dir.join(format!("{stem}.dng"));
        let image = camera_raw::DngImage {
            width: 2 * self.width as u32,
            height: 2 * self.height as u32,
            cfa: camera_raw::RGGB,
            data: &cfa,
            black: [self.black_level; 4],
            white: self.white_level,
            exposure_time: camera_raw::Fraction::of_label(shutter.label()),
            f_number: 8.0,
            iso: 100,
            make: "hdr",
            model: "hdr-synth",
            unique_id: None,
        };
        camera_raw::write_dng(&path, &image).map_err(|e| Error::bad_shot(&path, e.to_string()))?;
        Ok(path)
    }
}

/// Inserts an EXIF block (exposure time as the label's rational, ISO,
/// f-number) after the JPEG's start marker.
pub fn insert_exif(jpeg: &[u8], shutter: ShutterSpeed, iso: u16, f_number: f32) -> Vec<u8> {
    use exif::{Field, In, Rational, Tag, Value};
    let label = shutter.label();
    let (num, denom) = match label.split_once('/') {
        Some((n, d)) => (n.parse().unwrap_or(1), d.parse().unwrap_or(1)),
        None => {
            let v: f64 = label.parse().unwrap_or(1.0);
            ((v * 10.0).round() as u32, 10)
        }
    };
    let fields = [
        Field {
            tag: Tag::ExposureTime,
            ifd_num: In::PRIMARY,
            value: Value::Rational(vec![Rational { num, denom }]),
        },
        Field {
            tag: Tag::PhotographicSensitivity,
            ifd_num: In::PRIMARY,
            value: Value::Short(vec![iso]),
        },
        Field {
            tag: Tag::FNumber,
            ifd_num: In::PRIMARY,
            value: Value::Rational(vec![Rational {
                num: (f_number * 10.0).round() as u32,
                denom: 10,
            }]),
        },
    ];
    let mut writer = exif::experimental::Writer::new();
    for f in &fields {
        writer.push_field(f);
    }
    let mut tiff = Cursor::new(Vec::new());
    if writer.write(&mut tiff, false).is_err() {
        return jpeg.to_vec();
    }
    let tiff = tiff.into_inner();
    let len = (2 + 6 + tiff.len()) as u16;
    let mut out = Vec::with_capacity(jpeg.len() + tiff.len() + 10);
    out.extend_from_slice(&jpeg[..2]);
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&len.to_be_bytes());
    out.extend_from_slice(b"Exif\0\0");
    out.extend_from_slice(&tiff);
    out.extend_from_slice(&jpeg[2..]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_s_curve_undoes_the_curve() {
        for level in [1e-3, 0.25, 0.5, 0.9, 1.0] {
            let y = inverse_s_curve(level);
            assert!((0.0..=1.0).contains(&y));
            assert!((s_curve(y) - level).abs() < 1e-12, "{level}: {y}");
        }
        // At black the curve is steep (a 1/2.2 power): the signal is 0.
        assert!(inverse_s_curve(0.0) < 1e-15);
        assert!(inverse_s_curve(0.2) < inverse_s_curve(0.3));
    }
}
