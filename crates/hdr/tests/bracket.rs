//! End-to-end checks of reading, calibrating and merging synthetic brackets
//! against their known radiance, including the extreme cases.

use hdr::synth::{radiance_ramp, s_curve, SynthCamera};
use hdr::{
    merge_bracket, read_bracket, read_shot, CalibrateOptions, Confidence, CurveMethod, Exposure,
    MergeOptions, Pixels, ReadOptions, ResponseCurve, Shot, Weighting, RELVAR_DARK,
    RELVAR_SATURATED,
};
use hemi::image::ExrPrecision;
use hemi::{RgbImage, ShutterSpeed};
use std::path::{Path, PathBuf};

fn speed(label: &str) -> ShutterSpeed {
    ShutterSpeed::from_label(label).unwrap()
}

/// Writes a JPEG bracket; returns the paths (in the order of `labels`).
fn jpeg_bracket(
    cam: &SynthCamera,
    radiance: &[[f64; 3]],
    labels: &[&str],
    dir: &Path,
) -> Vec<PathBuf> {
    labels
        .iter()
        .enumerate()
        .map(|(k, l)| {
            let s = speed(l);
            let bytes = cam.jpeg(radiance, s, s.seconds(), k as u64 + 1).unwrap();
            let p = dir.join(format!("shot{k}.jpg"));
            std::fs::write(&p, bytes).unwrap();
            p
        })
        .collect()
}

fn raw_bracket(
    cam: &SynthCamera,
    radiance: &[[f64; 3]],
    labels: &[&str],
    dir: &Path,
) -> Vec<PathBuf> {
    labels
        .iter()
        .enumerate()
        .map(|(k, l)| {
            let s = speed(l);
            cam.write_raw(
                radiance,
                s,
                s.seconds(),
                k as u64 + 1,
                dir,
                &format!("raw{k}"),
            )
            .unwrap()
        })
        .collect()
}

/// Median relative error after one least-squares-free scale per channel
/// (the median ratio), over pixels a shot saw well exposed.
fn median_rel_error(merged: &RgbImage, truth: &[[f64; 3]], mask: &[bool]) -> f64 {
    let mut errs = Vec::new();
    for c in 0..3 {
        let mut ratios: Vec<f64> = (0..truth.len())
            .filter(|&i| mask[i])
            .map(|i| merged.data[i][c] as f64 / truth[i][c])
            .collect();
        ratios.sort_by(f64::total_cmp);
        let scale = ratios[ratios.len() / 2];
        errs.extend(
            (0..truth.len())
                .filter(|&i| mask[i])
                .map(|i| (merged.data[i][c] as f64 / (scale * truth[i][c]) - 1.0).abs()),
        );
    }
    errs.sort_by(f64::total_cmp);
    errs[errs.len() / 2]
}

/// Pixels that some shot saw between 2% and 90% of full scale in all channels.
fn seen_mask(truth: &[[f64; 3]], times: &[f64]) -> Vec<bool> {
    truth
        .iter()
        .map(|p| {
            times
                .iter()
                .any(|t| p.iter().all(|l| l * t > 0.02 && l * t < 0.9))
        })
        .collect()
}

