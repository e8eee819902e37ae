//! The DSLR: radiance on the sensor to electrons, noise, 14-bit raw, and an
//! 8-bit JPEG through an S-shaped response, written as real files.
//!
//! Per pixel and channel (each pixel is one 2x2 Bayer cell, RGGB, both
//! greens the pixel's green: the lab models no demosaicing, and the merge
//! turns each cell back into one pixel):
//!
//! 1. mean electrons `mu = L x electrons_per_unit x (8 / N)^2 x t_real x f`,
//!    with `L` the radiance from [`crate::Transport`], `N` the f-number,
//!    `t_real` the shutter's real time ([`DslrParams::actual_seconds`]) and
//!    `f` the light factor the caller passes (the CRT's
//!    [`crate::Crt::exposure_fraction`] for a photographed monitor);
//! 2. photon shot noise: Poisson(`mu`); the well clips at `full_well_e`;
//! 3. read noise: Gaussian, `read_noise_e` electrons;
//! 4. gain `g = (white_level - black_level) / (0.97 full_well_e) x ISO / base_iso`
//!    DN per electron, offset `black_level`, rounded, clipped to
//!    `0..=white_level` (saturation).
//!
//! So the raw variance against its mean signal `s` (DN above black) is
//! `g s + (g sigma_read)^2 + 1/12` ([`Dslr::noise_variance_dn`]) until
//! clipping. The JPEG maps `x = s / (white - black)` through
//! [`Dslr::response`]: `y = S_c(x^(1 / gamma_c))`, `S_c(u) = (1 - c) u +
//! c (3u^2 - 2u^3)`, slightly different per channel, then 8 bits and JPEG
//! compression. The raw is a DNG ([`camera_raw::write_dng`]) with the
//! black and white levels, CFA pattern and EXIF exposure a camera writes.

use crate::error::{Error, Result};
use crate::rng::Rng;
use devices::{CapturedFile, ExposureSettings, ImageFormat};
use hemi::{RgbImage, ShutterSpeed};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// DSLR parameters (all have documented defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DslrParams {
    /// Make written to EXIF.
    pub make: String,
    /// Model written to EXIF and the DNG.
    pub model: String,
    /// Electrons per unit radiance per second at f/8. The default 4e6 puts
    /// a mirror reflection of a white monitor (radiance ~0.9) at full well
    /// near 1/100 s and a floor lit by one white patch (~0.005) there near
    /// 2 s: every pixel of the default scene under a solid white patch is
    /// well exposed somewhere between 1/4000 and 30 s.
    pub electrons_per_unit: f64,
    /// Full-well capacity, electrons.
    pub full_well_e: f64,
    /// ISO at which 97% of the full well maps to the white level.
    pub base_iso: u32,
    /// Read noise, electrons RMS.
    pub read_noise_e: f64,
    /// Raw DN of zero signal.
    pub black_level: u16,
    /// Raw DN of saturation (at most 16383).
    pub white_level: u16,
    /// Largest relative error of the real shutter time against the
    /// nominal one; each speed gets its own fixed error within this bound.
    pub shutter_error: f64,
    /// JPEG response exponents per channel.
    pub response_gamma: [f64; 3],
    /// JPEG response S-curve strength per channel, in `[0, 1]`.
    pub response_contrast: [f64; 3],
    /// JPEG quality, 1..=100.
    pub jpeg_quality: u8,
}

impl Default for DslrParams {
    fn default() -> Self {
        DslrParams {
            make: "Canon".into(),
            model: "Canon EOS 20D (vlab)".into(),
            electrons_per_unit: 4.0e6,
            full_well_e: 40000.0,
            base_iso: 100,
            read_noise_e: 4.0,
            black_level: 2048,
            white_level: 15800,
            shutter_error: 0.03,
            response_gamma: [2.1, 2.2, 2.3],
            response_contrast: [0.30, 0.25, 0.35],
            jpeg_quality: 92,
        }
    }
}

