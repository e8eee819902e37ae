//! The reader graded against independent decoders: DNG files of varied
//! size, pattern, levels and exposure, written by this crate, read by it
//! (through rawler) and by LibRaw (`raw-identify`, `unprocessed_raw` from
//! Debian's libraw-bin) and ExifTool; black levels, white level, exposure
//! metadata and every CFA value must agree.

use camera_raw::{DngImage, Fraction, BLUE, GREEN, RED};
use std::path::Path;
use std::process::Command;

fn tool(name: &str, args: &[&str], dir: &Path) -> String {
    let out = Command::new(name)
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| {
            panic!("`{name}` cannot run ({e}): install libraw-bin and libimage-exiftool-perl (scripts/setup.sh)")
        });
    assert!(
        out.status.success(),
        "{name} {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn line<'a>(text: &'a str, key: &str) -> &'a str {
    text.lines()
        .find_map(|l| l.trim().strip_prefix(key))
        .unwrap_or_else(|| panic!("no `{key}` in:\n{text}"))
        .trim()
}

/// LibRaw's unprocessed samples, from the 16-bit PGM `unprocessed_raw` writes.
fn pgm_samples(path: &Path) -> (usize, usize, Vec<u16>) {
    let bytes = std::fs::read(path).unwrap();
    let mut fields = Vec::new();
    let mut at = 0;
    while fields.len() < 4 {
        while bytes[at].is_ascii_whitespace() {
            at += 1;
        }
        let start = at;
        while !bytes[at].is_ascii_whitespace() {
            at += 1;
        }
        fields.push(String::from_utf8_lossy(&bytes[start..at]).into_owned());
    }
    at += 1;
    assert_eq!(fields[0], "P5");
    let (w, h): (usize, usize) = (fields[1].parse().unwrap(), fields[2].parse().unwrap());
    let data = bytes[at..]
        .chunks_exact(2)
        .map(|c| u16::from_be_bytes([c[0], c[1]]))
        .collect();
    (w, h, data)
}

#[test]
fn dng_reads_agree_with_libraw_and_exiftool() {
    let dir = tempfile::tempdir().unwrap();
    let patterns = [
        ([RED, GREEN, GREEN, BLUE], "RGGB"),
        ([BLUE, GREEN, GREEN, RED], "BGGR"),
        ([GREEN, RED, BLUE, GREEN], "GRBG"),
        ([GREEN, BLUE, RED, GREEN], "GBRG"),
    ];
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut next = move |n: u64| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state % n
    };
    for case in 0..8u32 {
        let (cfa, name) = patterns[case as usize % 4];
        // LibRaw refuses images under 22 photosites a side.
        let w = 2 * (12 + next(40) as u32);
        let h = 2 * (12 + next(30) as u32);
        let bits = [12u32, 14, 16][case as usize % 3];
        let white = ((1u32 << bits) - 1 - next(300) as u32) as u16;
        let base = next(3000) as u16;
        let black = [0, 1, 2, 3].map(|k| base + k * next(5) as u16);
        let data: Vec<u16> = (0..w * h).map(|_| next(white as u64 + 1) as u16).collect();
        let exposure = [
            Fraction { num: 1, denom: 125 },
            Fraction { num: 3, denom: 10 },
            Fraction { num: 30, denom: 1 },
            Fraction {
                num: 1,
                denom: 8000,
            },
        ][case as usize % 4];
        let f_number = [2.8f32, 8.0, 11.0, 5.6][case as usize % 4];
        let iso = [100u16, 200, 1600, 6400][(case as usize / 2) % 4];
        let image = DngImage {
            width: w,
            height: h,
            cfa,
            data: &data,
            black,
            white,
            exposure_time: exposure,
            f_number,
            iso,
            make: "Canon",
            model: "EOS Test",
            unique_id: Some(case as u128),
        };
        let file = format!("case{case}.dng");
        let path = dir.path().join(&file);
        camera_raw::write_dng(&path, &image).unwrap();
        let ours = camera_raw::read_raw(&path, &hemi::Limits::default()).unwrap();
        let ctx = format!("case {case} ({name}, {w}x{h}, black {black:?}, white {white})");
        assert_eq!(ours.cfa, cfa, "{ctx}");
        assert_eq!(ours.black, black.map(f32::from), "{ctx}");
        assert_eq!(ours.white, [white as f32; 4], "{ctx}");
        assert_eq!(ours.exposure_time, Some(exposure), "{ctx}");
        assert_eq!(ours.iso, Some(iso as u32), "{ctx}");
        assert_eq!(ours.f_number, Some(f_number), "{ctx}");

        let id = tool("raw-identify", &["-v", &file], dir.path());
        let pattern = line(&id, "Filter pattern:");
        assert!(pattern.starts_with(name), "{ctx}: LibRaw sees {pattern}");
        let cblack: Vec<f32> = line(&id, "cblack[6 .. 9]:")
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect();
        assert_eq!(cblack, ours.black.to_vec(), "{ctx}");
        assert_eq!(line(&id, "ISO speed:"), iso.to_string(), "{ctx}");
        let shutter = line(&id, "Shutter:");
        let libraw_seconds = match shutter.strip_prefix("1/") {
            Some(d) => 1.0 / d.parse::<f64>().unwrap(),
            None => shutter.trim_end_matches(" sec").parse::<f64>().unwrap(),
        };
        let seconds = ours.exposure_time.unwrap().seconds().unwrap();
        assert!(
            (libraw_seconds / seconds - 1.0).abs() < 0.02,
            "{ctx}: {shutter}"
        );
        let aperture: f32 = line(&id, "Aperture: f/").parse().unwrap();
        assert!((aperture - f_number).abs() < 0.05, "{ctx}: f/{aperture}");

        let exif = tool(
            "exiftool",
            &["-s", "-s", "-WhiteLevel", "-BlackLevel", &file],
            dir.path(),
        );
        assert_eq!(line(&exif, "WhiteLevel:"), white.to_string(), "{ctx}");

        tool("unprocessed_raw", &["-q", &file], dir.path());
        let (lw, lh, samples) = pgm_samples(&dir.path().join(format!("{file}.pgm")));
        assert_eq!((lw, lh), (ours.width, ours.height), "{ctx}");
        assert_eq!(samples, ours.data, "{ctx}: CFA values differ from LibRaw's");
        assert_eq!(samples, data, "{ctx}");
    }
}
