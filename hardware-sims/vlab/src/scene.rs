//! The virtual scene: a floor with diffuse coloured regions and objects made
//! of BSDFs (Lambertian, GGX metal, Fresnel glass), with ray intersection
//! and BSDF sampling for the transport precomputation.
//!
//! Reflectance comes only from BSDFs evaluated at surface points: nothing in
//! the scene is described by rectangles on the monitors, so a fit of
//! rectangular supports is graded against light transport, not against its
//! own assumption.

use crate::error::{Error, Result};
use crate::rng::Rng;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::Path;

/// A sphere holding a metal or glass object, for aiming rays at it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpecularBound {
    /// Centre, metres.
    pub center: DVec3,
    /// Radius, metres.
    pub radius: f64,
    /// Rough metal (at least [`MIRROR_ROUGHNESS`]): its light is spread,
    /// and found by next-event estimation where a ray meets it.
    pub rough: bool,
}

/// How a surface scatters light.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum Bsdf {
    /// Ideal diffuse reflector with linear RGB albedo in `[0, 1)`.
    Lambert {
        /// Reflectance per channel.
        albedo: [f64; 3],
    },
    /// Conductor with a GGX (Trowbridge-Reitz) microfacet lobe, Smith
    /// shadowing and Schlick's Fresnel.
    Metal {
        /// Reflectance at normal incidence per channel.
        f0: [f64; 3],
        /// GGX width `alpha` (0.01 near-mirror, 0.2 to 0.4 glossy).
        roughness: f64,
    },
    /// Smooth dielectric: exact Fresnel reflection and Snell refraction.
    Glass {
        /// Index of refraction (1.5 for crown glass).
        ior: f64,
        /// Transmittance per channel applied at each refraction (1 = clear).
        #[serde(default = "clear")]
        tint: [f64; 3],
    },
}

fn clear() -> [f64; 3] {
    [1.0; 3]
}

/// Roughness below which a metal counts as a mirror in the material masks.
pub const MIRROR_ROUGHNESS: f64 = 0.06;

/// Geometric shape of an object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum Shape {
    /// A sphere.
    Sphere {
        /// Centre, metres.
        center: [f64; 3],
        /// Radius, metres.
        radius: f64,
    },
    /// A box, turned by `yaw_deg` about the vertical axis through its centre.
    Box {
        /// Centre, metres.
        center: [f64; 3],
        /// Half extents along its own axes, metres.
        half_size: [f64; 3],
        /// Turn about `+y`, degrees.
        #[serde(default)]
        yaw_deg: f64,
    },
}

/// One object of the scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Object {
    /// Name used in logs and documentation.
    pub name: String,
    /// Its shape.
    pub shape: Shape,
    /// Its surface.
    pub bsdf: Bsdf,
}

/// A rectangle of the floor with its own albedo (later regions win).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Region {
    /// `[min, max]` along `x`, metres.
    pub x: [f64; 2],
    /// `[min, max]` along `z`, metres.
    pub z: [f64; 2],
    /// Lambertian albedo inside.
    pub albedo: [f64; 3],
}

/// The floor: a horizontal Lambertian square under the objects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Floor {
    /// Height of the floor plane (`y`), metres.
    pub height: f64,
    /// Half the side of the square, centred under the object, metres.
    pub half_size: f64,
    /// Albedo outside every region.
    pub albedo: [f64; 3],
    /// Coloured regions.
    #[serde(default)]
    pub regions: Vec<Region>,
}

impl Floor {
    /// Albedo at floor point `(x, z)`.
    pub fn albedo_at(&self, x: f64, z: f64) -> [f64; 3] {
        self.regions
            .iter()
            .rev()
            .find(|r| (r.x[0]..r.x[1]).contains(&x) && (r.z[0]..r.z[1]).contains(&z))
            .map_or(self.albedo, |r| r.albedo)
    }
}

/// The scene: a floor and objects, in the world frame of [`hemi::geometry`]
/// (object at the origin, `+y` up, camera on `+z`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// The floor.
    pub floor: Floor,
    /// The objects on it.
    #[serde(default)]
    pub objects: Vec<Object>,
}

