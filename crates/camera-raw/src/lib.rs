//! Camera raw files, one owner for reading and writing them.
//!
//! **Reading** ([`read_raw`]) goes through `rawler`, the maintained decoder
//! of dnglab: Canon CR2 and CR3, DNG, and the other formats it knows. From
//! each file it takes what the merge needs and nothing it does not: the
//! colour filter array (CFA) samples of the image area, as the sensor gave
//! them (no demosaicing, no white balance, no colour matrix), the black
//! level of each of the four positions of the 2x2 CFA cell (rawler takes it
//! from the file's tags or, where the format has one, from the sensor's
//! masked area), the white (saturation) level, and the exposure time, ISO
//! and aperture from the file's own metadata.
//!
//! **Merging input** ([`RawFrame::half_rgb`]): each 2x2 Bayer cell becomes
//! one RGB sample at half resolution (red, the mean of the two greens,
//! blue), each photosite net of its own black level. A cell channel with a
//! saturated photosite is saturated as a whole: it is flagged (set above
//! the white level), never averaged in. Half resolution is what the fit
//! needs: it works per camera pixel on all three channels at once, and a
//! cell gives each channel at one place without the interpolation a
//! demosaicer would add (whose errors are largest exactly at the sharp
//! highlights of mirrors and glass).
//!
//! **Writing** ([`write_dng`], [`encode_dng`]): a minimal, valid DNG 1.4 —
//! one uncompressed 16-bit CFA image in IFD 0 with `CFARepeatPatternDim`,
//! `CFAPattern`, per-position `BlackLevel` (`BlackLevelRepeatDim` 2x2),
//! `WhiteLevel`, `ExposureTime`, `FNumber` and `ISOSpeedRatings` — what the
//! simulated cameras write, so that the product reads their files through
//! the same decoder as a camera's. The writer is this module's own code
//! (a few TIFF entries), not rawler's, so that the decoder is checked on a
//! file it did not write; the tests also read these files with LibRaw.
//!
//! Limits: the file is read whole (bounded by
//! [`hemi::Limits::max_image_file_bytes`]); the width and height a TIFF-based
//! file's directories claim (DNG, CR2, NEF, ARW...) are checked against
//! [`hemi::Limits::max_pixels`] before the decoder allocates; only 2x2
//! RGB patterns (Bayer) are merged (X-Trans and four-colour sensors are
//! refused by name). Decoder panics are caught and reported as errors.

#![deny(missing_docs)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong with a raw file, and where.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The decoder refused the file: truncated, corrupt, or a format or
    /// camera it does not know.
    #[error("{path}: cannot decode the raw file: {reason}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's reason.
        reason: String,
    },
    /// A field of the file (a tag, the CFA, a level) is missing or unusable.
    #[error("{path}: field `{field}`: {reason}")]
    BadField {
        /// The file.
        path: PathBuf,
        /// The field's name (`BlackLevel`, `CFAPattern`, `ExposureTime`).
        field: String,
        /// Why it is refused.
        reason: String,
    },
    /// A size limit (file bytes, pixels) refused the file.
    #[error(transparent)]
    Limits(#[from] hemi::Error),
}

impl Error {
    fn decode(path: &Path, reason: impl Into<String>) -> Error {
        Error::Decode {
            path: path.into(),
            reason: reason.into(),
        }
    }

