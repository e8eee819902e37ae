//! The merge against recorded values: small deterministic brackets (raw,
//! and 8-bit through a known curve; noise and hat weights) were merged by
//! the whole-image merge that preceded the row-block one, and their values
//! and relative variances are kept in `tests/data/merge_golden.txt`. Any
//! change to the merge's arithmetic must stay within 1e-6 (relative) of
//! them. `HDR_WRITE_GOLDEN=1 cargo test -p hdr --test golden` rewrites the
//! file (only when a change of results is intended).

use hdr::synth::{radiance_ramp, s_curve, SynthCamera};
use hdr::{merge_bracket, Exposure, MergeOptions, Pixels, ResponseCurve, Shot, Weighting};
use std::path::Path;

const W: usize = 32;
const H: usize = 8;
const TIMES: [f64; 5] = [1.0 / 512.0, 1.0 / 64.0, 1.0 / 8.0, 1.0, 8.0];

fn brackets() -> (Vec<Shot>, Vec<Shot>) {
    let cam = SynthCamera::new(W, H);
    let radiance = radiance_ramp(W, H, 0.0005, 2000.0);
    let shot = |k: usize, pixels: Pixels| Shot {
        path: format!("shot{k}").into(),
        width: W,
        height: H,
        exposure: Exposure::explicit(TIMES[k]),
        pixels,
    };
    // Slightly inexact shutters, so the ratio estimate has work to do.
    let actual = |k: usize| TIMES[k] * (1.0 + 0.02 * ((k as f64) * 1.7).sin());
    let raw = (0..TIMES.len())
        .map(|k| {
            shot(
                k,
                Pixels::Linear16 {
                    data: cam.raw(&radiance, actual(k), k as u64),
                    black: cam.black_level as f32,
                    white: cam.white_level as f32,
                },
            )
        })
        .collect();
    let jpeg = (0..TIMES.len())
        .map(|k| {
            shot(
                k,
                Pixels::Nonlinear8(
                    cam.expose(&radiance, actual(k), 100 + k as u64)
                        .iter()
                        .flat_map(|p| p.map(|v| (s_curve(v) * 255.0).round() as u8))
                        .collect(),
                ),
            )
        })
        .collect();
    (raw, jpeg)
}

fn curve() -> ResponseCurve {
    ResponseCurve::from_fn("s-curve", |z| {
        hdr::synth::inverse_s_curve(z as f64 / 255.0).max(1e-6)
    })
    .unwrap()
}

/// Every value and relvar of the four merges, in order.
fn merged_values() -> Vec<f32> {
    let (raw, jpeg) = brackets();
    let curve = curve();
    let mut out = Vec::new();
    for weighting in [Weighting::Noise, Weighting::Hat] {
        let options = MergeOptions {
            weighting,
            ..Default::default()
        };
        for (shots, c) in [(&raw, None), (&jpeg, Some(&curve))] {
            let m = merge_bracket(shots, c, &options).unwrap();
            for (px, rv) in m.image.data.iter().zip(m.image.relvar.as_ref().unwrap()) {
                out.extend_from_slice(px);
                out.push(*rv);
            }
        }
    }
    out
}

#[test]
fn merge_matches_the_recorded_values_within_1e_6() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/merge_golden.txt");
    let values = merged_values();
    if std::env::var_os("HDR_WRITE_GOLDEN").is_some() {
        let text: Vec<String> = values
            .iter()
            .map(|v| format!("{:08x}", v.to_bits()))
            .collect();
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, text.join("\n") + "\n").unwrap();
    }
    let recorded: Vec<f32> = std::fs::read_to_string(&path)
        .expect("golden file")
        .lines()
        .map(|l| f32::from_bits(u32::from_str_radix(l.trim(), 16).expect("hex")))
        .collect();
    assert_eq!(recorded.len(), values.len());
    let mut worst = 0f64;
    for (i, (a, b)) in values.iter().zip(&recorded).enumerate() {
        let (a, b) = (*a as f64, *b as f64);
        let rel = (a - b).abs() / b.abs().max(1e-30);
        assert!(
            rel <= 1e-6 || (a == 0.0 && b == 0.0),
            "value {i}: {a} vs recorded {b} (relative {rel:e})"
        );
        worst = worst.max(rel);
    }
    eprintln!("worst relative difference from the recorded merge: {worst:e}");
}
