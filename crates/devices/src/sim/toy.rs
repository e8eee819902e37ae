//! A small stand-in for the virtual lab, for tests of the capture machinery.
//!
//! [`ToyModel`] is not light transport: each camera pixel is a fixed linear
//! function of the monitor's radiance (a diffuse region lit by the left half
//! of the screen, a mirror region seeing the top half, a glossy region and a
//! region that sees nothing), behind a CRT with a power-law response, black
//! level, non-uniformity and a refresh scan, and a sensor with photon and
//! read noise, saturation and 14-bit quantisation. It writes raw
//! photographs as DNG through `camera_raw`, like the virtual lab: each
//! pixel one RGGB cell, the hash of what the camera saw as the EXIF
//! `ImageUniqueID`.
//! Everything is linear in the picture's radiance and deterministic in the
//! request, which is what the engine's tests need; the physics lives in the
//! virtual lab. It is only for tests of the engine's bookkeeping (journal,
//! crashes, faults, long runs on the virtual clock): the rig's simulated
//! camera photographs through the virtual lab by default (model `lab`), and
//! nothing measured against this model says anything about re-lighting.

#![allow(clippy::needless_range_loop)] // per-channel arithmetic reads best indexed

use super::camera::{CameraView, PhotoError, PhotoModel, ShotRequest};
use crate::camera::{CapturedFile, ImageFormat};
use crate::display::Picture;
use hemi::rng::splitmix64;
use hemi::Side;
use std::path::Path;

/// Parameters of the stand-in model.
#[derive(Clone, Debug, PartialEq)]
pub struct ToyModel {
    /// Camera image size.
    pub camera: (u32, u32),
    /// CRT response exponent.
    pub gamma: f64,
    /// CRT black level, as a fraction of white.
    pub black: f64,
    /// Monitor refresh rate (for the partial scan of short exposures).
    pub refresh_hz: f64,
    /// Full-well capacity in electrons.
    pub full_well: f64,
    /// Read noise in electrons.
    pub read_noise: f64,
    /// Electrons fraction of full well per unit radiance per second at
    /// ISO 100, f/8.
    pub gain: f64,
}

impl Default for ToyModel {
    fn default() -> Self {
        ToyModel {
            camera: (48, 36),
            gamma: 2.3,
            black: 0.004,
            refresh_hz: 85.0,
            full_well: 20_000.0,
            read_noise: 4.0,
            gain: 48.0,
        }
    }
}

const BLACK_LEVEL: u16 = 512;
const WHITE_LEVEL: u16 = 16383;

impl ToyModel {
    /// Radiance of every monitor pixel (row-major), including the refresh
    /// scan seen by an exposure of `exposure_s` starting at `phase` frames.
    fn monitor_radiance(&self, picture: &Picture, exposure_s: f64, phase: f64) -> Vec<[f64; 3]> {
        let (w, h) = (picture.width as usize, picture.height as usize);
        let frames = exposure_s * self.refresh_hz;
        let mut out = Vec::with_capacity(w * h);
        for y in 0..h {
            // Pulses of the beam over row y inside the exposure window.
            let row_t = (y as f64 + 0.5) / h as f64;
            let pulses = (phase + frames - row_t).floor() - (phase - row_t).floor();
            let scan = pulses / frames;
            for x in 0..w {
                let (dx, dy) = ((x as f64 + 0.5) / w as f64 - 0.5, row_t - 0.5);
                let uniformity = 1.0 - 0.4 * (dx * dx + dy * dy);
                let d = picture.data[y * w + x];
                out.push(d.map(|c| {
                    let lin = (c as f64 / 255.0).powf(self.gamma);
                    (self.black + (1.0 - self.black) * lin) * uniformity * scan
                }));
            }
        }
        out
    }

