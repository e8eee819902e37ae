//! HDR merge of captured brackets into hemi's dataset layout.
//!
//! [`merge_side`] (also `rig merge-side --session DIR --side back`, so it
//! can run in its own process while the next side is captured) merges every
//! bracket of a completed side with the `hdr` crate, subtracts the object's
//! black image, divides by the calibrated white, and writes
//! `dataset/<side>/p<patch>/<pattern>.exr` plus the manifest entry.

use crate::plan::{ShotKey, Stage};
use crate::session::Session;
use hemi::{DatasetManifest, Pattern, RgbImage, Side, SideEntry};
use std::path::{Path, PathBuf};

/// Reads and merges one bracket's image files.
pub fn merge_files(files: &[PathBuf]) -> Result<RgbImage, String> {
    let shots =
        hdr::read_bracket(files, None, &hdr::ReadOptions::default()).map_err(|e| e.to_string())?;
    let merged = hdr::merge_bracket(&shots, None, &hdr::MergeOptions::default())
        .map_err(|e| e.to_string())?;
    Ok(merged.image)
}

/// `image - black`, with the relative variance of the difference; flagged
/// pixels (saturated, dark) keep their flag.
pub fn net_of_black(image: &RgbImage, black: &RgbImage) -> RgbImage {
    let mut out = image.clone();
    let mut relvar = Vec::with_capacity(image.data.len());
    for i in 0..image.data.len() {
        let (a, b) = (image.data[i], black.data[i]);
        let mut net = [0f32; 3];
        for k in 0..3 {
            net[k] = a[k] - b[k];
        }
        out.data[i] = net;
        let ra = image.relvar.as_ref().map_or(0.0, |v| v[i]);
        let rb = black.relvar.as_ref().map_or(0.0, |v| v[i]);
        let la = (a[0] + a[1] + a[2]) as f64 / 3.0;
        let lb = (b[0] + b[1] + b[2]) as f64 / 3.0;
        let ln = la - lb;
        let rv = if ra >= hdr::RELVAR_SATURATED {
            ra
        } else {
            let var = ra as f64 * la * la + rb.min(hdr::RELVAR_MEASURED_MAX) as f64 * lb * lb;
            if ln.abs() > 1e-30 {
                ((var / (ln * ln)) as f32).min(hdr::RELVAR_MEASURED_MAX)
            } else {
                hdr::RELVAR_MEASURED_MAX
            }
        };
        relvar.push(rv);
    }
    out.relvar = Some(relvar);
    out
}

/// How long a merge waits for another merge of the same dataset (another
/// side's) to finish before giving up, naming it.
pub const DATASET_LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(1800);

/// Merges side `side` of the session into the dataset; returns its entry.
/// One merge at a time writes a dataset: a second waits for the first
/// (up to [`DATASET_LOCK_WAIT`]).
pub fn merge_side(session: &Session, side: Side) -> Result<SideEntry, String> {
    if !session.sides_done().contains(&side) {
        return Err(format!("side {side} is not completely captured yet"));
    }
    let _lock = hemi::lock::DirLock::acquire_waiting(
        &session.dir.join("dataset"),
        "dataset.lock",
        "dataset",
        DATASET_LOCK_WAIT,
    )
    .map_err(|e| e.to_string())?;
    let plan = &session.plan;
    let setup = plan
        .cube
        .side(side)
        .ok_or_else(|| format!("side {side} has no geometry"))?;
    let cal_rel = PathBuf::from("calibration").join(format!("{side}.json"));
    let cal = crate::calibration::Calibration::load(&session.dir.join(&cal_rel))
        .map_err(|e| e.to_string())?;
    let files_of = |stage: Stage| -> Vec<PathBuf> {
        crate::config_speeds(plan)
            .iter()
            .filter_map(|&shutter| {
                session.image_files(
                    &ShotKey {
                        side,
                        stage,
                        shutter,
                    }
                    .id(),
                )
            })
            .flatten()
            .collect()
    };
    let black = merge_files(&files_of(Stage::Black))?;
    let dataset = session.dir.join("dataset");
    let mut dark = Vec::new();
    for patch in 0..setup.grid.n_patches() {
        for pattern in plan.pattern_set.patterns() {
            let files = files_of(Stage::Pattern { patch, pattern });
            if files.is_empty() {
                if pattern == Pattern::Solid {
                    return Err(format!(
                        "{side} patch {patch}: the solid pattern is missing"
                    ));
                }
                if !dark.contains(&patch) {
                    dark.push(patch);
                }
                continue;
            }
            let mut img = net_of_black(&merge_files(&files)?, &black);
            for p in &mut img.data {
                for k in 0..3 {
                    p[k] = (p[k] as f64 / cal.white[k]) as f32;
                }
            }
            img.meta.insert("hemi.side".into(), side.name().into());
            img.meta.insert("hemi.patch".into(), patch.to_string());
            img.meta.insert("hemi.pattern".into(), pattern.name());
            let rel = DatasetManifest::image_relpath(side, patch, pattern);
            let path = dataset.join(&rel);
            std::fs::create_dir_all(path.parent().expect("has parent"))
                .map_err(|e| format!("{}: {e}", path.display()))?;
            img.write_exr(&path, hemi::image::ExrPrecision::F32)
                .map_err(|e| e.to_string())?;
        }
    }
    // A dark patch's solid image stays: it says the patch lights nothing.
    let entry = SideEntry {
        side,
        complete: true,
        calibration: Some(PathBuf::from("..").join(&cal_rel)),
        dark_patches: dark,
    };
    update_manifest(&dataset, session, entry.clone())?;
    tracing::info!(%side, "side merged into the dataset");
    Ok(entry)
}

/// Adds or replaces `entry` in the manifest (the caller holds the
/// dataset's lock). A manifest that cannot be read is an error: replacing
/// it would drop the entries of the sides merged before.
fn update_manifest(dataset: &Path, session: &Session, entry: SideEntry) -> Result<(), String> {
    let mut manifest = if dataset.join(hemi::dataset::MANIFEST_FILE).exists() {
        DatasetManifest::load(dataset).map_err(|e| {
            format!("{e}: the dataset's manifest is damaged; repair or remove it (the merged images stay), then merge again")
        })?
    } else {
        DatasetManifest::new(
            session.plan.cube.clone(),
            session.plan.pattern_set,
            // No path: the same capture merged in another directory must
            // give the same manifest, byte for byte.
            format!(
                "rig capture \"{}\", plan {}",
                session.config.name, session.plan.hash
            ),
        )
    };
    manifest.sides.retain(|s| s.side != entry.side);
    manifest.sides.push(entry);
    let order = &session.plan.sides;
    manifest
        .sides
        .sort_by_key(|s| order.iter().position(|o| *o == s.side));
    manifest.validate().map_err(|e| e.to_string())?;
    manifest.save(dataset).map_err(|e| e.to_string())
}
