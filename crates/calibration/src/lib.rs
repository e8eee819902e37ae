//! Monitor calibration: the measured response of the 256 drive levels and
//! its inverse, through which every pattern is drawn.
//!
//! The camera, aimed at the monitor (its screen filling the frame), takes
//! HDR images of ramp pictures: tiles of distinct levels, arranged
//! differently for each screen place so that every level is sampled at
//! several places. Each tile's radiance, net of the all-black picture and
//! divided by the all-white picture at the same place (which removes the
//! screen's non-uniformity), gives the response `r(level)` in `[0, 1]`;
//! the mean white, net of black, is the unit of the dataset ("the monitor's
//! full calibrated white"). A pattern value `P` is drawn with the level
//! whose response is `P`, dithering between the two nearest levels where
//! the 8-bit steps are coarse.

#![deny(missing_docs)]
// Per-channel loops index several arrays at once.
#![allow(clippy::needless_range_loop)]

use devices::Picture;
use hemi::{PatchGrid, Pattern, PixelRect, RgbImage, Side};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A calibration file that cannot be written or read back.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CalibrationError {
    /// Writing or reading the file failed (the path is in the message).
    #[error(transparent)]
    File(#[from] hemi::Error),
    /// The file is not a calibration, or not a complete one.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
}

/// Monitor-view photographs from which no calibration can be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MeasureError {
    /// The white picture is not brighter than the black one anywhere.
    #[error("the white picture is not brighter than the black one on side {side} ({white_mean:?}): is the camera aimed at the monitor?")]
    NoContrast {
        /// The side.
        side: Side,
        /// Mean of white minus black per channel.
        white_mean: [f64; 3],
    },
    /// No screen-shaped bright region in the white photograph.
    #[error("the screen cannot be found in the white photograph of side {side}: is the camera aimed at the monitor?")]
    NoScreen {
        /// The side.
        side: Side,
    },
    /// A drive level no ramp picture showed where the camera sees it.
    #[error("level {level} was not sampled")]
    LevelNotSampled {
        /// The level.
        level: usize,
    },
}

/// Levels of the 8-bit input.
pub const N_LEVELS: usize = 256;

/// The measured response of one side's monitor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The side.
    pub side: Side,
    /// Response per level and channel, net of black, relative to white:
    /// non-decreasing, `0` at level 0, `1` at level 255.
    pub response: Vec<[f64; 3]>,
    /// Mean radiance of the full white picture, net of black, in the merge's
    /// units: the dataset's unit.
    pub white: [f64; 3],
    /// Screen places sampled per level.
    pub places: u32,
}

/// Tile rectangles of a ramp picture and the level shown in each.
pub fn ramp_layout(
    (mw, mh): (u32, u32),
    tiles: [u32; 2],
    places: u32,
    place: u32,
    picture: u32,
) -> Vec<(usize, PixelRect)> {
    let grid = PatchGrid {
        nu: tiles[0],
        nv: tiles[1],
    };
    let n = grid.n_patches();
    let shift = (n / places.max(1) as usize).max(1) * place as usize + place as usize;
    (0..n)
        .filter_map(|slot| {
            let level = picture as usize * n + slot;
            (level < N_LEVELS).then(|| (level, grid.patch_rect((slot + shift) % n, mw, mh)))
        })
        .collect()
}

/// The ramp picture for `place` and `picture`.
pub fn ramp_picture(
    size: (u32, u32),
    tiles: [u32; 2],
    places: u32,
    place: u32,
    picture: u32,
) -> Picture {
    let mut pic = Picture::black(size.0, size.1);
    for (level, r) in ramp_layout(size, tiles, places, place, picture) {
        for y in r.y0..r.y1 {
            for x in r.x0..r.x1 {
                pic.data[(y * size.0 + x) as usize] = [level as u8; 3];
            }
        }
    }
    pic
}

/// A picture of one grey level everywhere.
pub fn flat_picture(size: (u32, u32), level: u8) -> Picture {
    Picture {
        width: size.0,
        height: size.1,
        data: vec![[level; 3]; (size.0 * size.1) as usize],
    }
}

/// Where the screen lies in a monitor-view photograph: `[x0, x1) x [y0,
/// y1)` in continuous camera pixel coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScreenBox {
    /// Left edge.
    pub x0: f64,
    /// Right edge.
    pub x1: f64,
    /// Top edge.
    pub y0: f64,
    /// Bottom edge.
    pub y1: f64,
}

