//! Fuzz campaigns for the reflectance-field reader and the fit's resume
//! tiles. Mutants come in three kinds: damaged bytes as they are (the
//! checksum refuses nearly all), damaged bytes with the checksum redone,
//! and a damaged header text with its length and the checksum redone (what
//! a careful attacker writes). A valid checksum over altered content is
//! accepted by design; such fields must then relight to finite values.
//! See hemi's `support/fuzz.rs` for what each campaign asserts;
//! `-- --ignored` runs the long campaigns.

#[path = "../../hemi/tests/support/fuzz.rs"]
mod fuzz;

use fit::field::{crc32, tile_from_bytes, tile_to_bytes};
use fit::support::{PatchFrame, Support};
use fit::{FieldHeader, Histogram, Model, PixelFit, ReflectanceField};
use fuzz::{Outcome, Rng};
use hemi::{EnvMap, Hemicube, Limits, PatchGrid, PatternSet, Side, SideSetup};
use std::path::Path;

const CAMERA: (u32, u32) = (16, 12);

fn limits() -> Limits {
    Limits {
        max_pixels: 1 << 16,
        ..Limits::default()
    }
}

/// One entry of every form: diffuse, support, diffuse + support, sheared,
/// smooth.
fn entry(pixel: u32, frame: PatchFrame, rng: &mut Rng) -> PixelFit {
    if rng.chance(0.2) {
        let tilt = rng.below(100) as f64 / 100.0;
        let shape = fit::smooth::shape_of(frame, |u, v| 1.0 + tilt * u - 0.5 * u * v);
        return PixelFit::smooth(pixel, [0.2, 0.5, 1.5], shape, frame, 1e-3);
    }
    let model = [Model::Diffuse, Model::Support, Model::DiffuseSupport][rng.below(3)];
    let x0 = rng.below(frame.w as usize - 1) as u16;
    let y0 = rng.below(frame.h as usize - 1) as u16;
    let support = Support {
        x0,
        y0,
        x1: x0 + 1 + rng.below(frame.w as usize - x0 as usize - 1) as u16,
        y1: y0 + 1 + rng.below(frame.h as usize - y0 as usize - 1) as u16,
    };
    let shear = if model != Model::Diffuse && support.strips(0.5, frame).n > 0 && rng.chance(0.3) {
        0.5
    } else {
        0.0
    };
    PixelFit {
        pixel,
        model,
        identifiable: rng.chance(0.5),
        r: [0.2, 0.5, 1.5],
        rd: if model == Model::DiffuseSupport {
            [0.1, 0.1, 0.2]
        } else {
            [0.0; 3]
        },
        support: if model == Model::Diffuse {
            Support::whole(frame)
        } else {
            support
        },
        shear,
        residual: 1e-3,
        shape: [0.0; 5],
    }
}

/// A field written by the product's serialiser: a 4 x 3 grid on a 64 x 48
/// monitor, a third of the pixel-patches with an entry.
fn seed_field() -> ReflectanceField {
    let mut side = SideSetup::default_for(Side::Back);
    side.grid = PatchGrid { nu: 4, nv: 3 };
    (side.monitor.px_w, side.monitor.px_h) = (64, 48);
    let mut rng = Rng::new(11);
    let n = CAMERA.0 * CAMERA.1;
    let patches = (0..side.grid.n_patches())
        .map(|p| {
            let frame = PatchFrame::of(&side.patch_rect(p));
            let mut entries = Vec::new();
            for pixel in 0..n {
                if rng.chance(0.33) {
                    entries.push(entry(pixel, frame, &mut rng));
                }
            }
            entries
        })
        .collect();
    let header = FieldHeader {
        side,
        camera_width: CAMERA.0,
        camera_height: CAMERA.1,
        pattern_set: PatternSet::Moments6,
        method: "fast".into(),
        select: true,
        aspect_free: false,
        histogram: Histogram::default(),
        source: "fuzz seed".into(),
    };
    ReflectanceField { header, patches }
}