    fn field(path: &Path, field: &str, reason: impl Into<String>) -> Error {
        Error::BadField {
            path: path.into(),
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Colour of a CFA position.
pub const RED: u8 = 0;
/// Colour of a CFA position.
pub const GREEN: u8 = 1;
/// Colour of a CFA position.
pub const BLUE: u8 = 2;

/// The 2x2 pattern every simulated camera writes (Canon's order).
pub const RGGB: [u8; 4] = [RED, GREEN, GREEN, BLUE];

/// An exposure time as the file stores it, a fraction of seconds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Fraction {
    /// Numerator.
    pub num: u32,
    /// Denominator.
    pub denom: u32,
}

impl Fraction {
    /// The value in seconds (`None` for a zero denominator).
    pub fn seconds(&self) -> Option<f64> {
        (self.denom != 0).then(|| self.num as f64 / self.denom as f64)
    }

    /// How a camera writes a shutter label: `1/125` is 1/125, `0.3` is
    /// 3/10, `30` is 30/1.
    pub fn of_label(label: &str) -> Fraction {
        let label = label.trim().trim_end_matches(['"', 's']);
        let (num, denom) = if let Some((n, d)) = label.split_once('/') {
            (n.trim().parse().unwrap_or(1), d.trim().parse().unwrap_or(1))
        } else if let Some((i, f)) = label.split_once('.') {
            let denom = 10u32.pow(f.len().min(6) as u32);
            let num = i.parse::<u32>().unwrap_or(0) * denom + f.parse::<u32>().unwrap_or(0);
            (num, denom)
        } else {
            (label.parse().unwrap_or(1), 1)
        };
        Fraction { num, denom }
    }
}

/// One raw photograph as its file holds it: the CFA samples of the image
/// area and what is needed to make them linear signal.
#[derive(Clone, Debug, PartialEq)]
pub struct RawFrame {
    /// The file it was read from.
    pub path: PathBuf,
    /// The container, as detected (`DNG`, `CR2`, `CR3`, or rawler's name).
    pub format: String,
    /// Camera make, as the file says.
    pub make: String,
    /// Camera model, as the file says.
    pub model: String,
    /// Width of the image area in photosites (even).
    pub width: usize,
    /// Height of the image area in photosites (even).
    pub height: usize,
    /// Colours ([`RED`], [`GREEN`], [`BLUE`]) of the 2x2 cell at the image
    /// area's top left, in the order (0,0), (0,1), (1,0), (1,1).
    pub cfa: [u8; 4],
    /// `width * height` samples in DN, row-major, top row first.
    pub data: Vec<u16>,
    /// Black level in DN of each cell position, same order as [`Self::cfa`].
    pub black: [f32; 4],
    /// White (saturation) level in DN of each cell position.
    pub white: [f32; 4],
    /// Exposure time from the file's metadata.
    pub exposure_time: Option<Fraction>,
    /// ISO from the file's metadata.
    pub iso: Option<u32>,
    /// Aperture f-number from the file's metadata.
    pub f_number: Option<f32>,
}

/// Half-resolution linear RGB made from a [`RawFrame`]'s 2x2 cells.
#[derive(Clone, Debug, PartialEq)]
pub struct HalfRgb {
    /// Width in cells.
    pub width: usize,
    /// Height in cells.
    pub height: usize,
    /// `3 * width * height` values in DN, interleaved RGB.
    pub data: Vec<u16>,
    /// DN of no light, common to all three channels.
    pub black: f32,
    /// DN at and above which a value is saturated; saturated cells hold
    /// `u16::MAX`.
    pub white: f32,
}

impl RawFrame {
    /// Each 2x2 cell to one RGB sample: red, the mean of the two greens
    /// (rounded alternately up and down so the mean carries no bias),
    /// blue. Every photosite is moved from its own black level to one
    /// common black level (the largest of the four), so the values stay
    /// non-negative; a channel with a saturated photosite becomes
    /// `u16::MAX`, above the common white level, which is the smallest of
    /// the four positions' signal ranges above the common black.
    pub fn half_rgb(&self) -> HalfRgb {
        let (w, h) = (self.width / 2, self.height / 2);
        let common_black = self.black.iter().copied().fold(0.0f32, f32::max).round();
        let span = (0..4)
            .map(|k| self.white[k] - self.black[k])
            .fold(f32::INFINITY, f32::min);
        let white = common_black + span;
        // The offset that moves each position's black onto the common one,
        // and each position's saturation threshold.
        let offset: [f32; 4] = std::array::from_fn(|k| common_black - self.black[k]);
        let sat: [f32; 4] = self.white;
        let mut data = vec![0u16; 3 * w * h];
        let row_len = self.width;
        for (cy, out_row) in data.chunks_exact_mut(3 * w.max(1)).enumerate().take(h) {
            let top = &self.data[2 * cy * row_len..(2 * cy + 1) * row_len];
            let bottom = &self.data[(2 * cy + 1) * row_len..(2 * cy + 2) * row_len];
            for cx in 0..w {
                let site = [
                    top[2 * cx],
                    top[2 * cx + 1],
                    bottom[2 * cx],
                    bottom[2 * cx + 1],
                ];
                let mut sum = [0.0f32; 3];
                let mut count = [0u8; 3];
                let mut saturated = [false; 3];
                for k in 0..4 {
                    let c = self.cfa[k] as usize;
                    let v = site[k] as f32;
                    saturated[c] |= v >= sat[k];
                    sum[c] += v + offset[k];
                    count[c] += 1;
                }
                for c in 0..3 {
                    out_row[3 * cx + c] = if saturated[c] {
                        u16::MAX
                    } else if count[c] == 2 {
                        // Alternate the rounding of odd sums by cell parity.
                        let half = sum[c] / 2.0;
                        let v = if (cx + cy) % 2 == 0 {
                            half.floor()
                        } else {
                            half.ceil()
                        };
                        v.clamp(0.0, (u16::MAX - 1) as f32) as u16
                    } else {
                        sum[c].round().clamp(0.0, (u16::MAX - 1) as f32) as u16
                    };
                }
            }
        }
        HalfRgb {
            width: w,
            height: h,
            data,
            black: common_black,
            white,
        }
    }
}

/// Reads a raw file: bounded by `limits`, then decoded by rawler.
pub fn read_raw(path: &Path, limits: &hemi::Limits) -> Result<RawFrame> {
    let bytes = hemi::Limits::read_bounded(path, limits.max_image_file_bytes(), "a raw file")?;
    decode_raw(path, bytes, limits)
}

/// What the first bytes say the container is.
pub fn detect_format(bytes: &[u8]) -> Option<&'static str> {
    let tiff = bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*");
    if tiff && bytes.get(8..10) == Some(b"CR") {
        Some("CR2")
    } else if tiff {
        // DNG, or another TIFF-based raw (NEF, ARW, PEF...): rawler tells.
        Some("TIFF")
    } else if bytes.get(4..8) == Some(b"ftyp") && bytes.get(8..11) == Some(b"crx") {
        Some("CR3")
    } else if bytes.starts_with(b"FUJIFILM") {
        Some("RAF")
    } else {
        None
    }
}

/// Whether `bytes` look like a camera raw rather than an ordinary image:
/// CR2, CR3 or RAF by their signatures, a TIFF by a `DNGVersion` tag or a
/// colour filter array image in one of its directories (NEF, ARW, PEF...).
/// A plain 16-bit TIFF is not a raw.
pub fn is_raw(bytes: &[u8]) -> bool {
    match detect_format(bytes) {
        Some("TIFF") => {
            let layout = tiff_layout(bytes);
            layout.is_dng || layout.has_cfa
        }
        Some(_) => true,
        None => false,
    }
}

/// Decodes a raw file held in memory (`path` names it in errors).
pub fn decode_raw(path: &Path, bytes: Vec<u8>, limits: &hemi::Limits) -> Result<RawFrame> {
    if bytes.len() < 16 {
        return Err(Error::decode(path, "file is empty or truncated"));
    }
    let mut format = detect_format(&bytes)
        .ok_or_else(|| {
            Error::decode(
                path,
                "not a raw format this reader knows (first bytes are neither TIFF, CR3 nor RAF)",
            )
        })?
        .to_string();
    if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        let layout = tiff_layout(&bytes);
        if layout.is_dng {
            format = "DNG".into();
        }
        if layout.too_many_directories {
            return Err(Error::decode(
                path,
                format!("more than {MAX_DIRECTORIES} TIFF directories; not a camera raw"),
            ));
        }
        if let Some((tag, claimed)) = layout.oversized {
            return Err(Error::field(
                path,
                &format!("TIFF tag {tag}"),
                format!(
                    "its values would take {claimed} bytes, more than the file's {}",
                    bytes.len()
                ),
            ));
        }
        for (w, h) in layout.sizes {
            limits.check_pixels(path, w, h)?;
        }
    }
    let source = rawler::rawsource::RawSource::new_from_shared_vec(Arc::new(bytes)).with_path(path);
    let params = rawler::decoders::RawDecodeParams::default();
    // rawler catches its decoders' panics in `decode`, not in the metadata
    // path; both run under one guard here.
    let decoded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let image = rawler::decode(&source, &params)?;
        let meta = rawler::get_decoder(&source)?.raw_metadata(&source, &params)?;
        Ok::<_, rawler::RawlerError>((image, meta))
    }));
    let (image, meta) = match decoded {
        Ok(Ok(v)) => v,
        Ok(Err(e)) => return Err(Error::decode(path, e.to_string())),
        Err(_) => return Err(Error::decode(path, "the decoder failed (caught a panic)")),
    };
    if format == "TIFF" {
        format = image.camera.mode.to_uppercase();
    }
    frame_of(path, format, image, meta.exif)
}

