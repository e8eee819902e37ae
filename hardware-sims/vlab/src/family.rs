//! A randomised family of test scenes, so that what is tuned on some
//! scenes is reported on others.
//!
//! [`member`] draws scene `index` from its own seed: a grey floor, plain,
//! with coloured rectangles or checkered; two to five objects (spheres and
//! turned boxes) standing on it without touching each other, each of one
//! surface class of [`SurfaceClass::ALL`] (diffuse, rough, glossy and
//! near-mirror metal in gold, silver, copper or a random tint, clear or
//! tinted glass). [`poses`] draws the member's camera and monitor poses
//! around a rig geometry: the camera 0.8-1.1 m away, up to 20 degrees to
//! either side and 5-25 degrees up; each monitor 0.36-0.48 m from the
//! object and turned up to 6 degrees. The same index always gives the same
//! scene and poses. Odd indices are [`held_out`]: a constant of the
//! product may be set on even members only, and figures are reported on
//! odd ones.

use crate::rng::Rng;
use crate::scene::{Bsdf, Floor, Object, Region, Scene, Shape, MIRROR_ROUGHNESS};
use glam::{DMat3, DVec3};
use hemi::Hemicube;

/// The seed the family's draws start from (with the member's index).
const FAMILY_SEED: u64 = 0x5ce4_e5fa_7011;

/// The floor's height and half side: those of the default scene, which the
/// default rig geometry frames.
const FLOOR_Y: f64 = -0.10;
const FLOOR_HALF: f64 = 0.30;

/// Objects stand within this distance of the centre (metres), where the
/// default camera sees them and the monitors light them.
const PLACE_HALF: f64 = 0.17;

/// A surface class of the family.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SurfaceClass {
    /// Lambertian.
    Diffuse,
    /// Metal, GGX width 0.15 to 0.40.
    RoughMetal,
    /// Metal, GGX width 0.06 to 0.15.
    GlossyMetal,
    /// Metal, GGX width 0.01 to 0.05 (a mirror in the material masks).
    Mirror,
    /// Smooth dielectric, index 1.3 to 1.8, clear or tinted.
    Glass,
}

impl SurfaceClass {
    /// Every class, in report order.
    pub const ALL: [SurfaceClass; 5] = [
        SurfaceClass::Diffuse,
        SurfaceClass::RoughMetal,
        SurfaceClass::GlossyMetal,
        SurfaceClass::Mirror,
        SurfaceClass::Glass,
    ];

    /// The class of a surface.
    pub fn of(bsdf: &Bsdf) -> SurfaceClass {
        match *bsdf {
            Bsdf::Lambert { .. } => SurfaceClass::Diffuse,
            Bsdf::Metal { roughness, .. } if roughness < MIRROR_ROUGHNESS => SurfaceClass::Mirror,
            Bsdf::Metal { roughness, .. } if roughness < 0.15 => SurfaceClass::GlossyMetal,
            Bsdf::Metal { .. } => SurfaceClass::RoughMetal,
            Bsdf::Glass { .. } => SurfaceClass::Glass,
        }
    }

    /// Its name in reports.
    pub fn name(self) -> &'static str {
        match self {
            SurfaceClass::Diffuse => "diffuse",
            SurfaceClass::RoughMetal => "rough metal",
            SurfaceClass::GlossyMetal => "glossy metal",
            SurfaceClass::Mirror => "mirror",
            SurfaceClass::Glass => "glass",
        }
    }
}

/// Whether member `index` is held out: never used to set a constant,
/// only to report on (the odd members).
pub fn held_out(index: u64) -> bool {
    index % 2 == 1
}