impl ScreenBox {
    /// The screen's box in `net` (white minus black luminance per camera
    /// pixel, row-major `cw x ch`): the bounding box of the pixels above half
    /// the brightest (99th percentile), each edge refined to a fraction of a
    /// pixel from the coverage of the edge pixels (a pixel half on the screen
    /// shows half the light of its inner neighbour). The operator aims the
    /// camera so that the screen nearly fills the frame, never exactly, so
    /// the screen's pixels are mapped through this box rather than the
    /// whole frame.
    pub fn locate(net: &[f64], (cw, ch): (usize, usize)) -> Option<ScreenBox> {
        let mut sorted: Vec<f64> = net.iter().copied().filter(|v| v.is_finite()).collect();
        if sorted.is_empty() {
            return None;
        }
        sorted.sort_by(f64::total_cmp);
        let top = sorted[(sorted.len() - 1) * 99 / 100];
        if top.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let half = top / 2.0;
        let (mut bx0, mut bx1, mut by0, mut by1) = (cw, 0, ch, 0);
        for j in 0..ch {
            for i in 0..cw {
                if net[j * cw + i] > half {
                    bx0 = bx0.min(i);
                    bx1 = bx1.max(i + 1);
                    by0 = by0.min(j);
                    by1 = by1.max(j + 1);
                }
            }
        }
        if bx0 >= bx1 || by0 >= by1 {
            return None;
        }
        // Mean profiles over the central half of the box, across and down.
        let (qx0, qx1) = (bx0 + (bx1 - bx0) / 4, bx1 - (bx1 - bx0) / 4);
        let (qy0, qy1) = (by0 + (by1 - by0) / 4, by1 - (by1 - by0) / 4);
        let col = |i: usize| {
            let n = (qy1 - qy0).max(1) as f64;
            (qy0..qy1.max(qy0 + 1))
                .map(|j| net[j.min(ch - 1) * cw + i])
                .sum::<f64>()
                / n
        };
        let row = |j: usize| {
            let n = (qx1 - qx0).max(1) as f64;
            (qx0..qx1.max(qx0 + 1))
                .map(|i| net[j * cw + i.min(cw - 1)])
                .sum::<f64>()
                / n
        };
        // How far inside the pixel boundary of `first` (the outermost pixel
        // above half; `inward` points into the screen) the edge lies: the
        // uncovered part of `first` less the covered part of the pixel
        // beyond it, coverage relative to the profile just inside.
        let edge = |profile: &dyn Fn(usize) -> f64, first: usize, inward: isize, len: usize| {
            let at = |k: isize| profile(k.clamp(0, len as isize - 1) as usize);
            let f = first as isize;
            let plateau = at(f + 2 * inward).max(at(f + inward)).max(at(f));
            let cover = |k: isize| {
                if (0..len as isize).contains(&k) {
                    (at(k) / plateau).clamp(0.0, 1.0)
                } else {
                    0.0
                }
            };
            (1.0 - cover(f)) - cover(f - inward)
        };
        let left = edge(&col, bx0, 1, cw);
        let right = edge(&col, bx1 - 1, -1, cw);
        let top_e = edge(&row, by0, 1, ch);
        let bottom = edge(&row, by1 - 1, -1, ch);
        let b = ScreenBox {
            x0: bx0 as f64 + left.clamp(-1.0, 1.0),
            x1: bx1 as f64 - right.clamp(-1.0, 1.0),
            y0: by0 as f64 + top_e.clamp(-1.0, 1.0),
            y1: by1 as f64 - bottom.clamp(-1.0, 1.0),
        };
        (b.x1 > b.x0 && b.y1 > b.y0).then_some(b)
    }
}

/// Camera pixels whose centres see the inner half of monitor rectangle `r`
/// when the screen lies in `screen` (at least the one nearest its centre).
fn pixels_in(
    r: &PixelRect,
    (mw, mh): (u32, u32),
    (cw, ch): (usize, usize),
    screen: &ScreenBox,
) -> Vec<usize> {
    let (qx, qy) = (r.width() as f64 / 4.0, r.height() as f64 / 4.0);
    let (x0, x1) = (r.x0 as f64 + qx, r.x1 as f64 - qx);
    let (y0, y1) = (r.y0 as f64 + qy, r.y1 as f64 - qy);
    let (sw, sh) = (screen.x1 - screen.x0, screen.y1 - screen.y0);
    let to_mon_x = |i: usize| (i as f64 + 0.5 - screen.x0) / sw * mw as f64;
    let to_mon_y = |j: usize| (j as f64 + 0.5 - screen.y0) / sh * mh as f64;
    let mut out = Vec::new();
    for j in 0..ch {
        let my = to_mon_y(j);
        if my < y0 || my >= y1 {
            continue;
        }
        for i in 0..cw {
            let mx = to_mon_x(i);
            if mx >= x0 && mx < x1 {
                out.push(j * cw + i);
            }
        }
    }
    if out.is_empty() {
        let cx = screen.x0 + (r.x0 + r.x1) as f64 / 2.0 / mw as f64 * sw;
        let cy = screen.y0 + (r.y0 + r.y1) as f64 / 2.0 / mh as f64 * sh;
        let (cx, cy) = (
            (cx.max(0.0) as usize).min(cw - 1),
            (cy.max(0.0) as usize).min(ch - 1),
        );
        out.push(cy * cw + cx);
    }
    out
}