    /// Linear radiance seen by each camera pixel.
    fn render(
        &self,
        view: CameraView,
        side: Side,
        (mw, mh): (usize, usize),
        mon: &[[f64; 3]],
    ) -> Vec<[f64; 3]> {
        let (cw, ch) = (self.camera.0 as usize, self.camera.1 as usize);
        let at = |fx: f64, fy: f64| {
            let x = ((fx * mw as f64) as usize).min(mw - 1);
            let y = ((fy * mh as f64) as usize).min(mh - 1);
            mon[y * mw + x]
        };
        // Summed-area table for window means (f64: the maps are small).
        let mut sat = vec![[0.0f64; 3]; (mw + 1) * (mh + 1)];
        for y in 0..mh {
            for x in 0..mw {
                for k in 0..3 {
                    sat[(y + 1) * (mw + 1) + x + 1][k] = mon[y * mw + x][k]
                        + sat[y * (mw + 1) + x + 1][k]
                        + sat[(y + 1) * (mw + 1) + x][k]
                        - sat[y * (mw + 1) + x][k];
                }
            }
        }
        let mean = |x0: f64, y0: f64, x1: f64, y1: f64| {
            let cx = |f: f64| ((f.clamp(0.0, 1.0) * mw as f64).round() as usize).min(mw);
            let cy = |f: f64| ((f.clamp(0.0, 1.0) * mh as f64).round() as usize).min(mh);
            let (a, b, c, d) = (
                cx(x0),
                cy(y0),
                cx(x1).max(cx(x0) + 1).min(mw),
                cy(y1).max(cy(y0) + 1).min(mh),
            );
            let (a, b) = (a.min(c - 1), b.min(d - 1));
            let n = ((c - a) * (d - b)) as f64;
            let s = |x: usize, y: usize| sat[y * (mw + 1) + x];
            let mut out = [0.0; 3];
            for (k, o) in out.iter_mut().enumerate() {
                *o = (s(c, d)[k] - s(a, d)[k] - s(c, b)[k] + s(a, b)[k]) / n;
            }
            out
        };
        let diffuse_light = mean(0.0, 0.0, 0.5, 1.0);
        let mut out = Vec::with_capacity(cw * ch);
        for j in 0..ch {
            for i in 0..cw {
                let (s, t) = ((i as f64 + 0.5) / cw as f64, (j as f64 + 0.5) / ch as f64);
                let px = match view {
                    CameraView::Monitor => at(s, t),
                    CameraView::Scene if s < 1.0 / 3.0 => {
                        let gain = match side {
                            Side::Left => 1.2 - 1.5 * s,
                            Side::Right => 0.6 + 1.5 * s,
                            Side::Top => 1.2 - 0.8 * t,
                            Side::Back => 0.45 + 0.3 * t,
                        };
                        let albedo = [0.7, 0.45, 0.25];
                        [0, 1, 2].map(|k| 0.5 * albedo[k] * gain * diffuse_light[k])
                    }
                    CameraView::Scene if s < 2.0 / 3.0 => {
                        // The mirror faces the back; other sides reach it at grazing angles.
                        let g = match side {
                            Side::Back => 0.9,
                            Side::Top => 0.3,
                            Side::Left => 0.1,
                            Side::Right => 0.5,
                        };
                        let m = at((s - 1.0 / 3.0) * 3.0, t * 0.5);
                        m.map(|c| g * c)
                    }
                    CameraView::Scene if t < 0.5 => {
                        // Sees only the top-left quarter of the screen.
                        let (cx, cy) = ((s - 2.0 / 3.0) * 1.2, t * 0.8);
                        let g = mean(cx - 0.1, cy - 0.1, cx + 0.1, cy + 0.1);
                        let k = match side {
                            Side::Back => 0.5,
                            Side::Top => 1.0,
                            Side::Left => 0.8,
                            Side::Right => 0.2,
                        };
                        [0.3 * k * g[0], 0.35 * k * g[1], 0.4 * k * g[2]]
                    }
                    CameraView::Scene => [0.0; 3],
                };
                out.push(px);
            }
        }
        out
    }
}

