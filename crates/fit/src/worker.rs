//! Fitting a side (or a whole scan) from a dataset directory.
//!
//! The worker streams one photograph at a time into the patch's
//! [`PatchStats`], fits the patch, and writes it as a tile
//! (`<out>.tiles/p<patch:03>.tile`) before going on. A restarted worker keeps
//! every tile whose fingerprint (manifest, options, image sizes) matches and
//! fits only the rest; the field file is assembled from the tiles at the end
//! and written atomically, then the tiles are removed. Memory: one image
//! plus 92 bytes per camera pixel plus the patch's entries (a 24 MP side
//! fits in about 3.5 GB).

use crate::basis::PatternBasis;
use crate::error::{Error, Result};
use crate::field::{self, FieldHeader, Histogram, ReflectanceField};
use crate::methods::{fit_patch, fit_patch_readings, FitOptions, Method, Model, PixelFit};
use crate::stats::PatchStats;
use crate::support::{PatchFrame, Support};
use hemi::{DatasetManifest, DatasetReader, Pattern, RgbImage, Side, SideEntry, SideSetup};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Lets the process keep freed blocks of up to 256 MB in its heap for reuse
/// instead of returning them to the kernel at once.
///
/// A side's fit allocates and frees per-patch buffers of tens of megabytes
/// over and over; with glibc's defaults each one is a fresh `mmap`, and the
/// page faults of zeroing it again cost about a sixth of the fit's time
/// (measured by `cargo bench -p fit --bench speed`). It also keeps every
/// thread on the one main heap: the thread that reads the next patch's
/// photographs would otherwise allocate them in its own arena, whose heaps
/// glibc returns to the kernel as soon as they empty, so every photograph
/// was faulted in and zeroed again (report-scale side from EXR: end to end
/// 2.2-2.5x the read time with per-thread arenas, 1.5-1.8x with one).
/// Worker processes call this once at start; it changes nothing where the
/// C library is not glibc.
pub fn reuse_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only adjusts the allocator's thresholds; it is called
    // with documented parameters and valid values.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}

/// What a fit of one side did.
#[derive(Clone, Debug, Default)]
pub struct FitReport {
    /// Model histogram.
    pub histogram: Histogram,
    /// Seconds spent reading images.
    pub read_s: f64,
    /// Seconds spent accumulating and fitting.
    pub fit_s: f64,
    /// Patches taken from tiles of an earlier run.
    pub resumed_patches: usize,
    /// Pixel-patches fitted in this run.
    pub pixel_patches: u64,
}