impl Calibration {
    /// The calibration from merged monitor-view images: `black`, `white`
    /// and one per ramp `(place, picture)`.
    pub fn from_images(
        side: Side,
        monitor: (u32, u32),
        tiles: [u32; 2],
        places: u32,
        black: &RgbImage,
        white: &RgbImage,
        ramps: &[((u32, u32), RgbImage)],
    ) -> Result<Calibration, MeasureError> {
        let cam = (black.width, black.height);
        let n = cam.0 * cam.1;
        let mut white_sum = [0.0f64; 3];
        for i in 0..n {
            for k in 0..3 {
                white_sum[k] += (white.data[i][k] - black.data[i][k]) as f64;
            }
        }
        let white_mean = white_sum.map(|s| s / n as f64);
        if white_mean.iter().any(|w| !(w.is_finite() && *w > 0.0)) {
            return Err(MeasureError::NoContrast { side, white_mean });
        }
        let net: Vec<f64> = (0..n)
            .map(|i| {
                (0..3)
                    .map(|k| (white.data[i][k] - black.data[i][k]) as f64)
                    .sum()
            })
            .collect();
        let screen = ScreenBox::locate(&net, cam).ok_or(MeasureError::NoScreen { side })?;
        tracing::debug!(%side, ?screen, "screen in the calibration view");
        let mut sum = vec![[0.0f64; 3]; N_LEVELS];
        let mut count = vec![0u32; N_LEVELS];
        for ((place, picture), img) in ramps {
            for (level, rect) in ramp_layout(monitor, tiles, places, *place, *picture) {
                for i in pixels_in(&rect, monitor, cam, &screen) {
                    let mut r = [0.0; 3];
                    for k in 0..3 {
                        let net_w = (white.data[i][k] - black.data[i][k]) as f64;
                        r[k] = (img.data[i][k] - black.data[i][k]) as f64 / net_w.max(1e-12);
                    }
                    if r.iter().all(|v| v.is_finite()) {
                        for k in 0..3 {
                            sum[level][k] += r[k];
                        }
                        count[level] += 1;
                    }
                }
            }
        }
        if let Some(l) = count.iter().position(|&c| c == 0) {
            return Err(MeasureError::LevelNotSampled { level: l });
        }
        let mut response: Vec<[f64; 3]> = sum
            .iter()
            .zip(&count)
            .map(|(s, &c)| s.map(|v| v / c as f64))
            .collect();
        // Pin the ends and make the curve non-decreasing (noise in the
        // darkest levels can make it dip).
        let (lo, hi) = (response[0], response[N_LEVELS - 1]);
        for r in response.iter_mut() {
            for k in 0..3 {
                r[k] = ((r[k] - lo[k]) / (hi[k] - lo[k]).max(1e-12)).clamp(0.0, 1.0);
            }
        }
        for l in 1..N_LEVELS {
            for k in 0..3 {
                response[l][k] = response[l][k].max(response[l - 1][k]);
            }
        }
        response[N_LEVELS - 1] = [1.0; 3];
        Ok(Calibration {
            side,
            response,
            white: white_mean,
            places,
        })
    }

    /// The drive level showing fraction `target` of white on channel `k`;
    /// `threshold` in `[0, 1)` picks between the two nearest levels
    /// (0.5: nearest; an ordered-dither threshold: dithering).
    pub fn level(&self, target: f64, k: usize, threshold: f64) -> u8 {
        let t = target.clamp(0.0, 1.0);
        // First level whose response reaches the target.
        let hi = self
            .response
            .partition_point(|r| r[k] < t)
            .min(N_LEVELS - 1);
        if hi == 0 {
            return 0;
        }
        let (r0, r1) = (self.response[hi - 1][k], self.response[hi][k]);
        let frac = if r1 > r0 { (t - r0) / (r1 - r0) } else { 1.0 };
        if frac >= threshold {
            hi as u8
        } else {
            (hi - 1) as u8
        }
    }

