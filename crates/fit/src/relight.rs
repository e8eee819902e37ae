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
use crate::methods::Model;
use crate::smooth::{self, SmoothFrame};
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

    /// Mean over a support sheared by `shear` ([`Support::strips`]): the
    /// strips' sums over their total area.
    pub fn mean_sheared(&self, s: &Support, shear: f32) -> [f64; 3] {
        if shear == 0.0 {
            return self.mean(s);
        }
        let h = (self.sums.len() / (self.w + 1)).saturating_sub(1);
        let frame = PatchFrame {
            w: self.w as u32,
            h: h as u32,
        };
        s.strips(shear, frame).area_weighted(|st| self.mean(&st))
    }
}

/// One patch's entries laid out for relighting: struct-of-arrays, bucketed
/// by band of camera pixels, each support stored as the index of its first
/// corner in the patch's summed-area table plus its extent. 22 bytes per
/// entry (`rd` only in patches that have a diffuse + support entry) instead
/// of a 44-byte [`crate::PixelFit`] and a binary search per band.
#[derive(Clone, Debug, Default)]
struct PatchLayout {
    /// `n_bands + 1` offsets: the entries of band `b` are `band_start[b]..band_start[b + 1]`.
    band_start: Vec<u32>,
    /// Pixel minus the band's first pixel.
    offset: Vec<u16>,
    /// `y0 * (w + 1) + x0`: the support's top-left corner in the table.
    corner: Vec<u32>,
    /// Support width and height in pixels.
    extent: Vec<[u16; 2]>,
    /// Support coefficient divided by the support's area (the mean's
    /// division done once per field, not per map).
    r: Vec<[f32; 3]>,
    /// Diffuse coefficient per entry, empty when every entry's is zero.
    rd: Vec<[f32; 3]>,
    /// The smooth weights ([`crate::smooth`]), banded as the supports:
    /// `n_bands + 1` offsets, empty when the patch has none.
    smooth_start: Vec<u32>,
    /// Pixel minus the band's first pixel.
    smooth_offset: Vec<u16>,
    /// Solid reading per channel.
    smooth_r: Vec<[f32; 3]>,
    /// The weight's coefficients on `[1, u, v, u^2, uv, v^2]`.
    smooth_c: Vec<[f64; 6]>,
}

/// A side's reflectance field laid out for relighting: built once per
/// field ([`RelightLayout::new`]), reused for every environment map
/// ([`relight_layouts`]). Supports are checked against the patch frames here,
/// so relighting itself cannot index outside a table.
#[derive(Clone, Debug)]
pub struct RelightLayout {
    side: hemi::SideSetup,
    camera_width: usize,
    camera_height: usize,
    band: usize,
    patches: Vec<PatchLayout>,
}

/// Camera pixels per band: the band's output (24 bytes per pixel) and each
/// patch's entries for it stay in the first cache levels.
const BAND: usize = 16384;

