//! Calibration and merge on cameras `hdr` was not written against (see
//! `camera_family/mod.rs`): every response shape, a sun 3·10^4 over the sky,
//! a night street, shutter errors found or left alone, and the curve
//! self-check's refusals.

mod camera_family;

use camera_family::{median_error, nominal_times, Camera, Scene, SHAPES};
use hdr::{
    merge_bracket, CalibrateOptions, Confidence, ExposureDecision, MergeOptions, ResponseCurve,
    Shot,
};

const SIZE: (usize, usize) = (144, 96);

/// A bracket of `scene` with the given shutter errors (stops).
fn bracket(cam: &Camera, scene: &Scene, errors: &[f64], seed: u64) -> (Vec<Shot>, Fixture) {
    bracket_sized(cam, scene, errors, seed, SIZE)
}

/// [`bracket`] at another image size.
fn bracket_sized(
    cam: &Camera,
    scene: &Scene,
    errors: &[f64],
    seed: u64,
    size: (usize, usize),
) -> (Vec<Shot>, Fixture) {
    let truth = scene.render(size.0, size.1, seed);
    let nominal = nominal_times();
    let true_t: Vec<f64> = nominal
        .iter()
        .zip(errors)
        .map(|(t, e)| t * e.exp2())
        .collect();
    let shots = nominal
        .iter()
        .zip(&true_t)
        .enumerate()
        .map(|(k, (n, t))| cam.shoot(&truth, size, *t, *n, seed * 16 + k as u64))
        .collect();
    let mask = cam.seen(&truth, &true_t);
    (shots, Fixture { truth, mask })
}

struct Fixture {
    truth: Vec<[f64; 3]>,
    mask: Vec<bool>,
}

/// Calibrates from the bracket itself, merges with and without ratio
/// estimation; returns (error estimated, error nominal, the merge).
fn calibrate_and_merge(shots: &[Shot], f: &Fixture) -> (f64, f64, hdr::Merged) {
    let curve = ResponseCurve::recover(shots, &CalibrateOptions::default()).expect("curve");
    let merged = merge_bracket(shots, Some(&curve), &MergeOptions::default()).expect("merge");
    let nominal = merge_bracket(
        shots,
        Some(&curve),
        &MergeOptions {
            estimate_ratios: false,
            ..Default::default()
        },
    )
    .expect("merge");
    assert!(merged.image.all_finite() && nominal.image.all_finite());
    let e = median_error(&merged.image.data, &f.truth, &f.mask);
    let n = median_error(&nominal.image.data, &f.truth, &f.mask);
    (e, n, merged)
}

#[test]
fn every_response_shape_is_recovered_from_its_own_bracket() {
    let scene = Scene::Interior;
    let mut report = Vec::new();
    for (k, shape) in SHAPES.iter().enumerate() {
        let cam = Camera::new(shape);
        let (shots, f) = bracket(&cam, &scene, &[0.0; 7], 10 + k as u64);
        let (err, nominal, _) = calibrate_and_merge(&shots, &f);
        report.push(format!(
            "{shape}: {:.2} % (nominal {:.2} %)",
            100.0 * err,
            100.0 * nominal
        ));
        // The JPEG floor of this camera is about 1 %; OpenCV's Debevec
        // leaves 2-6 % on such brackets.
        assert!(err < 0.03, "{shape}: median error {err}; all: {report:?}");
        assert!(
            err <= nominal * 1.02,
            "{shape}: ratio estimation made it worse: {err} vs {nominal}"
        );
    }
}

#[test]
fn a_sun_over_the_sky_is_flagged_and_right_shutters_are_left_alone() {
    let cam = Camera::new("s_per_channel");
    let (shots, f) = bracket(&cam, &Scene::Sun { sun_ratio: 3e4 }, &[0.0; 7], 3);
    let (err, nominal, merged) = calibrate_and_merge(&shots, &f);
    assert!(err < 0.03, "median error {err}");
    assert!(err <= nominal * 1.02, "{err} vs {nominal}");
    // The sun is saturated even at 1/2000 s: a flagged lower bound.
    let sun = (0.2 * SIZE.1 as f64) as usize * SIZE.0 + (0.3 * SIZE.0 as f64) as usize;
    assert_eq!(merged.confidence[sun], Confidence::Saturated);
    for r in &merged.report.shots {
        assert!(
            r.correction_stops.abs() < 0.02,
            "a right shutter was moved: {:?}",
            merged.report.shots
        );
    }
    let meta = &merged.image.meta["hdr.exposure_decision"];
    assert_eq!(meta.split(',').count(), 7, "{meta}");
}

#[test]
fn a_night_street_with_lamps_merges_without_nan() {
    let cam = Camera {
        full_well_e: 6000.0,
        read_noise_e: 8.0,
        ..Camera::new("camera_tone")
    };
    let (shots, f) = bracket(&cam, &Scene::Night { lamp_ratio: 1e5 }, &[0.0; 7], 5);
    let (err, nominal, merged) = calibrate_and_merge(&shots, &f);
    assert!(err < 0.05, "median error {err}");
    assert!(err <= nominal * 1.02, "{err} vs {nominal}");
    assert!(merged
        .image
        .relvar
        .as_ref()
        .unwrap()
        .iter()
        .all(|v| v.is_finite()));
}

