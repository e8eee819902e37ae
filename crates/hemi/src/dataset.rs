//! The on-disk layout of a scan, the same whether the rig captured it, the
//! virtual lab rendered it or another renderer produced it.
//!
//! ```text
//! DATASET/
//!   dataset.toml                    the manifest ([`DatasetManifest`])
//!   <side>/p<patch:03>/<pattern>.exr  one linear HDR image per side, patch, pattern
//! ```
//!
//! Each image is the camera's view (camera width x height, see the
//! manifest's geometry) under one pattern shown in one patch, everything
//! else on that monitor black, **net of the monitor's black level**: the
//! image of an all-black picture has been subtracted, so images are linear
//! in the pattern. Values are radiance in units of the monitor's full
//! calibrated white: a perfect mirror pixel that sees only a solid patch
//! reads 1.0. Pattern formulas, `(u, v)` orientation and side orientation
//! are those of [`crate::patterns`] and [`crate::geometry`]. An optional
//! `relvar` channel holds the relative variance of each pixel.

use crate::error::{Error, Result};
use crate::geometry::{Hemicube, Side};
use crate::image::RgbImage;
use crate::limits::Limits;
use crate::patterns::{Pattern, PatternSet};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Value of the manifest's `format` field.
pub const FORMAT: &str = "hemicube-dataset";
/// Current manifest version.
pub const VERSION: u32 = 1;
/// File name of the manifest inside a dataset directory.
pub const MANIFEST_FILE: &str = "dataset.toml";

/// One captured side in a dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SideEntry {
    /// Which side (its geometry is in the manifest's `geometry`).
    pub side: Side,
    /// Whether every image of this side is present.
    pub complete: bool,
    /// Measured monitor response used to draw the patterns, if any
    /// (relative path of a calibration file written by the rig).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<PathBuf>,
    /// Patches left out by adaptive capture (their gradient photographs were
    /// skipped because the solid image lit no pixel above the noise floor).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dark_patches: Vec<usize>,
}

impl SideEntry {
    /// The calibration file of this side, resolved against the dataset
    /// directory `dir` (manifests written before paths were stored
    /// relative hold absolute paths; those are taken as they are).
    pub fn calibration_path(&self, dir: &Path) -> Option<PathBuf> {
        self.calibration.as_ref().map(|c| dir.join(c))
    }
}

/// `target` relative to the directory `base`, lexically: both are made
/// absolute against the working directory and `.` and `..` resolved by
/// name (symbolic links are not followed).
pub fn relative_to(base: &Path, target: &Path) -> std::io::Result<PathBuf> {
    fn normal(p: &Path) -> std::io::Result<Vec<std::ffi::OsString>> {
        let mut out = Vec::new();
        for c in std::path::absolute(p)?.components() {
            match c {
                std::path::Component::ParentDir => {
                    out.pop();
                }
                std::path::Component::Normal(n) => out.push(n.to_os_string()),
                _ => {}
            }
        }
        Ok(out)
    }
    let (b, t) = (normal(base)?, normal(target)?);
    let common = b.iter().zip(&t).take_while(|(x, y)| x == y).count();
    let mut rel = PathBuf::new();
    for _ in common..b.len() {
        rel.push("..");
    }
    for part in &t[common..] {
        rel.push(part);
    }
    Ok(rel)
}

/// The manifest `dataset.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetManifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// Manifest version, [`VERSION`].
    pub version: u32,
    /// Name of the pattern set photographed for every patch.
    pub pattern_set: PatternSet,
    /// Free-form description of where the data came from.
    #[serde(default)]
    pub source: String,
    /// Camera and monitor geometry.
    pub geometry: Hemicube,
    /// The sides present, in capture order.
    pub sides: Vec<SideEntry>,
}

impl DatasetManifest {
    /// A manifest for `geometry` and `pattern_set` with no sides yet.
    pub fn new(
        geometry: Hemicube,
        pattern_set: PatternSet,
        source: impl Into<String>,
    ) -> DatasetManifest {
        DatasetManifest {
            format: FORMAT.into(),
            version: VERSION,
            pattern_set,
            source: source.into(),
            geometry,
            sides: Vec::new(),
        }
    }

