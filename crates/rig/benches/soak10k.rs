//! Memory over 10,000 simulated shots: resident memory after warm-up and at
//! the end must differ by less than 10 %.
//!
//! `cargo bench -p rig --bench soak10k`

use rig::{Engine, Outcome, RigConfig, Session};
use std::path::Path;

fn rss_kib() -> u64 {
    let s = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    let pages: u64 = s
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    pages * 4
}

fn main() {
    // 8x8 patches x 11 patterns x 5 speeds x 3 sides, full plan: >10,000 shots.
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/rig.sim.toml"
    ))
    .unwrap();
    let text = text
        .replace("grid = [2, 2]", "grid = [8, 8]")
        .replace(
            "sides = [\"back\", \"left\"]",
            "sides = [\"back\", \"left\", \"right\"]",
        )
        .replace("pattern_set = \"report9\"", "pattern_set = \"moments11\"")
        .replace("adaptive = true", "adaptive = false")
        // Memory, not light transport, is measured: the cheap toy model.
        .replace("model = \"lab\"", "model = \"toy\"")
        .replace(
            "bracket = [\"0.5\", \"2\", \"8\", \"30\"]",
            "bracket = [\"0.5\", \"1\", \"2\", \"8\", \"30\"]",
        );
    let cfg = RigConfig::from_toml_str(&text, Path::new("rig.sim.toml")).unwrap();
    let plan = rig::Plan::from_config(&cfg).unwrap();
    println!("{}", plan.summary());
    let dir = tempfile::tempdir_in(if std::path::Path::new("/dev/shm").is_dir() {
        "/dev/shm"
    } else {
        "/tmp"
    })
    .unwrap();
    let session = Session::open(dir.path(), &cfg).unwrap();
    let mut engine = Engine::new(session, rig::backends::build(&cfg).unwrap(), true);
    let control = engine.control();
    let wall = std::time::Instant::now();
    let sampler = std::thread::spawn(move || {
        let mut samples = Vec::new();
        loop {
            let st = control.status();
            samples.push((st.shots_done, rss_kib()));
            if st.state.is_terminal() {
                return samples;
            }
            std::thread::sleep(std::time::Duration::from_millis(200));
        }
    });
    assert_eq!(engine.run().unwrap(), Outcome::Complete);
    let samples = sampler.join().unwrap();
    let n = engine.control().status().shots_done;
    let warm = samples
        .iter()
        .find(|s| s.0 >= 1000)
        .copied()
        .unwrap_or(samples[0]);
    let end = *samples.last().unwrap();
    let growth = end.1 as f64 / warm.1.max(1) as f64 - 1.0;
    println!(
        "{n} shots in {:.1} s wall, {:.1} camera hours; RSS {} KiB after {} shots, {} KiB at the end: growth {:.1} %",
        wall.elapsed().as_secs_f64(),
        engine.control().status().camera_clock_s / 3600.0,
        warm.1,
        warm.0,
        end.1,
        growth * 100.0
    );
    assert!(n >= 10_000, "only {n} shots");
    assert!(growth < 0.10, "memory grew by {:.1} %", growth * 100.0);
}
