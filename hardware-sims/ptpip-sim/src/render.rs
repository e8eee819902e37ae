//! How a shot becomes image files: the [`ShotRenderer`] trait, the EXIF
//! block every JPEG carries, and [`DirectViewRenderer`], a camera that looks
//! straight at the monitor.
//!
//! The protocol side of the simulator only needs bytes for each file of a
//! shot; what is in them is the renderer's business, so the virtual lab's
//! full scene model plugs in behind the same trait.

use devices::{ExposureSettings, ImageFormat, ScreenSource};
use std::sync::Arc;

/// What the camera is asked to photograph.
#[derive(Clone, Debug, PartialEq)]
pub struct ShotRequest {
    /// Shutter, ISO and aperture at the moment of the shot.
    pub settings: ExposureSettings,
    /// JPEG, raw or both.
    pub format: ImageFormat,
    /// Shot number since the camera was made (1, 2, ...).
    pub sequence: u32,
    /// Camera model written to EXIF.
    pub model: String,
    /// Capture time for EXIF, `YYYY:MM:DD HH:MM:SS`.
    pub taken_at: String,
}

/// The files of one shot.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RenderedShot {
    /// JPEG with EXIF, when the format includes a JPEG.
    pub jpeg: Option<Vec<u8>>,
    /// Camera raw (a DNG), when the format includes a raw.
    pub raw: Option<Vec<u8>>,
}

/// A rendering failure, reported to the host as a camera error.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("rendering shot {sequence}: {detail}")]
pub struct RenderError {
    /// The shot that failed.
    pub sequence: u32,
    /// Why.
    pub detail: String,
}

/// Turns a shot request into image files.
pub trait ShotRenderer: Send + Sync {
    /// Renders one shot.
    fn render(&self, shot: &ShotRequest) -> Result<RenderedShot, RenderError>;
}

/// The factor that turns luminance (cd/m²) into the normalised sensor
/// signal (1 = clipping) at `settings`.
///
/// It follows the reflected-light metering constant K = 12.5: a surface
/// that meters correctly at the settings (L·t·S/(K·N²) = 1) lands at 18% of
/// full scale.
pub fn exposure_factor(settings: &ExposureSettings) -> f64 {
    let t = settings.shutter.seconds();
    let s = settings.iso as f64;
    let n = settings.aperture as f64;
    0.18 * t * s / (12.5 * n * n)
}

/// A camera looking straight at the monitor, the picture filling the frame.
///
/// The monitor's drive levels become luminance through a gamma-2.2 response
/// with `peak_nits` at full drive and `black_nits` at zero; the sensor is
/// linear and clips at 1; the JPEG applies the sRGB curve. It is the
/// simplest physical camera for protocol work, with the real dependence on
/// what the display shows and on the exposure set.
pub struct DirectViewRenderer {
    screen: Arc<dyn ScreenSource>,
    width: u32,
    height: u32,
    peak_nits: f64,
    black_nits: f64,
}

impl DirectViewRenderer {
    /// A renderer reading `screen`, writing `width`×`height` images, with a
    /// monitor of 100 cd/m² peak and 0.1 cd/m² black.
    pub fn new(screen: Arc<dyn ScreenSource>, width: u32, height: u32) -> DirectViewRenderer {
        DirectViewRenderer {
            screen,
            width: width.max(1),
            height: height.max(1),
            peak_nits: 100.0,
            black_nits: 0.1,
        }
    }

    /// Linear sensor signal (0..1, clipped) per pixel and channel.
    pub fn sensor(&self, settings: &ExposureSettings) -> Vec<[f64; 3]> {
        let k = exposure_factor(settings);
        let state = self.screen.current();
        let (w, h) = (self.width as usize, self.height as usize);
        let mut out = vec![[0.0; 3]; w * h];
        for (i, px) in out.iter_mut().enumerate() {
            let (x, y) = (i % w, i / w);
            let drive = match &state {
                Some(s) if s.picture.width > 0 && s.picture.height > 0 => {
                    let sx = x * s.picture.width as usize / w;
                    let sy = y * s.picture.height as usize / h;
                    s.picture.data[sy * s.picture.width as usize + sx]
                }
                // Monitor dark: nothing shown yet.
                _ => [0, 0, 0],
            };
            for c in 0..3 {
                let v = drive[c] as f64 / 255.0;
                let nits = self.black_nits + (self.peak_nits - self.black_nits) * v.powf(2.2);
                px[c] = (nits * k).clamp(0.0, 1.0);
            }
        }
        out
    }
}

fn srgb_encode(v: f64) -> u8 {
    let e = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (e * 255.0).round().clamp(0.0, 255.0) as u8
}

