//! Drawing illumination patterns into monitor pictures.
//!
//! A pattern's value `P(u, v)` in `[0, 1]` is the fraction of the monitor's
//! calibrated full radiance; it is evaluated at each pixel centre of the
//! patch ([`PixelRect::uv_of_pixel`]), quantised to the nearest of 256 linear
//! steps and sent through the calibration table, which turns the linear step
//! into the drive level that gives it on this monitor.

use crate::lut::CalibrationLut;
use devices::Picture;
use hemi::{Pattern, PixelRect};

/// The linear step (0..=255) nearest to a pattern value; values outside
/// `[0, 1]` (rounding in a polynomial) are clamped.
pub fn linear_step(value: f64) -> u8 {
    if value.is_nan() {
        return 0;
    }
    (value.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Draws `pattern` over the patch `rect` of `picture`, through `lut`.
/// Pixels outside the rectangle are left as they are; a rectangle reaching
/// past the picture is clipped to it.
pub fn draw_pattern(
    picture: &mut Picture,
    rect: PixelRect,
    pattern: Pattern,
    lut: &CalibrationLut,
) {
    let x1 = rect.x1.min(picture.width);
    let y1 = rect.y1.min(picture.height);
    for y in rect.y0..y1 {
        let row = (y * picture.width) as usize;
        for x in rect.x0..x1 {
            let (u, v) = rect.uv_of_pixel(x, y);
            let step = linear_step(pattern.value(u, v));
            picture.data[row + x as usize] = lut.apply([step; 3]);
        }
    }
}

/// A `width x height` picture, black except for `pattern` over `rect`.
pub fn pattern_picture(
    width: u32,
    height: u32,
    rect: PixelRect,
    pattern: Pattern,
    lut: &CalibrationLut,
) -> Picture {
    let mut picture = Picture::black(width, height);
    draw_pattern(&mut picture, rect, pattern, lut);
    picture
}

#[cfg(test)]
mod tests {
    use super::*;
    use hemi::{PatchGrid, PatternSet};

    #[test]
    fn solid_fills_exactly_the_patch() {
        let grid = PatchGrid { nu: 4, nv: 4 };
        let rect = grid.patch_rect(5, 64, 48);
        let p = pattern_picture(64, 48, rect, Pattern::Solid, &CalibrationLut::identity());
        for y in 0..48 {
            for x in 0..64 {
                let want = if rect.contains(x, y) { 255 } else { 0 };
                assert_eq!(p.data[(y * 64 + x) as usize], [want; 3], "({x}, {y})");
            }
        }
    }

    #[test]
    fn gradient_rises_towards_its_corner_and_goes_through_the_lut() {
        let rect = PixelRect {
            x0: 0,
            y0: 0,
            x1: 100,
            y1: 100,
        };
        let g = Pattern::Gradient { angle_deg: 45 };
        let p = pattern_picture(100, 100, rect, g, &CalibrationLut::identity());
        assert!(p.data[0][0] < 2);
        assert!(p.data[99 * 100 + 99][0] > 250);
        let (u, v) = rect.uv_of_pixel(30, 70);
        assert_eq!(p.data[70 * 100 + 30][0], linear_step(g.value(u, v)));
        let mut table = [0u8; 256];
        for (i, t) in table.iter_mut().enumerate() {
            *t = 255 - i as u8;
        }
        let inv = pattern_picture(100, 100, rect, g, &CalibrationLut::from_grey(table));
        assert_eq!(inv.data[70 * 100 + 30][0], 255 - p.data[70 * 100 + 30][0]);
    }

    #[test]
    fn every_pattern_stays_inside_the_levels_and_clips() {
        let rect = PixelRect {
            x0: 10,
            y0: 10,
            x1: 40,
            y1: 40,
        };
        for set in PatternSet::ALL {
            for pattern in set.patterns() {
                let p = pattern_picture(20, 20, rect, pattern, &CalibrationLut::identity());
                assert_eq!(p.data[0], [0; 3]);
                assert_eq!(p.data.len(), 400);
            }
        }
        assert_eq!(linear_step(f64::NAN), 0);
        assert_eq!(linear_step(1.0 + 1e-12), 255);
        assert_eq!(linear_step(-1e-12), 0);
    }
}
