//! Light transport from the monitors' pixels to the camera's pixels,
//! precomputed once by Monte-Carlo path tracing, then applied to any
//! picture as a fast linear map.
//!
//! Representation, per camera pixel and side:
//!
//! - **Diffuse part**: weights on a coarse grid of monitor *cells*
//!   ([`CellGrid`], default 16x12 per monitor, nested in the 4x4 patch grid).
//!   Paths whose last scattering before the monitor is diffuse are estimated
//!   by next-event estimation to a jittered point in *every* cell (so every
//!   patch is covered), and diffuse-then-specular paths (caustics) deposit
//!   into the cell they reach. A picture enters through its cell means,
//!   computed in `f64` once per render.
//! - **Specular part**: camera-to-monitor chains of mirror, glass and glossy
//!   scattering with no diffuse vertex, stored as exact sparse monitor-pixel
//!   footprints (many sub-pixel samples per camera pixel through the chain).
//!
//! Both parts are fixed weights, so [`Transport::render`] is linear in the
//! picture to float precision. The result is camera-pixel radiance before
//! any camera effect, in the picture's radiance units.

use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::scene::{
    cosine_sample, eval_metal, lambert_brdf, sample_glass, sample_metal_at, split_glass, Scene,
    Surface,
};
use glam::DVec3;
use hemi::{EnvMap, Hemicube, MonitorPose, RgbImage, Side};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What a camera pixel sees first, for per-material error reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Material {
    /// Directly lit diffuse floor (or a Lambertian object).
    Diffuse,
    /// Diffuse surface whose view of the monitors is partly blocked.
    Shadowed,
    /// Diffuse surface receiving much of its light through glass or off
    /// metal (a caustic).
    Caustic,
    /// Rough (glossy) metal.
    Glossy,
    /// Near-mirror metal.
    Mirror,
    /// Glass.
    Glass,
    /// A monitor seen directly.
    Monitor,
    /// Nothing: the dark room.
    Background,
}

impl Material {
    /// Every material, in report order.
    pub const ALL: [Material; 8] = [
        Material::Diffuse,
        Material::Shadowed,
        Material::Caustic,
        Material::Glossy,
        Material::Mirror,
        Material::Glass,
        Material::Monitor,
        Material::Background,
    ];

    /// Lower-case name for reports and files.
    pub fn name(self) -> &'static str {
        match self {
            Material::Diffuse => "diffuse",
            Material::Shadowed => "shadowed",
            Material::Caustic => "caustic",
            Material::Glossy => "glossy",
            Material::Mirror => "mirror",
            Material::Glass => "glass",
            Material::Monitor => "monitor",
            Material::Background => "background",
        }
    }

    /// A display colour for mask pictures.
    pub fn colour(self) -> [u8; 3] {
        match self {
            Material::Diffuse => [200, 200, 200],
            Material::Shadowed => [90, 90, 110],
            Material::Caustic => [255, 230, 60],
            Material::Glossy => [230, 140, 40],
            Material::Mirror => [120, 200, 255],
            Material::Glass => [60, 220, 160],
            Material::Monitor => [255, 60, 200],
            Material::Background => [0, 0, 0],
        }
    }
}

impl std::fmt::Display for Material {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Material {
    type Err = Error;
    fn from_str(s: &str) -> Result<Material> {
        Material::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| Error::UnknownName {
                what: "material",
                name: s.into(),
                expected: Material::ALL.map(|m| m.name()).join(", "),
            })
    }
}

/// Knobs of the precomputation: plain data below the lab, so that the
/// rig's configuration reads them as they are without the lab compiled in.
pub use devices::sim::lab_settings::TransportOptions;

/// Checks the options' ranges, naming the setting (`transport.samples`).
fn check_options(opts: &TransportOptions) -> Result<()> {
    opts.check()
        .map_err(|e| Error::invalid(format!("transport.{}", e.key), e.reason))
}

/// The coarse cells of one monitor: column `i` covers pixel `x` from
/// `x_edges[i]` to `x_edges[i + 1]` (like [`hemi::PatchGrid::patch_rect`]).
#[derive(Clone, Debug, PartialEq)]
pub struct CellGrid {
    /// Cells across.
    pub ncx: usize,
    /// Cells down.
    pub ncy: usize,
    /// Column edges in monitor pixels, `ncx + 1` values.
    pub x_edges: Vec<u32>,
    /// Row edges in monitor pixels, `ncy + 1` values.
    pub y_edges: Vec<u32>,
    x_of_pixel: Vec<u16>,
    y_of_pixel: Vec<u16>,
}

impl CellGrid {
    fn new(ncx: u32, ncy: u32, px_w: u32, px_h: u32) -> CellGrid {
        let ncx = ncx.min(px_w) as usize;
        let ncy = ncy.min(px_h) as usize;
        let edges = |n: usize, len: u32| -> Vec<u32> {
            (0..=n)
                .map(|i| ((i as u64 * len as u64) / n as u64) as u32)
                .collect()
        };
        let x_edges = edges(ncx, px_w);
        let y_edges = edges(ncy, px_h);
        let owner = |e: &[u32], len: u32| -> Vec<u16> {
            let mut v = vec![0u16; len as usize];
            for i in 0..e.len() - 1 {
                for p in e[i]..e[i + 1] {
                    v[p as usize] = i as u16;
                }
            }
            v
        };
        CellGrid {
            ncx,
            ncy,
            x_of_pixel: owner(&x_edges, px_w),
            y_of_pixel: owner(&y_edges, px_h),
            x_edges,
            y_edges,
        }
    }

    /// Number of cells.
    pub fn n_cells(&self) -> usize {
        self.ncx * self.ncy
    }

    /// The cell holding monitor pixel `(x, y)`.
    pub fn cell_of(&self, x: u32, y: u32) -> usize {
        self.y_of_pixel[y as usize] as usize * self.ncx + self.x_of_pixel[x as usize] as usize
    }

    /// The pixels of cell `idx` as a rectangle.
    pub fn cell_rect(&self, idx: usize) -> hemi::PixelRect {
        let (cx, cy) = (idx % self.ncx, idx / self.ncx);
        hemi::PixelRect {
            x0: self.x_edges[cx],
            x1: self.x_edges[cx + 1],
            y0: self.y_edges[cy],
            y1: self.y_edges[cy + 1],
        }
    }
}

/// One entry of a specular footprint: a monitor pixel and its RGB weight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FootprintEntry {
    /// Monitor pixel index, row-major (`y * px_w + x`).
    pub pixel: u32,
    /// Weight per channel: camera radiance per unit monitor radiance there.
    pub weight: [f32; 3],
}

#[derive(Clone, Debug)]
struct SideData {
    side: Side,
    monitor: MonitorPose,
    normal: DVec3,
    cells: CellGrid,
    cell_offset: usize,
    /// CSR offsets into `entries`, one per camera pixel plus one.
    offsets: Vec<u32>,
    entries: Vec<FootprintEntry>,
    /// Per camera pixel, its row in `block`, or `u32::MAX` when the pixel
    /// has no diffuse light from this side (background, direct monitor
    /// view, surfaces facing away), so renders skip it.
    diffuse_row: Vec<u32>,
    /// Diffuse cell weights, `n_cells` per stored pixel.
    block: Vec<[f32; 3]>,
    zeros: Vec<[f32; 3]>,
}

/// The precomputed transport of a scene seen through a hemicube rig.
#[derive(Clone, Debug)]
pub struct Transport {
    cube: Hemicube,
    width: usize,
    height: usize,
    sides: Vec<SideData>,
    materials: Vec<Material>,
    precompute_seconds: f64,
}

/// Per-pixel breakdown of the light under all-white monitors, used to
/// classify diffuse pixels.
#[derive(Default, Clone, Copy)]
struct Stats {
    nee_visible: f64,
    nee_unoccluded: f64,
    caustic: f64,
    caustic_hits: u32,
}

#[derive(Clone, Copy)]
struct PathState {
    had_diffuse: bool,
    specular_since_diffuse: bool,
    /// Whether this path's first diffuse vertex is the primary hit (its
    /// light counts in the pixel's classification statistics).
    stats: bool,
    /// Glass surfaces this path has split at (both branches followed).
    splits: u8,
}

impl PathState {
    const CAMERA: PathState = PathState {
        had_diffuse: false,
        specular_since_diffuse: false,
        stats: false,
        splits: 0,
    };
}

/// Glass surfaces a path follows both ways before choosing at random: the
/// first reflection and refraction and the sphere's inner one (`R`, `TT`,
/// `TRT`, ...) carry nearly all the light a glass pixel sees.
const GLASS_SPLITS: u8 = 3;