/// Where a side stands in a manifest.
fn side_entry(dataset: &DatasetReader, side: Side) -> Result<(&SideEntry, &SideSetup)> {
    let manifest = dataset.manifest();
    let entry = manifest
        .sides
        .iter()
        .find(|s| s.side == side)
        .ok_or_else(|| Error::Dataset {
            path: dataset.manifest_path(),
            reason: format!(
                "side `{side}` is not in the dataset (it has: {})",
                manifest
                    .sides
                    .iter()
                    .map(|s| s.side.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })?;
    if !entry.complete {
        return Err(Error::Dataset {
            path: dataset.manifest_path(),
            reason: format!("side `{side}` is not complete yet (complete = false)"),
        });
    }
    let setup = manifest.geometry.side(side).ok_or_else(|| Error::Dataset {
        path: dataset.manifest_path(),
        reason: format!("side `{side}` has no geometry"),
    })?;
    Ok((entry, setup))
}

/// Reads one image and checks it against the camera size.
pub fn read_image(path: &Path, width: usize, height: usize) -> Result<RgbImage> {
    Ok(hemi::dataset::read_camera_image(path, width, height)?)
}

/// Fits one patch from its photographs in memory (one image per pattern of
/// the basis, in the set's order).
pub fn fit_patch_images(
    basis: &PatternBasis,
    frame: PatchFrame,
    opts: &FitOptions,
    images: &[&RgbImage],
) -> Vec<PixelFit> {
    let Some(first) = images.first() else {
        return Vec::new();
    };
    let data: Vec<&[[f32; 3]]> = images.iter().map(|i| i.data.as_slice()).collect();
    let relvars: Vec<Option<&[f32]>> = images.iter().map(|i| i.relvar.as_deref()).collect();
    fit_patch_readings(&data, &relvars, basis, frame, opts, first.width)
}

/// A dark patch has only its solid photograph: keep `R` where it is above
/// the noise, as the light stage would.
fn fit_dark_patch(solid: &RgbImage, frame: PatchFrame, opts: &FitOptions) -> Vec<PixelFit> {
    let whole = Support::whole(frame);
    solid
        .data
        .iter()
        .enumerate()
        .filter_map(|(p, l)| {
            let y = (l[0] + l[1] + l[2]) as f64 / 3.0;
            let rv = solid
                .relvar
                .as_ref()
                .map_or(0.0, |v| v[p].clamp(0.0, 1e6) as f64);
            let sigma = (rv * y * y + opts.noise_floor * opts.noise_floor).sqrt();
            (y.is_finite() && y > opts.z * sigma).then(|| PixelFit {
                pixel: p as u32,
                model: Model::Diffuse,
                identifiable: true,
                r: l.map(|c| if c.is_finite() { c.max(0.0) } else { 0.0 }),
                rd: [0.0; 3],
                support: whole,
                shear: 0.0,
                residual: 0.0,
                shape: [0.0; 5],
            })
        })
        .collect()
}

/// Memory the worker may use to hold one patch's photographs at once
/// (bytes); above it, photographs are streamed into per-pixel statistics.
/// `FIT_MEMORY_BUDGET` (bytes) overrides the default of 1.5 GB.
fn opts_memory_budget() -> u64 {
    std::env::var("FIT_MEMORY_BUDGET")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_500_000_000)
}

fn check_relvar(img: &RgbImage, path: &Path) -> Result<()> {
    match &img.relvar {
        Some(rv) if rv.len() != img.data.len() => Err(Error::Dataset {
            path: path.into(),
            reason: "relvar channel has the wrong size".into(),
        }),
        _ => Ok(()),
    }
}

/// 64-bit FNV-1a.
fn fnv(bytes: &[u8], mut h: u64) -> u64 {
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

/// Fingerprint of a fit's inputs: manifest, side, options and image sizes.
fn fingerprint(manifest: &DatasetManifest, entry: &SideEntry, opts: &FitOptions) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325;
    h = fnv(toml::to_string(manifest).unwrap_or_default().as_bytes(), h);
    h = fnv(entry.side.name().as_bytes(), h);
    h = fnv(toml::to_string(opts).unwrap_or_default().as_bytes(), h);
    h
}

/// Fingerprint of one patch's tile: the fit's, plus the sizes of the
/// patch's images (all present when the tile was written).
fn tile_fingerprint(fp: u64, dataset: &DatasetReader, entry: &SideEntry, patch: usize) -> u64 {
    let mut h = fnv(&(patch as u64).to_le_bytes(), fp);
    let dir = dataset.dir();
    for (_, _, rel) in dataset
        .manifest()
        .expected_images(entry)
        .iter()
        .filter(|(p, _, _)| *p == patch)
    {
        let len = std::fs::metadata(dir.join(rel)).map_or(u64::MAX, |m| m.len());
        h = fnv(&len.to_le_bytes(), h);
    }
    h
}

fn header_for(
    manifest: &DatasetManifest,
    setup: &SideSetup,
    opts: &FitOptions,
    histogram: Histogram,
) -> FieldHeader {
    FieldHeader {
        side: setup.clone(),
        camera_width: manifest.geometry.camera.width,
        camera_height: manifest.geometry.camera.height,
        pattern_set: manifest.pattern_set,
        method: opts.method.name(),
        select: opts.select,
        aspect_free: !manifest.pattern_set.identifies_aspect() && opts.method != Method::Lightstage,
        histogram,
        source: manifest.source.clone(),
    }
}

/// Fits one side in memory, without tiles or progress.
pub fn fit_side(
    dataset: &DatasetReader,
    side: Side,
    opts: &FitOptions,
) -> Result<ReflectanceField> {
    fit_side_inner(dataset, side, opts, None, false).map(|(f, _)| f)
}

/// Fits one side and writes the field to `out`, keeping finished patches
/// as tiles beside it so that a restarted run resumes; shows a progress bar
/// when `progress` is set.
pub fn fit_side_to_file(
    dataset: &DatasetReader,
    side: Side,
    opts: &FitOptions,
    out: &Path,
    progress: bool,
) -> Result<FitReport> {
    // One fit per field file: a second one (a worker rerun while the first
    // still runs) is refused, naming the first, before it touches the tiles.
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let dir_of_out = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let _lock = hemi::lock::DirLock::acquire(&dir_of_out, &format!(".{name}.lock"), "field")?;
    let mut tiles = out.as_os_str().to_owned();
    tiles.push(".tiles");
    let tiles = PathBuf::from(tiles);
    std::fs::create_dir_all(&tiles).map_err(|e| Error::io(&tiles, e))?;
    let (field, report) = fit_side_inner(dataset, side, opts, Some(&tiles), progress)?;
    field.save(out)?;
    std::fs::remove_dir_all(&tiles).map_err(|e| Error::io(&tiles, e))?;
    Ok(report)
}

fn fit_side_inner(
    dataset: &DatasetReader,
    side: Side,
    opts: &FitOptions,
    tiles: Option<&Path>,
    progress: bool,
) -> Result<(ReflectanceField, FitReport)> {
    let (entry, setup) = side_entry(dataset, side)?;
    let manifest = dataset.manifest();
    let basis = PatternBasis::new(manifest.pattern_set);
    let patterns: Vec<Pattern> = manifest.pattern_set.patterns();
    let (w, h) = dataset.camera_size();
    let n_patches = setup.grid.n_patches();
    let fp = fingerprint(manifest, entry, opts);
    let bar = progress_bar(progress, (n_patches * patterns.len()) as u64, side);
    let mut report = FitReport::default();
    let mut patches = Vec::with_capacity(n_patches);
    let patch_bytes = (w * h * patterns.len() * 16) as u64;
    let in_memory = patch_bytes <= opts_memory_budget();
    // With room for two patches, the next patch's photographs are read
    // while this one is fitted, so decoding and fitting overlap.
    let prefetch = 2 * patch_bytes <= opts_memory_budget();
    let read_patch = |patch: usize| -> Result<(Vec<RgbImage>, f64)> {
        let mut images = Vec::with_capacity(patterns.len());
        let mut secs = 0.0;
        for &pattern in &patterns {
            let path = dataset.image_path(side, patch, pattern);
            let t_read = Instant::now();
            let img = dataset.read_image(side, patch, pattern)?;
            secs += t_read.elapsed().as_secs_f64();
            check_relvar(&img, &path)?;
            images.push(img);
            bar.inc(1);
        }
        Ok((images, secs))
    };
    // A patch worth reading ahead: photographed, not dark, no tile yet.
    let wants_prefetch = |patch: usize| {
        prefetch
            && patch < n_patches
            && !entry.dark_patches.contains(&patch)
            && tiles.is_none_or(|t| !t.join(format!("p{patch:03}.tile")).exists())
    };
    std::thread::scope(|scope| -> Result<()> {
        type Pending<'s> = (
            usize,
            std::thread::ScopedJoinHandle<'s, Result<(Vec<RgbImage>, f64)>>,
        );
        let mut pending: Option<Pending<'_>> = None;
        for patch in 0..n_patches {
            let frame = PatchFrame::of(&setup.patch_rect(patch));
            let tile_path = tiles.map(|t| t.join(format!("p{patch:03}.tile")));
            let tile_fp = tile_fingerprint(fp, dataset, entry, patch);
            let kept = tile_path
                .as_deref()
                .and_then(|tp| kept_tile(tp, tile_fp, patch, frame, w * h));
            if let Some(entries) = kept {
                report.resumed_patches += 1;
                bar.inc(patterns.len() as u64);
                patches.push(entries);
                continue;
            }
            let dark = entry.dark_patches.contains(&patch);
            let t0 = Instant::now();
            let entries = if dark {
                let solid = dataset.read_image(side, patch, Pattern::Solid)?;
                report.read_s += t0.elapsed().as_secs_f64();
                bar.inc(patterns.len() as u64);
                let t1 = Instant::now();
                let e = fit_dark_patch(&solid, frame, opts);
                report.fit_s += t1.elapsed().as_secs_f64();
                e
            } else if in_memory {
                // The patch's photographs fit in memory: keep them and build
                // the statistics row by row (no per-pixel statistics written out).
                let (images, read_s) = match pending.take() {
                    Some((p, handle)) if p == patch => handle.join().map_err(|_| {
                        Error::Mismatch(format!("reading patch {patch}'s photographs failed"))
                    })??,
                    _ => read_patch(patch)?,
                };
                report.read_s += read_s;
                if wants_prefetch(patch + 1) {
                    let read_patch = &read_patch;
                    pending = Some((patch + 1, scope.spawn(move || read_patch(patch + 1))));
                }
                let t_fit = Instant::now();
                let refs: Vec<&RgbImage> = images.iter().collect();
                let e = fit_patch_images(&basis, frame, opts, &refs);
                report.fit_s += t_fit.elapsed().as_secs_f64();
                e
            } else {
                let source = PatchSource {
                    dataset,
                    side,
                    patch,
                };
                fit_streamed_patch(&source, &basis, frame, opts, &mut report, &bar)?
            };
            report.pixel_patches += (w * h) as u64;
            if let Some(tp) = &tile_path {
                field::write_atomic(tp, &field::tile_to_bytes(tile_fp, patch as u32, &entries))?;
            }
            patches.push(entries);
        }
        Ok(())
    })?;
    bar.finish_and_clear();
    let histogram = Histogram::of_patches(&patches, w * h);
    report.histogram = histogram;
    tracing::info!(%side, "models: {histogram}");
    let header = header_for(manifest, setup, opts, histogram);
    Ok((ReflectanceField { header, patches }, report))
}

