//! Pictures for the pages: PNG encoding, downscaled photographs with their
//! histogram and saturated fraction, tone-mapped HDR previews, the fit's
//! model histogram and residual map.

use super::WebError;
use hemi::RgbImage;
use std::path::{Path, PathBuf};

/// A 16-bit RGB photograph as `image` holds it.
type Rgb16 = image::ImageBuffer<image::Rgb<u16>, Vec<u16>>;

/// The longest side of a picture sent to a page, in pixels.
pub const PREVIEW_MAX_PX: u32 = 320;

/// Encodes an 8-bit RGB picture as PNG, with fast compression: pictures
/// go to a browser on the same machine, where time matters, not bytes.
pub fn png(img: &image::RgbImage) -> Result<Vec<u8>, WebError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Up)
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| WebError::Picture(format!("encoding PNG: {e}")))?;
    Ok(out)
}

/// A photograph seen by the dashboard: downscaled, with its histogram.
#[derive(Clone, Debug)]
pub struct PhotoView {
    /// The file.
    pub path: PathBuf,
    /// A downscaled 8-bit copy (linear raw values shown with a gamma).
    pub preview: image::RgbImage,
    /// Luminance histogram of the full photograph, 64 bins over its range.
    pub histogram: Vec<u64>,
    /// Fraction of pixels with a channel at the top of the range.
    pub saturated_fraction: f64,
}

/// Reads a photograph (a camera raw file such as the simulators' DNG, or
/// JPEG, TIFF, PNG of 8 or 16 bits) and summarises it.
pub fn photo_view(path: &Path) -> Result<PhotoView, WebError> {
    let limits = hemi::Limits::from_env();
    let bytes = hemi::Limits::read_bounded(path, limits.max_image_file_bytes(), "photograph")
        .map_err(|e| WebError::Unreadable(e.to_string()))?;
    let (rgb, white) = if camera_raw::is_raw(&bytes) {
        raw_photo(path, bytes, &limits)?
    } else {
        // A picture file clips at the top of its range.
        (picture_photo(path, &bytes, &limits)?, 65535.0)
    };
    summarise_photo(path, &rgb, white)
}

/// A raw file's 2x2 cells as RGB, and its white level.
fn raw_photo(path: &Path, bytes: Vec<u8>, limits: &hemi::Limits) -> Result<(Rgb16, f64), WebError> {
    let frame = camera_raw::decode_raw(path, bytes, limits)
        .map_err(|e| WebError::Unreadable(e.to_string()))?;
    let half = frame.half_rgb();
    let (w, h) = (half.width as u32, half.height as u32);
    let rgb = image::ImageBuffer::from_raw(w, h, half.data).ok_or_else(|| {
        WebError::Unreadable(format!("{}: raw cells do not fill {w}x{h}", path.display()))
    })?;
    Ok((rgb, (half.white as f64).clamp(1.0, 65535.0)))
}

/// A JPEG, TIFF or PNG photograph as 16-bit RGB, its size checked first.
fn picture_photo(path: &Path, bytes: &[u8], limits: &hemi::Limits) -> Result<Rgb16, WebError> {
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| WebError::Unreadable(format!("{}: {e}", path.display())))?;
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| WebError::Unreadable(format!("{}: {e}", path.display())))?;
    limits
        .check_pixels(path, w as u64, h as u64)
        .map_err(|e| WebError::Unreadable(e.to_string()))?;
    let img = image::load_from_memory(bytes)
        .map_err(|e| WebError::Unreadable(format!("{}: {e}", path.display())))?;
    Ok(img.to_rgb16())
}

/// Histogram, saturated fraction and preview of a photograph whose values
/// saturate at `white`.
fn summarise_photo(path: &Path, rgb: &Rgb16, white: f64) -> Result<PhotoView, WebError> {
    let (w, h) = rgb.dimensions();
    let mut histogram = vec![0u64; 64];
    let mut saturated = 0u64;
    let clip = (white * 0.999) as u16;
    let top = white.max(1.0);
    for p in rgb.pixels() {
        let [r, g, b] = p.0;
        let lum = 0.2126 * r as f64 + 0.7152 * g as f64 + 0.0722 * b as f64;
        let bin = ((lum / top) * 63.0).round().clamp(0.0, 63.0) as usize;
        histogram[bin] += 1;
        if r.max(g).max(b) >= clip {
            saturated += 1;
        }
    }
    let n = (w as u64 * h as u64).max(1);
    let scale = (PREVIEW_MAX_PX as f64 / w.max(h) as f64).min(1.0);
    let (pw, ph) = (
        ((w as f64 * scale).round() as u32).max(1),
        ((h as f64 * scale).round() as u32).max(1),
    );
    let small = image::imageops::resize(rgb, pw, ph, image::imageops::FilterType::Triangle);
    let preview = image::RgbImage::from_fn(pw, ph, |x, y| {
        let p = small.get_pixel(x, y).0;
        image::Rgb(p.map(|c| ((c as f64 / top).min(1.0).powf(1.0 / 2.2) * 255.0).round() as u8))
    });
    Ok(PhotoView {
        path: path.to_path_buf(),
        preview,
        histogram,
        saturated_fraction: saturated as f64 / n as f64,
    })
}