/// A metal lobe where the camera sees it is followed as
/// `MIRROR_LOBE_SPLIT^2` stratified samples per camera sample: a
/// near-mirror's blur (a few monitor pixels) is then covered evenly, not by
/// one random offset, and a rough lobe's view of the objects is sampled
/// that much finer.
const MIRROR_LOBE_SPLIT: u32 = 4;

/// How a rough metal vertex's next-event estimation to the monitors'
/// cells combines with its sampled lobe (multiple importance sampling,
/// balance heuristic).
#[derive(Clone, Copy)]
struct MetalNee {
    /// Next-event estimates per lobe sample of the pixel (`m / n`).
    ratio: f64,
    /// Whether this sample makes one.
    active: bool,
}

impl MetalNee {
    const EVERY: MetalNee = MetalNee {
        ratio: 1.0,
        active: true,
    };
}

/// Three rays beside a sample's, one stratum over in `x`, in `y` and in
/// both (a camera sample's sub-pixel stratum, or an aimed ray's stratum of
/// its cone), that follow its chain of mirror and glass surfaces (same
/// objects, same branches, the same microfacet tilt): where the three land
/// on a monitor spans the stratum's image there, over which the sample's
/// light is spread instead of falling on one monitor pixel; the diagonal
/// one checks that the image is near enough a parallelogram.
#[derive(Clone, Copy)]
struct Beside {
    rays: [(DVec3, DVec3); 3],
}

/// How a specular event turned the sample's ray, to be repeated on the
/// rays beside it with their own normals.
enum Turn {
    /// Reflection about the normal tilted as the sample's microfacet was.
    Reflect { normal: DVec3, half: DVec3 },
    /// Reflection off smooth glass.
    Mirror,
    /// Refraction into or out of glass of this index.
    Refract { ior: f64 },
}

/// Unit `normal` turned to face the side a ray along `d` arrives from.
fn facing(normal: DVec3, d: DVec3) -> DVec3 {
    if normal.dot(d) < 0.0 {
        normal
    } else {
        -normal
    }
}

/// `v` turned by the rotation that takes unit `from` to unit `to`.
fn rotate_like(from: DVec3, to: DVec3, v: DVec3) -> DVec3 {
    let axis = from.cross(to);
    let sin = axis.length();
    let cos = from.dot(to);
    if sin < 1e-12 {
        return v;
    }
    let k = axis / sin;
    v * cos + k.cross(v) * sin + k * (k.dot(v) * (1.0 - cos))
}

impl Beside {
    /// The rays beside after the sample's ray met `object` and turned as
    /// `turn` says; `None` once one of them misses that object or cannot
    /// take the same branch.
    fn follow(self, scene: &Scene, object: usize, turn: &Turn) -> Option<Beside> {
        let mut rays = self.rays;
        for (o, d) in &mut rays {
            let hit = scene.intersect_object(object, *o, *d, f64::INFINITY)?;
            let facing = facing(hit.normal, *d);
            let out = match turn {
                Turn::Reflect { normal, half } => {
                    let h = rotate_like(*normal, *half, facing);
                    let l = *d - h * (2.0 * d.dot(h));
                    (l.dot(facing) > 0.0).then_some(l.normalize())?
                }
                Turn::Mirror => (*d - facing * (2.0 * d.dot(facing))).normalize(),
                Turn::Refract { ior } => crate::scene::refract(*d, hit.normal, *ior)?,
            };
            *o = hit.point + out * 1e-6;
            *d = out;
        }
        Some(Beside { rays })
    }
}

/// Longest edge, in monitor pixels, of a stratum's image that is spread:
/// beyond it the chain is too far from linear over one stratum (grazing
/// glass, silhouettes), and the sample's light falls on its own pixel.
const MAX_SPREAD_PX: f64 = 24.0;

/// Times a mirror or glass pixel is traced again with four times the
/// strata where a stratum's image could not be spread.
const MAX_REFINEMENTS: u32 = 2;

/// Footprint entries one camera pixel's spread may write (before they merge
/// per monitor pixel): the spread is coarser where a pixel has many
/// samples, so fine monitors do not multiply the footprints' memory.
const SPREAD_POINTS_PER_PIXEL: f64 = 4096.0;

/// How many times its samples a floor pixel takes whose light is mostly a
/// caustic (16 halves its noise again, for about three times the quick
/// transport's precompute).
const CAUSTIC_SAMPLES_FACTOR: u32 = 4;

/// Mixed into the seed for the pilot samples that decide whether a floor
/// pixel is a caustic's (a stream of its own).
const PILOT_STREAM: u64 = 0x9e37_79b9_7f4a_7c15;

/// Next-event estimates to every cell made per pixel for the diffuse points
/// its samples reach through metal or glass.
const DEFERRED_ESTIMATES: usize = 8;

/// The most sub-pixel samples a refined pixel takes.
const MAX_REFINED_SAMPLES: u32 = 1024;

/// The last scattering vertex when it was rough metal: where it was, its
/// lobe's density for the direction taken, and its next-event ratio, so a
/// monitor hit can be weighted against the next-event estimate.
#[derive(Clone, Copy)]
struct LobeVertex {
    point: DVec3,
    pdf: f64,
    ratio: f64,
}

struct Tracer<'a> {
    scene: &'a Scene,
    sides: &'a [SideData],
    opts: &'a TransportOptions,
    /// Bounding spheres of the metal and glass objects.
    specular_bounds: Vec<crate::scene::SpecularBound>,
}

struct PixelAccum {
    cells: Vec<DVec3>,
    sparse: Vec<Vec<(u32, DVec3)>>,
    stats: Stats,
    /// Samples whose stratum's image could not be spread.
    diverged: u32,
    /// Diffuse points reached through metal or glass whose next-event
    /// estimate waits for the pixel's end: (point, normal, weight).
    deferred: Vec<(DVec3, DVec3, DVec3)>,
    /// Most points per axis a footprint's spread takes, so one pixel's
    /// footprint stays within [`SPREAD_POINTS_PER_PIXEL`] entries.
    spread_cap: usize,
}

fn lum(v: DVec3) -> f64 {
    0.2126 * v.x + 0.7152 * v.y + 0.0722 * v.z
}

