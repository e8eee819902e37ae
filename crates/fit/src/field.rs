//! The reflectance field of one side and its file format.
//!
//! A [`ReflectanceField`] holds, per patch, the pixel-patches whose model is
//! not "nothing", sorted by camera pixel. File layout (all integers and
//! floats little-endian), version [`VERSION`]:
//!
//! ```text
//! offset  size  content
//! 0       8     magic "HEMIRFLD"
//! 8       4     u32 version (3; versions 1 (no shear) and 2 (no smooth
//!               weight) are read too)
//! 12      4     u32 H: length of the header
//! 16      H     header, UTF-8 TOML (FieldHeader: side set-up with monitor
//!               pose and patch grid, camera size, pattern set, method, ...)
//! then, for patch 0 .. n_patches-1 in order, one block:
//!         4     u32 patch index
//!         4     u32 n: number of entries
//!         n x   entry: u32 camera pixel (row-major, strictly increasing)
//!                      u8 model (1 diffuse, 2 support, 3 diffuse+support,
//!                               4 smooth, version 3)
//!                      u8 flags (bit 0: support identifiable,
//!                               bit 1: support sheared, version 2)
//!                      f32 x3 r           (all models)
//!                      f32 x3 rd          (model 3 only)
//!                      f32 x5 shape       (model 4 only: E u, E v, E u^2,
//!                                          E uv, E v^2 of its weight)
//!                      u16 x4 x0 y0 x1 y1 (models 2 and 3; patch-local pixels)
//!                      f32 shear          (flag bit 1 only: pixels of
//!                                          horizontal offset per row)
//!                      f32 residual
//! last    4     u32 CRC-32 (IEEE) of every byte before it
//! ```
//!
//! A pixel-patch with no entry sees nothing of that patch. Relighting adds
//! `r * mean(env over support) + rd * mean(env over whole patch)`; for model
//! 1 the support is the whole patch; model 4 adds `r` times the environment
//! under the quadratic weight of its shape ([`crate::smooth`]). A sheared support is the union of the
//! strips [`crate::support::Support::strips`] cuts the rectangle into (at
//! most 8 bands of rows, each moved by `round(shear * row offset)` pixels
//! and clipped to the patch); its mean is over the strips' pixels. Files are written to a temporary name
//! and renamed, so a reader never sees half a file.

use crate::error::{Error, Result};
use crate::methods::{Model, PixelFit};
use crate::smooth::{SmoothFrame, MIN_WEIGHT_TOLERANCE};
use crate::support::{PatchFrame, Support};
use hemi::{Limits, PatternSet, SideSetup};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Magic bytes of a field file.
pub const MAGIC: &[u8; 8] = b"HEMIRFLD";
/// Magic bytes of one finished tile (patch) of a fit in progress.
pub const TILE_MAGIC: &[u8; 8] = b"HEMIRFTL";
/// Current version of both formats (version 1, without shears, and 2,
/// without smooth weights, are read too).
pub const VERSION: u32 = 3;

/// Entry flag: the support is determined by the readings.
const FLAG_IDENTIFIABLE: u8 = 1;
/// Entry flag: a shear follows the support (version 2).
const FLAG_SHEARED: u8 = 2;

/// Counts of the models chosen, and of supports on a ridge.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Histogram {
    /// Pixel-patches with no parameters.
    pub nothing: u64,
    /// Diffuse (whole patch).
    pub diffuse: u64,
    /// One support.
    pub support: u64,
    /// Diffuse plus support.
    pub diffuse_support: u64,
    /// Pixel-patches whose support is not determined by the readings.
    pub not_identifiable: u64,
    /// Supports that are sheared (version 2 fields).
    #[serde(default)]
    pub sheared: u64,
    /// Smooth weights over the patch (version 3 fields).
    #[serde(default)]
    pub smooth: u64,
}

impl Histogram {
    /// Counts the entries of every patch, each out of `n_pixels` camera pixels.
    pub fn of_patches(patches: &[Vec<PixelFit>], n_pixels: usize) -> Histogram {
        let mut h = Histogram::default();
        for p in patches {
            h.add_patch(p, n_pixels);
        }
        h
    }