    /// The picture showing `pattern` in patch `patch_idx`, black elsewhere.
    pub fn pattern_picture(
        &self,
        grid: &PatchGrid,
        patch_idx: usize,
        pattern: Pattern,
        size: (u32, u32),
        dither: bool,
    ) -> Picture {
        const BAYER: [[f64; 4]; 4] = [
            [0.0, 8.0, 2.0, 10.0],
            [12.0, 4.0, 14.0, 6.0],
            [3.0, 11.0, 1.0, 9.0],
            [15.0, 7.0, 13.0, 5.0],
        ];
        let mut pic = Picture::black(size.0, size.1);
        let r = grid.patch_rect(patch_idx, size.0, size.1);
        for y in r.y0..r.y1 {
            for x in r.x0..r.x1 {
                let (u, v) = r.uv_of_pixel(x, y);
                let p = pattern.value(u, v);
                let th = if dither {
                    (BAYER[(y % 4) as usize][(x % 4) as usize] + 0.5) / 16.0
                } else {
                    0.5
                };
                let px = &mut pic.data[(y * size.0 + x) as usize];
                for k in 0..3 {
                    px[k] = self.level(p, k, th);
                }
            }
        }
        pic
    }

    /// Saves as JSON (atomically).
    pub fn save(&self, path: &Path) -> Result<(), CalibrationError> {
        let json = serde_json::to_vec_pretty(self).map_err(|e| CalibrationError::Invalid {
            path: path.to_path_buf(),
            reason: format!("cannot be written as JSON: {e}"),
        })?;
        Ok(hemi::files::write_atomically(path, &json)?)
    }

    /// Loads a saved calibration.
    pub fn load(path: &Path) -> Result<Calibration, CalibrationError> {
        let invalid = |reason: String| CalibrationError::Invalid {
            path: path.to_path_buf(),
            reason,
        };
        let limit = hemi::Limits::from_env().max_text_bytes;
        let bytes = hemi::Limits::read_bounded(path, limit, "a calibration")?;
        let c: Calibration = serde_json::from_slice(&bytes).map_err(|e| invalid(e.to_string()))?;
        if c.response.len() != N_LEVELS || c.white.iter().any(|w| !(w.is_finite() && *w > 0.0)) {
            return Err(invalid("not a complete calibration".into()));
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_level_appears_at_each_place_and_inverse_roundtrips() {
        let size = (64, 48);
        for place in 0..3 {
            let mut seen = [false; N_LEVELS];
            for picture in 0..16 {
                for (l, _) in ramp_layout(size, [4, 4], 3, place, picture) {
                    seen[l] = true;
                }
            }
            assert!(seen.iter().all(|&s| s));
        }
        // Levels move between places.
        let a = ramp_layout(size, [4, 4], 3, 0, 0);
        let b = ramp_layout(size, [4, 4], 3, 1, 0);
        assert_ne!(a[0].1, b[0].1);
        let gamma = 2.3;
        let cal = Calibration {
            side: Side::Back,
            response: (0..N_LEVELS)
                .map(|l| [(l as f64 / 255.0).powf(gamma); 3])
                .collect(),
            white: [1.0; 3],
            places: 3,
        };
        for t in [0.0, 0.001, 0.2, 0.5, 0.999, 1.0] {
            let l = cal.level(t, 0, 0.5);
            let got = cal.response[l as usize][0];
            // Nearest level: within half a step of the target.
            let step = if l < 255 {
                cal.response[l as usize + 1][0] - got
            } else {
                got - cal.response[254][0]
            };
            assert!((got - t).abs() <= step.max(1e-12), "{t} -> {l} ({got})");
        }
        // Dithering averages to the target over a 4x4 cell.
        let t = 0.0004;
        let mean: f64 = (0..16)
            .map(|i| cal.response[cal.level(t, 0, (i as f64 + 0.5) / 16.0) as usize][0])
            .sum::<f64>()
            / 16.0;
        assert!((mean - t).abs() < 0.3 * t, "{mean} vs {t}");
        let pic = cal.pattern_picture(&PatchGrid { nu: 2, nv: 2 }, 3, Pattern::Solid, size, true);
        assert_eq!(pic.data[0], [0; 3]);
        assert_eq!(pic.data[(47 * 64 + 63) as usize], [255; 3]);
    }
}