impl DslrParams {
    fn validate(&self) -> Result<()> {
        let pos = |name: &str, v: f64| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::invalid(
                    format!("dslr.{name}"),
                    format!("{v} must be positive"),
                ))
            }
        };
        pos("electrons_per_unit", self.electrons_per_unit)?;
        pos("full_well_e", self.full_well_e)?;
        pos("base_iso", self.base_iso as f64)?;
        if !(self.read_noise_e.is_finite() && self.read_noise_e >= 0.0) {
            return Err(Error::invalid("dslr.read_noise_e", "must be >= 0"));
        }
        if !(self.black_level < self.white_level && self.white_level <= 16383) {
            return Err(Error::invalid(
                "dslr.white_level",
                format!(
                    "black {} < white {} <= 16383 (14 bits) is required",
                    self.black_level, self.white_level
                ),
            ));
        }
        if !(self.shutter_error.is_finite() && (0.0..0.2).contains(&self.shutter_error)) {
            return Err(Error::invalid("dslr.shutter_error", "must be in [0, 0.2)"));
        }
        if !self
            .response_gamma
            .iter()
            .all(|g| g.is_finite() && (1.0..=3.5).contains(g))
        {
            return Err(Error::invalid(
                "dslr.response_gamma",
                "each must be in [1, 3.5]",
            ));
        }
        if !self
            .response_contrast
            .iter()
            .all(|c| c.is_finite() && (0.0..=1.0).contains(c))
        {
            return Err(Error::invalid(
                "dslr.response_contrast",
                "each must be in [0, 1]",
            ));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(Error::invalid("dslr.jpeg_quality", "must be 1..=100"));
        }
        Ok(())
    }

    /// The shutter's real open time for `shutter`: the nominal time times
    /// a fixed per-speed factor within `1 +- shutter_error`.
    pub fn actual_seconds(&self, shutter: ShutterSpeed) -> f64 {
        let k = shutter.index() as f64;
        // A fixed, irregular pattern over the speeds (no randomness: the
        // same camera always has the same errors).
        let e = (k * 2.399_963).sin() * 0.7 + (k * 0.618_034 * 5.0).cos() * 0.3;
        shutter.seconds() * (1.0 + self.shutter_error * e)
    }

    /// Raw DN per electron at `iso`.
    pub fn gain_dn_per_e(&self, iso: u32) -> f64 {
        // The converter reaches the white level at 97% of the well at base
        // ISO (it clips before the well does, as on most DSLRs).
        (self.white_level - self.black_level) as f64 / (0.97 * self.full_well_e) * iso as f64
            / self.base_iso as f64
    }
}

/// One photograph: raw DN per pixel plus what was used to take it.
#[derive(Clone, Debug, PartialEq)]
pub struct Shot {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Raw DN (black level + signal), row-major RGB.
    pub raw: Vec<[u16; 3]>,
    /// Settings the shot was taken with.
    pub settings: ExposureSettings,
    /// The shutter's real open time, seconds.
    pub actual_exposure_s: f64,
    /// The light factor that was applied (CRT refresh and the like).
    pub light_factor: f64,
}

impl Shot {
    /// Number of saturated channel values.
    pub fn n_saturated(&self, params: &DslrParams) -> usize {
        self.raw
            .iter()
            .flatten()
            .filter(|&&v| v >= params.white_level)
            .count()
    }
}

/// The simulated DSLR.
#[derive(Clone, Debug)]
pub struct Dslr {
    params: DslrParams,
}

impl Dslr {
    /// Validates `params`.
    pub fn new(params: DslrParams) -> Result<Dslr> {
        params.validate()?;
        Ok(Dslr { params })
    }

    /// The parameters.
    pub fn params(&self) -> &DslrParams {
        &self.params
    }

    /// Raw variance in DN^2 of a pixel whose mean signal is `mean_signal_dn`
    /// above black, at `iso`, before clipping: shot noise, read noise and
    /// rounding.
    pub fn noise_variance_dn(&self, mean_signal_dn: f64, iso: u32) -> f64 {
        let g = self.params.gain_dn_per_e(iso);
        g * mean_signal_dn.max(0.0) + (g * self.params.read_noise_e).powi(2) + 1.0 / 12.0
    }