/// The side's progress bar (hidden unless `progress`), counting images.
fn progress_bar(progress: bool, images: u64, side: Side) -> indicatif::ProgressBar {
    let bar = if progress {
        indicatif::ProgressBar::new(images)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} images, eta {eta}",
        )
        .expect("progress template is valid"),
    );
    bar.set_prefix(format!("fit {side}"));
    bar
}

/// The entries of a finished tile of an interrupted run, if `tp` holds one
/// that belongs to this fit; a damaged or foreign tile is refitted.
fn kept_tile(
    tp: &Path,
    tile_fp: u64,
    patch: usize,
    frame: PatchFrame,
    n_pixels: usize,
) -> Option<Vec<PixelFit>> {
    if !tp.exists() {
        return None;
    }
    // A tile holds at most one entry per camera pixel; a longer one is
    // damaged and refitted like any other.
    let max = field::max_tile_len(n_pixels);
    let tile = hemi::Limits::read_bounded(tp, max, "a tile")
        .map_err(Error::from)
        .and_then(|bytes| {
            field::tile_from_bytes(&bytes, tile_fp, patch as u32, frame, n_pixels, tp)
        });
    match tile {
        Ok(entries) => {
            tracing::info!(patch, "kept finished tile {}", tp.display());
            Some(entries)
        }
        Err(e) => {
            tracing::warn!("refitting patch {patch}: {e}");
            None
        }
    }
}

