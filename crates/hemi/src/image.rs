//! Linear RGB float images, with an optional per-pixel relative variance, and
//! their OpenEXR form.
//!
//! EXR layout: channels `R`, `G`, `B` (float32, or half on request) and, when
//! present, `relvar` (float32): the relative variance `Var[L] / L^2` of the
//! pixel's luminance-like mean, or a documented bound for pixels with no
//! valid sample. String attributes carry metadata (`hemi.*` names).

use crate::error::{Error, Result};
use exr::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// A linear RGB float image in row-major order.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height` RGB triples, row-major, top row first.
    pub data: Vec<[f32; 3]>,
    /// Optional relative variance per pixel (`Var / mean^2`).
    pub relvar: Option<Vec<f32>>,
    /// String metadata written as EXR attributes.
    pub meta: BTreeMap<String, String>,
}

/// Storage precision of an EXR file's colour channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExrPrecision {
    /// 32-bit float (the default: no overflow, no loss).
    F32,
    /// 16-bit half float: values above 65504 become the largest half.
    F16,
}

/// Largest finite half-float value.
pub const HALF_MAX: f32 = 65504.0;

impl RgbImage {
    /// A black image.
    pub fn new(width: usize, height: usize) -> RgbImage {
        RgbImage {
            width,
            height,
            data: vec![[0.0; 3]; width * height],
            relvar: None,
            meta: BTreeMap::new(),
        }
    }

    /// Pixel at `(x, y)`.
    pub fn get(&self, x: usize, y: usize) -> [f32; 3] {
        self.data[y * self.width + x]
    }

    /// Mutable pixel at `(x, y)`.
    pub fn get_mut(&mut self, x: usize, y: usize) -> &mut [f32; 3] {
        &mut self.data[y * self.width + x]
    }

    /// Whether every value (colour and variance) is finite.
    pub fn all_finite(&self) -> bool {
        self.data.iter().all(|p| p.iter().all(|c| c.is_finite()))
            && self
                .relvar
                .as_ref()
                .is_none_or(|v| v.iter().all(|x| x.is_finite()))
    }

    /// Number of colour values above [`HALF_MAX`] (lost if stored as half).
    pub fn count_above_half_max(&self) -> usize {
        self.data
            .iter()
            .flatten()
            .filter(|c| c.abs() > HALF_MAX)
            .count()
    }