impl ToyModel {
    /// The object's image, in the units of the monitor's radiance, when the
    /// `mw x mh` monitor on `side` emits `radiance` (row-major, linear, no
    /// CRT in between): the ground truth for re-lighting.
    pub fn ground_truth(
        &self,
        side: Side,
        (mw, mh): (u32, u32),
        radiance: &[[f32; 3]],
    ) -> Vec<[f64; 3]> {
        let mon: Vec<[f64; 3]> = radiance.iter().map(|p| p.map(|c| c as f64)).collect();
        self.render(CameraView::Scene, side, (mw as usize, mh as usize), &mon)
    }
}

fn hash_request(request: &ShotRequest) -> u64 {
    let mut h = splitmix64(request.settings.shutter.index() as u64)
        ^ splitmix64(request.settings.iso as u64 + 1000)
        ^ splitmix64(request.settings.aperture.to_bits() as u64 + 7);
    h = splitmix64(h ^ matches!(request.view, CameraView::Monitor) as u64);
    if let Some(screen) = &request.screen {
        h = splitmix64(h ^ (screen.side as u64 + 11));
        for chunk in screen.picture.data.chunks(64) {
            let mut acc = 0u64;
            for (k, p) in chunk.iter().enumerate() {
                acc = acc.wrapping_mul(0x100_0000_01B3).wrapping_add(
                    ((p[0] as u64) << 16 | (p[1] as u64) << 8 | p[2] as u64) + k as u64,
                );
            }
            h = splitmix64(h ^ acc);
        }
    }
    h
}