impl ShotRenderer for DirectViewRenderer {
    fn render(&self, shot: &ShotRequest) -> Result<RenderedShot, RenderError> {
        let sensor = self.sensor(&shot.settings);
        let mut out = RenderedShot::default();
        if matches!(shot.format, ImageFormat::Jpeg | ImageFormat::RawPlusJpeg) {
            let rgb: Vec<u8> = sensor.iter().flat_map(|p| p.map(srgb_encode)).collect();
            out.jpeg = Some(
                encode_jpeg(self.width, self.height, &rgb, &Exif::from_shot(shot)).map_err(
                    |e| RenderError {
                        sequence: shot.sequence,
                        detail: e.to_string(),
                    },
                )?,
            );
        }
        if matches!(shot.format, ImageFormat::Raw | ImageFormat::RawPlusJpeg) {
            out.raw = Some(
                encode_raw_dng(self.width, self.height, &sensor, shot).map_err(|e| {
                    RenderError {
                        sequence: shot.sequence,
                        detail: e.to_string(),
                    }
                })?,
            );
        }
        Ok(out)
    }
}

/// Black level of the direct renderer's raws (DN).
const RAW_BLACK: u16 = 256;
/// White level of the direct renderer's raws (DN, 14 bits).
const RAW_WHITE: u16 = 16383;

/// Why a raw could not be encoded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RawEncodeError {
    /// The values do not fill the frame.
    #[error("{values} values for a {width}x{height} raw")]
    Size {
        /// Values given.
        values: usize,
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
    },
    /// The DNG writer refused the frame.
    #[error("DNG encoding: {0}")]
    Dng(#[from] camera_raw::Error),
}

/// A DNG of linear sensor values (0..1 between black and white), each pixel
/// one RGGB cell, with the shot's exposure in its EXIF: what a body's raw
/// gives the product, read by the same reader as a real camera's.
pub fn encode_raw_dng(
    width: u32,
    height: u32,
    sensor: &[[f64; 3]],
    shot: &ShotRequest,
) -> Result<Vec<u8>, RawEncodeError> {
    if sensor.len() != width as usize * height as usize {
        return Err(RawEncodeError::Size {
            values: sensor.len(),
            width,
            height,
        });
    }
    let span = (RAW_WHITE - RAW_BLACK) as f64;
    let rgb: Vec<[u16; 3]> = sensor
        .iter()
        .map(|p| p.map(|c| RAW_BLACK + (c.clamp(0.0, 1.0) * span).round() as u16))
        .collect();
    let cfa = camera_raw::mosaic(width as usize, height as usize, &rgb, camera_raw::RGGB);
    let exif = Exif::from_shot(shot);
    let image = camera_raw::DngImage {
        width: 2 * width,
        height: 2 * height,
        cfa: camera_raw::RGGB,
        data: &cfa,
        black: [RAW_BLACK; 4],
        white: RAW_WHITE,
        exposure_time: camera_raw::Fraction::of_label(shot.settings.shutter.label()),
        f_number: shot.settings.aperture,
        iso: exif.iso,
        make: &exif.make,
        model: &exif.model,
        unique_id: None,
    };
    Ok(camera_raw::encode_dng(
        std::path::Path::new("shot.dng"),
        &image,
    )?)
}

/// The EXIF fields the rig checks on every shot.
#[derive(Clone, Debug, PartialEq)]
pub struct Exif {
    /// Camera maker.
    pub make: String,
    /// Camera model.
    pub model: String,
    /// Exposure time as a rational (numerator, denominator) in seconds.
    pub exposure_time: (u32, u32),
    /// F-number as a rational.
    pub f_number: (u32, u32),
    /// ISO.
    pub iso: u16,
    /// `YYYY:MM:DD HH:MM:SS`.
    pub date_time: String,
}

impl Exif {
    /// The EXIF of a shot: the shutter's label as the exposure time, as
    /// cameras write it.
    pub fn from_shot(shot: &ShotRequest) -> Exif {
        Exif {
            make: "Hemi Virtual Lab".into(),
            model: shot.model.clone(),
            exposure_time: label_rational(shot.settings.shutter.label()),
            f_number: ((shot.settings.aperture * 10.0).round() as u32, 10),
            iso: shot.settings.iso.min(u16::MAX as u32) as u16,
            date_time: shot.taken_at.clone(),
        }
    }
}

/// `1/125` → (1, 125); `0.3` → (3, 10); `30` → (30, 1).
pub fn label_rational(label: &str) -> (u32, u32) {
    if let Some((n, d)) = label.split_once('/') {
        return (n.parse().unwrap_or(1), d.parse().unwrap_or(1));
    }
    match label.split_once('.') {
        Some((i, f)) => {
            let den = 10u32.pow(f.len() as u32);
            let int: u32 = i.parse().unwrap_or(0);
            let frac: u32 = f.parse().unwrap_or(0);
            (int * den + frac, den)
        }
        None => (label.parse().unwrap_or(1), 1),
    }
}

