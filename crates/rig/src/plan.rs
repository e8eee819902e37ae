//! The capture plan: every photograph a configuration can ask for, its
//! estimated camera time and disk space, and the check that the disk can
//! hold it.
//!
//! First, when the body shoots JPEG (or RAW+JPEG) and `[camera]
//! response_curve` names no curve, the response-curve calibration: one
//! bracket of [`crate::curve::curve_picture`] with the camera aimed at the
//! monitor, keyed to the first side (`<side>/curve/<shutter>`).
//! Per side, in order: monitor calibration (camera aimed at the monitor:
//! ramp pictures at several places, full white, full black), the object
//! under an all-black picture, then every patch with the solid pattern
//! first. The full plan photographs every pattern with the configured
//! bracket; adaptive capture takes a subset of it (dark patches' gradients
//! skipped, shorter brackets), decided from the photographs themselves, so
//! the full plan is also the adaptive plan's upper bound.

use crate::config::{ConfigError, RigConfig};
use hemi::{Hemicube, Pattern, PatternSet, ShutterSpeed, Side};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What a photograph is of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stage {
    /// The response-curve calibration's picture (camera aimed at the monitor).
    ResponseCurve,
    /// The response-curve picture photographed once more at the middle
    /// speed of the calibration bracket: two photographs of one still
    /// picture differ by the camera's noise alone, which is measured from
    /// them and stored with the curve.
    CurveRepeat,
    /// Calibration ramp picture `picture` arranged for screen place `place`.
    Ramp {
        /// Screen arrangement.
        place: u32,
        /// Which group of levels.
        picture: u32,
    },
    /// Calibration: the monitor all white.
    CalWhite,
    /// Calibration: the monitor all black.
    CalBlack,
    /// The object under an all-black picture (the black level to subtract).
    Black,
    /// The object under one pattern in one patch.
    Pattern {
        /// Patch index.
        patch: usize,
        /// Pattern.
        pattern: Pattern,
    },
}

impl Stage {
    /// Path of the stage's photographs below the side's directory.
    pub fn dir_name(&self) -> String {
        match self {
            Stage::ResponseCurve => "curve".into(),
            Stage::CurveRepeat => "curve-repeat".into(),
            Stage::Ramp { place, picture } => format!("cal/ramp-{place}-{picture:02}"),
            Stage::CalWhite => "cal/white".into(),
            Stage::CalBlack => "cal/black".into(),
            Stage::Black => "black".into(),
            Stage::Pattern { patch, pattern } => format!("p{patch:03}/{}", pattern.name()),
        }
    }
}

/// One photograph: side, stage and shutter speed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ShotKey {
    /// The side.
    pub side: Side,
    /// What is on the monitor and where the camera points.
    pub stage: Stage,
    /// Shutter speed.
    pub shutter: ShutterSpeed,
}

impl ShotKey {
    /// Stable identifier, e.g. `back/p003/grad045/1-250`.
    pub fn id(&self) -> String {
        format!(
            "{}/{}/{}",
            self.side,
            self.stage.dir_name(),
            shutter_stem(self.shutter)
        )
    }

    /// Directory (relative to the session) and file stem of its files.
    pub fn location(&self) -> (PathBuf, String) {
        (
            PathBuf::from("photos")
                .join(self.side.name())
                .join(self.stage.dir_name()),
            shutter_stem(self.shutter),
        )
    }
}

/// A shutter label usable in file names (`1/250` -> `1-250`, `0.3` -> `0.3s`).
pub fn shutter_stem(s: ShutterSpeed) -> String {
    let l = s.label().replace('/', "-");
    if l.contains('-') {
        l
    } else {
        format!("{l}s")
    }
}

/// Estimated cost of a plan.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Estimate {
    /// Photographs.
    pub n_photos: u64,
    /// Camera time (shutter, overhead, settle).
    pub camera_time: Duration,
    /// Bytes on disk (photographs and merged images).
    pub disk_bytes: u64,
}

impl std::ops::AddAssign for Estimate {
    fn add_assign(&mut self, o: Estimate) {
        self.n_photos += o.n_photos;
        self.camera_time += o.camera_time;
        self.disk_bytes += o.disk_bytes;
    }
}

