//! The extremes of the design brief that touch fitting and relighting:
//! R near zero, readings above R or below zero, one-pixel and border
//! supports, a sun 1e5 times the sky, summed-area cancellation, the 8-bit
//! monitor's coarse darkest steps, and garbage input. No NaN or inf may
//! come out anywhere.

use fit::basis::PatternBasis;
use fit::support::{PatchFrame, Support};
use fit::synth::Rng;
use fit::{fit_patch_readings, FitOptions, Method, Model, PixelFit, ReflectanceField, Step};
use hemi::{EnvMap, Hemicube, PatternSet, Side};
use proptest::prelude::*;

fn all_methods() -> Vec<FitOptions> {
    let mut v = Vec::new();
    for m in [
        Method::Fast,
        Method::Lightstage,
        Method::Paper(Step::Pixels(1)),
        Method::Paper(Step::Fraction(0.1)),
    ] {
        v.push(FitOptions::with_method(m));
        v.push(FitOptions {
            select: true,
            ..FitOptions::with_method(m)
        });
    }
    // The joint fit over neighbours, alone and under selection.
    for select in [false, true] {
        v.push(FitOptions {
            select,
            pool: true,
            ..FitOptions::default()
        });
    }
    v
}

/// Fits per-pixel readings (`readings[p][k]` grey) with every method and
/// checks the invariants every output must keep.
fn fit_all(
    set: PatternSet,
    frame: PatchFrame,
    readings: &[Vec<f32>],
    relvar: f32,
) -> Vec<Vec<PixelFit>> {
    let basis = PatternBasis::new(set);
    let k = basis.n_patterns();
    let images: Vec<Vec<[f32; 3]>> = (0..k)
        .map(|j| readings.iter().map(|r| [r[j]; 3]).collect())
        .collect();
    let rv: Vec<Vec<f32>> = (0..k).map(|_| vec![relvar; readings.len()]).collect();
    let imgs: Vec<&[[f32; 3]]> = images.iter().map(|v| v.as_slice()).collect();
    let rvs: Vec<Option<&[f32]>> = rv.iter().map(|v| Some(v.as_slice())).collect();
    all_methods()
        .iter()
        .map(|opts| {
            let fits = fit_patch_readings(&imgs, &rvs, &basis, frame, opts, readings.len());
            for f in &fits {
                assert!(
                    f.support.is_valid(frame),
                    "{:?}: {}",
                    opts.method,
                    f.support
                );
                assert!(
                    f.r.iter().chain(&f.rd).all(|x| x.is_finite() && *x >= 0.0),
                    "{f:?}"
                );
                assert!(f.residual.is_finite() && f.residual >= 0.0);
                assert!(f.model != Model::Nothing);
                if f.model == Model::Smooth {
                    // A smooth weight as the reader accepts it: finite and
                    // nowhere negative on the patch.
                    let sf = fit::smooth::SmoothFrame::new(frame).expect("a 3x3 patch at least");
                    assert!(
                        sf.is_nonnegative(
                            &f.shape.map(f64::from),
                            fit::smooth::MIN_WEIGHT_TOLERANCE
                        ),
                        "{f:?}"
                    );
                }
            }
            fits
        })
        .collect()
}

fn rect_readings(set: PatternSet, frame: PatchFrame, s: Support, r: f64) -> Vec<f32> {
    let basis = PatternBasis::new(set);
    basis
        .readings(&s.moments(frame).map(|x| x * r))
        .iter()
        .map(|&x| x as f32)
        .collect()
}

#[test]
fn near_zero_and_noisy_readings_stay_finite() {
    let frame = PatchFrame { w: 50, h: 40 };
    let mut rng = Rng::new(9);
    for set in PatternSet::ALL {
        let k = set.patterns().len();
        // R near zero: pure noise around 0, some negative, some above "R".
        let readings: Vec<Vec<f32>> = (0..200)
            .map(|_| (0..k).map(|_| (1e-7 * rng.normal()) as f32).collect())
            .collect();
        let fits = fit_all(set, frame, &readings, 1e6);
        // With selection, noise alone is "nothing" almost everywhere.
        let selected = &fits[1];
        assert!(
            selected.len() < 20,
            "{set}: {} of 200 noise pixels kept",
            selected.len()
        );
        // Readings above R: a gradient brighter than the solid.
        let mut r = rect_readings(
            set,
            frame,
            Support {
                x0: 3,
                x1: 9,
                y0: 4,
                y1: 8,
            },
            0.5,
        );
        r[1] = 2.0 * r[0];
        r[2] = -0.3;
        fit_all(set, frame, &[r], 1e-4);
    }
}