/// A five-shot JPEG bracket (1/1000 to 1/4 s) of a 12-stop ramp at
/// 192x96, written to `dir` and read back.
struct RampBracket {
    cam: SynthCamera,
    truth: Vec<[f64; 3]>,
    labels: [&'static str; 5],
    shots: Vec<Shot>,
}

fn ramp_bracket(dir: &Path) -> RampBracket {
    let (w, h) = (192, 96);
    let cam = SynthCamera::new(w, h);
    let truth = radiance_ramp(w, h, 0.5, 2000.0);
    let labels = ["1/1000", "1/250", "1/60", "1/15", "1/4"];
    let paths = jpeg_bracket(&cam, &truth, &labels, dir);
    let shots = read_bracket(&paths, None, &ReadOptions::default()).unwrap();
    RampBracket {
        cam,
        truth,
        labels,
        shots,
    }
}

#[test]
fn jpeg_bracket_with_recovered_curve_matches_radiance() {
    let dir = tempfile::tempdir().unwrap();
    let RampBracket {
        truth,
        labels,
        shots,
        ..
    } = ramp_bracket(dir.path());
    assert_eq!(
        shots[2].exposure.seconds,
        2f64.powi(-6),
        "EXIF 1/60 is read as 2^-6 s"
    );
    assert_eq!(shots[2].exposure.iso, Some(100));
    assert_eq!(shots[2].exposure.aperture, Some(8.0));
    let times: Vec<f64> = labels.iter().map(|l| speed(l).seconds()).collect();
    let mask = seen_mask(&truth, &times);
    for method in [CurveMethod::Debevec, CurveMethod::Robertson] {
        let options = CalibrateOptions {
            method,
            ..Default::default()
        };
        let curve = ResponseCurve::recover(&shots, &options).unwrap();
        // The recovered curve follows the true one (up to scale) mid-range.
        let mut dev = 0f64;
        let offset = curve.log_exposure[1][128] - inverse_s_curve(128).ln();
        for z in 30..230u8 {
            dev = dev
                .max((curve.log_exposure[1][z as usize] - offset - inverse_s_curve(z).ln()).abs());
        }
        // Robertson's fixed point is less exact than Debevec–Malik here.
        let (max_dev, max_err) = match method {
            CurveMethod::Debevec => (0.06, 0.015),
            _ => (0.15, 0.03),
        };
        assert!(dev < max_dev, "{method:?}: curve off by {dev} (log)");
        let merged = merge_bracket(&shots, Some(&curve), &MergeOptions::default()).unwrap();
        assert!(merged.image.all_finite());
        let err = median_rel_error(&merged.image, &truth, &mask);
        assert!(err < max_err, "{method:?}: median relative error {err}");
        assert_eq!(merged.image.meta.get("hdr.curve").unwrap(), &curve.id);
    }
}

fn inverse_s_curve(z: u8) -> f64 {
    hdr::synth::inverse_s_curve(z as f64 / 255.0)
}

#[test]
fn raw_bracket_from_files_matches_radiance() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (160, 60);
    let cam = SynthCamera::new(w, h);
    let truth = radiance_ramp(w, h, 0.05, 500.0);
    let labels = ["1/500", "1/60", "1/8", "1"];
    let paths = raw_bracket(&cam, &truth, &labels, dir.path());
    let shots = read_bracket(&paths, None, &ReadOptions::default()).unwrap();
    assert!(
        matches!(shots[0].pixels, Pixels::Linear16 { black, white, .. } if black == 512.0 && white == 16383.0)
    );
    let merged = merge_bracket(&shots, None, &MergeOptions::default()).unwrap();
    let times: Vec<f64> = labels.iter().map(|l| speed(l).seconds()).collect();
    let err = median_rel_error(&merged.image, &truth, &seen_mask(&truth, &times));
    assert!(err < 0.01, "median relative error {err}");
    // Without a scale: raw radiance is absolute (full-scale fraction per second).
    let mid = truth.len() / 2 + w / 2;
    let r = merged.image.data[mid][1] as f64 / truth[mid][1];
    assert!((r - 1.0).abs() < 0.03, "absolute scale off: {r}");
    let out = dir.path().join("m.exr");
    merged.write_exr(&out, ExrPrecision::F32).unwrap();
    let back = RgbImage::read_exr(&out).unwrap();
    assert_eq!(back.data, merged.image.data);
    assert!(back.relvar.is_some());
    assert!(back.meta.get("hdr.shots").unwrap().contains("raw0.dng"));
}

/// In-memory linear shot of a constant-radiance frame.
fn flat_raw(cam: &SynthCamera, radiance: f64, t: f64, seed: u64) -> Shot {
    let truth = vec![[radiance; 3]; cam.width * cam.height];
    Shot {
        path: format!("flat-{seed}").into(),
        width: cam.width,
        height: cam.height,
        exposure: Exposure::explicit(t),
        pixels: Pixels::Linear16 {
            data: cam.raw(&truth, t, seed),
            black: cam.black_level as f32,
            white: cam.white_level as f32,
        },
    }
}

#[test]
fn all_saturated_gives_flagged_lower_bound() {
    let cam = SynthCamera::new(16, 8);
    let shots: Vec<Shot> = [1.0 / 64.0, 1.0 / 8.0, 1.0]
        .iter()
        .enumerate()
        .map(|(k, &t)| flat_raw(&cam, 1e6, t, k as u64))
        .collect();
    let merged = merge_bracket(&shots, None, &MergeOptions::default()).unwrap();
    assert!(merged
        .confidence
        .iter()
        .all(|c| *c == Confidence::Saturated));
    assert!(merged
        .image
        .relvar
        .as_ref()
        .unwrap()
        .iter()
        .all(|v| *v == RELVAR_SATURATED));
    // Lower bound: saturation over the shortest exposure.
    let bound = 0.98 * 64.0;
    assert!(
        merged
            .image
            .data
            .iter()
            .all(|p| (p[0] - bound).abs() < 1e-3),
        "{:?}",
        merged.image.data[0]
    );
    assert_eq!(merged.report.n_saturated, 16 * 8);
    assert!(merged.image.all_finite());
}

