//! The worker steps `rigd merge-side` and `rigd fit-side`: thin calls into
//! the rig's merge and the fit crate's worker, run as separate processes by
//! the daemon's supervisor.

use hemi::{DatasetManifest, SideEntry};
use std::path::Path;

/// Merges one captured side of the session in `session` into its dataset
/// (`<session>/dataset`), with the configuration recorded in the session.
pub fn merge_side(session: &Path, side: hemi::Side) -> Result<SideEntry, String> {
    let cfg_path = session.join("config.toml");
    let text = std::fs::read_to_string(&cfg_path)
        .map_err(|e| format!("{}: not a session directory ({e})", session.display()))?;
    let cfg = rig::RigConfig::from_toml_str(&text, &cfg_path).map_err(|e| e.to_string())?;
    // The daemon's engine owns the session while this worker runs: read only.
    let s = rig::Session::open_read_only(session, &cfg).map_err(|e| e.to_string())?;
    rig::merge_side(&s, side)
}

/// Fits one side of the dataset in `dataset` into the field file `out`
/// with the named method; returns a one-line report.
pub fn fit_side(
    dataset: &Path,
    side: hemi::Side,
    out: &Path,
    method: &str,
) -> Result<String, String> {
    let method = fit::Method::from_name(method).ok_or_else(|| {
        format!("unknown fit method `{method}` (fast, paper, paper-<n>px, paper-<p>%, lightstage)")
    })?;
    let opts = fit::FitOptions {
        method,
        ..fit::FitOptions::default()
    };
    let manifest = DatasetManifest::load(dataset).map_err(|e| e.to_string())?;
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    }
    let report = fit::fit_side_to_file(&manifest, dataset, side, &opts, out, false)
        .map_err(|e| format!("fitting side {side} of {}: {e}", dataset.display()))?;
    Ok(format!(
        "{side}: {} pixel-patches fitted ({} patches resumed) in {:.3} s fit + {:.3} s read -> {}",
        report.pixel_patches,
        report.resumed_patches,
        report.fit_s,
        report.read_s,
        out.display()
    ))
}