impl RelightLayout {
    /// Lays out `field` (its supports must lie inside their patches and its
    /// pixels inside the camera).
    pub fn new(field: &ReflectanceField) -> Result<RelightLayout> {
        let hd = &field.header;
        let (w, h) = (hd.camera_width as usize, hd.camera_height as usize);
        let n_pixels = w * h;
        let n_bands = n_pixels.div_ceil(BAND);
        if field.patches.len() > hd.side.grid.n_patches() {
            return Err(Error::Mismatch(format!(
                "field of side {} has {} patches, its grid {}",
                hd.side.side,
                field.patches.len(),
                hd.side.grid.n_patches()
            )));
        }
        let patches = field
            .patches
            .par_iter()
            .enumerate()
            .map(|(p, entries)| {
                let frame = PatchFrame::of(&hd.side.patch_rect(p));
                let stride = frame.w + 1;
                let mut counts = vec![0u32; n_bands + 1];
                // A sheared support is laid out as one entry per strip, all
                // with the strips' common `r / area` (and `rd` on the first).
                // Strips are cut again in the second pass rather than kept
                // (72 bytes per entry).
                let mut n = 0usize;
                let smooth_frame = SmoothFrame::new(frame);
                let mut smooth_counts = vec![0u32; n_bands + 1];
                for e in entries {
                    if e.model == Model::Smooth {
                        if e.pixel as usize >= n_pixels || smooth_frame.is_none() {
                            return Err(Error::Mismatch(format!(
                                "side {} patch {p}: smooth weight at pixel {} outside the {w}x{h} camera or on a {}x{} patch (at least 3x3 needed)",
                                hd.side.side, e.pixel, frame.w, frame.h
                            )));
                        }
                        smooth_counts[e.pixel as usize / BAND + 1] += 1;
                        continue;
                    }
                    let st = e.support.strips(e.shear, frame);
                    if e.pixel as usize >= n_pixels || !e.support.is_valid(frame) || st.n == 0 {
                        return Err(Error::Mismatch(format!(
                            "side {} patch {p}: pixel {} support {} (shear {}) outside the {w}x{h} camera or the {}x{} patch",
                            hd.side.side, e.pixel, e.support, e.shear, frame.w, frame.h
                        )));
                    }
                    counts[e.pixel as usize / BAND + 1] += st.n as u32;
                    n += st.n;
                }
                for b in 0..n_bands {
                    counts[b + 1] += counts[b];
                    smooth_counts[b + 1] += smooth_counts[b];
                }
                let n_smooth = smooth_counts[n_bands] as usize;
                let has_rd = entries.iter().any(|e| e.rd != [0.0; 3]);
                let mut lay = PatchLayout {
                    band_start: counts.clone(),
                    offset: vec![0; n],
                    corner: vec![0; n],
                    extent: vec![[0; 2]; n],
                    r: vec![[0.0; 3]; n],
                    rd: if has_rd { vec![[0.0; 3]; n] } else { Vec::new() },
                    smooth_start: if n_smooth > 0 {
                        smooth_counts.clone()
                    } else {
                        Vec::new()
                    },
                    smooth_offset: vec![0; n_smooth],
                    smooth_r: vec![[0.0; 3]; n_smooth],
                    smooth_c: vec![[0.0; 6]; n_smooth],
                };
                let mut next = counts;
                let mut next_smooth = smooth_counts;
                for e in entries {
                    if e.model == Model::Smooth {
                        let band = e.pixel as usize / BAND;
                        let i = next_smooth[band] as usize;
                        next_smooth[band] += 1;
                        lay.smooth_offset[i] = (e.pixel as usize - band * BAND) as u16;
                        lay.smooth_r[i] = e.r;
                        if let Some(sf) = &smooth_frame {
                            lay.smooth_c[i] = sf.coefficients(&e.shape.map(f64::from));
                        }
                        continue;
                    }
                    let st = e.support.strips(e.shear, frame);
                    let band = e.pixel as usize / BAND;
                    let inv_area = 1.0 / st.area().max(1.0);
                    let r = e.r.map(|c| (c as f64 * inv_area) as f32);
                    for (k, s) in st.as_slice().iter().enumerate() {
                        let i = next[band] as usize;
                        next[band] += 1;
                        lay.offset[i] = (e.pixel as usize - band * BAND) as u16;
                        lay.corner[i] = s.y0 as u32 * stride + s.x0 as u32;
                        lay.extent[i] = [s.x1 - s.x0, s.y1 - s.y0];
                        lay.r[i] = r;
                        if has_rd && k == 0 {
                            lay.rd[i] = e.rd;
                        }
                    }
                }
                Ok(lay)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(RelightLayout {
            side: hd.side.clone(),
            camera_width: w,
            camera_height: h,
            band: BAND,
            patches,
        })
    }

    /// Number of laid-out entries: one per support, one per strip of a
    /// sheared support, one per smooth weight.
    pub fn n_entries(&self) -> usize {
        self.patches
            .iter()
            .map(|p| p.r.len() + p.smooth_r.len())
            .sum()
    }
}

/// [`PatchSat`] for the laid-out path: RGB padded to four lanes, so each
/// corner is one aligned 32-byte load and the four-corner sum one vector
/// operation.
struct PatchSat4 {
    stride: usize,
    sums: Vec<[f64; 4]>,
}

impl PatchSat4 {
    /// The same sums as [`PatchSat::new`], in the same order.
    fn new(picture: &[[f32; 3]], px_w: usize, rect: &hemi::PixelRect) -> PatchSat4 {
        let (w, h) = (rect.width() as usize, rect.height() as usize);
        let mut sums = vec![[0.0f64; 4]; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = [0.0f64; 4];
            let src = &picture[(rect.y0 as usize + y) * px_w + rect.x0 as usize..][..w];
            for (x, p) in src.iter().enumerate() {
                for c in 0..3 {
                    row[c] += p[c] as f64;
                }
                let above = sums[y * (w + 1) + x + 1];
                sums[(y + 1) * (w + 1) + x + 1] = std::array::from_fn(|c| above[c] + row[c]);
            }
        }
        PatchSat4 {
            stride: w + 1,
            sums,
        }
    }

    /// The sum over a support from its first corner and extent, clamped at zero.
    #[inline(always)]
    fn sum(&self, corner: u32, ext: [u16; 2]) -> [f64; 4] {
        let a = corner as usize;
        let b = a + ext[0] as usize;
        let c = a + ext[1] as usize * self.stride;
        let d = c + ext[0] as usize;
        let (a, b, c, d) = (&self.sums[a], &self.sums[b], &self.sums[c], &self.sums[d]);
        std::array::from_fn(|k| ((d[k] - b[k]) - (c[k] - a[k])).max(0.0))
    }
}

/// Relights one or more sides' fields under `env`, turned by `rotation_rad`
/// about the vertical axis and scaled by `exposure`. Every field must have
/// the same camera size; `cube` gives each side's monitor, which must match
/// the geometry the field was fitted with. For several maps, build the
/// [`RelightLayout`]s once and call [`relight_layouts`].
pub fn relight(
    fields: &[ReflectanceField],
    cube: &Hemicube,
    env: &EnvMap,
    rotation_rad: f64,
    exposure: f64,
) -> Result<RgbImage> {
    let layouts = fields
        .iter()
        .map(RelightLayout::new)
        .collect::<Result<Vec<_>>>()?;
    relight_layouts(&layouts, cube, env, rotation_rad, exposure)
}

/// Checks the arguments and a side's geometry against the cube; returns the
/// cube's set-up of that side.
fn check_side<'a>(
    cube: &'a Hemicube,
    side: &'a hemi::SideSetup,
    size: (usize, usize),
    want: (usize, usize),
) -> Result<&'a hemi::SideSetup> {
    let (w, h) = want;
    if size != want {
        return Err(Error::Mismatch(format!(
            "field of side {} is {}x{}, another is {w}x{h}",
            side.side, size.0, size.1
        )));
    }
    let setup = cube.side(side.side).unwrap_or(side);
    if setup.grid != side.grid
        || (setup.monitor.px_w, setup.monitor.px_h) != (side.monitor.px_w, side.monitor.px_h)
    {
        return Err(Error::Mismatch(format!(
            "side {}: the geometry has a {}x{} grid on {}x{} pixels, the field was fitted on {}x{} on {}x{}",
            side.side,
            setup.grid.nu,
            setup.grid.nv,
            setup.monitor.px_w,
            setup.monitor.px_h,
            side.grid.nu,
            side.grid.nv,
            side.monitor.px_w,
            side.monitor.px_h
        )));
    }
    Ok(setup)
}