/// Refuses a cell that is no Bayer cell (one red, two greens, one blue) or
/// whose black and white levels leave no signal range.
fn check_cell(
    path: &Path,
    cfa_name: &str,
    colours: &[u8; 4],
    black: &[f32; 4],
    white: &[f32; 4],
) -> Result<()> {
    let mut counts = [0; 3];
    for &c in colours {
        counts[c as usize] += 1;
    }
    if counts != [1, 2, 1] {
        return Err(Error::field(
            path,
            "CFAPattern",
            format!(
                "`{}` is not a Bayer pattern (one red, two greens, one blue)",
                cfa_name
            ),
        ));
    }
    for k in 0..4 {
        if !(black[k].is_finite()
            && white[k].is_finite()
            && black[k] >= 0.0
            && white[k] > black[k] + 1.0)
        {
            return Err(Error::field(
                path,
                "BlackLevel/WhiteLevel",
                format!(
                    "black {} and white {} leave no signal range",
                    black[k], white[k]
                ),
            ));
        }
    }
    Ok(())
}

/// The 2x2 colour filter array and the integer samples of a decoded raw,
/// or the error naming what makes it no Bayer raw.
fn bayer_samples<'a>(path: &Path, image: &'a rawler::RawImage) -> Result<(rawler::CFA, &'a [u16])> {
    let cfa = match &image.photometric {
        rawler::rawimage::RawPhotometricInterpretation::Cfa(config) => config.cfa.clone(),
        other => {
            return Err(Error::field(
                path,
                "PhotometricInterpretation",
                format!("{other:?} is not a colour filter array; only CFA raws are merged"),
            ))
        }
    };
    if image.cpp != 1 {
        return Err(Error::field(
            path,
            "SamplesPerPixel",
            format!("{} samples per photosite; a CFA raw has 1", image.cpp),
        ));
    }
    if (cfa.width, cfa.height) != (2, 2) {
        return Err(Error::field(
            path,
            "CFAPattern",
            format!(
                "a {}x{} pattern (`{}`); only 2x2 Bayer patterns are merged",
                cfa.width, cfa.height, cfa.name
            ),
        ));
    }
    let data = match &image.data {
        rawler::RawImageData::Integer(v) => v,
        rawler::RawImageData::Float(_) => {
            return Err(Error::field(
                path,
                "SampleFormat",
                "floating-point raw data; only integer samples are merged",
            ))
        }
    };
    Ok((cfa, data))
}

