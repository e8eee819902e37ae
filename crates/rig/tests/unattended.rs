//! Unattended means no operator: once recovery is exhausted the run stops
//! resumably, with the reason and the next step, in bounded time; an
//! attended run waits for its operator at most `operator_timeout_s`, then
//! stops the same way. Through the engine and through `rig capture`
//! exactly as the README prints it. A resumed run ends with the dataset of
//! an uninterrupted one, byte for byte.

mod common;

use rig::{Outcome, RunState};
use std::process::Command;
use std::time::{Duration, Instant};

/// Every capture call from the `from`-th to the `to`-th answers busy: a
/// camera that never gets out of busy within one photograph's ladder.
/// The merged dataset of an uninterrupted run of `config/rig.sim.toml`'s
/// back side on the toy model, file by file.
fn reference_dataset() -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let dir = common::tmp();
    let cfg = common::small("[\"back\"]", "");
    let mut e = common::engine(dir.path(), &cfg, true);
    assert_eq!(e.run().unwrap(), Outcome::Complete);
    rig::merge_side(e.session(), hemi::Side::Back).unwrap();
    dataset_files(dir.path())
}

fn dataset_files(session: &std::path::Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let root = session.join("dataset");
    let mut out = Vec::new();
    let mut dirs = vec![root.clone()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                dirs.push(p);
            } else if !p.to_string_lossy().ends_with(".lock") {
                let bytes = std::fs::read(&p).unwrap();
                out.push((p.strip_prefix(&root).unwrap().to_path_buf(), bytes));
            }
        }
    }
    out.sort();
    assert!(out.len() > 10, "{} files", out.len());
    out
}

fn assert_same_dataset(a: &[(std::path::PathBuf, Vec<u8>)], b: &[(std::path::PathBuf, Vec<u8>)]) {
    let names =
        |v: &[(std::path::PathBuf, Vec<u8>)]| v.iter().map(|f| f.0.clone()).collect::<Vec<_>>();
    assert_eq!(names(a), names(b));
    for (x, y) in a.iter().zip(b) {
        assert!(x.1 == y.1, "{} differs", x.0.display());
    }
}

fn busy_captures(from: u64, to: u64) -> String {
    let faults: Vec<String> = (from..=to)
        .map(|n| format!("{{ op = \"capture\", nth = {n}, kind = \"busy\" }}"))
        .collect();
    format!("sim.faults|scripted = [{}]", faults.join(", "))
}

#[test]
fn a_camera_busy_forever_stops_an_unattended_run_with_the_next_step() {
    let dir = common::tmp();
    let cfg = common::small("[\"back\"]", &busy_captures(4, 400));
    let mut e = common::engine(dir.path(), &cfg, true);
    let control = e.control();
    let started = Instant::now();
    let outcome = e.run().unwrap();
    assert!(started.elapsed() < Duration::from_secs(30));
    let Outcome::Stopped(text) = outcome else {
        panic!("{outcome:?}")
    };
    assert!(text.contains("unattended"), "{text}");
    match control.status().state {
        RunState::Failed { reason, next_step } => {
            assert!(reason.contains("check the camera"), "{reason}");
            assert!(next_step.contains("then resume the session"), "{next_step}");
        }
        s => panic!("{s:?}"),
    }
    // The photographs before the fault are kept; a resumed run with the
    // camera well again continues from them.
    let before = control.status().shots_done;
    assert!(before >= 1, "the photographs before the fault are kept");
    drop(e);
    let well = common::small("[\"back\"]", "");
    let mut again = common::engine(dir.path(), &well, true);
    assert_eq!(again.run().unwrap(), Outcome::Complete);
    assert_eq!(
        again.control().status().shots_done,
        before + again.shots_this_run()
    );
    rig::merge_side(again.session(), hemi::Side::Back).unwrap();
    assert_same_dataset(&dataset_files(dir.path()), &reference_dataset());
}