#[test]
fn all_black_gives_flagged_dark_pixels() {
    let cam = SynthCamera::new(16, 8);
    let shots: Vec<Shot> = [1.0 / 64.0, 1.0]
        .iter()
        .enumerate()
        .map(|(k, &t)| flat_raw(&cam, 0.0, t, k as u64))
        .collect();
    let merged = merge_bracket(&shots, None, &MergeOptions::default()).unwrap();
    assert!(merged.image.all_finite());
    let dark = merged
        .confidence
        .iter()
        .filter(|c| **c == Confidence::Dark)
        .count();
    assert!(dark > 16 * 8 * 9 / 10, "{dark} dark");
    let bound: f32 = merged.image.meta["hdr.dark_upper_bound"].parse().unwrap();
    for (p, c) in merged.image.data.iter().zip(&merged.confidence) {
        if *c == Confidence::Dark {
            assert!(p.iter().all(|v| *v >= 0.0 && *v <= bound));
        }
    }
    assert!(merged.image.relvar.as_ref().unwrap().contains(&RELVAR_DARK));
    // JPEG black: every level 0 is clipped, so no sample is usable at all.
    let jpeg = Shot {
        path: "black.jpg".into(),
        width: 4,
        height: 4,
        exposure: Exposure::explicit(1.0),
        pixels: Pixels::Nonlinear8(vec![0; 48]),
    };
    let curve =
        ResponseCurve::from_fn("gamma", |z| (z as f64 / 255.0).powf(2.2).max(1e-6)).unwrap();
    let m = merge_bracket(&[jpeg], Some(&curve), &MergeOptions::default()).unwrap();
    assert!(m.confidence.iter().all(|c| *c == Confidence::Dark));
    assert!(m.image.data.iter().all(|p| *p == [0.0; 3]));
}

#[test]
fn one_shot_only_is_merged() {
    let cam = SynthCamera::new(32, 8);
    let shot = flat_raw(&cam, 4.0, 0.125, 7);
    let merged = merge_bracket(&[shot], None, &MergeOptions::default()).unwrap();
    let mean: f64 = merged.image.data.iter().map(|p| p[1] as f64).sum::<f64>() / 256.0;
    assert!((mean / 4.0 - 1.0).abs() < 0.01, "{mean}");
    assert!(merged.confidence.iter().all(|c| *c == Confidence::Measured));
}

#[test]
fn unsorted_and_duplicate_times_give_the_same_merge() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (96, 32);
    let cam = SynthCamera::new(w, h);
    let truth = radiance_ramp(w, h, 0.2, 300.0);
    let labels = ["1/250", "1/30", "1/30", "1/4"];
    let paths = raw_bracket(&cam, &truth, &labels, dir.path());
    let shuffled = vec![
        paths[3].clone(),
        paths[0].clone(),
        paths[2].clone(),
        paths[1].clone(),
    ];
    let a = merge_bracket(
        &read_bracket(&paths, None, &ReadOptions::default()).unwrap(),
        None,
        &MergeOptions::default(),
    )
    .unwrap();
    let b = merge_bracket(
        &read_bracket(&shuffled, None, &ReadOptions::default()).unwrap(),
        None,
        &MergeOptions::default(),
    )
    .unwrap();
    let mut worst = 0f64;
    for (p, q) in a.image.data.iter().zip(&b.image.data) {
        for c in 0..3 {
            worst = worst.max(((p[c] - q[c]) / p[c].abs().max(1e-6)).abs() as f64);
        }
    }
    // Only the reference ISO/aperture could differ, and they are the same.
    assert!(worst < 1e-3, "order changed the merge by {worst}");
    // The duplicate pair agrees on its ratio.
    let dup = &a.report.shots;
    assert!((dup[1].correction_stops - dup[2].correction_stops).abs() < 0.01);
    let times: Vec<f64> = labels.iter().map(|l| speed(l).seconds()).collect();
    assert!(median_rel_error(&a.image, &truth, &seen_mask(&truth, &times)) < 0.01);
}

#[test]
fn times_from_1_4000_to_30_s() {
    let (w, h) = (256, 8);
    let cam = SynthCamera::new(w, h);
    // 26 stops of radiance: each end seen only by the extreme exposures.
    let truth = radiance_ramp(w, h, 0.004, 0.004 * 2f64.powi(26));
    let labels = ["1/4000", "1/500", "1/60", "1/8", "1", "8", "30"];
    let shots: Vec<Shot> = labels
        .iter()
        .enumerate()
        .map(|(k, l)| {
            let t = speed(l).seconds();
            Shot {
                path: format!("{k}").into(),
                width: w,
                height: h,
                exposure: Exposure::explicit(t),
                pixels: Pixels::Linear16 {
                    data: cam.raw(&truth, t, k as u64),
                    black: 512.0,
                    white: 16383.0,
                },
            }
        })
        .collect();
    let merged = merge_bracket(&shots, None, &MergeOptions::default()).unwrap();
    assert!(merged.image.all_finite());
    let times: Vec<f64> = labels.iter().map(|l| speed(l).seconds()).collect();
    let err = median_rel_error(&merged.image, &truth, &seen_mask(&truth, &times));
    assert!(err < 0.01, "{err}");
    // Brightest pixels: saturated even at 1/4000 s, flagged with a bound.
    assert_eq!(merged.confidence[w - 1], Confidence::Saturated);
    assert!(merged
        .report
        .shots
        .iter()
        .all(|r| r.correction_stops.abs() < 0.02));
}

