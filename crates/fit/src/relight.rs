//! Relighting: the reflectance fields of the sides under an environment map.
//!
//! The environment is put on each side's monitor pixels by
//! [`hemi::EnvMap::project_onto`] (the one definition the virtual lab's
//! ground truth uses too), then every pixel adds, over patches,
//! `r * mean(support) + rd * mean(patch)`. Means come from a summed-area
//! table in f64 built per patch with the patch's own origin, so the sums
//! stay small even with a sun 10^5 times the sky (no float cancellation).

use crate::error::{Error, Result};
use crate::field::ReflectanceField;
use crate::support::{PatchFrame, Support};
use hemi::{EnvMap, Hemicube, RgbImage};
use rayon::prelude::*;
use std::path::Path;

/// Summed-area table of one patch of a monitor picture.
#[derive(Clone, Debug)]
pub struct PatchSat {
    w: usize,
    /// `(w + 1) x (h + 1)` prefix sums, RGB.
    sums: Vec<[f64; 3]>,
}

impl PatchSat {
    /// Builds the table of the pixels of `rect` in a monitor picture `px_w` wide.
    pub fn new(picture: &[[f32; 3]], px_w: usize, rect: &hemi::PixelRect) -> PatchSat {
        let (w, h) = (rect.width() as usize, rect.height() as usize);
        let mut sums = vec![[0.0f64; 3]; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = [0.0f64; 3];
            for x in 0..w {
                let p = picture[(rect.y0 as usize + y) * px_w + rect.x0 as usize + x];
                for c in 0..3 {
                    row[c] += p[c] as f64;
                    sums[(y + 1) * (w + 1) + x + 1][c] = sums[y * (w + 1) + x + 1][c] + row[c];
                }
            }
        }
        PatchSat { w, sums }
    }

    /// Mean over a support.
    #[inline]
    pub fn mean(&self, s: &Support) -> [f64; 3] {
        let stride = self.w + 1;
        let at = |x: u16, y: u16| &self.sums[y as usize * stride + x as usize];
        let (a, b, c, d) = (
            at(s.x0, s.y0),
            at(s.x1, s.y0),
            at(s.x0, s.y1),
            at(s.x1, s.y1),
        );
        // One division per support rather than one per channel.
        let inv = 1.0 / (s.width() as f64 * s.height() as f64).max(1.0);
        std::array::from_fn(|k| ((d[k] - b[k] - c[k] + a[k]) * inv).max(0.0))
    }
}

/// Relights one or more sides' fields under `env`, turned by `rotation_rad`
/// about the vertical axis and scaled by `exposure`. Every field must have
/// the same camera size; `cube` gives each side's monitor, which must match
/// the geometry the field was fitted with.
pub fn relight(
    fields: &[ReflectanceField],
    cube: &Hemicube,
    env: &EnvMap,
    rotation_rad: f64,
    exposure: f64,
) -> Result<RgbImage> {
    let first = fields
        .first()
        .ok_or_else(|| Error::Mismatch("relight needs at least one field".into()))?;
    let (w, h) = (
        first.header.camera_width as usize,
        first.header.camera_height as usize,
    );
    if !exposure.is_finite() || exposure < 0.0 || !rotation_rad.is_finite() {
        return Err(Error::Mismatch(format!(
            "exposure {exposure} and rotation {rotation_rad} must be finite, exposure >= 0"
        )));
    }
    let mut acc = vec![[0.0f64; 3]; w * h];
    for field in fields {
        let hd = &field.header;
        if (hd.camera_width as usize, hd.camera_height as usize) != (w, h) {
            return Err(Error::Mismatch(format!(
                "field of side {} is {}x{}, another is {w}x{h}",
                hd.side.side, hd.camera_width, hd.camera_height
            )));
        }
        let setup = cube.side(hd.side.side).unwrap_or(&hd.side);
        if setup.grid != hd.side.grid
            || (setup.monitor.px_w, setup.monitor.px_h)
                != (hd.side.monitor.px_w, hd.side.monitor.px_h)
        {
            return Err(Error::Mismatch(format!(
                "side {}: the geometry has a {}x{} grid on {}x{} pixels, the field was fitted on {}x{} on {}x{}",
                hd.side.side,
                setup.grid.nu,
                setup.grid.nv,
                setup.monitor.px_w,
                setup.monitor.px_h,
                hd.side.grid.nu,
                hd.side.grid.nv,
                hd.side.monitor.px_w,
                hd.side.monitor.px_h
            )));
        }
        let picture = env.project_onto(&setup.monitor, rotation_rad, exposure);
        let sats: Vec<(PatchSat, [f64; 3])> = (0..setup.grid.n_patches())
            .into_par_iter()
            .map(|p| {
                let rect = setup.patch_rect(p);
                let sat = PatchSat::new(&picture, setup.monitor.px_w as usize, &rect);
                let whole = sat.mean(&Support::whole(PatchFrame::of(&rect)));
                (sat, whole)
            })
            .collect();
        // Camera pixels are split into bands; each band walks every patch's
        // (pixel-sorted) entries that fall in it, so bands never share output.
        let band = 4096usize;
        acc.par_chunks_mut(band).enumerate().for_each(|(bi, out)| {
            let lo = (bi * band) as u32;
            let hi = lo + out.len() as u32;
            for (entries, (sat, whole)) in field.patches.iter().zip(&sats) {
                let start = entries.partition_point(|e| e.pixel < lo);
                for e in entries[start..].iter().take_while(|e| e.pixel < hi) {
                    let m = sat.mean(&e.support);
                    let o = &mut out[(e.pixel - lo) as usize];
                    for c in 0..3 {
                        o[c] += e.r[c] as f64 * m[c] + e.rd[c] as f64 * whole[c];
                    }
                }
            }
        });
    }
    let mut img = RgbImage::new(w, h);
    for (o, a) in img.data.iter_mut().zip(&acc) {
        // Clamped into the f32 range: a finite output even for absurd exposures.
        *o = a.map(|c| {
            if c.is_finite() {
                c.clamp(0.0, f32::MAX as f64) as f32
            } else {
                0.0
            }
        });
    }
    Ok(img)
}