impl Tracer<'_> {
    /// Nearest monitor hit in front of `t_max`: (side index, t, px, py).
    fn monitor_hit(&self, o: DVec3, d: DVec3, t_max: f64) -> Option<(usize, f64, f64, f64)> {
        let mut best = None;
        let mut limit = t_max;
        for (i, s) in self.sides.iter().enumerate() {
            if let Some((t, px, py)) = s.monitor.intersect(o, d) {
                if t < limit {
                    limit = t;
                    best = Some((i, t, px, py));
                }
            }
        }
        best
    }

    #[allow(clippy::too_many_arguments)]
    fn next_event(
        &self,
        x: DVec3,
        n: DVec3,
        weight: DVec3,
        q: f64,
        rng: &mut Rng,
        acc: &mut PixelAccum,
        stats: bool,
    ) {
        let origin = x + n * 1e-7;
        for s in self.sides {
            let m = &s.monitor;
            let nm = s.normal;
            let area_px = m.pixel_area();
            let n_cells = s.cells.n_cells();
            // Every cell once, or (thinned) `q n` cells drawn at random,
            // each standing for n / (q n) cells: unbiased either way.
            let (count, scale) = if q >= 1.0 {
                (n_cells, 1.0)
            } else {
                let m = ((q * n_cells as f64).round() as usize).max(1);
                (m, n_cells as f64 / m as f64)
            };
            for k in 0..count {
                let c = if q >= 1.0 {
                    k
                } else {
                    rng.below(n_cells as u64) as usize
                };
                {
                    let (y, (cw, ch)) = s.jittered_point(c, rng);
                    let d = y - x;
                    let r2 = d.length_squared();
                    let dn = d / r2.sqrt();
                    let cos_x = n.dot(dn);
                    let cos_m = -nm.dot(dn);
                    if cos_x <= 0.0 || cos_m <= 0.0 {
                        continue;
                    }
                    let g = cos_x * cos_m / r2 * cw * ch * area_px * scale;
                    if stats {
                        acc.stats.nee_unoccluded += lum(weight) * g;
                    }
                    if self.scene.occluded(origin, y) {
                        continue;
                    }
                    if stats {
                        acc.stats.nee_visible += lum(weight) * g;
                    }
                    acc.cells[s.cell_offset + c] += weight * g;
                }
            }
        }
    }

    /// Next-event estimation from a rough metal vertex at `x` (seen from
    /// `v`) to a jittered point in every cell of every monitor, weighted
    /// against the lobe's own sampling of that direction (balance
    /// heuristic, with `ratio` estimates per lobe sample). The light goes
    /// into the cells: a rough lobe is smooth across one.
    #[allow(clippy::too_many_arguments)]
    fn metal_next_event(
        &self,
        x: DVec3,
        v: DVec3,
        normal: DVec3,
        (f0, alpha): ([f64; 3], f64),
        weight: DVec3,
        ratio: f64,
        rng: &mut Rng,
        acc: &mut PixelAccum,
        stats: bool,
    ) {
        let facing = if normal.dot(v) >= 0.0 {
            normal
        } else {
            -normal
        };
        let origin = x + facing * 1e-7;
        for s in self.sides {
            let m = &s.monitor;
            let area_px = m.pixel_area();
            for c in 0..s.cells.n_cells() {
                let (y, (cw, ch)) = s.jittered_point(c, rng);
                let d = y - x;
                let r2 = d.length_squared();
                let dn = d / r2.sqrt();
                let cos_m = -s.normal.dot(dn);
                if cos_m <= 0.0 {
                    continue;
                }
                let Some((f_cos, pdf_lobe)) = eval_metal(v, dn, normal, f0, alpha) else {
                    continue;
                };
                let pdf_nee = r2 / (cos_m * cw * ch * area_px);
                if self.scene.occluded(origin, y) {
                    continue;
                }
                let w = weight * f_cos / (pdf_lobe + ratio * pdf_nee);
                if stats {
                    acc.stats.caustic += lum(w);
                }
                acc.cells[s.cell_offset + c] += w;
            }
        }
    }

    /// The share of a lobe sample that reached monitor `s` at `(px, py)`
    /// from the rough metal vertex `lv`, against that vertex's next-event
    /// estimate of the same point (balance heuristic).
    fn lobe_share(&self, s: &SideData, lv: &LobeVertex, px: f64, py: f64) -> f64 {
        let y = s.monitor.point_at(px, py);
        let d = y - lv.point;
        let r2 = d.length_squared();
        let cos_m = -s.normal.dot(d / r2.sqrt());
        if cos_m <= 0.0 {
            return 1.0;
        }
        let (mx, my) = (
            (px as u32).min(s.monitor.px_w - 1),
            (py as u32).min(s.monitor.px_h - 1),
        );
        let r = s.cells.cell_rect(s.cells.cell_of(mx, my));
        let area = f64::from(r.x1 - r.x0) * f64::from(r.y1 - r.y0) * s.monitor.pixel_area();
        let pdf_nee = r2 / (cos_m * area);
        lv.pdf / (lv.pdf + lv.ratio * pdf_nee)
    }

    /// The cones from `x` that hold the specular objects' bounding spheres
    /// (those `x` is outside of and that rise above its horizon `n`).
    fn specular_cones(&self, x: DVec3, n: DVec3) -> Vec<Cone> {
        let mut cones: Vec<Cone> = self
            .specular_bounds
            .iter()
            .filter_map(|b| {
                let d = b.center - x;
                let dist = d.length();
                if dist <= b.radius * (1.0 + 1e-9) {
                    return None;
                }
                let axis = d / dist;
                let sin_max = b.radius / dist;
                let cos_max = (1.0 - sin_max * sin_max).max(0.0).sqrt();
                // Entirely below the horizon: nothing to find there.
                if axis.dot(n) < -sin_max {
                    return None;
                }
                let rays = if b.rough {
                    self.opts.caustic_rays.div_ceil(8)
                } else {
                    self.opts.caustic_rays
                };
                (rays > 0).then_some(Cone {
                    axis,
                    cos_max,
                    rays,
                })
            })
            .collect();
        // Where cones overlap the first claims the directions: the ones
        // with the most rays go first, so a mirror seen past a rough box is
        // found by the mirror's grid, not by the box's few rays.
        cones.sort_by_key(|c| std::cmp::Reverse(c.rays));
        cones
    }

    /// A path reaching monitor `si` at `(px, py)` with throughput `beta`:
    /// into the footprint (camera chains) or the cells (caustics), spread
    /// over its stratum's image where the rays beside give one, weighted
    /// against the next-event estimate after a rough metal vertex.
    #[allow(clippy::too_many_arguments)]
    fn deposit(
        &self,
        si: usize,
        (px, py): (f64, f64),
        mut beta: DVec3,
        state: PathState,
        lobe: Option<&LobeVertex>,
        beside: Option<Beside>,
        acc: &mut PixelAccum,
    ) {
        let s = &self.sides[si];
        let (mx, my) = (
            (px as u32).min(s.monitor.px_w - 1),
            (py as u32).min(s.monitor.px_h - 1),
        );
        if let Some(lv) = lobe {
            beta *= self.lobe_share(s, lv, px, py);
        }
        let image = beside.and_then(|b| stratum_image(s, &b, px, py));
        if beside.is_some() && image.is_none() && !state.had_diffuse {
            acc.diverged += 1;
        }
        if !state.had_diffuse {
            match image {
                Some(edges) => spread(s, si, (px, py), edges, beta, acc, false),
                None => acc.sparse[si].push((my * s.monitor.px_w + mx, beta)),
            }
        } else if state.specular_since_diffuse {
            match image {
                Some(edges) => spread(s, si, (px, py), edges, beta, acc, true),
                None => acc.cells[s.cell_offset + s.cells.cell_of(mx, my)] += beta,
            }
            if state.stats {
                acc.stats.caustic += lum(beta);
                acc.stats.caustic_hits += 1;
            }
        }
        // Diffuse-then-monitor light is counted by next-event estimation.
    }

    #[allow(clippy::too_many_arguments)]
    fn trace(
        &self,
        mut o: DVec3,
        mut d: DVec3,
        mut beta: DVec3,
        mut depth: u32,
        mut state: PathState,
        nee_q_first: f64,
        metal_nee: MetalNee,
        mut beside: Option<Beside>,
        mut lobe: Option<LobeVertex>,
        rng: &mut Rng,
        acc: &mut PixelAccum,
    ) {
        loop {
            if depth > self.opts.max_depth || beta.max_element() <= 0.0 {
                return;
            }
            let hit = self.scene.intersect(o, d, f64::INFINITY);
            let t_scene = hit.map_or(f64::INFINITY, |h| h.t);
            if let Some((si, _, px, py)) = self.monitor_hit(o, d, t_scene) {
                self.deposit(si, (px, py), beta, state, lobe.as_ref(), beside, acc);
                return;
            }
            let Some(hit) = hit else { return };
            // The lobe's share applies to the segment right after it only.
            lobe = None;
            match self.scene.surface(&hit) {
                Surface::Diffuse(albedo) => {
                    self.scatter_diffuse(
                        &hit,
                        albedo,
                        d,
                        beta,
                        depth,
                        state,
                        nee_q_first,
                        rng,
                        acc,
                    );
                    return;
                }
                Surface::Metal { f0, roughness } => {
                    self.scatter_metal(
                        &hit,
                        d,
                        (f0, roughness),
                        beta,
                        (depth, state),
                        nee_q_first,
                        metal_nee,
                        beside,
                        rng,
                        acc,
                    );
                    return;
                }
                Surface::Glass { ior, tint } => {
                    let follow = |b: Option<Beside>, turn: Turn| {
                        b.zip(hit.object)
                            .and_then(|(b, object)| b.follow(self.scene, object, &turn))
                    };
                    let sc = if state.splits < GLASS_SPLITS {
                        state.splits += 1;
                        let [reflected, refracted] = split_glass(d, hit.normal, ior, tint);
                        let branch = PathState {
                            specular_since_diffuse: state.had_diffuse,
                            ..state
                        };
                        self.trace(
                            hit.point + reflected.dir * 1e-6,
                            reflected.dir,
                            beta * reflected.weight,
                            depth + 1,
                            branch,
                            nee_q_first,
                            MetalNee::EVERY,
                            follow(beside, Turn::Mirror),
                            None,
                            rng,
                            acc,
                        );
                        beside = follow(beside, Turn::Refract { ior });
                        refracted
                    } else {
                        let sc = sample_glass(d, hit.normal, ior, tint, rng);
                        let reflected = (sc.dir.dot(hit.normal) > 0.0) != (d.dot(hit.normal) > 0.0);
                        let turn = if reflected {
                            Turn::Mirror
                        } else {
                            Turn::Refract { ior }
                        };
                        beside = follow(beside, turn);
                        sc
                    };
                    beta *= sc.weight;
                    d = sc.dir;
                }
            }
            state.specular_since_diffuse = state.had_diffuse;
            o = hit.point + d * 1e-6;
            depth += 1;
        }
    }

    /// A metal vertex: for rough metal the next-event estimate into the
    /// cells, then the lobe's samples onwards. Where the camera sees the
    /// metal the lobe is split into `MIRROR_LOBE_SPLIT^2` stratified
    /// samples (each with its share of `beta`, its own rays beside, and the
    /// next-event estimates after it thinned to match), so a near-mirror's
    /// blur is covered evenly and a rough lobe finds what it reflects.
    #[allow(clippy::too_many_arguments)]
    fn scatter_metal(
        &self,
        hit: &crate::scene::Hit,
        d: DVec3,
        (f0, alpha): ([f64; 3], f64),
        beta: DVec3,
        (depth, state): (u32, PathState),
        nee_q_first: f64,
        metal_nee: MetalNee,
        beside: Option<Beside>,
        rng: &mut Rng,
        acc: &mut PixelAccum,
    ) {
        let rough = alpha >= crate::scene::MIRROR_ROUGHNESS;
        let nee = if depth == 0 {
            metal_nee
        } else {
            MetalNee::EVERY
        };
        if rough && nee.active {
            self.metal_next_event(
                hit.point,
                -d,
                hit.normal,
                (f0, alpha),
                beta,
                nee.ratio,
                rng,
                acc,
                state.stats && state.had_diffuse,
            );
        }
        let k = if depth == 0 { MIRROR_LOBE_SPLIT } else { 1 };
        let facing = facing(hit.normal, d);
        let branch = PathState {
            specular_since_diffuse: state.had_diffuse,
            ..state
        };
        let share = 1.0 / f64::from(k * k);
        for j in 0..k * k {
            let u1 = (f64::from(j % k) + rng.uniform()) / f64::from(k);
            let u2 = (f64::from(j / k) + rng.uniform()) / f64::from(k);
            let Some(sc) = sample_metal_at(d, hit.normal, f0, alpha, u1, u2) else {
                continue;
            };
            let (next_beside, lobe) = if rough {
                let lobe =
                    eval_metal(-d, sc.dir, hit.normal, f0, alpha).map(|(_, pdf)| LobeVertex {
                        point: hit.point,
                        pdf,
                        ratio: nee.ratio,
                    });
                (None, lobe)
            } else {
                let turn = Turn::Reflect {
                    normal: facing,
                    half: (sc.dir - d).normalize(),
                };
                let next = beside
                    .zip(hit.object)
                    .and_then(|(b, object)| b.follow(self.scene, object, &turn));
                (next, None)
            };
            self.trace(
                hit.point + sc.dir * 1e-6,
                sc.dir,
                beta * sc.weight * share,
                depth + 1,
                branch,
                nee_q_first * share,
                MetalNee::EVERY,
                next_beside,
                lobe,
                rng,
                acc,
            );
        }
    }

    /// A diffuse vertex: next-event estimation to the cells, then indirect
    /// rays. At the first diffuse vertex the indirect light is split by
    /// direction: the cones holding the specular objects are sampled on
    /// their own (`caustic_samples` rays each, uniform in the cone), the
    /// rest of the hemisphere by cosine-weighted rays that skip those
    /// cones, so the caustics (light off a mirror or through glass) are
    /// found by aim, not by chance.
    #[allow(clippy::too_many_arguments)]
    fn scatter_diffuse(
        &self,
        hit: &crate::scene::Hit,
        albedo: [f64; 3],
        d: DVec3,
        beta: DVec3,
        depth: u32,
        state: PathState,
        nee_q_first: f64,
        rng: &mut Rng,
        acc: &mut PixelAccum,
    ) {
        let n = facing(hit.normal, d);
        // A point the camera sees directly is estimated in full even in a
        // pixel of many samples (a silhouette's): only points seen through
        // metal or glass share one pixel's budget.
        let nee_q_first = if depth == 0 { 1.0 } else { nee_q_first };
        let first = !state.had_diffuse;
        let stats = first && depth == 0;
        let q = if first {
            nee_q_first
        } else {
            // Deeper diffuse vertices carry little light: thin
            // their next-event estimation to ~2 cells per side.
            (2.0 / self.sides[0].cells.n_cells() as f64).min(1.0)
        };
        let brdf = beta * lambert_brdf(albedo);
        if first && q < 1.0 {
            // Many of one pixel's samples reach diffuse points through
            // metal or glass: their estimates are made together at the
            // pixel's end, on a few of them drawn in proportion to their
            // weight, each to every cell.
            acc.deferred.push((hit.point, n, brdf));
        } else {
            self.next_event(hit.point, n, brdf, q, rng, acc, stats);
        }
        let next = PathState {
            had_diffuse: true,
            specular_since_diffuse: false,
            stats: stats || (state.stats && !first),
            splits: state.splits,
        };
        let origin = hit.point + n * 1e-7;
        let cones = if first {
            self.specular_cones(hit.point, n)
        } else {
            Vec::new()
        };
        // Thinned like the next-event estimate where many samples of one
        // pixel reach here through metal or glass.
        let (n_bounce, boost) = if first {
            thin(f64::from(self.opts.bounce_samples) * nee_q_first, rng)
        } else {
            (1, 1.0)
        };
        let b = beta * DVec3::from_array(albedo) * (boost / f64::from(n_bounce.max(1)));
        for _ in 0..n_bounce {
            let nd = cosine_sample(n, rng);
            if cones.iter().any(|c| c.contains(nd)) {
                continue;
            }
            self.trace(
                origin,
                nd,
                b,
                depth + 1,
                next,
                nee_q_first,
                MetalNee::EVERY,
                None,
                None,
                rng,
                acc,
            );
        }
        self.aim_at_specular_objects(
            &cones,
            origin,
            n,
            brdf,
            (depth, next),
            nee_q_first,
            rng,
            acc,
        );
    }

    /// The rays aimed from diffuse point `origin` (normal `n`) into each
    /// of `cones` (see [`Tracer::scatter_diffuse`]).
    #[allow(clippy::too_many_arguments)]
    fn aim_at_specular_objects(
        &self,
        cones: &[Cone],
        origin: DVec3,
        n: DVec3,
        brdf: DVec3,
        (depth, next): (u32, PathState),
        nee_q_first: f64,
        rng: &mut Rng,
        acc: &mut PixelAccum,
    ) {
        for (k, cone) in cones.iter().enumerate() {
            // Thinned like the next-event estimate where a pixel's many
            // specular samples reach this vertex. From four rays on, a
            // g x g grid of equal solid angles, each sampled at its centre
            // with the rays beside that spread its light over the cells its
            // image covers (a lens's focus is then not found by a lucky ray
            // or two); fewer go at random.
            let (m, boost) = thin(f64::from(cone.rays) * nee_q_first, rng);
            let g = if m >= 4 {
                f64::from(m).sqrt().round() as u32
            } else {
                0
            };
            let rays = if g > 0 { g * g } else { m };
            let step = if g > 0 { 1.0 / f64::from(g) } else { 0.0 };
            let scale = cone.solid_angle() * boost / f64::from(rays.max(1));
            for j in 0..rays {
                let (u, v) = if g > 0 {
                    (
                        (f64::from(j % g) + 0.5) * step,
                        (f64::from(j / g) + 0.5) * step,
                    )
                } else {
                    (rng.uniform(), rng.uniform())
                };
                let nd = cone.sample(u, v);
                let cos = nd.dot(n);
                if cos <= 0.0 || cones[..k].iter().any(|c| c.contains(nd)) {
                    continue;
                }
                let beside = (g > 0).then(|| Beside {
                    rays: [
                        (origin, cone.sample(u + step, v)),
                        (origin, cone.sample(u, v + step)),
                        (origin, cone.sample(u + step, v + step)),
                    ],
                });
                self.trace(
                    origin,
                    nd,
                    brdf * (cos * scale),
                    depth + 1,
                    next,
                    nee_q_first,
                    MetalNee::EVERY,
                    beside,
                    None,
                    rng,
                    acc,
                );
            }
        }
    }
}

