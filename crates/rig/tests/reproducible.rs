//! The same capture in two session directories gives the same dataset and
//! the same field, byte for byte: no absolute path in the manifest or the
//! field, EXR attributes in a fixed order. Crash safety can then be judged
//! by comparing files.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn rig(args: &[&str], session: &Path) {
    let st = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args(args)
        .arg("--session")
        .arg(session)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "rig {args:?} failed");
}

/// Captures, merges and fits the back side in `session`.
fn run(cfg: &Path, session: &Path) {
    rig(
        &[
            "capture",
            "--auto-confirm",
            "--config",
            cfg.to_str().unwrap(),
        ],
        session,
    );
    rig(&["merge-side", "--side", "back"], session);
    let dataset = session.join("dataset");
    let reader = hemi::DatasetReader::open(&dataset).unwrap();
    let opts = fit::FitOptions::default();
    let out = session.join("fields/back.rf");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    fit::fit_side_to_file(&reader, hemi::Side::Back, &opts, &out, false).unwrap();
}

/// Every file under `dir`, relative to it, sorted.
fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn two_sessions_of_one_capture_give_identical_files() {
    let tmp = common::tmp();
    let cfg_path = tmp.path().join("rig.toml");
    std::fs::write(&cfg_path, common::small("[\"back\"]", "").to_toml()).unwrap();
    // Different names and depths: nothing of the directory may leak in.
    let a = tmp.path().join("first");
    let b = tmp.path().join("second/session");
    run(&cfg_path, &a);
    run(&cfg_path, &b);
    let mut compared = 0;
    for sub in ["dataset", "fields"] {
        let (fa, fb) = (files(&a.join(sub)), files(&b.join(sub)));
        assert_eq!(fa, fb, "{sub}: different files");
        // Lock files are not output: they may name their holder.
        for rel in fa.iter().filter(|r| !r.to_string_lossy().contains(".lock")) {
            let x = std::fs::read(a.join(sub).join(rel)).unwrap();
            let y = std::fs::read(b.join(sub).join(rel)).unwrap();
            assert!(
                x == y,
                "{sub}/{} differs between the sessions",
                rel.display()
            );
            compared += 1;
        }
    }
    // The manifest, the field and at least one image per pattern.
    assert!(compared > 8, "only {compared} files compared");
    let field = std::fs::read(a.join("fields/back.rf")).unwrap();
    let text = String::from_utf8_lossy(&field);
    assert!(
        !text.contains(&*tmp.path().to_string_lossy()),
        "the field names its directory"
    );
}