/// Takes the image area, the CFA, the levels and the exposure from what
/// rawler decoded.
fn frame_of(
    path: &Path,
    format: String,
    image: rawler::RawImage,
    exif: rawler::exif::Exif,
) -> Result<RawFrame> {
    let (cfa, data) = bayer_samples(path, &image)?;
    let (full_w, full_h) = (image.width, image.height);
    if data.len() < full_w * full_h {
        return Err(Error::decode(
            path,
            format!(
                "{} samples decoded for {full_w}x{full_h} photosites",
                data.len()
            ),
        ));
    }
    // The image area: the crop if the file gives one, else the active area,
    // else everything; its origin on an even photosite so cells stay cells.
    let area = image
        .crop_area
        .or(image.active_area)
        .map(|r| (r.p.x, r.p.y, r.d.w, r.d.h))
        .unwrap_or((0, 0, full_w, full_h));
    let (x0, y0) = (area.0 + area.0 % 2, area.1 + area.1 % 2);
    let w = area
        .2
        .saturating_sub(x0 - area.0)
        .min(full_w.saturating_sub(x0))
        & !1;
    let h = area
        .3
        .saturating_sub(y0 - area.1)
        .min(full_h.saturating_sub(y0))
        & !1;
    if w < 2 || h < 2 {
        return Err(Error::field(
            path,
            "ActiveArea",
            format!("image area {area:?} of a {full_w}x{full_h} sensor holds no 2x2 cell"),
        ));
    }
    let mut colours = [0u8; 4];
    let mut black = [0f32; 4];
    let mut white = [0f32; 4];
    let levels = &image.blacklevel;
    let whites = &image.whitelevel.0;
    for k in 0..4 {
        let (row, col) = (y0 + k / 2, x0 + k % 2);
        let c = cfa.color_at(row, col);
        if c > 2 {
            return Err(Error::field(
                path,
                "CFAPattern",
                format!("`{}` has colours other than red, green and blue", cfa.name),
            ));
        }
        colours[k] = c as u8;
        black[k] = if levels.levels.len() >= levels.width * levels.height && levels.width > 0 {
            let i = (row % levels.height.max(1)) * levels.width + col % levels.width;
            levels.levels.get(i).map(|r| r.as_f32()).unwrap_or(0.0)
        } else {
            levels.levels.first().map(|r| r.as_f32()).unwrap_or(0.0)
        };
        white[k] = whites
            .get(k.min(whites.len().saturating_sub(1)))
            .copied()
            .unwrap_or(u16::MAX as u32) as f32;
    }
    check_cell(path, &cfa.name, &colours, &black, &white)?;
    let mut area_data = Vec::with_capacity(w * h);
    for row in y0..y0 + h {
        area_data.extend_from_slice(&data[row * full_w + x0..row * full_w + x0 + w]);
    }
    let exposure_time = exif.exposure_time.map(|r| Fraction {
        num: r.n,
        denom: r.d,
    });
    let iso = exif
        .iso_speed_ratings
        .map(u32::from)
        .filter(|&i| i > 0)
        .or(exif.recommended_exposure_index)
        .or(exif.iso_speed);
    let f_number = exif
        .fnumber
        .filter(|r| r.d != 0)
        .map(|r| r.n as f32 / r.d as f32);
    Ok(RawFrame {
        path: path.into(),
        format,
        make: image.make.clone(),
        model: image.model.clone(),
        width: w,
        height: h,
        cfa: colours,
        data: area_data,
        black,
        white,
        exposure_time,
        iso,
        f_number,
    })
}