/// A plan problem.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The disk cannot hold the capture.
    #[error("{dir}: the plan needs {needed} bytes (with the {reserve} byte reserve) but only {free} are free; free space or choose a smaller plan")]
    DiskTooSmall {
        /// The session directory.
        dir: PathBuf,
        /// Bytes needed including the reserve.
        needed: u64,
        /// The reserve of `disk.reserve_bytes`.
        reserve: u64,
        /// Bytes free.
        free: u64,
    },
    /// Free space could not be measured.
    #[error("{dir}: cannot measure free space: {reason}")]
    FreeSpace {
        /// The directory.
        dir: PathBuf,
        /// Why.
        reason: String,
    },
}

/// The plan of a configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// Geometry (camera, monitors, grids).
    pub cube: Hemicube,
    /// Sides in capture order.
    pub sides: Vec<Side>,
    /// Pattern set.
    pub pattern_set: PatternSet,
    /// The full bracket.
    pub bracket: Vec<ShutterSpeed>,
    /// The calibration bracket (also the response curve's).
    pub calibration_bracket: Vec<ShutterSpeed>,
    /// Whether the plan begins with the response-curve calibration (a
    /// body shooting JPEG without `[camera] response_curve`).
    pub calibrates_curve: bool,
    /// Screen places per calibration level.
    pub places: u32,
    /// Ramp tiles per picture.
    pub tiles: [u32; 2],
    /// Camera seconds per shot beyond the shutter.
    pub overhead: Duration,
    /// Display settle time.
    pub settle: Duration,
    /// Bytes per photograph.
    pub bytes_per_shot: u64,
    /// Adaptive capture.
    pub adaptive: bool,
    /// Test photographs of the side check per side (at the bracket's
    /// shortest speed), counted in the estimate.
    pub side_check_shots: usize,
    /// Hash of everything that decides the photographs.
    pub hash: String,
    /// Exposures the CRT rule changed (`display.short_exposures =
    /// "round-up"`): each bracket above holds the speeds actually used.
    pub crt_rounded: Vec<RoundedExposure>,
}

/// A bracket speed too short for the CRT, replaced by the fastest camera
/// speed spanning `display.min_exposure_frames` refresh periods
/// ([`hemi::crt::CrtTiming::check`]).
#[derive(Clone, Debug, PartialEq)]
pub struct RoundedExposure {
    /// `capture.bracket` or `calibration.bracket`.
    pub bracket: &'static str,
    /// The speed configured.
    pub requested: ShutterSpeed,
    /// The speed photographed with.
    pub used: ShutterSpeed,
    /// Refresh periods the used speed spans.
    pub frames: f64,
    /// Largest relative error of the partial period left over.
    pub partial_frame_error: f64,
}

/// Applies the CRT rule to one bracket: every speed checked, rounded ones
/// recorded, the result sorted and without repeats (two short speeds can
/// round to the same one).
fn crt_bracket(
    cfg: &RigConfig,
    name: &'static str,
    speeds: &[ShutterSpeed],
    rounded: &mut Vec<RoundedExposure>,
) -> Result<Vec<ShutterSpeed>, PlanError> {
    let Some(crt) = cfg.display.crt_timing() else {
        return Ok(speeds.to_vec());
    };
    let mut used = Vec::with_capacity(speeds.len());
    for (i, &s) in speeds.iter().enumerate() {
        let check = crt.check(s).map_err(|e| ConfigError::Invalid {
            path: PathBuf::from("<configuration>"),
            field: format!("{name}[{i}]"),
            reason: e.to_string(),
        })?;
        if check.rounded() {
            rounded.push(RoundedExposure {
                bracket: name,
                requested: s,
                used: check.used,
                frames: check.frames,
                partial_frame_error: check.partial_frame_error,
            });
        }
        used.push(check.used);
    }
    used.sort();
    used.dedup();
    Ok(used)
}