    /// Expected raw signal (DN above black, unclipped) for radiance `l`.
    pub fn mean_signal_dn(&self, l: f64, settings: &ExposureSettings, light_factor: f64) -> f64 {
        let p = &self.params;
        let e = l
            * p.electrons_per_unit
            * (8.0 / settings.aperture as f64).powi(2)
            * p.actual_seconds(settings.shutter)
            * light_factor;
        e * p.gain_dn_per_e(settings.iso)
    }

    /// Takes a photograph of the radiance image `radiance` (camera-pixel
    /// radiance from the transport) with `settings`; `light_factor`
    /// scales the collected light (1 for steady light).
    pub fn expose(
        &self,
        radiance: &RgbImage,
        settings: &ExposureSettings,
        light_factor: f64,
        rng: &mut Rng,
    ) -> Result<Shot> {
        let p = &self.params;
        if !(settings.aperture.is_finite() && settings.aperture >= 0.7 && settings.aperture <= 64.0)
        {
            return Err(Error::invalid(
                "exposure.aperture",
                format!("f/{} is not between f/0.7 and f/64", settings.aperture),
            ));
        }
        if !(50..=102_400).contains(&settings.iso) {
            return Err(Error::invalid(
                "exposure.iso",
                format!("{} is not between 50 and 102400", settings.iso),
            ));
        }
        if !(light_factor.is_finite() && light_factor >= 0.0) {
            return Err(Error::invalid(
                "light_factor",
                format!("{light_factor} must be finite and >= 0"),
            ));
        }
        if !radiance.all_finite() {
            return Err(Error::invalid("radiance", "image holds non-finite values"));
        }
        let t = p.actual_seconds(settings.shutter);
        let e_per_l =
            p.electrons_per_unit * (8.0 / settings.aperture as f64).powi(2) * t * light_factor;
        let g = p.gain_dn_per_e(settings.iso);
        let white = p.white_level as f64;
        let raw = radiance
            .data
            .iter()
            .map(|px| {
                px.map(|l| {
                    let mu = (l.max(0.0) as f64) * e_per_l;
                    let e = rng.poisson(mu).min(p.full_well_e);
                    let signal = e + p.read_noise_e * rng.normal();
                    (p.black_level as f64 + signal * g)
                        .round()
                        .clamp(0.0, white) as u16
                })
            })
            .collect();
        Ok(Shot {
            width: radiance.width,
            height: radiance.height,
            raw,
            settings: *settings,
            actual_exposure_s: t,
            light_factor,
        })
    }

    /// The JPEG response of channel `c`: 8-bit-normalised output in `[0, 1]`
    /// for linear input `x` (signal / (white - black)), clipped to `[0, 1]`.
    pub fn response(&self, c: usize, x: f64) -> f64 {
        let u = x.clamp(0.0, 1.0).powf(1.0 / self.params.response_gamma[c]);
        let k = self.params.response_contrast[c];
        (1.0 - k) * u + k * (3.0 * u * u - 2.0 * u * u * u)
    }