/// A bar chart of `counts` as inline SVG, `labels` under the bars when given.
pub fn bars_svg(counts: &[u64], labels: &[String], width: u32, height: u32) -> String {
    let max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let n = counts.len().max(1) as f64;
    let label_h = if labels.is_empty() { 0.0 } else { 14.0 };
    let plot_h = height as f64 - label_h;
    let bw = width as f64 / n;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" role=\"img\">"
    );
    for (i, c) in counts.iter().enumerate() {
        let bh = plot_h * (*c as f64 / max);
        s += &format!(
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#47a\"><title>{c}</title></rect>",
            i as f64 * bw,
            plot_h - bh,
            (bw - 1.0).max(0.5),
            bh
        );
        if let Some(l) = labels.get(i) {
            s += &format!(
                "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{}</text>",
                i as f64 * bw + 2.0,
                height as f64 - 2.0,
                super::esc(l)
            );
        }
    }
    s += "</svg>";
    s
}

/// A tone-mapped preview of a merged HDR image (99th percentile to white).
pub fn hdr_preview(path: &Path) -> Result<image::RgbImage, WebError> {
    let limits = hemi::Limits::from_env();
    let img =
        RgbImage::read_exr_with(path, &limits).map_err(|e| WebError::Unreadable(e.to_string()))?;
    Ok(img.to_preview(0.99))
}

/// The fit of one side, summarised for the dashboard.
#[derive(Clone, Debug)]
pub struct FieldSummary {
    /// Entries per model, in [`fit::Model::ALL`] order.
    pub models: Vec<(String, u64)>,
    /// Per camera pixel, the root of the summed squared residual over
    /// patches, as a grey picture (brightest = largest).
    pub residual_map: image::RgbImage,
    /// The largest per-pixel residual (its root), for the legend.
    pub residual_max: f64,
}

/// Reads a side's field file and summarises its models and residuals.
pub fn field_summary(path: &Path) -> Result<FieldSummary, WebError> {
    let field =
        fit::ReflectanceField::load(path).map_err(|e| WebError::Unreadable(e.to_string()))?;
    let (w, h) = (
        field.header.camera_width as usize,
        field.header.camera_height as usize,
    );
    let mut counts = [0u64; fit::Model::ALL.len()];
    let mut residual = vec![0f64; w * h];
    for entries in &field.patches {
        for e in entries {
            counts[e.model as usize] += 1;
            if let Some(r) = residual.get_mut(e.pixel as usize) {
                *r += e.residual.max(0.0) as f64;
            }
        }
    }
    let max = residual.iter().copied().fold(0.0f64, f64::max).sqrt();
    let residual_map = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let v = residual[y as usize * w + x as usize].sqrt();
        let g = if max > 0.0 {
            ((v / max).powf(0.5) * 255.0).round() as u8
        } else {
            0
        };
        image::Rgb([g, g, g])
    });
    Ok(FieldSummary {
        models: fit::Model::ALL
            .iter()
            .map(|m| (m.name().to_string(), counts[*m as usize]))
            .collect(),
        residual_map,
        residual_max: max,
    })
}

/// Entries of the linear-to-sRGB table: a step of 1/65535 moves the
/// encoded value by at most 0.05 of a level (the curve is steepest near
/// black), so the table gives the formula's level but for values within
/// that of a rounding edge.
const SRGB_TABLE_LEN: usize = 1 << 16;

/// The 8-bit sRGB level of each linear value `i / (SRGB_TABLE_LEN - 1)`.
fn srgb_table() -> &'static [u8] {
    static TABLE: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        (0..SRGB_TABLE_LEN)
            .map(|i| {
                let x = i as f64 / (SRGB_TABLE_LEN - 1) as f64;
                let s = if x <= 0.003_130_8 {
                    12.92 * x
                } else {
                    1.055 * x.powf(1.0 / 2.4) - 0.055
                };
                (s * 255.0 + 0.5) as u8
            })
            .collect()
    })
}

/// A linear image as 8-bit sRGB, `white` (times `2^-stops`) mapped to 255.
/// Rows in parallel, each value through one table look-up: the viewer
/// tone-maps a megapixel on every slider move.
pub fn display_linear(img: &RgbImage, white: f32, stops: f64) -> image::RgbImage {
    use rayon::prelude::*;
    let scale = (2f64.powf(stops) / white.max(f32::MIN_POSITIVE) as f64) as f32;
    let table = srgb_table();
    let top = (SRGB_TABLE_LEN - 1) as f32;
    let encode = |c: f32| -> u8 {
        // Not-a-number and infinities go to black, as before any table.
        let x = if c.is_finite() {
            (c * scale).clamp(0.0, 1.0)
        } else {
            0.0
        };
        table[(x * top + 0.5) as usize]
    };
    let (w, h) = (img.width, img.height);
    let mut out = vec![0u8; 3 * w * h];
    out.par_chunks_mut(3 * w.max(1))
        .zip(img.data.par_chunks(w.max(1)))
        .for_each(|(row, pixels)| {
            for (o, p) in row.chunks_exact_mut(3).zip(pixels) {
                o[0] = encode(p[0]);
                o[1] = encode(p[1]);
                o[2] = encode(p[2]);
            }
        });
    image::RgbImage::from_raw(w as u32, h as u32, out).expect("3 bytes per pixel")
}

