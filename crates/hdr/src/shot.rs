//! Shots: one photograph of a bracket, its pixels and its exposure, read from
//! JPEG (with EXIF), a camera raw (CR2, CR3, DNG and the other formats
//! [`camera_raw`] decodes: each 2x2 CFA cell one RGB sample, times, ISO and
//! aperture from the file's own metadata), or plain 16-bit TIFF/PNG with an
//! explicit exposure time.
//!
//! Exposure times written as labels (`1/125`, EXIF `ExposureTime = 1/125`)
//! are read as the nominal time the shutter aims for ([`ShutterSpeed::seconds`],
//! 2^-7 s for `1/125`); the merge then estimates the remaining error from the
//! images themselves.

use crate::error::{Error, Result};
use hemi::ShutterSpeed;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Where a shot's exposure time came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeSource {
    /// EXIF `ExposureTime` of a JPEG.
    Exif,
    /// The raw file's own metadata (EXIF `ExposureTime` of a CR2, CR3, DNG).
    Raw,
    /// Given by the caller.
    Explicit,
}

/// How a shot was exposed.
#[derive(Clone, Debug, PartialEq)]
pub struct Exposure {
    /// Exposure time in seconds used by the merge before ratio estimation:
    /// the nominal time of a shutter label (2^-7 s for `1/125`).
    pub seconds: f64,
    /// The label as written in the file (`1/125`), when there was one.
    pub label: Option<String>,
    /// ISO sensitivity, when known.
    pub iso: Option<u32>,
    /// Aperture f-number, when known.
    pub aperture: Option<f32>,
    /// Where [`Exposure::seconds`] came from.
    pub source: TimeSource,
}

impl Exposure {
    /// A known time in seconds, given by the caller.
    pub fn explicit(seconds: f64) -> Exposure {
        Exposure {
            seconds,
            label: None,
            iso: None,
            aperture: None,
            source: TimeSource::Explicit,
        }
    }

    /// Whether two shots were exposed alike: the same ISO and aperture, and
    /// times within 1 % (labels round differently from file to file).
    pub fn alike(&self, other: &Exposure) -> bool {
        (self.seconds / other.seconds - 1.0).abs() < 0.01
            && self.iso == other.iso
            && self.aperture == other.aperture
    }
}

/// Pixel values of a shot, interleaved RGB, row-major, top row first.
#[derive(Clone, Debug, PartialEq)]
pub enum Pixels {
    /// 8-bit values through an unknown non-linear response (JPEG, 8-bit PNG):
    /// merging needs a [`crate::ResponseCurve`].
    Nonlinear8(Vec<u8>),
    /// Linear sensor values in DN, with the black level (DN of no light) and
    /// the white level (DN at saturation).
    Linear16 {
        /// `3 * width * height` values.
        data: Vec<u16>,
        /// DN that means no light.
        black: f32,
        /// DN at and above which a sample is saturated.
        white: f32,
    },
}

impl Pixels {
    /// Short name of the encoding, for messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Pixels::Nonlinear8(_) => "8-bit non-linear",
            Pixels::Linear16 { .. } => "16-bit linear",
        }
    }
}

/// One photograph of a bracket.
#[derive(Clone, Debug, PartialEq)]
pub struct Shot {
    /// The file it was read from (or a name for in-memory shots).
    pub path: PathBuf,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// How it was exposed.
    pub exposure: Exposure,
    /// Its pixel values.
    pub pixels: Pixels,
}

/// Overrides for reading shots; `None` keeps what the file says.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReadOptions {
    /// Exposure time in seconds (required for files without metadata).
    pub seconds: Option<f64>,
    /// Black level in DN for linear input (default: the raw file's own,
    /// else 0).
    pub black_level: Option<f32>,
    /// White (saturation) level in DN for linear input (default: the raw
    /// file's own, else 65535).
    pub white_level: Option<f32>,
    /// ISO, when the file does not say.
    pub iso: Option<u32>,
    /// Aperture f-number, when the file does not say.
    pub aperture: Option<f32>,
    /// Size limits checked before decoding (default:
    /// [`hemi::Limits::from_env`]).
    pub limits: Option<hemi::Limits>,
}