#[test]
fn an_attended_run_waits_for_its_operator_only_so_long() {
    let dir = common::tmp();
    let extra = format!(
        "{}\nrecovery|operator_timeout_s = 0.3",
        busy_captures(4, 400)
    );
    let cfg = common::small("[\"back\"]", &extra);
    // Attended: the monitor move is confirmed, then nobody answers the
    // camera check.
    let mut e = common::engine(dir.path(), &cfg, false);
    let control = e.control();
    let h = std::thread::spawn(move || e.run().unwrap());
    let deadline = Instant::now() + Duration::from_secs(30);
    while control.status().state.awaited_side().is_none() {
        assert!(Instant::now() < deadline, "{:?}", control.status().state);
        std::thread::sleep(Duration::from_millis(2));
    }
    control.confirm_side(hemi::Side::Back).unwrap();
    let outcome = h.join().unwrap();
    assert!(matches!(outcome, Outcome::Stopped(_)), "{outcome:?}");
    match control.status().state {
        RunState::Failed { reason, next_step } => {
            assert!(reason.contains("nobody answered within 0.3 s"), "{reason}");
            assert!(reason.contains("check the camera"), "{reason}");
            assert!(next_step.contains("check the camera"), "{next_step}");
        }
        s => panic!("{s:?}"),
    }
}

fn write_config(dir: &std::path::Path, extra: &str) -> std::path::PathBuf {
    let cfg = common::small("[\"back\"]", extra);
    let path = dir.join("rig.toml");
    std::fs::write(&path, cfg.to_toml()).unwrap();
    path
}

#[test]
fn rig_capture_exits_non_zero_with_the_reason_and_the_next_step() {
    let dir = common::tmp();
    let cfg = write_config(dir.path(), &busy_captures(4, 400));
    let session = dir.path().join("scan");
    let out = Command::new(env!("CARGO_BIN_EXE_rig"))
        .arg("capture")
        .arg("--config")
        .arg(&cfg)
        .arg("--session")
        .arg(&session)
        .arg("--auto-confirm")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("capture stopped:"), "{err}");
    assert!(err.contains("next step:"), "{err}");
    // Without --auto-confirm nobody could be asked: refused before opening.
    let other = dir.path().join("other");
    let out = Command::new(env!("CARGO_BIN_EXE_rig"))
        .arg("capture")
        .arg("--config")
        .arg(&cfg)
        .arg("--session")
        .arg(&other)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--auto-confirm") && err.contains("rigd run"),
        "{err}"
    );
    assert!(!other.exists());
}

#[test]
fn a_full_session_disk_is_named_as_such_and_the_run_resumes_after_it() {
    // A 300 kB tmpfs in a mount namespace of its own holds the session;
    // `disk.assume_free_bytes` lets the plan past its up-front check so
    // that the disk fills during the capture.
    if Command::new("unshare").arg("--version").output().is_err() {
        panic!("unshare (util-linux) is needed for this test");
    }
    let dir = common::tmp();
    let cfg = write_config(dir.path(), "disk|assume_free_bytes = 100000000000");
    let session = dir.path().join("scan");
    std::fs::create_dir_all(&session).unwrap();
    let script = format!(
        "mount -t tmpfs -o size=300k tmpfs {s} && {rig} capture --config {c} --session {s} --auto-confirm; rc=$?; cp -a {s} {copy}; exit $rc",
        s = session.display(),
        rig = env!("CARGO_BIN_EXE_rig"),
        c = cfg.display(),
        copy = dir.path().join("copy").display()
    );
    let out = Command::new("unshare")
        .args(["-rm", "sh", "-c", &script])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("the session disk is full"), "{err}");
    assert!(err.contains("the camera's card is not the cause"), "{err}");
    assert!(!err.contains("card full"), "{err}");
    // Freed: the copy on a roomy disk resumes to the end.
    let copy = dir.path().join("copy");
    let well = common::small("[\"back\"]", "");
    let mut e = common::engine(&copy, &well, true);
    assert!(!e.session().stored.is_empty());
    assert_eq!(e.run().unwrap(), Outcome::Complete);
    rig::merge_side(e.session(), hemi::Side::Back).unwrap();
    assert_same_dataset(&dataset_files(&copy), &reference_dataset());
}
