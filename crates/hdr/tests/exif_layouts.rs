//! EXIF as cameras and common tools really write it, built byte by byte
//! here (not with the EXIF library the reader uses): a sub-IFD that ends
//! without its next-IFD offset, an Exif IFD with a non-zero next-IFD
//! offset, both read as other readers read them; and the three ways an
//! exposure time can be missing, each with its own message: no EXIF at all,
//! EXIF that cannot be read, EXIF without the time. `--times` gives the
//! time for any of them.

use std::path::{Path, PathBuf};

/// A small grey JPEG with no EXIF.
fn plain_jpeg() -> Vec<u8> {
    let mut out = Vec::new();
    let img = image::RgbImage::from_pixel(16, 8, image::Rgb([120, 128, 136]));
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(&img)
        .unwrap();
    out
}

/// `jpeg` with an APP1 `Exif` segment holding `tiff`.
fn with_app1(jpeg: &[u8], tiff: &[u8]) -> Vec<u8> {
    let len = (2 + 6 + tiff.len()) as u16;
    let mut out = jpeg[..2].to_vec();
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&len.to_be_bytes());
    out.extend_from_slice(b"Exif\0\0");
    out.extend_from_slice(tiff);
    out.extend_from_slice(&jpeg[2..]);
    out
}

/// How the Exif sub-IFD ends.
#[derive(Clone, Copy)]
enum SubIfdEnd {
    /// With a zero next-IFD offset, as the standard says.
    Standard,
    /// Without the four bytes of the offset: the block ends with the last
    /// entry's value.
    NoNextOffset,
    /// With a non-zero offset pointing back at IFD0.
    NonZeroNext,
}

/// A big-endian TIFF block: IFD0 with one pointer to the Exif IFD, which
/// holds `ExposureTime = num/den` (when `time` is set) and `FNumber = 8`.
fn exif_tiff(time: Option<(u32, u32)>, end: SubIfdEnd) -> Vec<u8> {
    let be16 = |v: u16| v.to_be_bytes();
    let be32 = |v: u32| v.to_be_bytes();
    let mut t = Vec::new();
    t.extend_from_slice(b"MM\0\x2a");
    t.extend_from_slice(&be32(8)); // IFD0 at 8
                                   // IFD0: one entry, ExifIFDPointer (0x8769, LONG, 1).
    t.extend_from_slice(&be16(1));
    t.extend_from_slice(&be16(0x8769));
    t.extend_from_slice(&be16(4));
    t.extend_from_slice(&be32(1));
    let exif_ifd = 8 + 2 + 12 + 4;
    t.extend_from_slice(&be32(exif_ifd));
    t.extend_from_slice(&be32(0)); // no IFD1
    assert_eq!(t.len() as u32, exif_ifd);
    // Exif IFD: entries, then (maybe) the next-IFD offset, then values.
    let mut entries: Vec<(u16, u32, u32)> = Vec::new(); // tag, num, den
    if let Some((n, d)) = time {
        entries.push((0x829A, n, d)); // ExposureTime
    }
    entries.push((0x829D, 8, 1)); // FNumber
    let has_next = !matches!(end, SubIfdEnd::NoNextOffset);
    let values_at = exif_ifd + 2 + 12 * entries.len() as u32 + if has_next { 4 } else { 0 };
    t.extend_from_slice(&be16(entries.len() as u16));
    for (i, (tag, _, _)) in entries.iter().enumerate() {
        t.extend_from_slice(&be16(*tag));
        t.extend_from_slice(&be16(5)); // RATIONAL
        t.extend_from_slice(&be32(1));
        t.extend_from_slice(&be32(values_at + 8 * i as u32));
    }
    match end {
        SubIfdEnd::Standard => t.extend_from_slice(&be32(0)),
        SubIfdEnd::NonZeroNext => t.extend_from_slice(&be32(8)),
        SubIfdEnd::NoNextOffset => {}
    }
    for (_, n, d) in &entries {
        t.extend_from_slice(&be32(*n));
        t.extend_from_slice(&be32(*d));
    }
    t
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn read(path: &Path) -> Result<hdr::Shot, String> {
    hdr::read_shot(path, &hdr::ReadOptions::default()).map_err(|e| e.to_string())
}

#[test]
fn layouts_other_readers_accept_give_the_exposure_time() {
    let dir = tempfile::tempdir().unwrap();
    for (name, end) in [
        ("standard.jpg", SubIfdEnd::Standard),
        ("no-next-offset.jpg", SubIfdEnd::NoNextOffset),
        ("non-zero-next.jpg", SubIfdEnd::NonZeroNext),
    ] {
        let p = write(
            dir.path(),
            name,
            &with_app1(&plain_jpeg(), &exif_tiff(Some((1, 125)), end)),
        );
        let shot = read(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(shot.exposure.label.as_deref(), Some("1/125"), "{name}");
        assert_eq!(shot.exposure.seconds, 2f64.powi(-7), "{name}");
        assert_eq!(shot.exposure.aperture, Some(8.0), "{name}");
    }
}

#[test]
fn three_missing_times_three_messages() {
    let dir = tempfile::tempdir().unwrap();
    let none = write(dir.path(), "none.jpg", &plain_jpeg());
    let garbage = write(
        dir.path(),
        "garbage.jpg",
        &with_app1(&plain_jpeg(), b"XX\0\x2a\0\0\0\x08not a tiff at all"),
    );
    let no_time = write(
        dir.path(),
        "no-time.jpg",
        &with_app1(&plain_jpeg(), &exif_tiff(None, SubIfdEnd::Standard)),
    );
    let e = read(&none).unwrap_err();
    assert!(e.contains("none.jpg") && e.contains("no EXIF block"), "{e}");
    let e = read(&garbage).unwrap_err();
    assert!(
        e.contains("garbage.jpg") && e.contains("EXIF block cannot be read ("),
        "{e}"
    );
    let e = read(&no_time).unwrap_err();
    assert!(
        e.contains("no-time.jpg") && e.contains("EXIF block has no exposure time"),
        "{e}"
    );
    for e in [read(&none), read(&garbage), read(&no_time)] {
        assert!(e.unwrap_err().contains("--times"));
    }
    // Given explicitly, the time reads for every one of them.
    let shots = hdr::read_bracket(
        &[none, garbage, no_time],
        Some(&[0.01, 0.04, 0.16]),
        &hdr::ReadOptions::default(),
    )
    .unwrap();
    let times: Vec<f64> = shots.iter().map(|s| s.exposure.seconds).collect();
    assert_eq!(times, [0.01, 0.04, 0.16]);
}