/// `want` rays as a whole number: `ceil(want)` rays sharing the weight
/// from one on, else one ray with probability `want` and its weight raised
/// by `1 / want` (unbiased either way); with the weight factor.
fn thin(want: f64, rng: &mut Rng) -> (u32, f64) {
    if want >= 1.0 {
        (want.ceil() as u32, 1.0)
    } else if want > 0.0 && rng.uniform() < want {
        (1, 1.0 / want)
    } else {
        (0, 1.0)
    }
}

/// Directions within `acos(cos_max)` of `axis`.
#[derive(Clone, Copy)]
struct Cone {
    axis: DVec3,
    cos_max: f64,
    /// Rays aimed into it.
    rays: u32,
}

impl Cone {
    fn contains(&self, dir: DVec3) -> bool {
        dir.dot(self.axis) >= self.cos_max
    }

    fn solid_angle(&self) -> f64 {
        std::f64::consts::TAU * (1.0 - self.cos_max)
    }

    /// The direction at `(u, v)` in `[0, 1)^2`, uniform over the cone:
    /// the square mapped onto the disk by Shirley and Chiu's concentric map
    /// (equal areas, compact strata), the disk's `r^2` onto `cos`.
    fn sample(&self, u: f64, v: f64) -> DVec3 {
        let (a, b) = (2.0 * u - 1.0, 2.0 * v - 1.0);
        let (r, phi) = if a == 0.0 && b == 0.0 {
            (0.0, 0.0)
        } else if a.abs() > b.abs() {
            (a, std::f64::consts::FRAC_PI_4 * (b / a))
        } else {
            (
                b,
                std::f64::consts::FRAC_PI_2 - std::f64::consts::FRAC_PI_4 * (a / b),
            )
        };
        let cos = 1.0 - r * r * (1.0 - self.cos_max);
        let sin = (1.0 - cos * cos).max(0.0).sqrt();
        let phi = if r < 0.0 {
            phi + std::f64::consts::PI
        } else {
            phi
        };
        let (t, b) = crate::scene::basis(self.axis);
        (t * (sin * phi.cos()) + b * (sin * phi.sin()) + self.axis * cos).normalize()
    }
}