/// What a TIFF's directories say before any decoder reads them.
struct TiffLayout {
    /// A `DNGVersion` tag is present.
    is_dng: bool,
    /// Some directory holds a CFA image (photometric 32803).
    has_cfa: bool,
    /// Every width x (height x samples per pixel) a directory claims.
    sizes: Vec<(u64, u64)>,
    /// The first entry whose values would take more bytes than the file
    /// has: `(tag, bytes)`. Decoders reserve room from the count before
    /// reading, so such an entry is refused first.
    oversized: Option<(u16, u64)>,
    /// More than [`MAX_DIRECTORIES`] directories: no camera writes that
    /// many, and each costs the decoder time and memory.
    too_many_directories: bool,
}

/// Most directories (IFDs, sub-IFDs) a TIFF-based raw may have.
const MAX_DIRECTORIES: usize = 256;

/// Bytes per value of a TIFF field type; unknown types count as one byte.
fn type_size(kind: u16) -> u64 {
    match kind {
        3 | 8 => 2,
        4 | 9 | 11 | 13 => 4,
        5 | 10 | 12 | 16 | 17 | 18 => 8,
        _ => 1,
    }
}

/// Walks a TIFF's directories (IFD chain and `SubIFDs`, a bounded number).
fn tiff_layout(bytes: &[u8]) -> TiffLayout {
    let little = bytes.starts_with(b"II");
    let rd16 = |at: usize| -> Option<u16> {
        let b: [u8; 2] = bytes.get(at..at.checked_add(2)?)?.try_into().ok()?;
        Some(if little {
            u16::from_le_bytes(b)
        } else {
            u16::from_be_bytes(b)
        })
    };
    let rd32 = |at: usize| -> Option<u32> {
        let b: [u8; 4] = bytes.get(at..at.checked_add(4)?)?.try_into().ok()?;
        Some(if little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    };
    let mut is_dng = false;
    let mut has_cfa = false;
    let mut claims = Vec::new();
    let mut oversized = None;
    let mut queue: Vec<usize> = rd32(4)
        .filter(|&o| o != 0)
        .map(|o| o as usize)
        .into_iter()
        .collect();
    let mut seen = std::collections::HashSet::new();
    let mut too_many_directories = false;
    while let Some(ifd) = queue.pop() {
        // Offset 0 ends the chain of top-level directories (never pushed),
        // but a sub-IFD list may point there, and decoders follow it.
        if !seen.insert(ifd) {
            continue;
        }
        if seen.len() > MAX_DIRECTORIES {
            too_many_directories = true;
            break;
        }
        let Some(n) = rd16(ifd) else { continue };
        let (mut w, mut h, mut samples) = (None, None, 1u32);
        for i in 0..n as usize {
            let e = ifd + 2 + 12 * i;
            let (Some(tag), Some(kind), Some(count)) = (rd16(e), rd16(e + 2), rd32(e + 4)) else {
                break;
            };
            let bytes_claimed = count as u64 * type_size(kind);
            if bytes_claimed > bytes.len() as u64 && oversized.is_none() {
                oversized = Some((tag, bytes_claimed));
            }
            // The first value as a decoder reads it: inline when it fits
            // in four bytes, else at the offset the entry holds.
            let at = if bytes_claimed <= 4 {
                Some(e + 8)
            } else {
                rd32(e + 8).map(|o| o as usize)
            };
            let value = at.and_then(|at| match kind {
                1 | 2 | 6 | 7 => bytes.get(at).map(|&v| u32::from(v)),
                3 | 8 => rd16(at).map(u32::from),
                5 | 10 => match (rd32(at), rd32(at + 4)) {
                    (Some(n), Some(d)) if d != 0 => Some(n / d),
                    (Some(n), _) => Some(n),
                    _ => None,
                },
                _ => rd32(at),
            });
            match tag {
                256 => w = value,
                257 => h = value,
                277 => samples = value.unwrap_or(1).max(1),
                262 => has_cfa |= value == Some(32803),
                50706 => is_dng = true,
                // SubIFDs, Exif, GPS and interoperability directories: a
                // list of offsets, inline when there is one. Of another
                // type than LONG or IFD, decoders differ in where they
                // take the offset from (rawler: the first byte of the
                // value), so every reading is checked.
                330 | 34665 | 34853 | 40965 => {
                    if !matches!(kind, 4 | 13) {
                        queue.extend(bytes.get(e + 8).map(|&v| v as usize));
                        queue.extend(rd16(e + 8).map(usize::from));
                        queue.extend(rd32(e + 8).map(|v| v as usize));
                    } else if count == 1 {
                        queue.extend(value.map(|v| v as usize));
                    } else if let Some(at) = rd32(e + 8) {
                        for j in 0..count.min(MAX_DIRECTORIES as u32 + 1) as usize {
                            queue.extend(rd32(at as usize + 4 * j).map(|v| v as usize));
                        }
                    }
                }
                _ => {}
            }
        }
        if let (Some(w), Some(h)) = (w, h) {
            // Decoders size their buffer by all samples of a photosite.
            claims.push((w as u64, h as u64 * samples as u64));
        }
        if let Some(next) = rd32(ifd + 2 + 12 * n as usize).filter(|&o| o != 0) {
            queue.push(next as usize);
        }
    }
    TiffLayout {
        is_dng,
        has_cfa,
        sizes: claims,
        oversized,
        too_many_directories,
    }
}

/// What a simulated camera writes as a DNG.
#[derive(Clone, Debug, PartialEq)]
pub struct DngImage<'a> {
    /// Width in photosites (even).
    pub width: u32,
    /// Height in photosites (even).
    pub height: u32,
    /// Colours of the 2x2 cell at the top left ([`RGGB`] for Canon).
    pub cfa: [u8; 4],
    /// `width * height` samples in DN, row-major.
    pub data: &'a [u16],
    /// Black level of each cell position.
    pub black: [u16; 4],
    /// White (saturation) level.
    pub white: u16,
    /// Exposure time.
    pub exposure_time: Fraction,
    /// Aperture f-number.
    pub f_number: f32,
    /// ISO.
    pub iso: u16,
    /// Camera make.
    pub make: &'a str,
    /// Camera model.
    pub model: &'a str,
    /// EXIF `ImageUniqueID`: 32 hex digits that tell this photograph from
    /// every other, as cameras write it (`None` leaves the tag out).
    pub unique_id: Option<u128>,
}

