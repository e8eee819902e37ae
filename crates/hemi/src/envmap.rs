//! Lat-long HDR environment maps and their projection onto the monitors.
//!
//! Direction convention (world frame of [`crate::geometry`]): a unit vector
//! `d = (x, y, z)` has polar angle `theta = acos(y)` from straight up and
//! azimuth `phi = atan2(x, -z)`, zero towards the back (`-z`), increasing
//! towards `+x`. Map column `i` of `W` covers `phi` in
//! `[2 pi i / W - pi, 2 pi (i + 1) / W - pi)`, row `j` of `H` covers `theta`
//! in `[pi j / H, pi (j + 1) / H)`. Rotating a map by `a` about the vertical
//! axis turns the scene's lighting by `+a` in azimuth.
//!
//! Projection onto a monitor ([`EnvMap::project_onto`]) shows on each monitor
//! pixel the environment's radiance in the direction from the object (the
//! origin) through that pixel's centre, bilinearly interpolated. The virtual
//! lab's ground truth and the fit's relighting both use this one function.

use crate::error::{Error, Result};
use crate::geometry::MonitorPose;
use crate::limits::Limits;
use glam::DVec3;
use std::path::Path;

/// An equirectangular (lat-long) environment map, linear RGB.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvMap {
    /// Width (azimuth samples).
    pub width: usize,
    /// Height (polar samples).
    pub height: usize,
    /// Row-major RGB radiance.
    pub data: Vec<[f32; 3]>,
}

impl EnvMap {
    /// Wraps pixel data; errors if sizes disagree or a value is negative or
    /// not finite.
    pub fn new(width: usize, height: usize, data: Vec<[f32; 3]>) -> Result<EnvMap> {
        if width < 2 || height < 1 || data.len() != width * height {
            return Err(Error::invalid(
                "envmap",
                format!("{} pixels do not make a {width}x{height} map", data.len()),
            ));
        }
        if let Some(i) = data
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite() && *c >= 0.0))
        {
            return Err(Error::invalid(
                "envmap",
                format!(
                    "negative or non-finite radiance at ({}, {})",
                    i % width,
                    i / width
                ),
            ));
        }
        Ok(EnvMap {
            width,
            height,
            data,
        })
    }

    /// Loads a lat-long map from OpenEXR (`.exr`) or Radiance (`.hdr`),
    /// within the [`Limits::from_env`] size limits.
    pub fn load(path: &Path) -> Result<EnvMap> {
        EnvMap::load_with(path, &Limits::from_env())
    }

    /// [`EnvMap::load`] with explicit limits, checked against the file's
    /// header before its pixels are decoded.
    pub fn load_with(path: &Path, limits: &Limits) -> Result<EnvMap> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        let bad = |reason: String| Error::Image {
            path: path.into(),
            reason,
        };
        let (w, h, data) = match ext.as_str() {
            "exr" => {
                let img = crate::image::RgbImage::read_exr_with(path, limits)?;
                (img.width, img.height, img.data)
            }
            "hdr" => read_radiance(path, limits)?,
            _ => return Err(bad("environment maps must be .exr or .hdr".into())),
        };
        EnvMap::new(w, h, data).map_err(|e| bad(e.to_string()))
    }

    /// Writes the map as EXR (float32).
    pub fn write_exr(&self, path: &Path) -> Result<()> {
        let mut img = crate::image::RgbImage::new(self.width, self.height);
        img.data.clone_from(&self.data);
        img.write_exr(path, crate::image::ExrPrecision::F32)
    }

    /// Map coordinates (continuous, in pixels) of direction `d`.
    pub fn direction_to_pixel(&self, d: DVec3) -> (f64, f64) {
        let d = d.normalize();
        let theta = d.y.clamp(-1.0, 1.0).acos();
        let phi = d.x.atan2(-d.z);
        let x = (phi / std::f64::consts::TAU + 0.5) * self.width as f64;
        let y = theta / std::f64::consts::PI * self.height as f64;
        (x, y)
    }

    /// Unit direction through the centre of map pixel `(x, y)`.
    pub fn pixel_direction(&self, x: usize, y: usize) -> DVec3 {
        let phi = ((x as f64 + 0.5) / self.width as f64 - 0.5) * std::f64::consts::TAU;
        let theta = (y as f64 + 0.5) / self.height as f64 * std::f64::consts::PI;
        DVec3::new(
            theta.sin() * phi.sin(),
            theta.cos(),
            -theta.sin() * phi.cos(),
        )
    }

    /// Solid angle of one pixel in row `y`.
    pub fn pixel_solid_angle(&self, y: usize) -> f64 {
        let t0 = y as f64 / self.height as f64 * std::f64::consts::PI;
        let t1 = (y + 1) as f64 / self.height as f64 * std::f64::consts::PI;
        (t0.cos() - t1.cos()) * std::f64::consts::TAU / self.width as f64
    }

    /// Radiance towards direction `d` (bilinear, wrapping in azimuth),
    /// with the map turned by `rotation_rad` about the vertical axis.
    pub fn sample(&self, d: DVec3, rotation_rad: f64) -> [f32; 3] {
        let (s, c) = (-rotation_rad).sin_cos();
        let d = DVec3::new(c * d.x - s * d.z, d.y, s * d.x + c * d.z);
        let (x, y) = self.direction_to_pixel(d);
        let (x, y) = (x - 0.5, (y - 0.5).clamp(0.0, (self.height - 1) as f64));
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
        let xi = |k: f64| (k.rem_euclid(self.width as f64)) as usize % self.width;
        let (xa, xb) = (xi(x0), xi(x0 + 1.0));
        let (ya, yb) = (y0 as usize, (y0 as usize + 1).min(self.height - 1));
        let p = |x: usize, y: usize| self.data[y * self.width + x];
        let mut out = [0.0f32; 3];
        for (k, o) in out.iter_mut().enumerate() {
            let top = p(xa, ya)[k] * (1.0 - fx) + p(xb, ya)[k] * fx;
            let bottom = p(xa, yb)[k] * (1.0 - fx) + p(xb, yb)[k] * fx;
            *o = top * (1.0 - fy) + bottom * fy;
        }
        out
    }

    /// The picture (linear radiance per monitor pixel, row-major) that
    /// makes `monitor` show this environment as seen from the object,
    /// scaled by `exposure`.
    pub fn project_onto(
        &self,
        monitor: &MonitorPose,
        rotation_rad: f64,
        exposure: f64,
    ) -> Vec<[f32; 3]> {
        let mut out = Vec::with_capacity(monitor.n_pixels());
        for y in 0..monitor.px_h {
            for x in 0..monitor.px_w {
                let d = monitor.pixel_center(x, y);
                let v = self.sample(d, rotation_rad);
                out.push(v.map(|c| (c as f64 * exposure) as f32));
            }
        }
        out
    }
}

