//! The side check's rule: from a few test photographs, where the monitor's
//! light comes from, judged against the rig's geometry.
//!
//! Before a side is captured the engine shows six pictures on the monitor,
//! full screen: black, white, a ramp along the screen's pixel `x` (patch
//! `u`), its mirror image, a ramp along pixel `y` (`v`) and its mirror image
//! ([`CHECK_PICTURES`]), each photographed at one speed with the camera on
//! the object. Net of black, the white image `S` says whether the monitor
//! lights the object at all. The differences `D_u = I(u) - I(1 - u)` and
//! `D_v = I(v) - I(1 - v)` say where the light goes when the bright end of
//! the screen moves along the monitor's `x` and `y` axes. Each is reduced to
//! a [`Response`] over the lit pixels (those measured in every photograph
//! whose `S` exceeds [`LIT_FRACTION`] of its 99th percentile), from the
//! per-pixel ratio `r = D / S` (in `[-1, 1]`: the gradients are fractions of
//! the white; so a few bright mirror or glass pixels weigh no more than the
//! diffuse floor):
//!
//! - `right`: the mean of `r (x - x_c) / sigma_x` (`x_c`, `sigma_x`: mean
//!   and spread of the lit pixels' columns): light moving to the camera's
//!   right brightens the right of the image;
//! - `toward`: the mean of `r`: light moving towards the camera lights more
//!   of what it sees (visible surfaces face it), and so does light moving
//!   up (the lower end of a monitor standing beside the object is near or
//!   below the table top and lights it at grazing angles, or not at all).
//!
//! The geometry predicts both for a monitor on any side: with the monitor's
//! `x_axis` or `y_axis` `a` ([`hemi::MonitorPose`]), `right = a . R` (the
//! camera's right, [`hemi::CameraPose`]) and `toward = a . T + a . Y` (`T`:
//! the horizontal direction towards the camera, `Y`: up). For the standard
//! rig: top `u` right, `v` towards; left `u` away, `v` down (less light);
//! back `u` right, `v` down; right `u` towards, `v` down. They differ for
//! every pair of sides. The agreement of the measured responses with a
//! side's prediction is the mean of the two cosines ([`SideCheck::scores`]);
//! the apparent side is the one that agrees best. The check accepts the
//! confirmed side only when it is the apparent side, agrees by at least
//! [`MIN_AGREEMENT`] and leads every other side by [`MIN_MARGIN`];
//! otherwise it refuses, naming both sides. Pixels saturated in any
//! photograph are left out. The image's vertical moment is
//! not used: where the light lands up or down the image depends on the
//! table's height, which the geometry does not know.

use crate::config::SideCheckMode;
use hemi::{Hemicube, RgbImage, Side};
use serde::Serialize;

/// A test picture's level (fraction of white) at screen position `(u, v)`
/// in `[0, 1]^2`.
pub type Level = fn(f64, f64) -> f64;

/// The test pictures, in the order photographed, each with its name.
pub const CHECK_PICTURES: [(&str, Level); 6] = [
    ("black", |_, _| 0.0),
    ("white", |_, _| 1.0),
    ("u", |u, _| u),
    ("u-inverse", |u, _| 1.0 - u),
    ("v", |_, v| v),
    ("v-inverse", |_, v| 1.0 - v),
];

/// The test pictures a side check in `mode` photographs: the light rule
/// needs only black and white, the direction rule all of them.
pub fn pictures(mode: SideCheckMode) -> &'static [(&'static str, Level)] {
    match mode {
        SideCheckMode::Light => &CHECK_PICTURES[..2],
        _ => &CHECK_PICTURES,
    }
}

/// Least agreement (mean cosine) with the confirmed side's prediction.
pub const MIN_AGREEMENT: f64 = 0.5;

/// Least lead of the confirmed side's agreement over every other side's.
pub const MIN_MARGIN: f64 = 0.2;

/// Pixels whose white image (net of black) is below this fraction of its
/// 99th percentile are not lit enough to judge.
pub const LIT_FRACTION: f64 = 0.02;

/// The image's response to moving the bright end of the screen along one
/// monitor axis, in the camera's frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Response {
    /// Across the image, to the camera's right.
    pub right: f64,
    /// Overall brightening (light moving towards the camera or up).
    pub toward: f64,
}

impl Response {
    fn as_array(&self) -> [f64; 2] {
        [self.right, self.toward]
    }

    fn cosine(&self, other: &Response) -> f64 {
        let (a, b) = (self.as_array(), other.as_array());
        let dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        let na = a.iter().map(|x| x * x).sum::<f64>().sqrt();
        let nb = b.iter().map(|x| x * x).sum::<f64>().sqrt();
        if na * nb > 0.0 {
            dot / (na * nb)
        } else {
            0.0
        }
    }
}