/// Parses an exposure time: a shutter label of the camera's set (`1/125`,
/// `30"`) gives its nominal time (2^-7 s); other fractions (`1/128`) and
/// decimals (`0.0078125`) are taken as exact seconds.
pub fn parse_seconds(text: &str) -> Option<f64> {
    if let Some(s) = ShutterSpeed::from_label(text) {
        return Some(s.seconds());
    }
    let clean = text.trim().trim_end_matches(['s', '"']);
    let v = if let Some((n, d)) = clean.split_once('/') {
        n.trim().parse::<f64>().ok()? / d.trim().parse::<f64>().ok()?
    } else {
        clean.parse::<f64>().ok()?
    };
    (v.is_finite() && v > 0.0).then_some(v)
}

/// Maps a time read from metadata to the time the shutter aims for: a value
/// within 1% of a label's face value (0.008 for `1/125`) becomes that label's
/// nominal time (2^-7 s); anything else is kept as it is.
pub fn nominal_seconds(seconds: f64) -> f64 {
    ShutterSpeed::all()
        .find(|s| (s.label_seconds() / seconds - 1.0).abs() < 0.01)
        .map(|s| s.seconds())
        .unwrap_or(seconds)
}

fn check_seconds(path: &Path, field: &str, seconds: f64) -> Result<f64> {
    if seconds.is_finite() && seconds > 0.0 && seconds < 1e5 {
        Ok(seconds)
    } else {
        Err(Error::bad_field(
            path,
            field,
            format!("exposure time {seconds} s is not a positive finite time"),
        ))
    }
}

/// Reads one shot, detecting its kind from the file's first bytes.
pub fn read_shot(path: &Path, options: &ReadOptions) -> Result<Shot> {
    let limits = options.limits.unwrap_or_else(hemi::Limits::from_env);
    let bytes = hemi::Limits::read_bounded(path, limits.max_image_file_bytes(), "an image file")?;
    if bytes.len() < 8 {
        return Err(Error::bad_shot(path, "file is empty or truncated"));
    }
    let shot = if bytes.starts_with(&[0xFF, 0xD8]) {
        read_jpeg(path, &bytes, options, &limits)?
    } else if bytes.starts_with(b"\x89PNG") {
        read_plain(path, &bytes, image::ImageFormat::Png, options, &limits)?
    } else if camera_raw::is_raw(&bytes) {
        read_camera_raw(path, bytes, options, &limits)?
    } else if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        read_plain(path, &bytes, image::ImageFormat::Tiff, options, &limits)?
    } else {
        return Err(Error::bad_shot(
            path,
            "not a JPEG, PNG, TIFF or camera raw file (unrecognised first bytes)",
        ));
    };
    tracing::debug!(path = %path.display(), seconds = shot.exposure.seconds, kind = shot.pixels.kind(), "read shot");
    Ok(shot)
}

/// Reads a bracket in parallel. `seconds`, when given, holds one explicit
/// time per path. Shots may come in any order; all must have the same size
/// and encoding.
pub fn read_bracket(
    paths: &[PathBuf],
    seconds: Option<&[f64]>,
    options: &ReadOptions,
) -> Result<Vec<Shot>> {
    if paths.is_empty() {
        return Err(Error::Bracket("no shots given".into()));
    }
    if let Some(t) = seconds {
        if t.len() != paths.len() {
            return Err(Error::invalid(
                "times",
                format!("{} times given for {} shots", t.len(), paths.len()),
            ));
        }
    }
    let shots: Vec<Shot> = paths
        .par_iter()
        .enumerate()
        .map(|(k, p)| {
            let mut o = options.clone();
            if let Some(t) = seconds {
                o.seconds = Some(t[k]);
            }
            read_shot(p, &o)
        })
        .collect::<Result<_>>()?;
    check_bracket(&shots)?;
    Ok(shots)
}

/// Checks that shots fit together: at least one, same size, same encoding.
pub fn check_bracket(shots: &[Shot]) -> Result<()> {
    let first = shots
        .first()
        .ok_or_else(|| Error::Bracket("no shots given".into()))?;
    shots[1..].iter().try_for_each(|s| check_pair(first, s))
}

/// Checks that `s` fits with `first`: same size, same encoding.
pub(crate) fn check_pair(first: &Shot, s: &Shot) -> Result<()> {
    if (s.width, s.height) != (first.width, first.height) {
        return Err(Error::Bracket(format!(
            "mixed image sizes: {} is {}x{} but {} is {}x{}",
            first.path.display(),
            first.width,
            first.height,
            s.path.display(),
            s.width,
            s.height
        )));
    }
    if std::mem::discriminant(&s.pixels) != std::mem::discriminant(&first.pixels) {
        return Err(Error::Bracket(format!(
            "mixed formats: {} is {} but {} is {}",
            first.path.display(),
            first.pixels.kind(),
            s.path.display(),
            s.pixels.kind()
        )));
    }
    Ok(())
}