#[test]
fn unobserved_levels_are_filled_monotonically() {
    // A scene of only 12 distinct radiances: most 8-bit levels never occur.
    let (w, h) = (48, 16);
    let mut cam = SynthCamera::new(w, h);
    cam.noise.read_noise_e = 0.1;
    let truth: Vec<[f64; 3]> = (0..w * h)
        .map(|i| [2f64.powi((i % w / 4) as i32 - 4); 3])
        .collect();
    let labels = ["1/60", "1/15", "1/4"];
    let shots: Vec<Shot> = labels
        .iter()
        .map(|l| {
            let s = speed(l);
            let bytes = cam.jpeg(&truth, s, s.seconds(), 3).unwrap();
            let dir = std::env::temp_dir().join(format!("hdr-unobs-{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let p = dir.join(format!("{}.jpg", s.index()));
            std::fs::write(&p, bytes).unwrap();
            read_shot(&p, &ReadOptions::default()).unwrap()
        })
        .collect();
    for method in [CurveMethod::Robertson, CurveMethod::Debevec] {
        let curve = ResponseCurve::recover(
            &shots,
            &CalibrateOptions {
                method,
                ..Default::default()
            },
        )
        .unwrap();
        let unobserved = curve.observed[0].iter().filter(|k| **k == 0).count();
        assert!(unobserved > 150, "{unobserved} levels unobserved");
        for g in &curve.log_exposure {
            assert!(g.iter().all(|v| v.is_finite()));
            assert!(
                g.windows(2).all(|p| p[1] > p[0]),
                "{method:?} not increasing"
            );
        }
        let merged = merge_bracket(&shots, Some(&curve), &MergeOptions::default()).unwrap();
        assert!(merged.image.all_finite());
    }
}

#[test]
fn mixed_sizes_and_formats_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let a = SynthCamera::new(32, 16);
    let b = SynthCamera::new(16, 16);
    let ta = radiance_ramp(32, 16, 1.0, 10.0);
    let tb = radiance_ramp(16, 16, 1.0, 10.0);
    let pa = jpeg_bracket(&a, &ta, &["1/60"], dir.path());
    let pb = b
        .write_raw(&tb, speed("1/30"), 1.0 / 32.0, 1, dir.path(), "small")
        .unwrap();
    let e = read_bracket(&[pa[0].clone(), pb.clone()], None, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("mixed image sizes") && e.contains("small.dng"),
        "{e}"
    );
    let pc = a
        .write_raw(&ta, speed("1/30"), 1.0 / 32.0, 1, dir.path(), "big")
        .unwrap();
    let e = read_bracket(&[pa[0].clone(), pc], None, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("mixed formats") && e.contains("shot0.jpg"),
        "{e}"
    );
    let e = read_bracket(&[pa[0].clone()], Some(&[1.0, 2.0]), &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("2 times given for 1 shots"), "{e}");
}

#[test]
fn truncated_or_corrupt_files_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let cam = SynthCamera::new(64, 32);
    let truth = radiance_ramp(64, 32, 1.0, 10.0);
    let paths = jpeg_bracket(&cam, &truth, &["1/60"], dir.path());
    let bytes = std::fs::read(&paths[0]).unwrap();
    let cut = dir.path().join("cut.jpg");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let e = read_shot(&cut, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("cut.jpg") && e.contains("truncated"), "{e}");
    let junk = dir.path().join("junk.jpg");
    std::fs::write(&junk, b"\xFF\xD8garbage garbage garbage\xFF\xD9").unwrap();
    let e = read_shot(&junk, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("junk.jpg"), "{e}");
    let empty = dir.path().join("empty.tiff");
    std::fs::write(&empty, b"").unwrap();
    assert!(read_shot(&empty, &ReadOptions::default())
        .unwrap_err()
        .to_string()
        .contains("empty.tiff"));
    let raw = cam
        .write_raw(&truth, speed("1/60"), 1.0 / 64.0, 1, dir.path(), "r")
        .unwrap();
    let dng = std::fs::read(&raw).unwrap();
    std::fs::write(&raw, &dng[..dng.len() / 2]).unwrap();
    let e = read_shot(&raw, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("r.dng") && e.contains("cannot decode"), "{e}");
    let raw2 = cam
        .write_raw(&truth, speed("1/60"), 1.0 / 64.0, 1, dir.path(), "s")
        .unwrap();
    // A white level below the black level: refused, naming the file and
    // the field. (WhiteLevel is tag 50717, one LONG, its value inline.)
    let mut dng = std::fs::read(&raw2).unwrap();
    let at = dng
        .windows(8)
        .position(|w| w == [0x1D, 0xC6, 4, 0, 1, 0, 0, 0])
        .expect("WhiteLevel entry");
    dng[at + 8..at + 12].copy_from_slice(&100u32.to_le_bytes());
    std::fs::write(&raw2, &dng).unwrap();
    let e = read_shot(&raw2, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("s.dng") && e.contains("WhiteLevel"), "{e}");
    let nojpeg = dir.path().join("plain.png");
    image::RgbImage::new(4, 4).save(&nojpeg).unwrap();
    let e = read_shot(&nojpeg, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("plain.png") && e.contains("exposure time"),
        "{e}"
    );
    let bad_curve = dir.path().join("c.json");
    std::fs::write(&bad_curve, r#"{"format":"hdr-response-curve","version":1,"id":"x","method":"debevec","channels":{"R":[1,2]}}"#).unwrap();
    let e = ResponseCurve::load(&bad_curve).unwrap_err().to_string();
    assert!(e.contains("channels.R") && e.contains("c.json"), "{e}");
}

#[test]
fn half_float_overflow_is_counted_and_clamped() {
    let dir = tempfile::tempdir().unwrap();
    let cam = SynthCamera::new(8, 4);
    // 2e5 full scale per second seen at 1 microsecond: 0.2 of full scale.
    let shot = flat_raw(&cam, 2e5, 1e-6, 1);
    let merged = merge_bracket(&[shot], None, &MergeOptions::default()).unwrap();
    let path = dir.path().join("h.exr");
    let over = merged.write_exr(&path, ExrPrecision::F16).unwrap();
    assert_eq!(over, 8 * 4 * 3);
    let back = RgbImage::read_exr(&path).unwrap();
    assert!(back.all_finite());
    assert!(back.data.iter().all(|p| p[0] == hemi::image::HALF_MAX));
    // Float32 keeps the values.
    merged.write_exr(&path, ExrPrecision::F32).unwrap();
    assert!(RgbImage::read_exr(&path).unwrap().data[0][0] > 1e5);
}

#[test]
fn merged_variance_is_below_every_single_shot() {
    // Flat fields, many pixels: the spread over pixels is the noise.
    let cam = SynthCamera::new(200, 100);
    let radiance = 3.0;
    let times = [1.0 / 32.0, 1.0 / 16.0, 1.0 / 8.0, 0.25];
    let shots: Vec<Shot> = times
        .iter()
        .enumerate()
        .map(|(k, &t)| flat_raw(&cam, radiance, t, 10 + k as u64))
        .collect();
    let spread = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64
    };
    let opts = MergeOptions {
        estimate_ratios: false,
        ..Default::default()
    };
    for weighting in [Weighting::Noise, Weighting::Hat] {
        let merged = merge_bracket(
            &shots,
            None,
            &MergeOptions {
                weighting,
                ..opts.clone()
            },
        )
        .unwrap();
        let v_merged = spread(
            &merged
                .image
                .data
                .iter()
                .map(|p| p[1] as f64)
                .collect::<Vec<_>>(),
        );
        for s in &shots {
            let single = merge_bracket(std::slice::from_ref(s), None, &opts).unwrap();
            let v_single = spread(
                &single
                    .image
                    .data
                    .iter()
                    .map(|p| p[1] as f64)
                    .collect::<Vec<_>>(),
            );
            assert!(
                v_merged < v_single,
                "{weighting:?}: merged {v_merged} vs single {v_single}"
            );
        }
        if weighting == Weighting::Noise {
            // The predicted relative variance matches the measured one.
            let predicted = merged
                .image
                .relvar
                .as_ref()
                .unwrap()
                .iter()
                .map(|v| *v as f64)
                .sum::<f64>()
                / 20000.0;
            let measured_grey = v_merged / 3.0 / radiance.powi(2);
            let r = predicted / measured_grey;
            assert!((0.7..1.4).contains(&r), "relvar predicted/measured = {r}");
        }
    }
    // The noise-aware merge beats the hat.
    let noise = merge_bracket(&shots, None, &opts).unwrap();
    let hat = merge_bracket(
        &shots,
        None,
        &MergeOptions {
            weighting: Weighting::Hat,
            ..opts.clone()
        },
    )
    .unwrap();
    let vn = spread(
        &noise
            .image
            .data
            .iter()
            .map(|p| p[1] as f64)
            .collect::<Vec<_>>(),
    );
    let vh = spread(
        &hat.image
            .data
            .iter()
            .map(|p| p[1] as f64)
            .collect::<Vec<_>>(),
    );
    assert!(vn < vh, "noise {vn} vs hat {vh}");
}

