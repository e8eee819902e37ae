//! A TIFF's first directory checked against the file's length before the
//! decoder sees it.
//!
//! The `tiff` decoder reserves room for each directory entry's values from
//! the entry's count while it opens the file, before any limit set through
//! `image` applies (its own cap is 256 MiB per entry). A count can never
//! honestly describe more bytes than the file holds, so entries that do are
//! refused here, naming the tag.

use crate::error::{Error, Result};
use std::path::Path;

/// Bytes per value of a TIFF field type; unknown types count as one byte.
fn type_size(field_type: u16) -> u64 {
    match field_type {
        3 | 8 => 2,
        4 | 9 | 11 | 13 => 4,
        5 | 10 | 12 | 16 | 17 | 18 => 8,
        _ => 1,
    }
}

/// Little- or big-endian reads within `bytes`.
struct Fields<'a> {
    bytes: &'a [u8],
    little: bool,
}

impl Fields<'_> {
    fn get<const N: usize>(&self, at: u64) -> Option<[u8; N]> {
        let at = usize::try_from(at).ok()?;
        let mut b: [u8; N] = self.bytes.get(at..at.checked_add(N)?)?.try_into().ok()?;
        if !self.little {
            b.reverse();
        }
        Some(b)
    }
    fn u16(&self, at: u64) -> Option<u16> {
        self.get::<2>(at).map(u16::from_le_bytes)
    }
    fn u32(&self, at: u64) -> Option<u32> {
        self.get::<4>(at).map(u32::from_le_bytes)
    }
    fn u64(&self, at: u64) -> Option<u64> {
        self.get::<8>(at).map(u64::from_le_bytes)
    }
}

/// Refuses a TIFF (classic or BigTIFF) whose first directory, or one of
/// its entries' value counts, claims more bytes than the file has. Files
/// too damaged to find the directory are left to the decoder, which
/// reports them without reserving anything.
pub fn check_first_directory(path: &Path, bytes: &[u8]) -> Result<()> {
    let little = match bytes.get(..2) {
        Some(b"II") => true,
        Some(b"MM") => false,
        _ => return Ok(()),
    };
    let f = Fields { bytes, little };
    let len = bytes.len() as u64;
    let big = f.u16(2) == Some(43);
    let (ifd, count_size, entry_size) = if big {
        (f.u64(8), 8u64, 20u64)
    } else {
        (f.u32(4).map(u64::from), 2, 12)
    };
    let Some(ifd) = ifd else { return Ok(()) };
    let entries = if big {
        f.u64(ifd)
    } else {
        f.u16(ifd).map(u64::from)
    };
    let Some(entries) = entries else {
        return Ok(());
    };
    let bad = |reason: String| Err(Error::bad_shot(path, format!("TIFF directory: {reason}")));
    if entries.saturating_mul(entry_size) > len.saturating_sub(ifd + count_size) {
        return bad(format!(
            "{entries} entries at byte {ifd} run past the end of the {len}-byte file"
        ));
    }
    for k in 0..entries {
        let at = ifd + count_size + k * entry_size;
        let (Some(tag), Some(field_type)) = (f.u16(at), f.u16(at + 2)) else {
            break;
        };
        let count = if big {
            f.u64(at + 4)
        } else {
            f.u32(at + 4).map(u64::from)
        };
        let claimed = count.unwrap_or(0).saturating_mul(type_size(field_type));
        if claimed > len {
            return bad(format!(
                "tag {tag} claims {claimed} bytes of values, more than the {len}-byte file holds"
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiff() -> Vec<u8> {
        let img = image::RgbImage::from_pixel(5, 4, image::Rgb([1, 2, 3]));
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Tiff).unwrap();
        out.into_inner()
    }

    /// An uncompressed 16-bit RGB TIFF with the whole image in one strip
    /// (as raw converters write them), little-endian.
    fn single_strip_rgb16(w: u32, h: u32) -> Vec<u8> {
        let strip = w * h * 6;
        let entries: [(u16, u16, u32, u32); 10] = [
            (256, 4, 1, w),
            (257, 4, 1, h),
            (258, 3, 3, 8 + 2 + 10 * 12 + 4), // bits per sample, stored after the directory
            (259, 3, 1, 1),
            (262, 3, 1, 2),
            (273, 4, 1, 8 + 2 + 10 * 12 + 4 + 6),
            (277, 3, 1, 3),
            (278, 4, 1, h),
            (279, 4, 1, strip),
            (284, 3, 1, 1),
        ];
        let mut out = b"II*\0".to_vec();
        out.extend_from_slice(&8u32.to_le_bytes());
        out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
        for (tag, ty, count, value) in entries {
            out.extend_from_slice(&tag.to_le_bytes());
            out.extend_from_slice(&ty.to_le_bytes());
            out.extend_from_slice(&count.to_le_bytes());
            if ty == 3 && count == 1 {
                out.extend_from_slice(&(value as u16).to_le_bytes());
                out.extend_from_slice(&[0, 0]);
            } else {
                out.extend_from_slice(&value.to_le_bytes());
            }
        }
        out.extend_from_slice(&0u32.to_le_bytes());
        for _ in 0..3 {
            out.extend_from_slice(&16u16.to_le_bytes());
        }
        out.extend((0..strip).map(|i| (i % 251) as u8));
        out
    }

    #[test]
    fn a_single_strip_as_large_as_the_image_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("one-strip.tiff");
        std::fs::write(&path, single_strip_rgb16(1024, 768)).unwrap();
        let options = crate::ReadOptions {
            seconds: Some(0.01),
            ..Default::default()
        };
        let shot = crate::read_shot(&path, &options).unwrap();
        assert_eq!((shot.width, shot.height), (1024, 768));
        match shot.pixels {
            crate::Pixels::Linear16 { data, .. } => assert_eq!(data.len(), 3 * 1024 * 768),
            other => panic!("read as {}", other.kind()),
        }
    }

    #[test]
    fn honest_files_pass_and_lying_counts_are_refused() {
        let mut bytes = tiff();
        assert!(check_first_directory(Path::new("a.tiff"), &bytes).is_ok());
        let ifd = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
        // The first entry's count, made absurd.
        bytes[ifd + 2 + 4..ifd + 2 + 8].copy_from_slice(&0x0100_0000u32.to_le_bytes());
        let e = check_first_directory(Path::new("a.tiff"), &bytes)
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.tiff") && e.contains("more than the"), "{e}");
        bytes[ifd..ifd + 2].copy_from_slice(&0xFFFFu16.to_le_bytes());
        let e = check_first_directory(Path::new("a.tiff"), &bytes)
            .unwrap_err()
            .to_string();
        assert!(e.contains("65535 entries"), "{e}");
        assert!(check_first_directory(Path::new("a.tiff"), b"MM\0*").is_ok());
    }
}
