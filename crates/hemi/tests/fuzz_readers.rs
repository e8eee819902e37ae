//! Fuzz campaigns for hemi's readers of untrusted files: OpenEXR images
//! (dataset images and environment maps), Radiance `.hdr` environment maps
//! and dataset manifests. See `support/fuzz.rs` for what each asserts;
//! `cargo test -p hemi --test fuzz_readers -- --ignored` runs the long
//! campaigns (`FUZZ_ITERATIONS` mutants each, 200000 by default).

#[path = "support/fuzz.rs"]
mod fuzz;

use fuzz::Outcome;
use hemi::image::ExrPrecision;
use hemi::{DatasetManifest, EnvMap, Hemicube, Limits, PatchGrid, PatternSet, RgbImage, Side};
use std::path::Path;

/// Small enough that no legitimate decode of a seed-sized header comes
/// near [`fuzz::MAX_ALLOCATION`], large enough for every seed.
fn limits() -> Limits {
    Limits {
        max_pixels: 1 << 16,
        ..Limits::default()
    }
}

/// Seeds written by `RgbImage::write_exr`: float with variance and
/// metadata, half without.
fn exr_seeds(dir: &Path) -> Vec<Vec<u8>> {
    let mut img = RgbImage::new(12, 9);
    for (i, p) in img.data.iter_mut().enumerate() {
        *p = [i as f32 * 0.1, 1e4 / (1 + i) as f32, -0.01];
    }
    img.relvar = Some((0..108).map(|i| i as f32 * 1e-3).collect());
    img.meta.insert("hemi.side".into(), "back".into());
    img.meta.insert("hemi.pattern".into(), "grad045".into());
    let mut seeds = Vec::new();
    for precision in [ExrPrecision::F32, ExrPrecision::F16] {
        let path = dir.join("seed.exr");
        img.write_exr(&path, precision).expect("seed");
        seeds.push(std::fs::read(&path).expect("seed"));
        img.relvar = None;
    }
    seeds
}

/// A Radiance seed of the sizes that the encoder writes flat (narrow) and
/// run-length coded (8 to 32767 wide).
fn radiance_seeds() -> Vec<Vec<u8>> {
    [(5usize, 3usize), (16, 6)]
        .iter()
        .map(|&(w, h)| {
            let pixels: Vec<image::Rgb<f32>> = (0..w * h)
                .map(|i| image::Rgb([i as f32, 0.5, 1e3]))
                .collect();
            let mut out = Vec::new();
            image::codecs::hdr::HdrEncoder::new(&mut out)
                .encode(&pixels, w, h)
                .expect("seed");
            out
        })
        .collect()
}

fn manifest_seed(dir: &Path) -> Vec<u8> {
    let geometry = Hemicube::default().with_grid(PatchGrid { nu: 2, nv: 2 });
    let mut m = DatasetManifest::new(geometry, PatternSet::Report9, "fuzz seed");
    m.sides.push(hemi::SideEntry {
        side: Side::Back,
        complete: true,
        calibration: Some("../calibration/back.json".into()),
        dark_patches: vec![1, 3],
    });
    m.save(dir).expect("seed");
    std::fs::read(dir.join(hemi::dataset::MANIFEST_FILE)).expect("seed")
}

fn exr_campaign(n: usize) -> fuzz::Tally {
    let dir = fuzz::scratch();
    let seeds = exr_seeds(dir.path());
    let limits = limits();
    fuzz::campaign("exr", &seeds, n, 0xE8, "case.exr", |bytes| {
        let path = fuzz::put(dir.path(), "case.exr", bytes);
        match RgbImage::read_exr_with(&path, &limits) {
            Ok(img) => {
                assert_eq!(img.data.len(), img.width * img.height);
                assert!(img.all_finite(), "accepted a non-finite image");
                Outcome::Accepted
            }
            Err(e) => Outcome::Refused(e.to_string()),
        }
    })
}

fn radiance_campaign(n: usize) -> fuzz::Tally {
    let dir = fuzz::scratch();
    let limits = limits();
    fuzz::campaign(
        "radiance",
        &radiance_seeds(),
        n,
        0x4D,
        "case.hdr",
        |bytes| {
            let path = fuzz::put(dir.path(), "case.hdr", bytes);
            match EnvMap::load_with(&path, &limits) {
                Ok(map) => {
                    assert_eq!(map.data.len(), map.width * map.height);
                    Outcome::Accepted
                }
                Err(e) => Outcome::Refused(e.to_string()),
            }
        },
    )
}

fn manifest_campaign(n: usize) -> fuzz::Tally {
    let dir = fuzz::scratch();
    let seeds = vec![manifest_seed(dir.path())];
    fuzz::campaign("manifest", &seeds, n, 0x3A, "dataset.toml", |bytes| {
        fuzz::put(dir.path(), hemi::dataset::MANIFEST_FILE, bytes);
        match DatasetManifest::load(dir.path()) {
            Ok(m) => {
                // What readers do next with a manifest: list its images.
                for s in &m.sides {
                    assert!(m.expected_images(s).len() <= 64 * 64 * 11);
                }
                Outcome::Accepted
            }
            Err(e) => Outcome::Refused(e.to_string()),
        }
    })
}

#[test]
fn exr_reader_survives_mutants() {
    let n = fuzz::iterations(50_000);
    fuzz::check(exr_campaign(n), n);
}

#[test]
fn radiance_reader_survives_mutants() {
    let n = fuzz::iterations(50_000);
    fuzz::check(radiance_campaign(n), n);
}

#[test]
fn manifest_reader_survives_mutants() {
    let n = fuzz::iterations(50_000);
    fuzz::check(manifest_campaign(n), n);
}

#[test]
#[ignore = "long campaign: FUZZ_ITERATIONS mutants per reader"]
fn long_campaigns() {
    let n = fuzz::iterations(200_000);
    for t in [exr_campaign(n), radiance_campaign(n), manifest_campaign(n)] {
        assert_eq!(t.cases, n);
    }
}