fn check_args(exposure: f64, rotation_rad: f64) -> Result<()> {
    if !exposure.is_finite() || exposure < 0.0 || !rotation_rad.is_finite() {
        return Err(Error::Mismatch(format!(
            "exposure {exposure} and rotation {rotation_rad} must be finite, exposure >= 0"
        )));
    }
    Ok(())
}

/// [`EnvMap::project_onto`] row by row in parallel: the same samples
/// (`EnvMap::sample` at each pixel centre, times `exposure`).
fn project_rows(
    env: &EnvMap,
    monitor: &hemi::MonitorPose,
    rotation_rad: f64,
    exposure: f64,
) -> Vec<[f32; 3]> {
    let w = monitor.px_w as usize;
    let mut out = vec![[0.0f32; 3]; monitor.n_pixels()];
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            for (x, o) in row.iter_mut().enumerate() {
                let v = env.sample(monitor.pixel_center(x as u32, y as u32), rotation_rad);
                *o = v.map(|c| (c as f64 * exposure) as f32);
            }
        });
    out
}

/// A patch's tables for the direct path: its summed-area table, its whole
/// mean, and where the field has a smooth weight on it, the smooth algebra
/// of its frame with the picture's moments ([`smooth::picture_moments`]).
type DirectTables = (PatchSat, [f64; 3], Option<(SmoothFrame, [[f64; 3]; 6])>);

