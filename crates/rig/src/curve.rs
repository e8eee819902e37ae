//! The camera's response curve calibrated by the plan: when the body
//! delivers JPEGs and `[camera] response_curve` names no curve, the plan
//! begins with a bracket of [`curve_picture`] on the monitor (camera aimed
//! at it), and [`recover`] turns those photographs into the session's
//! curve, `<session>/response-curve.json` ([`CURVE_FILE`]), which every
//! later merge of the session uses and names (`hdr.curve` in each merged
//! image).
//!
//! A RAW+JPEG body gives both files of every photograph: the raws' measured
//! exposure times pin the curve's exponent
//! ([`hdr::ResponseCurve::recover_with_linear_reference`]), which 8-bit data
//! alone leaves free.

use devices::Picture;
use std::path::{Path, PathBuf};

/// Whether a photograph's file is a JPEG (by its extension, as cameras
/// name them).
pub(crate) fn is_jpeg(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg"))
}

/// The session's calibrated curve, relative to the session directory.
pub const CURVE_FILE: &str = "response-curve.json";

/// Smallest tile of [`curve_picture`] in monitor pixels: the camera must
/// see the inside of each tile, away from the blur of its edges.
const MIN_TILE_PX: u32 = 4;
/// Most tiles per row and column (256 levels at most).
const MAX_TILES: u32 = 16;