#[test]
fn one_pixel_and_border_supports() {
    let frame = PatchFrame { w: 64, h: 48 };
    let cases = [
        Support {
            x0: 0,
            x1: 1,
            y0: 0,
            y1: 1,
        },
        Support {
            x0: 63,
            x1: 64,
            y0: 47,
            y1: 48,
        },
        Support {
            x0: 0,
            x1: 64,
            y0: 20,
            y1: 21,
        },
        Support {
            x0: 50,
            x1: 64,
            y0: 0,
            y1: 48,
        },
    ];
    for set in [PatternSet::Moments6, PatternSet::Moments11] {
        let readings: Vec<Vec<f32>> = cases
            .iter()
            .map(|&s| rect_readings(set, frame, s, 1.0))
            .collect();
        let fits = fit_all(set, frame, &readings, 1e-8);
        for (f, want) in fits[0].iter().zip(&cases) {
            assert_eq!(f.support, *want, "{set}");
        }
    }
    // The report's set: the one-pixel corner is unique; the others are valid.
    let readings: Vec<Vec<f32>> = cases
        .iter()
        .map(|&s| rect_readings(PatternSet::Report9, frame, s, 1.0))
        .collect();
    let fits = fit_all(PatternSet::Report9, frame, &readings, 1e-8);
    assert_eq!(fits[0][0].support, cases[0]);
    assert!(fits[0][0].identifiable);
}

#[test]
fn eight_bit_monitor_steps_do_not_break_the_fit() {
    // The rig draws each pattern through an 8-bit DAC after inverting a
    // gamma-2.2 response: linear values are (round(255 P^(1/2.2)) / 255)^2.2,
    // coarse in the darkest steps. Readings of a small support near the dark
    // corner then deviate from the polynomial; the fit stays close.
    let frame = PatchFrame { w: 64, h: 64 };
    let truth = Support {
        x0: 2,
        x1: 6,
        y0: 3,
        y1: 7,
    };
    for set in PatternSet::ALL {
        let readings: Vec<f32> = set
            .patterns()
            .iter()
            .map(|p| {
                let mut s = 0.0;
                for y in truth.y0..truth.y1 {
                    for x in truth.x0..truth.x1 {
                        let (u, v) = ((x as f64 + 0.5) / 64.0, (y as f64 + 0.5) / 64.0);
                        let q = ((p.value(u, v).powf(1.0 / 2.2) * 255.0).round() / 255.0).powf(2.2);
                        s += q;
                    }
                }
                (s / truth.width() as f64 / truth.height() as f64) as f32
            })
            .collect();
        let fits = fit_all(set, frame, &[readings], 1e-6);
        let f = fits[0][0];
        let cx = (f.support.x0 + f.support.x1) as f64 / 2.0;
        let cy = (f.support.y0 + f.support.y1) as f64 / 2.0;
        assert!(
            (cx - 4.0).abs() < 4.0 && (cy - 5.0).abs() < 4.0,
            "{set}: {}",
            f.support
        );
    }
}

fn sun_map() -> EnvMap {
    let (w, h) = (64, 32);
    let mut data = vec![[0.02f32, 0.03, 0.05]; w * h];
    data[12 * w + 32] = [1e5, 1e5, 1e5];
    EnvMap::new(w, h, data).unwrap()
}

