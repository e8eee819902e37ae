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
//!
//! This module owns the format: [`DatasetWriter`] is the one writer
//! (the rig's merge and the synthetic scenes of `fit::synth` write through
//! it; images and manifest are written durably, see [`crate::files`]) and
//! [`DatasetReader`] the one reader (the fit worker and `fit validate` read
//! through it). `docs/dataset.md` states the same layout for other tools.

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

    /// Writes the manifest atomically and durably to `dir/dataset.toml`. Paths are
    /// stored relative to `dir` (an absolute calibration path is rewritten),
    /// so that the same dataset written in two places gives the same file.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let path = dir.join(MANIFEST_FILE);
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
        crate::files::write_atomically(&path, text.as_bytes())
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
                if let Err(e) = read_camera_image(&dir.join(&rel), w, h) {
                    problems.push(e);
                }
            }
        }
        problems
    }
}

/// Reads one image of a dataset and checks that it is `width x height`
/// (the camera's size), naming the file when it is not.
pub fn read_camera_image(path: &Path, width: usize, height: usize) -> Result<RgbImage> {
    let img = RgbImage::read_exr_sized(path, width, height)?;
    if img.width != width || img.height != height {
        return Err(Error::Image {
            path: path.into(),
            reason: format!(
                "{}x{} pixels, the camera gives {width}x{height}",
                img.width, img.height
            ),
        });
    }
    Ok(img)
}

/// Writes a dataset: its images, each at its place in the layout, and its
/// manifest. Every file is written durably (a crash leaves it absent or
/// whole); the manifest is written last, by [`DatasetWriter::commit`], so
/// that it lists only sides whose images are on disk.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    manifest: DatasetManifest,
}

impl DatasetWriter {
    /// A new dataset in `dir` described by `manifest` (its sides are
    /// listed as given; a manifest already in `dir` is replaced on
    /// [`DatasetWriter::commit`]).
    pub fn create(dir: &Path, manifest: DatasetManifest) -> DatasetWriter {
        DatasetWriter {
            dir: dir.to_path_buf(),
            manifest,
        }
    }

    /// Opens the dataset in `dir` to add or replace sides: with its
    /// manifest when it has one, else with `fresh()`. A manifest that is
    /// there but cannot be read or checked is an error, never replaced:
    /// replacing it would drop the sides written before. The caller holds
    /// the dataset's lock ([`crate::lock`]) while it writes.
    pub fn open_or_create(
        dir: &Path,
        fresh: impl FnOnce() -> DatasetManifest,
    ) -> Result<DatasetWriter> {
        let manifest = if dir.join(MANIFEST_FILE).exists() {
            DatasetManifest::load(dir)?
        } else {
            fresh()
        };
        Ok(DatasetWriter::create(dir, manifest))
    }

    /// The dataset's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest as it will be written.
    pub fn manifest(&self) -> &DatasetManifest {
        &self.manifest
    }

    /// Writes the image of `side`, `patch` and `pattern` (32-bit float EXR)
    /// at its place, making its directories; returns its path.
    pub fn write_image(
        &self,
        side: Side,
        patch: usize,
        pattern: Pattern,
        image: &RgbImage,
    ) -> Result<PathBuf> {
        let path = self
            .dir
            .join(DatasetManifest::image_relpath(side, patch, pattern));
        let bytes = image.encode_exr(&path, crate::image::ExrPrecision::F32)?;
        crate::files::write_atomically(&path, &bytes)?;
        Ok(path)
    }

    /// Adds `entry`, replacing the side's earlier entry if any; sides are
    /// kept in the order of `order` (sides not in it go last).
    pub fn put_side(&mut self, entry: SideEntry, order: &[Side]) {
        let sides = &mut self.manifest.sides;
        sides.retain(|s| s.side != entry.side);
        sides.push(entry);
        sides.sort_by_key(|s| order.iter().position(|o| *o == s.side));
    }

    /// Checks the manifest and writes it to `dir/dataset.toml`.
    pub fn commit(&self) -> Result<()> {
        self.manifest.validate()?;
        std::fs::create_dir_all(&self.dir).map_err(|e| Error::io(&self.dir, e))?;
        self.manifest.save(&self.dir)
    }
}

/// Reads a dataset: its manifest, checked when opened, and its images,
/// each checked against the camera's size.
#[derive(Clone, Debug)]
pub struct DatasetReader {
    dir: PathBuf,
    manifest: DatasetManifest,
}