impl Plan {
    /// The plan of `cfg`.
    pub fn from_config(cfg: &RigConfig) -> Result<Plan, PlanError> {
        let cube = cfg.hemicube()?;
        let (w, h) = (cube.camera.width as u64, cube.camera.height as u64);
        let bytes_per_shot = match cfg.camera.format {
            devices::ImageFormat::Raw => w * h * 6 + 4096,
            devices::ImageFormat::Jpeg => w * h + 65536,
            devices::ImageFormat::RawPlusJpeg => w * h * 7 + 69632,
        };
        // What decides the photographs; recovery, timeouts and injected
        // faults may change between runs of one session.
        let mut decisive = serde_json::json!({
            "geometry": cube,
            "capture": cfg.capture,
            "calibration": cfg.calibration,
            "format": cfg.camera.format,
            "camera_backend": cfg.camera.backend,
            "display": [cfg.display.backend.clone(), cfg.display.refresh_hz.to_string(), cfg.display.settle_frames.to_string()],
            "sim_model": cfg.sim.model,
        });
        let mut crt_rounded = Vec::new();
        let bracket = crt_bracket(
            cfg,
            "capture.bracket",
            &cfg.capture.bracket,
            &mut crt_rounded,
        )?;
        let calibration_bracket = match &cfg.calibration.bracket {
            Some(b) => crt_bracket(cfg, "calibration.bracket", b, &mut crt_rounded)?,
            None => bracket.clone(),
        };
        if !crt_rounded.is_empty() {
            // The speeds used decide the photographs; plans without rounding
            // keep their hash.
            decisive["crt_brackets"] = serde_json::json!([
                bracket.iter().map(|s| s.label()).collect::<Vec<_>>(),
                calibration_bracket
                    .iter()
                    .map(|s| s.label())
                    .collect::<Vec<_>>(),
            ]);
        }
        let calibrates_curve =
            cfg.camera.response_curve.is_none() && cfg.camera.format != devices::ImageFormat::Raw;
        if calibrates_curve {
            // Plans without the step keep their hash.
            decisive["response_curve_calibration"] = serde_json::json!(true);
        }
        let hash = blake3::hash(decisive.to_string().as_bytes()).to_hex()[..32].to_string();
        Ok(Plan {
            calibrates_curve,
            sides: cfg.capture.sides.clone(),
            pattern_set: cfg.capture.pattern_set,
            bracket,
            calibration_bracket,
            crt_rounded,
            places: cfg.calibration.places,
            tiles: cfg.calibration_tiles(&cube),
            overhead: Duration::from_secs_f64(cfg.camera.overhead_s),
            settle: Duration::from_secs_f64(
                cfg.display.settle_frames as f64 / cfg.display.refresh_hz,
            ),
            bytes_per_shot,
            adaptive: cfg.capture.adaptive,
            side_check_shots: crate::side_check::pictures(cfg.side_check()).len(),
            hash,
            cube,
        })
    }

    /// Ramp pictures per place (`ceil(256 / tiles)`).
    pub fn ramp_pictures(&self) -> u32 {
        256u32.div_ceil(self.tiles[0] * self.tiles[1])
    }

    /// Patches on `side`.
    pub fn n_patches(&self, side: Side) -> usize {
        self.cube.side(side).map_or(0, |s| s.grid.n_patches())
    }

    /// The calibration photographs of `side`, in capture order.
    pub fn calibration_shots(&self, side: Side) -> Vec<ShotKey> {
        let mut stages = vec![Stage::CalBlack, Stage::CalWhite];
        for place in 0..self.places {
            for picture in 0..self.ramp_pictures() {
                stages.push(Stage::Ramp { place, picture });
            }
        }
        stages
            .into_iter()
            .flat_map(|stage| {
                self.calibration_bracket
                    .iter()
                    .map(move |&shutter| ShotKey {
                        side,
                        stage,
                        shutter,
                    })
            })
            .collect()
    }

    /// The response-curve calibration's photographs (none when the plan
    /// does not calibrate the curve), keyed to the first side: the
    /// calibration bracket, then its middle speed again
    /// ([`Stage::CurveRepeat`]).
    pub fn curve_shots(&self) -> Vec<ShotKey> {
        match self.sides.first() {
            Some(&side) if self.calibrates_curve => self
                .calibration_bracket
                .iter()
                .map(|&shutter| ShotKey {
                    side,
                    stage: Stage::ResponseCurve,
                    shutter,
                })
                .chain(self.curve_repeat_speed().map(|shutter| ShotKey {
                    side,
                    stage: Stage::CurveRepeat,
                    shutter,
                }))
                .collect(),
            _ => Vec::new(),
        }
    }