/// Decodes with the `image` crate: the header's size is checked against
/// `limits` first, and the decoder may allocate no more than twice 16-bit
/// RGBA of that size (room for the output and for one uncompressed strip as
/// large as the image, which TIFF writers may use).
fn decode(
    path: &Path,
    bytes: &[u8],
    format: image::ImageFormat,
    limits: &hemi::Limits,
) -> Result<image::DynamicImage> {
    let failed =
        |e: image::ImageError| Error::bad_shot(path, format!("cannot decode {format:?}: {e}"));
    if format == image::ImageFormat::Tiff {
        crate::tiff_check::check_first_directory(path, bytes)?;
    }
    let reader = || image::ImageReader::with_format(std::io::Cursor::new(bytes), format);
    let (w, h) = reader().into_dimensions().map_err(failed)?;
    limits.check_pixels(path, w as u64, h as u64)?;
    let mut decoder = reader();
    let mut caps = image::Limits::default();
    caps.max_alloc = Some(16 * w as u64 * h as u64 + (16 << 20));
    decoder.limits(caps);
    decoder.decode().map_err(failed)
}

/// Decodes a JPEG straight into interleaved 8-bit RGB (one allocation, the
/// output; no intermediate image) and parses the EXIF segment the decoder
/// has already found, rather than scanning the file a second time.
/// What a JPEG's EXIF block gave: three cases that send the user to three
/// different fixes.
enum ExifBlock {
    /// The file has no EXIF block (stripped by an editor or never written).
    Absent,
    /// There is one, but it cannot be read; the parser's reason.
    Unreadable(String),
    /// Read (leniently: see [`parse_exif`]).
    Read(Box<exif::Exif>),
}

/// Parses an EXIF block the way other readers do: deviations from the
/// layout that many writers make (a sub-IFD without its next-IFD offset,
/// a next-IFD offset in the Exif IFD, a broken MakerNote) cost only the
/// fields they damage; a block nothing can be read from is unreadable.
fn parse_exif(raw: Vec<u8>) -> ExifBlock {
    match exif::Reader::new().continue_on_error(true).read_raw(raw) {
        Ok(e) => ExifBlock::Read(Box::new(e)),
        Err(e) => {
            let reason = e.to_string();
            match e.distill_partial_result(|errors| {
                for err in errors {
                    tracing::debug!("EXIF layout deviation skipped: {err}");
                }
            }) {
                Ok(e) => ExifBlock::Read(Box::new(e)),
                Err(_) => ExifBlock::Unreadable(reason),
            }
        }
    }
}

fn decode_jpeg_rgb(
    path: &Path,
    bytes: &[u8],
    limits: &hemi::Limits,
) -> Result<(usize, usize, Vec<u8>, ExifBlock)> {
    use zune_core::bytestream::ZCursor;
    use zune_core::colorspace::ColorSpace;
    let options = zune_core::options::DecoderOptions::default()
        .set_strict_mode(false)
        .set_max_width(1 << 16)
        .set_max_height(1 << 16)
        .jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    decoder
        .decode_headers()
        .map_err(|e| Error::bad_shot(path, format!("cannot decode JPEG: {e}")))?;
    let (width, height) = decoder
        .dimensions()
        .ok_or_else(|| Error::bad_shot(path, "cannot decode JPEG: no frame header"))?;
    limits.check_pixels(path, width as u64, height as u64)?;
    let exif = match decoder.exif() {
        None => ExifBlock::Absent,
        Some(raw) => parse_exif(raw.clone()),
    };
    let rgb = if decoder.output_buffer_size() == Some(3 * width * height) {
        decoder
            .decode()
            .map_err(|e| Error::bad_shot(path, format!("cannot decode JPEG: {e}")))?
    } else {
        // Colour spaces the decoder does not turn into RGB itself (CMYK,
        // YCCK): the general path converts.
        decode(path, bytes, image::ImageFormat::Jpeg, limits)?
            .into_rgb8()
            .into_raw()
    };
    if rgb.len() != 3 * width * height {
        return Err(Error::bad_shot(
            path,
            format!(
                "JPEG decoded to {} values for {width}x{height} RGB",
                rgb.len()
            ),
        ));
    }
    Ok((width, height, rgb, exif))
}