fn gaussian(seed: u64) -> f64 {
    let a = splitmix64(seed);
    let b = splitmix64(a);
    let u1 = ((a >> 11) as f64 + 1.0) / ((1u64 << 53) as f64 + 1.0);
    let u2 = (b >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl PhotoModel for ToyModel {
    fn size(&self) -> (u32, u32) {
        self.camera
    }

    fn photograph(
        &self,
        request: &ShotRequest,
        dest_dir: &Path,
        stem: &str,
    ) -> Result<Vec<CapturedFile>, PhotoError> {
        if request.format != ImageFormat::Raw {
            return Err(PhotoError::Format {
                model: "toy",
                format: request.format,
            });
        }
        let (cw, ch) = self.camera;
        let seed = hash_request(request);
        let t = request.settings.shutter.seconds();
        let radiance = match &request.screen {
            Some(screen) => {
                let phase = (seed % 10_007) as f64 / 10_007.0;
                let mon = self.monitor_radiance(&screen.picture, t, phase);
                let size = (
                    screen.picture.width as usize,
                    screen.picture.height as usize,
                );
                self.render(request.view, screen.side, size, &mon)
            }
            None => vec![[0.0; 3]; (cw * ch) as usize],
        };
        let scale = t * request.settings.iso as f64 / 100.0
            * (8.0 / request.settings.aperture as f64).powi(2)
            * self.gain
            * self.full_well;
        let span = (WHITE_LEVEL - BLACK_LEVEL) as f64;
        let mut rgb = vec![[0u16; 3]; radiance.len()];
        for (idx, (p, px)) in radiance.iter().zip(rgb.iter_mut()).enumerate() {
            for k in 0..3 {
                let e = (p[k] * scale).max(0.0);
                let n = seed ^ (idx as u64 * 3 + k as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93);
                let noisy = e + (e + self.read_noise * self.read_noise).sqrt() * gaussian(n);
                let dn = BLACK_LEVEL as f64 + noisy / self.full_well * span;
                px[k] = dn.round().clamp(0.0, WHITE_LEVEL as f64) as u16;
            }
        }
        let cfa = camera_raw::mosaic(cw as usize, ch as usize, &rgb, camera_raw::RGGB);
        let path = dest_dir.join(format!("{stem}.dng"));
        let image = camera_raw::DngImage {
            width: 2 * cw,
            height: 2 * ch,
            cfa: camera_raw::RGGB,
            data: &cfa,
            black: [BLACK_LEVEL; 4],
            white: WHITE_LEVEL,
            exposure_time: camera_raw::Fraction::of_label(request.settings.shutter.label()),
            f_number: request.settings.aperture,
            iso: request.settings.iso.min(65535) as u16,
            make: "devices",
            model: "toy",
            // Two saturated photographs can be equal; what the camera saw
            // tells them apart.
            unique_id: Some(seed as u128),
        };
        camera_raw::write_dng(&path, &image).map_err(|e| PhotoError::Write(e.into()))?;
        Ok(vec![CapturedFile {
            path,
            format: ImageFormat::Raw,
        }])
    }

    fn bytes_per_shot(&self, _format: ImageFormat) -> u64 {
        self.camera.0 as u64 * self.camera.1 as u64 * 8 + 1024
    }
}

/// A raw photograph read back: linear values and saturation flags.
pub type RawPhoto = (Vec<[f32; 3]>, Vec<bool>);

/// Reads a raw photograph written by [`ToyModel`] through `camera_raw`:
/// linear values in units of "radiance x seconds x ISO/100 x (8/f)^2 x
/// gain", with saturated pixels flagged, as `(values, saturated)`.
pub fn read_raw(dng: &Path) -> camera_raw::Result<RawPhoto> {
    let frame = camera_raw::read_raw(dng, &hemi::Limits::default())?;
    let half = frame.half_rgb();
    let span = half.white - half.black;
    let mut values = Vec::with_capacity(half.width * half.height);
    let mut saturated = Vec::with_capacity(half.width * half.height);
    for p in half.data.chunks_exact(3) {
        saturated.push(p.iter().any(|&c| c as f32 >= half.white));
        values.push([0, 1, 2].map(|k| (p[k] as f32 - half.black) / span));
    }
    Ok((values, saturated))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::ExposureSettings;
    use crate::screen::ScreenState;
    use hemi::ShutterSpeed;
    use std::sync::Arc;

    fn shot(level: u8, shutter: &str) -> ShotRequest {
        let mut pic = Picture::black(16, 12);
        for p in &mut pic.data {
            *p = [level; 3];
        }
        ShotRequest {
            view: CameraView::Scene,
            screen: Some(ScreenState {
                side: Side::Back,
                picture: Arc::new(pic),
                generation: 1,
                aim: None,
            }),
            settings: ExposureSettings {
                shutter: ShutterSpeed::from_label(shutter).unwrap(),
                iso: 100,
                aperture: 8.0,
            },
            format: ImageFormat::Raw,
        }
    }

    #[test]
    fn deterministic_linear_and_saturating() {
        let dir = std::env::temp_dir().join(format!("toy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let m = ToyModel::default();
        m.photograph(&shot(255, "1/8"), &dir, "a").unwrap();
        m.photograph(&shot(255, "1/8"), &dir, "b").unwrap();
        assert_eq!(
            std::fs::read(dir.join("a.dng")).unwrap(),
            std::fs::read(dir.join("b.dng")).unwrap()
        );
        m.photograph(&shot(255, "1/8"), &dir, "c").unwrap();
        m.photograph(&shot(255, "4"), &dir, "d").unwrap();
        let (c, sat_c) = read_raw(&dir.join("c.dng")).unwrap();
        let (_, sat_d) = read_raw(&dir.join("d.dng")).unwrap();
        let frame = camera_raw::read_raw(&dir.join("c.dng"), &hemi::Limits::default()).unwrap();
        assert_eq!(frame.exposure_time.and_then(|t| t.seconds()), Some(0.125));
        assert!(sat_d.iter().filter(|&&s| s).count() > sat_c.iter().filter(|&&s| s).count());
        // The dark region (bottom right) reads zero light, up to noise.
        let (w, h) = (48usize, 36usize);
        let dark = c[(h - 1) * w + w - 1];
        assert!(dark[0].abs() < 0.01, "{dark:?}");
        // The mirror region sees the bright screen.
        assert!(c[(h / 2) * w + w / 2][1] > 0.05);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