    /// The inverse of [`Dslr::response`]: the linear input giving output `y`.
    pub fn inverse_response(&self, c: usize, y: f64) -> f64 {
        let y = y.clamp(0.0, 1.0);
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if self.response(c, mid) < y {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }

    /// The 8-bit JPEG picture of a shot (before compression).
    pub fn develop(&self, shot: &Shot) -> image::RgbImage {
        let p = &self.params;
        let range = (p.white_level - p.black_level) as f64;
        let lut: Vec<[u8; 3]> = (0..=p.white_level as u32)
            .map(|dn| {
                let x = (dn as f64 - p.black_level as f64) / range;
                [0, 1, 2].map(|c| (self.response(c, x) * 255.0).round().clamp(0.0, 255.0) as u8)
            })
            .collect();
        image::RgbImage::from_fn(shot.width as u32, shot.height as u32, |x, y| {
            let v = shot.raw[y as usize * shot.width + x as usize];
            image::Rgb([0, 1, 2].map(|c| lut[(v[c] as usize).min(lut.len() - 1)][c]))
        })
    }

    /// Writes the shot's raw as the DNG `<stem_path>.dng` and returns its
    /// path.
    pub fn write_raw(&self, shot: &Shot, stem_path: &Path) -> Result<std::path::PathBuf> {
        let mut path = stem_path.as_os_str().to_os_string();
        path.push(".dng");
        let path = std::path::PathBuf::from(path);
        let cfa = camera_raw::mosaic(shot.width, shot.height, &shot.raw, camera_raw::RGGB);
        let p = &self.params;
        let image = camera_raw::DngImage {
            width: 2 * shot.width as u32,
            height: 2 * shot.height as u32,
            cfa: camera_raw::RGGB,
            data: &cfa,
            black: [p.black_level; 4],
            white: p.white_level,
            exposure_time: camera_raw::Fraction::of_label(shot.settings.shutter.label()),
            f_number: shot.settings.aperture,
            iso: shot.settings.iso.min(65535) as u16,
            make: &p.make,
            model: &p.model,
            unique_id: None,
        };
        camera_raw::write_dng(&path, &image).map_err(|e| Error::file(&path, e.to_string()))?;
        Ok(path)
    }

    /// Writes the shot as a JPEG with EXIF (Make, Model, ExposureTime as
    /// the label's rational, FNumber, ISOSpeedRatings) to `path`.
    pub fn write_jpeg(&self, shot: &Shot, path: &Path) -> Result<()> {
        let img = self.develop(shot);
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, self.params.jpeg_quality)
            .encode_image(&img)
            .map_err(|e| Error::file(path, format!("encoding JPEG: {e}")))?;
        let exif = self
            .exif_block(&shot.settings)
            .map_err(|e| Error::file(path, e))?;
        let mut out = Vec::with_capacity(jpeg.len() + exif.len() + 10);
        out.extend_from_slice(&jpeg[..2]); // SOI
        let len = (exif.len() + 2 + 6) as u16;
        out.extend_from_slice(&[0xFF, 0xE1]);
        out.extend_from_slice(&len.to_be_bytes());
        out.extend_from_slice(b"Exif\0\0");
        out.extend_from_slice(&exif);
        out.extend_from_slice(&jpeg[2..]);
        std::fs::write(path, out).map_err(|e| Error::io(path, e))
    }

    fn exif_block(&self, s: &ExposureSettings) -> std::result::Result<Vec<u8>, String> {
        use exif::{Field, In, Rational, Tag, Value};
        let (num, denom) = label_rational(s.shutter.label());
        let fields = [
            Field {
                tag: Tag::Make,
                ifd_num: In::PRIMARY,
                value: Value::Ascii(vec![self.params.make.clone().into_bytes()]),
            },
            Field {
                tag: Tag::Model,
                ifd_num: In::PRIMARY,
                value: Value::Ascii(vec![self.params.model.clone().into_bytes()]),
            },
            Field {
                tag: Tag::ExposureTime,
                ifd_num: In::PRIMARY,
                value: Value::Rational(vec![Rational { num, denom }]),
            },
            Field {
                tag: Tag::FNumber,
                ifd_num: In::PRIMARY,
                value: Value::Rational(vec![Rational {
                    num: (s.aperture as f64 * 10.0).round() as u32,
                    denom: 10,
                }]),
            },
            Field {
                tag: Tag::PhotographicSensitivity,
                ifd_num: In::PRIMARY,
                value: Value::Short(vec![s.iso.min(65535) as u16]),
            },
        ];
        let mut w = exif::experimental::Writer::new();
        for f in &fields {
            w.push_field(f);
        }
        let mut buf = std::io::Cursor::new(Vec::new());
        w.write(&mut buf, false)
            .map_err(|e| format!("encoding EXIF: {e}"))?;
        Ok(buf.into_inner())
    }