/// [`DirectTables`] of every patch of a side under `env`; `entries` are
/// the field's, per patch.
fn side_tables(
    setup: &hemi::SideSetup,
    entries: &[Vec<crate::PixelFit>],
    env: &EnvMap,
    rotation_rad: f64,
    exposure: f64,
) -> Vec<DirectTables> {
    let picture = env.project_onto(&setup.monitor, rotation_rad, exposure);
    let px_w = setup.monitor.px_w as usize;
    (0..setup.grid.n_patches())
        .into_par_iter()
        .map(|p| {
            let rect = setup.patch_rect(p);
            let frame = PatchFrame::of(&rect);
            let sat = PatchSat::new(&picture, px_w, &rect);
            let whole = sat.mean(&Support::whole(frame));
            let has_smooth = entries
                .get(p)
                .is_some_and(|es| es.iter().any(|e| e.model == Model::Smooth));
            let smooth = has_smooth
                .then(|| SmoothFrame::new(frame))
                .flatten()
                .map(|sf| (sf, smooth::picture_moments(&picture, px_w, &rect)));
            (sat, whole, smooth)
        })
        .collect()
}

fn to_image(acc: &[[f64; 3]], w: usize, h: usize) -> RgbImage {
    let mut img = RgbImage::new(w, h);
    for (o, a) in img.data.iter_mut().zip(acc) {
        // Clamped into the f32 range: a finite output even for absurd exposures.
        *o = a.map(|c| {
            if c.is_finite() {
                c.clamp(0.0, f32::MAX as f64) as f32
            } else {
                0.0
            }
        });
    }
    img
}

