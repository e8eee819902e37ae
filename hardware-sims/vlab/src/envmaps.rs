//! Procedural HDR environment maps (lat-long, [`hemi::EnvMap`]) for tests
//! and benchmarks: a clear sky with a sun about 10^5 times brighter than
//! the sky, a photographic studio with softboxes, and a dim interior.
//!
//! Directions follow [`hemi::envmap`]: azimuth 0 towards the back monitor
//! (`-z`), increasing towards `+x` (the right monitor).

use crate::error::{Error, Result};
use glam::DVec3;
use hemi::EnvMap;

/// Names accepted by [`by_name`].
pub const NAMES: [&str; 3] = ["sky", "studio", "interior"];

/// Ratio of the sun's radiance to the mean sky radiance in [`sky_with_sun`].
pub const SUN_TO_SKY: f64 = 1e5;

fn build(width: usize, height: usize, f: impl Fn(DVec3) -> [f64; 3]) -> Result<EnvMap> {
    if !(8..=16384).contains(&width) || !(4..=8192).contains(&height) {
        return Err(Error::invalid(
            "envmap size",
            format!("{width}x{height} is not between 8x4 and 16384x8192"),
        ));
    }
    let probe = EnvMap {
        width,
        height,
        data: Vec::new(),
    };
    let mut data = Vec::with_capacity(width * height);
    for y in 0..height {
        for x in 0..width {
            let v = f(probe.pixel_direction(x, y));
            data.push(v.map(|c| c.max(0.0) as f32));
        }
    }
    Ok(EnvMap::new(width, height, data)?)
}

fn dir(azimuth_deg: f64, elevation_deg: f64) -> DVec3 {
    let (a, e) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    DVec3::new(e.cos() * a.sin(), e.sin(), -e.cos() * a.cos())
}

/// Angular distance in degrees between unit vectors.
fn angle_deg(a: DVec3, b: DVec3) -> f64 {
    a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Clear sky with a sun at 50 degrees elevation towards the back-right,
/// sun radiance [`SUN_TO_SKY`] times the mean sky radiance (about 0.5),
/// dark ground below the horizon. The sun's disk is at least one map pixel
/// wide so it survives sampling.
pub fn sky_with_sun(width: usize, height: usize) -> Result<EnvMap> {
    let sun = dir(35.0, 50.0);
    let pixel_deg = 360.0 / width as f64;
    let sun_radius = (0.27f64).max(0.75 * pixel_deg);
    let sky_mean = 0.5;
    build(width, height, |d| {
        if angle_deg(d, sun) <= sun_radius {
            let s = sky_mean * SUN_TO_SKY;
            return [s, s * 0.95, s * 0.85];
        }
        if d.y < 0.0 {
            return [0.04, 0.035, 0.03];
        }
        // Brighter and whiter at the horizon and around the sun.
        let horizon = (1.0 - d.y).powi(3);
        let glow = (-angle_deg(d, sun) / 25.0).exp();
        let k = sky_mean * (0.6 + 0.6 * horizon + 1.5 * glow);
        [k * 0.55, k * 0.75, k * 1.2]
    })
}

/// Rectangle in azimuth/elevation degrees with a radiance.
struct Panel {
    az: [f64; 2],
    el: [f64; 2],
    radiance: [f64; 3],
}

fn panels(d: DVec3, list: &[Panel], background: impl Fn(DVec3) -> [f64; 3]) -> [f64; 3] {
    let el = d.y.clamp(-1.0, 1.0).asin().to_degrees();
    let az = d.x.atan2(-d.z).to_degrees();
    list.iter()
        .find(|p| (p.az[0]..p.az[1]).contains(&az) && (p.el[0]..p.el[1]).contains(&el))
        .map_or_else(|| background(d), |p| p.radiance)
}

/// A studio: dark grey walls, a large key softbox upper left, a strip
/// light on the right, an overhead softbox (radiance 4 to 30).
pub fn studio(width: usize, height: usize) -> Result<EnvMap> {
    let list = [
        Panel {
            az: [-70.0, -25.0],
            el: [20.0, 55.0],
            radiance: [30.0, 29.0, 27.0],
        },
        Panel {
            az: [60.0, 75.0],
            el: [-5.0, 45.0],
            radiance: [8.0, 8.5, 9.5],
        },
        Panel {
            az: [-20.0, 20.0],
            el: [70.0, 88.0],
            radiance: [4.0, 4.0, 4.0],
        },
    ];
    build(width, height, |d| {
        panels(d, &list, |d| {
            let k = if d.y < 0.0 { 0.03 } else { 0.05 + 0.03 * d.y };
            [k, k, k * 1.05]
        })
    })
}

/// A dim interior: warm walls (about 0.02), a window with daylight on the
/// left (2.0) and a small ceiling lamp (15).
pub fn interior(width: usize, height: usize) -> Result<EnvMap> {
    let lamp = dir(20.0, 75.0);
    let list = [Panel {
        az: [-110.0, -60.0],
        el: [5.0, 40.0],
        radiance: [1.7, 1.9, 2.3],
    }];
    build(width, height, |d| {
        if angle_deg(d, lamp) < (4.0f64).max(1.5 * 360.0 / width as f64) {
            return [15.0, 12.0, 8.0];
        }
        panels(d, &list, |d| {
            let k = if d.y < -0.1 {
                0.012
            } else {
                0.02 + 0.01 * d.y.max(0.0)
            };
            [k * 1.1, k, k * 0.8]
        })
    })
}

/// One of [`NAMES`] (`sky` also answers to `sky_with_sun`).
pub fn by_name(name: &str, width: usize, height: usize) -> Result<EnvMap> {
    match name {
        "sky" | "sky_with_sun" => sky_with_sun(width, height),
        "studio" => studio(width, height),
        "interior" => interior(width, height),
        _ => Err(Error::UnknownName {
            what: "environment map",
            name: name.into(),
            expected: NAMES.join(", "),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sun_is_far_brighter_than_the_sky() {
        let m = sky_with_sun(256, 128).unwrap();
        let max = m.data.iter().map(|p| p[1]).fold(0.0f32, f32::max) as f64;
        let sky: Vec<f64> = (0..m.height / 2)
            .flat_map(|y| (0..m.width).map(move |x| (x, y)))
            .map(|(x, y)| m.data[y * m.width + x][1] as f64)
            .filter(|&v| v < 100.0)
            .collect();
        let mean = sky.iter().sum::<f64>() / sky.len() as f64;
        let ratio = max / mean;
        assert!(ratio > 3e4 && ratio < 3e5, "{ratio}");
        assert!(m.data.iter().all(|p| p.iter().all(|c| c.is_finite())));
    }

    #[test]
    fn every_map_builds_and_names_resolve() {
        for name in NAMES {
            let m = by_name(name, 64, 32).unwrap();
            assert_eq!(m.data.len(), 64 * 32);
            let max = m.data.iter().flatten().fold(0.0f32, |a, &b| a.max(b));
            let min = m.data.iter().flatten().fold(f32::MAX, |a, &b| a.min(b));
            assert!(max / min.max(1e-6) > 50.0, "{name} is not HDR");
        }
        assert!(by_name("beach", 64, 32)
            .unwrap_err()
            .to_string()
            .contains("studio"));
        assert!(studio(2, 2).is_err());
        // The dim interior is dimmer on average than the studio.
        let mean =
            |m: &EnvMap| m.data.iter().map(|p| p[1] as f64).sum::<f64>() / m.data.len() as f64;
        assert!(mean(&interior(64, 32).unwrap()) < mean(&studio(64, 32).unwrap()));
    }
}