    /// Counts one patch's entries out of `n_pixels` camera pixels.
    pub fn add_patch(&mut self, entries: &[PixelFit], n_pixels: usize) {
        self.nothing += (n_pixels - entries.len()) as u64;
        for e in entries {
            match e.model {
                Model::Nothing => self.nothing += 1,
                Model::Diffuse => self.diffuse += 1,
                Model::Support => self.support += 1,
                Model::DiffuseSupport => self.diffuse_support += 1,
                Model::Smooth => self.smooth += 1,
            }
            if !e.identifiable {
                self.not_identifiable += 1;
            }
            if e.is_sheared() {
                self.sheared += 1;
            }
        }
    }

    /// Total pixel-patches.
    pub fn total(&self) -> u64 {
        self.nothing + self.diffuse + self.support + self.diffuse_support + self.smooth
    }
}

impl std::ops::AddAssign for Histogram {
    /// Adds another field's counts (several sides' histograms as one).
    fn add_assign(&mut self, o: Histogram) {
        self.nothing += o.nothing;
        self.diffuse += o.diffuse;
        self.support += o.support;
        self.diffuse_support += o.diffuse_support;
        self.not_identifiable += o.not_identifiable;
        self.sheared += o.sheared;
        self.smooth += o.smooth;
    }
}

impl std::fmt::Display for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = self.total().max(1) as f64;
        let pct = |n: u64| 100.0 * n as f64 / t;
        write!(
            f,
            "nothing {} ({:.1}%), diffuse {} ({:.1}%), support {} ({:.1}%), diffuse+support {} ({:.1}%), smooth {} ({:.1}%); supports not identifiable: {} ({:.1}%), sheared: {} ({:.1}%)",
            self.nothing,
            pct(self.nothing),
            self.diffuse,
            pct(self.diffuse),
            self.support,
            pct(self.support),
            self.diffuse_support,
            pct(self.diffuse_support),
            self.smooth,
            pct(self.smooth),
            self.not_identifiable,
            pct(self.not_identifiable),
            self.sheared,
            pct(self.sheared)
        )
    }
}

/// The header of a field file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldHeader {
    /// The side, its monitor pose and patch grid.
    pub side: SideSetup,
    /// Camera image width.
    pub camera_width: u32,
    /// Camera image height.
    pub camera_height: u32,
    /// Pattern set of the readings.
    pub pattern_set: PatternSet,
    /// Method name ([`crate::Method::name`]).
    pub method: String,
    /// Whether model selection was on.
    pub select: bool,
    /// Whether the set leaves the aspect ratio free (supports then lie on a
    /// ridge of equally good rectangles; the canonical one is stored).
    pub aspect_free: bool,
    /// Model histogram.
    pub histogram: Histogram,
    /// Where the data came from.
    #[serde(default)]
    pub source: String,
}

impl FieldHeader {
    /// Camera pixels.
    pub fn n_pixels(&self) -> usize {
        self.camera_width as usize * self.camera_height as usize
    }

    /// Frame of patch `patch_idx`.
    pub fn frame(&self, patch_idx: usize) -> PatchFrame {
        PatchFrame::of(&self.side.patch_rect(patch_idx))
    }
}

/// A side's reflectance field.
#[derive(Clone, Debug, PartialEq)]
pub struct ReflectanceField {
    /// Geometry and provenance.
    pub header: FieldHeader,
    /// Per patch, the entries sorted by camera pixel.
    pub patches: Vec<Vec<PixelFit>>,
}

impl ReflectanceField {
    /// Number of stored entries.
    pub fn n_entries(&self) -> usize {
        self.patches.iter().map(|p| p.len()).sum()
    }

    /// Serialises the field.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(64 + self.n_entries() * 26);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        let header = toml::to_string(&self.header).expect("header serialises");
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        for (i, entries) in self.patches.iter().enumerate() {
            encode_block(&mut out, i as u32, entries);
        }
        let crc = crc32(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    /// Parses a field; `origin` names the file in errors.
    pub fn from_bytes(bytes: &[u8], origin: &Path) -> Result<ReflectanceField> {
        ReflectanceField::from_bytes_with(bytes, origin, &Limits::from_env())
    }

    /// [`ReflectanceField::from_bytes`] with explicit limits on the camera
    /// and monitor sizes the header may claim (relighting allocates both).
    pub fn from_bytes_with(
        bytes: &[u8],
        origin: &Path,
        limits: &Limits,
    ) -> Result<ReflectanceField> {
        let bad = |offset: usize, reason: String| Error::Field {
            path: origin.into(),
            offset,
            reason,
        };
        let (body, version) = check_frame(bytes, MAGIC, origin)?;
        let (header, h_len) = parse_header(body, origin, limits)?;
        let mut r = Reader {
            bytes: body,
            pos: 16 + h_len,
        };
        let n_pixels = header.n_pixels();
        let g = header.side.grid;
        let mut patches = Vec::with_capacity(g.n_patches());
        for i in 0..g.n_patches() {
            let frame = header.frame(i);
            patches.push(decode_block(
                &mut r, i as u32, frame, n_pixels, version, origin,
            )?);
        }
        if r.pos != body.len() {
            return Err(bad(
                r.pos,
                format!("{} bytes after the last patch", body.len() - r.pos),
            ));
        }
        Ok(ReflectanceField { header, patches })
    }

    /// Writes the field atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.to_bytes())
    }

