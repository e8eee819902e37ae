//! Accuracy against known radiance on brackets from the virtual lab's DSLR:
//! JPEG with a recovered curve (Robertson and Debevec–Malik), and raw; noise
//! weights and the hat for comparison.
//!
//! After one scale per channel (the median ratio), reports the median
//! relative error and the median signed error (bias) per radiance decile,
//! over pixels that at least one shot saw unsaturated and above the noise
//! floor. `cargo bench -p hdr --bench accuracy`. With `HDR_BIAS_PNG=FILE`
//! it also draws the per-decile bias of each case (docs/img/hdr-bias-deciles.png).

mod common;

use hdr::{
    merge_bracket, read_bracket, CalibrateOptions, CurveMethod, MergeOptions, ReadOptions,
    ResponseCurve, Weighting,
};
use hemi::{RgbImage, ShutterSpeed};

fn main() {
    let (w, h) = (1024, 256);
    let dslr = vlab::Dslr::new(vlab::DslrParams::default()).expect("camera");
    let p = dslr.params().clone();
    let scene = common::radiance(w, h, 0.0005, 4.0);
    let labels = ["1/1000", "1/250", "1/60", "1/15", "1/4", "1", "4"];
    // Seen: some shot's expected signal is above 3 read-noise sigmas and
    // below saturation, in every channel.
    let seen_for = |labels: &[&str]| -> Vec<bool> {
        let e_per_l: Vec<f64> = labels
            .iter()
            .map(|l| p.electrons_per_unit * p.actual_seconds(ShutterSpeed::from_label(l).unwrap()))
            .collect();
        scene
            .data
            .iter()
            .map(|px| {
                e_per_l.iter().any(|k| {
                    px.iter().all(|&l| {
                        l as f64 * k > 3.0 * p.read_noise_e && l as f64 * k < 0.98 * p.full_well_e
                    })
                })
            })
            .collect()
    };
    let seen = seen_for(&labels);
    let dir = tempfile::tempdir().expect("temp dir");
    let jpeg_dir = dir.path().join("jpeg");
    let raw_dir = dir.path().join("raw");
    std::fs::create_dir_all(&jpeg_dir).unwrap();
    std::fs::create_dir_all(&raw_dir).unwrap();
    let jpegs = common::bracket(&dslr, &scene, &labels, &jpeg_dir, true, 7);
    let raws = common::bracket(&dslr, &scene, &labels, &raw_dir, false, 7);
    let noise = hdr::SensorNoise {
        full_well_e: p.full_well_e,
        read_noise_e: p.read_noise_e,
    };
    let jpeg_shots = read_bracket(&jpegs, None, &ReadOptions::default()).expect("read jpeg");
    let raw_shots = read_bracket(&raws, None, &ReadOptions::default()).expect("read raw");
    println!(
        "scene {w}x{h}, radiance 0.0005..4 (13 stops), bracket {}",
        labels.join(" ")
    );
    println!(
        "pixels seen unsaturated and above the noise floor: {}",
        seen.iter().filter(|s| **s).count()
    );
    // The shutter errors' trend in ln t: the part 8-bit data cannot see.
    let lt: Vec<f64> = labels
        .iter()
        .map(|l| ShutterSpeed::from_label(l).unwrap().seconds().ln())
        .collect();
    let err: Vec<f64> = labels
        .iter()
        .zip(&lt)
        .map(|(l, t)| p.actual_seconds(ShutterSpeed::from_label(l).unwrap()).ln() - t)
        .collect();
    let n = lt.len() as f64;
    let (mt, me) = (lt.iter().sum::<f64>() / n, err.iter().sum::<f64>() / n);
    let slope = lt
        .iter()
        .zip(&err)
        .map(|(t, e)| (t - mt) * (e - me))
        .sum::<f64>()
        / lt.iter().map(|t| (t - mt).powi(2)).sum::<f64>();
    let span = (4.0f64 / 0.0005).ln();
    println!(
        "true shutter errors: slope {slope:+.5} stops per stop; an exponent error of that size tilts the merge by {:+.2} % from the darkest to the brightest radiance",
        100.0 * (span * slope).abs()
    );
    let raw_noise = MergeOptions {
        noise,
        ..Default::default()
    };
    println!(
        "times measured from the raw bracket (s): {:?}",
        hdr::estimate_exposure_times(&raw_shots, None, &raw_noise)
            .expect("raw times")
            .iter()
            .map(|t| format!("{t:.6}"))
            .collect::<Vec<_>>()
    );
    // Curve: none (raw), recovered from the JPEGs alone, or recovered with
    // the times measured from the raw bracket of the same scene (RAW+JPEG).
    let mut curves: Vec<(&str, Vec<f64>)> = Vec::new();
    for (name, shots, method, reference, weighting) in [
        (
            "raw, noise weights",
            &raw_shots,
            None,
            false,
            Weighting::Noise,
        ),
        ("raw, hat weights", &raw_shots, None, false, Weighting::Hat),
        (
            "jpeg robertson, noise",
            &jpeg_shots,
            Some(CurveMethod::Robertson),
            false,
            Weighting::Noise,
        ),
        (
            "jpeg robertson, hat",
            &jpeg_shots,
            Some(CurveMethod::Robertson),
            false,
            Weighting::Hat,
        ),
        (
            "jpeg debevec, noise",
            &jpeg_shots,
            Some(CurveMethod::Debevec),
            false,
            Weighting::Noise,
        ),
        (
            "jpeg debevec, noise, curve calibrated with raw times",
            &jpeg_shots,
            Some(CurveMethod::Debevec),
            true,
            Weighting::Noise,
        ),
        (
            "jpeg robertson, noise, curve calibrated with raw times",
            &jpeg_shots,
            Some(CurveMethod::Robertson),
            true,
            Weighting::Noise,
        ),
    ] {
        let curve = method.map(|m| {
            let options = CalibrateOptions {
                method: m,
                ..Default::default()
            };
            if reference {
                ResponseCurve::recover_with_linear_reference(shots, &raw_shots, &options)
            } else {
                ResponseCurve::recover(shots, &options)
            }
            .expect("curve")
        });
        let options = MergeOptions {
            weighting,
            noise,
            ..Default::default()
        };
        let merged = merge_bracket(shots, curve.as_ref(), &options).expect("merge");
        curves.push((name, report(name, &merged, &scene, &seen, &p, &labels)));
    }
    // Calibrate once, merge later: a second bracket at other speeds (other
    // shutter errors, new noise), merged with curves from the first.
    let other = ["1/2000", "1/500", "1/125", "1/30", "1/8", "0.5", "2"];
    let other_dir = dir.path().join("other");
    std::fs::create_dir_all(&other_dir).unwrap();
    let other_paths = common::bracket(&dslr, &scene, &other, &other_dir, true, 11);
    let other_shots = read_bracket(&other_paths, None, &ReadOptions::default()).expect("read");
    let other_seen = seen_for(&other);
    println!(
        "\nsecond bracket {}, merged with curves from the first:",
        other.join(" ")
    );
    for (name, reference) in [
        (
            "second bracket, jpeg debevec, curve from the first bracket's JPEGs",
            false,
        ),
        (
            "second bracket, jpeg debevec, curve from the first bracket with raw times",
            true,
        ),
    ] {
        let options = CalibrateOptions::default();
        let curve = if reference {
            ResponseCurve::recover_with_linear_reference(&jpeg_shots, &raw_shots, &options)
        } else {
            ResponseCurve::recover(&jpeg_shots, &options)
        }
        .expect("curve");
        let merge_options = MergeOptions {
            noise,
            ..Default::default()
        };
        let merged = merge_bracket(&other_shots, Some(&curve), &merge_options).expect("merge");
        report(name, &merged, &scene, &other_seen, &p, &other);
    }
    if let Some(path) = std::env::var_os("HDR_BIAS_PNG") {
        plot(&curves, std::path::Path::new(&path));
        println!("\nbias plot written to {}", path.to_string_lossy());
    }
}

