//! kill -9 at 20 random points of a simulated capture: the final dataset
//! equals an uninterrupted run's, nothing lost, nothing duplicated.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn write_config(dir: &Path) -> std::path::PathBuf {
    let cfg = common::small("[\"back\"]", "");
    let path = dir.join("rig.toml");
    std::fs::write(&path, cfg.to_toml()).unwrap();
    path
}

fn capture(cfg: &Path, session: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rig"));
    c.args(["capture", "--auto-confirm", "--config"])
        .arg(cfg)
        .arg("--session")
        .arg(session);
    c.stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    c
}

fn merge(session: &Path) {
    let st = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(["merge-side", "--side", "back", "--session"])
        .arg(session)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
}

#[test]
fn twenty_kills_leave_the_same_dataset() {
    let tmp = common::tmp().unwrap();
    let cfg = write_config(tmp.path());
    let reference = tmp.path().join("reference");
    let t0 = Instant::now();
    assert!(capture(&cfg, &reference).status().unwrap().success());
    let full = t0.elapsed();
    merge(&reference);

    let crashed = tmp.path().join("crashed");
    // Kill points spread over the run, drawn from a fixed seed.
    let mut seed = 0x5eed_u64;
    let mut kills = 0;
    let mut completed_early = 0;
    while kills < 20 {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let frac = (seed >> 33) as f64 / (1u64 << 31) as f64;
        let mut child = capture(&cfg, &crashed).spawn().unwrap();
        std::thread::sleep(full.mul_f64(frac.clamp(0.02, 1.0)) / 3);
        match child.try_wait().unwrap() {
            Some(_) => completed_early += 1,
            None => {
                child.kill().unwrap(); // SIGKILL
                child.wait().unwrap();
                kills += 1;
            }
        }
        assert!(
            completed_early < 10,
            "the capture finishes too fast to be killed"
        );
    }
    assert!(capture(&cfg, &crashed).status().unwrap().success());
    merge(&crashed);

    let a = common::photo_hashes(&reference);
    let b = common::photo_hashes(&crashed);
    assert_eq!(a.len(), b.len(), "photograph count differs");
    assert_eq!(a, b, "photographs differ");
    // No photograph recorded twice without an invalidation in between.
    let log = std::fs::read_to_string(crashed.join("journal.log")).unwrap();
    let mut seen = std::collections::HashMap::<String, i32>::new();
    for line in log.lines() {
        let json: serde_json::Value =
            serde_json::from_str(line.split_once(' ').unwrap().1).unwrap();
        let key = json["key"].as_str().map(str::to_string);
        match json["type"].as_str().unwrap() {
            "shot" => *seen.entry(key.unwrap()).or_default() += 1,
            "invalidate" => *seen.entry(key.unwrap()).or_default() -= 1,
            _ => {}
        }
    }
    assert!(
        seen.values().all(|&n| n == 1),
        "duplicated photographs: {:?}",
        seen.iter().filter(|(_, &n)| n != 1).collect::<Vec<_>>()
    );
    // Same merged radiance.
    for entry in walk(&reference.join("dataset")) {
        if entry.extension().is_some_and(|e| e == "exr") {
            let rel = entry.strip_prefix(&reference).unwrap();
            let x = hemi::RgbImage::read_exr(&entry).unwrap();
            let y = hemi::RgbImage::read_exr(&crashed.join(rel)).unwrap();
            assert_eq!(x.data, y.data, "{}", rel.display());
        }
    }
    assert!(t0.elapsed() < Duration::from_secs(100));
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}
