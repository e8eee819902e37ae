//! Speed acceptance: fit rate from memory (fast vs the report's search),
//! a report-scale side end to end from EXR against just reading it, and
//! relighting 1 MP with 64 patches.
//!
//! `cargo bench -p fit --bench speed` (add `-- --quick` for a smaller run,
//! `-- --no-disk` to skip the 7 GB report-scale dataset, `-- --relight-only`,
//! `-- --report-only`, `-- --only <method label>`, `-- --set <pattern set>`
//! for the in-memory rates, default report9).

use fit::basis::PatternBasis;
use fit::support::{PatchFrame, Support};
use fit::synth::Rng;
use fit::{FitOptions, Method, Model, PixelFit, ReflectanceField, Step};
use hemi::{EnvMap, Hemicube, PatchGrid, PatternSet, RgbImage, Side, SideSetup};
use std::time::Instant;

/// CPU seconds this process has used (user + system), from /proc: the
/// machine is shared, so rates per CPU second are reported beside wall time.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 (utime, stime, in clock ticks) are the 12th and
    // 13th after the command name.
    let tick = |i: usize| {
        f.get(i)
            .and_then(|x| x.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (tick(11) + tick(12)) / 100.0
}

/// Photographs of one patch for `n` camera pixels whose functions are random
/// rectangles plus a diffuse part, with 0.5% noise.
fn random_patch_images(
    basis: &PatternBasis,
    frame: PatchFrame,
    n: usize,
    rng: &mut Rng,
) -> Vec<RgbImage> {
    let mut mus = Vec::with_capacity(n);
    let whole = Support::whole(frame).moments(frame);
    for _ in 0..n {
        let w = 1 + (rng.uniform() * frame.w as f64 * 0.3) as u32;
        let h = 1 + (rng.uniform() * frame.h as f64 * 0.3) as u32;
        let x0 = (rng.uniform() * (frame.w - w) as f64) as u32;
        let y0 = (rng.uniform() * (frame.h - h) as f64) as u32;
        let s = Support {
            x0: x0 as u16,
            x1: (x0 + w) as u16,
            y0: y0 as u16,
            y1: (y0 + h) as u16,
        };
        let m = s.moments(frame);
        let (r, d) = (rng.uniform(), 0.2 * rng.uniform());
        mus.push(fit::Moments(std::array::from_fn(|i| {
            r * m[i] + d * whole[i]
        })));
    }
    (0..basis.n_patterns())
        .map(|k| {
            let mut img = RgbImage::new(n, 1);
            let mut relvar = vec![0.0f32; n];
            for (p, mu) in mus.iter().enumerate() {
                let l = basis.readings(mu)[k];
                let y = l * (1.0 + 0.005 * rng.normal());
                img.data[p] = [y as f32, (0.9 * y) as f32, (0.8 * y) as f32];
                relvar[p] = 2.5e-5;
            }
            img.relvar = Some(relvar);
            img
        })
        .collect()
}

fn in_memory(quick: bool, only: Option<&str>, set: PatternSet) {
    println!(
        "## Fit rate from memory ({set}, 256x192-pixel patches, {} threads)",
        rayon::current_num_threads()
    );
    let basis = PatternBasis::new(set);
    let frame = PatchFrame { w: 256, h: 192 };
    let mut rng = Rng::new(1);
    let n = if quick { 200_000 } else { 1_000_000 };
    let n_patches = 4;
    let patches: Vec<Vec<RgbImage>> = (0..n_patches)
        .map(|_| random_patch_images(&basis, frame, n, &mut rng))
        .collect();
    let mut results = Vec::new();
    for (label, opts, pixels) in [
        ("fast", FitOptions::with_method(Method::Fast), n),
        (
            "fast (no shear)",
            FitOptions {
                shear: false,
                ..FitOptions::default()
            },
            n,
        ),
        (
            "fast+refine",
            FitOptions {
                refine: true,
                ..FitOptions::default()
            },
            n,
        ),
        (
            "fast+select",
            FitOptions {
                select: true,
                ..FitOptions::default()
            },
            n,
        ),
        (
            "fast+pool",
            FitOptions {
                pool: true,
                ..FitOptions::default()
            },
            n,
        ),
        (
            "paper (1 px)",
            FitOptions::with_method(Method::Paper(Step::Pixels(1))),
            2000,
        ),
        (
            "paper (5%)",
            FitOptions::with_method(Method::Paper(Step::Fraction(0.05))),
            20000,
        ),
        ("lightstage", FitOptions::with_method(Method::Lightstage), n),
    ] {
        if only.is_some_and(|o| o != label) {
            continue;
        }
        let subs: Vec<Vec<RgbImage>> = patches
            .iter()
            .map(|imgs| {
                imgs.iter()
                    .map(|im| {
                        // Camera rows of 1000 pixels, as an image would have.
                        let mut s = RgbImage::new(1000, pixels / 1000);
                        s.data.copy_from_slice(&im.data[..pixels]);
                        s.relvar = im.relvar.as_ref().map(|v| v[..pixels].to_vec());
                        s
                    })
                    .collect()
            })
            .collect();
        let (t, cpu0) = (Instant::now(), cpu_seconds());
        let mut count = 0usize;
        // Profiling a single method repeats it so that it dominates.
        let reps = if only.is_some() { 10 } else { 1 };
        for sub in std::iter::repeat_n(&subs, reps).flatten() {
            let refs: Vec<&RgbImage> = sub.iter().collect();
            let fits = fit::worker::fit_patch_images(&basis, frame, &opts, &refs);
            std::hint::black_box(&fits);
            count += pixels;
        }
        let secs = t.elapsed().as_secs_f64();
        let cpu = cpu_seconds() - cpu0;
        let rate = count as f64 / secs;
        println!(
            "{label:>14}: {count:>9} pixel-patches in {secs:7.3} s wall ({cpu:6.2} CPU s) = {:7.2} M/s wall, {:7.2} M per CPU-second",
            rate / 1e6,
            count as f64 / cpu / 1e6
        );
        results.push((label, count as f64 / cpu));
    }
    let rate = |l: &str| results.iter().find(|r| r.0 == l).map(|r| r.1);
    if let (Some(fast), Some(paper)) = (rate("fast"), rate("paper (1 px)")) {
        println!(
            "fast / paper(1 px), per CPU-second, same run = {:.0}x",
            fast / paper
        );
    }
    println!();
}

fn report_scale(quick: bool) {
    let (w, h) = if quick { (720, 480) } else { (2160, 1440) };
    println!("## Report-scale side from EXR: 16 patches x 9 patterns at {w}x{h}");
    let dir = std::env::temp_dir().join(format!("fit-bench-report-{w}x{h}"));
    let side = SideSetup::default_for(Side::Back);
    let basis = PatternBasis::new(PatternSet::Report9);
    let mut cube = Hemicube {
        sides: vec![side.clone()],
        ..Hemicube::default()
    };
    cube.camera.width = w;
    cube.camera.height = h;
    if hemi::DatasetReader::open(&dir).is_err() {
        let mut writer = hemi::DatasetWriter::create(
            &dir,
            hemi::DatasetManifest::new(cube, PatternSet::Report9, "fit speed bench"),
        );
        let t = Instant::now();
        let mut rng = Rng::new(2);
        for patch in 0..16 {
            let frame = PatchFrame::of(&side.patch_rect(patch));
            let imgs = random_patch_images(&basis, frame, (w * h) as usize, &mut rng);
            for (pattern, mut img) in PatternSet::Report9.patterns().into_iter().zip(imgs) {
                img.width = w as usize;
                img.height = h as usize;
                writer
                    .write_image(Side::Back, patch, pattern, &img)
                    .unwrap();
            }
        }
        writer.put_side(
            hemi::SideEntry {
                side: Side::Back,
                complete: true,
                calibration: None,
                dark_patches: vec![],
            },
            &[Side::Back],
        );
        writer.commit().unwrap();
        println!(
            "(wrote the dataset to {} in {:.1} s)",
            dir.display(),
            t.elapsed().as_secs_f64()
        );
    }
    let dataset = hemi::DatasetReader::open(&dir).unwrap();
    let (t, cpu0) = (Instant::now(), cpu_seconds());
    for patch in 0..16 {
        for pattern in PatternSet::Report9.patterns() {
            let img = dataset.read_image(Side::Back, patch, pattern).unwrap();
            std::hint::black_box(&img);
        }
    }
    let (read, read_cpu) = (t.elapsed().as_secs_f64(), cpu_seconds() - cpu0);
    let (t, cpu0) = (Instant::now(), cpu_seconds());
    let field = fit::fit_side(&dataset, Side::Back, &FitOptions::default()).unwrap();
    let (total, total_cpu) = (t.elapsed().as_secs_f64(), cpu_seconds() - cpu0);
    std::hint::black_box(&field);
    println!(
        "read only: {read:.2} s wall ({read_cpu:.2} CPU s); fit end to end (fast): {total:.2} s wall ({total_cpu:.2} CPU s); ratio {:.2} wall, {:.2} CPU",
        total / read,
        total_cpu / read_cpu
    );
    println!();
}

fn relight_bench(quick: bool) {
    let (w, h) = if quick { (512, 512) } else { (1024, 1024) };
    println!("## Relight {w}x{h} camera pixels, 64 patches (8x8 grid on 1024x768), every pixel-patch a support");
    let mut side = SideSetup::default_for(Side::Back);
    side.grid = PatchGrid { nu: 8, nv: 8 };
    let mut rng = Rng::new(3);
    let n = w * h;
    let patches: Vec<Vec<PixelFit>> = (0..64)
        .map(|p| {
            let frame = PatchFrame::of(&side.patch_rect(p));
            (0..n as u32)
                .map(|pixel| {
                    // Supports move smoothly across the image (as reflections
                    // do), with a few pixels of jitter.
                    let (cx, cy) = (
                        (pixel as usize % w) as f64 / w as f64,
                        (pixel as usize / w) as f64 / h as f64,
                    );
                    let sw = 1 + (rng.uniform() * 20.0) as u32;
                    let x0 = ((cx * 0.8 + 0.1 * rng.uniform()) * (frame.w - sw) as f64) as u32;
                    let y0 = ((cy * 0.8 + 0.1 * rng.uniform()) * (frame.h - sw) as f64) as u32;
                    PixelFit {
                        pixel,
                        model: Model::Support,
                        identifiable: true,
                        r: [0.01; 3],
                        rd: [0.0; 3],
                        support: Support {
                            x0: x0 as u16,
                            x1: (x0 + sw) as u16,
                            y0: y0 as u16,
                            y1: (y0 + sw) as u16,
                        },
                        shear: 0.0,
                        residual: 0.0,
                        shape: [0.0; 5],
                    }
                })
                .collect()
        })
        .collect();
    let header = fit::FieldHeader {
        side: side.clone(),
        camera_width: w as u32,
        camera_height: h as u32,
        pattern_set: PatternSet::Report9,
        method: "fast".into(),
        select: false,
        aspect_free: true,
        histogram: fit::Histogram::default(),
        source: "bench".into(),
    };
    let field = ReflectanceField { header, patches };
    let env = EnvMap::new(
        256,
        128,
        (0..256 * 128)
            .map(|i| [(i % 256) as f32, 1.0, 2.0])
            .collect(),
    )
    .unwrap();
    let cube = Hemicube {
        sides: vec![side],
        ..Hemicube::default()
    };
    let (t, cpu0) = (Instant::now(), cpu_seconds());
    let layout = fit::RelightLayout::new(&field).unwrap();
    println!(
        "layout (once per field): {:.3} s wall, {:.2} CPU s",
        t.elapsed().as_secs_f64(),
        cpu_seconds() - cpu0
    );
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..3 {
        let (t, cpu0) = (Instant::now(), cpu_seconds());
        let img =
            fit::relight::relight_layouts(std::slice::from_ref(&layout), &cube, &env, 0.2, 1.0)
                .unwrap();
        times.push((t.elapsed().as_secs_f64(), cpu_seconds() - cpu0));
        assert!(img.all_finite());
        last = Some(img);
    }
    times.sort_by(|a, b| a.0.total_cmp(&b.0));
    println!(
        "relight (laid out): median {:.3} s wall, {:.2} CPU s (= {:.3} s on 2 uncontended cores) for {} pixel-patches",
        times[1].0,
        times[1].1,
        times[1].1 / 2.0,
        64 * n
    );
    drop(layout);
    let (t, cpu0) = (Instant::now(), cpu_seconds());
    let direct =
        fit::relight::relight_entries(std::slice::from_ref(&field), &cube, &env, 0.2, 1.0).unwrap();
    println!(
        "relight (direct entries, the former path): {:.3} s wall, {:.2} CPU s",
        t.elapsed().as_secs_f64(),
        cpu_seconds() - cpu0
    );
    let max_rel = direct
        .data
        .iter()
        .zip(&last.unwrap().data)
        .flat_map(|(a, b)| {
            (0..3).map(move |c| ((a[c] - b[c]) as f64).abs() / (a[c] as f64).abs().max(1e-30))
        })
        .fold(0.0, f64::max);
    println!("largest relative difference laid out vs direct: {max_rel:.2e}");
    println!();
}

fn main() {
    // As the fit worker processes do (`fit`, `rigd fit-side`).
    fit::worker::reuse_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    // `--relight-only` repeats just the relight timing (it is the noisiest
    // figure on a shared machine).
    // `--report-only` runs just the report-scale side from EXR.
    if args.iter().any(|a| a == "--report-only") {
        report_scale(quick);
        return;
    }
    if !args.iter().any(|a| a == "--relight-only") {
        // `--only <label>` times one method (for profiling).
        let only = args
            .iter()
            .position(|a| a == "--only")
            .and_then(|i| args.get(i + 1));
        // `--set <pattern set>` (default report9).
        let set = args
            .iter()
            .position(|a| a == "--set")
            .and_then(|i| args.get(i + 1))
            .map(|s| PatternSet::from_name(s).expect("pattern set"))
            .unwrap_or(PatternSet::Report9);
        in_memory(quick, only.map(|s| s.as_str()), set);
        if only.is_some() {
            return;
        }
    }
    relight_bench(quick);
    if args.iter().any(|a| a == "--relight-only") {
        return;
    }
    if !args.iter().any(|a| a == "--no-disk") {
        report_scale(quick);
    }
}