/// A contact sheet: the previews of several relit images side by side in a
/// grid of `columns`, each above a strip showing its environment map.
pub fn contact_sheet(items: &[(RgbImage, &EnvMap)], columns: usize) -> image::RgbImage {
    let columns = columns.clamp(1, items.len().max(1));
    let rows = items.len().div_ceil(columns).max(1);
    let (tw, th) = items
        .first()
        .map_or((1, 1), |(img, _)| (img.width as u32, img.height as u32));
    let strip = (tw / 2).max(1);
    let gap = 4u32;
    let mut sheet = image::RgbImage::from_pixel(
        columns as u32 * (tw + gap) + gap,
        rows as u32 * (th + strip + 2 * gap) + gap,
        image::Rgb([32, 32, 32]),
    );
    for (i, (img, env)) in items.iter().enumerate() {
        let (cx, cy) = ((i % columns) as u32, (i / columns) as u32);
        let x0 = gap + cx * (tw + gap);
        let y0 = gap + cy * (th + strip + 2 * gap);
        let preview = img.to_preview(0.99);
        for (x, y, p) in preview.enumerate_pixels() {
            if x < tw && y < th {
                sheet.put_pixel(x0 + x, y0 + y, *p);
            }
        }
        let mut thumb = RgbImage::new(tw as usize, strip as usize);
        for y in 0..strip as usize {
            for x in 0..tw as usize {
                let sx = x * env.width / tw as usize;
                let sy = y * env.height / strip as usize;
                thumb.data[y * tw as usize + x] = env.data[sy * env.width + sx];
            }
        }
        for (x, y, p) in thumb.to_preview(0.95).enumerate_pixels() {
            sheet.put_pixel(x0 + x, y0 + th + gap + y, *p);
        }
    }
    sheet
}

/// Writes a relit image as EXR (float32) and a tone-mapped PNG beside it
/// (same name, `.png`).
pub fn write_relit(img: &RgbImage, exr_path: &Path) -> Result<()> {
    img.write_exr(exr_path, hemi::image::ExrPrecision::F32)?;
    img.write_preview_png(&exr_path.with_extension("png"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sat_means_survive_a_sun() {
        // A 1e5 sun pixel next to a dim sky: the f64 per-patch table gives
        // the sky's mean exactly next to it.
        let (w, h) = (300usize, 200usize);
        let mut pic = vec![[1e-3f32; 3]; w * h];
        pic[100 * w + 150] = [1e5; 3];
        let rect = hemi::PixelRect {
            x0: 0,
            y0: 0,
            x1: w as u32,
            y1: h as u32,
        };
        let sat = PatchSat::new(&pic, w, &rect);
        let sky = sat.mean(&Support {
            x0: 151,
            x1: 152,
            y0: 100,
            y1: 101,
        });
        assert!((sky[0] - 1e-3).abs() < 1e-9, "{}", sky[0]);
        let with_sun = sat.mean(&Support {
            x0: 150,
            x1: 151,
            y0: 100,
            y1: 101,
        });
        assert!((with_sun[0] - 1e5).abs() < 1e-6);
        let all = sat.mean(&Support {
            x0: 0,
            x1: w as u16,
            y0: 0,
            y1: h as u16,
        });
        let want = (1e5 + 1e-3 * (w * h - 1) as f64) / (w * h) as f64;
        assert!((all[0] - want).abs() < 1e-6 * want);
    }
}