/// What the test photographs measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Measurement {
    /// The brightest pixel of the white image net of black.
    pub peak: f64,
    /// Pixels judged: measured in every photograph and lit.
    pub pixels: usize,
    /// Response to the `u` ramp.
    pub u: Response,
    /// Response to the `v` ramp.
    pub v: Response,
}

/// The side check's verdict.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SideCheck {
    /// The side the operator confirmed.
    pub expected: Side,
    /// The side the light appears to come from (`None` when the check
    /// judged the light alone, or when there was none).
    pub apparent: Option<Side>,
    /// Agreement of the measurement with each side's predicted response,
    /// in `[-1, 1]`, best first.
    pub scores: Vec<(Side, f64)>,
    /// What was measured (`None` when the check judged the light alone).
    pub measurement: Option<Measurement>,
    /// Why the side is refused; `None` when it is accepted.
    pub refusal: Option<String>,
}

impl SideCheck {
    /// Keeps `check` as its side's last verdict in `checks` (each side's
    /// last, in the order the sides were first checked).
    pub fn keep_latest(checks: &mut Vec<SideCheck>, check: SideCheck) {
        match checks.iter_mut().find(|c| c.expected == check.expected) {
            Some(c) => *c = check,
            None => checks.push(check),
        }
    }

    /// Whether the side is accepted.
    pub fn accepted(&self) -> bool {
        self.refusal.is_none()
    }
}

/// The response the geometry predicts for a monitor on `side`, for its `x`
/// and `y` axes: `right = a . R`, `toward = a . T + a . Y` (camera's right,
/// horizontal towards the camera, up).
pub fn predicted(cube: &Hemicube, side: Side) -> Option<(Response, Response)> {
    use glam::DVec3;
    let m = &cube.side(side)?.monitor;
    let cam = &cube.camera;
    let eye = DVec3::from_array(cam.position);
    let fwd = (DVec3::from_array(cam.look_at) - eye).normalize();
    let right = fwd.cross(DVec3::from_array(cam.up)).normalize();
    let back = -fwd - DVec3::Y * (-fwd).dot(DVec3::Y);
    let toward = if back.length() > 1e-6 {
        back.normalize()
    } else {
        // A camera looking straight down: only height counts.
        DVec3::ZERO
    };
    let along = |a: DVec3| Response {
        right: a.dot(right),
        toward: a.dot(toward) + a.dot(DVec3::Y),
    };
    Some((along(m.x_axis()), along(m.y_axis())))
}

fn luminance(p: &[f32; 3]) -> f64 {
    p[0] as f64 + p[1] as f64 + p[2] as f64
}

/// Measures the responses from the merged test photographs, in the order
/// of [`CHECK_PICTURES`]. `None` when the images differ in size.
pub fn measure(images: &[RgbImage; 6]) -> Option<Measurement> {
    let (w, h) = (images[0].width, images[0].height);
    if images.iter().any(|i| i.width != w || i.height != h) {
        return None;
    }
    // Saturated pixels say nothing of the light's change; dark ones hold
    // their clamped estimate (near zero), which the black image needs.
    let saturated = |v: f32| (hdr::RELVAR_SATURATED..hdr::RELVAR_DARK).contains(&v);
    let measured = |i: usize| {
        images.iter().all(|img| {
            img.relvar.as_deref().is_none_or(|v| !saturated(v[i]))
                && img.data[i].iter().all(|c| c.is_finite())
        })
    };
    let lum = |k: usize, i: usize| luminance(&images[k].data[i]);
    let white = |i: usize| lum(1, i) - lum(0, i);
    let keep: Vec<usize> = (0..w * h).filter(|&i| measured(i)).collect();
    let mut sorted: Vec<f64> = keep.iter().map(|&i| white(i)).collect();
    sorted.sort_by(f64::total_cmp);
    let peak = sorted.last().copied().unwrap_or(0.0).max(0.0);
    let zero = Response {
        right: 0.0,
        toward: 0.0,
    };
    let mut m = Measurement {
        peak,
        pixels: 0,
        u: zero,
        v: zero,
    };
    let Some(&p99) = sorted.get(sorted.len().saturating_sub(1) * 99 / 100) else {
        return Some(m);
    };
    if p99 <= 0.0 {
        return Some(m);
    }
    let lit: Vec<usize> = keep
        .into_iter()
        .filter(|&i| white(i) > LIT_FRACTION * p99)
        .collect();
    if lit.is_empty() {
        return Some(m);
    }
    let n = lit.len() as f64;
    let col = |i: usize| (i % w) as f64 + 0.5;
    let cx = lit.iter().map(|&i| col(i)).sum::<f64>() / n;
    // A lit area one pixel wide still has a spread: half a pixel.
    let sx = (lit.iter().map(|&i| (col(i) - cx).powi(2)).sum::<f64>() / n)
        .sqrt()
        .max(0.5);
    let along = |a: usize, b: usize| {
        let mut r = zero;
        for &i in &lit {
            // Noise can push the ratio past the bounds a gradient allows.
            let d = ((lum(a, i) - lum(b, i)) / white(i)).clamp(-1.5, 1.5);
            r.right += d * (col(i) - cx) / sx;
            r.toward += d;
        }
        r.right /= n;
        r.toward /= n;
        r
    };
    m.pixels = lit.len();
    m.u = along(2, 3);
    m.v = along(4, 5);
    Some(m)
}

