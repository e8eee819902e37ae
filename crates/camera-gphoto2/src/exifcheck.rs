//! Checking a downloaded JPEG's EXIF against the settings that were asked.
//!
//! A camera that silently kept an old shutter speed, or a file that belongs
//! to another shot, shows here before it spoils a dataset.

use crate::matching::shutter_matches;
use devices::ExposureSettings;
use std::path::Path;

/// Exposure as a JPEG's EXIF records it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExifExposure {
    /// Exposure time in seconds.
    pub seconds: Option<f64>,
    /// F-number.
    pub aperture: Option<f64>,
    /// ISO.
    pub iso: Option<u32>,
}

/// Reads the exposure fields of a JPEG file.
pub fn read_exposure(path: &Path) -> Result<ExifExposure, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let ex = exif::Reader::new()
        .read_from_container(&mut std::io::BufReader::new(file))
        .map_err(|e| format!("{}: no readable EXIF: {e}", path.display()))?;
    let rational = |tag| {
        ex.get_field(tag, exif::In::PRIMARY)
            .and_then(|f| match &f.value {
                exif::Value::Rational(v) if !v.is_empty() && v[0].denom != 0 => Some(v[0].to_f64()),
                _ => None,
            })
    };
    let iso = ex
        .get_field(exif::Tag::PhotographicSensitivity, exif::In::PRIMARY)
        .and_then(|f| f.value.get_uint(0));
    Ok(ExifExposure {
        seconds: rational(exif::Tag::ExposureTime),
        aperture: rational(exif::Tag::FNumber),
        iso,
    })
}

/// Compares EXIF with what was asked; `Err` says which field differs.
/// Fields the camera did not write are not held against it.
pub fn check(exif: &ExifExposure, asked: &ExposureSettings) -> Result<(), String> {
    if let Some(t) = exif.seconds {
        if !shutter_matches(t, asked.shutter) {
            return Err(format!(
                "EXIF exposure time {t:.6} s, asked {} ({} s)",
                asked.shutter.label(),
                asked.shutter.label_seconds()
            ));
        }
    }
    if let Some(a) = exif.aperture {
        if (a / asked.aperture as f64 - 1.0).abs() > 0.03 {
            return Err(format!("EXIF f-number {a}, asked {}", asked.aperture));
        }
    }
    if let Some(i) = exif.iso {
        if i != asked.iso {
            return Err(format!("EXIF ISO {i}, asked {}", asked.iso));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use hemi::ShutterSpeed;

    #[test]
    fn mismatches_are_named() {
        let asked = ExposureSettings {
            shutter: ShutterSpeed::from_label("1/125").unwrap(),
            iso: 200,
            aperture: 5.6,
        };
        let good = ExifExposure {
            seconds: Some(0.008),
            aperture: Some(5.6),
            iso: Some(200),
        };
        assert!(check(&good, &asked).is_ok());
        let slow = ExifExposure {
            seconds: Some(1.0 / 60.0),
            ..good
        };
        assert!(check(&slow, &asked).unwrap_err().contains("exposure time"));
        let iso = ExifExposure {
            iso: Some(100),
            ..good
        };
        assert!(check(&iso, &asked).unwrap_err().contains("ISO"));
        let none = ExifExposure {
            seconds: None,
            aperture: None,
            iso: None,
        };
        assert!(check(&none, &asked).is_ok());
        assert!(read_exposure(Path::new("/nonexistent.jpg")).is_err());
    }
}
