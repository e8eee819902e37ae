//! Linear RGB float images, with an optional per-pixel relative variance, and
//! their OpenEXR form.
//!
//! EXR layout: channels `R`, `G`, `B` (float32, or half on request) and, when
//! present, `relvar` (float32): the relative variance `Var[L] / L^2` of the
//! pixel's luminance-like mean, or a documented bound for pixels with no
//! valid sample. String attributes carry metadata (`hemi.*` names).

use crate::error::{Error, Result};
use crate::limits::Limits;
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
        let bytes = self.encode_exr(path, precision)?;
        let tmp = path.with_extension("exr.tmp");
        std::fs::write(&tmp, &bytes).map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
    }

    /// The bytes [`RgbImage::write_exr`] writes, for a writer that stores
    /// them itself (durably, see [`crate::files`]); `path` only names the
    /// file in errors.
    pub fn encode_exr(&self, path: &Path, precision: ExrPrecision) -> Result<Vec<u8>> {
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
        let mut bytes = Vec::new();
        Image::from_layer(layer)
            .write()
            .to_buffered(std::io::Cursor::new(&mut bytes))
            .map_err(|e| Error::Image {
                path: path.into(),
                reason: format!("writing EXR: {e}"),
            })?;
        // The encoder writes custom attributes in hash-map order, which
        // changes from run to run; sorting them makes equal images equal
        // files.
        sort_header_attributes(&mut bytes).map_err(|reason| Error::Image {
            path: path.into(),
            reason: format!("writing EXR: {reason}"),
        })?;
        Ok(bytes)
    }

    /// Reads an EXR written by [`RgbImage::write_exr`] or any EXR with
    /// `R`, `G`, `B` channels (a single `Y` channel is read as grey), within
    /// the [`Limits::from_env`] size limits.
    pub fn read_exr(path: &Path) -> Result<RgbImage> {
        Self::read_exr_with(path, &Limits::from_env())
    }

    /// [`RgbImage::read_exr`] with explicit limits: the headers are read
    /// and checked against `limits` before any pixel is allocated.
    pub fn read_exr_with(path: &Path, limits: &Limits) -> Result<RgbImage> {
        Self::read_exr_checked(path, limits, None)
    }

    /// Reads an image that must be `width x height` (a dataset image of
    /// the camera's size): a header claiming another size is refused before
    /// decoding, naming both sizes.
    pub fn read_exr_sized(path: &Path, width: usize, height: usize) -> Result<RgbImage> {
        Self::read_exr_checked(path, &Limits::from_env(), Some((width, height)))
    }

    fn read_exr_checked(
        path: &Path,
        limits: &Limits,
        size: Option<(usize, usize)>,
    ) -> Result<RgbImage> {
        let bad = |reason: String| Error::Image {
            path: path.into(),
            reason,
        };
        let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let meta = exr::meta::MetaData::read_from_buffered(std::io::BufReader::new(&file), false)
            .map_err(|e| bad(format!("not a readable OpenEXR file: {e}")))?;
        check_exr_headers(path, &meta, limits)?;
        if let Some((w, h)) = size {
            for header in &meta.headers {
                let (hw, hh) = (header.layer_size.width(), header.layer_size.height());
                if (hw, hh) != (w, h) {
                    return Err(bad(format!("{hw}x{hh} pixels, the camera gives {w}x{h}")));
                }
            }
        }
        std::io::Seek::rewind(&mut file).map_err(|e| Error::io(path, e))?;
        let image = read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_buffered(std::io::BufReader::new(file))
            .map_err(|e| bad(format!("not a readable OpenEXR file: {e}")))?;
        let layer = image.layer_data;
        let (width, height) = (layer.size.width(), layer.size.height());
        let find = |name: &str| -> Result<Option<Vec<f32>>> {
            let Some(c) = layer
                .channel_data
                .list
                .iter()
                .find(|c| c.name.to_string() == name)
            else {
                return Ok(None);
            };
            let values: Vec<f32> = c.sample_data.values_as_f32().collect();
            if values.len() != width * height {
                return Err(bad(format!(
                    "channel `{name}` has {} samples for {width}x{height} pixels (subsampled channels are not supported)",
                    values.len()
                )));
            }
            Ok(Some(values))
        };
        let (r, g, b) = match (find("R")?, find("G")?, find("B")?, find("Y")?) {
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
            relvar: find("relvar")?,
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

/// Refuses EXR headers whose layers claim more pixels, or more samples over
/// all channels, than `limits` allow: checked before the decoder allocates.
fn check_exr_headers(path: &Path, meta: &exr::meta::MetaData, limits: &Limits) -> Result<()> {
    let mut samples = 0u64;
    let mut pixels = 0u64;
    for header in &meta.headers {
        let (w, h) = (header.layer_size.width(), header.layer_size.height());
        limits.check_pixels(path, w as u64, h as u64)?;
        let n = w as u64 * h as u64;
        pixels = pixels.saturating_add(n);
        samples = samples.saturating_add(n.saturating_mul(header.channels.list.len() as u64));
    }
    limits.check_samples(path, pixels, samples)
}

/// Puts the attributes of a single-part EXR header in order of their
/// names, in place. The header's length does not change, so the offset
/// table after it stays valid.
fn sort_header_attributes(bytes: &mut [u8]) -> std::result::Result<(), String> {
    const MAGIC: [u8; 4] = [0x76, 0x2f, 0x31, 0x01];
    const MULTIPART: u8 = 0x10;
    if bytes.len() < 8 || bytes[..4] != MAGIC || bytes[5] & MULTIPART != 0 {
        return Err("the encoder did not write a single-part OpenEXR file".into());
    }
    let start = 8;
    let mut attributes: Vec<(usize, usize, usize)> = Vec::new();
    let mut pos = start;
    let field_end = |from: usize| -> std::result::Result<usize, String> {
        bytes[from..]
            .iter()
            .position(|&b| b == 0)
            .map(|i| from + i + 1)
            .ok_or_else(|| "unterminated header attribute".to_string())
    };
    while *bytes.get(pos).ok_or("header runs past the end")? != 0 {
        let name_end = field_end(pos)?;
        let type_end = field_end(name_end)?;
        let size_bytes: [u8; 4] = bytes
            .get(type_end..type_end + 4)
            .and_then(|b| b.try_into().ok())
            .ok_or("truncated attribute size")?;
        let size = usize::try_from(i32::from_le_bytes(size_bytes))
            .map_err(|_| "negative attribute size".to_string())?;
        let end = type_end + 4 + size;
        if end > bytes.len() {
            return Err("attribute runs past the end".into());
        }
        attributes.push((pos, name_end, end));
        pos = end;
    }
    attributes.sort_by(|a, b| bytes[a.0..a.1].cmp(&bytes[b.0..b.1]));
    let sorted: Vec<u8> = attributes
        .iter()
        .flat_map(|&(from, _, to)| bytes[from..to].iter().copied())
        .collect();
    bytes[start..pos].copy_from_slice(&sorted);
    Ok(())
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

    /// An image with enough metadata that two hash-map orders of its
    /// attributes almost never agree (1 in 8!).
    fn with_metadata() -> RgbImage {
        let mut img = RgbImage::new(4, 3);
        for (i, p) in img.data.iter_mut().enumerate() {
            *p = [i as f32, 0.5, -0.25];
        }
        img.relvar = Some(vec![0.01; 12]);
        for k in [
            "side",
            "patch",
            "pattern",
            "shots",
            "curve",
            "unit",
            "weighting",
            "exp",
        ] {
            img.meta.insert(format!("hdr.{k}"), format!("value of {k}"));
        }
        img
    }

    #[test]
    fn the_same_image_in_two_places_is_the_same_file() {
        let root = tempfile::tempdir().unwrap();
        let mut files = Vec::new();
        for name in ["one", "two", "three"] {
            let dir = root.path().join(name);
            std::fs::create_dir_all(&dir).unwrap();
            let path = dir.join("img.exr");
            with_metadata().write_exr(&path, ExrPrecision::F32).unwrap();
            files.push(std::fs::read(&path).unwrap());
            assert_eq!(RgbImage::read_exr(&path).unwrap(), with_metadata());
        }
        assert_eq!(files[0], files[1]);
        assert_eq!(files[0], files[2]);
    }

    /// Overwrites the `dataWindow` of an EXR file written by `write_exr`.
    fn set_data_window(bytes: &mut [u8], max: [i32; 2]) {
        let key = b"dataWindow\0box2i\0";
        let at = bytes
            .windows(key.len())
            .position(|w| w == key)
            .expect("dataWindow attribute")
            + key.len()
            + 4;
        bytes[at + 8..at + 12].copy_from_slice(&max[0].to_le_bytes());
        bytes[at + 12..at + 16].copy_from_slice(&max[1].to_le_bytes());
    }

    #[test]
    fn a_header_claiming_200000_squared_pixels_is_refused_before_allocation() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("env.exr");
        with_metadata().write_exr(&path, ExrPrecision::F32).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        set_data_window(&mut bytes, [199_999, 199_999]);
        std::fs::write(&path, &bytes).unwrap();
        let e = RgbImage::read_exr(&path).unwrap_err().to_string();
        assert!(
            e.contains("env.exr: header claims 200000 x 200000 pixels (4.0e10), over the limit"),
            "{e}"
        );
        let e = crate::EnvMap::load(&path).unwrap_err().to_string();
        assert!(e.contains("200000 x 200000"), "{e}");
        // Within the default limit but over a smaller one.
        set_data_window(&mut bytes, [99, 99]);
        std::fs::write(&path, &bytes).unwrap();
        let small = Limits {
            max_pixels: 1000,
            ..Limits::default()
        };
        let e = RgbImage::read_exr_with(&path, &small)
            .unwrap_err()
            .to_string();
        assert!(e.contains("100 x 100 pixels"), "{e}");
        // A dataset image is refused by its header's size before decoding.
        let e = RgbImage::read_exr_sized(&path, 4, 3)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("env.exr: 100x100 pixels, the camera gives 4x3"),
            "{e}"
        );
        set_data_window(&mut bytes, [3, 2]);
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(
            RgbImage::read_exr_sized(&path, 4, 3).unwrap(),
            with_metadata()
        );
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