/// Member `index` of the family.
pub fn member(index: u64) -> Scene {
    let mut rng = Rng::for_item(FAMILY_SEED, index);
    let floor = floor(&mut rng);
    let n = 2 + rng.below(4) as usize;
    let mut objects: Vec<Object> = Vec::with_capacity(n);
    // Where the objects stand: (x, z, radius of the footprint).
    let mut placed: Vec<(f64, f64, f64)> = Vec::new();
    let mut tries = 0;
    while objects.len() < n && tries < 200 {
        tries += 1;
        let sphere = rng.uniform() < 0.5;
        let size = 0.025 + 0.04 * rng.uniform();
        // A box's footprint reaches out to its corner.
        let reach = if sphere {
            size
        } else {
            size * std::f64::consts::SQRT_2
        };
        let x = PLACE_HALF * (2.0 * rng.uniform() - 1.0);
        let z = PLACE_HALF * (2.0 * rng.uniform() - 1.0);
        if placed
            .iter()
            .any(|&(px, pz, pr)| (px - x).hypot(pz - z) < pr + reach + 0.01)
        {
            continue;
        }
        placed.push((x, z, reach));
        let shape = if sphere {
            Shape::Sphere {
                center: [x, FLOOR_Y + size, z],
                radius: size,
            }
        } else {
            let height = size * (0.6 + 0.8 * rng.uniform());
            Shape::Box {
                center: [x, FLOOR_Y + height, z],
                half_size: [size, height, size],
                yaw_deg: 90.0 * rng.uniform(),
            }
        };
        // Every class in turn from a random start, so that a scene of three
        // or more objects holds three or more classes.
        let class = SurfaceClass::ALL[(index as usize + objects.len() * 2 + rng.below(2) as usize)
            % SurfaceClass::ALL.len()];
        let bsdf = bsdf(class, &mut rng);
        objects.push(Object {
            name: format!("{} {}", class.name(), if sphere { "sphere" } else { "box" }),
            shape,
            bsdf,
        });
    }
    Scene { floor, objects }
}

/// Member `index`'s camera and monitor poses: `base` (its resolutions,
/// grids and sides kept) with the camera and every monitor moved.
pub fn poses(index: u64, base: &Hemicube) -> Hemicube {
    // Draws of their own, so the scene and the poses vary independently.
    let mut rng = Rng::for_item(FAMILY_SEED ^ 0x9e37_79b9, index);
    let mut cube = base.clone();
    let between = |rng: &mut Rng, lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
    let distance = between(&mut rng, 0.8, 1.1);
    let azimuth = between(&mut rng, -20.0, 20.0).to_radians();
    let elevation = between(&mut rng, 5.0, 25.0).to_radians();
    let look_at = DVec3::new(
        between(&mut rng, -0.02, 0.02),
        between(&mut rng, -0.05, -0.01),
        between(&mut rng, -0.02, 0.02),
    );
    let eye = look_at
        + distance
            * DVec3::new(
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
                elevation.cos() * azimuth.cos(),
            );
    cube.camera.position = eye.to_array();
    cube.camera.look_at = look_at.to_array();
    cube.camera.up = [0.0, 1.0, 0.0];
    // The object fills about as much of the frame as in the default rig.
    cube.camera.vfov_deg = base.camera.vfov_deg * 0.95 / distance * between(&mut rng, 0.9, 1.1);
    for s in &mut cube.sides {
        let m = &mut s.monitor;
        let d = between(&mut rng, 0.36, 0.48);
        let turn = DMat3::from_axis_angle(
            DVec3::from_array(m.y_axis),
            between(&mut rng, -6.0, 6.0).to_radians(),
        ) * DMat3::from_axis_angle(
            DVec3::from_array(m.x_axis),
            between(&mut rng, -6.0, 6.0).to_radians(),
        );
        m.center = (s.side.outward() * d).to_array();
        m.x_axis = (turn * DVec3::from_array(m.x_axis)).normalize().to_array();
        m.y_axis = (turn * DVec3::from_array(m.y_axis)).normalize().to_array();
    }
    cube
}