#[test]
fn exposure_ratios_correct_an_inexact_shutter() {
    let (w, h) = (128, 32);
    let cam = SynthCamera::new(w, h);
    let truth = radiance_ramp(w, h, 0.5, 400.0);
    // The 1/30 shutter really runs 0.15 stops long.
    let nominal = [1.0 / 128.0, 1.0 / 32.0, 1.0 / 8.0];
    let actual = [nominal[0], nominal[1] * 2f64.powf(0.15), nominal[2]];
    let shots: Vec<Shot> = (0..3)
        .map(|k| Shot {
            path: format!("{k}").into(),
            width: w,
            height: h,
            exposure: Exposure::explicit(nominal[k]),
            pixels: Pixels::Linear16 {
                data: cam.raw(&truth, actual[k], k as u64),
                black: 512.0,
                white: 16383.0,
            },
        })
        .collect();
    let merged = merge_bracket(&shots, None, &MergeOptions::default()).unwrap();
    let c: Vec<f64> = merged
        .report
        .shots
        .iter()
        .map(|r| r.correction_stops)
        .collect();
    // Relative to its neighbours, shot 1 is 0.15 stops long.
    let rel = c[1] - (c[0] + c[2]) / 2.0;
    assert!((rel - 0.15).abs() < 0.01, "corrections {c:?}");
    assert!(merged.image.meta["hdr.exposure_corrections_stops"].contains(&format!("{:+.5}", c[1])));
    let nominal_only = merge_bracket(
        &shots,
        None,
        &MergeOptions {
            estimate_ratios: false,
            ..Default::default()
        },
    )
    .unwrap();
    let mask = seen_mask(&truth, &nominal);
    let e_est = median_rel_error(&merged.image, &truth, &mask);
    let e_nom = median_rel_error(&nominal_only.image, &truth, &mask);
    assert!(
        e_est < e_nom && e_est < 0.01,
        "estimated {e_est} vs nominal {e_nom}"
    );
}