#[test]
fn relight_with_a_sun_matches_exact_sums() {
    let side = fit::synth::small_side(Side::Back, 256, 192, 2);
    let env = sun_map();
    let picture = env.project_onto(&side.monitor, 0.0, 1.0);
    let max = picture.iter().map(|p| p[0]).fold(0.0f32, f32::max);
    assert!(max > 1e3, "the sun must reach the monitor ({max})");
    let mut rng = Rng::new(4);
    let n = 300u32;
    let mut patches = Vec::new();
    for p in 0..4 {
        let frame = PatchFrame::of(&side.patch_rect(p));
        patches.push(
            (0..n)
                .map(|pixel| {
                    let w = 1 + (rng.uniform() * 40.0) as u32;
                    let h = 1 + (rng.uniform() * 40.0) as u32;
                    let x0 = (rng.uniform() * (frame.w - w) as f64) as u32;
                    let y0 = (rng.uniform() * (frame.h - h) as f64) as u32;
                    PixelFit {
                        pixel,
                        model: if pixel % 3 == 0 {
                            Model::DiffuseSupport
                        } else {
                            Model::Support
                        },
                        identifiable: true,
                        r: [1.0, 0.5, 0.25],
                        rd: if pixel % 3 == 0 { [0.1; 3] } else { [0.0; 3] },
                        support: Support {
                            x0: x0 as u16,
                            x1: (x0 + w) as u16,
                            y0: y0 as u16,
                            y1: (y0 + h) as u16,
                        },
                        // Some supports sheared: strips near the sun too.
                        shear: if pixel % 4 == 1 { 1.5 } else { 0.0 },
                        residual: 0.0,
                        shape: [0.0; 5],
                    }
                })
                .collect::<Vec<_>>(),
        );
    }
    let header = fit::FieldHeader {
        side: side.clone(),
        camera_width: n,
        camera_height: 1,
        pattern_set: PatternSet::Report9,
        method: "fast".into(),
        select: false,
        aspect_free: true,
        histogram: fit::Histogram::default(),
        source: "test".into(),
    };
    let field = ReflectanceField { header, patches };
    let cube = Hemicube {
        sides: vec![side.clone()],
        ..Hemicube::default()
    };
    let img = fit::relight(std::slice::from_ref(&field), &cube, &env, 0.0, 1.0).unwrap();
    assert!(img.all_finite());
    // Direct f64 sums over the monitor pixels.
    let mut want = vec![[0.0f64; 3]; n as usize];
    for (p, entries) in field.patches.iter().enumerate() {
        let rect = side.patch_rect(p);
        let frame = PatchFrame::of(&rect);
        // Over the pixels of the support's strips (one strip unless sheared).
        let mean = |s: &Support, shear: f32| {
            let mut acc = [0.0f64; 3];
            let mut a = 0.0;
            for st in s.strips(shear, frame).as_slice() {
                for y in st.y0 as u32..st.y1 as u32 {
                    for x in st.x0 as u32..st.x1 as u32 {
                        let px =
                            picture[((rect.y0 + y) * side.monitor.px_w + rect.x0 + x) as usize];
                        for c in 0..3 {
                            acc[c] += px[c] as f64;
                        }
                        a += 1.0;
                    }
                }
            }
            acc.map(|v| v / a)
        };
        let whole = mean(&Support::whole(frame), 0.0);
        for e in entries {
            let m = mean(&e.support, e.shear);
            for c in 0..3 {
                want[e.pixel as usize][c] += e.r[c] as f64 * m[c] + e.rd[c] as f64 * whole[c];
            }
        }
    }
    for (got, want) in img.data.iter().zip(&want) {
        for c in 0..3 {
            let tol = 1e-5 * want[c].abs() + 1e-9;
            assert!(
                (got[c] as f64 - want[c]).abs() <= tol.max(want[c].abs() * 2e-7),
                "{got:?} vs {want:?}"
            );
        }
    }
    // Huge exposure stays finite.
    let bright = fit::relight(std::slice::from_ref(&field), &cube, &env, 1.0, 1e30).unwrap();
    assert!(bright.all_finite());
    assert!(fit::relight(std::slice::from_ref(&field), &cube, &env, 0.0, f64::NAN).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Arbitrary readings, even non-finite or absurd, give valid, finite fits.
    #[test]
    fn any_readings_give_finite_fits(
        vals in proptest::collection::vec(prop_oneof![
            -1e3f32..1e3f32, Just(0.0f32), Just(f32::NAN), Just(f32::INFINITY), Just(1e30f32), Just(-1e-30f32)
        ], 11),
        relvar in prop_oneof![0.0f32..10.0, Just(f32::NAN), Just(1e30f32)],
    ) {
        let frame = PatchFrame { w: 17, h: 9 };
        for set in PatternSet::ALL {
            let k = set.patterns().len();
            fit_all(set, frame, &[vals[..k].to_vec()], relvar);
        }
    }

    /// The dataset reader never panics on damaged manifests.
    #[test]
    fn manifest_reader_never_panics(cut in 0usize..2000, flip in 0usize..2000, byte in any::<u8>()) {
        let dir = tempfile::tempdir().unwrap();
        let mut m = hemi::DatasetManifest::new(Hemicube::default(), PatternSet::Report9, "p");
        m.sides.push(hemi::SideEntry { side: Side::Back, complete: true, calibration: None, dark_patches: vec![] });
        m.save(dir.path()).unwrap();
        let path = dir.path().join("dataset.toml");
        let mut bytes = std::fs::read(&path).unwrap();
        let n = bytes.len();
        bytes[flip % n] ^= byte;
        bytes.truncate(n - cut.min(n));
        std::fs::write(&path, &bytes).unwrap();
        match fit::validate_dataset(dir.path()) {
            Ok(problems) => prop_assert!(!problems.is_empty()),
            Err(e) => prop_assert!(e.to_string().contains("dataset.toml") || !e.to_string().is_empty()),
        }
    }
}