/// Builds CFA samples from per-pixel RGB: each pixel becomes one 2x2 cell
/// of `cfa`, every photosite taking its colour's value (both greens the
/// pixel's green). What a sensor of Bayer cells at the pixel grid gives;
/// [`RawFrame::half_rgb`] turns it back into the same pixels.
pub fn mosaic(width: usize, height: usize, rgb: &[[u16; 3]], cfa: [u8; 4]) -> Vec<u16> {
    let mut out = vec![0u16; 4 * width * height];
    for y in 0..height {
        for x in 0..width {
            let p = rgb[y * width + x];
            for k in 0..4 {
                let (row, col) = (2 * y + k / 2, 2 * x + k % 2);
                out[row * 2 * width + col] = p[cfa[k] as usize];
            }
        }
    }
    out
}

/// Writes `image` as a DNG file at `path`.
pub fn write_dng(path: &Path, image: &DngImage) -> Result<()> {
    let bytes = encode_dng(path, image)?;
    std::fs::write(path, bytes).map_err(|e| Error::Io {
        path: path.into(),
        source: e,
    })
}

/// TIFF field types used by the writer.
const BYTE: u16 = 1;
const ASCII: u16 = 2;
const SHORT: u16 = 3;
const LONG: u16 = 4;
const RATIONAL: u16 = 5;
const SRATIONAL: u16 = 10;

/// One directory entry: tag, type, count and the value's bytes.
struct Entry {
    tag: u16,
    kind: u16,
    count: u32,
    value: Vec<u8>,
}