impl Transport {
    /// Precomputes the transport of `scene` seen by `cube`'s camera to every
    /// monitor of `cube`. Parallel over camera rows (rayon); the result
    /// depends on `opts.seed` only, not on the number of threads.
    pub fn precompute(
        scene: &Scene,
        cube: &Hemicube,
        opts: &TransportOptions,
    ) -> Result<Transport> {
        scene.validate()?;
        cube.validate()?;
        check_options(opts)?;
        let start = Instant::now();
        let (width, height) = (cube.camera.width as usize, cube.camera.height as usize);
        let mut sides = Vec::new();
        let mut total_cells = 0;
        for s in &cube.sides {
            let cells = CellGrid::new(opts.cells[0], opts.cells[1], s.monitor.px_w, s.monitor.px_h);
            let n = cells.n_cells();
            sides.push(SideData {
                side: s.side,
                monitor: s.monitor.clone(),
                normal: s.monitor.normal(),
                cells,
                cell_offset: total_cells,
                offsets: Vec::new(),
                entries: Vec::new(),
                diffuse_row: Vec::new(),
                block: Vec::new(),
                zeros: vec![[0.0; 3]; n],
            });
            total_cells += n;
        }
        let bytes = width * height * total_cells * 12;
        tracing::info!(
            width,
            height,
            sides = sides.len(),
            total_cells,
            diffuse_mib = bytes / (1 << 20),
            "precomputing light transport"
        );
        let mut diffuse = vec![[0f32; 3]; width * height * total_cells];
        let tracer = Tracer {
            scene,
            sides: &sides,
            opts,
            specular_bounds: scene.specular_bounds(),
        };
        let bar = if opts.progress {
            indicatif::ProgressBar::new(height as u64)
        } else {
            indicatif::ProgressBar::hidden()
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "transport {bar:40} {pos}/{len} rows, {elapsed} elapsed, eta {eta}",
            )
            .expect("static template"),
        );
        let rows: Vec<RowOut> = diffuse
            .par_chunks_mut(width * total_cells)
            .enumerate()
            .map(|(row, chunk)| {
                let out = tracer.trace_row(row, width, cube, chunk);
                bar.inc(1);
                out
            })
            .collect();
        bar.finish_and_clear();
        let mut materials = Vec::with_capacity(width * height);
        for s in &mut sides {
            s.offsets.push(0);
        }
        for row in rows {
            materials.extend(row.materials);
            for (si, per_pixel) in row.sparse.into_iter().enumerate() {
                let s = &mut sides[si];
                for entries in per_pixel {
                    s.entries.extend(entries);
                    s.offsets.push(s.entries.len() as u32);
                }
            }
        }
        // Keep only the pixels that receive diffuse light from each side.
        for s in &mut sides {
            let n = s.cells.n_cells();
            let mut n_rows = 0u32;
            s.diffuse_row = (0..width * height)
                .map(|p| {
                    let w = &diffuse[p * total_cells + s.cell_offset..][..n];
                    if w.iter().any(|c| c.iter().any(|&v| v != 0.0)) {
                        s.block.extend_from_slice(w);
                        n_rows += 1;
                        n_rows - 1
                    } else {
                        u32::MAX
                    }
                })
                .collect();
        }
        drop(diffuse);
        let t = Transport {
            cube: cube.clone(),
            width,
            height,
            sides,
            materials,
            precompute_seconds: start.elapsed().as_secs_f64(),
        };
        tracing::info!(
            seconds = t.precompute_seconds,
            mib = t.memory_bytes() / (1 << 20),
            sparse_entries = t.sides.iter().map(|s| s.entries.len()).sum::<usize>(),
            "transport ready"
        );
        Ok(t)
    }
}

struct RowOut {
    materials: Vec<Material>,
    /// Per side, per pixel of the row, the merged footprint.
    sparse: Vec<Vec<Vec<FootprintEntry>>>,
}

