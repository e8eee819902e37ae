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

/// Why a JPEG's EXIF cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ExifReadError {
    /// The file cannot be opened.
    #[error("{path}: {source}")]
    Open {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// It holds no EXIF block the reader understands.
    #[error("{path}: no readable EXIF: {source}")]
    Exif {
        /// The file.
        path: std::path::PathBuf,
        /// The EXIF reader's reason.
        source: exif::Error,
    },
}

/// An EXIF field that differs from what was asked.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ExifMismatch {
    /// The exposure time.
    #[error("EXIF exposure time {found:.6} s, asked {asked_label} ({asked_seconds} s)")]
    ExposureTime {
        /// Seconds in the EXIF.
        found: f64,
        /// The label asked (`1/125`).
        asked_label: String,
        /// Its seconds as the label says them.
        asked_seconds: f64,
    },
    /// The f-number.
    #[error("EXIF f-number {found}, asked {asked}")]
    Aperture {
        /// In the EXIF.
        found: f64,
        /// Asked.
        asked: f32,
    },
    /// The ISO.
    #[error("EXIF ISO {found}, asked {asked}")]
    Iso {
        /// In the EXIF.
        found: u32,
        /// Asked.
        asked: u32,
    },
}

/// Reads the exposure fields of a JPEG file.
pub fn read_exposure(path: &Path) -> Result<ExifExposure, ExifReadError> {
    let file = std::fs::File::open(path).map_err(|source| ExifReadError::Open {
        path: path.to_path_buf(),
        source,
    })?;
    let ex = exif::Reader::new()
        .read_from_container(&mut std::io::BufReader::new(file))
        .map_err(|source| ExifReadError::Exif {
            path: path.to_path_buf(),
            source,
        })?;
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
pub fn check(exif: &ExifExposure, asked: &ExposureSettings) -> Result<(), ExifMismatch> {
    if let Some(t) = exif.seconds {
        if !shutter_matches(t, asked.shutter) {
            return Err(ExifMismatch::ExposureTime {
                found: t,
                asked_label: asked.shutter.label().to_string(),
                asked_seconds: asked.shutter.label_seconds(),
            });
        }
    }
    if let Some(a) = exif.aperture {
        if (a / asked.aperture as f64 - 1.0).abs() > 0.03 {
            return Err(ExifMismatch::Aperture {
                found: a,
                asked: asked.aperture,
            });
        }
    }
    if let Some(i) = exif.iso {
        if i != asked.iso {
            return Err(ExifMismatch::Iso {
                found: i,
                asked: asked.iso,
            });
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
        let e = check(&slow, &asked).unwrap_err();
        assert!(matches!(e, ExifMismatch::ExposureTime { .. }), "{e:?}");
        assert!(
            e.to_string()
                .contains("exposure time 0.016667 s, asked 1/125"),
            "{e}"
        );
        let iso = ExifExposure {
            iso: Some(100),
            ..good
        };
        let e = check(&iso, &asked).unwrap_err();
        assert_eq!(
            e,
            ExifMismatch::Iso {
                found: 100,
                asked: 200
            }
        );
        assert_eq!(e.to_string(), "EXIF ISO 100, asked 200");
        let none = ExifExposure {
            seconds: None,
            aperture: None,
            iso: None,
        };
        assert!(check(&none, &asked).is_ok());
        let e = read_exposure(Path::new("/nonexistent.jpg")).unwrap_err();
        assert!(matches!(e, ExifReadError::Open { .. }), "{e:?}");
        assert!(e.to_string().starts_with("/nonexistent.jpg: "), "{e}");
    }
}