    /// Relative path of one image.
    pub fn image_relpath(side: Side, patch_idx: usize, pattern: Pattern) -> PathBuf {
        PathBuf::from(side.name())
            .join(format!("p{patch_idx:03}"))
            .join(format!("{}.exr", pattern.name()))
    }

    /// Reads and checks `dir/dataset.toml` (not the images: see
    /// [`DatasetManifest::validate_images`]).
    pub fn load(dir: &Path) -> Result<DatasetManifest> {
        let path = dir.join(MANIFEST_FILE);
        let text = Limits::from_env().read_text(&path)?;
        let m: DatasetManifest = toml::from_str(&text).map_err(|e| Error::Toml {
            path: path.clone(),
            message: e.to_string(),
        })?;
        m.validate().map_err(|e| Error::Toml {
            path,
            message: e.to_string(),
        })?;
        Ok(m)
    }

    /// Checks the manifest's own fields.
    pub fn validate(&self) -> Result<()> {
        if self.format != FORMAT {
            return Err(Error::invalid(
                "format",
                format!("`{}` is not `{FORMAT}`", self.format),
            ));
        }
        if self.version != VERSION {
            return Err(Error::invalid(
                "version",
                format!(
                    "version {} is not supported (expected {VERSION})",
                    self.version
                ),
            ));
        }
        self.geometry.validate()?;
        for (i, s) in self.sides.iter().enumerate() {
            let Some(setup) = self.geometry.side(s.side) else {
                return Err(Error::invalid(
                    format!("sides[{i}].side"),
                    format!("`{}` has no geometry", s.side),
                ));
            };
            if self.sides[..i].iter().any(|o| o.side == s.side) {
                return Err(Error::invalid(
                    format!("sides[{i}].side"),
                    "side listed twice",
                ));
            }
            if let Some(&p) = s
                .dark_patches
                .iter()
                .find(|&&p| p >= setup.grid.n_patches())
            {
                return Err(Error::invalid(
                    format!("sides[{i}].dark_patches"),
                    format!("patch {p} does not exist"),
                ));
            }
        }
        Ok(())
    }

