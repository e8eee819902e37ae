//! Speed: read and merge a bracket of 7 JPEGs at 3 MP (2048 x 1536) from the
//! virtual lab's DSLR, decoding included, on a 2-thread pool.
//!
//! `cargo bench -p hdr --bench merge_speed` (set `HDR_BENCH_THREADS` to
//! change the pool size). Run on a quiet machine: other processes on the
//! same cores slow it down.

mod common;

use hdr::{merge_bracket, read_bracket, MergeOptions, ReadOptions, ResponseCurve};
use std::time::Instant;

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
    let mut times = Vec::new();
    for run in 0..4 {
        let start = Instant::now();
        let (t_read, t_merge) = pool.install(|| {
            let shots = read_bracket(&paths, None, &ReadOptions::default()).expect("read");
            let t_read = start.elapsed().as_secs_f64();
            let merged = merge_bracket(&shots, Some(&curve), &options).expect("merge");
            assert!(merged.image.all_finite());
            (t_read, start.elapsed().as_secs_f64() - t_read)
        });
        let total = start.elapsed().as_secs_f64();
        println!("run {run}: decode {t_read:.3} s + merge {t_merge:.3} s = {total:.3} s ({threads} threads)");
        times.push(total);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "7 x 3 MP JPEG bracket, {threads} threads: best {:.3} s, median {:.3} s (target < 1.5 s)",
        times[0],
        times[times.len() / 2]
    );
}