/// Judges `measurement` for the confirmed side `expected` against the
/// predictions for every side of `cube`.
pub fn judge(cube: &Hemicube, expected: Side, measurement: Measurement) -> SideCheck {
    let mut scores: Vec<(Side, f64)> = cube
        .sides
        .iter()
        .filter_map(|s| {
            let (pu, pv) = predicted(cube, s.side)?;
            let score = 0.5 * (measurement.u.cosine(&pu) + measurement.v.cosine(&pv));
            Some((s.side, score))
        })
        .collect();
    scores.sort_by(|a, b| b.1.total_cmp(&a.1));
    let apparent = scores.first().map(|s| s.0);
    let mine = scores
        .iter()
        .find(|s| s.0 == expected)
        .map_or(f64::NEG_INFINITY, |s| s.1);
    let rival = scores
        .iter()
        .filter(|s| s.0 != expected)
        .map(|s| s.1)
        .fold(f64::NEG_INFINITY, f64::max);
    let refusal = if apparent != Some(expected) {
        let a = apparent.map_or("no".to_string(), |a| format!("the {a}"));
        Some(format!(
            "the light comes from {a} side, not the {expected} side (agreement with {a}: {:.2}, with {expected}: {mine:.2}): move the monitor to the {expected} side, then confirm again",
            scores.first().map_or(0.0, |s| s.1)
        ))
    } else if mine < MIN_AGREEMENT || mine - rival < MIN_MARGIN {
        Some(format!(
            "cannot tell that the light comes from the {expected} side: agreement {mine:.2} (at least {MIN_AGREEMENT} needed), lead over the next side {:.2} (at least {MIN_MARGIN}); is the monitor on the {expected} side, facing the object, and the camera on the object?",
            mine - rival
        ))
    } else {
        None
    };
    SideCheck {
        expected,
        apparent,
        scores,
        measurement: Some(measurement),
        refusal,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn predictions_differ_for_every_pair_of_sides() {
        let cube = Hemicube::default();
        for a in Side::ALL {
            for b in Side::ALL {
                if a == b {
                    continue;
                }
                let (au, av) = predicted(&cube, a).unwrap();
                let (bu, bv) = predicted(&cube, b).unwrap();
                let agree = 0.5 * (au.cosine(&bu) + av.cosine(&bv));
                assert!(agree < 1.0 - 2.0 * MIN_MARGIN, "{a} vs {b}: {agree}");
            }
        }
    }

    fn image(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> RgbImage {
        let mut img = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                img.data[y * w + x] = [f(x, y); 3];
            }
        }
        img
    }

    #[test]
    fn responses_follow_the_light_and_the_verdict_names_both_sides() {
        // A synthetic scene lit by the back monitor: the u ramp moves the
        // light to the image's right, the v ramp's bright end (down the
        // screen) lights less of the scene.
        let (w, h) = (20, 10);
        let flat = |v: f32| image(w, h, move |_, _| v);
        let ramp_x = |sign: f32| image(w, h, move |x, _| 1.0 + sign * (x as f32 - 9.5) * 0.05);
        let m = measure(&[
            flat(0.0),
            flat(2.0),
            ramp_x(1.0),
            ramp_x(-1.0),
            flat(0.8),
            flat(1.2),
        ])
        .unwrap();
        assert_eq!(m.pixels, w * h);
        assert!(m.u.right > 0.1 && m.u.toward.abs() < 1e-9, "{m:?}");
        assert!(
            (m.v.toward + 0.2).abs() < 1e-6 && m.v.right.abs() < 1e-9,
            "{m:?}"
        );
        let cube = Hemicube::default();
        let back = judge(&cube, Side::Back, m.clone());
        assert!(back.accepted(), "{back:?}");
        assert_eq!(back.apparent, Some(Side::Back));
        let left = judge(&cube, Side::Left, m);
        let why = left.refusal.unwrap();
        assert!(why.contains("back side, not the left side"), "{why}");
    }
}
