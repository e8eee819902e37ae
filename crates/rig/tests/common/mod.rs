//! Shared setup of the rig's integration tests: small simulated configurations.

#![allow(dead_code)]

use rig::RigConfig;
use std::path::Path;

/// The small configuration of `config/rig.sim.toml` on the `toy` model
/// (cheap: for tests of the engine's bookkeeping, not of what it measures),
/// with `extra` TOML lines replacing its sides and appended.
pub fn small(sides: &str, extra: &str) -> RigConfig {
    small_lab(sides, &format!("sim|model = \"toy\"\n{extra}"))
}

/// The small configuration of `config/rig.sim.toml` as it stands: the
/// virtual lab's camera model.
pub fn small_lab(sides: &str, extra: &str) -> RigConfig {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/rig.sim.toml"
    ))
    .unwrap();
    let text = text.replace("sides = [\"back\", \"left\"]", &format!("sides = {sides}"));
    let text = apply(&text, extra);
    RigConfig::from_toml_str(&text, Path::new("test.toml")).unwrap()
}

/// Replaces `key = value` lines of `text` by the lines of `extra` with the
/// same key (within the same table), appending the rest.
pub fn apply(text: &str, extra: &str) -> String {
    let mut out = text.to_string();
    for line in extra.lines().filter(|l| !l.trim().is_empty()) {
        let (table, kv) = line.split_once('|').unwrap_or(("", line));
        let key = kv.split('=').next().unwrap().trim();
        let header = format!("[{table}]\n");
        if !table.is_empty() && !out.contains(&header) {
            // A table the text leaves out (a backend's own) goes at the end.
            out = format!("{}\n{header}", out.trim_end());
        }
        let start = if table.is_empty() {
            0
        } else {
            out.find(&header).expect("table") + header.len()
        };
        let end = out[start..]
            .find("\n[")
            .map_or(out.len(), |e| start + e + 1);
        let section = &out[start..end];
        let new_section = match section
            .lines()
            .position(|l| l.split('=').next().unwrap().trim() == key)
        {
            Some(i) => {
                let mut lines: Vec<&str> = section.lines().collect();
                lines[i] = kv;
                lines.join("\n") + "\n"
            }
            None => format!("{kv}\n{section}"),
        };
        out.replace_range(start..end, &new_section);
    }
    out
}

/// `(key, blake3 of every file)` of a session's effective journal.
pub fn photo_hashes(dir: &Path) -> Vec<(String, Vec<String>)> {
    let cfg_text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    let cfg = RigConfig::from_toml_str(&cfg_text, &dir.join("config.toml")).unwrap();
    let plan = rig::Plan::from_config(&cfg).unwrap();
    let j = rig::journal::Journal::open(&dir.join("journal.log"), &plan.hash, "").unwrap();
    let mut v: Vec<(String, Vec<String>)> = j
        .shots()
        .into_iter()
        .map(|(k, f)| (k, f.into_iter().map(|f| f.blake3).collect()))
        .collect();
    v.sort();
    v
}

/// A temporary directory, in memory where the system has one (the tests
/// kill processes, they do not cut power: fsync costs nothing there).
pub fn tmp() -> tempfile::TempDir {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() {
        tempfile::tempdir_in(shm).unwrap()
    } else {
        tempfile::tempdir().unwrap()
    }
}

/// An engine on a new or resumed session of `cfg` in `dir`, with the
/// devices the configuration names.
pub fn engine(dir: &Path, cfg: &RigConfig, auto_confirm: bool) -> rig::Engine {
    let session = rig::Session::open(dir, cfg).unwrap();
    let devices = rig::backends::build(cfg).unwrap();
    rig::Engine::new(session, devices, auto_confirm)
}

/// `(kind, detail)` of every incident in the session's journal.
pub fn incidents(dir: &Path, cfg: &RigConfig) -> Vec<(String, String)> {
    let plan = rig::Plan::from_config(cfg).unwrap();
    let j = rig::journal::Journal::open(&dir.join("journal.log"), &plan.hash, "").unwrap();
    j.records()
        .iter()
        .filter_map(|r| match r {
            rig::journal::Record::Incident { kind, detail, .. } => {
                Some((kind.clone(), detail.clone()))
            }
            _ => None,
        })
        .collect()
}
