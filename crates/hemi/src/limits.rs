//! Size limits for reading files that may be damaged or hostile.
//!
//! Every reader of the rig's file formats checks what a file *claims* (an
//! image header's width and height, a text file's length, a field file's
//! declared sizes) against these limits before it allocates anything for
//! it, so that a 1.5 KB file whose header claims 200000 x 200000 pixels is
//! refused with a message instead of aborting the process when the
//! allocation fails.
//!
//! The defaults leave room for every legitimate input: a 16384 x 8192
//! lat-long environment map is 2^27 pixels, a camera image or a monitor a
//! small fraction of that. `HEMI_MAX_PIXELS` in the environment raises or
//! lowers the pixel limit for the readers that use [`Limits::from_env`]
//! (all of them by default).

use crate::error::{Error, Result};
use std::io::Read;
use std::path::Path;

/// Default largest image, in pixels (2^27: a 16384 x 8192 environment map).
pub const MAX_PIXELS: u64 = 1 << 27;
/// Default largest decoded samples per pixel, over all channels of an EXR
/// (R, G, B, relvar and room for a renderer's extra channels).
pub const MAX_SAMPLES_PER_PIXEL: u64 = 16;
/// Samples per pixel allowed at the pixel limit itself (R, G, B and
/// relvar): all channels of one image together hold at most
/// `max_pixels x 4` samples, 2 GiB of float32 at the default limit.
pub const SAMPLES_AT_PIXEL_LIMIT: u64 = 4;
/// Default largest text file (manifest, response curve, header): 16 MiB, hundreds
/// of times what any of them holds.
pub const MAX_TEXT_BYTES: u64 = 16 << 20;
/// Environment variable overriding [`MAX_PIXELS`].
pub const PIXELS_ENV: &str = "HEMI_MAX_PIXELS";

/// What a reader accepts before it allocates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Largest image (width x height) any reader decodes.
    pub max_pixels: u64,
    /// Largest number of decoded samples per pixel, all channels together.
    pub max_samples_per_pixel: u64,
    /// Largest text file (TOML, JSON) read into memory.
    pub max_text_bytes: u64,
}

impl Default for Limits {
    fn default() -> Limits {
        Limits {
            max_pixels: MAX_PIXELS,
            max_samples_per_pixel: MAX_SAMPLES_PER_PIXEL,
            max_text_bytes: MAX_TEXT_BYTES,
        }
    }
}

impl Limits {
    /// The defaults, with the pixel limit taken from `HEMI_MAX_PIXELS` when
    /// it is set to a positive integer.
    pub fn from_env() -> Limits {
        let mut limits = Limits::default();
        if let Some(n) = std::env::var(PIXELS_ENV)
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
            .filter(|&n| n > 0)
        {
            limits.max_pixels = n;
        }
        limits
    }

    /// Largest file an image reader reads into memory: the image's
    /// uncompressed size at 16-bit RGBA, plus 16 MiB for metadata.
    pub fn max_image_file_bytes(&self) -> u64 {
        self.max_pixels.saturating_mul(8).saturating_add(16 << 20)
    }

    /// Refuses an image whose header claims more than
    /// [`Limits::max_pixels`]; `path` names the file in the error.
    pub fn check_pixels(&self, path: &Path, width: u64, height: u64) -> Result<()> {
        let pixels = width.saturating_mul(height);
        if pixels > self.max_pixels {
            return Err(Error::Image {
                path: path.into(),
                reason: format!(
                    "header claims {width} x {height} pixels ({pixels:.1e}), over the limit of {} pixels (set {PIXELS_ENV} to raise it)",
                    self.max_pixels, pixels = pixels as f64
                ),
            });
        }
        Ok(())
    }

    /// Refuses an image whose channels together hold more than
    /// [`Limits::max_samples_per_pixel`] samples per pixel, or more than
    /// [`SAMPLES_AT_PIXEL_LIMIT`] times the pixel limit in all.
    pub fn check_samples(&self, path: &Path, pixels: u64, samples: u64) -> Result<()> {
        let total = self.max_pixels.saturating_mul(SAMPLES_AT_PIXEL_LIMIT);
        let per_pixel = pixels.saturating_mul(self.max_samples_per_pixel);
        if samples > total || samples > per_pixel {
            return Err(Error::Image {
                path: path.into(),
                reason: format!(
                    "header claims {samples} samples (all channels) for {pixels} pixels, over the limit of {} per pixel and {total} in all",
                    self.max_samples_per_pixel
                ),
            });
        }
        Ok(())
    }

    /// Reads a whole file of at most `max` bytes, checking its length
    /// before reading and counting while reading (the file may grow).
    pub fn read_bounded(path: &Path, max: u64, what: &str) -> Result<Vec<u8>> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        let too_big = |len: u64| Error::Image {
            path: path.into(),
            reason: format!("{len} bytes is over the limit of {max} bytes for {what}"),
        };
        if len > max {
            return Err(too_big(len));
        }
        let mut bytes = Vec::with_capacity(len as usize);
        file.take(max + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| Error::io(path, e))?;
        if bytes.len() as u64 > max {
            return Err(too_big(bytes.len() as u64));
        }
        Ok(bytes)
    }

    /// Reads a UTF-8 text file of at most [`Limits::max_text_bytes`].
    pub fn read_text(&self, path: &Path) -> Result<String> {
        let bytes = Self::read_bounded(path, self.max_text_bytes, "a text file")?;
        String::from_utf8(bytes).map_err(|e| Error::Image {
            path: path.into(),
            reason: format!(
                "not UTF-8 text (invalid byte at offset {})",
                e.utf8_error().valid_up_to()
            ),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reported_header_is_refused_with_its_numbers() {
        let e = Limits::default()
            .check_pixels(Path::new("env.exr"), 200_000, 200_000)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("env.exr: header claims 200000 x 200000 pixels (4.0e10)"),
            "{e}"
        );
        assert!(e.contains("134217728"), "{e}");
        assert!(Limits::default()
            .check_pixels(Path::new("a"), 16384, 8192)
            .is_ok());
        assert!(Limits::default()
            .check_pixels(Path::new("a"), u64::MAX, u64::MAX)
            .is_err());
    }

    #[test]
    fn text_files_are_capped_before_reading() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.toml");
        std::fs::write(&path, vec![b'a'; 2000]).unwrap();
        let small = Limits {
            max_text_bytes: 1000,
            ..Limits::default()
        };
        let e = small.read_text(&path).unwrap_err().to_string();
        assert!(e.contains("big.toml") && e.contains("2000 bytes"), "{e}");
        assert_eq!(Limits::default().read_text(&path).unwrap().len(), 2000);
        std::fs::write(&path, [b'a', 0xff, b'b']).unwrap();
        let e = small.read_text(&path).unwrap_err().to_string();
        assert!(e.contains("offset 1"), "{e}");
    }

    #[test]
    fn sample_budget_counts_channels() {
        let l = Limits::default();
        assert!(l.check_samples(Path::new("a"), 100, 1600).is_ok());
        assert!(l.check_samples(Path::new("a"), 100, 1601).is_err());
        // A 16384 x 8192 map with R, G, B and relvar, not with a fifth channel.
        assert!(l
            .check_samples(Path::new("a"), MAX_PIXELS, 4 * MAX_PIXELS)
            .is_ok());
        let e = l
            .check_samples(Path::new("big.exr"), MAX_PIXELS, 5 * MAX_PIXELS)
            .unwrap_err()
            .to_string();
        assert!(e.contains("big.exr") && e.contains("in all"), "{e}");
    }
}