/// Brackets, their radiance, and the shutter speeds' errors (stops).
type SurveyedBrackets = (Vec<Vec<Shot>>, Vec<Vec<[f64; 3]>>, [f64; 5]);

/// Brackets of one camera whose shutter speeds each run a fixed amount
/// off, of scenes of different brightness, so that a different set of
/// shots is measurable in each (the longest clip in the bright ones, the
/// shortest are dark in the dim ones).
fn surveyed_brackets() -> SurveyedBrackets {
    let (w, h) = (96, 32);
    let cam = SynthCamera::new(w, h);
    let nominal = [1.0 / 512.0, 1.0 / 128.0, 1.0 / 32.0, 1.0 / 8.0, 0.5];
    let errors_stops: [f64; 5] = [0.04, -0.02, 0.03, -0.035, 0.0];
    let mut brackets = Vec::new();
    let mut truths = Vec::new();
    for (b, (lo, hi)) in [(0.5, 60.0), (3.0, 400.0), (20.0, 3000.0), (0.2, 20.0)]
        .into_iter()
        .enumerate()
    {
        let truth = radiance_ramp(w, h, lo, hi);
        let shots = (0..5)
            .map(|k| Shot {
                path: format!("b{b}-{k}").into(),
                width: w,
                height: h,
                exposure: Exposure::explicit(nominal[k]),
                pixels: Pixels::Linear16 {
                    data: cam.raw(
                        &truth,
                        nominal[k] * errors_stops[k].exp2(),
                        (10 * b + k) as u64,
                    ),
                    black: 512.0,
                    white: 16383.0,
                },
            })
            .collect();
        brackets.push(shots);
        truths.push(truth);
    }
    (brackets, truths, errors_stops)
}

/// The scale of a merge against its truth: the median of merged / true
/// over the pixels measured in every channel.
fn scale_of(merged: &hdr::Merged, truth: &[[f64; 3]]) -> f64 {
    let mut r: Vec<f64> = (0..truth.len())
        .filter(|&i| merged.confidence[i] == Confidence::Measured)
        .flat_map(|i| (0..3).map(move |c| (i, c)))
        .map(|(i, c)| merged.image.data[i][c] as f64 / truth[i][c])
        .collect();
    r.sort_by(f64::total_cmp);
    r[r.len() / 2]
}

#[test]
fn a_survey_of_a_sides_brackets_gives_every_bracket_the_same_scale() {
    let (brackets, truths, errors) = surveyed_brackets();
    let mut survey = hdr::ShutterSurvey::new();
    for shots in &brackets {
        survey.add(shots, None, &MergeOptions::default()).unwrap();
    }
    assert_eq!(survey.brackets(), 4);
    let times = survey.times();
    let found = times.speeds();
    assert_eq!(found.len(), 5, "{found:?}");
    // Relative to the median speed, each speed's error is found.
    let mut rel: Vec<f64> = errors.to_vec();
    rel.sort_by(f64::total_cmp);
    let median = rel[2];
    for (e, truth) in found.iter().zip(errors) {
        let applied = e.estimate.applied_stops();
        assert!(
            (applied - (truth - median)).abs() < 0.008,
            "{:.4} s: applied {applied:+.4}, true {:+.4}; all {found:?}",
            e.nominal_s,
            truth - median
        );
    }
    let nominal_only = MergeOptions {
        estimate_ratios: false,
        ..Default::default()
    };
    let (mut surveyed, mut alone) = (Vec::new(), Vec::new());
    for (shots, truth) in brackets.iter().zip(&truths) {
        let times = times.of(shots);
        let timed: Vec<Shot> = shots
            .iter()
            .zip(&times)
            .map(|(s, &t)| Shot {
                exposure: Exposure::explicit(t),
                ..s.clone()
            })
            .collect();
        surveyed.push(scale_of(
            &merge_bracket(&timed, None, &nominal_only).unwrap(),
            truth,
        ));
        let own = merge_bracket(shots, None, &MergeOptions::default()).unwrap();
        alone.push(scale_of(&own, truth));
    }
    let spread = |v: &[f64]| {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(0.0, f64::max);
        hi / lo - 1.0
    };
    println!(
        "scale spread over brackets: surveyed {:.3} %, each alone {:.3} %",
        100.0 * spread(&surveyed),
        100.0 * spread(&alone)
    );
    // Alone, each bracket's gauge is the median of its own measured shots.
    assert!(
        spread(&surveyed) < 0.004,
        "surveyed scales {surveyed:?} (each bracket alone: {alone:?})"
    );
    assert!(
        spread(&alone) > 2.0 * spread(&surveyed),
        "alone {alone:?} vs surveyed {surveyed:?}"
    );
}