    /// Reads a field file.
    pub fn load(path: &Path) -> Result<ReflectanceField> {
        ReflectanceField::load_with(path, &Limits::from_env())
    }

    /// [`ReflectanceField::load`] with explicit limits. The header is read
    /// and checked first; the file is read whole only if its length is at
    /// most what the header's sizes allow.
    pub fn load_with(path: &Path, limits: &Limits) -> Result<ReflectanceField> {
        use std::io::Read;
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        let mut prefix = Vec::new();
        let head = (16 + limits.max_text_bytes).min(len);
        (&file)
            .take(head)
            .read_to_end(&mut prefix)
            .map_err(|e| Error::io(path, e))?;
        let max = match prefix.get(..12) {
            Some(start) if start[..8] == MAGIC[..] => {
                let (header, h_len) = parse_header(&prefix, path, limits)?;
                max_file_len(&header, h_len)
            }
            // Not a field file: the frame check says what it is not.
            _ => return ReflectanceField::from_bytes_with(&prefix, path, limits),
        };
        if len > max {
            return Err(Error::Field {
                path: path.into(),
                offset: 0,
                reason: format!(
                    "{len} bytes is longer than the {max} bytes its header's sizes allow"
                ),
            });
        }
        let mut bytes = prefix;
        (&file)
            .take(max + 1 - bytes.len() as u64)
            .read_to_end(&mut bytes)
            .map_err(|e| Error::io(path, e))?;
        ReflectanceField::from_bytes_with(&bytes, path, limits)
    }
}

/// Most bytes an entry takes (pixel, model, flags, r, rd, support, shear,
/// residual).
const MAX_ENTRY_BYTES: u64 = 4 + 1 + 1 + 12 + 12 + 8 + 4 + 4;

/// Longest file a header allows: magic, version, header, one block per
/// patch with at most one entry per camera pixel, CRC.
fn max_file_len(header: &FieldHeader, h_len: usize) -> u64 {
    let blocks =
        header.side.grid.n_patches() as u64 * (8 + header.n_pixels() as u64 * MAX_ENTRY_BYTES);
    16 + h_len as u64 + blocks + 4
}

/// Reads and checks the header that follows magic and version in `bytes`
/// (the CRC need not be checked yet); returns it and its length.
fn parse_header(bytes: &[u8], origin: &Path, limits: &Limits) -> Result<(FieldHeader, usize)> {
    let bad = |offset: usize, reason: String| Error::Field {
        path: origin.into(),
        offset,
        reason,
    };
    let mut r = Reader { bytes, pos: 12 };
    let h_len = r
        .u32()
        .ok_or_else(|| bad(12, "truncated header length".into()))? as usize;
    if h_len as u64 > limits.max_text_bytes {
        return Err(bad(
            12,
            format!(
                "header of {h_len} bytes is over the limit of {} bytes",
                limits.max_text_bytes
            ),
        ));
    }
    let h_bytes = r
        .take(h_len)
        .ok_or_else(|| bad(16, format!("header of {h_len} bytes runs past the end")))?;
    let text = std::str::from_utf8(h_bytes).map_err(|_| bad(16, "header is not UTF-8".into()))?;
    let header: FieldHeader = toml::from_str(text).map_err(|e| bad(16, format!("header: {e}")))?;
    check_header_sizes(&header, limits).map_err(|reason| bad(16, format!("header: {reason}")))?;
    Ok((header, h_len))
}