/// [`relight`] from fields laid out once ([`RelightLayout::new`]): the form
/// to use for several environment maps or rotations of the same fields.
/// The sums are those of [`relight_entries`], in the same order, except that
/// each support's `r / area` is rounded to f32 once (relative 1e-7).
pub fn relight_layouts(
    layouts: &[RelightLayout],
    cube: &Hemicube,
    env: &EnvMap,
    rotation_rad: f64,
    exposure: f64,
) -> Result<RgbImage> {
    let first = layouts
        .first()
        .ok_or_else(|| Error::Mismatch("relight needs at least one field".into()))?;
    let (w, h) = (first.camera_width, first.camera_height);
    check_args(exposure, rotation_rad)?;
    let mut acc = vec![[0.0f64; 3]; w * h];
    for lay in layouts {
        let setup = check_side(
            cube,
            &lay.side,
            (lay.camera_width, lay.camera_height),
            (w, h),
        )?;
        let picture = project_rows(env, &setup.monitor, rotation_rad, exposure);
        type Tables = (PatchSat4, [f64; 3], Option<[[f64; 3]; 6]>);
        let sats: Vec<Tables> = (0..setup.grid.n_patches())
            .into_par_iter()
            .map(|p| {
                let rect = setup.patch_rect(p);
                let px_w = setup.monitor.px_w as usize;
                let sat = PatchSat4::new(&picture, px_w, &rect);
                let whole = sat.sum(0, [rect.width() as u16, rect.height() as u16]);
                let inv = 1.0 / (rect.width() as f64 * rect.height() as f64).max(1.0);
                // The picture's moments only where a smooth weight needs them.
                let moments = lay
                    .patches
                    .get(p)
                    .is_some_and(|pl| !pl.smooth_r.is_empty())
                    .then(|| smooth::picture_moments(&picture, px_w, &rect));
                (sat, std::array::from_fn(|k| whole[k] * inv), moments)
            })
            .collect();
        let band = lay.band;
        acc.par_chunks_mut(band).enumerate().for_each(|(bi, out)| {
            for (pl, (sat, whole, moments)) in lay.patches.iter().zip(&sats) {
                // Moments exist exactly where the patch has smooth entries.
                if let Some(mo) = moments {
                    let range = pl.smooth_start[bi] as usize..pl.smooth_start[bi + 1] as usize;
                    for i in range {
                        let l = smooth::light(pl.smooth_r[i], &pl.smooth_c[i], mo);
                        let o = &mut out[pl.smooth_offset[i] as usize];
                        for c in 0..3 {
                            o[c] += l[c];
                        }
                    }
                }
                let range = pl.band_start[bi] as usize..pl.band_start[bi + 1] as usize;
                let (offset, corner, extent, r) = (
                    &pl.offset[range.clone()],
                    &pl.corner[range.clone()],
                    &pl.extent[range.clone()],
                    &pl.r[range.clone()],
                );
                if pl.rd.is_empty() {
                    for i in 0..offset.len() {
                        let m = sat.sum(corner[i], extent[i]);
                        let o = &mut out[offset[i] as usize];
                        for c in 0..3 {
                            o[c] += r[i][c] as f64 * m[c];
                        }
                    }
                } else {
                    let rd = &pl.rd[range];
                    for i in 0..offset.len() {
                        let m = sat.sum(corner[i], extent[i]);
                        let o = &mut out[offset[i] as usize];
                        for c in 0..3 {
                            o[c] += r[i][c] as f64 * m[c] + rd[i][c] as f64 * whole[c];
                        }
                    }
                }
            }
        });
    }
    Ok(to_image(&acc, w, h))
}

