//! A camera family written apart from `hdr::synth` and the virtual lab: its
//! own responses (gamma, sRGB, S-curves, per-channel exponents, filmic toe
//! and shoulder, knee, a picture-style tone curve, Rec. 709, log), its own
//! noise (Poisson by the normal approximation plus read noise, from its own
//! random numbers), its own scenes (a sky with a sun, a night street, an
//! interior with a window) and JPEG through the `image` encoder. Nothing
//! here is shared with the code under test.

#![allow(dead_code)]
// Per-channel numerics read clearest with explicit indices.
#![allow(clippy::needless_range_loop)]

use hdr::{Exposure, Pixels, Shot};

/// The response shapes, by name.
pub const SHAPES: [&str; 10] = [
    "gamma22",
    "srgb",
    "s_curve",
    "s_per_channel",
    "gamma_per_channel",
    "filmic",
    "knee",
    "camera_tone",
    "rec709",
    "log",
];

/// Output value in [0, 1] of linear `y` in [0, 1] for channel `c`.
pub fn respond(shape: &str, c: usize, y: f64) -> f64 {
    let y = y.clamp(0.0, 1.0);
    match shape {
        "gamma22" => y.powf(1.0 / 2.2),
        "srgb" => srgb(y),
        "s_curve" => film(y, -2.5, 1.4),
        "s_per_channel" => film(y, [-2.2, -2.6, -3.0][c], [1.2, 1.45, 1.7][c]),
        "gamma_per_channel" => y.powf(1.0 / [1.8, 2.2, 2.7][c]),
        "filmic" => filmic(y, 6.0),
        "knee" => knee(y),
        "camera_tone" => {
            let v = srgb(y);
            0.6 * v + 0.4 * v * v * (3.0 - 2.0 * v)
        }
        "rec709" => {
            if y < 0.018 {
                4.5 * y
            } else {
                1.099 * y.powf(0.45) - 0.099
            }
        }
        "log" => (1.0 + 200.0 * y).ln() / 201f64.ln(),
        _ => panic!("unknown shape {shape}"),
    }
}

fn srgb(y: f64) -> f64 {
    if y <= 0.0031308 {
        12.92 * y
    } else {
        1.055 * y.powf(1.0 / 2.4) - 0.055
    }
}

/// A logistic in log2 exposure, 0 at black and 1 at full scale.
fn film(y: f64, centre: f64, width: f64) -> f64 {
    let s = |u: f64| 1.0 / (1.0 + (-(u - centre) / width).exp());
    (s(y.max(1e-12).log2()) / s(0.0)).min(1.0)
}

/// A rational filmic curve with a toe and a shoulder, 1 at full scale.
fn filmic(y: f64, exposure: f64) -> f64 {
    let f = |x: f64| x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14);
    f(exposure * y) / f(exposure)
}

/// Gamma 2.2 up to output 0.85, then a knee compressing the rest.
fn knee(y: f64) -> f64 {
    let v = y.powf(1.0 / 2.2);
    if v <= 0.85 {
        v
    } else {
        let span = 0.15;
        0.85 + span * (1.0 - (-(v - 0.85) / span * 3.0).exp()) / (1.0 - (-3f64).exp())
    }
}

/// Splitmix64: the camera's own random numbers.
pub struct Dice(u64);

impl Dice {
    pub fn new(seed: u64) -> Dice {
        Dice(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03)
    }
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

/// A smooth pseudo-random texture in about [-1, 1] (hashed lattice,
/// bilinear), `cells` per image height.
fn texture(x: usize, y: usize, h: usize, cells: f64, seed: u64) -> f64 {
    let hash = |i: i64, j: i64| {
        let mut d = Dice::new(seed ^ (i as u64).wrapping_mul(73_856_093) ^ (j as u64) << 20);
        2.0 * d.uniform() - 1.0
    };
    let (u, v) = (x as f64 / h as f64 * cells, y as f64 / h as f64 * cells);
    let (i, j) = (u.floor() as i64, v.floor() as i64);
    let (fu, fv) = (u - u.floor(), v - v.floor());
    let top = hash(i, j) * (1.0 - fu) + hash(i + 1, j) * fu;
    let bottom = hash(i, j + 1) * (1.0 - fu) + hash(i + 1, j + 1) * fu;
    top * (1.0 - fv) + bottom * fv
}

/// Scenes: linear radiance per pixel (full-scale fraction per second).
pub enum Scene {
    /// Sky, ground and a sun `sun_ratio` times the sky.
    Sun { sun_ratio: f64 },
    /// A dark street with lamps `lamp_ratio` times the background.
    Night { lamp_ratio: f64 },
    /// A dim room with a bright window and a lamp.
    Interior,
}

impl Scene {
    pub fn render(&self, w: usize, h: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut out = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let t = texture(x, y, h, 4.0, seed) + 0.5 * texture(x, y, h, 16.0, seed + 1);
                out.push(self.pixel(x as f64 / w as f64, y as f64 / h as f64, t, w, h));
            }
        }
        out
    }

    fn pixel(&self, u: f64, v: f64, t: f64, w: usize, h: usize) -> [f64; 3] {
        let aspect = w as f64 / h as f64;
        let dist = |cu: f64, cv: f64| (((u - cu) * aspect).powi(2) + (v - cv).powi(2)).sqrt();
        match *self {
            Scene::Sun { sun_ratio } => {
                let sky = 40.0 * (1.0 - 0.6 * v) * (0.3 * t).exp();
                let d = dist(0.3, 0.2);
                if d < 0.07 {
                    let s = 40.0 * sun_ratio;
                    return [s, 0.95 * s, 0.85 * s];
                }
                let glow = 300.0 * (-d / 0.05).exp();
                if v < 0.6 {
                    [0.55 * sky + glow, 0.75 * sky + glow, sky + glow]
                } else {
                    let g = 1.5 * (1.2 * t).exp();
                    [0.9 * g, 0.8 * g, 0.5 * g]
                }
            }
            Scene::Night { lamp_ratio } => {
                let base = 0.02 * (0.8 * t).exp();
                let mut rgb = [0.8 * base, 0.9 * base, 1.2 * base];
                for (k, (cu, cv)) in [(0.2, 0.4), (0.5, 0.5), (0.8, 0.35)].iter().enumerate() {
                    let d = dist(*cu, *cv);
                    let lamp = if d < 0.025 {
                        0.02 * lamp_ratio
                    } else {
                        2.0 * (-d / 0.12).exp() + 20.0 * (-d / 0.02).exp()
                    };
                    let warm = [1.0, 0.75 - 0.05 * k as f64, 0.4];
                    for c in 0..3 {
                        rgb[c] += lamp * warm[c];
                    }
                }
                rgb
            }
            Scene::Interior => {
                if (0.15..0.55).contains(&v) && (0.3..0.6).contains(&u) {
                    let o = 80.0 * (0.5 * t).exp();
                    return [0.8 * o, 0.9 * o, o];
                }
                let room = 0.4 * (0.6 * t).exp() + 6.0 * (-dist(0.8, 0.75) / 0.1).exp();
                [1.1 * room, room, 0.8 * room]
            }
        }
    }
}