    /// Writes the image as OpenEXR (zip-compressed, lossless).
    ///
    /// Refuses non-finite values rather than writing them. With
    /// [`ExrPrecision::F16`] values beyond the half range are clamped to
    /// ±[`HALF_MAX`]; the caller can warn with [`RgbImage::count_above_half_max`].
    pub fn write_exr(&self, path: &Path, precision: ExrPrecision) -> Result<()> {
        if self.data.len() != self.width * self.height {
            return Err(Error::Image {
                path: path.into(),
                reason: "pixel count does not match width x height".into(),
            });
        }
        if let Some(i) = self
            .data
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(Error::Image {
                path: path.into(),
                reason: format!(
                    "refusing to write a non-finite value at pixel ({}, {})",
                    i % self.width,
                    i / self.width
                ),
            });
        }
        let channel = |k: usize| -> Vec<f32> { self.data.iter().map(|p| p[k]).collect() };
        let samples = |v: Vec<f32>| match precision {
            ExrPrecision::F32 => FlatSamples::F32(v),
            ExrPrecision::F16 => FlatSamples::F16(
                v.into_iter()
                    .map(|x| f16::from_f32(x.clamp(-HALF_MAX, HALF_MAX)))
                    .collect(),
            ),
        };
        let mut list = vec![
            AnyChannel::new("R", samples(channel(0))),
            AnyChannel::new("G", samples(channel(1))),
            AnyChannel::new("B", samples(channel(2))),
        ];
        if let Some(v) = &self.relvar {
            let v: Vec<f32> = v
                .iter()
                .map(|x| if x.is_finite() { *x } else { f32::MAX })
                .collect();
            list.push(AnyChannel::new("relvar", FlatSamples::F32(v)));
        }
        let mut attrs = LayerAttributes::default();
        for (k, v) in &self.meta {
            let key = Text::new_or_none(k.as_str());
            let value = Text::new_or_none(v.as_str());
            match (key, value) {
                (Some(key), Some(value)) => {
                    attrs.other.insert(key, AttributeValue::Text(value));
                }
                _ => {
                    return Err(Error::Image {
                        path: path.into(),
                        reason: format!("metadata `{k}` is not plain ASCII"),
                    })
                }
            }
        }
        let layer = Layer::new(
            (self.width, self.height),
            attrs,
            Encoding::SMALL_LOSSLESS,
            AnyChannels::sort(list.into()),
        );
        let tmp = path.with_extension("exr.tmp");
        Image::from_layer(layer)
            .write()
            .to_file(&tmp)
            .map_err(|e| Error::Image {
                path: path.into(),
                reason: format!("writing EXR: {e}"),
            })?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
    }

    /// Reads an EXR written by [`RgbImage::write_exr`] or any EXR with
    /// `R`, `G`, `B` channels (a single `Y` channel is read as grey).
    pub fn read_exr(path: &Path) -> Result<RgbImage> {
        let bad = |reason: String| Error::Image {
            path: path.into(),
            reason,
        };
        let image = read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_file(path)
            .map_err(|e| bad(format!("not a readable OpenEXR file: {e}")))?;
        let layer = image.layer_data;
        let (width, height) = (layer.size.width(), layer.size.height());
        let find = |name: &str| {
            layer
                .channel_data
                .list
                .iter()
                .find(|c| c.name.to_string() == name)
                .map(|c| c.sample_data.values_as_f32().collect::<Vec<f32>>())
        };
        let (r, g, b) = match (find("R"), find("G"), find("B"), find("Y")) {
            (Some(r), Some(g), Some(b), _) => (r, g, b),
            (_, _, _, Some(y)) => (y.clone(), y.clone(), y),
            _ => return Err(bad("no R, G, B (or Y) channels".into())),
        };
        let data: Vec<[f32; 3]> = (0..width * height).map(|i| [r[i], g[i], b[i]]).collect();
        if let Some(i) = data.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(bad(format!(
                "non-finite value at pixel ({}, {})",
                i % width,
                i / width
            )));
        }
        let mut meta = BTreeMap::new();
        for (k, v) in &layer.attributes.other {
            if let AttributeValue::Text(t) = v {
                meta.insert(k.to_string(), t.to_string());
            }
        }
        Ok(RgbImage {
            width,
            height,
            data,
            relvar: find("relvar"),
            meta,
        })
    }

    /// A tone-mapped 8-bit sRGB preview: scaled so that the `percentile`
    /// brightest value maps to white, then gamma-encoded. Non-finite values
    /// show as black.
    pub fn to_preview(&self, percentile: f64) -> image::RgbImage {
        let mut lum: Vec<f32> = self
            .data
            .iter()
            .map(|p| p.iter().copied().fold(0.0f32, f32::max))
            .filter(|x| x.is_finite() && *x > 0.0)
            .collect();
        let white = if lum.is_empty() {
            1.0
        } else {
            let k = ((lum.len() - 1) as f64 * percentile.clamp(0.0, 1.0)) as usize;
            *lum.select_nth_unstable_by(k, f32::total_cmp).1
        };
        let scale = if white > 0.0 { 1.0 / white } else { 1.0 };
        let encode = |c: f32| -> u8 {
            let x = if c.is_finite() {
                (c * scale).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let s = if x <= 0.0031308 {
                12.92 * x
            } else {
                1.055 * x.powf(1.0 / 2.4) - 0.055
            };
            (s * 255.0 + 0.5) as u8
        };
        image::RgbImage::from_fn(self.width as u32, self.height as u32, |x, y| {
            let p = self.get(x as usize, y as usize);
            image::Rgb([encode(p[0]), encode(p[1]), encode(p[2])])
        })
    }

    /// Writes [`RgbImage::to_preview`] at the 99th percentile as PNG.
    pub fn write_preview_png(&self, path: &Path) -> Result<()> {
        self.to_preview(0.99).save(path).map_err(|e| Error::Image {
            path: path.into(),
            reason: format!("writing PNG: {e}"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exr_roundtrip_with_variance_and_meta() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.exr");
        let mut img = RgbImage::new(5, 3);
        for (i, p) in img.data.iter_mut().enumerate() {
            *p = [i as f32, 1e6 * i as f32, 1e-7];
        }
        img.relvar = Some((0..15).map(|i| i as f32 * 0.01).collect());
        img.meta.insert("hemi.pattern".into(), "grad045".into());
        img.write_exr(&path, ExrPrecision::F32).unwrap();
        let back = RgbImage::read_exr(&path).unwrap();
        assert_eq!(back.data, img.data);
        assert_eq!(back.relvar, img.relvar);
        assert_eq!(back.meta.get("hemi.pattern").unwrap(), "grad045");
    }

    #[test]
    fn half_clamps_instead_of_overflowing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("h.exr");
        let mut img = RgbImage::new(2, 1);
        img.data = vec![[1e5, 1.0, 0.5], [70000.0, -1e9, 2.0]];
        assert_eq!(img.count_above_half_max(), 3);
        img.write_exr(&path, ExrPrecision::F16).unwrap();
        let back = RgbImage::read_exr(&path).unwrap();
        assert!(back.all_finite());
        assert_eq!(back.data[0][0], HALF_MAX);
        assert_eq!(back.data[1][1], -HALF_MAX);
    }

    #[test]
    fn refuses_nan_and_reports_corrupt_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("n.exr");
        let mut img = RgbImage::new(2, 2);
        img.data[3][1] = f32::NAN;
        let e = img
            .write_exr(&path, ExrPrecision::F32)
            .unwrap_err()
            .to_string();
        assert!(e.contains("(1, 1)"), "{e}");
        std::fs::write(&path, b"v/1\x01garbage").unwrap();
        let e = RgbImage::read_exr(&path).unwrap_err().to_string();
        assert!(e.contains("n.exr"), "{e}");
    }
}
