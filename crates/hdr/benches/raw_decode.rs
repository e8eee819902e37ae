//! Speed of camera files at a body's size: decode of a 24 MP raw (a DNG of
//! 6000 x 4000 photosites written by camera-raw's writer) and of a 24 MP
//! JPEG, and the merge of a 7-shot bracket of such raws against the time
//! to read it (target: the merge at most twice the read).
//!
//! `cargo bench -p hdr --bench raw_decode` (`HDR_BENCH_THREADS` sets the
//! pool, 2 by default; `HDR_BENCH_REPEATS` the runs per figure, best of
//! them printed). Files lie in a temporary directory (`TMPDIR`); the first
//! read of each is from the page cache, as on a capture machine that has
//! just written them.

use hdr::synth::{insert_exif, radiance_ramp, SynthCamera};
use hdr::{merge_bracket, read_bracket, read_shot, MergeOptions, ReadOptions};
use hemi::ShutterSpeed;
use std::path::PathBuf;
use std::time::Instant;

/// Best wall time of `repeats` runs of `f`, in seconds, and its last result.
fn best<T>(repeats: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(r);
    }
    (best, out.expect("one run"))
}

/// A 6000 x 4000 JPEG at quality 92 of a smooth ramp with texture, with EXIF.
fn jpeg_24mp(path: &std::path::Path) {
    let (w, h) = (6000u32, 4000u32);
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let t = ((x * 7 + y * 13) % 31) as u8;
        image::Rgb([
            (x * 255 / w) as u8 ^ t,
            (y * 255 / h) as u8,
            ((x + y) % 256) as u8,
        ])
    });
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 92)
        .encode(img.as_raw(), w, h, image::ExtendedColorType::Rgb8)
        .expect("JPEG encoding");
    let shutter = ShutterSpeed::from_label("1/60").expect("label");
    std::fs::write(path, insert_exif(&jpeg, shutter, 100, 8.0)).expect("write JPEG");
}

fn main() {
    let threads: usize = std::env::var("HDR_BENCH_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let repeats: usize = std::env::var("HDR_BENCH_REPEATS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let dir = tempfile::tempdir().expect("temp dir");
    // Each pixel of the synthetic camera is one RGGB cell: 3000 x 2000
    // cells are 6000 x 4000 photosites, 24 MP.
    let (w, h) = (3000, 2000);
    let cam = SynthCamera::new(w, h);
    let truth = radiance_ramp(w, h, 0.5, 4000.0);
    let labels = ["1/1000", "1/250", "1/60", "1/15", "1/4", "1", "4"];
    eprintln!("writing 7 DNGs of 6000x4000 photosites and a 6000x4000 JPEG ...");
    let raws: Vec<PathBuf> = labels
        .iter()
        .enumerate()
        .map(|(k, label)| {
            let s = ShutterSpeed::from_label(label).expect("label");
            cam.write_raw(
                &truth,
                s,
                s.seconds(),
                k as u64,
                dir.path(),
                &format!("shot{k}"),
            )
            .expect("write DNG")
        })
        .collect();
    drop(truth);
    let jpeg = dir.path().join("shot.jpg");
    jpeg_24mp(&jpeg);
    let mb = |p: &PathBuf| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0) as f64 / 1e6;
    let read = ReadOptions::default();
    let options = MergeOptions::default();

    let (bytes_s, _) = best(repeats, || {
        raws.iter()
            .map(|p| std::fs::read(p).expect("read").len())
            .sum::<usize>()
    });
    let (raw_s, _) = best(repeats, || read_shot(&raws[0], &read).expect("decode DNG"));
    let (jpeg_s, _) = best(repeats, || read_shot(&jpeg, &read).expect("decode JPEG"));
    let (read_s, shots) = best(repeats, || {
        pool.install(|| read_bracket(&raws, None, &read).expect("read bracket"))
    });
    let (merge_s, merged) = best(repeats, || {
        pool.install(|| merge_bracket(&shots, None, &options).expect("merge"))
    });
    assert!(merged.image.all_finite(), "merge gave NaN or inf");

    println!("24 MP camera files, {threads} threads, best of {repeats}");
    println!("| step | files | MB | seconds | per file |");
    println!("|---|---|---|---|---|");
    let total_mb: f64 = raws.iter().map(mb).sum();
    println!(
        "| bytes of the raws (page cache) | 7 | {total_mb:.0} | {bytes_s:.3} | {:.3} |",
        bytes_s / 7.0
    );
    println!(
        "| decode one DNG 6000x4000 (rawler, 2x2 cells) | 1 | {:.0} | {raw_s:.3} | {raw_s:.3} |",
        mb(&raws[0])
    );
    println!(
        "| decode one JPEG 6000x4000 | 1 | {:.1} | {jpeg_s:.3} | {jpeg_s:.3} |",
        mb(&jpeg)
    );
    println!(
        "| read the 7-shot raw bracket | 7 | {total_mb:.0} | {read_s:.3} | {:.3} |",
        read_s / 7.0
    );
    println!(
        "| merge the 7-shot raw bracket (3000x2000 RGB) | 7 | | {merge_s:.3} | {:.3} |",
        merge_s / 7.0
    );
    let ratio = merge_s / read_s;
    println!(
        "merge / read = {ratio:.2} (target at most 2): {}",
        if ratio <= 2.0 { "met" } else { "NOT met" }
    );
}