/// The APP1 segment (marker included) carrying `exif` as a little-endian
/// TIFF structure: IFD0 with Make, Model and the Exif IFD pointer; the Exif
/// IFD with ExposureTime, FNumber, ISOSpeedRatings and DateTimeOriginal.
pub fn exif_segment(exif: &Exif) -> Vec<u8> {
    // (tag, type, count, value bytes); type 2 ASCII, 3 SHORT, 4 LONG, 5 RATIONAL.
    type Entry = (u16, u16, u32, Vec<u8>);
    fn ascii(s: &str) -> (u32, Vec<u8>) {
        let mut b = s.as_bytes().to_vec();
        b.push(0);
        (b.len() as u32, b)
    }
    fn rational(r: (u32, u32)) -> Vec<u8> {
        let mut b = r.0.to_le_bytes().to_vec();
        b.extend_from_slice(&r.1.to_le_bytes());
        b
    }
    // Lays out one IFD at `start` (offset from the TIFF header) with its
    // out-of-line values right after it; returns the bytes.
    fn ifd(start: u32, entries: &[Entry]) -> Vec<u8> {
        let table_len = 2 + 12 * entries.len() as u32 + 4;
        let mut data_off = start + table_len;
        let mut table = Vec::new();
        let mut data = Vec::new();
        table.extend_from_slice(&(entries.len() as u16).to_le_bytes());
        for (tag, ty, count, value) in entries {
            table.extend_from_slice(&tag.to_le_bytes());
            table.extend_from_slice(&ty.to_le_bytes());
            table.extend_from_slice(&count.to_le_bytes());
            if value.len() <= 4 {
                let mut v = value.clone();
                v.resize(4, 0);
                table.extend_from_slice(&v);
            } else {
                table.extend_from_slice(&data_off.to_le_bytes());
                data.extend_from_slice(value);
                if data.len() % 2 == 1 {
                    data.push(0);
                }
                data_off = start + table_len + data.len() as u32;
            }
        }
        table.extend_from_slice(&0u32.to_le_bytes());
        table.extend_from_slice(&data);
        table
    }
    let (make_n, make) = ascii(&exif.make);
    let (model_n, model) = ascii(&exif.model);
    let (date_n, date) = ascii(&exif.date_time);
    // IFD0 first at offset 8; its length does not depend on the pointer value.
    let probe = ifd(
        8,
        &[
            (0x010F, 2, make_n, make.clone()),
            (0x0110, 2, model_n, model.clone()),
            (0x8769, 4, 1, 0u32.to_le_bytes().to_vec()),
        ],
    );
    let exif_ifd_at = 8 + probe.len() as u32;
    let ifd0 = ifd(
        8,
        &[
            (0x010F, 2, make_n, make),
            (0x0110, 2, model_n, model),
            (0x8769, 4, 1, exif_ifd_at.to_le_bytes().to_vec()),
        ],
    );
    let exif_ifd = ifd(
        exif_ifd_at,
        &[
            (0x829A, 5, 1, rational(exif.exposure_time)),
            (0x829D, 5, 1, rational(exif.f_number)),
            (0x8827, 3, 1, exif.iso.to_le_bytes().to_vec()),
            (0x9003, 2, date_n, date),
        ],
    );
    let mut tiff = b"II*\0".to_vec();
    tiff.extend_from_slice(&8u32.to_le_bytes());
    tiff.extend_from_slice(&ifd0);
    tiff.extend_from_slice(&exif_ifd);
    let mut seg = vec![0xFF, 0xE1];
    seg.extend_from_slice(&((tiff.len() + 8) as u16).to_be_bytes());
    seg.extend_from_slice(b"Exif\0\0");
    seg.extend_from_slice(&tiff);
    seg
}