/// The camera: full well and read noise (electrons), response, JPEG quality.
pub struct Camera {
    pub full_well_e: f64,
    pub read_noise_e: f64,
    pub shape: &'static str,
    pub quality: u8,
}

impl Camera {
    pub fn new(shape: &'static str) -> Camera {
        Camera {
            full_well_e: 20_000.0,
            read_noise_e: 4.0,
            shape,
            quality: 92,
        }
    }

    /// One photograph of `radiance` exposed `true_seconds`, labelled
    /// `nominal_seconds`: noise, clipping, response, 8 bits, JPEG and back.
    pub fn shoot(
        &self,
        radiance: &[[f64; 3]],
        (w, h): (usize, usize),
        true_seconds: f64,
        nominal_seconds: f64,
        seed: u64,
    ) -> Shot {
        let mut dice = Dice::new(seed);
        let mut rgb = Vec::with_capacity(3 * w * h);
        for px in radiance {
            for c in 0..3 {
                let e = (px[c] * true_seconds).min(4.0) * self.full_well_e;
                let noisy = e + (e.sqrt() * dice.normal()) + self.read_noise_e * dice.normal();
                let y = (noisy / self.full_well_e).clamp(0.0, 1.0);
                let v = respond(self.shape, c, y);
                rgb.push((255.0 * v).round().clamp(0.0, 255.0) as u8);
            }
        }
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, self.quality)
            .encode(&rgb, w as u32, h as u32, image::ExtendedColorType::Rgb8)
            .expect("encode JPEG");
        let decoded = image::load_from_memory(&jpeg)
            .expect("decode JPEG")
            .to_rgb8();
        Shot {
            path: format!("{}-{nominal_seconds}s.jpg", self.shape).into(),
            width: w,
            height: h,
            exposure: Exposure::explicit(nominal_seconds),
            pixels: Pixels::Nonlinear8(decoded.into_raw()),
        }
    }

    /// Pixels some shot saw between 4 % and 96 % of the output range in every
    /// channel (expected values) and above 3 read-noise sigmas.
    pub fn seen(&self, radiance: &[[f64; 3]], true_seconds: &[f64]) -> Vec<bool> {
        radiance
            .iter()
            .map(|px| {
                true_seconds.iter().any(|t| {
                    (0..3).all(|c| {
                        let y = (px[c] * t).min(1.0);
                        let v = respond(self.shape, c, y);
                        v > 0.04 && v < 0.96 && y * self.full_well_e > 3.0 * self.read_noise_e
                    })
                })
            })
            .collect()
    }
}

/// The bracket's nominal times: 1/2000 to 2 s in 2-stop steps (2^-11 .. 2 s).
pub fn nominal_times() -> Vec<f64> {
    (0..7).map(|k| 2f64.powi(2 * k - 11)).collect()
}

/// Median relative error after one scale per channel (the median ratio)
/// over `mask`; infinite if any value there is not a positive finite number.
pub fn median_error(merged: &[[f32; 3]], truth: &[[f64; 3]], mask: &[bool]) -> f64 {
    let mut errs = Vec::new();
    for c in 0..3 {
        let idx: Vec<usize> = (0..truth.len()).filter(|&i| mask[i]).collect();
        if idx
            .iter()
            .any(|&i| !(merged[i][c].is_finite() && merged[i][c] > 0.0))
        {
            return f64::INFINITY;
        }
        let mut ratios: Vec<f64> = idx
            .iter()
            .map(|&i| truth[i][c] / merged[i][c] as f64)
            .collect();
        ratios.sort_by(f64::total_cmp);
        let s = ratios[ratios.len() / 2];
        errs.extend(
            idx.iter()
                .map(|&i| (s * merged[i][c] as f64 / truth[i][c] - 1.0).abs()),
        );
    }
    errs.sort_by(f64::total_cmp);
    errs[errs.len() / 2]
}