impl Default for Scene {
    fn default() -> Self {
        Scene::default_scene()
    }
}

/// What a ray hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter.
    pub t: f64,
    /// World position.
    pub point: DVec3,
    /// Unit outward geometric normal.
    pub normal: DVec3,
    /// `None` for the floor, else the object's index.
    pub object: Option<usize>,
}

/// Surface behaviour at a hit, resolved from the floor or the object.
#[derive(Clone, Copy, Debug)]
pub enum Surface {
    /// Lambertian with this albedo.
    Diffuse([f64; 3]),
    /// GGX metal.
    Metal {
        /// Normal-incidence reflectance.
        f0: [f64; 3],
        /// GGX alpha.
        roughness: f64,
    },
    /// Fresnel glass.
    Glass {
        /// Index of refraction.
        ior: f64,
        /// Per-refraction transmittance.
        tint: [f64; 3],
    },
}

/// One sampled scattering direction and its throughput weight
/// (BSDF x cosine / pdf).
#[derive(Clone, Copy, Debug)]
pub struct Scatter {
    /// New unit direction.
    pub dir: DVec3,
    /// Throughput factor per channel.
    pub weight: DVec3,
}

const EPS: f64 = 1e-7;

impl Scene {
    /// The default scene: a grey floor with red, green and blue regions; a
    /// glossy gold box (left), a near-mirror silver sphere (right, behind)
    /// and a clear glass sphere (front) held above the floor at the height
    /// where it focuses the top monitor into a caustic.
    pub fn default_scene() -> Scene {
        let floor_y = -0.10;
        let glass_r = 0.045;
        Scene {
            floor: Floor {
                height: floor_y,
                half_size: 0.30,
                albedo: [0.70, 0.70, 0.70],
                regions: vec![
                    Region {
                        x: [-0.30, -0.13],
                        z: [-0.30, 0.30],
                        albedo: [0.72, 0.20, 0.14],
                    },
                    Region {
                        x: [0.13, 0.30],
                        z: [-0.30, 0.30],
                        albedo: [0.16, 0.55, 0.22],
                    },
                    Region {
                        x: [-0.13, 0.13],
                        z: [0.19, 0.30],
                        albedo: [0.14, 0.24, 0.66],
                    },
                ],
            },
            objects: vec![
                Object {
                    name: "gold box".into(),
                    shape: Shape::Box {
                        center: [-0.115, floor_y + 0.045, -0.07],
                        half_size: [0.045, 0.045, 0.045],
                        yaw_deg: 30.0,
                    },
                    bsdf: Bsdf::Metal {
                        f0: [1.0, 0.71, 0.29],
                        roughness: 0.22,
                    },
                },
                Object {
                    name: "mirror sphere".into(),
                    shape: Shape::Sphere {
                        center: [0.11, floor_y + 0.06, -0.09],
                        radius: 0.06,
                    },
                    bsdf: Bsdf::Metal {
                        f0: [0.95, 0.93, 0.88],
                        roughness: 0.02,
                    },
                },
                Object {
                    name: "glass sphere".into(),
                    shape: Shape::Sphere {
                        center: [0.0, floor_y + 1.5 * glass_r, 0.07],
                        radius: glass_r,
                    },
                    bsdf: Bsdf::Glass {
                        ior: 1.5,
                        tint: [1.0; 3],
                    },
                },
            ],
        }
    }

    /// Just a floor of uniform albedo (for analytic checks).
    pub fn plain_floor(albedo: [f64; 3], half_size: f64) -> Scene {
        Scene {
            floor: Floor {
                height: -0.10,
                half_size,
                albedo,
                regions: Vec::new(),
            },
            objects: Vec::new(),
        }
    }