/// The sizes a header claims, against the limits: relighting allocates the
/// camera image and a table per monitor patch.
fn check_header_sizes(header: &FieldHeader, limits: &Limits) -> std::result::Result<(), String> {
    let setup = &header.side;
    let g = setup.grid;
    if !(1..=64).contains(&g.nu) || !(1..=64).contains(&g.nv) {
        return Err(format!("grid {}x{} out of range", g.nu, g.nv));
    }
    let (mw, mh) = (setup.monitor.px_w, setup.monitor.px_h);
    if mw / g.nu < 1 || mh / g.nv < 1 || mw > 16384 || mh > 16384 {
        return Err(format!(
            "monitor of {mw}x{mh} pixels smaller than its grid or too large"
        ));
    }
    let over = |what: &str, w: u64, h: u64| {
        (w.saturating_mul(h) > limits.max_pixels).then(|| {
            format!(
                "{what} of {w} x {h} pixels is over the limit of {} pixels",
                limits.max_pixels
            )
        })
    };
    let (cw, ch) = (header.camera_width as u64, header.camera_height as u64);
    if let Some(reason) = over("camera", cw, ch).or_else(|| over("monitor", mw as u64, mh as u64)) {
        return Err(reason);
    }
    if cw == 0 || ch == 0 {
        return Err(format!("camera of {cw} x {ch} pixels"));
    }
    Ok(())
}

