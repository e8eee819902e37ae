//! How far apart two independent ground truths are: the transport
//! precomputed with two seeds, each re-lit under the procedural maps, their
//! relative RMS difference over the scene (pixels that see a monitor
//! directly or nothing left out) and per material. Monte Carlo noise of the
//! transport (fireflies of caustic paths off the mirror and the gold onto
//! the floor) shows here, in the truth itself.
//!
//! `cargo bench -p vlab --bench truth_noise -- [--width 160 --height 120]
//! [--monitor 64x48] [--samples S --specular-samples S --bounce-samples S]
//! [--caustic-rays R] [--worst N]`; `--worst` also names the N pixels
//! that differ most under each map.
//! the defaults are the demo's (160x120, 64x48 monitors, the quick
//! transport).

use hemi::Hemicube;
use std::time::Instant;
use vlab::{Material, Scene, Transport, TransportOptions};

fn arg<T: std::str::FromStr>(args: &[String], name: &str) -> Option<T> {
    let i = args.iter().position(|a| a == name)?;
    args.get(i + 1)?.parse().ok()
}

/// Relative RMS difference of `a` against `b` over the pixels `keep` picks.
fn rel_diff(a: &hemi::RgbImage, b: &hemi::RgbImage, keep: &dyn Fn(usize) -> bool) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (i, (p, q)) in a.data.iter().zip(&b.data).enumerate() {
        if !keep(i) {
            continue;
        }
        for k in 0..3 {
            let (x, y) = (f64::from(p[k]), f64::from(q[k]));
            num += (x - y) * (x - y);
            den += 0.5 * (x * x + y * y);
        }
    }
    if den > 0.0 {
        (num / den).sqrt()
    } else {
        0.0
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let width = arg(&args, "--width").unwrap_or(160u32);
    let height = arg(&args, "--height").unwrap_or(120u32);
    let (mw, mh) = arg::<String>(&args, "--monitor")
        .and_then(|m| {
            let (w, h) = m.split_once('x')?;
            Some((w.parse().ok()?, h.parse().ok()?))
        })
        .unwrap_or((64u32, 48u32));
    let mut opts = TransportOptions::quick();
    if let Some(s) = arg(&args, "--samples") {
        opts.samples = s;
    }
    if let Some(s) = arg(&args, "--specular-samples") {
        opts.specular_samples = s;
    }
    if let Some(s) = arg(&args, "--bounce-samples") {
        opts.bounce_samples = s;
    }
    if let Some(s) = arg(&args, "--caustic-rays") {
        opts.caustic_rays = s;
    }
    let mut cube = Hemicube::default().with_monitor_resolution(mw, mh);
    cube.camera.width = width;
    cube.camera.height = height;
    let scene = Scene::default_scene();
    let mut transports = Vec::new();
    for seed in [1, 2] {
        let t0 = Instant::now();
        let t = Transport::precompute(
            &scene,
            &cube,
            &TransportOptions {
                seed,
                ..opts.clone()
            },
        )
        .expect("transport");
        println!(
            "seed {seed}: precompute {:.2} s wall, {:.1} MB",
            t0.elapsed().as_secs_f64(),
            t.memory_bytes() as f64 / 1e6
        );
        transports.push(t);
    }
    println!(
        "camera {width}x{height}, monitors {mw}x{mh}, samples {} / specular {} / bounce {} / caustic rays {}",
        opts.samples, opts.specular_samples, opts.bounce_samples, opts.caustic_rays
    );
    let materials = transports[0].materials().to_vec();
    // The scene's classes: every material but the monitors and the dark.
    let classes: Vec<Material> = Material::ALL
        .into_iter()
        .filter(|m| !matches!(m, Material::Monitor | Material::Background))
        .collect();
    print!("| map | scene |");
    for m in &classes {
        print!(" {} |", m.name());
    }
    println!();
    println!("|---|---|{}", "---|".repeat(classes.len()));
    // Both truths under every map, made once for both tables.
    let truths: Vec<(&str, hemi::RgbImage, hemi::RgbImage)> = vlab::envmaps::NAMES
        .iter()
        .map(|&name| {
            let env = vlab::envmaps::by_name(name, 256, 128).expect("map");
            let a = transports[0].ground_truth(&env, 0.0, 1.0).expect("truth");
            let b = transports[1].ground_truth(&env, 0.0, 1.0).expect("truth");
            (name, a, b)
        })
        .collect();
    let scene_px = |i: usize| !matches!(materials[i], Material::Monitor | Material::Background);
    for (name, a, b) in &truths {
        print!("| {name} | {:.2} % |", 100.0 * rel_diff(a, b, &scene_px));
        for &m in &classes {
            let n = materials.iter().filter(|&&x| x == m).count();
            if n == 0 {
                print!(" - |");
            } else {
                print!(" {:.2} % |", 100.0 * rel_diff(a, b, &|i| materials[i] == m));
            }
        }
        println!();
    }
    // Where the scene's difference comes from: each class's share of the
    // summed squared difference, per map.
    println!();
    print!("| map (share of the squared difference) |");
    for m in &classes {
        print!(" {} |", m.name());
    }
    println!();
    println!("|---|{}", "---|".repeat(classes.len()));
    for (name, a, b) in &truths {
        let mut per_class = vec![0.0f64; classes.len()];
        for (i, (p, q)) in a.data.iter().zip(&b.data).enumerate() {
            if let Some(k) = classes.iter().position(|&m| m == materials[i]) {
                per_class[k] += (0..3)
                    .map(|c| (f64::from(p[c]) - f64::from(q[c])).powi(2))
                    .sum::<f64>();
            }
        }
        if let Some(worst) = arg::<usize>(&args, "--worst") {
            let mut by_diff: Vec<(f64, usize)> = a
                .data
                .iter()
                .zip(&b.data)
                .enumerate()
                .filter(|(i, _)| scene_px(*i))
                .map(|(i, (p, q))| {
                    let d = (0..3)
                        .map(|c| (f64::from(p[c]) - f64::from(q[c])).powi(2))
                        .sum::<f64>();
                    (d, i)
                })
                .collect();
            by_diff.sort_by(|x, y| y.0.total_cmp(&x.0));
            for &(d, i) in by_diff.iter().take(worst) {
                eprintln!(
                    "{name}: pixel ({}, {}) {}: {:.4} vs {:.4} (share {:.1} %)",
                    i % width as usize,
                    i / width as usize,
                    materials[i].name(),
                    a.data[i][1],
                    b.data[i][1],
                    100.0 * d / per_class.iter().sum::<f64>().max(1e-300)
                );
            }
        }
        let total: f64 = per_class.iter().sum::<f64>().max(1e-300);
        print!("| {name} |");
        for v in per_class {
            print!(" {:.0} % |", 100.0 * v / total);
        }
        println!();
    }
}