    /// The speed at which the curve's picture is photographed twice: the
    /// calibration bracket's middle one, where most of the picture's
    /// levels are well exposed.
    pub fn curve_repeat_speed(&self) -> Option<ShutterSpeed> {
        self.calibration_bracket
            .get(self.calibration_bracket.len() / 2)
            .copied()
    }

    /// Cost of the response-curve calibration (zero without one).
    pub fn curve_estimate(&self) -> Estimate {
        if self.curve_shots().is_empty() {
            return Estimate::default();
        }
        let speeds: Vec<ShutterSpeed> = self
            .calibration_bracket
            .iter()
            .copied()
            .chain(self.curve_repeat_speed())
            .collect();
        let mut e = self.cost(&speeds);
        e.disk_bytes += self.merged_bytes();
        e
    }

    /// Cost of shooting `speeds` once each.
    pub fn cost(&self, speeds: &[ShutterSpeed]) -> Estimate {
        let mut e = Estimate::default();
        for s in speeds {
            e.n_photos += 1;
            e.camera_time += self.overhead + Duration::from_secs_f64(s.seconds());
            e.disk_bytes += self.bytes_per_shot;
        }
        e.camera_time += self.settle;
        e
    }

    /// Bytes of one merged image (RGB + relvar, float32, before compression).
    pub fn merged_bytes(&self) -> u64 {
        self.cube.camera.width as u64 * self.cube.camera.height as u64 * 16
    }

    /// The full plan's cost for one side.
    pub fn side_estimate(&self, side: Side) -> Estimate {
        let mut e = Estimate::default();
        let n_cal = 2 + self.places * self.ramp_pictures();
        for _ in 0..n_cal {
            e += self.cost(&self.calibration_bracket);
        }
        e += self.cost(&self.bracket);
        if let Some(&shortest) = self.bracket.first() {
            for _ in 0..self.side_check_shots {
                e += self.cost(&[shortest]);
            }
        }
        let n_images = self.n_patches(side) * self.pattern_set.patterns().len();
        for _ in 0..n_images {
            e += self.cost(&self.bracket);
        }
        e.disk_bytes += (n_images as u64 + n_cal as u64 + 1) * self.merged_bytes();
        e
    }

    /// Photographs the plan stores (those of the estimate less the side
    /// checks' test photographs, which are kept apart in `checks/`): what
    /// a run's count of photographs taken reaches at its end.
    pub fn stored_photos(&self) -> u64 {
        let checks = (self.side_check_shots * self.sides.len()) as u64;
        self.estimate().n_photos.saturating_sub(checks)
    }

    /// The full plan's cost.
    pub fn estimate(&self) -> Estimate {
        let mut e = self.curve_estimate();
        for &s in &self.sides {
            e += self.side_estimate(s);
        }
        e
    }

    /// A human-readable summary of the plan.
    pub fn summary(&self) -> String {
        let e = self.estimate();
        let mut out = String::new();
        out.push_str(&format!(
            "plan {}: {} side(s), pattern set {}, {} bracket ({}), {}\n",
            self.hash,
            self.sides.len(),
            self.pattern_set,
            self.bracket.len(),
            self.bracket
                .iter()
                .map(|s| s.label())
                .collect::<Vec<_>>()
                .join(" "),
            if self.adaptive {
                "adaptive (estimate is the upper bound)"
            } else {
                "full"
            },
        ));
        for r in &self.crt_rounded {
            out.push_str(&format!(
                "  CRT: {} {} rounded up to {} ({:.1} refresh periods, partial period up to {:.1}%)\n",
                r.bracket,
                r.requested,
                r.used,
                r.frames,
                100.0 * r.partial_frame_error
            ));
        }
        let ce = self.curve_estimate();
        if ce.n_photos > 0 {
            out.push_str(&format!(
                "  curve: response-curve calibration, {} photographs, {:.2} camera hours\n",
                ce.n_photos,
                ce.camera_time.as_secs_f64() / 3600.0
            ));
        }
        for &s in &self.sides {
            let se = self.side_estimate(s);
            out.push_str(&format!(
                "  {s:<5}: {} patches, {} photographs, {:.2} camera hours, {:.1} MB\n",
                self.n_patches(s),
                se.n_photos,
                se.camera_time.as_secs_f64() / 3600.0,
                se.disk_bytes as f64 / 1e6
            ));
        }
        out.push_str(&format!(
            "  total: {} photographs, {:.2} camera hours, {:.1} MB\n",
            e.n_photos,
            e.camera_time.as_secs_f64() / 3600.0,
            e.disk_bytes as f64 / 1e6
        ));
        out
    }