/// Where one patch's photographs are: the dataset, side and patch.
struct PatchSource<'a> {
    dataset: &'a DatasetReader,
    side: Side,
    patch: usize,
}

/// A patch too large to hold in memory: its photographs are read one at a
/// time into per-pixel statistics, then fitted.
fn fit_streamed_patch(
    src: &PatchSource<'_>,
    basis: &PatternBasis,
    frame: PatchFrame,
    opts: &FitOptions,
    report: &mut FitReport,
    bar: &indicatif::ProgressBar,
) -> Result<Vec<PixelFit>> {
    let (w, h) = src.dataset.camera_size();
    let mut stats = PatchStats::new(w * h);
    for (k, &pattern) in basis.set.patterns().iter().enumerate() {
        let path = src.dataset.image_path(src.side, src.patch, pattern);
        let t_read = Instant::now();
        let img = src.dataset.read_image(src.side, src.patch, pattern)?;
        report.read_s += t_read.elapsed().as_secs_f64();
        let t_fit = Instant::now();
        check_relvar(&img, &path)?;
        stats.add(basis, k, &img.data, img.relvar.as_deref());
        report.fit_s += t_fit.elapsed().as_secs_f64();
        bar.inc(1);
    }
    let t_fit = Instant::now();
    let e = fit_patch(&stats, basis, frame, opts, w);
    report.fit_s += t_fit.elapsed().as_secs_f64();
    Ok(e)
}

/// Checks a dataset: the manifest, every image of every complete side, and
/// each `relvar` channel. Returns every problem found (empty when sound).
pub fn validate_dataset(dir: &Path) -> Result<Vec<String>> {
    let dataset = DatasetReader::open(dir)?;
    let manifest = dataset.manifest();
    let mut problems: Vec<String> = Vec::new();
    let (w, _) = dataset.camera_size();
    for entry in manifest.sides.iter().filter(|s| s.complete) {
        for (patch, pattern, _) in manifest.expected_images(entry) {
            let path = dataset.image_path(entry.side, patch, pattern);
            match dataset.read_image(entry.side, patch, pattern) {
                Ok(img) => {
                    if let Some(rv) = &img.relvar {
                        if rv.len() != img.data.len() {
                            problems.push(format!(
                                "{}: relvar channel has the wrong size",
                                path.display()
                            ));
                        } else if let Some(i) =
                            rv.iter().position(|x| !(x.is_finite() && *x >= 0.0))
                        {
                            problems.push(format!(
                                "{}: relvar at pixel ({}, {}) is {} (must be finite and >= 0)",
                                path.display(),
                                i % w,
                                i / w,
                                rv[i]
                            ));
                        }
                    }
                }
                Err(e) => problems.push(e.to_string()),
            }
        }
    }
    if manifest.sides.iter().all(|s| !s.complete) {
        problems.push(format!(
            "{}: no side is complete",
            dataset.manifest_path().display()
        ));
    }
    Ok(problems)
}