impl DatasetReader {
    /// Opens the dataset in `dir`: reads and checks its manifest (not the
    /// images: see [`DatasetReader::validate_images`]).
    pub fn open(dir: &Path) -> Result<DatasetReader> {
        Ok(DatasetReader {
            dir: dir.to_path_buf(),
            manifest: DatasetManifest::load(dir)?,
        })
    }

    /// The dataset's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The path of the manifest, `dir/dataset.toml`.
    pub fn manifest_path(&self) -> PathBuf {
        self.dir.join(MANIFEST_FILE)
    }

    /// The manifest.
    pub fn manifest(&self) -> &DatasetManifest {
        &self.manifest
    }

    /// Width and height of every image (the camera's).
    pub fn camera_size(&self) -> (usize, usize) {
        let c = &self.manifest.geometry.camera;
        (c.width as usize, c.height as usize)
    }

    /// Where the image of `side`, `patch` and `pattern` is.
    pub fn image_path(&self, side: Side, patch: usize, pattern: Pattern) -> PathBuf {
        self.dir
            .join(DatasetManifest::image_relpath(side, patch, pattern))
    }

    /// Reads the image of `side`, `patch` and `pattern`, checked against
    /// the camera's size.
    pub fn read_image(&self, side: Side, patch: usize, pattern: Pattern) -> Result<RgbImage> {
        let (w, h) = self.camera_size();
        read_camera_image(&self.image_path(side, patch, pattern), w, h)
    }

    /// Every problem of the images of the complete sides (see
    /// [`DatasetManifest::validate_images`]).
    pub fn validate_images(&self) -> Vec<Error> {
        self.manifest.validate_images(&self.dir)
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
    fn a_writer_adds_sides_reads_back_and_never_replaces_a_damaged_manifest() {
        let dir = tempfile::tempdir().unwrap();
        let mut geometry = Hemicube::default().with_grid(PatchGrid { nu: 1, nv: 1 });
        geometry.camera.width = 3;
        geometry.camera.height = 2;
        let fresh = || DatasetManifest::new(geometry.clone(), PatternSet::Moments6, "test");
        let order = [Side::Top, Side::Back];
        for side in [Side::Back, Side::Top] {
            let mut w = DatasetWriter::open_or_create(dir.path(), fresh).unwrap();
            for pattern in PatternSet::Moments6.patterns() {
                let mut img = RgbImage::new(3, 2);
                img.data[0] = [pattern.coefficients()[0] as f32, 0.5, 0.25];
                w.write_image(side, 0, pattern, &img).unwrap();
            }
            w.put_side(
                SideEntry {
                    side,
                    complete: true,
                    calibration: None,
                    dark_patches: vec![],
                },
                &order,
            );
            w.commit().unwrap();
        }
        let r = DatasetReader::open(dir.path()).unwrap();
        let sides: Vec<Side> = r.manifest().sides.iter().map(|s| s.side).collect();
        assert_eq!(sides, vec![Side::Top, Side::Back]);
        assert!(r.validate_images().is_empty());
        assert_eq!(r.camera_size(), (3, 2));
        let img = r.read_image(Side::Top, 0, Pattern::Solid).unwrap();
        assert_eq!(img.data[0], [1.0, 0.5, 0.25]);
        assert!(!r
            .image_path(Side::Top, 0, Pattern::Solid)
            .with_extension("exr.tmp")
            .exists());

        // An image of the wrong size is named.
        RgbImage::new(2, 2)
            .write_exr(
                &r.image_path(Side::Back, 0, Pattern::Solid),
                crate::image::ExrPrecision::F32,
            )
            .unwrap();
        let e = r
            .read_image(Side::Back, 0, Pattern::Solid)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("back/p000/solid.exr") && e.contains("2x2"),
            "{e}"
        );

        // A damaged manifest is an error for the writer, and stays on disk.
        let manifest = dir.path().join(MANIFEST_FILE);
        std::fs::write(&manifest, "format = \"hemicube-dataset\"\nversion = [").unwrap();
        let e = DatasetWriter::open_or_create(dir.path(), fresh)
            .unwrap_err()
            .to_string();
        assert!(e.contains("dataset.toml"), "{e}");
        assert_eq!(
            std::fs::read_to_string(&manifest).unwrap(),
            "format = \"hemicube-dataset\"\nversion = ["
        );
        assert!(DatasetReader::open(dir.path()).is_err());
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