impl Tracer<'_> {
    fn trace_row(
        &self,
        row: usize,
        width: usize,
        cube: &Hemicube,
        chunk: &mut [[f32; 3]],
    ) -> RowOut {
        let total = chunk.len() / width;
        let mut acc = PixelAccum {
            cells: vec![DVec3::ZERO; total],
            sparse: vec![Vec::new(); self.sides.len()],
            stats: Stats::default(),
            diverged: 0,
            deferred: Vec::new(),
            spread_cap: 16,
        };
        let mut out = RowOut {
            materials: Vec::with_capacity(width),
            sparse: vec![Vec::with_capacity(width); self.sides.len()],
        };
        for x in 0..width {
            let pixel = (row * width + x) as u64;
            let mut rng = Rng::for_item(self.opts.seed, pixel);
            let mut pilot_rng = Rng::for_item(self.opts.seed ^ PILOT_STREAM, pixel);
            let material = self.trace_pixel(x, row, cube, (&mut rng, &mut pilot_rng), &mut acc);
            let dst = &mut chunk[x * total..(x + 1) * total];
            for (w, c) in dst.iter_mut().zip(&acc.cells) {
                *w = [c.x as f32, c.y as f32, c.z as f32];
            }
            for (si, list) in acc.sparse.iter_mut().enumerate() {
                out.sparse[si].push(merged_footprint(list));
            }
            out.materials.push(material);
        }
        out
    }

    /// What the camera ray through `(px, py)` meets first: the monitor it
    /// sees directly, else the scene's hit (an object, the floor or
    /// nothing), and a key that tells these apart.
    fn first_seen(
        &self,
        cube: &Hemicube,
        px: f64,
        py: f64,
    ) -> (Option<usize>, Option<crate::scene::Hit>, i64) {
        let (o, d) = cube.camera.ray(px, py);
        let hit = self.scene.intersect(o, d, f64::INFINITY);
        let t = hit.map_or(f64::INFINITY, |h| h.t);
        let monitor = self.monitor_hit(o, d, t).map(|(side, ..)| side);
        let key = match (monitor, hit) {
            (Some(side), _) => -2 - side as i64,
            (None, Some(h)) => h.object.map_or(-1, |i| i as i64),
            (None, None) => i64::MIN,
        };
        (monitor, hit, key)
    }

    /// Traces camera pixel `(x, row)` into `acc` (cleared first) and
    /// returns its material.
    fn trace_pixel(
        &self,
        x: usize,
        row: usize,
        cube: &Hemicube,
        (rng, pilot_rng): (&mut Rng, &mut Rng),
        acc: &mut PixelAccum,
    ) -> Material {
        // The centre ray decides the sample budget and the material.
        let (monitor, hit, centre) = self.first_seen(cube, x as f64 + 0.5, row as f64 + 0.5);
        let direct_monitor = monitor.is_some();
        let surface = hit
            .filter(|_| !direct_monitor)
            .map(|h| self.scene.surface(&h));
        // A pixel whose corners see something else than its centre (a
        // silhouette, a monitor's edge) is sampled like a specular one:
        // what share of it each side covers is the estimate's largest
        // noise there.
        let edge = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)]
            .iter()
            .any(|&(dx, dy)| self.first_seen(cube, x as f64 + dx, row as f64 + dy).2 != centre);
        let specular =
            edge || matches!(surface, Some(Surface::Metal { .. } | Surface::Glass { .. }));
        let rough_metal = matches!(surface, Some(Surface::Metal { roughness, .. })
            if roughness >= crate::scene::MIRROR_ROUGHNESS);
        let mut n = if specular {
            self.opts.specular_samples
        } else {
            self.opts.samples
        };
        // A caustic changes fast across a pixel: where one is much of a
        // floor pixel's light, its few samples of the floor are the noise,
        // and it takes `CAUSTIC_SAMPLES_FACTOR` times the samples. Whether
        // it is one is decided by a one-sample pilot on its own random
        // stream, then dropped, so the decision does not lean on the
        // estimate that is kept.
        if !specular {
            self.sample_pixel(x, row, cube, 1, false, rough_metal, pilot_rng, acc);
            let caustic =
                material_of(direct_monitor, surface.as_ref(), &acc.stats) == Material::Caustic;
            if caustic {
                n *= CAUSTIC_SAMPLES_FACTOR;
            }
        }
        // Where a stratum's image through glass or off a mirror is too large
        // or too bent to spread, the pixel is traced again with four times
        // the strata, up to twice (the images depend on the geometry, not on
        // the noise).
        for refinement in 0..=MAX_REFINEMENTS {
            self.sample_pixel(x, row, cube, n, specular, rough_metal, rng, acc);
            if !specular || acc.diverged == 0 || refinement == MAX_REFINEMENTS {
                break;
            }
            n = (n * 4).min(MAX_REFINED_SAMPLES);
        }
        material_of(direct_monitor, surface.as_ref(), &acc.stats)
    }

    /// `n` sub-pixel samples of camera pixel `(x, row)`.
    #[allow(clippy::too_many_arguments)]
    fn sample_pixel(
        &self,
        x: usize,
        row: usize,
        cube: &Hemicube,
        n: u32,
        specular: bool,
        rough_metal: bool,
        rng: &mut Rng,
        acc: &mut PixelAccum,
    ) {
        acc.cells.iter_mut().for_each(|c| *c = DVec3::ZERO);
        acc.sparse.iter_mut().for_each(Vec::clear);
        acc.stats = Stats::default();
        acc.diverged = 0;
        acc.deferred.clear();
        let nee_q_first = (self.opts.samples as f64 / n as f64).min(1.0);
        // A rough metal pixel's next-event estimates are smooth in the
        // sub-pixel position: `samples` of them serve its `n` lobe samples.
        let m_nee = if rough_metal {
            self.opts.samples.min(n)
        } else {
            n
        };
        let k = (n as f64).sqrt().floor() as u32;
        let step = 1.0 / k as f64;
        let (x, y) = (x as f64, row as f64);
        let chains = f64::from(n) * f64::from(MIRROR_LOBE_SPLIT * MIRROR_LOBE_SPLIT);
        acc.spread_cap = ((SPREAD_POINTS_PER_PIXEL / chains).sqrt() as usize).clamp(1, 16);
        for i in 0..n {
            // A mirror or glass pixel's strata are sampled at their
            // centres, with the rays beside (one stratum over) that
            // spread each sample over its stratum's image: together the
            // images tile the pixel's footprint.
            let stratified = i < k * k;
            let (jx, jy) = if stratified && specular {
                (((i % k) as f64 + 0.5) * step, ((i / k) as f64 + 0.5) * step)
            } else if stratified {
                (
                    ((i % k) as f64 + rng.uniform()) * step,
                    ((i / k) as f64 + rng.uniform()) * step,
                )
            } else {
                (rng.uniform(), rng.uniform())
            };
            let (o, d) = cube.camera.ray(x + jx, y + jy);
            let beside = (stratified && specular).then(|| Beside {
                rays: [
                    cube.camera.ray(x + jx + step, y + jy),
                    cube.camera.ray(x + jx, y + jy + step),
                    cube.camera.ray(x + jx + step, y + jy + step),
                ],
            });
            // Every (n / m)-th sample, so the estimates spread over the
            // pixel's strata instead of crowding into its first rows.
            let metal_nee = MetalNee {
                ratio: m_nee as f64 / n as f64,
                active: (i + 1) * m_nee / n > i * m_nee / n,
            };
            self.trace(
                o,
                d,
                DVec3::splat(1.0 / n as f64),
                0,
                PathState::CAMERA,
                nee_q_first,
                metal_nee,
                beside,
                None,
                rng,
                acc,
            );
        }
        self.deferred_next_events(rng, acc);
    }

    /// The deferred next-event estimates of one pixel: `DEFERRED_ESTIMATES`
    /// of its points drawn by systematic resampling in proportion to their
    /// weight's luminance, each estimating every cell with the weight that
    /// keeps the sum unbiased (`w_i L / (m L_i)`, `L` the total).
    fn deferred_next_events(&self, rng: &mut Rng, acc: &mut PixelAccum) {
        let points = std::mem::take(&mut acc.deferred);
        let total: f64 = points.iter().map(|p| lum(p.2)).sum();
        if points.is_empty() || total <= 0.0 {
            acc.deferred = points;
            return;
        }
        let m = DEFERRED_ESTIMATES.min(points.len());
        let step = total / m as f64;
        let mut next = step * rng.uniform();
        let mut run = 0.0;
        for &(x, n, w) in &points {
            let l = lum(w);
            run += l;
            while next < run && l > 0.0 {
                self.next_event(x, n, w * (step / l), 1.0, rng, acc, false);
                next += step;
            }
        }
        acc.deferred = points;
    }
}

impl SideData {
    /// A uniformly jittered point of cell `c` on this monitor, and the
    /// cell's width and height in monitor pixels.
    fn jittered_point(&self, c: usize, rng: &mut Rng) -> (DVec3, (f64, f64)) {
        let (cx, cy) = (c % self.cells.ncx, c / self.cells.ncx);
        let (y0, y1) = (
            f64::from(self.cells.y_edges[cy]),
            f64::from(self.cells.y_edges[cy + 1]),
        );
        let (x0, x1) = (
            f64::from(self.cells.x_edges[cx]),
            f64::from(self.cells.x_edges[cx + 1]),
        );
        let px = x0 + (x1 - x0) * rng.uniform();
        let py = y0 + (y1 - y0) * rng.uniform();
        (self.monitor.point_at(px, py), (x1 - x0, y1 - y0))
    }

    fn diffuse_weights(&self, p: usize) -> &[[f32; 3]] {
        let n = self.cells.n_cells();
        match self.diffuse_row[p] {
            u32::MAX => &self.zeros,
            r => &self.block[r as usize * n..(r as usize + 1) * n],
        }
    }
}

/// Per-channel dot product of interleaved RGB weights and cell means, in
/// twelve lanes so the compiler can vectorise it.
fn dot3(w: &[f32], m: &[f32]) -> [f32; 3] {
    let mut acc = [0f32; 12];
    let (wc, mc) = (w.chunks_exact(12), m.chunks_exact(12));
    let (wr, mr) = (wc.remainder(), mc.remainder());
    for (a, b) in wc.zip(mc) {
        for i in 0..12 {
            acc[i] += a[i] * b[i];
        }
    }
    let mut out = [
        acc[0] + acc[3] + acc[6] + acc[9],
        acc[1] + acc[4] + acc[7] + acc[10],
        acc[2] + acc[5] + acc[8] + acc[11],
    ];
    for (i, (a, b)) in wr.iter().zip(mr).enumerate() {
        out[i % 3] += a * b;
    }
    out
}

/// The image on monitor `s` of the stratum whose centre's ray landed at
/// `(px, py)`: its two edges in monitor pixels, from where the rays beside
/// land. `None` when one of them misses the monitor, the image is too large
/// ([`MAX_SPREAD_PX`]) or the diagonal ray lands more than a quarter of an
/// edge (and half a pixel) away from where a parallelogram puts it.
fn stratum_image(s: &SideData, b: &Beside, px: f64, py: f64) -> Option<([f64; 2], [f64; 2])> {
    let edge = |(o, d): (DVec3, DVec3)| {
        let (_, qx, qy) = s.monitor.intersect(o, d)?;
        let e = [qx - px, qy - py];
        (e[0].hypot(e[1]) <= MAX_SPREAD_PX).then_some(e)
    };
    let (e1, e2, diagonal) = (edge(b.rays[0])?, edge(b.rays[1])?, edge(b.rays[2])?);
    let off = (diagonal[0] - e1[0] - e2[0]).hypot(diagonal[1] - e1[1] - e2[1]);
    let longest = e1[0].hypot(e1[1]).max(e2[0].hypot(e2[1]));
    (off <= 0.25 * longest + 0.5).then_some((e1, e2))
}