/// A calibration of the response curve that gave no curve.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CurveError {
    /// The bracket holds no JPEG: nothing to recover a curve from.
    #[error(
        "the response-curve bracket has no JPEG among {files} file(s); is the body shooting JPEG?"
    )]
    NoJpeg {
        /// Files of the bracket.
        files: usize,
    },
    /// Reading the photographs or recovering the curve failed (hdr's
    /// self-check refuses a bracket that cannot determine the curve).
    #[error("the response-curve bracket cannot determine the camera's curve: {source}; check that the camera sees the whole monitor, or name a curve with `[camera] response_curve = \"cam.json\"`")]
    Recovery {
        /// hdr's reason.
        #[from]
        source: hdr::Error,
    },
    /// The curve could not be written.
    #[error("{path}: {reason}")]
    Save {
        /// The curve file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// The picture of the curve's bracket: a ramp of drive levels in tiles of
/// at least 4 pixels, from black to white in raster order, as
/// many levels as the monitor has room for (up to 256): with the monitor's
/// own range of about 10 stops and the bracket's, every JPEG level is seen
/// in two or more exposures.
pub fn curve_picture((w, h): (u32, u32)) -> Picture {
    let nx = (w / MIN_TILE_PX).clamp(1, MAX_TILES);
    let ny = (h / MIN_TILE_PX).clamp(1, MAX_TILES);
    let n = (nx * ny).max(2);
    let mut picture = Picture::black(w, h);
    for y in 0..h {
        for x in 0..w {
            let tile = (y * ny / h.max(1)) * nx + x * nx / w.max(1);
            let level = (tile * 255 / (n - 1)).min(255) as u8;
            picture.data[(y * w + x) as usize] = [level; 3];
        }
    }
    picture
}

/// The curve from the files of the curve's bracket: its JPEGs, with the
/// raws among `files` (a RAW+JPEG body) as the linear reference that pins
/// the exponent. With `repeat`, the picture photographed again at one of
/// the bracket's speeds, the camera's 8-bit noise is measured from the
/// pair and stored with the curve ([`hdr::MeasuredNoise`]); a pair that
/// cannot measure it (or none, in sessions from before the repeat) leaves
/// the merges with the sensor model's noise, and says so in the log.
pub fn recover(files: &[PathBuf], repeat: &[PathBuf]) -> Result<hdr::ResponseCurve, CurveError> {
    let (jpegs, raws): (Vec<PathBuf>, Vec<PathBuf>) =
        files.iter().cloned().partition(|p| is_jpeg(p));
    if jpegs.is_empty() {
        return Err(CurveError::NoJpeg { files: files.len() });
    }
    let read = hdr::ReadOptions::default();
    let shots = hdr::read_bracket(&jpegs, None, &read)?;
    let options = hdr::CalibrateOptions::default();
    let mut curve = if raws.is_empty() {
        hdr::ResponseCurve::recover(&shots, &options)?
    } else {
        let reference = hdr::read_bracket(&raws, None, &read)?;
        hdr::ResponseCurve::recover_with_linear_reference(&shots, &reference, &options)?
    };
    match measure_noise(&shots, repeat, &curve, &read) {
        Ok(Some(noise)) => curve.noise = Some(noise),
        Ok(None) => tracing::warn!(
            "the response-curve bracket has no repeated photograph: merges state the sensor model's noise"
        ),
        Err(e) => tracing::warn!(
            error = %e,
            "the camera's noise could not be measured from the repeated photograph: merges state the sensor model's noise"
        ),
    }
    Ok(curve)
}

/// Levels left out of the noise measurement at either end: their noise is
/// cut off by black and white.
const NOISE_DARK_LEVEL: u8 = 2;
const NOISE_SATURATION_LEVEL: u8 = 250;

/// The noise from the repeated JPEG and the bracket's JPEG of the same
/// exposure; `None` without a repeated JPEG.
fn measure_noise(
    bracket: &[hdr::Shot],
    repeat: &[PathBuf],
    curve: &hdr::ResponseCurve,
    read: &hdr::ReadOptions,
) -> Result<Option<hdr::MeasuredNoise>, hdr::Error> {
    let Some(again) = repeat.iter().find(|p| is_jpeg(p)) else {
        return Ok(None);
    };
    let again = hdr::read_shot(again, read)?;
    let same = bracket
        .iter()
        .min_by(|a, b| {
            let d = |s: &hdr::Shot| (s.exposure.seconds / again.exposure.seconds).ln().abs();
            d(a).total_cmp(&d(b))
        })
        .expect("a recovered bracket has shots");
    hdr::MeasuredNoise::measure(
        same,
        &again,
        curve,
        NOISE_DARK_LEVEL,
        NOISE_SATURATION_LEVEL,
    )
    .map(Some)
}

/// Writes `curve` to `path` in one step (a crash leaves the old file or
/// the new one, never half of one).
pub fn save(curve: &hdr::ResponseCurve, path: &Path) -> Result<(), CurveError> {
    curve.save(path).map_err(|e| CurveError::Save {
        path: path.into(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdr::synth::{radiance_ramp, SynthCamera};

    fn bracket(dir: &Path, flat: bool, raw: bool) -> Vec<PathBuf> {
        bracket_of(dir, (64, 16), flat, raw)
    }

    fn bracket_of(dir: &Path, (w, h): (usize, usize), flat: bool, raw: bool) -> Vec<PathBuf> {
        let cam = SynthCamera::new(w, h);
        let truth = ramp(w, h, flat);
        let mut files = Vec::new();
        for (k, label) in ["1/250", "1/60", "1/15", "1/4"].iter().enumerate() {
            let s = hemi::ShutterSpeed::from_label(label).unwrap();
            let p = dir.join(format!("shot{k}.jpg"));
            std::fs::write(&p, cam.jpeg(&truth, s, s.seconds(), k as u64).unwrap()).unwrap();
            files.push(p);
            if raw {
                let stem = format!("shot{k}");
                files.push(
                    cam.write_raw(&truth, s, s.seconds(), k as u64, dir, &stem)
                        .unwrap(),
                );
            }
        }
        files
    }

    fn ramp(w: usize, h: usize, flat: bool) -> Vec<[f64; 3]> {
        if flat {
            radiance_ramp(w, h, 10.0, 10.0)
        } else {
            radiance_ramp(w, h, 0.5, 2000.0)
        }
    }

    #[test]
    fn a_repeated_photograph_measures_the_noise_the_curve_then_carries() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (256, 64);
        let files = bracket_of(dir.path(), (w, h), false, false);
        let cam = SynthCamera::new(w, h);
        let s = hemi::ShutterSpeed::from_label("1/60").unwrap();
        let again = dir.path().join("again.jpg");
        let jpeg = cam.jpeg(&ramp(w, h, false), s, s.seconds(), 99).unwrap();
        std::fs::write(&again, jpeg).unwrap();
        let curve = recover(&files, std::slice::from_ref(&again)).unwrap();
        let noise = curve.noise.clone().expect("noise measured");
        noise.validate().unwrap();
        assert!(noise.levels_used.iter().all(|&n| n >= 8), "{noise:?}");
        let path = dir.path().join(CURVE_FILE);
        save(&curve, &path).unwrap();
        let loaded = hdr::ResponseCurve::load(&path).unwrap().noise.unwrap();
        for (a, b) in [
            (loaded.encoding, noise.encoding),
            (loaded.read, noise.read),
            (loaded.shot, noise.shot),
        ] {
            for c in 0..3 {
                assert!(
                    (a[c] - b[c]).abs() <= 1e-12 * b[c].abs(),
                    "{loaded:?} vs {noise:?}"
                );
            }
        }
        // The same bracket without the repeat carries none.
        assert!(recover(&files, &[]).unwrap().noise.is_none());
        // A repeat that is the same file is no measurement: the curve is
        // still recovered, without noise.
        let same = files[1].clone();
        assert!(recover(&files, &[same]).unwrap().noise.is_none());
    }

    #[test]
    fn a_wide_bracket_gives_a_curve_and_raws_pin_its_exponent() {
        let dir = tempfile::tempdir().unwrap();
        let jpeg = recover(&bracket(dir.path(), false, false), &[]).unwrap();
        assert!(!jpeg.exponent_pinned);
        let both = recover(&bracket(dir.path(), false, true), &[]).unwrap();
        assert!(both.exponent_pinned);
        let path = dir.path().join(CURVE_FILE);
        save(&both, &path).unwrap();
        assert_eq!(hdr::ResponseCurve::load(&path).unwrap().id, both.id);
    }

    #[test]
    fn a_flat_bracket_is_refused_with_what_to_do() {
        let dir = tempfile::tempdir().unwrap();
        let e = recover(&bracket(dir.path(), true, false), &[])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("cannot determine") && e.contains("response_curve"),
            "{e}"
        );
        let raws: Vec<PathBuf> = bracket(dir.path(), false, true)
            .into_iter()
            .filter(|p| !is_jpeg(p))
            .collect();
        assert!(matches!(
            recover(&raws, &[]),
            Err(CurveError::NoJpeg { files: 4 })
        ));
    }

    #[test]
    fn the_picture_ramps_through_the_levels_in_tiles() {
        let p = curve_picture((32, 24));
        let mut levels: Vec<u8> = p.data.iter().map(|v| v[0]).collect();
        levels.sort();
        levels.dedup();
        assert_eq!(levels.len(), 48);
        assert_eq!((levels[0], levels[47]), (0, 255));
        // Tiles of 4x4 pixels.
        assert_eq!(p.data[0], p.data[3 * 32 + 3]);
        assert_ne!(p.data[0], p.data[4]);
    }
}