/// The direct form of [`relight`]: walks each patch's [`crate::PixelFit`]s
/// (sorted by pixel) band by band. Kept as the reference the laid-out path
/// is tested against.
pub fn relight_entries(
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
    check_args(exposure, rotation_rad)?;
    let mut acc = vec![[0.0f64; 3]; w * h];
    for field in fields {
        let hd = &field.header;
        let size = (hd.camera_width as usize, hd.camera_height as usize);
        let setup = check_side(cube, &hd.side, size, (w, h))?;
        let sats = side_tables(setup, &field.patches, env, rotation_rad, exposure);
        // Camera pixels are split into bands; each band walks every patch's
        // (pixel-sorted) entries that fall in it, so bands never share output.
        let band = 4096usize;
        acc.par_chunks_mut(band).enumerate().for_each(|(bi, out)| {
            let lo = (bi * band) as u32;
            let hi = lo + out.len() as u32;
            for (entries, (sat, whole, smooth)) in field.patches.iter().zip(&sats) {
                let start = entries.partition_point(|e| e.pixel < lo);
                for e in entries[start..].iter().take_while(|e| e.pixel < hi) {
                    let o = &mut out[(e.pixel - lo) as usize];
                    if e.model == Model::Smooth {
                        // A field read from a file has its frames checked;
                        // one built in memory on a narrow patch adds nothing.
                        if let Some((sf, moments)) = smooth {
                            let c = sf.coefficients(&e.shape.map(f64::from));
                            let l = smooth::light(e.r, &c, moments);
                            for c in 0..3 {
                                o[c] += l[c];
                            }
                        }
                        continue;
                    }
                    let m = sat.mean_sheared(&e.support, e.shear);
                    for c in 0..3 {
                        o[c] += e.r[c] as f64 * m[c] + e.rd[c] as f64 * whole[c];
                    }
                }
            }
        });
    }
    Ok(to_image(&acc, w, h))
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

    /// A field of random supports (some diffuse + support) on a 4x3 grid.
    fn random_field(w: u32, h: u32, density: f64) -> (ReflectanceField, Hemicube) {
        use crate::methods::{Model, PixelFit};
        use hemi::{PatchGrid, Side, SideSetup};
        let mut side = SideSetup::default_for(Side::Left);
        (side.monitor.px_w, side.monitor.px_h) = (97, 61);
        side.grid = PatchGrid { nu: 4, nv: 3 };
        let mut rng = crate::synth::Rng::new(7);
        let patches = (0..side.grid.n_patches())
            .map(|p| {
                let frame = PatchFrame::of(&side.patch_rect(p));
                let pixels: Vec<u32> = (0..w * h).filter(|_| rng.uniform() < density).collect();
                pixels
                    .into_iter()
                    .map(|pixel| {
                        let x0 = (rng.uniform() * (frame.w - 1) as f64) as u16;
                        let y0 = (rng.uniform() * (frame.h - 1) as f64) as u16;
                        let x1 = x0 + 1 + (rng.uniform() * (frame.w as u16 - x0 - 1) as f64) as u16;
                        let y1 = y0 + 1 + (rng.uniform() * (frame.h as u16 - y0 - 1) as f64) as u16;
                        let two = p % 3 == 1 && rng.uniform() < 0.5;
                        let support = Support { x0, y0, x1, y1 };
                        // A third of the supports sheared (up to 3 pixels
                        // per row either way).
                        let shear = if rng.uniform() < 0.3 {
                            (6.0 * rng.uniform() - 3.0) as f32
                        } else {
                            0.0
                        };
                        let shear = if support.strips(shear, frame).n > 0 {
                            shear
                        } else {
                            0.0
                        };
                        // Every fifth entry of the patches of one column a
                        // smooth weight (light falling off across the patch).
                        if p % 4 == 2 && rng.uniform() < 0.2 {
                            let (a, b, c) = (
                                0.6 * rng.uniform() - 0.3,
                                0.6 * rng.uniform() - 0.3,
                                0.6 * rng.uniform() - 0.3,
                            );
                            let shape = crate::smooth::shape_of(frame, |u, v| {
                                1.0 + a * u + b * v + c * u * v
                            });
                            return PixelFit::smooth(
                                pixel,
                                [rng.uniform() as f32, 0.5, 0.25],
                                shape,
                                frame,
                                0.0,
                            );
                        }
                        PixelFit {
                            pixel,
                            model: if two {
                                Model::DiffuseSupport
                            } else {
                                Model::Support
                            },
                            identifiable: true,
                            r: [rng.uniform() as f32, 0.5, 2.0 * rng.uniform() as f32],
                            rd: if two {
                                [0.1, rng.uniform() as f32, 0.3]
                            } else {
                                [0.0; 3]
                            },
                            support,
                            shear,
                            residual: 0.0,
                            shape: [0.0; 5],
                        }
                    })
                    .collect()
            })
            .collect();
        let header = crate::FieldHeader {
            side: side.clone(),
            camera_width: w,
            camera_height: h,
            pattern_set: hemi::PatternSet::Report9,
            method: "fast".into(),
            select: false,
            aspect_free: true,
            histogram: crate::Histogram::default(),
            source: "test".into(),
        };
        let cube = Hemicube {
            sides: vec![side],
            ..Hemicube::default()
        };
        (ReflectanceField { header, patches }, cube)
    }

    #[test]
    fn laid_out_relight_equals_the_direct_sums() {
        // Bands of both paths cut the 150x40 camera at different pixels.
        let (field, cube) = random_field(150, 40, 0.7);
        let mut env_data = vec![[0.02f32, 0.05, 0.1]; 64 * 32];
        env_data[10 * 64 + 20] = [1e5; 3];
        let env = EnvMap::new(64, 32, env_data).unwrap();
        for rot in [0.0, 1.3] {
            let a = relight_entries(std::slice::from_ref(&field), &cube, &env, rot, 2.0).unwrap();
            let b = relight(std::slice::from_ref(&field), &cube, &env, rot, 2.0).unwrap();
            let mut lit = 0;
            for (x, y) in a.data.iter().zip(&b.data) {
                for c in 0..3 {
                    assert!((x[c] - y[c]).abs() <= 1e-6 * x[c].abs(), "{x:?} vs {y:?}");
                    lit += (x[c] > 0.0) as usize;
                }
            }
            assert!(lit > 1000, "{lit}");
        }
        let layout = RelightLayout::new(&field).unwrap();
        // One laid-out entry per strip: a sheared support has several.
        let total: usize = field
            .patches
            .iter()
            .enumerate()
            .map(|(p, entries)| {
                let frame = PatchFrame::of(&field.header.side.patch_rect(p));
                entries
                    .iter()
                    .map(|e| match e.model {
                        Model::Smooth => 1,
                        _ => e.support.strips(e.shear, frame).n,
                    })
                    .sum::<usize>()
            })
            .sum();
        assert!(total > field.n_entries());
        assert_eq!(layout.n_entries(), total);
        assert!(field
            .patches
            .iter()
            .flatten()
            .any(|e| e.model == Model::Smooth));
    }

    #[test]
    fn a_smooth_entry_relights_as_its_weight_over_the_monitor_pixels() {
        let (mut field, cube) = random_field(6, 4, 0.0);
        let p = 5;
        let rect = field.header.side.patch_rect(p);
        let frame = PatchFrame::of(&rect);
        let weight = |u: f64, v: f64| 0.2 + u * u + 0.5 * v;
        let shape = crate::smooth::shape_of(frame, weight);
        field.patches[p] = vec![crate::PixelFit::smooth(
            7,
            [2.0, 1.0, 0.5],
            shape,
            frame,
            0.0,
        )];
        // A sky with a sun that lands on the patch.
        let mut env_data = vec![[0.1f32, 0.2, 0.3]; 64 * 32];
        env_data[12 * 64 + 40] = [1e4; 3];
        let env = EnvMap::new(64, 32, env_data).unwrap();
        let side = cube.side(field.header.side.side).unwrap();
        let picture = env.project_onto(&side.monitor, 0.0, 1.0);
        let (mut want, mut total) = ([0.0f64; 3], 0.0f64);
        for y in rect.y0..rect.y1 {
            for x in rect.x0..rect.x1 {
                let (u, v) = rect.uv_of_pixel(x, y);
                let q = weight(u, v);
                total += q;
                let e = picture[(y * side.monitor.px_w + x) as usize];
                for c in 0..3 {
                    want[c] += q * e[c] as f64;
                }
            }
        }
        let direct = relight_entries(std::slice::from_ref(&field), &cube, &env, 0.0, 1.0).unwrap();
        let laid = relight(std::slice::from_ref(&field), &cube, &env, 0.0, 1.0).unwrap();
        for (c, r) in [2.0, 1.0, 0.5].iter().enumerate() {
            let want = r * want[c] / total;
            for img in [&direct, &laid] {
                let got = img.data[7][c] as f64;
                assert!(
                    (got - want).abs() <= 1e-5 * want,
                    "channel {c}: {got} against {want}"
                );
            }
        }
        assert!(direct
            .data
            .iter()
            .enumerate()
            .all(|(i, p)| i == 7 || *p == [0.0; 3]));
    }

    #[test]
    fn parallel_projection_is_the_shared_definition() {
        let side = hemi::SideSetup::default_for(hemi::Side::Top);
        let data = (0..32 * 16)
            .map(|i| [i as f32, 1.0, (i % 7) as f32])
            .collect();
        let env = EnvMap::new(32, 16, data).unwrap();
        let mut monitor = side.monitor.clone();
        (monitor.px_w, monitor.px_h) = (40, 30);
        assert_eq!(
            project_rows(&env, &monitor, 0.4, 1.5),
            env.project_onto(&monitor, 0.4, 1.5)
        );
    }

    #[test]
    fn layout_rejects_supports_outside_their_patch() {
        let (mut field, _) = random_field(20, 10, 0.5);
        field.patches[1][0].support.x1 = 500;
        let err = RelightLayout::new(&field).unwrap_err().to_string();
        assert!(err.contains("patch 1"), "{err}");
    }
}
