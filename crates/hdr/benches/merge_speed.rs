//! Speed: read and merge a bracket of 7 JPEGs at 3 MP (2048 x 1536) from the
//! virtual lab's DSLR, decoding included, on a 2-thread pool.
//!
//! `cargo bench -p hdr --bench merge_speed` (set `HDR_BENCH_THREADS` to
//! change the pool size). Run on a quiet machine: other processes on the
//! same cores slow it down. Prints wall and CPU seconds (from
//! `/proc/self/stat`, decode and merge apart: CPU / threads is what idle
//! cores would take), a single-thread run, the merge with and without ratio
//! estimation, peak resident memory over the runs, and a textured bracket
//! whose JPEGs have a photograph's size.

mod common;

use hdr::{merge_bracket, read_bracket, MergeOptions, ReadOptions, ResponseCurve};
use std::time::Instant;

/// CPU seconds used by this process so far (user + system), from
/// `/proc/self/stat`; `None` off Linux.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Peak resident memory of this process in MB (`VmHWM`), after
/// [`reset_peak`].
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Resident memory of this process now, in MB (`VmRSS`).
fn rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Resets the peak-RSS counter (Linux: `5` to `/proc/self/clear_refs`).
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

fn main() {
    let threads: usize = std::env::var("HDR_BENCH_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let (w, h) = (2048, 1536);
    let dir = tempfile::tempdir().expect("temp dir");
    let dslr = vlab::Dslr::new(vlab::DslrParams::default()).expect("camera");
    let scene = common::radiance(w, h, 0.002, 4.0);
    let labels = ["1/1000", "1/250", "1/60", "1/15", "1/4", "1", "4"];
    eprintln!("writing 7 JPEGs at {w}x{h} ...");
    let paths = common::bracket(&dslr, &scene, &labels, dir.path(), true, 1);
    // A known curve: calibration is done once per set-up, not per merge.
    let curve = ResponseCurve::from_fn("vlab-true", |z| {
        dslr.inverse_response(1, z as f64 / 255.0).max(1e-7)
    })
    .expect("curve");
    let options = MergeOptions::default();
    // The scene and camera are set-up only: free them before measuring.
    drop(scene);
    drop(dslr);
    let bytes_on_disk: u64 = paths
        .iter()
        .map(|p| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0))
        .sum();
    let before = peak_rss_mb();
    reset_peak();
    let baseline = rss_mb();
    let mut times = Vec::new();
    let mut cpus = Vec::new();
    for run in 0..4 {
        let cpu0 = cpu_seconds();
        let start = Instant::now();
        let mut cpu_read = f64::NAN;
        let (t_read, t_merge) = pool.install(|| {
            let shots = read_bracket(&paths, None, &ReadOptions::default()).expect("read");
            let t_read = start.elapsed().as_secs_f64();
            cpu_read = cpu_seconds()
                .zip(cpu0)
                .map(|(a, b)| a - b)
                .unwrap_or(f64::NAN);
            let merged = merge_bracket(&shots, Some(&curve), &options).expect("merge");
            assert!(merged.image.all_finite());
            (t_read, start.elapsed().as_secs_f64() - t_read)
        });
        let total = start.elapsed().as_secs_f64();
        let cpu = cpu_seconds()
            .zip(cpu0)
            .map(|(a, b)| a - b)
            .unwrap_or(f64::NAN);
        println!(
            "run {run}: decode {t_read:.3} s + merge {t_merge:.3} s = {total:.3} s wall; CPU s: decode {cpu_read:.2} + merge {:.2} = {cpu:.2} ({threads} threads)",
            cpu - cpu_read
        );
        times.push(total);
        cpus.push(cpu);
    }
    // Where the merge's time goes: the same merge with the nominal times
    // (no ratio estimation), on one thread.
    {
        let shots = read_bracket(&paths, None, &ReadOptions::default()).expect("read");
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("thread pool");
        for estimate_ratios in [true, false] {
            let o = MergeOptions {
                estimate_ratios,
                ..options.clone()
            };
            let cpu0 = cpu_seconds();
            one.install(|| merge_bracket(&shots, Some(&curve), &o).expect("merge"));
            let cpu = cpu_seconds()
                .zip(cpu0)
                .map(|(a, b)| a - b)
                .unwrap_or(f64::NAN);
            println!("merge alone, one thread, estimate_ratios {estimate_ratios}: {cpu:.2} CPU s");
        }
    }
    // One thread: the CPU time per megapixel of bracket (all 7 shots of one
    // pixel count once) is what the 2-core wall time is reasoned from on a
    // shared machine: wall on n quiet cores >= that / n.
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    let mut single_cpu = Vec::new();
    for _ in 0..2 {
        let cpu0 = cpu_seconds();
        single.install(|| {
            let shots = read_bracket(&paths, None, &ReadOptions::default()).expect("read");
            let merged = merge_bracket(&shots, Some(&curve), &options).expect("merge");
            assert!(merged.image.all_finite());
        });
        single_cpu.push(
            cpu_seconds()
                .zip(cpu0)
                .map(|(a, b)| a - b)
                .unwrap_or(f64::NAN),
        );
    }
    single_cpu.sort_by(f64::total_cmp);
    let mp = (w * h) as f64 / 1e6;
    println!(
        "single thread: {:.2} CPU s per bracket, {:.3} CPU s per MP of a 7-shot bracket (2 quiet cores: >= {:.2} s wall)",
        single_cpu[0],
        single_cpu[0] / mp,
        single_cpu[0] / 2.0
    );
    if let (Some(b), Some(p), Some(base)) = (before, peak_rss_mb(), baseline) {
        let mb = |x: usize| x as f64 / 1e6;
        println!(
            "peak RSS over the runs {p:.0} MB, {:.0} MB above the {base:.0} MB resident before them (set-up peaked at {b:.0} MB): 7 shots of 8-bit samples {:.0} MB + output {:.0} MB (17 B/px) + files {:.0} MB; 7 float copies would be {:.0} MB",
            p - base,
            mb(7 * 3 * w * h),
            mb(17 * w * h),
            bytes_on_disk as f64 / 1e6,
            mb(7 * 12 * w * h)
        );
    }
    // The smooth ramp compresses to ~150 KB per shot; a textured scene gives
    // JPEGs of a real photograph's size, where decoding costs more.
    {
        let dslr = vlab::Dslr::new(vlab::DslrParams::default()).expect("camera");
        let mut scene = common::radiance(w, h, 0.002, 4.0);
        let mut rng = vlab::Rng::new(5);
        for px in scene.data.iter_mut() {
            let k = (1.0 + 0.6 * (rng.uniform() - 0.5)) as f32;
            for v in px.iter_mut() {
                *v *= k;
            }
        }
        let tdir = tempfile::tempdir().expect("temp dir");
        let tpaths = common::bracket(&dslr, &scene, &labels, tdir.path(), true, 2);
        drop(scene);
        let mb: f64 = tpaths
            .iter()
            .map(|p| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0) as f64)
            .sum::<f64>()
            / 1e6;
        for run in 0..2 {
            let cpu0 = cpu_seconds();
            let start = Instant::now();
            let (cpu_read, t_read) = pool.install(|| {
                let shots = read_bracket(&tpaths, None, &ReadOptions::default()).expect("read");
                let c = cpu_seconds();
                let t = start.elapsed().as_secs_f64();
                let merged = merge_bracket(&shots, Some(&curve), &options).expect("merge");
                assert!(merged.image.all_finite());
                (c, t)
            });
            let total = start.elapsed().as_secs_f64();
            let cpu1 = cpu_seconds();
            let d =
                |a: Option<f64>, b: Option<f64>| a.zip(b).map(|(a, b)| a - b).unwrap_or(f64::NAN);
            println!(
                "textured scene ({mb:.1} MB of JPEG), run {run}: decode {t_read:.3} s + merge {:.3} s = {total:.3} s wall; CPU s: decode {:.2} + merge {:.2} = {:.2}",
                total - t_read,
                d(cpu_read, cpu0),
                d(cpu1, cpu_read),
                d(cpu1, cpu0)
            );
        }
    }
    times.sort_by(f64::total_cmp);
    cpus.sort_by(f64::total_cmp);
    // Wall time suffers when other processes share the cores; CPU time per
    // thread is what a quiet machine would take.
    println!(
        "CPU time per run: median {:.2} s, i.e. {:.2} s on {threads} quiet cores",
        cpus[cpus.len() / 2],
        cpus[cpus.len() / 2] / threads as f64
    );
    println!(
        "7 x 3 MP JPEG bracket, {threads} threads: best {:.3} s, median {:.3} s (target < 1.5 s)",
        times[0],
        times[times.len() / 2]
    );
}
