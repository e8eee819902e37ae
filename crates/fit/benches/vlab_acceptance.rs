//! Acceptance on the virtual lab: its physically based scene (light
//! transport to the monitors) is photographed under every pattern of every
//! patch of every side, fitted by each method, relit under three of its
//! environment maps (one with a sun) and compared with its ground truth
//! `Transport::ground_truth`, per material class.
//!
//! `cargo bench -p fit --bench vlab_acceptance`: 96x72 camera; `-- --quick`
//! for 48x36, `-- --large` for 192x144; `-- --turns N` turns of each map
//! about the vertical axis (default 16); `-- --specular-samples N` sub-pixel
//! samples of metal and glass pixels (default 256); `-- --rel-noise S`
//! adds Gaussian noise of relative standard deviation `S` to every
//! photograph (stated in `relvar` as `S^2`; default 0: noise-free, relvar
//! 1e-6). After the error table, a second table gives each class's relit
//! energy (sum over pixels, channels, maps and turns) over the truth's,
//! and a third the share of pixel-patches each model got. `-- --family N`
//! takes member N of the randomised scene family (`vlab::family`; odd
//! members are held out), with its camera and monitor poses, instead of the
//! default scene.

use fit::basis::PatternBasis;
use fit::support::PatchFrame;
use fit::{FitOptions, Method, ReflectanceField, Step};
use hemi::{Hemicube, PatternSet, RgbImage};
use std::collections::BTreeMap;
use std::time::Instant;
use vlab::transport::{Material, Transport, TransportOptions};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let large = args.iter().any(|a| a == "--large");
    let (cw, ch) = if quick {
        (48, 36)
    } else if large {
        (192, 144)
    } else {
        (96, 72)
    };
    // Each map is also turned about the vertical axis: a class's error
    // under one placement of a sharp feature (a window edge, the sun) is
    // decided by a handful of pixel-patches; over several turns it measures
    // the method, not the placement.
    let turns: usize = args
        .iter()
        .position(|a| a == "--turns")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(16)
        .max(1);
    let rotations: Vec<f64> = (0..turns)
        .map(|i| i as f64 * std::f64::consts::TAU / turns as f64)
        .collect();
    let mut cube = Hemicube::default().with_monitor_resolution(256, 192);
    cube.camera.width = cw;
    cube.camera.height = ch;
    // `--family N`: member N of the randomised scene family instead of the
    // default scene (odd members are held out: report on them only).
    let family: Option<u64> = args
        .iter()
        .position(|a| a == "--family")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok());
    let scene = match family {
        Some(n) => vlab::family::member(n),
        None => vlab::scene::Scene::default_scene(),
    };
    // A member's camera and monitors stand where its own draws put them.
    if let Some(n) = family {
        cube = vlab::family::poses(n, &cube);
    }
    // Specular footprints are made of sub-pixel samples: with few of them a
    // glass or mirror pixel's lobe is a handful of isolated points (16
    // samples: two points in a patch with a window between them), which no
    // support of any method represents. The acceptance samples them densely.
    let specular_samples: u32 = args
        .iter()
        .position(|a| a == "--specular-samples")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(256);
    let rel_noise: f64 = args
        .iter()
        .position(|a| a == "--rel-noise")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0f64)
        .max(0.0);
    let opts = TransportOptions {
        progress: false,
        specular_samples,
        ..TransportOptions::default()
    };
    let t = Instant::now();
    let transport = Transport::precompute(&scene, &cube, &opts).expect("transport");
    println!(
        "# vlab acceptance: camera {cw}x{ch}, 4 sides of 256x192 monitors, 4x4 patches; transport ({} samples, {specular_samples} specular, {} bounce) in {:.1} s; each map at {turns} turn(s) about the vertical axis; relative noise {rel_noise}",
        opts.samples,
        opts.bounce_samples,
        t.elapsed().as_secs_f64()
    );
    match family {
        Some(n) => println!(
            "# scene: family member {n} ({}), camera at {:.2?} (vfov {:.1} deg): {}",
            if vlab::family::held_out(n) {
                "held out"
            } else {
                "tuning half"
            },
            cube.camera.position,
            cube.camera.vfov_deg,
            scene
                .objects
                .iter()
                .map(|o| o.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        None => println!("# scene: the default scene"),
    }
    let maps: Vec<(&str, hemi::EnvMap)> = ["sky_with_sun", "studio", "interior"]
        .iter()
        .map(|n| (*n, vlab::envmaps::by_name(n, 256, 128).expect("env map")))
        .collect();
    // truths[map][turn]
    let truths: Vec<Vec<RgbImage>> = maps
        .iter()
        .map(|(_, m)| {
            rotations
                .iter()
                .map(|&rot| transport.ground_truth(m, rot, 1.0).expect("truth"))
                .collect()
        })
        .collect();
    let materials = transport.materials().to_vec();

    for set in [PatternSet::Report9, PatternSet::Moments11] {
        let basis = PatternBasis::new(set);
        // Photographs: render every pattern in every patch of every side.
        let t = Instant::now();
        let mut photos: Vec<Vec<Vec<RgbImage>>> = Vec::new();
        let mut rng = hemi::rng::SplitMix64::new(0x5eed);
        for side in &cube.sides {
            let mut per_patch = Vec::new();
            for p in 0..side.grid.n_patches() {
                let rect = side.patch_rect(p);
                let imgs: Vec<RgbImage> = set
                    .patterns()
                    .iter()
                    .map(|pattern| {
                        let (w, h) = (side.monitor.px_w, side.monitor.px_h);
                        let mut pic = vec![[0.0f32; 3]; (w * h) as usize];
                        for y in rect.y0..rect.y1 {
                            for x in rect.x0..rect.x1 {
                                let (u, v) = rect.uv_of_pixel(x, y);
                                let val = pattern.value(u, v) as f32;
                                pic[(y * w + x) as usize] = [val; 3];
                            }
                        }
                        let mut img = transport.render(side.side, &pic).expect("render");
                        add_noise(&mut img, rel_noise, &mut rng);
                        img
                    })
                    .collect();
                per_patch.push(imgs);
            }
            photos.push(per_patch);
        }
        println!(
            "\n## {set}: {} photographs rendered in {:.1} s",
            cube.sides.len() * 16 * set.patterns().len(),
            t.elapsed().as_secs_f64()
        );
        print!("| method | fit s |");
        let shown: Vec<Material> = Material::ALL
            .iter()
            .copied()
            .filter(|m| materials.contains(m))
            .collect();
        for m in &shown {
            print!(" {} |", m.name());
        }
        println!();
        println!("|---|---|{}", "---|".repeat(shown.len()));
        // (label, map, material) -> relative RMSE, for the acceptance checks.
        let mut per_map: BTreeMap<(String, usize, Material), f64> = BTreeMap::new();
        // (label, map) -> relative RMSE over the objects and the floor (every
        // class but monitor and background, pooled): the measure.
        // With it, per map, each class's share of that pooled squared error.
        let mut scene_map: Vec<SceneErrors> = Vec::new();
        // (label, per class: relit sum, truth sum), for the energy table.
        let mut energy: Vec<(String, ClassSums)> = Vec::new();
        let mut shares: Vec<(String, fit::Histogram)> = Vec::new();
        for opts in [
            FitOptions::with_method(Method::Lightstage),
            FitOptions::with_method(Method::Paper(Step::Pixels(1))),
            FitOptions::with_method(Method::Paper(Step::Fraction(0.05))),
            FitOptions::with_method(Method::Fast),
            FitOptions {
                refine: true,
                ..FitOptions::default()
            },
            FitOptions {
                polish: 1,
                ..FitOptions::default()
            },
            FitOptions {
                select: true,
                ..FitOptions::default()
            },
            FitOptions {
                shear: false,
                ..FitOptions::default()
            },
            FitOptions {
                select: true,
                shear: false,
                ..FitOptions::default()
            },
            FitOptions {
                select: true,
                smooth: false,
                ..FitOptions::default()
            },
            FitOptions {
                pool: true,
                ..FitOptions::default()
            },
            FitOptions {
                select: true,
                pool: true,
                ..FitOptions::default()
            },
            FitOptions {
                select: true,
                cp: true,
                ..FitOptions::default()
            },
            FitOptions {
                select: true,
                shrink: false,
                ..FitOptions::default()
            },
        ] {
            let t = Instant::now();
            let fields: Vec<ReflectanceField> = cube
                .sides
                .iter()
                .zip(&photos)
                .map(|(side, per_patch)| {
                    let patches: Vec<_> = per_patch
                        .iter()
                        .enumerate()
                        .map(|(p, imgs)| {
                            let refs: Vec<&RgbImage> = imgs.iter().collect();
                            fit::worker::fit_patch_images(
                                &basis,
                                PatchFrame::of(&side.patch_rect(p)),
                                &opts,
                                &refs,
                            )
                        })
                        .collect();
                    let mut histogram = fit::Histogram::default();
                    for p in &patches {
                        histogram.add_patch(p, (cw * ch) as usize);
                    }
                    ReflectanceField {
                        header: fit::FieldHeader {
                            side: side.clone(),
                            camera_width: cw,
                            camera_height: ch,
                            pattern_set: set,
                            method: opts.method.name(),
                            select: opts.select,
                            aspect_free: !set.identifies_aspect(),
                            histogram,
                            source: "vlab".into(),
                        },
                        patches,
                    }
                })
                .collect();
            let secs = t.elapsed().as_secs_f64();
            let mut label = opts.method.name();
            if opts.select {
                label.push_str("+select");
            }
            if opts.refine {
                label.push_str("+refine");
            }
            if opts.polish > 0 {
                label.push_str(&format!("+polish{}", opts.polish));
            }
            if opts.pool {
                label.push_str("+pool");
            }
            if opts.cp {
                label.push_str(" (cp)");
            }
            if !opts.smooth {
                label.push_str(" (no smooth)");
            }
            if !opts.shrink {
                label.push_str(" (no shrink)");
            }
            if !opts.shear {
                label.push_str(" (no shear)");
            }
            let mut acc: BTreeMap<Material, (f64, f64)> = BTreeMap::new();
            let mut sums: BTreeMap<Material, (f64, f64)> = BTreeMap::new();
            let layouts: Vec<fit::RelightLayout> = fields
                .iter()
                .map(|f| fit::RelightLayout::new(f).expect("layout"))
                .collect();
            for (mi, ((_, map), truths)) in maps.iter().zip(&truths).enumerate() {
                // Per class: mean over the turns of the squared relative error.
                let mut this_map: BTreeMap<Material, (f64, f64)> = BTreeMap::new();
                let mut scene_rel2 = 0.0;
                let mut class_rel2: BTreeMap<Material, f64> = BTreeMap::new();
                for (&rot, truth) in rotations.iter().zip(truths) {
                    let img = fit::relight::relight_layouts(&layouts, &cube, map, rot, 1.0)
                        .expect("relight");
                    assert!(img.all_finite());
                    let mut per: BTreeMap<Material, (f64, f64)> = BTreeMap::new();
                    for (i, (a, b)) in img.data.iter().zip(&truth.data).enumerate() {
                        let e = per.entry(materials[i]).or_default();
                        let s = sums.entry(materials[i]).or_default();
                        for c in 0..3 {
                            e.0 += (a[c] as f64 - b[c] as f64).powi(2);
                            e.1 += (b[c] as f64).powi(2);
                            s.0 += a[c] as f64;
                            s.1 += b[c] as f64;
                        }
                    }
                    // Each object or floor class's squared error over the
                    // objects' and floor's squared truth.
                    let objects = per
                        .iter()
                        .filter(|(m, _)| !matches!(m, Material::Monitor | Material::Background));
                    let den: f64 = objects.clone().map(|(_, e)| e.1).sum();
                    for (m, e) in objects {
                        let rel2 = if den > 0.0 { e.0 / den } else { e.0 };
                        *class_rel2.entry(*m).or_default() += rel2;
                        scene_rel2 += rel2;
                    }
                    for (m, (num, den)) in per {
                        let rel2 = if den > 0.0 { num / den } else { num };
                        let e = this_map.entry(m).or_default();
                        e.0 += rel2;
                        e.1 += 1.0;
                    }
                }
                let scene = (scene_rel2 / rotations.len() as f64).sqrt();
                let shares: BTreeMap<Material, f64> = class_rel2
                    .into_iter()
                    .map(|(m, e)| {
                        (
                            m,
                            if scene_rel2 > 0.0 {
                                e / scene_rel2
                            } else {
                                0.0
                            },
                        )
                    })
                    .collect();
                match scene_map.iter_mut().find(|(l, _)| *l == label) {
                    Some((_, v)) => v.push((scene, shares)),
                    None => scene_map.push((label.clone(), vec![(scene, shares)])),
                }
                for (m, (sum, n)) in this_map {
                    let rel = (sum / n).sqrt();
                    let e = acc.entry(m).or_default();
                    e.0 += rel * rel;
                    e.1 += 1.0;
                    per_map.insert((label.clone(), mi, m), rel);
                }
            }
            print!("| {label} | {secs:.2} |");
            for m in &shown {
                let (s, n) = acc.get(m).copied().unwrap_or((0.0, 1.0));
                print!(" {:.4} |", (s / n).sqrt());
            }
            println!();
            let mut hist = fit::Histogram::default();
            for f in &fields {
                hist += f.header.histogram;
            }
            shares.push((label.clone(), hist));
            energy.push((label, sums));
        }
        print_energy(&energy, &shown);
        print_scene_per_map(&scene_map, &maps);
        print_shares(&shares);
        print_summary(set, &per_map, maps.len(), &shown);
        // The acceptance, map by map: fast (and fast + select) against paper
        // on every class, and against the light stage on mirror and glass.
        for cand in ["fast", "fast+refine", "fast+select"] {
            let mut worse = Vec::new();
            for (mi, (name, _)) in maps.iter().enumerate() {
                for m in &shown {
                    let get = |l: &str| per_map.get(&(l.to_string(), mi, *m)).copied();
                    let (Some(c), Some(p), Some(l)) = (get(cand), get("paper"), get("lightstage"))
                    else {
                        continue;
                    };
                    if c > p {
                        worse.push(format!("{name}/{}: {c:.4} > paper {p:.4}", m.name()));
                    }
                    if matches!(m, Material::Mirror | Material::Glass) && c >= l {
                        worse.push(format!("{name}/{}: {c:.4} >= lightstage {l:.4}", m.name()));
                    }
                }
            }
            if worse.is_empty() {
                println!("\n{cand}: at least as accurate as paper on every class under every map, better than lightstage on mirror and glass");
            } else {
                println!(
                    "\n{cand}: {} shortfall(s): {}",
                    worse.len(),
                    worse.join("; ")
                );
            }
        }
    }
}

/// One line per set that sums can combine across scenes
/// (`scripts/tuning-sweep.sh`): over the object and floor classes, fast +
/// select's error over paper's (each the RMS over the maps), as the count,
/// the sum of the logarithms and the worst ratio.
fn print_summary(
    set: PatternSet,
    per_map: &BTreeMap<(String, usize, Material), f64>,
    n_maps: usize,
    shown: &[Material],
) {
    let rms = |label: &str, m: Material| -> Option<f64> {
        let v: Vec<f64> = (0..n_maps)
            .filter_map(|mi| per_map.get(&(label.to_string(), mi, m)).copied())
            .collect();
        (v.len() == n_maps).then(|| (v.iter().map(|e| e * e).sum::<f64>() / n_maps as f64).sqrt())
    };
    let (mut n, mut sum_log, mut worst) = (0usize, 0.0f64, 0.0f64);
    for &m in shown {
        if matches!(m, Material::Monitor | Material::Background) {
            continue;
        }
        if let (Some(c), Some(p)) = (rms("fast+select", m), rms("paper", m)) {
            if c > 0.0 && p > 0.0 {
                n += 1;
                sum_log += (c / p).ln();
                worst = worst.max(c / p);
            }
        }
    }
    println!("\nsummary {set} fast+select/paper: n {n} sum_log {sum_log:.6} worst {worst:.4}");
}

/// Per map, the relative RMS error over the objects and the floor (the
/// pixels of every class but monitor and background, pooled; RMS over the
/// turns), and each method's ratio to paper's under that map.
fn print_scene_per_map(scene_map: &[SceneErrors], maps: &[(&str, hemi::EnvMap)]) {
    println!("\nrelit error over the objects and the floor, per map (ratio to paper):\n");
    println!(
        "| method | {} |",
        maps.iter().map(|m| m.0).collect::<Vec<_>>().join(" | ")
    );
    println!("|---|{}", "---|".repeat(maps.len()));
    let paper = scene_map.iter().find(|(l, _)| l == "paper").map(|(_, v)| v);
    for (label, errs) in scene_map {
        let cells: Vec<String> = errs
            .iter()
            .enumerate()
            .map(|(mi, (e, _))| match paper.and_then(|p| p.get(mi)) {
                Some(&(p, _)) if p > 0.0 => format!("{e:.4} ({:.3})", e / p),
                _ => format!("{e:.4}"),
            })
            .collect();
        println!("| {label} | {} |", cells.join(" | "));
    }
    // Where that error comes from: each class's share of the pooled
    // squared error, for paper and fast + select.
    let classes: Vec<Material> = Material::ALL
        .into_iter()
        .filter(|m| !matches!(m, Material::Monitor | Material::Background))
        .collect();
    println!("\nshare of that squared error per class:\n");
    println!(
        "| method | map | {} |",
        classes
            .iter()
            .map(|m| m.name())
            .collect::<Vec<_>>()
            .join(" | ")
    );
    println!("|---|---|{}", "---|".repeat(classes.len()));
    for (label, errs) in scene_map
        .iter()
        .filter(|(l, _)| l == "paper" || l == "fast+select")
    {
        for ((name, _), (_, shares)) in maps.iter().zip(errs) {
            let cells: Vec<String> = classes
                .iter()
                .map(|m| shares.get(m).map_or("-".into(), |v| format!("{v:.3}")))
                .collect();
            println!("| {label} | {name} | {} |", cells.join(" | "));
        }
    }
}

/// Per method: per map, the relative RMS error over the objects and the
/// floor pooled, and each class's share of its squared error.
type SceneErrors = (String, Vec<(f64, BTreeMap<Material, f64>)>);

/// Per class: the relit image's sum and the truth's.
type ClassSums = BTreeMap<Material, (f64, f64)>;

/// Gaussian noise of relative standard deviation `rel` on every channel,
/// stated in `relvar` (noise-free photographs get relvar 1e-6).
fn add_noise(img: &mut RgbImage, rel: f64, rng: &mut hemi::rng::SplitMix64) {
    if rel > 0.0 {
        for px in &mut img.data {
            for c in px.iter_mut() {
                *c = (*c as f64 * (1.0 + rel * rng.normal())) as f32;
            }
        }
    }
    let relvar = if rel > 0.0 { (rel * rel) as f32 } else { 1e-6 };
    img.relvar = Some(vec![relvar; img.data.len()]);
}

/// Each class's relit energy over the truth's, per method.
fn print_energy(energy: &[(String, ClassSums)], shown: &[Material]) {
    println!("\nrelit energy / truth (sum over pixels, channels, maps and turns):\n");
    print!("| method |");
    for m in shown {
        print!(" {} |", m.name());
    }
    println!();
    println!("|---|{}", "---|".repeat(shown.len()));
    for (label, sums) in energy {
        print!("| {label} |");
        for m in shown {
            let (a, b) = sums.get(m).copied().unwrap_or((0.0, 0.0));
            print!(" {:.4} |", if b > 0.0 { a / b } else { 0.0 });
        }
        println!();
    }
}

/// The share of pixel-patches each model got, per method.
fn print_shares(shares: &[(String, fit::Histogram)]) {
    println!("\nshare of pixel-patches per model:\n");
    println!("| method | nothing | diffuse | support | diffuse+support | smooth |");
    println!("|---|---|---|---|---|---|");
    for (label, h) in shares {
        let n = h.total().max(1) as f64;
        println!(
            "| {label} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            h.nothing as f64 / n,
            h.diffuse as f64 / n,
            h.support as f64 / n,
            h.diffuse_support as f64 / n,
            h.smooth as f64 / n
        );
    }
}
