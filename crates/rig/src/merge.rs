//! HDR merge of captured brackets into hemi's dataset layout.
//!
//! [`merge_side`] (also `rig merge-side --session DIR --side back`, so it
//! can run in its own process while the next side is captured) merges every
//! bracket of a completed side with the `hdr` crate, subtracts the object's
//! black image, divides by the calibrated white, and writes
//! `dataset/<side>/p<patch>/<pattern>.exr` plus the manifest entry.

use crate::curve::is_jpeg;
use crate::plan::{ShotKey, Stage};
use crate::session::Session;
use hemi::{DatasetManifest, DatasetWriter, Pattern, RgbImage, Side, SideEntry};
use std::path::{Path, PathBuf};

/// Why a bracket or a side cannot be merged.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    /// A bracket's files cannot be read or merged.
    #[error(transparent)]
    Hdr(#[from] hdr::Error),
    /// The configured response curve cannot be loaded.
    #[error("[camera] response_curve = {path:?}: {source}")]
    Curve {
        /// The configured file.
        path: String,
        /// Why it cannot be used.
        source: hdr::Error,
    },
    /// An 8-bit JPEG bracket and no curve to linearise it.
    #[error(
        "{photograph} is 8-bit non-linear (JPEG): merging it needs the camera's response curve; \
         set `response_curve = \"cam.json\"` in the rig configuration's [camera] table \
         (make one with `hdr calibrate --out cam.json` from a bracket of a static, \
         wide-range scene shot with this camera), or shoot raw (`format = \"raw\"`)"
    )]
    NoCurve {
        /// The first non-linear photograph.
        photograph: PathBuf,
    },
    /// The side is still being captured.
    #[error("side {0} is not completely captured yet")]
    NotCaptured(Side),
    /// The plan has no geometry for the side.
    #[error("side {0} has no geometry")]
    NoGeometry(Side),
    /// A patch's solid pattern, which every patch needs, was not taken.
    #[error("{side} patch {patch}: the solid pattern is missing")]
    SolidMissing {
        /// The side.
        side: Side,
        /// The patch.
        patch: usize,
    },
    /// Another merge holds the dataset.
    #[error(transparent)]
    Lock(#[from] hemi::lock::LockError),
    /// The side's monitor calibration cannot be read.
    #[error(transparent)]
    Calibration(#[from] crate::calibration::CalibrationError),
    /// A merged image or the manifest cannot be written or checked.
    #[error(transparent)]
    Dataset(#[from] hemi::Error),
    /// The manifest on disk cannot be read; it is never replaced.
    #[error("{0}: the dataset's manifest is damaged; repair or remove it (the merged images stay), then merge again")]
    DamagedManifest(hemi::Error),
}

/// Reads and merges one bracket's image files. A body that delivers RAW and
/// JPEG is merged from its raws alone (linear, nothing to calibrate); a
/// JPEG-only bracket needs the camera's response curve, `curve`
/// (`[camera] response_curve`), and is refused with what to do without one.
/// The bracket's exposure ratios are measured from itself; [`merge_side`]
/// measures them once for all brackets of a side instead.
pub fn merge_files(files: &[PathBuf], curve: Option<&Path>) -> Result<RgbImage, MergeError> {
    let curve = curve.map(load_curve).transpose()?;
    let shots = read_files(files, curve.as_ref())?;
    let merged = hdr::merge_bracket(&shots, curve.as_ref(), &hdr::MergeOptions::default())?;
    Ok(merged.image)
}

/// The configured response curve.
fn load_curve(path: &Path) -> Result<hdr::ResponseCurve, MergeError> {
    hdr::ResponseCurve::load(path).map_err(|source| MergeError::Curve {
        path: path.display().to_string(),
        source,
    })
}

/// Reads one bracket's shots: the raws when the body gave both, else the
/// files as they are, refusing 8-bit ones when there is no curve.
fn read_files(
    files: &[PathBuf],
    curve: Option<&hdr::ResponseCurve>,
) -> Result<Vec<hdr::Shot>, MergeError> {
    let raws: Vec<PathBuf> = files.iter().filter(|p| !is_jpeg(p)).cloned().collect();
    let files = if raws.is_empty() { files } else { &raws[..] };
    let shots = hdr::read_bracket(files, None, &hdr::ReadOptions::default())?;
    let nonlinear = shots
        .iter()
        .find(|s| matches!(s.pixels, hdr::Pixels::Nonlinear8(_)));
    if let (Some(shot), None) = (nonlinear, curve) {
        return Err(MergeError::NoCurve {
            photograph: shot.path.clone(),
        });
    }
    Ok(shots)
}

/// The side's shutter speeds measured once, from every patch's solid
/// bracket (the brightest, so the one whose shots overlap most), so that
/// every bracket of the side is merged with the same times: a bracket
/// measured alone has its own gauge (the median of the shots it could
/// measure), which moves its scale against its neighbours' by half a
/// shutter's error, and the fit reads those images side by side.
fn survey_side(
    brackets: &[Vec<PathBuf>],
    curve: Option<&hdr::ResponseCurve>,
) -> Result<hdr::ShutterTimes, MergeError> {
    let mut survey = hdr::ShutterSurvey::new();
    for files in brackets.iter().filter(|f| !f.is_empty()) {
        let shots = read_files(files, curve)?;
        survey.add(&shots, curve, &hdr::MergeOptions::default())?;
    }
    let times = survey.times();
    for e in times.speeds() {
        tracing::info!(
            nominal_s = e.nominal_s,
            measured_stops = format!("{:+.4}", e.estimate.measured_stops),
            sigma_stops = format!("{:.4}", e.estimate.sigma_stops),
            decision = e.estimate.decision.name(),
            brackets = times.brackets(),
            "side's shutter speed"
        );
    }
    Ok(times)
}

/// Merges one bracket with the times of the side's survey.
fn merge_surveyed(
    files: &[PathBuf],
    curve: Option<&hdr::ResponseCurve>,
    survey: &hdr::ShutterTimes,
) -> Result<RgbImage, MergeError> {
    let mut shots = read_files(files, curve)?;
    let decisions: Vec<String> = shots
        .iter()
        .map(|s| match survey.estimate_of(&s.exposure) {
            Some(e) => e.estimate.describe(),
            None => "not-surveyed".into(),
        })
        .collect();
    let times = survey.of(&shots);
    for (shot, t) in shots.iter_mut().zip(times) {
        shot.exposure.seconds = t;
    }
    let options = hdr::MergeOptions {
        estimate_ratios: false,
        ..hdr::MergeOptions::default()
    };
    let mut image = hdr::merge_bracket(&shots, curve, &options)?.image;
    image.meta.insert(
        "rig.exposure_times".into(),
        format!(
            "measured over the side's {} solid brackets: {}",
            survey.brackets(),
            shots
                .iter()
                .map(|s| format!("{:.6e}", s.exposure.seconds))
                .collect::<Vec<_>>()
                .join(",")
        ),
    );
    // The evidence: each speed's measured correction and the decision.
    image
        .meta
        .insert("rig.exposure_decisions".into(), decisions.join(","));
    Ok(image)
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
/// (up to 30 minutes).
pub fn merge_side(session: &Session, side: Side) -> Result<SideEntry, MergeError> {
    if !session.sides_done().contains(&side) {
        return Err(MergeError::NotCaptured(side));
    }
    let _lock = hemi::lock::DirLock::acquire_waiting(
        &session.dir.join("dataset"),
        "dataset.lock",
        "dataset",
        DATASET_LOCK_WAIT,
    )?;
    let plan = &session.plan;
    let setup = plan.cube.side(side).ok_or(MergeError::NoGeometry(side))?;
    let cal_rel = PathBuf::from("calibration").join(format!("{side}.json"));
    let cal = crate::calibration::Calibration::load(&session.dir.join(&cal_rel))?;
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
    let curve = session
        .response_curve()
        .as_deref()
        .map(load_curve)
        .transpose()?;
    let curve = curve.as_ref();
    let solids: Vec<Vec<PathBuf>> = (0..setup.grid.n_patches())
        .map(|patch| {
            files_of(Stage::Pattern {
                patch,
                pattern: Pattern::Solid,
            })
        })
        .collect();
    let survey = survey_side(&solids, curve)?;
    let black = merge_surveyed(&files_of(Stage::Black), curve, &survey)?;
    let mut dataset = DatasetWriter::open_or_create(&session.dir.join("dataset"), || {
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
    })
    // Replacing a manifest that cannot be read would drop the entries of
    // the sides merged before.
    .map_err(MergeError::DamagedManifest)?;
    let mut dark = Vec::new();
    for patch in 0..setup.grid.n_patches() {
        for pattern in plan.pattern_set.patterns() {
            let files = files_of(Stage::Pattern { patch, pattern });
            if files.is_empty() {
                if pattern == Pattern::Solid {
                    return Err(MergeError::SolidMissing { side, patch });
                }
                if !dark.contains(&patch) {
                    dark.push(patch);
                }
                continue;
            }
            let mut img = net_of_black(&merge_surveyed(&files, curve, &survey)?, &black);
            for p in &mut img.data {
                for k in 0..3 {
                    p[k] = (p[k] as f64 / cal.white[k]) as f32;
                }
            }
            img.meta.insert("hemi.side".into(), side.name().into());
            img.meta.insert("hemi.patch".into(), patch.to_string());
            img.meta.insert("hemi.pattern".into(), pattern.name());
            dataset.write_image(side, patch, pattern, &img)?;
        }
    }
    // A dark patch's solid image stays: it says the patch lights nothing.
    let entry = SideEntry {
        side,
        complete: true,
        calibration: Some(PathBuf::from("..").join(&cal_rel)),
        dark_patches: dark,
    };
    dataset.put_side(entry.clone(), &session.plan.sides);
    dataset.commit()?;
    tracing::info!(%side, "side merged into the dataset");
    Ok(entry)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdr::synth::{radiance_ramp, SynthCamera};

    /// A JPEG bracket merges with the camera's curve, is refused without
    /// one (naming the file, the setting and what to do), and a RAW+JPEG
    /// bracket is merged from its raws.
    #[test]
    fn jpeg_brackets_need_the_configured_curve_and_raw_plus_jpeg_merges_the_raws() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (48, 24);
        let cam = SynthCamera::new(w, h);
        let truth = radiance_ramp(w, h, 0.5, 1000.0);
        let mut jpegs = Vec::new();
        let mut raws = Vec::new();
        for (k, label) in ["1/250", "1/60", "1/15", "1/4"].iter().enumerate() {
            let s = hemi::ShutterSpeed::from_label(label).unwrap();
            let p = dir.path().join(format!("shot{k}.jpg"));
            std::fs::write(&p, cam.jpeg(&truth, s, s.seconds(), k as u64).unwrap()).unwrap();
            jpegs.push(p);
            raws.push(
                cam.write_raw(
                    &truth,
                    s,
                    s.seconds(),
                    k as u64,
                    dir.path(),
                    &format!("shot{k}"),
                )
                .unwrap(),
            );
        }
        let e = merge_files(&jpegs, None).unwrap_err();
        assert!(matches!(e, MergeError::NoCurve { .. }), "{e:?}");
        let e = e.to_string();
        assert!(
            e.contains("shot0.jpg") && e.contains("response_curve") && e.contains("hdr calibrate"),
            "{e}"
        );
        let shots = hdr::read_bracket(&jpegs, None, &hdr::ReadOptions::default()).unwrap();
        let curve = hdr::ResponseCurve::recover(&shots, &hdr::CalibrateOptions::default()).unwrap();
        let curve_path = dir.path().join("cam.json");
        curve.save(&curve_path).unwrap();
        let from_jpeg = merge_files(&jpegs, Some(&curve_path)).unwrap();
        assert_eq!((from_jpeg.width, from_jpeg.height), (w, h));
        assert!(from_jpeg.all_finite());
        let missing = merge_files(&jpegs, Some(&dir.path().join("nope.json")))
            .unwrap_err()
            .to_string();
        assert!(
            missing.contains("response_curve") && missing.contains("nope.json"),
            "{missing}"
        );
        // RAW+JPEG: the raws alone, so no curve is needed.
        let both: Vec<PathBuf> = raws.iter().chain(&jpegs).cloned().collect();
        let from_raw = merge_files(&both, None).unwrap();
        let raw_only = merge_files(&raws, None).unwrap();
        assert_eq!(from_raw.data, raw_only.data);
        // The JPEG merge agrees with the raw merge up to a scale (the
        // curve's units) within a few percent in the well-exposed middle.
        let i = (h / 2) * w + w / 2;
        let ratio = from_jpeg.data[i][1] / raw_only.data[i][1];
        let j = (h / 2) * w + w / 3;
        let ratio2 = from_jpeg.data[j][1] / raw_only.data[j][1];
        assert!((ratio / ratio2 - 1.0).abs() < 0.1, "{ratio} vs {ratio2}");
    }
}