/// The value at the `percentile` of a linear image's brightest channel:
/// the white a viewer scales to at exposure 0.
pub fn white_level(img: &RgbImage, percentile: f64) -> f32 {
    let mut v: Vec<f32> = img
        .data
        .iter()
        .map(|p| p.iter().copied().fold(0.0f32, f32::max))
        .filter(|x| x.is_finite() && *x > 0.0)
        .collect();
    if v.is_empty() {
        return 1.0;
    }
    let k = ((v.len() - 1) as f64 * percentile.clamp(0.0, 1.0)) as usize;
    *v.select_nth_unstable_by(k, f32::total_cmp).1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_is_srgb_of_the_scaled_value_within_a_level() {
        let formula = |x: f64| -> f64 {
            let x = x.clamp(0.0, 1.0);
            let s = if x <= 0.003_130_8 {
                12.92 * x
            } else {
                1.055 * x.powf(1.0 / 2.4) - 0.055
            };
            s * 255.0
        };
        let n = 4096;
        let mut img = RgbImage::new(n, 2);
        for i in 0..n {
            let x = (i as f32 / (n - 1) as f32).powi(3) * 1.2;
            img.data[i] = [x, x * 0.5, x * 0.01];
        }
        img.data[n] = [f32::NAN, f32::INFINITY, -1.0];
        img.data[n + 1] = [1e30, 2.0, 0.0];
        let white = 2.0;
        let out = display_linear(&img, white, 1.0);
        for i in 0..n {
            for c in 0..3 {
                let want = formula(img.data[i][c] as f64 / white as f64 * 2.0);
                let got = out.get_pixel(i as u32, 0).0[c] as f64;
                assert!((got - want).abs() <= 0.55, "{i}/{c}: {got} for {want:.3}");
            }
        }
        assert_eq!(
            out.get_pixel(0, 1).0,
            [0, 0, 0],
            "non-finite and negative: black"
        );
        assert_eq!(out.get_pixel(1, 1).0, [255, 255, 0]);
    }

    #[test]
    fn a_photograph_is_summarised_with_its_saturated_fraction() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("shot.png");
        // A 100x50 picture: left fifth at the top of the range.
        let img = image::ImageBuffer::<image::Rgb<u16>, _>::from_fn(100, 50, |x, _| {
            if x < 20 {
                image::Rgb([65535, 65535, 65535])
            } else {
                image::Rgb([(x * 300) as u16, 1000, 1000])
            }
        });
        img.save(&path).unwrap();
        let v = photo_view(&path).unwrap();
        assert!(
            (v.saturated_fraction - 0.2).abs() < 1e-9,
            "{}",
            v.saturated_fraction
        );
        assert_eq!(v.histogram.iter().sum::<u64>(), 5000);
        assert_eq!(v.histogram[63], 1000);
        assert_eq!(v.preview.dimensions(), (100, 50));
        // A raw photograph: its own white level (16000 above a black of
        // 512) marks saturation, flagged by the decoder.
        let raw = dir.path().join("raw.dng");
        // 10x5 cells, the first three columns at the white level.
        let (cw, ch) = (10usize, 5usize);
        let rgb: Vec<[u16; 3]> = (0..cw * ch)
            .map(|i| {
                if i % cw < 3 {
                    [16000, 16000, 16000]
                } else {
                    [8000, 2000, 2000]
                }
            })
            .collect();
        let data = camera_raw::mosaic(cw, ch, &rgb, [0, 1, 1, 2]);
        camera_raw::write_dng(
            &raw,
            &camera_raw::DngImage {
                width: 2 * cw as u32,
                height: 2 * ch as u32,
                cfa: [0, 1, 1, 2],
                data: &data,
                black: [512; 4],
                white: 16000,
                exposure_time: camera_raw::Fraction::of_label("1/125"),
                f_number: 8.0,
                iso: 100,
                make: "Canon",
                model: "Canon EOS 5D Mark II",
                unique_id: None,
            },
        )
        .unwrap();
        let v = photo_view(&raw).unwrap();
        assert_eq!(v.preview.dimensions(), (10, 5));
        assert!(
            (v.saturated_fraction - 0.3).abs() < 1e-9,
            "{}",
            v.saturated_fraction
        );
        assert_eq!(v.histogram[63], 15, "{:?}", v.histogram);
        let bad = dir.path().join("bad.png");
        std::fs::write(&bad, b"not a picture").unwrap();
        assert!(photo_view(&bad)
            .unwrap_err()
            .to_string()
            .contains("bad.png"));
    }

    #[test]
    fn bars_scale_to_the_tallest() {
        let s = bars_svg(&[1, 4, 2], &["a".into(), "b<".into()], 90, 50);
        assert!(s.contains("height=\"36.0\""), "{s}");
        assert!(s.contains("b&lt;"), "{s}");
    }
}