fn read_jpeg(
    path: &Path,
    bytes: &[u8],
    options: &ReadOptions,
    limits: &hemi::Limits,
) -> Result<Shot> {
    // Lenient decoders fill a truncated scan with grey; a missing end marker
    // is the reliable sign of a cut-off file.
    let end = bytes
        .iter()
        .rposition(|b| *b != 0)
        .map(|i| i + 1)
        .unwrap_or(0);
    if end < 4 || bytes[end - 2..end] != [0xFF, 0xD9] {
        return Err(Error::bad_shot(
            path,
            "truncated JPEG (no end-of-image marker)",
        ));
    }
    let (width, height, rgb, exif) = decode_jpeg_rgb(path, bytes, limits)?;
    let parsed = match &exif {
        ExifBlock::Read(e) => Some(e.as_ref()),
        _ => None,
    };
    let field = |tag: exif::Tag| parsed.and_then(|e| e.get_field(tag, exif::In::PRIMARY));
    let rational = |tag: exif::Tag| -> Option<(u32, u32)> {
        match &field(tag)?.value {
            exif::Value::Rational(v) => v.first().map(|r| (r.num, r.denom)),
            _ => None,
        }
    };
    let iso = field(exif::Tag::PhotographicSensitivity)
        .and_then(|f| f.value.get_uint(0))
        .or(options.iso);
    let aperture = rational(exif::Tag::FNumber)
        .filter(|(_, d)| *d != 0)
        .map(|(n, d)| n as f32 / d as f32)
        .or(options.aperture);
    let (seconds, label, source) = if let Some(t) = options.seconds {
        (
            check_seconds(path, "seconds", t)?,
            None,
            TimeSource::Explicit,
        )
    } else {
        let (n, d) = rational(exif::Tag::ExposureTime).ok_or_else(|| {
            let reason = match &exif {
                ExifBlock::Absent => {
                    "the file has no EXIF block (stripped or never written); give the times explicitly (--times)".to_string()
                }
                ExifBlock::Unreadable(why) => format!(
                    "the EXIF block cannot be read ({why}); give the times explicitly (--times)"
                ),
                ExifBlock::Read(_) => {
                    "the EXIF block has no exposure time; give the times explicitly (--times)"
                        .to_string()
                }
            };
            Error::bad_field(path, "ExposureTime", reason)
        })?;
        if d == 0 || n == 0 {
            return Err(Error::bad_field(
                path,
                "ExposureTime",
                format!("{n}/{d} is not a time"),
            ));
        }
        let raw = n as f64 / d as f64;
        let label = if n == 1 {
            format!("1/{d}")
        } else {
            format!("{raw}")
        };
        (
            check_seconds(path, "ExposureTime", nominal_seconds(raw))?,
            Some(label),
            TimeSource::Exif,
        )
    };
    Ok(Shot {
        path: path.into(),
        width,
        height,
        exposure: Exposure {
            seconds,
            label,
            iso,
            aperture,
            source,
        },
        pixels: Pixels::Nonlinear8(rgb),
    })
}

fn read_plain(
    path: &Path,
    bytes: &[u8],
    format: image::ImageFormat,
    options: &ReadOptions,
    limits: &hemi::Limits,
) -> Result<Shot> {
    let img = decode(path, bytes, format, limits)?;
    let seconds = options.seconds.ok_or_else(|| {
        Error::bad_field(
            path,
            "exposure time",
            "the file carries no exposure time; give it explicitly (--times)",
        )
    })?;
    let seconds = check_seconds(path, "seconds", seconds)?;
    let (width, height) = (img.width() as usize, img.height() as usize);
    let sixteen = matches!(
        img.color(),
        image::ColorType::L16
            | image::ColorType::La16
            | image::ColorType::Rgb16
            | image::ColorType::Rgba16
    );
    let pixels = if sixteen {
        let black = options.black_level.unwrap_or(0.0);
        let white = options.white_level.unwrap_or(65535.0);
        check_levels(path, black, white)?;
        Pixels::Linear16 {
            data: img.into_rgb16().into_raw(),
            black,
            white,
        }
    } else {
        Pixels::Nonlinear8(img.into_rgb8().into_raw())
    };
    Ok(Shot {
        path: path.into(),
        width,
        height,
        exposure: Exposure {
            seconds,
            label: None,
            iso: options.iso,
            aperture: options.aperture,
            source: TimeSource::Explicit,
        },
        pixels,
    })
}

fn check_levels(path: &Path, black: f32, white: f32) -> Result<()> {
    if !(black.is_finite() && white.is_finite() && black >= 0.0 && white > black + 1.0) {
        return Err(Error::bad_field(
            path,
            "black_level/white_level",
            format!("black {black} and white {white} do not leave a signal range"),
        ));
    }
    Ok(())
}

