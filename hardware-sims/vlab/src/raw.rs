//! The lab's linear raw format: a 16-bit RGB TIFF plus a JSON sidecar.
//!
//! `<stem>.tiff` holds, per pixel and channel, `black_level + signal` in
//! digital numbers (DN) of a 14-bit converter (so values lie in
//! `0..=16383`, saturated pixels at `white_level`). `<stem>.json` holds a
//! [`RawMeta`]:
//!
//! ```json
//! {"format":"vlab-raw","version":1,"width":320,"height":240,
//!  "shutter":"1/125","exposure_s":0.0078125,"iso":100,"aperture":8.0,
//!  "black_level":2048,"white_level":15800,"bits":14,"model":"..."}
//! ```
//!
//! `exposure_s` is the nominal time of the shutter label (2^k seconds in
//! 1/3 stops); the shutter's real time differs slightly, as on a camera.
//! The sensor has no colour filter mosaic: each pixel has all three
//! channels (the lab models no demosaicking).

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Value of [`RawMeta::format`].
pub const RAW_FORMAT: &str = "vlab-raw";
/// Value of [`RawMeta::version`].
pub const RAW_VERSION: u32 = 1;

/// The JSON sidecar of a raw file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawMeta {
    /// Always `"vlab-raw"`.
    pub format: String,
    /// Always 1.
    pub version: u32,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Shutter label as the camera reports it (`1/125`).
    pub shutter: String,
    /// Nominal exposure time of that label in seconds (a power of two in
    /// 1/3 stops: `1/125` is 2^-7).
    pub exposure_s: f64,
    /// ISO sensitivity.
    pub iso: u32,
    /// Aperture f-number.
    pub aperture: f64,
    /// DN of zero signal.
    pub black_level: u16,
    /// DN at and above which a pixel is saturated.
    pub white_level: u16,
    /// Converter bits (14).
    pub bits: u8,
    /// Camera model.
    pub model: String,
}

impl RawMeta {
    fn validate(&self, path: &Path) -> Result<()> {
        let bad = |reason: String| Error::file(path, reason);
        if self.format != RAW_FORMAT {
            return Err(bad(format!(
                "field `format` is `{}`, expected `{RAW_FORMAT}`",
                self.format
            )));
        }
        if self.version != RAW_VERSION {
            return Err(bad(format!(
                "field `version` is {}, only {RAW_VERSION} is known",
                self.version
            )));
        }
        if self.bits == 0 || self.bits > 16 {
            return Err(bad(format!(
                "field `bits` is {}, expected 1..=16",
                self.bits
            )));
        }
        let max = ((1u32 << self.bits) - 1) as u16;
        if !(self.black_level < self.white_level && self.white_level <= max) {
            return Err(bad(format!(
                "fields `black_level` {} and `white_level` {} must satisfy black < white <= {max}",
                self.black_level, self.white_level
            )));
        }
        if !(self.exposure_s.is_finite() && self.exposure_s > 0.0) {
            return Err(bad("field `exposure_s` must be a positive number".into()));
        }
        if hemi::ShutterSpeed::from_label(&self.shutter).is_none() {
            return Err(bad(format!(
                "field `shutter`: `{}` is not a shutter label",
                self.shutter
            )));
        }
        if self.width == 0 || self.height == 0 {
            return Err(bad("fields `width` and `height` must be positive".into()));
        }
        Ok(())
    }
}

/// The paths of a raw file's image and sidecar for `stem_path`
/// (`dir/stem` gives `dir/stem.tiff` and `dir/stem.json`).
pub fn raw_paths(stem_path: &Path) -> (PathBuf, PathBuf) {
    let s = stem_path.as_os_str().to_os_string();
    let mut tiff = s.clone();
    tiff.push(".tiff");
    let mut json = s;
    json.push(".json");
    (PathBuf::from(tiff), PathBuf::from(json))
}