fn grey(rng: &mut Rng, lo: f64, hi: f64) -> [f64; 3] {
    [lo + (hi - lo) * rng.uniform(); 3]
}

fn colour(rng: &mut Rng) -> [f64; 3] {
    [
        0.1 + 0.75 * rng.uniform(),
        0.1 + 0.75 * rng.uniform(),
        0.1 + 0.75 * rng.uniform(),
    ]
}

fn floor(rng: &mut Rng) -> Floor {
    let albedo = grey(rng, 0.3, 0.8);
    let mut regions = Vec::new();
    match rng.below(3) {
        // Plain.
        0 => {}
        // Coloured rectangles.
        1 => {
            for _ in 0..1 + rng.below(3) {
                let (x0, z0) = (
                    FLOOR_HALF * (2.0 * rng.uniform() - 1.0),
                    FLOOR_HALF * (2.0 * rng.uniform() - 1.0),
                );
                let (w, d) = (0.05 + 0.2 * rng.uniform(), 0.05 + 0.2 * rng.uniform());
                regions.push(Region {
                    x: [x0, (x0 + w).min(FLOOR_HALF)],
                    z: [z0, (z0 + d).min(FLOOR_HALF)],
                    albedo: colour(rng),
                });
            }
        }
        // Checkered: k x k squares, every other one of a second albedo.
        _ => {
            let k = 2 + rng.below(5) as usize;
            let other = colour(rng);
            let side = 2.0 * FLOOR_HALF / k as f64;
            for i in 0..k {
                for j in 0..k {
                    if (i + j) % 2 == 1 {
                        let (x0, z0) =
                            (-FLOOR_HALF + i as f64 * side, -FLOOR_HALF + j as f64 * side);
                        regions.push(Region {
                            x: [x0, x0 + side],
                            z: [z0, z0 + side],
                            albedo: other,
                        });
                    }
                }
            }
        }
    }
    // A rectangle cut at the floor's edge may have lost its extent.
    regions.retain(|r| r.x[0] < r.x[1] && r.z[0] < r.z[1]);
    Floor {
        height: FLOOR_Y,
        half_size: FLOOR_HALF,
        albedo,
        regions,
    }
}

fn metal_f0(rng: &mut Rng) -> [f64; 3] {
    match rng.below(4) {
        0 => [1.0, 0.71, 0.29],
        1 => [0.95, 0.93, 0.88],
        2 => [0.95, 0.64, 0.54],
        _ => {
            let c = colour(rng);
            [0.3 + 0.7 * c[0], 0.3 + 0.7 * c[1], 0.3 + 0.7 * c[2]]
        }
    }
}