/// Decodes a Radiance `.hdr` file: its header's size is checked against
/// `limits` first, and the decoder gets an allocation cap of the image's
/// own size, so a lying header cannot make it allocate more.
fn read_radiance(path: &Path, limits: &Limits) -> Result<(usize, usize, Vec<[f32; 3]>)> {
    let bad = |reason: String| Error::Image {
        path: path.into(),
        reason,
    };
    let bytes = Limits::read_bounded(path, limits.max_image_file_bytes(), "an image file")?;
    let reader = || {
        image::ImageReader::with_format(std::io::Cursor::new(&bytes[..]), image::ImageFormat::Hdr)
    };
    let (w, h) = reader()
        .into_dimensions()
        .map_err(|e| bad(format!("not a readable Radiance file: {e}")))?;
    limits.check_pixels(path, w as u64, h as u64)?;
    let mut decoder = reader();
    let mut caps = image::Limits::default();
    // Decoded as 32-bit float RGB, twice over for the conversion.
    caps.max_alloc = Some(2 * 12 * w as u64 * h as u64 + (1 << 20));
    decoder.limits(caps);
    let img = decoder
        .decode()
        .map_err(|e| bad(format!("not a readable Radiance file: {e}")))?
        .into_rgb32f();
    let (w, h) = (img.width() as usize, img.height() as usize);
    Ok((w, h, img.pixels().map(|p| p.0).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Side;

    fn gradient_map() -> EnvMap {
        let (w, h) = (64, 32);
        let data = (0..w * h)
            .map(|i| [(i % w) as f32, (i / w) as f32, 1.0])
            .collect();
        EnvMap::new(w, h, data).unwrap()
    }

    #[test]
    fn directions_roundtrip() {
        let m = gradient_map();
        for (x, y) in [(0, 0), (10, 5), (63, 31), (32, 16)] {
            let (px, py) = m.direction_to_pixel(m.pixel_direction(x, y));
            assert!((px - (x as f64 + 0.5)).abs() < 1e-9 && (py - (y as f64 + 0.5)).abs() < 1e-9);
        }
        // Back (-z) is the map's centre column; up is row 0.
        let (px, _) = m.direction_to_pixel(-DVec3::Z);
        assert!((px - 32.0).abs() < 1e-9);
        assert!(m.direction_to_pixel(DVec3::Y).1.abs() < 1e-9);
        let total: f64 = (0..m.height)
            .map(|y| m.pixel_solid_angle(y) * m.width as f64)
            .sum();
        assert!((total - 4.0 * std::f64::consts::PI).abs() < 1e-9);
    }

    #[test]
    fn rotation_turns_the_lighting() {
        // sample(d, a) is the unrotated map seen towards R(-a) d.
        let m = gradient_map();
        let d = DVec3::new(1.0, 0.2, -0.5).normalize();
        let (s, c) = (-0.3f64).sin_cos();
        let turned = DVec3::new(c * d.x - s * d.z, d.y, s * d.x + c * d.z);
        let want = m.sample(turned, 0.0);
        let got = m.sample(d, 0.3);
        assert!(
            (want[0] - got[0]).abs() < 1e-3 && (want[1] - got[1]).abs() < 1e-3,
            "{got:?} {want:?}"
        );
        assert!((m.sample(d, 0.0)[0] - got[0]).abs() > 1.0);
    }

    #[test]
    fn projection_covers_monitor_and_is_finite() {
        let m = gradient_map();
        let mon = MonitorPose::default_for(Side::Top).clone();
        let mut small = mon;
        small.px_w = 16;
        small.px_h = 12;
        let pic = m.project_onto(&small, 0.0, 2.0);
        assert_eq!(pic.len(), 16 * 12);
        assert!(pic
            .iter()
            .all(|p| p.iter().all(|c| c.is_finite()) && p[2] == 2.0));
        // Directions seen on the top monitor are near the pole: small rows.
        assert!(pic.iter().all(|p| p[1] < 2.0 * 8.0));
        assert!(EnvMap::new(2, 1, vec![[f32::NAN, 0.0, 0.0], [0.0; 3]]).is_err());
    }
}
