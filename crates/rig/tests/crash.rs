//! kill -9 at 20 random points of a simulated capture: the final dataset
//! equals an uninterrupted run's byte for byte, nothing lost, nothing
//! duplicated.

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
    let tmp = common::tmp();
    let cfg = write_config(tmp.path());
    let reference = tmp.path().join("reference");
    let t0 = Instant::now();
    assert!(capture(&cfg, &reference).status().unwrap().success());
    merge(&reference);

    let crashed = tmp.path().join("crashed");
    let lines = |p: &Path| {
        std::fs::read(p.join("journal.log"))
            .map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count())
    };
    let total = lines(&reference);
    // Twenty kill points spread over the run (journal lines reached), from
    // a fixed seed; the kill lands wherever the capture is at that moment.
    let mut seed = 0x5eed_u64;
    let mut targets: Vec<usize> = (0..20)
        .map(|_| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            1 + ((seed >> 33) as usize % (total - 1))
        })
        .collect();
    targets.sort();
    let mut kills = 0;
    for target in targets {
        let mut child = capture(&cfg, &crashed).spawn().unwrap();
        loop {
            if child.try_wait().unwrap().is_some() {
                break;
            }
            if lines(&crashed) >= target {
                child.kill().unwrap(); // SIGKILL
                kills += 1;
                break;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        child.wait().unwrap();
    }
    assert!(kills >= 15, "only {kills} kills landed");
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
    // The same dataset, byte for byte (images and manifest).
    let mut n = 0;
    for entry in walk(&reference.join("dataset")) {
        if entry.to_string_lossy().ends_with(".lock") {
            continue;
        }
        let rel = entry.strip_prefix(&reference).unwrap();
        let x = std::fs::read(&entry).unwrap();
        let y = std::fs::read(crashed.join(rel)).unwrap();
        assert!(x == y, "{} differs", rel.display());
        n += 1;
    }
    assert!(n > 10, "{n} dataset files");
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