#[test]
fn right_shutters_at_night_stay_right_next_to_lamps() {
    // A short exposure at night sees the lamps' steep halos and little
    // else; next to the clipped cores a JPEG's values are not the scene's
    // (at quality 70 a ratio read there is 0.3-0.5 stops off), so they must
    // not move a shutter that is right.
    let mut moved = Vec::new();
    for shape in ["gamma_per_channel", "filmic", "rec709", "s_per_channel"] {
        let cam = Camera {
            quality: 70,
            full_well_e: 15_000.0,
            read_noise_e: 5.0,
            ..Camera::new(shape)
        };
        let night = Scene::Night { lamp_ratio: 1e5 };
        let (shots, f) = bracket_sized(&cam, &night, &[0.0; 7], 31, (480, 320));
        let (err, nominal, merged) = calibrate_and_merge(&shots, &f);
        assert!(err <= nominal * 1.02, "{shape}: {err} vs {nominal}");
        for (i, r) in merged.report.shots.iter().enumerate() {
            if r.correction_stops.abs() >= 0.04 {
                moved.push(format!(
                    "{shape}: shot {i} moved {:+.3} stops ({:?})",
                    r.correction_stops, r.estimate
                ));
            }
        }
    }
    assert!(
        moved.is_empty(),
        "right shutters moved:\n{}",
        moved.join("\n")
    );
}

#[test]
fn shutter_errors_within_a_third_of_a_stop_are_found() {
    let cam = Camera::new("gamma22");
    let errors = [0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0];
    let (shots, f) = bracket(&cam, &Scene::Interior, &errors, 7);
    let (err, nominal, merged) = calibrate_and_merge(&shots, &f);
    let s = &merged.report.shots;
    assert_eq!(s[3].estimate.decision, ExposureDecision::Corrected, "{s:?}");
    assert!((s[3].correction_stops - 0.25).abs() < 0.04, "{s:?}");
    for k in [0, 1, 2, 4, 5, 6] {
        assert!(s[k].correction_stops.abs() < 0.04, "{s:?}");
    }
    assert!(err < nominal, "correcting should help: {err} vs {nominal}");
}

#[test]
fn a_shutter_a_stop_off_is_reported_not_absorbed() {
    let cam = Camera::new("srgb");
    let errors = [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0];
    let (shots, f) = bracket(&cam, &Scene::Interior, &errors, 9);
    // A curve known to be right, so that only the shutter is in question.
    let curve = ResponseCurve::from_fn("srgb", |z| {
        let v = z as f64 / 255.0;
        let y = if v <= 0.04045 {
            v / 12.92
        } else {
            ((v + 0.055) / 1.055).powf(2.4)
        };
        y.max(1e-6)
    })
    .unwrap();
    let merged = merge_bracket(&shots, Some(&curve), &MergeOptions::default()).unwrap();
    let s = &merged.report.shots;
    assert_eq!(
        s[4].estimate.decision,
        ExposureDecision::Implausible,
        "{s:?}"
    );
    assert!((s[4].estimate.measured_stops - 1.0).abs() < 0.1, "{s:?}");
    assert_eq!(s[4].correction_stops, 0.0);
    assert!(merged.image.all_finite());
    let _ = f;
}

#[test]
fn a_flat_scene_cannot_determine_a_curve() {
    let cam = Camera::new("gamma22");
    let truth = vec![[3.0, 3.0, 3.0]; SIZE.0 * SIZE.1];
    let shots: Vec<Shot> = nominal_times()
        .iter()
        .enumerate()
        .map(|(k, t)| cam.shoot(&truth, SIZE, *t, *t, k as u64))
        .collect();
    let text = match ResponseCurve::recover(&shots, &CalibrateOptions::default()) {
        Ok(c) => panic!("a flat scene must be refused, got curve {}", c.id),
        Err(e) => e.to_string(),
    };
    assert!(text.contains("cannot determine the curve"), "{text}");
}

#[test]
fn exposures_too_far_apart_are_refused() {
    let cam = Camera::new("srgb");
    let truth = Scene::Interior.render(SIZE.0, SIZE.1, 4);
    // 1/2000 s and 2 s: 12 stops apart, no pixel is well exposed in both.
    let shots: Vec<Shot> = [2f64.powi(-11), 2.0]
        .iter()
        .enumerate()
        .map(|(k, t)| cam.shoot(&truth, SIZE, *t, *t, k as u64))
        .collect();
    let text = match ResponseCurve::recover(&shots, &CalibrateOptions::default()) {
        Ok(c) => panic!("no overlap must be refused, got curve {}", c.id),
        Err(e) => e.to_string(),
    };
    assert!(
        text.contains("share well-exposed pixels") || text.contains("cannot determine"),
        "{text}"
    );
}