    /// Checks every value; the error names the field.
    pub fn validate(&self) -> Result<()> {
        let f = &self.floor;
        let finite3 = |v: &[f64; 3]| v.iter().all(|c| c.is_finite());
        let albedo_ok = |a: &[f64; 3]| a.iter().all(|c| c.is_finite() && (0.0..1.0).contains(c));
        if !f.height.is_finite() || f.height.abs() > 5.0 {
            return Err(Error::invalid("floor.height", "must be finite, |y| <= 5 m"));
        }
        if !(f.half_size.is_finite() && f.half_size > 0.0 && f.half_size < 10.0) {
            return Err(Error::invalid("floor.half_size", "must be in (0, 10) m"));
        }
        if !albedo_ok(&f.albedo) {
            return Err(Error::invalid(
                "floor.albedo",
                "each channel must be in [0, 1)",
            ));
        }
        for (i, r) in f.regions.iter().enumerate() {
            if !albedo_ok(&r.albedo) {
                return Err(Error::invalid(
                    format!("floor.regions[{i}].albedo"),
                    "each channel must be in [0, 1)",
                ));
            }
            if !(r.x[0] < r.x[1] && r.z[0] < r.z[1]) {
                return Err(Error::invalid(
                    format!("floor.regions[{i}]"),
                    "needs x[0] < x[1] and z[0] < z[1]",
                ));
            }
        }
        for (i, o) in self.objects.iter().enumerate() {
            let field = format!("objects[{i}] ({})", o.name);
            match &o.shape {
                Shape::Sphere { center, radius } => {
                    if !(finite3(center) && *radius > 0.0 && *radius < 5.0) {
                        return Err(Error::invalid(
                            format!("{field}.shape"),
                            "sphere needs a finite centre and a radius in (0, 5) m",
                        ));
                    }
                }
                Shape::Box {
                    center,
                    half_size,
                    yaw_deg,
                } => {
                    if !finite3(center)
                        || !half_size.iter().all(|h| *h > 0.0 && *h < 5.0)
                        || !yaw_deg.is_finite()
                    {
                        return Err(Error::invalid(
                            format!("{field}.shape"),
                            "box needs a finite centre, half sizes in (0, 5) m and a finite yaw",
                        ));
                    }
                }
            }
            match &o.bsdf {
                Bsdf::Lambert { albedo } => {
                    if !albedo_ok(albedo) {
                        return Err(Error::invalid(
                            format!("{field}.bsdf.albedo"),
                            "each channel must be in [0, 1)",
                        ));
                    }
                }
                Bsdf::Metal { f0, roughness } => {
                    if !f0.iter().all(|c| c.is_finite() && (0.0..=1.0).contains(c)) {
                        return Err(Error::invalid(
                            format!("{field}.bsdf.f0"),
                            "each channel must be in [0, 1]",
                        ));
                    }
                    if !(*roughness >= 0.001 && *roughness <= 1.0) {
                        return Err(Error::invalid(
                            format!("{field}.bsdf.roughness"),
                            format!("{roughness} is not in [0.001, 1]"),
                        ));
                    }
                }
                Bsdf::Glass { ior, tint } => {
                    if !(*ior > 1.0 && *ior < 4.0) {
                        return Err(Error::invalid(
                            format!("{field}.bsdf.ior"),
                            format!("{ior} is not in (1, 4)"),
                        ));
                    }
                    if !tint
                        .iter()
                        .all(|c| c.is_finite() && (0.0..=1.0).contains(c))
                    {
                        return Err(Error::invalid(
                            format!("{field}.bsdf.tint"),
                            "each channel must be in [0, 1]",
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// Parses and validates a TOML document; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Scene> {
        let scene: Scene = toml::from_str(text).map_err(|e| Error::Parse {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        scene.validate().map_err(|e| Error::Parse {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(scene)
    }

    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<Scene> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Scene::from_toml_str(&text, path)
    }

    /// The scene as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("scene serialises")
    }

    /// Nearest hit of the ray `origin + t dir` with `t` in `(EPS, t_max)`.
    pub fn intersect(&self, origin: DVec3, dir: DVec3, t_max: f64) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut limit = t_max;
        if let Some(t) = self.floor_t(origin, dir, limit) {
            limit = t;
            best = Some(Hit {
                t,
                point: origin + dir * t,
                normal: DVec3::Y,
                object: None,
            });
        }
        for (i, o) in self.objects.iter().enumerate() {
            if let Some((t, normal)) = shape_intersect(&o.shape, origin, dir, limit) {
                limit = t;
                best = Some(Hit {
                    t,
                    point: origin + dir * t,
                    normal,
                    object: Some(i),
                });
            }
        }
        best
    }

    /// Nearest hit of the ray with object `object` alone (`None` when it
    /// misses it, or there is no such object).
    pub fn intersect_object(
        &self,
        object: usize,
        origin: DVec3,
        dir: DVec3,
        t_max: f64,
    ) -> Option<Hit> {
        let o = self.objects.get(object)?;
        let (t, normal) = shape_intersect(&o.shape, origin, dir, t_max)?;
        Some(Hit {
            t,
            point: origin + dir * t,
            normal,
            object: Some(object),
        })
    }

    /// Whether anything blocks the open segment from `a` to `b`.
    pub fn occluded(&self, a: DVec3, b: DVec3) -> bool {
        let d = b - a;
        let len = d.length();
        let dir = d / len;
        let limit = len * (1.0 - 1e-7);
        if self.floor_t(a, dir, limit).is_some() {
            return true;
        }
        self.objects
            .iter()
            .any(|o| shape_intersect(&o.shape, a, dir, limit).is_some())
    }

    fn floor_t(&self, origin: DVec3, dir: DVec3, t_max: f64) -> Option<f64> {
        if dir.y.abs() < 1e-15 {
            return None;
        }
        let t = (self.floor.height - origin.y) / dir.y;
        if !(t > EPS && t < t_max) {
            return None;
        }
        let p = origin + dir * t;
        let h = self.floor.half_size;
        (p.x.abs() <= h && p.z.abs() <= h).then_some(t)
    }

    /// Bounding spheres (centre, radius) of the metal and glass objects,
    /// the ones that throw caustics.
    pub fn specular_bounds(&self) -> Vec<SpecularBound> {
        self.objects
            .iter()
            .filter_map(|o| {
                let rough = match o.bsdf {
                    Bsdf::Metal { roughness, .. } => roughness >= MIRROR_ROUGHNESS,
                    Bsdf::Glass { .. } => false,
                    Bsdf::Lambert { .. } => return None,
                };
                let (center, radius) = match &o.shape {
                    Shape::Sphere { center, radius } => (DVec3::from_array(*center), *radius),
                    Shape::Box {
                        center, half_size, ..
                    } => (
                        DVec3::from_array(*center),
                        DVec3::from_array(*half_size).length(),
                    ),
                };
                Some(SpecularBound {
                    center,
                    radius,
                    rough,
                })
            })
            .collect()
    }

    /// The surface behaviour at `hit`.
    pub fn surface(&self, hit: &Hit) -> Surface {
        match hit.object {
            None => Surface::Diffuse(self.floor.albedo_at(hit.point.x, hit.point.z)),
            Some(i) => match &self.objects[i].bsdf {
                Bsdf::Lambert { albedo } => Surface::Diffuse(*albedo),
                Bsdf::Metal { f0, roughness } => Surface::Metal {
                    f0: *f0,
                    roughness: *roughness,
                },
                Bsdf::Glass { ior, tint } => Surface::Glass {
                    ior: *ior,
                    tint: *tint,
                },
            },
        }
    }
}

fn shape_intersect(shape: &Shape, origin: DVec3, dir: DVec3, t_max: f64) -> Option<(f64, DVec3)> {
    match shape {
        Shape::Sphere { center, radius } => {
            let c = DVec3::from_array(*center);
            let oc = origin - c;
            let b = oc.dot(dir);
            let cc = oc.length_squared() - radius * radius;
            let disc = b * b - cc;
            if disc < 0.0 {
                return None;
            }
            let sq = disc.sqrt();
            let mut t = -b - sq;
            if t <= EPS {
                t = -b + sq;
            }
            if t <= EPS || t >= t_max {
                return None;
            }
            Some((t, (origin + dir * t - c) / *radius))
        }
        Shape::Box {
            center,
            half_size,
            yaw_deg,
        } => {
            let (s, co) = yaw_deg.to_radians().sin_cos();
            // World to box frame: turn by -yaw about +y.
            let to_local = |v: DVec3| DVec3::new(co * v.x - s * v.z, v.y, s * v.x + co * v.z);
            let to_world = |v: DVec3| DVec3::new(co * v.x + s * v.z, v.y, -s * v.x + co * v.z);
            let o = to_local(origin - DVec3::from_array(*center));
            let d = to_local(dir);
            let h = DVec3::from_array(*half_size);
            let mut t0 = f64::NEG_INFINITY;
            let mut t1 = f64::INFINITY;
            let mut axis0 = 0;
            let mut axis1 = 0;
            for k in 0..3 {
                if d[k].abs() < 1e-15 {
                    if o[k].abs() > h[k] {
                        return None;
                    }
                    continue;
                }
                let ta = (-h[k] - o[k]) / d[k];
                let tb = (h[k] - o[k]) / d[k];
                let (lo, hi) = if ta < tb { (ta, tb) } else { (tb, ta) };
                if lo > t0 {
                    t0 = lo;
                    axis0 = k;
                }
                if hi < t1 {
                    t1 = hi;
                    axis1 = k;
                }
            }
            if t0 > t1 {
                return None;
            }
            let (t, axis) = if t0 > EPS { (t0, axis0) } else { (t1, axis1) };
            if t <= EPS || t >= t_max {
                return None;
            }
            let p = o + d * t;
            let mut n = DVec3::ZERO;
            n[axis] = p[axis].signum();
            Some((t, to_world(n)))
        }
    }
}

/// An orthonormal basis `(t, b)` perpendicular to unit `n`.
pub fn basis(n: DVec3) -> (DVec3, DVec3) {
    let sign = 1f64.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (
        DVec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        DVec3::new(b, sign + n.y * n.y * a, -n.y),
    )
}

/// Cosine-weighted direction about unit `n`.
pub fn cosine_sample(n: DVec3, rng: &mut Rng) -> DVec3 {
    let (t, b) = basis(n);
    let r = rng.uniform().sqrt();
    let phi = std::f64::consts::TAU * rng.uniform();
    let z = (1.0 - r * r).max(0.0).sqrt();
    (t * (r * phi.cos()) + b * (r * phi.sin()) + n * z).normalize()
}

fn smith_g1(alpha: f64, n_dot: f64) -> f64 {
    let a2 = alpha * alpha;
    2.0 * n_dot / (n_dot + (a2 + (1.0 - a2) * n_dot * n_dot).sqrt())
}

/// Samples the GGX metal lobe for a ray arriving along `dir` at a surface
/// with unit outward normal `normal`. `None` when the sample leaves below
/// the surface (absorbed by masking).
pub fn sample_metal(
    dir: DVec3,
    normal: DVec3,
    f0: [f64; 3],
    alpha: f64,
    rng: &mut Rng,
) -> Option<Scatter> {
    let (u1, u2) = (rng.uniform(), rng.uniform());
    sample_metal_at(dir, normal, f0, alpha, u1, u2)
}

/// [`sample_metal`] at given uniform numbers `(u1, u2)` in `[0, 1)`, so a
/// caller can stratify the lobe.
pub fn sample_metal_at(
    dir: DVec3,
    normal: DVec3,
    f0: [f64; 3],
    alpha: f64,
    u1: f64,
    u2: f64,
) -> Option<Scatter> {
    let v = -dir;
    let n = if normal.dot(v) >= 0.0 {
        normal
    } else {
        -normal
    };
    let n_v = n.dot(v).max(1e-9);
    let (t, b) = basis(n);
    let xi = u1;
    let tan2 = alpha * alpha * xi / (1.0 - xi).max(1e-300);
    let cos_h = 1.0 / (1.0 + tan2).sqrt();
    let sin_h = (1.0 - cos_h * cos_h).max(0.0).sqrt();
    let phi = std::f64::consts::TAU * u2;
    let h = (t * (sin_h * phi.cos()) + b * (sin_h * phi.sin()) + n * cos_h).normalize();
    let v_h = v.dot(h);
    if v_h <= 0.0 {
        return None;
    }
    let l = h * (2.0 * v_h) - v;
    let n_l = n.dot(l);
    if n_l <= 0.0 {
        return None;
    }
    let g = smith_g1(alpha, n_v) * smith_g1(alpha, n_l);
    let common = g * v_h / (n_v * cos_h);
    let schlick = (1.0 - v_h).powi(5);
    let f = DVec3::from_array(f0.map(|c| c + (1.0 - c) * schlick));
    Some(Scatter {
        dir: l.normalize(),
        weight: f * common,
    })
}

/// Fresnel reflectance of a smooth dielectric for unpolarised light;
/// `eta = n_incident / n_transmitted`, `cos_i` the incidence cosine.
pub fn fresnel_dielectric(cos_i: f64, eta: f64) -> f64 {
    let sin2_t = eta * eta * (1.0 - cos_i * cos_i).max(0.0);
    if sin2_t >= 1.0 {
        return 1.0;
    }
    let cos_t = (1.0 - sin2_t).sqrt();
    let rs = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    let rp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    0.5 * (rs * rs + rp * rp)
}

/// Ideal refraction of unit `d` at unit `normal` (either side) into or out
/// of glass of index `ior`; `None` under total internal reflection.
pub fn refract(d: DVec3, normal: DVec3, ior: f64) -> Option<DVec3> {
    let entering = d.dot(normal) < 0.0;
    let n = if entering { normal } else { -normal };
    let eta = if entering { 1.0 / ior } else { ior };
    let cos_i = (-d.dot(n)).clamp(0.0, 1.0);
    let sin2_t = eta * eta * (1.0 - cos_i * cos_i);
    if sin2_t >= 1.0 {
        return None;
    }
    Some((d * eta + n * (eta * cos_i - (1.0 - sin2_t).sqrt())).normalize())
}

/// Samples reflection or refraction at a smooth glass surface in
/// proportion to Fresnel reflectance.
pub fn sample_glass(dir: DVec3, normal: DVec3, ior: f64, tint: [f64; 3], rng: &mut Rng) -> Scatter {
    let entering = dir.dot(normal) < 0.0;
    let n = if entering { normal } else { -normal };
    let eta = if entering { 1.0 / ior } else { ior };
    let cos_i = (-dir.dot(n)).clamp(0.0, 1.0);
    let r = fresnel_dielectric(cos_i, eta);
    if rng.uniform() < r {
        Scatter {
            dir: (dir + n * (2.0 * cos_i)).normalize(),
            weight: DVec3::ONE,
        }
    } else {
        // Under total internal reflection R = 1, so this branch is never
        // taken there.
        Scatter {
            dir: refract(dir, normal, ior).unwrap_or(dir),
            weight: DVec3::from_array(tint),
        }
    }
}

/// Both branches of a smooth glass surface at once: the reflection with
/// weight `R` and the refraction with weight `(1 - R) tint` (zero under
/// total internal reflection). Following both instead of choosing one in
/// proportion to `R` ([`sample_glass`]) removes the choice's noise.
pub fn split_glass(dir: DVec3, normal: DVec3, ior: f64, tint: [f64; 3]) -> [Scatter; 2] {
    let entering = dir.dot(normal) < 0.0;
    let n = if entering { normal } else { -normal };
    let eta = if entering { 1.0 / ior } else { ior };
    let cos_i = (-dir.dot(n)).clamp(0.0, 1.0);
    let r = fresnel_dielectric(cos_i, eta);
    let reflected = (dir + n * (2.0 * cos_i)).normalize();
    [
        Scatter {
            dir: reflected,
            weight: DVec3::splat(r),
        },
        Scatter {
            // Under total internal reflection its weight is zero.
            dir: refract(dir, normal, ior).unwrap_or(reflected),
            weight: DVec3::from_array(tint) * (1.0 - r),
        },
    ]
}

/// The GGX metal lobe evaluated for light leaving along `l` towards a
/// viewer along `v` (both unit, pointing away from the surface):
/// `(f cos_l, pdf)`, the BRDF times the cosine at `l` per channel, and the
/// solid-angle density with which [`sample_metal`] draws `l`. `None` where
/// either direction is below the surface or the half vector faces away.
pub fn eval_metal(
    v: DVec3,
    l: DVec3,
    normal: DVec3,
    f0: [f64; 3],
    alpha: f64,
) -> Option<(DVec3, f64)> {
    let n = if normal.dot(v) >= 0.0 {
        normal
    } else {
        -normal
    };
    let (n_v, n_l) = (n.dot(v).max(1e-9), n.dot(l));
    if n_l <= 0.0 {
        return None;
    }
    let h = (v + l).normalize();
    let (v_h, cos_h) = (v.dot(h), n.dot(h));
    if v_h <= 0.0 || cos_h <= 0.0 {
        return None;
    }
    let a2 = alpha * alpha;
    let t = cos_h * cos_h * (a2 - 1.0) + 1.0;
    let d = a2 / (PI * t * t);
    let g = smith_g1(alpha, n_v) * smith_g1(alpha, n_l);
    let schlick = (1.0 - v_h).powi(5);
    let f = DVec3::from_array(f0.map(|c| c + (1.0 - c) * schlick));
    Some((f * (d * g / (4.0 * n_v)), d * cos_h / (4.0 * v_h)))
}

/// Lambertian BRDF value `albedo / pi`.
pub fn lambert_brdf(albedo: [f64; 3]) -> DVec3 {
    DVec3::from_array(albedo) / PI
}

impl Surface {
    /// The albedo, for a diffuse surface.
    pub fn albedo(&self) -> Option<[f64; 3]> {
        match self {
            Surface::Diffuse(a) => Some(*a),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_scene_validates_and_roundtrips() {
        let s = Scene::default_scene();
        s.validate().unwrap();
        let back = Scene::from_toml_str(&s.to_toml(), Path::new("scene.toml")).unwrap();
        assert_eq!(back, s);
        let mut bad = s.clone();
        bad.objects[2].bsdf = Bsdf::Glass {
            ior: 0.5,
            tint: [1.0; 3],
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("objects[2] (glass sphere).bsdf.ior"), "{e}");
        let e = Scene::from_toml_str("[floor]\nheight = 1", Path::new("s.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("s.toml:"), "{e}");
    }

    #[test]
    fn shapes_intersect_where_expected() {
        let s = Scene::default_scene();
        // Straight down onto the glass sphere's top.
        let hit = s
            .intersect(DVec3::new(0.0, 1.0, 0.07), -DVec3::Y, 10.0)
            .unwrap();
        assert_eq!(hit.object, Some(2));
        assert!((hit.normal - DVec3::Y).length() < 1e-9);
        // Straight down onto the box top.
        let hit = s
            .intersect(DVec3::new(-0.115, 1.0, -0.07), -DVec3::Y, 10.0)
            .unwrap();
        assert_eq!(hit.object, Some(0));
        assert!((hit.point.y - (-0.01)).abs() < 1e-9);
        // Down onto the open floor.
        let hit = s
            .intersect(DVec3::new(0.2, 1.0, 0.2), -DVec3::Y, 10.0)
            .unwrap();
        assert!(hit.object.is_none());
        assert_eq!(s.surface(&hit).albedo(), Some([0.16, 0.55, 0.22]));
        assert!(s.occluded(DVec3::new(0.0, -0.1, 0.07), DVec3::new(0.0, 0.4, 0.07)));
        assert!(!s.occluded(DVec3::new(0.2, -0.1, 0.2), DVec3::new(0.2, 0.4, 0.2)));
    }

    #[test]
    fn the_evaluated_lobe_is_the_sampled_one() {
        // For every direction the sampler draws, the evaluated `f cos / pdf`
        // is the sampler's weight, and the density integrates to the share
        // of draws that stay above the surface.
        let mut rng = Rng::new(7);
        let n = DVec3::new(0.2, 1.0, -0.1).normalize();
        for &(alpha, tilt) in &[(0.06, 0.2), (0.22, 0.7), (0.5, 1.2)] {
            let v = (n * f64::cos(tilt) + basis(n).0 * f64::sin(tilt)).normalize();
            let (mut kept, draws) = (0usize, 4000usize);
            for _ in 0..draws {
                let Some(sc) = sample_metal(-v, n, [0.9, 0.6, 0.3], alpha, &mut rng) else {
                    continue;
                };
                kept += 1;
                let (f_cos, pdf) = eval_metal(v, sc.dir, n, [0.9, 0.6, 0.3], alpha).unwrap();
                let w = f_cos / pdf;
                assert!(
                    (w - sc.weight).abs().max_element() < 1e-9 * sc.weight.max_element().max(1.0),
                    "alpha {alpha}: {w} vs {}",
                    sc.weight
                );
            }
            // Uniform directions over the sphere estimate the density's integral.
            let mut integral = 0.0;
            let m = 400_000;
            for _ in 0..m {
                let z = 2.0 * rng.uniform() - 1.0;
                let phi = std::f64::consts::TAU * rng.uniform();
                let r = (1.0 - z * z).sqrt();
                let l = DVec3::new(r * phi.cos(), r * phi.sin(), z);
                if let Some((_, pdf)) = eval_metal(v, l, n, [1.0; 3], alpha) {
                    integral += pdf * 4.0 * PI / m as f64;
                }
            }
            let share = kept as f64 / draws as f64;
            assert!(
                (integral - share).abs() < 0.03,
                "alpha {alpha}: {integral} vs {share}"
            );
        }
        assert!(eval_metal(n, -n, n, [1.0; 3], 0.2).is_none());
    }

    #[test]
    fn split_glass_keeps_both_branches_of_the_sampled_one() {
        let mut rng = Rng::new(3);
        let normal = DVec3::Y;
        for &(dir, ior) in &[
            (DVec3::new(0.3, -1.0, 0.1), 1.5),
            (DVec3::new(0.9, 0.3, 0.0), 1.5), // inside, beyond the critical angle
            (DVec3::new(0.0, -1.0, 0.0), 1.33),
        ] {
            let dir = dir.normalize();
            let [r, t] = split_glass(dir, normal, ior, [1.0, 0.9, 0.8]);
            // Energy: R + (1 - R) per unit tint.
            assert!((r.weight.x + t.weight.x - 1.0).abs() < 1e-12);
            // Both directions are ones the sampler draws.
            let (mut saw_r, mut saw_t) = (false, false);
            for _ in 0..2000 {
                let sc = sample_glass(dir, normal, ior, [1.0, 0.9, 0.8], &mut rng);
                saw_r |= (sc.dir - r.dir).length() < 1e-12;
                saw_t |= (sc.dir - t.dir).length() < 1e-12 && t.weight.x > 0.0;
            }
            assert!(saw_r || r.weight.x == 0.0);
            assert_eq!(saw_t, t.weight.x > 0.0, "{dir} {ior}");
        }
    }

    #[test]
    fn fresnel_limits() {
        assert!((fresnel_dielectric(1.0, 1.0 / 1.5) - 0.04).abs() < 1e-9);
        assert_eq!(fresnel_dielectric(0.1, 1.5), 1.0);
        // Energy: the GGX lobe never reflects more than f0 = 1 allows.
        let mut rng = Rng::new(1);
        let mut sum = 0.0;
        for _ in 0..5000 {
            if let Some(s) = sample_metal(
                DVec3::new(0.3, -1.0, 0.0).normalize(),
                DVec3::Y,
                [1.0; 3],
                0.3,
                &mut rng,
            ) {
                sum += s.weight.x;
            }
        }
        let albedo = sum / 5000.0;
        assert!(albedo > 0.85 && albedo <= 1.0, "{albedo}");
    }
}