#[test]
fn a_speed_at_another_iso_is_surveyed_as_another_speed() {
    let (mut brackets, truths, errors) = surveyed_brackets();
    // The last bracket's longest shot at ISO 200: twice the signal.
    let cam = SynthCamera::new(96, 32);
    let last = brackets.last_mut().unwrap();
    let t = last[4].exposure.seconds;
    last[4].exposure.iso = Some(200);
    last[4].pixels = Pixels::Linear16 {
        data: cam.raw(truths.last().unwrap(), 2.0 * t * errors[4].exp2(), 99),
        black: 512.0,
        white: 16383.0,
    };
    for s in brackets.iter_mut().flatten() {
        s.exposure.iso.get_or_insert(100);
    }
    let mut survey = hdr::ShutterSurvey::new();
    for shots in &brackets {
        survey.add(shots, None, &MergeOptions::default()).unwrap();
    }
    let times = survey.times();
    let found = times.speeds();
    assert_eq!(found.len(), 6, "{found:?}");
    let at_200 = found.iter().find(|e| e.iso == Some(200)).unwrap();
    let at_100 = found
        .iter()
        .find(|e| e.iso == Some(100) && e.nominal_s == t)
        .unwrap();
    // The same shutter at either gain: the same correction, not a stop.
    let d = at_200.estimate.measured_stops - at_100.estimate.measured_stops;
    assert!(d.abs() < 0.01, "{found:?}");
    let iso_200 = &brackets[3][4].exposure;
    assert!(at_200.matches(iso_200) && !at_100.matches(iso_200));
}

#[test]
fn curve_file_roundtrip_keeps_id_and_values() {
    let dir = tempfile::tempdir().unwrap();
    let curve = ResponseCurve::from_fn("cam-a", |z| ((z as f64 + 1.0) / 256.0).powf(2.2)).unwrap();
    let path = dir.path().join("curve.json");
    curve.save(&path).unwrap();
    let back = ResponseCurve::load(&path).unwrap();
    assert_eq!(back.id, curve.id);
    assert_eq!(back.method, curve.method);
    for c in 0..3 {
        for z in 0..256 {
            assert!((back.log_exposure[c][z] - curve.log_exposure[c][z]).abs() < 1e-12);
        }
    }
    curve.write_plot_png(&dir.path().join("curve.png")).unwrap();
    assert!(dir.path().join("curve.png").exists());
}

/// Slope of `ln(merged / truth)` against `ln truth` (green, masked pixels):
/// zero when the merge has no tilt across the radiance range.
fn log_tilt(merged: &RgbImage, truth: &[[f64; 3]], mask: &[bool]) -> f64 {
    let pts: Vec<(f64, f64)> = (0..truth.len())
        .filter(|&i| mask[i] && merged.data[i][1] > 0.0)
        .map(|i| {
            let t = truth[i][1].ln();
            (t, (merged.data[i][1] as f64).ln() - t)
        })
        .collect();
    let n = pts.len() as f64;
    let (mx, my) = (
        pts.iter().map(|p| p.0).sum::<f64>() / n,
        pts.iter().map(|p| p.1).sum::<f64>() / n,
    );
    pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
        / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>()
}