/// Per-decile bias, one line per case: x the decile (1..10), y the bias
/// from -1.5 % (bottom) to +1.5 % (top), grid every 0.5 %, zero darker.
/// Colours: raw noise black, raw hat grey, Robertson red (hat: pink),
/// Debevec orange, raw-timed Debevec blue, raw-timed Robertson cyan.
fn plot(curves: &[(&str, Vec<f64>)], path: &std::path::Path) {
    let (w, h) = (640u32, 360u32);
    let (x0, x1, y0, y1) = (30.0, w as f64 - 30.0, 20.0, h as f64 - 20.0);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let ys = |b: f64| y0 + (1.5 - 100.0 * b).clamp(0.0, 3.0) / 3.0 * (y1 - y0);
    let xs = |d: usize| x0 + d as f64 / 9.0 * (x1 - x0);
    for k in 0..=6 {
        let y = ys((k as f64 * 0.5 - 1.5) / 100.0) as u32;
        let shade = if k == 3 { 120 } else { 220 };
        for x in x0 as u32..=x1 as u32 {
            img.put_pixel(x, y.min(h - 1), image::Rgb([shade; 3]));
        }
    }
    for d in 0..10 {
        let x = xs(d) as u32;
        for y in y0 as u32..=y1 as u32 {
            img.put_pixel(x, y, image::Rgb([235; 3]));
        }
    }
    let colour = |name: &str| -> [u8; 3] {
        match name {
            n if n.starts_with("raw, noise") => [0, 0, 0],
            n if n.starts_with("raw, hat") => [150, 150, 150],
            n if n.contains("raw times") && n.contains("debevec") => [30, 80, 230],
            n if n.contains("raw times") => [0, 190, 210],
            n if n.contains("robertson, hat") => [240, 140, 190],
            n if n.contains("robertson") => [220, 30, 30],
            _ => [240, 150, 20],
        }
    };
    for (name, bias) in curves {
        let c = image::Rgb(colour(name));
        for d in 0..bias.len().saturating_sub(1) {
            let (xa, ya, xb, yb) = (xs(d), ys(bias[d]), xs(d + 1), ys(bias[d + 1]));
            for k in 0..=200 {
                let t = k as f64 / 200.0;
                let (x, y) = (xa + t * (xb - xa), ya + t * (yb - ya));
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let (px, py) = ((x as u32 + dx).min(w - 1), (y as u32 + dy).min(h - 1));
                    img.put_pixel(px, py, c);
                }
            }
        }
    }
    img.save(path).expect("write bias plot");
}