/// A camera raw through [`camera_raw`]: levels and exposure from the file
/// (options override them), each 2x2 cell one RGB sample.
fn read_camera_raw(
    path: &Path,
    bytes: Vec<u8>,
    options: &ReadOptions,
    limits: &hemi::Limits,
) -> Result<Shot> {
    let frame = camera_raw::decode_raw(path, bytes, limits).map_err(|e| match e {
        camera_raw::Error::BadField {
            path,
            field,
            reason,
        } => Error::BadField {
            path,
            field,
            reason,
        },
        camera_raw::Error::Limits(e) => Error::Hemi(e),
        other => Error::bad_shot(path, other.to_string()),
    })?;
    let half = frame.half_rgb();
    let black = options.black_level.unwrap_or(half.black);
    let white = options.white_level.unwrap_or(half.white);
    check_levels(path, black, white)?;
    let (seconds, label, source) = if let Some(t) = options.seconds {
        (
            check_seconds(path, "seconds", t)?,
            None,
            TimeSource::Explicit,
        )
    } else {
        let time = frame.exposure_time.ok_or_else(|| {
            Error::bad_field(
                path,
                "ExposureTime",
                format!(
                    "the {} file's metadata has no exposure time; give the times explicitly (--times)",
                    frame.format
                ),
            )
        })?;
        let raw = time.seconds().filter(|t| *t > 0.0).ok_or_else(|| {
            Error::bad_field(
                path,
                "ExposureTime",
                format!("{}/{} is not a time", time.num, time.denom),
            )
        })?;
        let label = if time.num == 1 {
            format!("1/{}", time.denom)
        } else {
            format!("{raw}")
        };
        (
            check_seconds(path, "ExposureTime", nominal_seconds(raw))?,
            Some(label),
            TimeSource::Raw,
        )
    };
    Ok(Shot {
        path: path.into(),
        width: half.width,
        height: half.height,
        exposure: Exposure {
            seconds,
            label,
            iso: frame.iso.or(options.iso),
            aperture: frame.f_number.or(options.aperture),
            source,
        },
        pixels: Pixels::Linear16 {
            data: half.data,
            black,
            white,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encode(pixels: &[u8], w: u32, h: u32, color: image::ExtendedColorType) -> Vec<u8> {
        let mut out = Vec::new();
        let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90);
        image::ImageEncoder::write_image(encoder, pixels, w, h, color).unwrap();
        out
    }

    #[test]
    fn direct_jpeg_decoding_is_bit_identical_to_the_image_crate() {
        let (w, h) = (37u32, 21u32);
        let rgb: Vec<u8> = (0..w * h * 3)
            .map(|i| ((i * 7919) % 251) as u8 ^ ((i / 3) as u8))
            .collect();
        let grey: Vec<u8> = (0..w * h).map(|i| ((i * 13) % 256) as u8).collect();
        for (pixels, color) in [
            (&rgb, image::ExtendedColorType::Rgb8),
            (&grey, image::ExtendedColorType::L8),
        ] {
            let bytes = encode(pixels, w, h, color);
            let (dw, dh, direct, _) =
                decode_jpeg_rgb(Path::new("t.jpg"), &bytes, &hemi::Limits::default()).unwrap();
            let general = image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
                .unwrap()
                .into_rgb8();
            assert_eq!((dw as u32, dh as u32), general.dimensions());
            assert_eq!(direct, general.into_raw(), "{color:?}");
        }
        assert!(decode_jpeg_rgb(
            Path::new("bad.jpg"),
            &[0xFF, 0xD8, 0, 1, 2, 3],
            &hemi::Limits::default()
        )
        .is_err());
    }

    #[test]
    fn labels_read_as_nominal_powers_of_two() {
        assert_eq!(parse_seconds("1/125"), Some(2f64.powi(-7)));
        assert_eq!(parse_seconds("1/128"), Some(1.0 / 128.0));
        assert_eq!(parse_seconds("30\""), Some(2f64.powf(5.0)));
        assert_eq!(parse_seconds("0.0125"), Some(0.0125));
        assert_eq!(parse_seconds("-1"), None);
        assert_eq!(parse_seconds("x"), None);
        assert_eq!(nominal_seconds(0.008), 2f64.powi(-7));
        assert_eq!(nominal_seconds(0.3), 2f64.powf(-5.0 / 3.0));
        assert_eq!(nominal_seconds(0.0123), 0.0123);
    }
}