#[test]
fn raw_reference_times_remove_the_tilt_8_bit_data_cannot_see() {
    let (w, h) = (192, 64);
    let cam = SynthCamera::new(w, h);
    let truth = radiance_ramp(w, h, 0.5, 2000.0);
    let nominal = [1.0 / 1024.0, 1.0 / 256.0, 1.0 / 64.0, 1.0 / 16.0, 0.25];
    // Shutter errors with a trend in ln t: 0.02 stops per stop.
    let actual: Vec<f64> = nominal
        .iter()
        .map(|&t: &f64| t * 2f64.powf(0.02 * (t / nominal[2]).log2()))
        .collect();
    let shot = |k: usize, pixels: Pixels| Shot {
        path: format!("shot{k}").into(),
        width: w,
        height: h,
        exposure: Exposure::explicit(nominal[k]),
        pixels,
    };
    let jpeg: Vec<Shot> = (0..nominal.len())
        .map(|k| {
            let y = cam.expose(&truth, actual[k], k as u64 + 1);
            shot(
                k,
                Pixels::Nonlinear8(
                    y.iter()
                        .flat_map(|p| p.map(|v| (s_curve(v) * 255.0).round() as u8))
                        .collect(),
                ),
            )
        })
        .collect();
    let raw: Vec<Shot> = (0..nominal.len())
        .map(|k| {
            shot(
                k,
                Pixels::Linear16 {
                    data: cam.raw(&truth, actual[k], k as u64 + 11),
                    black: cam.black_level as f32,
                    white: cam.white_level as f32,
                },
            )
        })
        .collect();
    let mask = seen_mask(&truth, &nominal);
    let options = CalibrateOptions::default();
    let alone = ResponseCurve::recover(&jpeg, &options).unwrap();
    let pinned = ResponseCurve::recover_with_linear_reference(&jpeg, &raw, &options).unwrap();
    let merge = |c: &ResponseCurve| merge_bracket(&jpeg, Some(c), &MergeOptions::default());
    let tilt_alone = log_tilt(&merge(&alone).unwrap().image, &truth, &mask);
    let tilt_pinned = log_tilt(&merge(&pinned).unwrap().image, &truth, &mask);
    // JPEG alone takes the trend as zero: the merge is tilted by about it.
    assert!(
        tilt_alone.abs() > 0.01,
        "8-bit alone should show the tilt, got {tilt_alone}"
    );
    assert!(
        tilt_pinned.abs() < 0.3 * tilt_alone.abs(),
        "raw reference: tilt {tilt_pinned} vs {tilt_alone} without"
    );
    // A reference bracket missing a speed is refused, naming the shot.
    let err = ResponseCurve::recover_with_linear_reference(&jpeg, &raw[..4], &options)
        .unwrap_err()
        .to_string();
    assert!(err.contains("shot4"), "{err}");
    // An 8-bit reference is refused.
    assert!(ResponseCurve::recover_with_linear_reference(&jpeg, &jpeg, &options).is_err());
}

/// An 8-bit bracket noisier than the merge's model (a JPEG's error grows
/// with detail) gets its variances raised to its samples' own scatter
/// (`hdr.noise_scale`), never lowered; the values do not change, and a
/// linear bracket is left alone.
#[test]
fn jpeg_scatter_beyond_the_model_raises_the_stated_noise() {
    let dir = tempfile::tempdir().unwrap();
    let RampBracket {
        cam,
        truth,
        labels,
        shots,
    } = ramp_bracket(dir.path());
    let curve = ResponseCurve::from_fn("s", |z| inverse_s_curve(z).max(1e-6)).unwrap();
    let options = MergeOptions {
        estimate_ratios: false,
        ..Default::default()
    };
    let clean = merge_bracket(&shots, Some(&curve), &options).unwrap();
    let k0 = clean.report.noise_scale;
    assert!(k0 >= 1.0, "{k0}");
    // Three levels of extra noise per sample, from a generator of this
    // test's own.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut noisy = shots.clone();
    for s in &mut noisy {
        let Pixels::Nonlinear8(data) = &mut s.pixels else {
            panic!("JPEG shots are 8-bit")
        };
        for v in data.iter_mut() {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let step = (state % 7) as i32 - 3;
            *v = (*v as i32 + step).clamp(0, 255) as u8;
        }
    }
    let merged = merge_bracket(&noisy, Some(&curve), &options).unwrap();
    let k = merged.report.noise_scale;
    assert!(k > 2.0 * k0, "{k} vs {k0}");
    assert_eq!(
        merged.image.meta.get("hdr.noise_scale").unwrap(),
        &format!("{k:.4}")
    );
    // The stated noise follows: relvar of measured pixels raised by k.
    let rv = |m: &hdr::Merged| {
        let mut v: Vec<f32> = m
            .image
            .relvar
            .as_ref()
            .unwrap()
            .iter()
            .zip(&m.confidence)
            .filter(|(_, c)| **c == Confidence::Measured)
            .map(|(r, _)| *r)
            .collect();
        v.sort_by(f32::total_cmp);
        v[v.len() / 2] as f64
    };
    assert!(
        rv(&merged) > 2.0 * rv(&clean),
        "{} vs {}",
        rv(&merged),
        rv(&clean)
    );
    // Raw: the sensor model is the noise.
    let raws: Vec<PathBuf> = labels
        .iter()
        .enumerate()
        .map(|(k, l)| {
            cam.write_raw(
                &truth,
                speed(l),
                speed(l).seconds(),
                k as u64 + 1,
                dir.path(),
                &format!("raw{k}"),
            )
            .unwrap()
        })
        .collect();
    let raw = read_bracket(&raws, None, &ReadOptions::default()).unwrap();
    let m = merge_bracket(&raw, None, &options).unwrap();
    assert_eq!(m.report.noise_scale, 1.0);
}