fn bsdf(class: SurfaceClass, rng: &mut Rng) -> Bsdf {
    let metal = |rng: &mut Rng, lo: f64, hi: f64| Bsdf::Metal {
        f0: metal_f0(rng),
        // Log-uniform: each octave of width as likely.
        roughness: lo * (hi / lo).powf(rng.uniform()),
    };
    match class {
        SurfaceClass::Diffuse => Bsdf::Lambert {
            albedo: colour(rng),
        },
        SurfaceClass::RoughMetal => metal(rng, 0.15, 0.40),
        SurfaceClass::GlossyMetal => metal(rng, 0.06, 0.149),
        SurfaceClass::Mirror => metal(rng, 0.01, 0.05),
        SurfaceClass::Glass => Bsdf::Glass {
            ior: 1.3 + 0.5 * rng.uniform(),
            tint: if rng.uniform() < 0.5 {
                [1.0; 3]
            } else {
                let c = colour(rng);
                [0.5 + 0.5 * c[0], 0.5 + 0.5 * c[1], 0.5 + 0.5 * c[2]]
            },
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    #[test]
    fn members_are_valid_distinct_and_the_same_every_time() {
        let first: Vec<Scene> = (0..40).map(member).collect();
        for (i, s) in first.iter().enumerate() {
            s.validate().unwrap_or_else(|e| panic!("member {i}: {e}"));
            assert!((2..=5).contains(&s.objects.len()), "member {i}");
            assert_eq!(*s, member(i as u64), "member {i} changed between draws");
        }
        for i in 1..first.len() {
            assert_ne!(first[i], first[i - 1], "members {i} and {} alike", i - 1);
        }
    }

    #[test]
    fn objects_stand_on_the_floor_apart_and_within_view() {
        for i in 0..40 {
            let s = member(i);
            let mut feet = Vec::new();
            for o in &s.objects {
                let (c, bottom, reach) = match o.shape {
                    Shape::Sphere { center, radius } => (center, center[1] - radius, radius),
                    Shape::Box {
                        center, half_size, ..
                    } => (center, center[1] - half_size[1], half_size[0] * 2f64.sqrt()),
                };
                assert!((bottom - FLOOR_Y).abs() < 1e-12, "member {i}: {}", o.name);
                assert!(c[0].abs() <= PLACE_HALF && c[2].abs() <= PLACE_HALF);
                feet.push((c[0], c[2], reach));
            }
            for (a, fa) in feet.iter().enumerate() {
                for fb in &feet[a + 1..] {
                    assert!(
                        (fa.0 - fb.0).hypot(fa.1 - fb.1) > fa.2 + fb.2,
                        "member {i} overlaps"
                    );
                }
            }
        }
    }

    #[test]
    fn poses_move_camera_and_monitors_within_their_ranges() {
        let base = Hemicube::default();
        let mut distances = Vec::new();
        for i in 0..20 {
            let cube = poses(i, &base);
            cube.validate()
                .unwrap_or_else(|e| panic!("member {i}: {e}"));
            assert_eq!(cube, poses(i, &base), "member {i} changed between draws");
            let eye = DVec3::from_array(cube.camera.position);
            let d = (eye - DVec3::from_array(cube.camera.look_at)).length();
            assert!((0.8..=1.1 + 1e-12).contains(&d), "member {i}: {d}");
            distances.push(d);
            for s in &cube.sides {
                let m = &s.monitor;
                let (x, y) = (DVec3::from_array(m.x_axis), DVec3::from_array(m.y_axis));
                assert!(x.dot(y).abs() < 1e-9 && (x.length() - 1.0).abs() < 1e-9);
                let r = m.center().length();
                assert!((0.36..=0.48).contains(&r), "member {i} {}: {r}", s.side);
                // Still facing the object: the normal within 9 degrees of
                // the way to it.
                let facing = x.cross(y).normalize().dot(-m.center().normalize()).abs();
                assert!(
                    facing > 9f64.to_radians().cos(),
                    "member {i} {}: {facing}",
                    s.side
                );
                assert_eq!((m.px_w, m.px_h), (1024, 768));
            }
        }
        assert!(distances.windows(2).any(|w| w[0] != w[1]));
    }

    #[test]
    fn the_family_covers_every_class_and_floor_and_splits_in_halves() {
        let mut classes = BTreeSet::new();
        let (mut plain, mut textured) = (0, 0);
        for i in 0..20 {
            let s = member(i);
            let here: BTreeSet<SurfaceClass> = s
                .objects
                .iter()
                .map(|o| SurfaceClass::of(&o.bsdf))
                .collect();
            if s.objects.len() >= 3 {
                assert!(here.len() >= 2, "member {i}: {here:?}");
            }
            classes.extend(here);
            if s.floor.regions.is_empty() {
                plain += 1;
            } else {
                textured += 1;
            }
        }
        assert_eq!(classes.len(), SurfaceClass::ALL.len(), "{classes:?}");
        assert!(
            plain > 0 && textured > 0,
            "{plain} plain, {textured} textured"
        );
        let held: Vec<u64> = (0..10).filter(|&i| held_out(i)).collect();
        assert_eq!(held, [1, 3, 5, 7, 9]);
    }
}