/// The checksum of `bytes` redone over everything before it.
fn fix_crc(bytes: &mut [u8]) {
    if bytes.len() >= 4 {
        let n = bytes.len() - 4;
        let crc = crc32(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
    }
}

/// `seed` with its header text mutated, length and checksum redone.
fn mutate_header(seed: &[u8], rng: &mut Rng) -> Vec<u8> {
    let h_len = u32::from_le_bytes(seed[12..16].try_into().expect("4 bytes")) as usize;
    let text = fuzz::mutate(&seed[16..16 + h_len], rng);
    let mut out = seed[..12].to_vec();
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&seed[16 + h_len..]);
    fix_crc(&mut out);
    out
}

/// Relights an accepted field on its own geometry: every value finite.
fn relight_finite(field: &ReflectanceField, env: &EnvMap) {
    let cube = Hemicube {
        sides: vec![field.header.side.clone()],
        ..Hemicube::default()
    };
    if let Ok(img) = fit::relight(std::slice::from_ref(field), &cube, env, 0.3, 1.0) {
        assert!(
            img.all_finite(),
            "an accepted field relit to non-finite values"
        );
    }
}

fn env() -> EnvMap {
    let (w, h) = (32, 16);
    let data = (0..w * h)
        .map(|i| if i == 40 { [1e5; 3] } else { [0.1, 0.2, 0.3] })
        .collect();
    EnvMap::new(w, h, data).expect("env")
}

fn field_campaign(n: usize) -> fuzz::Tally {
    let dir = fuzz::scratch();
    let seed = seed_field().to_bytes();
    let (env, limits) = (env(), limits());
    // The mutant kind is drawn from the mutant's own bytes so that the
    // campaign stays one deterministic stream.
    fuzz::campaign(
        "field",
        std::slice::from_ref(&seed),
        n,
        0xF1,
        "case.rf",
        |bytes| {
            let mut rng = Rng::new(crc32(bytes) as u64);
            let bytes = match rng.below(4) {
                0 => bytes.to_vec(),
                1 => mutate_header(&seed, &mut rng),
                _ => {
                    let mut b = bytes.to_vec();
                    fix_crc(&mut b);
                    b
                }
            };
            let path = fuzz::put(dir.path(), "case.rf", &bytes);
            match ReflectanceField::load_with(&path, &limits) {
                Ok(field) => {
                    relight_finite(&field, &env);
                    Outcome::Accepted
                }
                Err(e) => Outcome::Refused(e.to_string()),
            }
        },
    )
}

fn tile_campaign(n: usize) -> fuzz::Tally {
    let field = seed_field();
    let frame = field.header.frame(2);
    let n_pixels = field.header.n_pixels();
    let seed = tile_to_bytes(0xABCD, 2, &field.patches[2]);
    fuzz::campaign("tile", &[seed], n, 0x71, "p002.tile", |bytes| {
        let mut b = bytes.to_vec();
        if crc32(bytes) & 1 == 0 {
            fix_crc(&mut b);
        }
        match tile_from_bytes(&b, 0xABCD, 2, frame, n_pixels, Path::new("p002.tile")) {
            Ok(entries) => {
                assert!(entries.iter().all(|e| (e.pixel as usize) < n_pixels));
                Outcome::Accepted
            }
            Err(e) => Outcome::Refused(e.to_string()),
        }
    })
}

#[test]
fn field_reader_survives_mutants() {
    let n = fuzz::iterations(20_000);
    fuzz::check(field_campaign(n), n);
}

#[test]
fn tile_reader_survives_mutants() {
    let n = fuzz::iterations(20_000);
    fuzz::check(tile_campaign(n), n);
}

#[test]
fn the_seed_itself_relights() {
    let field = seed_field();
    let dir = fuzz::scratch();
    let path = dir.path().join("seed.rf");
    field.save(&path).expect("save");
    let back = ReflectanceField::load_with(&path, &limits()).expect("load");
    assert_eq!(back, field);
    let cube = Hemicube {
        sides: vec![field.header.side.clone()],
        ..Hemicube::default()
    };
    let img = fit::relight(&[back], &cube, &env(), 0.3, 1.0).expect("relight");
    assert!(img.all_finite() && img.data.iter().any(|p| p[0] > 0.0));
}

#[test]
#[ignore = "long campaign: FUZZ_ITERATIONS mutants per reader"]
fn long_campaigns() {
    let n = fuzz::iterations(100_000);
    for t in [field_campaign(n), tile_campaign(n)] {
        assert_eq!(t.cases, n);
    }
}