    /// Writes the manifest atomically to `dir/dataset.toml`. Paths are
    /// stored relative to `dir` (an absolute calibration path is rewritten),
    /// so that the same dataset written in two places gives the same file.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let path = dir.join(MANIFEST_FILE);
        let tmp = dir.join(format!("{MANIFEST_FILE}.tmp"));
        let mut stored = self.clone();
        for entry in &mut stored.sides {
            if let Some(c) = entry.calibration.as_mut().filter(|c| c.is_absolute()) {
                *c = relative_to(dir, c).map_err(|e| Error::io(dir, e))?;
            }
        }
        let text = toml::to_string_pretty(&stored).map_err(|e| Error::Toml {
            path: path.clone(),
            message: format!("cannot serialise the manifest: {e}"),
        })?;
        std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))
    }

    /// Every image a complete side must have: `(patch, pattern, relative path)`.
    /// Dark patches need only their solid image.
    pub fn expected_images(&self, entry: &SideEntry) -> Vec<(usize, Pattern, PathBuf)> {
        let Some(setup) = self.geometry.side(entry.side) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for patch in 0..setup.grid.n_patches() {
            for pattern in self.pattern_set.patterns() {
                if pattern != Pattern::Solid && entry.dark_patches.contains(&patch) {
                    continue;
                }
                out.push((
                    patch,
                    pattern,
                    Self::image_relpath(entry.side, patch, pattern),
                ));
            }
        }
        out
    }

    /// Opens every image of every complete side and checks it: readable,
    /// camera-sized, finite. Returns all problems found, each naming its file.
    pub fn validate_images(&self, dir: &Path) -> Vec<Error> {
        let (w, h) = (
            self.geometry.camera.width as usize,
            self.geometry.camera.height as usize,
        );
        let mut problems = Vec::new();
        for entry in self.sides.iter().filter(|s| s.complete) {
            for (_, _, rel) in self.expected_images(entry) {
                let path = dir.join(&rel);
                match RgbImage::read_exr_sized(&path, w, h) {
                    Ok(img) if img.width != w || img.height != h => problems.push(Error::Image {
                        path,
                        reason: format!(
                            "{}x{} pixels, the camera gives {w}x{h}",
                            img.width, img.height
                        ),
                    }),
                    Ok(_) => {}
                    Err(e) => problems.push(e),
                }
            }
        }
        problems
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::PatchGrid;

    #[test]
    fn manifest_roundtrip_and_validation() {
        let dir = tempfile::tempdir().unwrap();
        let geometry = Hemicube::default().with_grid(PatchGrid { nu: 2, nv: 2 });
        let mut m = DatasetManifest::new(geometry, PatternSet::Report9, "test");
        m.sides.push(SideEntry {
            side: Side::Back,
            complete: true,
            calibration: None,
            dark_patches: vec![3],
        });
        m.save(dir.path()).unwrap();
        let back = DatasetManifest::load(dir.path()).unwrap();
        assert_eq!(back, m);
        // 4 patches x 9 patterns, less 8 gradients of the dark patch.
        assert_eq!(m.expected_images(&m.sides[0]).len(), 28);
        let problems = m.validate_images(dir.path());
        assert_eq!(problems.len(), 28);
        assert!(
            problems[0].to_string().contains("back/p000/solid.exr"),
            "{}",
            problems[0]
        );

        m.sides[0].dark_patches = vec![9];
        assert!(m
            .validate()
            .unwrap_err()
            .to_string()
            .contains("dark_patches"));
        std::fs::write(
            dir.path().join(MANIFEST_FILE),
            "format = \"hemicube-dataset\"\nversion = 2\n",
        )
        .unwrap();
        let e = DatasetManifest::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("dataset.toml"), "{e}");
    }

    fn manifest_with_calibration(calibration: PathBuf) -> DatasetManifest {
        let mut m = DatasetManifest::new(Hemicube::default(), PatternSet::Moments6, "rig");
        m.sides.push(SideEntry {
            side: Side::Back,
            complete: true,
            calibration: Some(calibration),
            dark_patches: vec![],
        });
        m
    }

    #[test]
    fn the_same_manifest_in_two_places_is_the_same_file() {
        let root = tempfile::tempdir().unwrap();
        let mut files = Vec::new();
        for session in ["one", "two"] {
            let dir = root.path().join(session).join("dataset");
            std::fs::create_dir_all(&dir).unwrap();
            // What a writer that knows only absolute paths would give.
            let cal = root.path().join(session).join("calibration/back.json");
            manifest_with_calibration(cal.clone()).save(&dir).unwrap();
            let back = DatasetManifest::load(&dir).unwrap();
            assert_eq!(
                back.sides[0].calibration.as_deref(),
                Some(Path::new("../calibration/back.json"))
            );
            assert_eq!(
                relative_to(&dir, &back.sides[0].calibration_path(&dir).unwrap()).unwrap(),
                relative_to(&dir, &cal).unwrap()
            );
            files.push(std::fs::read(dir.join(MANIFEST_FILE)).unwrap());
        }
        assert_eq!(files[0], files[1]);
    }

    #[test]
    fn old_manifests_with_absolute_paths_still_load() {
        let dir = tempfile::tempdir().unwrap();
        let m = manifest_with_calibration(PathBuf::from("/srv/rig/session/calibration/back.json"));
        let text = toml::to_string_pretty(&m).unwrap();
        std::fs::write(dir.path().join(MANIFEST_FILE), text).unwrap();
        let back = DatasetManifest::load(dir.path()).unwrap();
        assert_eq!(
            back.sides[0].calibration_path(dir.path()).unwrap(),
            Path::new("/srv/rig/session/calibration/back.json")
        );
        assert_eq!(
            relative_to(Path::new("/a/b/c"), Path::new("/a/x/./y/../z")).unwrap(),
            Path::new("../../x/z")
        );
    }

    #[test]
    fn oversized_manifests_are_refused_before_parsing() {
        let dir = tempfile::tempdir().unwrap();
        let f = std::fs::File::create(dir.path().join(MANIFEST_FILE)).unwrap();
        f.set_len(crate::limits::MAX_TEXT_BYTES + 1).unwrap();
        let e = DatasetManifest::load(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("dataset.toml") && e.contains("over the limit"),
            "{e}"
        );
    }
}