/// Why a picture cannot be encoded as a JPEG.
#[derive(Debug, thiserror::Error)]
pub enum JpegError {
    /// The pixels do not fill the size given.
    #[error("{bytes} bytes for a {width}x{height} RGB image")]
    Size {
        /// Bytes given.
        bytes: usize,
        /// Width given.
        width: u32,
        /// Height given.
        height: u32,
    },
    /// The encoder refused it.
    #[error("JPEG encoding: {0}")]
    Encode(#[from] image::ImageError),
}

/// Encodes 8-bit RGB as a JPEG (quality 92) with the EXIF segment placed
/// right after the start-of-image marker.
pub fn encode_jpeg(width: u32, height: u32, rgb: &[u8], exif: &Exif) -> Result<Vec<u8>, JpegError> {
    if rgb.len() != width as usize * height as usize * 3 {
        return Err(JpegError::Size {
            bytes: rgb.len(),
            width,
            height,
        });
    }
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 92).encode(
        rgb,
        width,
        height,
        image::ExtendedColorType::Rgb8,
    )?;
    let mut out = Vec::with_capacity(jpeg.len() + 256);
    out.extend_from_slice(&jpeg[..2]);
    out.extend_from_slice(&exif_segment(exif));
    out.extend_from_slice(&jpeg[2..]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use devices::{Picture, SharedScreen};
    use hemi::{ShutterSpeed, Side};

    fn shot(shutter: &str, format: ImageFormat) -> ShotRequest {
        ShotRequest {
            settings: ExposureSettings {
                shutter: ShutterSpeed::from_label(shutter).unwrap(),
                iso: 200,
                aperture: 5.6,
            },
            format,
            sequence: 1,
            model: "Test".into(),
            taken_at: "2026:01:02 03:04:05".into(),
        }
    }

    #[test]
    fn exif_reads_back_with_a_standard_reader() {
        let screen = SharedScreen::new();
        screen.publish(Side::Top, Picture::black(4, 4));
        let r = DirectViewRenderer::new(Arc::new(screen), 16, 8);
        let files = r.render(&shot("1/125", ImageFormat::Jpeg)).unwrap();
        assert!(files.raw.is_none());
        let jpeg = files.jpeg.unwrap();
        let ex = exif::Reader::new()
            .read_from_container(&mut std::io::Cursor::new(&jpeg))
            .unwrap();
        let t = ex
            .get_field(exif::Tag::ExposureTime, exif::In::PRIMARY)
            .unwrap();
        assert_eq!(t.display_value().to_string(), "1/125");
        let iso = ex
            .get_field(exif::Tag::PhotographicSensitivity, exif::In::PRIMARY)
            .unwrap();
        assert_eq!(iso.value.get_uint(0), Some(200));
        let f = ex.get_field(exif::Tag::FNumber, exif::In::PRIMARY).unwrap();
        assert_eq!(f.display_value().to_string(), "5.6");
        let model = ex.get_field(exif::Tag::Model, exif::In::PRIMARY).unwrap();
        assert!(model.display_value().to_string().contains("Test"));
        let img = image::load_from_memory(&jpeg).unwrap();
        assert_eq!((img.width(), img.height()), (16, 8));
    }

    #[test]
    fn signal_follows_the_screen_and_the_exposure() {
        let screen = SharedScreen::new();
        let r = DirectViewRenderer::new(Arc::new(screen.clone()), 4, 4);
        let s = shot("1/125", ImageFormat::Raw).settings;
        // Nothing shown: only the monitor's black level.
        assert!(r.sensor(&s).iter().all(|p| p[0] > 0.0 && p[0] < 1e-3));
        let mut pic = Picture::black(2, 2);
        pic.data[0] = [128, 128, 128];
        screen.publish(Side::Left, pic);
        let short = r.sensor(&s);
        let long = r.sensor(&ExposureSettings {
            shutter: s.shutter.offset(3).unwrap(),
            ..s
        });
        // Lit quadrant: one stop more light, twice the signal.
        assert!(short[0][1] > 0.0);
        assert!((long[0][1] / short[0][1] - 2.0).abs() < 1e-9);
        // Dark quadrant sees only the monitor's black level.
        assert!(short[3][1] < short[0][1] / 100.0);
    }

    #[test]
    fn raw_plus_jpeg_gives_both_files_and_labels_become_rationals() {
        let r = DirectViewRenderer::new(Arc::new(SharedScreen::new()), 3, 2);
        let files = r.render(&shot("0.3", ImageFormat::RawPlusJpeg)).unwrap();
        let dir = std::env::temp_dir().join(format!("ptpip-render-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("raw.dng");
        std::fs::write(&path, files.raw.unwrap()).unwrap();
        let raw = camera_raw::read_raw(&path, &hemi::Limits::default()).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        // Each pixel one 2x2 cell; the exposure from the file itself.
        assert_eq!((raw.width, raw.height), (6, 4));
        assert_eq!(raw.exposure_time.and_then(|t| t.seconds()), Some(0.3));
        assert_eq!(raw.format, "DNG");
        assert!(files.jpeg.is_some());
        assert_eq!(label_rational("1/4000"), (1, 4000));
        assert_eq!(label_rational("0.3"), (3, 10));
        assert_eq!(label_rational("2.5"), (25, 10));
        assert_eq!(label_rational("30"), (30, 1));
    }
}