/// Spreads `weight` evenly over the parallelogram centred on `(px, py)`
/// with edges `e1`, `e2` (monitor pixels), by a grid of points fine enough
/// to put several in every pixel it covers, into the footprint's pixels or
/// (`into_cells`) the cells; points off the screen carry their share into
/// the dark.
fn spread(
    s: &SideData,
    si: usize,
    (px, py): (f64, f64),
    (e1, e2): ([f64; 2], [f64; 2]),
    weight: DVec3,
    acc: &mut PixelAccum,
    into_cells: bool,
) {
    // Two points per pixel (or per cell) along the longer edge.
    let longest = e1[0].hypot(e1[1]).max(e2[0].hypot(e2[1]));
    let unit = if into_cells {
        (f64::from(s.cells.x_edges[1] - s.cells.x_edges[0]))
            .min(f64::from(s.cells.y_edges[1] - s.cells.y_edges[0]))
            .max(1.0)
    } else {
        1.0
    };
    let cap = if into_cells { 16 } else { acc.spread_cap };
    let k = ((2.0 * longest / unit).ceil() as usize).clamp(1, cap);
    let share = weight / (k * k) as f64;
    let (w, h) = (s.monitor.px_w, s.monitor.px_h);
    for a in 0..k {
        let u = (a as f64 + 0.5) / k as f64 - 0.5;
        for b in 0..k {
            let v = (b as f64 + 0.5) / k as f64 - 0.5;
            let (qx, qy) = (px + u * e1[0] + v * e2[0], py + u * e1[1] + v * e2[1]);
            if qx >= 0.0 && qy >= 0.0 && qx < w as f64 && qy < h as f64 {
                let (qx, qy) = (qx as u32, qy as u32);
                if into_cells {
                    acc.cells[s.cell_offset + s.cells.cell_of(qx, qy)] += share;
                } else {
                    acc.sparse[si].push((qy * w + qx, share));
                }
            }
        }
    }
}

/// One pixel's footprint on a side: its (pixel, weight) contributions
/// summed per monitor pixel, in pixel order, zero weights dropped.
fn merged_footprint(list: &mut [(u32, DVec3)]) -> Vec<FootprintEntry> {
    list.sort_unstable_by_key(|e| e.0);
    let mut merged: Vec<FootprintEntry> = Vec::new();
    let mut last: Option<(u32, DVec3)> = None;
    for &(p, w) in list.iter() {
        match &mut last {
            Some((lp, lw)) if *lp == p => *lw += w,
            _ => {
                if let Some((lp, lw)) = last {
                    merged.push(entry(lp, lw));
                }
                last = Some((p, w));
            }
        }
    }
    if let Some((lp, lw)) = last {
        merged.push(entry(lp, lw));
    }
    merged.retain(|e| e.weight.iter().any(|&c| c > 0.0));
    merged
}

/// The material class of a pixel from what its centre ray hit and what
/// its paths saw (caustics and shadows of diffuse surfaces).
fn material_of(direct_monitor: bool, surface: Option<&Surface>, st: &Stats) -> Material {
    if direct_monitor {
        return Material::Monitor;
    }
    match surface {
        None => Material::Background,
        Some(Surface::Glass { .. }) => Material::Glass,
        Some(Surface::Metal { roughness, .. }) => {
            if *roughness < crate::scene::MIRROR_ROUGHNESS {
                Material::Mirror
            } else {
                Material::Glossy
            }
        }
        Some(Surface::Diffuse(_)) => {
            if st.caustic > 0.25 * st.nee_visible.max(1e-30)
                && st.caustic > 0.02 * st.nee_unoccluded
            {
                Material::Caustic
            } else if st.nee_visible < 0.85 * st.nee_unoccluded {
                Material::Shadowed
            } else {
                Material::Diffuse
            }
        }
    }
}

fn entry(p: u32, w: DVec3) -> FootprintEntry {
    FootprintEntry {
        pixel: p,
        weight: [w.x as f32, w.y as f32, w.z as f32],
    }
}

impl Transport {
    /// Camera width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Camera height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The geometry this transport was computed for.
    pub fn hemicube(&self) -> &Hemicube {
        &self.cube
    }

    /// Seconds the precomputation took.
    pub fn precompute_seconds(&self) -> f64 {
        self.precompute_seconds
    }

    /// Bytes held by the transport's weights.
    pub fn memory_bytes(&self) -> usize {
        self.sides
            .iter()
            .map(|s| {
                s.block.len() * 12
                    + s.diffuse_row.len() * 4
                    + s.entries.len() * 16
                    + s.offsets.len() * 4
            })
            .sum::<usize>()
            + self.materials.len()
    }

    /// Per camera pixel (row-major) what it sees first.
    pub fn materials(&self) -> &[Material] {
        &self.materials
    }

    /// How many camera pixels show each material.
    pub fn material_counts(&self) -> Vec<(Material, usize)> {
        Material::ALL
            .iter()
            .map(|&m| (m, self.materials.iter().filter(|&&x| x == m).count()))
            .collect()
    }

    /// The material mask as a colour picture (see [`Material::colour`]).
    pub fn material_picture(&self) -> image::RgbImage {
        image::RgbImage::from_fn(self.width as u32, self.height as u32, |x, y| {
            image::Rgb(self.materials[y as usize * self.width + x as usize].colour())
        })
    }