    /// Refuses when the disk under `dir` cannot hold the plan plus the reserve.
    pub fn check_disk(&self, dir: &Path, cfg: &RigConfig) -> Result<u64, PlanError> {
        let free = match cfg.disk.assume_free_bytes {
            Some(b) => b,
            None => free_bytes(dir)?,
        };
        let needed = self.estimate().disk_bytes + cfg.disk.reserve_bytes;
        if needed > free {
            return Err(PlanError::DiskTooSmall {
                dir: dir.into(),
                needed,
                reserve: cfg.disk.reserve_bytes,
                free,
            });
        }
        Ok(free)
    }
}

/// Free bytes on the file system holding `dir`.
pub fn free_bytes(dir: &Path) -> Result<u64, PlanError> {
    use std::os::unix::ffi::OsStrExt;
    let c =
        std::ffi::CString::new(dir.as_os_str().as_bytes()).map_err(|e| PlanError::FreeSpace {
            dir: dir.into(),
            reason: e.to_string(),
        })?;
    // SAFETY: statvfs writes into the zeroed struct we own; the path is a
    // valid NUL-terminated string.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    if rc != 0 {
        return Err(PlanError::FreeSpace {
            dir: dir.into(),
            reason: std::io::Error::last_os_error().to_string(),
        });
    }
    Ok(st.f_bavail as u64 * st.f_frsize as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> RigConfig {
        let text = r#"
[geometry]
camera = [48, 36]
monitor = [64, 48]
grid = [2, 2]
[capture]
sides = ["back"]
pattern_set = "report9"
bracket = ["1/8", "0.5", "2"]
[calibration]
tiles = [4, 4]
places = 2
"#;
        RigConfig::from_toml_str(text, Path::new("t.toml")).unwrap()
    }

    #[test]
    #[cfg_attr(not(feature = "sim"), ignore = "needs the virtual lab (feature `sim`)")]
    fn estimate_counts_photographs_and_time() {
        let cfg = small();
        let plan = Plan::from_config(&cfg).unwrap();
        assert_eq!(plan.ramp_pictures(), 16);
        // Calibration (2 + 2 x 16) x 3, black 3, the side check's 6 test
        // photographs at 1/8 s, 4 patches x 9 patterns x 3.
        assert_eq!(plan.side_check_shots, 6);
        let e = plan.estimate();
        assert_eq!(e.n_photos, 34 * 3 + 3 + 6 + 108);
        let shutter: f64 = plan.bracket.iter().map(|s| s.seconds()).sum();
        let want = e.n_photos as f64 * 1.8
            + (34.0 + 1.0 + 36.0) * (shutter + 3.0 / 85.0)
            + 6.0 * (0.125 + 3.0 / 85.0);
        assert!(
            (e.camera_time.as_secs_f64() - want).abs() < 1e-3,
            "{:?} {want}",
            e.camera_time
        );
        assert_eq!(plan.calibration_shots(Side::Back).len(), 34 * 3);
        assert!(
            plan.summary().contains("219 photographs"),
            "{}",
            plan.summary()
        );
        let key = ShotKey {
            side: Side::Back,
            stage: Stage::Pattern {
                patch: 3,
                pattern: Pattern::Gradient { angle_deg: 45 },
            },
            shutter: plan.bracket[0],
        };
        assert_eq!(key.id(), "back/p003/grad045/1-8");
    }

    #[test]
    #[cfg_attr(not(feature = "sim"), ignore = "needs the virtual lab (feature `sim`)")]
    fn crt_short_exposures_are_refused_or_rounded_and_the_summary_says_which() {
        let text = |policy: &str, frames: &str| {
            format!(
                r#"
[geometry]
camera = [48, 36]
monitor = [64, 48]
grid = [2, 2]
[capture]
sides = ["back"]
pattern_set = "report9"
bracket = ["1/250", "1/125", "1/8", "0.5"]
[calibration]
bracket = ["1/60", "0.5"]
[display]
refresh_hz = 85.0
min_exposure_frames = {frames}
short_exposures = "{policy}"
"#
            )
        };
        let refused = RigConfig::from_toml_str(&text("refuse", "4"), Path::new("crt.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            refused.contains("crt.toml")
                && refused.contains("capture.bracket[0]")
                && refused.contains("1/250")
                && refused.contains("4 refresh periods"),
            "{refused}"
        );
        let cfg = RigConfig::from_toml_str(&text("round-up", "4"), Path::new("crt.toml")).unwrap();
        let plan = Plan::from_config(&cfg).unwrap();
        let labels = |b: &[ShutterSpeed]| b.iter().map(|s| s.label()).collect::<Vec<_>>();
        // 4 frames at 85 Hz = 47 ms: 1/20 is the fastest speed spanning them;
        // both short speeds round to it and the bracket keeps it once.
        assert_eq!(labels(&plan.bracket), ["1/20", "1/8", "0.5"]);
        assert_eq!(labels(&plan.calibration_bracket), ["1/20", "0.5"]);
        assert_eq!(plan.crt_rounded.len(), 3);
        for r in &plan.crt_rounded {
            assert_eq!(r.used.label(), "1/20");
            assert!(r.frames >= 4.0 && r.partial_frame_error < 0.25, "{r:?}");
        }
        let summary = plan.summary();
        for line in [
            "CRT: capture.bracket 1/250 rounded up to 1/20",
            "CRT: capture.bracket 1/125 rounded up to 1/20",
            "CRT: calibration.bracket 1/60 rounded up to 1/20",
        ] {
            assert!(summary.contains(line), "{summary}");
        }
        // The speeds used decide the photographs, so the plan's hash: a
        // longer minimum rounds to another speed.
        let longer =
            RigConfig::from_toml_str(&text("round-up", "6"), Path::new("crt.toml")).unwrap();
        let longer = Plan::from_config(&longer).unwrap();
        assert_ne!(longer.bracket, plan.bracket);
        assert!(longer.bracket[0].seconds() >= 6.0 / 85.0);
        assert_ne!(longer.hash, plan.hash);
        // No rule: every speed as configured.
        let off = RigConfig::from_toml_str(&text("refuse", "0"), Path::new("crt.toml")).unwrap();
        let plan = Plan::from_config(&off).unwrap();
        assert!(plan.crt_rounded.is_empty() && !plan.summary().contains("CRT:"));
        assert_eq!(labels(&plan.bracket), ["1/250", "1/125", "1/8", "0.5"]);
        // A fraction of a frame counts as a whole one.
        let e = RigConfig::from_toml_str(
            &text("refuse", "4.2").replace("\"1/60\"", "\"1/20\""),
            Path::new("crt.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("5 refresh periods"), "{e}");
        let e = RigConfig::from_toml_str(&text("drop", "4"), Path::new("crt.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("display.short_exposures"), "{e}");
    }

    #[test]
    #[cfg_attr(not(feature = "sim"), ignore = "needs the virtual lab (feature `sim`)")]
    fn refuses_when_disk_too_small_and_hash_tracks_decisive_fields() {
        let mut cfg = small();
        let plan = Plan::from_config(&cfg).unwrap();
        cfg.disk.assume_free_bytes = Some(1000);
        let e = plan
            .check_disk(Path::new("/tmp"), &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("only 1000 are free"), "{e}");
        cfg.disk.assume_free_bytes = Some(1 << 40);
        plan.check_disk(Path::new("/tmp"), &cfg).unwrap();
        assert!(free_bytes(Path::new("/tmp")).unwrap() > 0);
        let mut c2 = cfg.clone();
        c2.recovery.busy_retries = 9;
        assert_eq!(Plan::from_config(&c2).unwrap().hash, plan.hash);
        c2.capture.bracket.pop();
        assert_ne!(Plan::from_config(&c2).unwrap().hash, plan.hash);
    }
}