/// One finished patch of a fit in progress (the worker's resume unit).
pub fn tile_to_bytes(fingerprint: u64, patch_idx: u32, entries: &[PixelFit]) -> Vec<u8> {
    let mut out = Vec::with_capacity(32 + entries.len() * 26);
    out.extend_from_slice(TILE_MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&fingerprint.to_le_bytes());
    encode_block(&mut out, patch_idx, entries);
    let crc = crc32(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Longest tile of a camera of `n_pixels`: magic, version, fingerprint, one
/// block with at most one entry per pixel, CRC.
pub fn max_tile_len(n_pixels: usize) -> u64 {
    16 + 8 + 8 + n_pixels as u64 * MAX_ENTRY_BYTES + 4
}

/// Parses a tile; errors if it is damaged or belongs to another fit.
pub fn tile_from_bytes(
    bytes: &[u8],
    fingerprint: u64,
    patch_idx: u32,
    frame: PatchFrame,
    n_pixels: usize,
    origin: &Path,
) -> Result<Vec<PixelFit>> {
    let (body, version) = check_frame(bytes, TILE_MAGIC, origin)?;
    let mut r = Reader {
        bytes: body,
        pos: 12,
    };
    let fp = r.u64().ok_or_else(|| Error::Field {
        path: origin.into(),
        offset: 12,
        reason: "truncated".into(),
    })?;
    if fp != fingerprint {
        return Err(Error::Field {
            path: origin.into(),
            offset: 12,
            reason: "tile belongs to a fit with other data or options".into(),
        });
    }
    let entries = decode_block(&mut r, patch_idx, frame, n_pixels, version, origin)?;
    if r.pos != body.len() {
        return Err(Error::Field {
            path: origin.into(),
            offset: r.pos,
            reason: "trailing bytes".into(),
        });
    }
    Ok(entries)
}

/// Writes `bytes` to `path` atomically ([`hemi::files::write_atomically`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(hemi::files::write_atomically(path, bytes)?)
}

/// Checks magic, version and CRC; returns the bytes before the CRC and the version.
fn check_frame<'a>(bytes: &'a [u8], magic: &[u8; 8], origin: &Path) -> Result<(&'a [u8], u32)> {
    let bad = |offset: usize, reason: String| Error::Field {
        path: origin.into(),
        offset,
        reason,
    };
    if bytes.len() < 16 {
        return Err(bad(
            0,
            format!("{} bytes is too short to be a field file", bytes.len()),
        ));
    }
    if &bytes[..8] != magic {
        return Err(bad(
            0,
            format!(
                "wrong magic (expected {:?})",
                String::from_utf8_lossy(magic)
            ),
        ));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if !(1..=VERSION).contains(&version) {
        return Err(bad(
            8,
            format!("version {version} is not supported (expected 1 to {VERSION})"),
        ));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 4);
    let stored = u32::from_le_bytes(tail.try_into().expect("4 bytes"));
    if crc32(body) != stored {
        return Err(bad(
            bytes.len() - 4,
            "checksum mismatch: the file is damaged or truncated".into(),
        ));
    }
    Ok((body, version))
}

fn encode_block(out: &mut Vec<u8>, patch_idx: u32, entries: &[PixelFit]) {
    out.extend_from_slice(&patch_idx.to_le_bytes());
    out.extend_from_slice(&(entries.len() as u32).to_le_bytes());
    for e in entries {
        out.extend_from_slice(&e.pixel.to_le_bytes());
        let sheared = e.is_sheared();
        out.push(e.model as u8);
        out.push(
            if e.identifiable { FLAG_IDENTIFIABLE } else { 0 }
                | if sheared { FLAG_SHEARED } else { 0 },
        );
        for c in e.r {
            out.extend_from_slice(&c.to_le_bytes());
        }
        if e.model == Model::DiffuseSupport {
            for c in e.rd {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
        if e.model == Model::Smooth {
            for m in e.shape {
                out.extend_from_slice(&m.to_le_bytes());
            }
        }
        if matches!(e.model, Model::Support | Model::DiffuseSupport) {
            for v in [e.support.x0, e.support.y0, e.support.x1, e.support.y1] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        if sheared {
            out.extend_from_slice(&e.shear.to_le_bytes());
        }
        out.extend_from_slice(&e.residual.to_le_bytes());
    }
}

fn decode_block(
    r: &mut Reader<'_>,
    patch_idx: u32,
    frame: PatchFrame,
    n_pixels: usize,
    version: u32,
    origin: &Path,
) -> Result<Vec<PixelFit>> {
    let bad = |offset: usize, reason: String| Error::Field {
        path: origin.into(),
        offset,
        reason: format!("patch {patch_idx}: {reason}"),
    };
    let start = r.pos;
    let idx = r.u32().ok_or_else(|| bad(start, "truncated".into()))?;
    if idx != patch_idx {
        return Err(bad(start, format!("block holds patch {idx}")));
    }
    let n = r.u32().ok_or_else(|| bad(start + 4, "truncated".into()))? as usize;
    // Each entry takes at least 18 bytes: refuse counts the file cannot hold.
    if n > n_pixels || n.saturating_mul(18) > r.bytes.len() - r.pos {
        return Err(bad(start + 4, format!("{n} entries do not fit")));
    }
    let mut out = Vec::with_capacity(n);
    let mut last: Option<u32> = None;
    for _ in 0..n {
        let at = r.pos;
        let trunc = || bad(at, "truncated entry".into());
        let pixel = r.u32().ok_or_else(trunc)?;
        if pixel as usize >= n_pixels || last.is_some_and(|l| pixel <= l) {
            return Err(bad(
                at,
                format!("pixel {pixel} out of range or out of order"),
            ));
        }
        last = Some(pixel);
        let model = r
            .u8()
            .and_then(|m| Model::from_u8(m).filter(|&m| m != Model::Nothing))
            .ok_or_else(|| bad(at + 4, "unknown model".into()))?;
        if model == Model::Smooth && version < 3 {
            return Err(bad(
                at + 4,
                format!("a smooth weight (model 4) in a version {version} file"),
            ));
        }
        let flags = r.u8().ok_or_else(trunc)?;
        let known = if version >= 2 {
            FLAG_IDENTIFIABLE | FLAG_SHEARED
        } else {
            FLAG_IDENTIFIABLE
        };
        if flags & !known != 0
            || (flags & FLAG_SHEARED != 0 && matches!(model, Model::Diffuse | Model::Smooth))
        {
            return Err(bad(
                at + 5,
                format!("flags {flags:#04x} not valid for a version {version} {model:?} entry"),
            ));
        }
        let mut f3 = || -> Option<[f32; 3]> { Some([r.f32()?, r.f32()?, r.f32()?]) };
        let rr = f3().ok_or_else(trunc)?;
        let rd = if model == Model::DiffuseSupport {
            f3().ok_or_else(trunc)?
        } else {
            [0.0; 3]
        };
        let shape = if model == Model::Smooth {
            read_shape(r, frame, pixel).map_err(|e| bad(at, e))?
        } else {
            [0.0; 5]
        };
        let support = if matches!(model, Model::Diffuse | Model::Smooth) {
            Support::whole(frame)
        } else {
            read_support(r, frame).map_err(|e| bad(at, e))?
        };
        let shear = if flags & FLAG_SHEARED != 0 {
            let shear = r.f32().ok_or_else(trunc)?;
            if !shear.is_finite() || shear == 0.0 || support.strips(shear, frame).n == 0 {
                return Err(bad(
                    at,
                    format!("shear {shear} of support {support} leaves no pixel of the patch"),
                ));
            }
            shear
        } else {
            0.0
        };
        let residual = r.f32().ok_or_else(trunc)?;
        if !rr
            .iter()
            .chain(&rd)
            .chain([&residual])
            .all(|x| x.is_finite())
        {
            return Err(bad(at, format!("non-finite value at pixel {pixel}")));
        }
        out.push(PixelFit {
            pixel,
            model,
            identifiable: flags & FLAG_IDENTIFIABLE != 0,
            r: rr,
            rd,
            support,
            shear,
            residual,
            shape,
        });
    }
    Ok(out)
}

/// A smooth entry's shape, refused where its weight is negative somewhere
/// on the patch (or the patch is too narrow for one).
fn read_shape(
    r: &mut Reader<'_>,
    frame: PatchFrame,
    pixel: u32,
) -> std::result::Result<[f32; 5], String> {
    let mut m = [0.0f32; 5];
    for x in &mut m {
        *x = r.f32().ok_or("truncated entry")?;
    }
    let ok = SmoothFrame::new(frame)
        .is_some_and(|sf| sf.is_nonnegative(&m.map(f64::from), MIN_WEIGHT_TOLERANCE));
    if !ok {
        return Err(format!(
            "smooth weight {m:?} at pixel {pixel} is negative somewhere on the {}x{} patch (or the patch is under 3x3)",
            frame.w, frame.h
        ));
    }
    Ok(m)
}

/// A support's rectangle, refused where it is not inside the patch.
fn read_support(r: &mut Reader<'_>, frame: PatchFrame) -> std::result::Result<Support, String> {
    let mut side = || r.u16().ok_or("truncated entry");
    let s = Support {
        x0: side()?,
        y0: side()?,
        x1: side()?,
        y1: side()?,
    };
    if !s.is_valid(frame) {
        return Err(format!(
            "support {s} is not inside the {}x{} patch",
            frame.w, frame.h
        ));
    }
    Ok(s)
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.pos.checked_add(n)?;
        let s = self.bytes.get(self.pos..end)?;
        self.pos = end;
        Some(s)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take(1).map(|b| b[0])
    }
    fn u16(&mut self) -> Option<u16> {
        self.take(2).map(|b| u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Option<u32> {
        self.take(4)
            .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")))
    }
    fn u64(&mut self) -> Option<u64> {
        self.take(8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    fn f32(&mut self) -> Option<f32> {
        self.u32().map(f32::from_bits)
    }
}

/// CRC-32 (IEEE 802.3, reflected, as zlib's `crc32`).
pub fn crc32(bytes: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let table = TABLE.get_or_init(|| {
        std::array::from_fn(|i| {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
            c
        })
    });
    let mut crc = !0u32;
    for &b in bytes {
        crc = table[((crc ^ b as u32) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

#[cfg(test)]
mod tests {
    use super::*;
    use hemi::{PatchGrid, Side};
    use proptest::prelude::*;

    pub(crate) fn small_field() -> ReflectanceField {
        let mut side = SideSetup::default_for(Side::Back);
        side.grid = PatchGrid { nu: 2, nv: 2 };
        side.monitor.px_w = 40;
        side.monitor.px_h = 30;
        let header = FieldHeader {
            side,
            camera_width: 4,
            camera_height: 3,
            pattern_set: PatternSet::Moments6,
            method: "fast".into(),
            select: true,
            aspect_free: false,
            histogram: Histogram::default(),
            source: "unit test".into(),
        };
        let frame = header.frame(0);
        let mk = |pixel, model, s: Support| PixelFit {
            pixel,
            model,
            identifiable: pixel % 2 == 0,
            r: [0.5, 0.25, pixel as f32],
            rd: if model == Model::DiffuseSupport {
                [0.1, 0.2, 0.3]
            } else {
                [0.0; 3]
            },
            support: s,
            // Every third support entry sheared: both entry forms round-trip.
            shear: if model != Model::Diffuse && pixel % 3 == 0 {
                0.75
            } else {
                0.0
            },
            residual: 1e-3,
            shape: [0.0; 5],
        };
        let spot = Support {
            x0: 1,
            y0: 2,
            x1: 5,
            y1: 3,
        };
        let patches = vec![
            vec![
                mk(0, Model::Diffuse, Support::whole(frame)),
                mk(3, Model::Support, spot),
                mk(11, Model::DiffuseSupport, spot),
            ],
            vec![],
            vec![mk(5, Model::Support, Support::whole(frame)), smooth(9)],
            vec![],
        ];
        ReflectanceField { header, patches }
    }

    /// A smooth entry at `pixel` of a patch of [`small_field`]: light
    /// falling off across the patch.
    fn smooth(pixel: u32) -> PixelFit {
        let frame = small_field_frame();
        let shape = crate::smooth::shape_of(frame, |u, v| 1.0 + u - 0.5 * v * v);
        PixelFit::smooth(pixel, [0.3, 0.2, 0.1], shape, frame, 2e-3)
    }

    fn small_field_frame() -> PatchFrame {
        PatchFrame { w: 20, h: 15 }
    }

    #[test]
    fn smooth_weights_need_version_3_and_a_weight_nowhere_negative() {
        let path = Path::new("smooth.rf");
        let field = small_field();
        assert_eq!(field.header.frame(2), small_field_frame());
        assert!(field
            .patches
            .iter()
            .flatten()
            .any(|e| e.model == Model::Smooth));
        assert_eq!(
            ReflectanceField::from_bytes(&field.to_bytes(), path).unwrap(),
            field
        );
        let e = ReflectanceField::from_bytes(&as_version(field.to_bytes(), 2), path)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("smooth.rf") && e.contains("smooth weight") && e.contains("version 2"),
            "{e}"
        );
        // Moments no weight nowhere negative has (its mean at the edge, its
        // spread that of the whole patch) are refused, naming the pixel.
        let mut bad = field.clone();
        bad.patches[2][1].shape = [0.97, 0.5, 0.4, 0.485, 0.33];
        let e = ReflectanceField::from_bytes(&bad.to_bytes(), path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("negative") && e.contains("pixel 9"), "{e}");
        let mut nan = field;
        nan.patches[2][1].shape[3] = f32::NAN;
        assert!(ReflectanceField::from_bytes(&nan.to_bytes(), path).is_err());
    }

    /// `bytes` re-labelled as `version`, with the checksum redone.
    fn as_version(mut bytes: Vec<u8>, version: u32) -> Vec<u8> {
        bytes[8..12].copy_from_slice(&version.to_le_bytes());
        let n = bytes.len() - 4;
        let crc = crc32(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
        bytes
    }

    #[test]
    fn version_1_files_are_read_and_shears_need_version_2() {
        let path = Path::new("old.rf");
        let sheared = small_field();
        assert!(sheared.patches.iter().flatten().any(|e| e.shear != 0.0));
        let mut plain = sheared.clone();
        for entries in &mut plain.patches {
            entries.retain(|e| e.model != Model::Smooth);
        }
        for e in plain.patches.iter_mut().flatten() {
            e.shear = 0.0;
        }
        // A version 1 file (no shears) reads as it did.
        let old = as_version(plain.to_bytes(), 1);
        assert_eq!(ReflectanceField::from_bytes(&old, path).unwrap(), plain);
        // A shear in a file calling itself version 1 is refused by name.
        let e = ReflectanceField::from_bytes(&as_version(sheared.to_bytes(), 1), path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("old.rf") && e.contains("flags"), "{e}");
        assert!(
            ReflectanceField::from_bytes(&as_version(plain.to_bytes(), VERSION + 1), path).is_err()
        );
        // A shear that moves every strip out of the patch is refused.
        let mut out = sheared.clone();
        let e0 = out.patches[0]
            .iter_mut()
            .find(|e| e.model == Model::Support)
            .unwrap();
        e0.support = Support {
            x0: 0,
            y0: 0,
            x1: 1,
            y1: 4,
        };
        e0.shear = 1e9;
        let e = ReflectanceField::from_bytes(&out.to_bytes(), path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("shear"), "{e}");
    }

    #[test]
    fn crc_matches_zlib() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn roundtrip_and_damage_is_reported() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("back.rf");
        let field = small_field();
        field.save(&path).unwrap();
        let back = ReflectanceField::load(&path).unwrap();
        assert_eq!(back, field);
        let mut bytes = std::fs::read(&path).unwrap();
        let n = bytes.len();
        bytes[n - 10] ^= 0x40;
        let e = ReflectanceField::from_bytes(&bytes, &path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("back.rf") && e.contains("checksum"), "{e}");
        let e = ReflectanceField::from_bytes(&bytes[..n / 2], &path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("checksum"), "{e}");
        let tile = tile_to_bytes(7, 0, &field.patches[0]);
        let frame = field.header.frame(0);
        assert_eq!(
            tile_from_bytes(&tile, 7, 0, frame, 12, &path).unwrap(),
            field.patches[0]
        );
        assert!(tile_from_bytes(&tile, 8, 0, frame, 12, &path).is_err());
    }

    /// `field`'s bytes with its header's text edited by `edit`, the header
    /// length and checksum redone (what a careful attacker would write).
    fn with_header(field: &ReflectanceField, edit: impl Fn(&str) -> String) -> Vec<u8> {
        let bytes = field.to_bytes();
        let h_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let text = edit(std::str::from_utf8(&bytes[16..16 + h_len]).unwrap());
        let mut out = bytes[..12].to_vec();
        out.extend_from_slice(&(text.len() as u32).to_le_bytes());
        out.extend_from_slice(text.as_bytes());
        out.extend_from_slice(&bytes[16 + h_len..bytes.len() - 4]);
        let crc = crc32(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    #[test]
    fn headers_claiming_huge_cameras_or_monitors_are_refused() {
        let field = small_field();
        let path = Path::new("huge.rf");
        let camera = with_header(&field, |t| {
            t.replace("camera_width = 4", "camera_width = 200000")
                .replace("camera_height = 3", "camera_height = 200000")
        });
        let e = ReflectanceField::from_bytes(&camera, path)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("huge.rf")
                && e.contains("camera of 200000 x 200000 pixels is over the limit"),
            "{e}"
        );
        let monitor = with_header(&field, |t| {
            t.replace("px_w = 40", "px_w = 16384")
                .replace("px_h = 30", "px_h = 16384")
        });
        let e = ReflectanceField::from_bytes(&monitor, path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("monitor of 16384 x 16384 pixels is over"), "{e}");
        let tight = Limits {
            max_pixels: 11,
            ..Limits::default()
        };
        let e = ReflectanceField::from_bytes_with(&field.to_bytes(), path, &tight)
            .unwrap_err()
            .to_string();
        assert!(e.contains("camera of 4 x 3"), "{e}");
    }

    #[test]
    fn files_longer_than_their_header_allows_are_refused_before_reading() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("long.rf");
        let field = small_field();
        field.save(&path).unwrap();
        assert_eq!(ReflectanceField::load(&path).unwrap(), field);
        let h_len = u32::from_le_bytes(field.to_bytes()[12..16].try_into().unwrap()) as usize;
        let max = max_file_len(&field.header, h_len);
        // Sparse: a terabyte claim costs nothing on disk, and must cost
        // nothing in memory either.
        let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        f.set_len(1 << 40).unwrap();
        let e = ReflectanceField::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("long.rf") && e.contains(&format!("longer than the {max} bytes")),
            "{e}"
        );
        let mut huge_header = field.to_bytes();
        huge_header[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
        std::fs::write(&path, &huge_header).unwrap();
        let e = ReflectanceField::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("header of 4294967295 bytes is over the limit"),
            "{e}"
        );
        std::fs::write(&path, b"\x89PNG\r\n\x1a\nnot a field at all").unwrap();
        let e = ReflectanceField::load(&path).unwrap_err().to_string();
        assert!(e.contains("wrong magic"), "{e}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        #[test]
        fn reader_never_panics_on_damaged_bytes(
            cut in 0usize..400, flips in proptest::collection::vec((0usize..400, any::<u8>()), 0..6),
            fix_crc in any::<bool>(),
        ) {
            let mut bytes = small_field().to_bytes();
            for (at, v) in flips {
                let n = bytes.len();
                bytes[at % n] ^= v;
            }
            let cut = cut.min(bytes.len());
            bytes.truncate(bytes.len() - cut);
            if fix_crc && bytes.len() >= 4 {
                let n = bytes.len() - 4;
                let crc = crc32(&bytes[..n]);
                bytes[n..].copy_from_slice(&crc.to_le_bytes());
            }
            if let Ok(f) = ReflectanceField::from_bytes(&bytes, Path::new("x.rf")) {
                for e in f.patches.iter().flatten() {
                    prop_assert!(e.r.iter().all(|x| x.is_finite()));
                    prop_assert!((e.pixel as usize) < f.header.n_pixels());
                }
            }
        }
    }
}