    fn side_data(&self, side: Side) -> Result<&SideData> {
        self.sides
            .iter()
            .find(|s| s.side == side)
            .ok_or_else(|| Error::UnknownName {
                what: "side of this transport",
                name: side.name().into(),
                expected: self
                    .sides
                    .iter()
                    .map(|s| s.side.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// The cell grid of `side`'s monitor.
    pub fn cell_grid(&self, side: Side) -> Result<&CellGrid> {
        Ok(&self.side_data(side)?.cells)
    }

    /// The diffuse cell weights of camera pixel `(x, y)` towards `side`
    /// (camera radiance per unit of the cell's mean monitor radiance).
    pub fn diffuse_weights(&self, x: usize, y: usize, side: Side) -> Result<&[[f32; 3]]> {
        let s = self.side_data(side)?;
        let p = self.pixel_index(x, y)?;
        Ok(s.diffuse_weights(p))
    }

    /// The exact specular footprint of camera pixel `(x, y)` on `side`.
    pub fn footprint(&self, x: usize, y: usize, side: Side) -> Result<&[FootprintEntry]> {
        let s = self.side_data(side)?;
        let p = self.pixel_index(x, y)?;
        Ok(&s.entries[s.offsets[p] as usize..s.offsets[p + 1] as usize])
    }

    /// The reflectance function of camera pixel `(x, y)` on `side` at the
    /// monitor's resolution: `render(side, pic)[pixel] = sum over monitor
    /// pixels m of f[m] * pic[m]`, per channel. Cell weights are spread
    /// evenly over their cell's pixels. This is what a fit of the pixel
    /// tries to recover.
    pub fn reflectance_function(&self, x: usize, y: usize, side: Side) -> Result<Vec<[f32; 3]>> {
        let s = self.side_data(side)?;
        let (w, h) = (s.monitor.px_w as usize, s.monitor.px_h as usize);
        let mut f = vec![[0f32; 3]; w * h];
        let weights = self.diffuse_weights(x, y, side)?;
        for (c, wt) in weights.iter().enumerate() {
            let r = s.cells.cell_rect(c);
            let k = 1.0 / r.area() as f32;
            for my in r.y0..r.y1 {
                for mx in r.x0..r.x1 {
                    let dst = &mut f[my as usize * w + mx as usize];
                    for ch in 0..3 {
                        dst[ch] += wt[ch] * k;
                    }
                }
            }
        }
        for e in self.footprint(x, y, side)? {
            for ch in 0..3 {
                f[e.pixel as usize][ch] += e.weight[ch];
            }
        }
        Ok(f)
    }

    fn pixel_index(&self, x: usize, y: usize) -> Result<usize> {
        if x >= self.width || y >= self.height {
            return Err(Error::Size {
                what: "camera pixel".into(),
                got: format!("({x}, {y})"),
                expected: format!("inside {}x{}", self.width, self.height),
            });
        }
        Ok(y * self.width + x)
    }

    fn check_picture(s: &SideData, picture: &[[f32; 3]]) -> Result<()> {
        if picture.len() != s.monitor.n_pixels() {
            return Err(Error::Size {
                what: format!("picture for side {}", s.side),
                got: format!("{} pixels", picture.len()),
                expected: format!(
                    "{} ({}x{})",
                    s.monitor.n_pixels(),
                    s.monitor.px_w,
                    s.monitor.px_h
                ),
            });
        }
        if let Some(i) = picture
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(Error::invalid(
                format!("picture for side {}", s.side),
                format!(
                    "non-finite radiance at monitor pixel ({}, {})",
                    i % s.monitor.px_w as usize,
                    i / s.monitor.px_w as usize
                ),
            ));
        }
        Ok(())
    }

    /// Mean radiance of the picture over each cell, summed in `f64`.
    fn cell_means(s: &SideData, picture: &[[f32; 3]]) -> Vec<[f32; 3]> {
        let w = s.monitor.px_w as usize;
        let g = &s.cells;
        let mut sums = vec![[0f64; 3]; g.n_cells()];
        for cy in 0..g.ncy {
            let mut row_sums = vec![[0f64; 3]; g.ncx];
            for y in g.y_edges[cy]..g.y_edges[cy + 1] {
                let line = &picture[y as usize * w..(y as usize + 1) * w];
                for cx in 0..g.ncx {
                    let acc = &mut row_sums[cx];
                    for p in &line[g.x_edges[cx] as usize..g.x_edges[cx + 1] as usize] {
                        acc[0] += p[0] as f64;
                        acc[1] += p[1] as f64;
                        acc[2] += p[2] as f64;
                    }
                }
            }
            for cx in 0..g.ncx {
                sums[cy * g.ncx + cx] = row_sums[cx];
            }
        }
        sums.iter()
            .enumerate()
            .map(|(c, s)| {
                let n = g.cell_rect(c).area() as f64;
                [(s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32]
            })
            .collect()
    }

    /// The camera image (radiance per camera pixel, before camera effects)
    /// when `side`'s monitor shows `picture` (linear radiance per monitor
    /// pixel, row-major, `px_w x px_h`) and every other monitor is dark.
    pub fn render(&self, side: Side, picture: &[[f32; 3]]) -> Result<RgbImage> {
        let s = self.side_data(side)?;
        Self::check_picture(s, picture)?;
        let means = Self::cell_means(s, picture);
        let mut img = RgbImage::new(self.width, self.height);
        let w = self.width;
        let means_flat = means.as_flattened();
        img.data
            .par_chunks_mut(w)
            .enumerate()
            .for_each(|(row, out)| {
                for (x, dst) in out.iter_mut().enumerate() {
                    let p = row * w + x;
                    let mut acc = if s.diffuse_row[p] == u32::MAX {
                        [0f32; 3]
                    } else {
                        dot3(s.diffuse_weights(p).as_flattened(), means_flat)
                    };
                    // A spread footprint has hundreds of entries: summed in
                    // f64 so the render stays linear to float precision.
                    let mut sum = [0f64; 3];
                    for e in &s.entries[s.offsets[p] as usize..s.offsets[p + 1] as usize] {
                        let m = picture[e.pixel as usize];
                        for c in 0..3 {
                            sum[c] += f64::from(e.weight[c]) * f64::from(m[c]);
                        }
                    }
                    for c in 0..3 {
                        acc[c] = (f64::from(acc[c]) + sum[c]) as f32;
                    }
                    *dst = acc;
                }
            });
        img.meta.insert("vlab.side".into(), side.name().into());
        Ok(img)
    }

    /// The camera image with several monitors lit at once: the sum of
    /// [`Transport::render`] over `pictures`.
    pub fn render_all(&self, pictures: &[(Side, &[[f32; 3]])]) -> Result<RgbImage> {
        let mut total = RgbImage::new(self.width, self.height);
        for (side, pic) in pictures {
            let img = self.render(*side, pic)?;
            for (t, p) in total.data.iter_mut().zip(&img.data) {
                t[0] += p[0];
                t[1] += p[1];
                t[2] += p[2];
            }
        }
        Ok(total)
    }

    /// A picture of constant radiance `value` for `side`'s monitor.
    pub fn solid_picture(&self, side: Side, value: [f32; 3]) -> Result<Vec<[f32; 3]>> {
        Ok(vec![value; self.side_data(side)?.monitor.n_pixels()])
    }

    /// Ground truth for re-lighting: the same transport applied to the
    /// environment projected onto every monitor of the rig as seen from the
    /// object ([`EnvMap::project_onto`]), full float, no camera.
    pub fn ground_truth(&self, env: &EnvMap, rotation_rad: f64, exposure: f64) -> Result<RgbImage> {
        if !rotation_rad.is_finite() || !exposure.is_finite() || exposure < 0.0 {
            return Err(Error::invalid(
                "ground truth",
                format!(
                    "rotation {rotation_rad} and exposure {exposure} must be finite, exposure >= 0"
                ),
            ));
        }
        let pictures: Vec<(Side, Vec<[f32; 3]>)> = self
            .sides
            .par_iter()
            .map(|s| (s.side, env.project_onto(&s.monitor, rotation_rad, exposure)))
            .collect();
        let refs: Vec<(Side, &[[f32; 3]])> =
            pictures.iter().map(|(s, p)| (*s, p.as_slice())).collect();
        let mut img = self.render_all(&refs)?;
        img.meta.insert("vlab.kind".into(), "ground truth".into());
        img.meta
            .insert("vlab.rotation_rad".into(), rotation_rad.to_string());
        img.meta
            .insert("vlab.exposure".into(), exposure.to_string());
        Ok(img)
    }

    /// What the camera sees when turned to face `side`'s monitor squarely
    /// from the object's position, the screen filling 90% of the frame
    /// (camera resolution), everything around it dark. Each camera pixel is
    /// the exact area mean of the picture over its footprint on the screen.
    /// Used by monitor calibration (photograph a ramp, sample each level).
    pub fn monitor_view(&self, side: Side, picture: &[[f32; 3]]) -> Result<RgbImage> {
        let s = self.side_data(side)?;
        Self::check_picture(s, picture)?;
        Ok(monitor_view_image(
            s.monitor.px_w as usize,
            s.monitor.px_h as usize,
            picture,
            self.width,
            self.height,
        ))
    }

    /// Where screen pixel `(mx, my)`'s centre lands in [`Transport::monitor_view`]
    /// of `side` (continuous camera pixel coordinates).
    pub fn monitor_view_position(&self, side: Side, mx: f64, my: f64) -> Result<(f64, f64)> {
        let s = self.side_data(side)?;
        let (scale, ox, oy) = view_mapping(
            s.monitor.px_w as usize,
            s.monitor.px_h as usize,
            self.width,
            self.height,
        );
        Ok((ox + (mx + 0.5) * scale, oy + (my + 0.5) * scale))
    }
}

fn view_mapping(mw: usize, mh: usize, w: usize, h: usize) -> (f64, f64, f64) {
    let scale = 0.9 * (w as f64 / mw as f64).min(h as f64 / mh as f64);
    let ox = (w as f64 - mw as f64 * scale) / 2.0;
    let oy = (h as f64 - mh as f64 * scale) / 2.0;
    (scale, ox, oy)
}

fn monitor_view_image(mw: usize, mh: usize, picture: &[[f32; 3]], w: usize, h: usize) -> RgbImage {
    // Summed-area table in f64 over (mw + 1) x (mh + 1) corners; the
    // integral of the piecewise-constant picture is bilinear between corners.
    let sw = mw + 1;
    let mut sat = vec![[0f64; 3]; sw * (mh + 1)];
    for y in 0..mh {
        let mut row = [0f64; 3];
        for x in 0..mw {
            let p = picture[y * mw + x];
            for c in 0..3 {
                row[c] += p[c] as f64;
                sat[(y + 1) * sw + x + 1][c] = sat[y * sw + x + 1][c] + row[c];
            }
        }
    }
    let integral = |x: f64, y: f64| -> [f64; 3] {
        let x = x.clamp(0.0, mw as f64);
        let y = y.clamp(0.0, mh as f64);
        let (x0, y0) = (
            (x.floor() as usize).min(mw - 1),
            (y.floor() as usize).min(mh - 1),
        );
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let at = |xx: usize, yy: usize| sat[yy * sw + xx];
        let (a, b, c, d) = (
            at(x0, y0),
            at(x0 + 1, y0),
            at(x0, y0 + 1),
            at(x0 + 1, y0 + 1),
        );
        let mut out = [0.0; 3];
        for k in 0..3 {
            out[k] = a[k] * (1.0 - fx) * (1.0 - fy)
                + b[k] * fx * (1.0 - fy)
                + c[k] * (1.0 - fx) * fy
                + d[k] * fx * fy;
        }
        out
    };
    let (scale, ox, oy) = view_mapping(mw, mh, w, h);
    let mut img = RgbImage::new(w, h);
    img.data.par_chunks_mut(w).enumerate().for_each(|(j, out)| {
        for (i, dst) in out.iter_mut().enumerate() {
            let (x0, x1) = ((i as f64 - ox) / scale, (i as f64 + 1.0 - ox) / scale);
            let (y0, y1) = ((j as f64 - oy) / scale, (j as f64 + 1.0 - oy) / scale);
            let (a, b, c, d) = (
                integral(x0, y0),
                integral(x1, y0),
                integral(x0, y1),
                integral(x1, y1),
            );
            let area = (x1 - x0) * (y1 - y0);
            for k in 0..3 {
                dst[k] = ((d[k] - b[k] - c[k] + a[k]) / area).max(0.0) as f32;
            }
        }
    });
    img
}