    /// Writes the files a camera set to `format` would write for `shot`,
    /// named `<stem>.jpg` and/or `<stem>.dng` in `dir`.
    pub fn write_files(
        &self,
        shot: &Shot,
        dir: &Path,
        stem: &str,
        format: ImageFormat,
    ) -> Result<Vec<CapturedFile>> {
        let mut out = Vec::new();
        if matches!(format, ImageFormat::Raw | ImageFormat::RawPlusJpeg) {
            let dng = self.write_raw(shot, &dir.join(stem))?;
            out.push(CapturedFile {
                path: dng,
                format: ImageFormat::Raw,
            });
        }
        if matches!(format, ImageFormat::Jpeg | ImageFormat::RawPlusJpeg) {
            let path = dir.join(format!("{stem}.jpg"));
            self.write_jpeg(shot, &path)?;
            out.push(CapturedFile {
                path,
                format: ImageFormat::Jpeg,
            });
        }
        Ok(out)
    }
}

/// The EXIF rational of a shutter label: `1/125` is 1/125, `0.3` is 3/10,
/// `30` is 30/1.
pub fn label_rational(label: &str) -> (u32, u32) {
    if let Some((n, d)) = label.split_once('/') {
        (n.parse().unwrap_or(1), d.parse().unwrap_or(1))
    } else if let Some((i, f)) = label.split_once('.') {
        let denom = 10u32.pow(f.len() as u32);
        let num = i.parse::<u32>().unwrap_or(0) * denom + f.parse::<u32>().unwrap_or(0);
        (num, denom)
    } else {
        (label.parse().unwrap_or(1), 1)
    }
}