fn report(
    name: &str,
    merged: &hdr::Merged,
    truth: &RgbImage,
    seen: &[bool],
    p: &vlab::DslrParams,
    labels: &[&str],
) -> Vec<f64> {
    let mut rows: Vec<(f64, f64)> = Vec::new(); // (truth, signed relative error)
    for c in 0..3 {
        let mut ratios: Vec<f64> = (0..truth.data.len())
            .filter(|&i| seen[i])
            .map(|i| merged.image.data[i][c] as f64 / truth.data[i][c] as f64)
            .collect();
        ratios.sort_by(f64::total_cmp);
        let scale = ratios[ratios.len() / 2];
        rows.extend((0..truth.data.len()).filter(|&i| seen[i]).map(|i| {
            let t = truth.data[i][c] as f64;
            (t, merged.image.data[i][c] as f64 / (scale * t) - 1.0)
        }));
    }
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let all = median(rows.iter().map(|r| r.1.abs()).collect());
    let corr: Vec<String> = merged
        .report
        .shots
        .iter()
        .zip(labels)
        .map(|(s, l)| {
            let actual = p.actual_seconds(ShutterSpeed::from_label(l).unwrap());
            format!(
                "{:+.3}/{:+.3}",
                s.correction_stops,
                (actual / s.nominal_seconds).log2()
            )
        })
        .collect();
    println!(
        "\n{name}: median |relative error| {:.3} % (acceptance < 1.5 %)",
        100.0 * all
    );
    println!(
        "  exposure correction estimated/true stops: {}",
        corr.join(" ")
    );
    println!(
        "  {:>8} {:>12} {:>12} {:>10} {:>10}",
        "decile", "radiance lo", "radiance hi", "median|e|%", "bias %"
    );
    let mut biases = Vec::new();
    for d in 0..10 {
        let part = &rows[rows.len() * d / 10..rows.len() * (d + 1) / 10];
        let e = median(part.iter().map(|r| r.1.abs()).collect());
        let b = median(part.iter().map(|r| r.1).collect());
        biases.push(b);
        println!(
            "  {:>8} {:>12.4e} {:>12.4e} {:>10.3} {:>+10.3}",
            d + 1,
            part[0].0,
            part[part.len() - 1].0,
            100.0 * e,
            100.0 * b
        );
    }
    let worst = biases.iter().fold(0f64, |m, b| m.max(b.abs()));
    println!(
        "  bias: worst decile {:.3} %, spread (max - min) {:.3} %",
        100.0 * worst,
        100.0
            * (biases.iter().cloned().fold(f64::MIN, f64::max)
                - biases.iter().cloned().fold(f64::MAX, f64::min))
    );
    biases
}