fn shorts(tag: u16, v: &[u16]) -> Entry {
    Entry {
        tag,
        kind: SHORT,
        count: v.len() as u32,
        value: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

fn longs(tag: u16, v: &[u32]) -> Entry {
    Entry {
        tag,
        kind: LONG,
        count: v.len() as u32,
        value: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

fn rationals(tag: u16, kind: u16, v: &[(i64, u32)]) -> Entry {
    Entry {
        tag,
        kind,
        count: v.len() as u32,
        value: v
            .iter()
            .flat_map(|&(n, d)| {
                let n = if kind == SRATIONAL {
                    (n as i32).to_le_bytes()
                } else {
                    (n as u32).to_le_bytes()
                };
                n.into_iter().chain(d.to_le_bytes())
            })
            .collect(),
    }
}

fn ascii(tag: u16, s: &str) -> Entry {
    let mut value: Vec<u8> = s.bytes().filter(|b| *b != 0).collect();
    value.push(0);
    Entry {
        tag,
        kind: ASCII,
        count: value.len() as u32,
        value,
    }
}

fn bytes_entry(tag: u16, v: &[u8]) -> Entry {
    Entry {
        tag,
        kind: BYTE,
        count: v.len() as u32,
        value: v.to_vec(),
    }
}

/// Bytes an IFD takes with its out-of-line values (each padded to even).
fn ifd_size(entries: &[Entry]) -> usize {
    let extra: usize = entries
        .iter()
        .filter(|e| e.value.len() > 4)
        .map(|e| e.value.len() + e.value.len() % 2)
        .sum();
    2 + 12 * entries.len() + 4 + extra
}

/// Appends an IFD (no next IFD) followed by its out-of-line values.
fn put_ifd(out: &mut Vec<u8>, entries: &[Entry]) {
    let start = out.len();
    let mut extra_at = start + 2 + 12 * entries.len() + 4;
    let mut extra = Vec::new();
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for e in entries {
        out.extend_from_slice(&e.tag.to_le_bytes());
        out.extend_from_slice(&e.kind.to_le_bytes());
        out.extend_from_slice(&e.count.to_le_bytes());
        if e.value.len() > 4 {
            out.extend_from_slice(&(extra_at as u32).to_le_bytes());
            extra.extend_from_slice(&e.value);
            if e.value.len() % 2 == 1 {
                extra.push(0);
            }
            extra_at = start + 2 + 12 * entries.len() + 4 + extra.len();
        } else {
            let mut v = e.value.clone();
            v.resize(4, 0);
            out.extend_from_slice(&v);
        }
    }
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&extra);
}

/// Encodes `image` as a DNG (little-endian TIFF, one IFD); `path` names
/// the file in errors.
pub fn encode_dng(path: &Path, image: &DngImage) -> Result<Vec<u8>> {
    let (w, h) = (image.width as usize, image.height as usize);
    if w == 0 || h == 0 || w % 2 != 0 || h % 2 != 0 {
        return Err(Error::field(
            path,
            "ImageWidth/ImageLength",
            format!("{w}x{h}: a CFA image has even, non-zero sides"),
        ));
    }
    if image.data.len() != w * h {
        return Err(Error::field(
            path,
            "data",
            format!("{} samples for {w}x{h} photosites", image.data.len()),
        ));
    }
    if image.black.iter().any(|&b| b >= image.white) {
        return Err(Error::field(
            path,
            "BlackLevel/WhiteLevel",
            format!(
                "black {:?} must lie below white {}",
                image.black, image.white
            ),
        ));
    }
    let strip_bytes = (2 * w * h) as u32;
    let f_number = (image.f_number.max(0.0) * 100.0).round() as i64;
    let make_model = format!("{} {}", image.make, image.model);
    // Entries in ascending tag order, as TIFF requires; StripOffsets is
    // patched once the layout is known.
    let mut entries = vec![
        longs(254, &[0]),
        longs(256, &[image.width]),
        longs(257, &[image.height]),
        shorts(258, &[16]),
        shorts(259, &[1]),
        shorts(262, &[32803]),
        ascii(271, image.make),
        ascii(272, image.model),
        longs(273, &[0]),
        shorts(274, &[1]),
        shorts(277, &[1]),
        longs(278, &[image.height]),
        longs(279, &[strip_bytes]),
        shorts(284, &[1]),
        shorts(33421, &[2, 2]),
        bytes_entry(33422, &image.cfa),
        bytes_entry(50706, &[1, 4, 0, 0]),
        bytes_entry(50707, &[1, 1, 0, 0]),
        ascii(50708, &make_model),
        shorts(50713, &[2, 2]),
        longs(50714, &image.black.map(u32::from)),
        longs(50717, &[image.white as u32]),
        // An identity colour matrix and a neutral white balance: the lab's
        // channels are already the camera's; nothing here develops colour.
        rationals(
            50721,
            SRATIONAL,
            &[
                (1, 1),
                (0, 1),
                (0, 1),
                (0, 1),
                (1, 1),
                (0, 1),
                (0, 1),
                (0, 1),
                (1, 1),
            ],
        ),
        rationals(50728, RATIONAL, &[(1, 1), (1, 1), (1, 1)]),
        shorts(50778, &[21]),
    ];
    // The Exif IFD holds the exposure, as cameras and Adobe's converter
    // write it; its offset (tag 34665) is patched in once IFD 0's size is
    // known.
    let exif = vec![
        rationals(
            33434,
            RATIONAL,
            &[(image.exposure_time.num as i64, image.exposure_time.denom)],
        ),
        rationals(33437, RATIONAL, &[(f_number, 100)]),
        shorts(34855, &[image.iso]),
        // SensitivityType 3: ISO speed, the value above.
        shorts(34864, &[3]),
    ];
    let mut exif = exif;
    if let Some(id) = image.unique_id {
        exif.push(ascii(42016, &format!("{id:032x}")));
    }
    entries.push(longs(34665, &[0]));
    entries.sort_by_key(|e| e.tag);
    let ifd0_at = 8usize;
    let exif_at = ifd0_at + ifd_size(&entries);
    let data_at = exif_at + ifd_size(&exif);
    for e in entries.iter_mut() {
        match e.tag {
            273 => e.value = (data_at as u32).to_le_bytes().to_vec(),
            34665 => e.value = (exif_at as u32).to_le_bytes().to_vec(),
            _ => {}
        }
    }
    let mut out = Vec::with_capacity(data_at + 2 * w * h);
    out.extend_from_slice(b"II*\0");
    out.extend_from_slice(&(ifd0_at as u32).to_le_bytes());
    put_ifd(&mut out, &entries);
    put_ifd(&mut out, &exif);
    debug_assert_eq!(out.len(), data_at);
    for v in image.data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(w: u32, h: u32) -> (Vec<u16>, DngImage<'static>) {
        let data: Vec<u16> = (0..w * h).map(|i| 600 + (i * 37 % 9000) as u16).collect();
        let image = DngImage {
            width: w,
            height: h,
            cfa: RGGB,
            data: &[],
            black: [510, 512, 514, 516],
            white: 15000,
            exposure_time: Fraction { num: 1, denom: 125 },
            f_number: 8.0,
            iso: 200,
            make: "Canon",
            model: "EOS Test",
            unique_id: Some(7),
        };
        (data, image)
    }

    #[test]
    fn dng_round_trips_through_rawler() {
        let (data, mut image) = sample(8, 6);
        image.data = &data;
        let bytes = encode_dng(Path::new("t.dng"), &image).unwrap();
        let frame = decode_raw(Path::new("t.dng"), bytes, &hemi::Limits::default()).unwrap();
        assert_eq!(frame.format, "DNG");
        assert_eq!((frame.width, frame.height), (8, 6));
        assert_eq!(frame.cfa, RGGB);
        assert_eq!(frame.data, data);
        assert_eq!(frame.black, [510.0, 512.0, 514.0, 516.0]);
        assert_eq!(frame.white, [15000.0; 4]);
        assert_eq!(frame.exposure_time, Some(Fraction { num: 1, denom: 125 }));
        assert_eq!(frame.iso, Some(200));
        assert_eq!(frame.f_number, Some(8.0));
        assert_eq!(
            (frame.make.as_str(), frame.model.as_str()),
            ("Canon", "EOS Test")
        );
    }

    #[test]
    fn cells_become_pixels_and_saturation_is_flagged() {
        let rgb: Vec<[u16; 3]> = vec![[1000, 2000, 3000], [15000, 700, 516], [520, 14999, 9000]];
        let cfa = mosaic(3, 1, &rgb, RGGB);
        let frame = RawFrame {
            path: "x".into(),
            format: "DNG".into(),
            make: String::new(),
            model: String::new(),
            width: 6,
            height: 2,
            cfa: RGGB,
            data: cfa,
            black: [510.0, 512.0, 512.0, 516.0],
            white: [15000.0; 4],
            exposure_time: None,
            iso: None,
            f_number: None,
        };
        let half = frame.half_rgb();
        assert_eq!((half.width, half.height), (3, 1));
        assert_eq!(half.black, 516.0);
        assert_eq!(half.white, 516.0 + 15000.0 - 516.0);
        // Red moved from black 510 to 516, greens from 512, blue stays.
        assert_eq!(&half.data[0..3], &[1006, 2004, 3000]);
        // A saturated red photosite is flagged, not averaged.
        assert_eq!(half.data[3], u16::MAX);
        assert_eq!(&half.data[4..6], &[704, 516]);
        // 14999 is below white: kept.
        assert_eq!(half.data[7], 15003);
        assert!((half.data[7] as f32) >= half.white);
    }

    #[test]
    fn bad_files_are_refused_with_the_file_and_the_reason() {
        let limits = hemi::Limits::default();
        let p = Path::new("bad.dng");
        let e = decode_raw(p, b"hello, not a raw at all".to_vec(), &limits).unwrap_err();
        assert!(
            e.to_string().contains("bad.dng") && e.to_string().contains("not a raw"),
            "{e}"
        );
        let (data, mut image) = sample(8, 6);
        image.data = &data;
        let bytes = encode_dng(p, &image).unwrap();
        for cut in [20, bytes.len() / 2, bytes.len() - 3] {
            let e = decode_raw(p, bytes[..cut].to_vec(), &limits).unwrap_err();
            assert!(e.to_string().contains("bad.dng"), "{cut}: {e}");
        }
        // A header that claims an absurd size is refused before decoding.
        let mut huge = bytes.clone();
        let at = huge.windows(4).position(|w| w == [0, 1, 4, 0]).unwrap();
        huge[at + 8..at + 12].copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
        let e = decode_raw(p, huge, &limits).unwrap_err();
        assert!(e.to_string().contains("over the limit"), "{e}");
    }
}