/// Reads the exposure time (seconds, as the rational says), ISO and
/// f-number back from a JPEG's EXIF (the tests' check of what is written).
#[cfg(test)]
fn read_jpeg_exif(path: &Path) -> Result<(f64, u32, f64)> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let exif = exif::Reader::new()
        .read_from_container(&mut std::io::BufReader::new(file))
        .map_err(|e| Error::file(path, format!("no readable EXIF: {e}")))?;
    let rational = |tag| -> Result<f64> {
        match exif.get_field(tag, exif::In::PRIMARY).map(|f| &f.value) {
            Some(exif::Value::Rational(v)) if !v.is_empty() && v[0].denom != 0 => Ok(v[0].to_f64()),
            _ => Err(Error::file(path, format!("EXIF lacks {tag}"))),
        }
    };
    let t = rational(exif::Tag::ExposureTime)?;
    let f = rational(exif::Tag::FNumber)?;
    let iso = exif
        .get_field(exif::Tag::PhotographicSensitivity, exif::In::PRIMARY)
        .and_then(|f| f.value.get_uint(0))
        .ok_or_else(|| Error::file(path, "EXIF lacks ISOSpeedRatings"))?;
    Ok((t, iso, f))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(label: &str, iso: u32) -> ExposureSettings {
        ExposureSettings {
            shutter: ShutterSpeed::from_label(label).unwrap(),
            iso,
            aperture: 8.0,
        }
    }

    fn flat(l: f32, w: usize, h: usize) -> RgbImage {
        let mut img = RgbImage::new(w, h);
        img.data.iter_mut().for_each(|p| *p = [l; 3]);
        img
    }

    #[test]
    fn variance_follows_the_noise_model() {
        let cam = Dslr::new(DslrParams::default()).unwrap();
        let mut rng = Rng::new(11);
        for (l, iso) in [(0.0005f32, 100), (0.004, 100), (0.002, 400), (0.0, 800)] {
            let s = settings("1/4", iso);
            let shot = cam.expose(&flat(l, 100, 100), &s, 1.0, &mut rng).unwrap();
            let vals: Vec<f64> = shot
                .raw
                .iter()
                .map(|p| p[1] as f64 - cam.params().black_level as f64)
                .collect();
            let m = vals.iter().sum::<f64>() / vals.len() as f64;
            let v = vals.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (vals.len() - 1) as f64;
            let want_m = cam.mean_signal_dn(l as f64, &s, 1.0);
            let want_v = cam.noise_variance_dn(want_m, iso);
            assert!(
                (m - want_m).abs() < 0.02 * want_m + 0.5,
                "mean {m} vs {want_m}"
            );
            assert!(
                (v / want_v - 1.0).abs() < 0.06,
                "l {l} iso {iso}: var {v} vs {want_v}"
            );
        }
    }

    #[test]
    fn saturation_clips_and_raw_is_linear_in_time() {
        let cam = Dslr::new(DslrParams::default()).unwrap();
        let mut rng = Rng::new(5);
        let shot = cam
            .expose(&flat(1.0, 8, 8), &settings("1", 100), 1.0, &mut rng)
            .unwrap();
        assert!(shot
            .raw
            .iter()
            .flatten()
            .all(|&v| v == cam.params().white_level));
        assert_eq!(shot.n_saturated(cam.params()), 8 * 8 * 3);
        let mut means = Vec::new();
        for label in ["1/8", "1/4", "0.5", "1"] {
            let s = settings(label, 100);
            let shot = cam
                .expose(&flat(0.0015, 64, 64), &s, 1.0, &mut rng)
                .unwrap();
            let m = shot.raw.iter().map(|p| p[0] as f64 - 2048.0).sum::<f64>() / 4096.0;
            means.push(m / cam.params().actual_seconds(s.shutter));
        }
        // Signal per real second is constant to noise.
        for m in &means {
            assert!((m / means[0] - 1.0).abs() < 0.01, "{means:?}");
        }
        // The real times differ from nominal, slightly.
        let s = ShutterSpeed::from_label("1/125").unwrap();
        let r = cam.params().actual_seconds(s) / s.seconds();
        assert!(r != 1.0 && (r - 1.0).abs() <= 0.03);
    }

    #[test]
    fn jpeg_carries_exif_and_response_is_monotone() {
        let cam = Dslr::new(DslrParams::default()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut rng = Rng::new(2);
        for label in ["1/125", "0.3", "30"] {
            let s = ExposureSettings {
                aperture: 5.6,
                ..settings(label, 400)
            };
            let shot = cam.expose(&flat(1e-4, 32, 24), &s, 1.0, &mut rng).unwrap();
            let files = cam
                .write_files(&shot, dir.path(), "img", ImageFormat::RawPlusJpeg)
                .unwrap();
            assert_eq!(files.len(), 2);
            let (t, iso, f) = read_jpeg_exif(&files[1].path).unwrap();
            assert!(
                (t - s.shutter.label_seconds()).abs() < 1e-12,
                "{label}: {t}"
            );
            assert_eq!(iso, 400);
            assert!((f - 5.6).abs() < 1e-9);
            let decoded = image::open(&files[1].path).unwrap().into_rgb8();
            assert_eq!(decoded.dimensions(), (32, 24));
            let frame = camera_raw::read_raw(&files[0].path, &hemi::Limits::default()).unwrap();
            assert_eq!(
                frame.exposure_time,
                Some(camera_raw::Fraction::of_label(label))
            );
            assert_eq!((frame.iso, frame.f_number), (Some(400), Some(5.6)));
            let half = frame.half_rgb();
            assert_eq!(half.black, 2048.0);
            let back: Vec<[u16; 3]> = half
                .data
                .chunks_exact(3)
                .map(|c| c.try_into().unwrap())
                .map(|c: [u16; 3]| c.map(|v| if v == u16::MAX { 15800 } else { v }))
                .collect();
            assert_eq!(back, shot.raw);
        }
        for c in 0..3 {
            let mut last = -1.0;
            for i in 0..=100 {
                let y = cam.response(c, i as f64 / 100.0);
                assert!(y > last);
                last = y;
                let back = cam.inverse_response(c, y);
                assert!((back - i as f64 / 100.0).abs() < 1e-9);
            }
        }
        assert!(cam.response(0, 0.2) != cam.response(2, 0.2));
        assert_eq!(label_rational("1/125"), (1, 125));
        assert_eq!(label_rational("0.3"), (3, 10));
        assert_eq!(label_rational("1.3"), (13, 10));
        assert_eq!(label_rational("30"), (30, 1));
    }
}