/// Writes `data` (row-major RGB DN) as `<stem_path>.tiff` and `meta` as
/// `<stem_path>.json`; returns both paths.
pub fn write_raw(
    stem_path: &Path,
    meta: &RawMeta,
    data: &[[u16; 3]],
) -> Result<(PathBuf, PathBuf)> {
    let (tiff_path, json_path) = raw_paths(stem_path);
    meta.validate(&json_path)?;
    if data.len() != meta.width as usize * meta.height as usize {
        return Err(Error::Size {
            what: format!("raw data for {}", tiff_path.display()),
            got: format!("{} pixels", data.len()),
            expected: format!("{}x{}", meta.width, meta.height),
        });
    }
    let flat: Vec<u16> = data.iter().flatten().copied().collect();
    let file = std::fs::File::create(&tiff_path).map_err(|e| Error::io(&tiff_path, e))?;
    let mut enc = tiff::encoder::TiffEncoder::new(std::io::BufWriter::new(file))
        .map_err(|e| Error::file(&tiff_path, format!("writing TIFF: {e}")))?;
    enc.write_image::<tiff::encoder::colortype::RGB16>(meta.width, meta.height, &flat)
        .map_err(|e| Error::file(&tiff_path, format!("writing TIFF: {e}")))?;
    let json = serde_json::to_string_pretty(meta).expect("raw metadata serialises");
    std::fs::write(&json_path, json).map_err(|e| Error::io(&json_path, e))?;
    Ok((tiff_path, json_path))
}

/// Reads a raw file given its `.tiff`, its `.json` or its stem.
pub fn read_raw(path: &Path) -> Result<(RawMeta, Vec<[u16; 3]>)> {
    let stem = match path.extension().and_then(|e| e.to_str()) {
        Some("tiff" | "tif" | "json") => path.with_extension(""),
        _ => path.to_path_buf(),
    };
    let (tiff_path, json_path) = raw_paths(&stem);
    let text = std::fs::read_to_string(&json_path).map_err(|e| Error::io(&json_path, e))?;
    let meta: RawMeta = serde_json::from_str(&text).map_err(|e| Error::Parse {
        path: json_path.clone(),
        message: e.to_string(),
    })?;
    meta.validate(&json_path)?;
    let file = std::fs::File::open(&tiff_path).map_err(|e| Error::io(&tiff_path, e))?;
    let bad = |reason: String| Error::file(&tiff_path, reason);
    let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(file))
        .map_err(|e| bad(format!("not a readable TIFF: {e}")))?;
    let (w, h) = dec
        .dimensions()
        .map_err(|e| bad(format!("not a readable TIFF: {e}")))?;
    if (w, h) != (meta.width, meta.height) {
        return Err(bad(format!(
            "image is {w}x{h}, the sidecar says {}x{}",
            meta.width, meta.height
        )));
    }
    match dec.colortype() {
        Ok(tiff::ColorType::RGB(16)) => {}
        other => return Err(bad(format!("expected 16-bit RGB, found {other:?}"))),
    }
    let data = match dec
        .read_image()
        .map_err(|e| bad(format!("reading TIFF: {e}")))?
    {
        tiff::decoder::DecodingResult::U16(v) => v,
        _ => return Err(bad("expected 16-bit samples".into())),
    };
    if data.len() != w as usize * h as usize * 3 {
        return Err(bad("truncated image data".into()));
    }
    let max = (1u32 << meta.bits) - 1;
    if let Some(i) = data.iter().position(|&v| v as u32 > max) {
        return Err(bad(format!(
            "value {} at pixel {} exceeds {} bits",
            data[i],
            i / 3,
            meta.bits
        )));
    }
    let px = data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    Ok((meta, px))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta() -> RawMeta {
        RawMeta {
            format: RAW_FORMAT.into(),
            version: 1,
            width: 3,
            height: 2,
            shutter: "1/125".into(),
            exposure_s: 2f64.powi(-7),
            iso: 100,
            aperture: 8.0,
            black_level: 2048,
            white_level: 15800,
            bits: 14,
            model: "test".into(),
        }
    }

    #[test]
    fn roundtrip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let stem = dir.path().join("shot_0001");
        let data: Vec<[u16; 3]> = (0..6).map(|i| [2048 + i, 3000, 15800]).collect();
        let (t, j) = write_raw(&stem, &meta(), &data).unwrap();
        assert!(t.ends_with("shot_0001.tiff") && j.ends_with("shot_0001.json"));
        let (m, back) = read_raw(&t).unwrap();
        assert_eq!(m, meta());
        assert_eq!(back, data);
        let text = std::fs::read_to_string(&j).unwrap();
        assert!(text.contains("\"format\": \"vlab-raw\""));
        std::fs::write(&j, text.replace("\"bits\": 14", "\"bits\": 40")).unwrap();
        let e = read_raw(&t).unwrap_err().to_string();
        assert!(e.contains("shot_0001.json") && e.contains("bits"), "{e}");
        assert!(write_raw(&stem, &meta(), &data[..5]).is_err());
    }
}
