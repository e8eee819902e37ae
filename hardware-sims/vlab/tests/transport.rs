//! Acceptance tests of the light transport: linearity per material,
//! analytic irradiance, mirror footprints, caustic and shadows, ground truth.

use glam::DVec3;
use hemi::{Hemicube, Side};
use std::sync::OnceLock;
use vlab::scene::{Bsdf, Object, Shape};
use vlab::{Material, Scene, Transport, TransportOptions};

fn small_cube() -> Hemicube {
    let mut cube = Hemicube::default().with_monitor_resolution(128, 96);
    cube.camera.width = 64;
    cube.camera.height = 48;
    cube
}

fn opts() -> TransportOptions {
    TransportOptions {
        samples: 4,
        specular_samples: 32,
        bounce_samples: 8,
        cells: [16, 12],
        progress: false,
        ..Default::default()
    }
}

/// The default scene with one uniform floor albedo, so radiance compares
/// directly between floor pixels.
fn uniform_floor_scene() -> Scene {
    let mut s = Scene::default_scene();
    s.floor.regions.clear();
    s.floor.albedo = [0.7; 3];
    s
}

fn default_transport() -> &'static Transport {
    static T: OnceLock<Transport> = OnceLock::new();
    T.get_or_init(|| {
        Transport::precompute(&Scene::default_scene(), &small_cube(), &opts()).unwrap()
    })
}

fn uniform_transport() -> &'static Transport {
    static T: OnceLock<Transport> = OnceLock::new();
    T.get_or_init(|| Transport::precompute(&uniform_floor_scene(), &small_cube(), &opts()).unwrap())
}

fn random_picture(n: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut rng = vlab::Rng::new(seed);
    (0..n)
        .map(|_| {
            [
                rng.uniform() as f32,
                (rng.uniform() * 10.0) as f32,
                (rng.uniform() * 0.01) as f32,
            ]
        })
        .collect()
}

#[test]
fn every_material_is_present_and_linear() {
    let t = default_transport();
    let counts = t.material_counts();
    for m in [
        Material::Diffuse,
        Material::Shadowed,
        Material::Glossy,
        Material::Mirror,
        Material::Glass,
        Material::Monitor,
    ] {
        let n = counts.iter().find(|c| c.0 == m).unwrap().1;
        assert!(n > 0, "no {m} pixels: {counts:?}");
    }
    let n_px = 128 * 96;
    for (k, side) in Side::ALL.into_iter().enumerate() {
        let a = random_picture(n_px, 10 + k as u64);
        let b = random_picture(n_px, 20 + k as u64);
        let ab: Vec<[f32; 3]> = a
            .iter()
            .zip(&b)
            .map(|(x, y)| [x[0] + y[0], x[1] + y[1], x[2] + y[2]])
            .collect();
        let ra = t.render(side, &a).unwrap();
        let rb = t.render(side, &b).unwrap();
        let rab = t.render(side, &ab).unwrap();
        let mut lit = std::collections::BTreeSet::new();
        for i in 0..ra.data.len() {
            for c in 0..3 {
                let sum = ra.data[i][c] + rb.data[i][c];
                let err = (sum - rab.data[i][c]).abs();
                assert!(
                    err <= 2e-6 * sum.abs() + 1e-12,
                    "side {side} pixel {i} ({}) channel {c}: {sum} vs {}",
                    t.materials()[i],
                    rab.data[i][c]
                );
            }
            if rab.data[i][1] > 0.0 {
                lit.insert(t.materials()[i]);
            }
        }
        assert!(lit.len() >= 3, "side {side} lights only {lit:?}");
    }
}

#[test]
fn white_floor_matches_analytic_irradiance() {
    let mut cube = small_cube();
    cube.sides.retain(|s| s.side == Side::Top);
    let albedo = 0.8;
    let scene = Scene::plain_floor([albedo; 3], 0.6);
    let t = Transport::precompute(&scene, &cube, &opts()).unwrap();
    let top = cube.side(Side::Top).unwrap().monitor.clone();
    let white = t.solid_picture(Side::Top, [1.0; 3]).unwrap();
    let img = t.render(Side::Top, &white).unwrap();
    let corners = [
        top.point_at(0.0, 0.0),
        top.point_at(top.px_w as f64, 0.0),
        top.point_at(top.px_w as f64, top.px_h as f64),
        top.point_at(0.0, top.px_h as f64),
    ];
    let mut checked = 0;
    for (px, py) in [(32, 24), (10, 40), (55, 30), (32, 44)] {
        let (o, d) = cube.camera.ray(px as f64 + 0.5, py as f64 + 0.5);
        let hit = scene.intersect(o, d, f64::INFINITY).unwrap();
        let x = hit.point;
        // Lambert's polygon formula: E = L/2 sum theta_i (n . gamma_i).
        let mut sum = 0.0;
        for i in 0..4 {
            let a = (corners[i] - x).normalize();
            let b = (corners[(i + 1) % 4] - x).normalize();
            let theta = a.dot(b).clamp(-1.0, 1.0).acos();
            sum += theta * DVec3::Y.dot(a.cross(b).normalize());
        }
        let e = 0.5 * sum.abs();
        let want = albedo / std::f64::consts::PI * e;
        let got = img.get(px, py)[1] as f64;
        assert!(
            (got / want - 1.0).abs() < 0.02,
            "pixel ({px}, {py}): {got} vs analytic {want}"
        );
        checked += 1;
    }
    assert_eq!(checked, 4);
}

#[test]
fn mirror_footprint_is_small_and_moves_with_the_reflection() {
    let mut scene = Scene::plain_floor([0.5; 3], 0.3);
    scene.objects.push(Object {
        name: "flat mirror".into(),
        shape: Shape::Box {
            center: [0.0, -0.07, 0.0],
            half_size: [0.12, 0.03, 0.12],
            yaw_deg: 0.0,
        },
        bsdf: Bsdf::Metal {
            f0: [0.95; 3],
            roughness: 0.01,
        },
    });
    let cube = small_cube();
    let t = Transport::precompute(&scene, &cube, &opts()).unwrap();
    let back = cube.side(Side::Back).unwrap().monitor.clone();
    // Mirror pixels whose centre ray the mirror sends well inside the back
    // monitor, spread over the mirror.
    let predicted = |px: usize, py: usize| {
        let (o, d) = cube.camera.ray(px as f64 + 0.5, py as f64 + 0.5);
        let hit = scene.intersect(o, d, f64::INFINITY)?;
        let r = d - hit.normal * (2.0 * d.dot(hit.normal));
        let (_, mx, my) = back.intersect(hit.point, r)?;
        (mx > 12.0 && mx < 116.0 && my > 12.0 && my < 84.0).then_some((mx, my))
    };
    let candidates: Vec<(usize, usize)> = (0..48)
        .flat_map(|y| (0..64).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            t.materials()[y * 64 + x] == Material::Mirror && predicted(x, y).is_some()
        })
        .collect();
    assert!(
        candidates.len() > 20,
        "{} mirror pixels see the back monitor",
        candidates.len()
    );
    let picks = [
        candidates[0],
        candidates[candidates.len() / 2],
        candidates[candidates.len() - 1],
    ];
    let mut tested = 0;
    for (px, py) in picks {
        let fp = t.footprint(px, py, Side::Back).unwrap();
        let total: f64 = fp.iter().map(|e| e.weight[1] as f64).sum();
        assert!(
            total > 0.5,
            "pixel ({px},{py}) sees little of the back monitor: {total}"
        );
        let (mut cx, mut cy) = (0.0, 0.0);
        for e in fp {
            let w = e.weight[1] as f64 / total;
            cx += w * ((e.pixel % 128) as f64 + 0.5);
            cy += w * ((e.pixel / 128) as f64 + 0.5);
        }
        let spread = fp
            .iter()
            .map(|e| {
                let (x, y) = ((e.pixel % 128) as f64 + 0.5, (e.pixel / 128) as f64 + 0.5);
                e.weight[1] as f64 / total * ((x - cx).powi(2) + (y - cy).powi(2))
            })
            .sum::<f64>()
            .sqrt();
        assert!(
            spread < 8.0,
            "pixel ({px},{py}) footprint spread {spread} px"
        );
        // Where the mirror sends the pixel's centre ray.
        let (mx, my) = predicted(px, py).unwrap();
        assert!(
            (mx - cx).abs() < 2.5 && (my - cy).abs() < 2.5,
            "pixel ({px},{py}): footprint centre ({cx:.1},{cy:.1}), mirror predicts ({mx:.1},{my:.1})"
        );
        // Nearly all the weight lies near the prediction (GGX has long but
        // thin tails).
        let near: f64 = fp
            .iter()
            .filter(|e| {
                let (x, y) = ((e.pixel % 128) as f64, (e.pixel / 128) as f64);
                (x - mx).abs() < 16.0 && (y - my).abs() < 16.0
            })
            .map(|e| e.weight[1] as f64)
            .sum();
        assert!(
            near > 0.95 * total,
            "only {near} of {total} near the reflection"
        );
        tested += 1;
    }
    assert_eq!(tested, 3);
}

#[test]
fn caustic_under_the_glass_is_brighter_than_the_floor_beside_it() {
    let t = uniform_transport();
    let scene = uniform_floor_scene();
    let (centre, radius) = match scene.objects[2].shape {
        Shape::Sphere { center, radius } => (center, radius),
        _ => unreachable!("the default scene's third object is the glass sphere"),
    };
    let white = t.solid_picture(Side::Top, [1.0; 3]).unwrap();
    let img = t.render(Side::Top, &white).unwrap();
    let cam = &t.hemicube().camera;
    let (mut under, mut beside) = (Vec::new(), Vec::new());
    for y in 0..48 {
        for x in 0..64 {
            let (o, d) = cam.ray(x as f64 + 0.5, y as f64 + 0.5);
            let Some(hit) = scene.intersect(o, d, f64::INFINITY) else {
                continue;
            };
            if hit.object.is_some() {
                continue;
            }
            let r = ((hit.point.x - centre[0]).powi(2) + (hit.point.z - centre[2]).powi(2)).sqrt();
            let m = t.materials()[y * 64 + x];
            let v = img.get(x, y)[1] as f64;
            if r < 0.7 * radius && m == Material::Caustic {
                under.push(v);
            } else if r > 2.5 * radius && r < 4.0 * radius && m == Material::Diffuse {
                beside.push(v);
            }
        }
    }
    assert!(
        under.len() >= 3 && beside.len() >= 20,
        "{} under, {} beside",
        under.len(),
        beside.len()
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (c, f) = (mean(&under), mean(&beside));
    assert!(c > 1.2 * f, "caustic {c} vs floor beside it {f}");
}

#[test]
fn shadowed_floor_receives_less() {
    // The same floor points with and without the objects that shade them.
    let t = uniform_transport();
    let mut bare_scene = uniform_floor_scene();
    bare_scene.objects.clear();
    let bare = Transport::precompute(&bare_scene, &small_cube(), &opts()).unwrap();
    let all_white = |t: &Transport| {
        let pics: Vec<(Side, Vec<[f32; 3]>)> = Side::ALL
            .iter()
            .map(|&s| (s, t.solid_picture(s, [1.0; 3]).unwrap()))
            .collect();
        let refs: Vec<(Side, &[[f32; 3]])> = pics.iter().map(|(s, p)| (*s, p.as_slice())).collect();
        t.render_all(&refs).unwrap()
    };
    let (img, bare_img) = (all_white(t), all_white(&bare));
    let ratio = |m: Material| {
        let r: Vec<f64> = (0..img.data.len())
            .filter(|&i| t.materials()[i] == m && bare_img.data[i][1] > 0.0)
            .map(|i| img.data[i][1] as f64 / bare_img.data[i][1] as f64)
            .collect();
        (r.iter().sum::<f64>() / r.len().max(1) as f64, r.len())
    };
    let (shadowed, n_s) = ratio(Material::Shadowed);
    let (lit, n_d) = ratio(Material::Diffuse);
    assert!(n_s > 10 && n_d > 100, "{n_s} shadowed, {n_d} lit pixels");
    assert!(
        shadowed < 0.9,
        "shadowed points keep {shadowed} of their light"
    );
    assert!(shadowed < lit - 0.05, "shadowed {shadowed} vs lit {lit}");
}

#[test]
fn deterministic_for_a_seed() {
    let mut cube = small_cube();
    cube.camera.width = 16;
    cube.camera.height = 12;
    let o = opts();
    let a = Transport::precompute(&Scene::default_scene(), &cube, &o).unwrap();
    let b = Transport::precompute(&Scene::default_scene(), &cube, &o).unwrap();
    let c = Transport::precompute(
        &Scene::default_scene(),
        &cube,
        &TransportOptions { seed: 99, ..o },
    )
    .unwrap();
    let pic = random_picture(128 * 96, 3);
    let ra = a.render(Side::Back, &pic).unwrap();
    assert_eq!(ra.data, b.render(Side::Back, &pic).unwrap().data);
    assert_ne!(ra.data, c.render(Side::Back, &pic).unwrap().data);
    assert_eq!(a.materials(), b.materials());
}

#[test]
fn ground_truth_is_the_transport_of_the_projection() {
    let t = default_transport();
    let env = vlab::envmaps::sky_with_sun(128, 64).unwrap();
    let gt = t.ground_truth(&env, 0.4, 0.5).unwrap();
    assert!(gt.all_finite());
    let mut manual = hemi::RgbImage::new(64, 48);
    for s in &t.hemicube().sides {
        let pic = env.project_onto(&s.monitor, 0.4, 0.5);
        let r = t.render(s.side, &pic).unwrap();
        for (m, p) in manual.data.iter_mut().zip(&r.data) {
            for c in 0..3 {
                m[c] += p[c];
            }
        }
    }
    for (a, b) in gt.data.iter().zip(&manual.data) {
        for c in 0..3 {
            assert!((a[c] - b[c]).abs() <= 1e-5 * b[c].abs() + 1e-12);
        }
    }
    assert!(gt.data.iter().any(|p| p[1] > 0.0));
    assert!(t.ground_truth(&env, f64::NAN, 1.0).is_err());
}

#[test]
fn monitor_view_shows_the_screen_and_bad_pictures_are_refused() {
    let t = default_transport();
    let (w, h) = (128usize, 96usize);
    // A horizontal ramp: left half 0.25, right half 1.0.
    let pic: Vec<[f32; 3]> = (0..w * h)
        .map(|i| if i % w < w / 2 { [0.25; 3] } else { [1.0; 3] })
        .collect();
    let view = t.monitor_view(Side::Left, &pic).unwrap();
    let (lx, ly) = t.monitor_view_position(Side::Left, 20.0, 40.0).unwrap();
    let (rx, ry) = t.monitor_view_position(Side::Left, 100.0, 40.0).unwrap();
    assert!((view.get(lx as usize, ly as usize)[0] - 0.25).abs() < 1e-5);
    assert!((view.get(rx as usize, ry as usize)[0] - 1.0).abs() < 1e-5);
    assert_eq!(view.get(0, 0), [0.0; 3]);
    // Area means: the frame's total equals the screen's total times scale^2.
    let total: f64 = view.data.iter().map(|p| p[0] as f64).sum();
    let scale = 0.9 * (64.0f64 / 128.0).min(48.0 / 96.0);
    let want: f64 = pic.iter().map(|p| p[0] as f64).sum::<f64>() * scale * scale;
    assert!((total / want - 1.0).abs() < 1e-4, "{total} vs {want}");
    let e = t.render(Side::Top, &pic[..100]).unwrap_err().to_string();
    assert!(e.contains("top") && e.contains("12288"), "{e}");
    let mut nan = pic.clone();
    nan[5][1] = f32::NAN;
    assert!(t.render(Side::Top, &nan).is_err());
}

#[test]
fn reflectance_function_reproduces_render() {
    let t = default_transport();
    let pic = random_picture(128 * 96, 8);
    let img = t.render(Side::Right, &pic).unwrap();
    for (x, y) in [(10, 10), (40, 30), (32, 20)] {
        let f = t.reflectance_function(x, y, Side::Right).unwrap();
        let v: f64 = f
            .iter()
            .zip(&pic)
            .map(|(a, b)| a[1] as f64 * b[1] as f64)
            .sum();
        let want = img.get(x, y)[1] as f64;
        assert!(
            (v - want).abs() <= 1e-4 * want.abs() + 1e-9,
            "{v} vs {want}"
        );
    }
}

#[test]
fn shipped_scene_file_is_the_default_scene() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/default.toml");
    let scene = Scene::load(&path).unwrap();
    assert_eq!(scene, Scene::default_scene());
}

#[test]
fn bad_options_and_sizes_are_refused_with_the_field_named() {
    let cube = small_cube();
    let bad = TransportOptions {
        cells: [0, 12],
        ..TransportOptions::quick()
    };
    let e = Transport::precompute(&Scene::default_scene(), &cube, &bad)
        .unwrap_err()
        .to_string();
    assert!(e.contains("transport.cells"), "{e}");
    let bad = TransportOptions {
        caustic_rays: 5000,
        ..TransportOptions::quick()
    };
    let e = Transport::precompute(&Scene::default_scene(), &cube, &bad)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("transport.caustic_rays") && e.contains("5000"),
        "{e}"
    );
    let mut scene = Scene::default_scene();
    scene.floor.albedo = [1.5, 0.0, 0.0];
    let e = Transport::precompute(&scene, &cube, &TransportOptions::quick())
        .unwrap_err()
        .to_string();
    assert!(e.contains("floor.albedo"), "{e}");
    let t = default_transport();
    assert!(t.footprint(64, 0, Side::Top).is_err());
    let mut one_side = small_cube();
    one_side.sides.retain(|s| s.side == Side::Back);
    let t1 = Transport::precompute(
        &Scene::default_scene(),
        &one_side,
        &TransportOptions::quick(),
    )
    .unwrap();
    let e = t1
        .render(Side::Top, &[[0.0; 3]; 4])
        .unwrap_err()
        .to_string();
    assert!(e.contains("top") && e.contains("back"), "{e}");
}

/// A lone rough metal sphere over a black floor: every camera pixel on it
/// sees the monitors only through one GGX bounce.
fn rough_sphere_scene() -> Scene {
    Scene {
        floor: vlab::scene::Floor {
            albedo: [0.0; 3],
            ..Scene::plain_floor([0.0; 3], 0.3).floor
        },
        objects: vec![Object {
            name: "rough sphere".into(),
            shape: Shape::Sphere {
                center: [0.0, -0.02, 0.0],
                radius: 0.07,
            },
            bsdf: Bsdf::Metal {
                f0: [0.9, 0.7, 0.4],
                roughness: 0.25,
            },
        }],
    }
}

#[test]
fn rough_metal_next_event_estimate_agrees_with_the_sampled_lobe() {
    // The transport estimates a rough pixel mostly by next-event
    // estimation into the cells, weighted against its lobe samples. Here
    // the same pixels are estimated the plain way, sampling the lobe alone
    // (many samples, the picture looked up where each ray lands), under a
    // picture constant within each cell so the two see the same light.
    let scene = rough_sphere_scene();
    let cube = small_cube();
    let t = Transport::precompute(
        &scene,
        &cube,
        &TransportOptions {
            samples: 8,
            specular_samples: 32,
            bounce_samples: 1,
            progress: false,
            ..Default::default()
        },
    )
    .unwrap();
    let mut rng = vlab::Rng::new(11);
    let pictures: Vec<(Side, Vec<[f32; 3]>)> = cube
        .sides
        .iter()
        .map(|s| {
            let grid = t.cell_grid(s.side).unwrap();
            let levels: Vec<f32> = (0..grid.n_cells())
                .map(|_| (0.2 + 2.0 * rng.uniform()) as f32)
                .collect();
            let (w, h) = (s.monitor.px_w, s.monitor.px_h);
            let pic = (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .map(|(x, y)| [levels[grid.cell_of(x, y)]; 3])
                .collect();
            (s.side, pic)
        })
        .collect();
    let refs: Vec<(Side, &[[f32; 3]])> = pictures.iter().map(|(s, p)| (*s, p.as_slice())).collect();
    let img = t.render_all(&refs).unwrap();
    let f0 = [0.9, 0.7, 0.4];
    let (mut sum_t, mut sum_mc, mut pixels) = (0.0, 0.0, 0);
    for y in (2..46).step_by(3) {
        for x in (2..62).step_by(3) {
            if t.materials()[y * 64 + x] != Material::Glossy {
                continue;
            }
            // Near the silhouette the lobe's own samples are the noisy
            // estimate (grazing weights up to 2 / alpha): leave those out.
            let (o, d) = cube.camera.ray(x as f64 + 0.5, y as f64 + 0.5);
            match scene.intersect(o, d, f64::INFINITY) {
                Some(h) if h.object.is_some() && -d.dot(h.normal) > 0.5 => {}
                _ => continue,
            }
            // The plain estimate: jittered camera rays, lobe samples.
            let n = 20000;
            let mut mc = 0.0;
            for _ in 0..n {
                let (o, d) = cube
                    .camera
                    .ray(x as f64 + rng.uniform(), y as f64 + rng.uniform());
                let Some(hit) = scene.intersect(o, d, f64::INFINITY) else {
                    continue;
                };
                if hit.object.is_none() {
                    continue;
                }
                let Some(sc) = vlab::scene::sample_metal(d, hit.normal, f0, 0.25, &mut rng) else {
                    continue;
                };
                let p = hit.point + sc.dir * 1e-6;
                let t_scene = scene
                    .intersect(p, sc.dir, f64::INFINITY)
                    .map_or(f64::INFINITY, |h| h.t);
                let best = cube
                    .sides
                    .iter()
                    .zip(&pictures)
                    .filter_map(|(s, (_, pic))| {
                        let (tm, mx, my) = s.monitor.intersect(p, sc.dir)?;
                        let (mx, my) = (
                            (mx as u32).min(s.monitor.px_w - 1),
                            (my as u32).min(s.monitor.px_h - 1),
                        );
                        Some((tm, pic[(my * s.monitor.px_w + mx) as usize][1]))
                    })
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                if let Some((tm, level)) = best {
                    if tm < t_scene {
                        mc += sc.weight.y * f64::from(level) / n as f64;
                    }
                }
            }
            let tv = f64::from(img.get(x, y)[1]);
            assert!(
                (tv - mc).abs() < 0.2 * mc + 0.002,
                "pixel ({x},{y}): transport {tv} vs sampled lobe {mc}"
            );
            sum_t += tv;
            sum_mc += mc;
            pixels += 1;
        }
    }
    assert!(pixels >= 15, "{pixels} glossy pixels");
    assert!(
        (sum_t / sum_mc - 1.0).abs() < 0.03,
        "transport {sum_t} vs sampled lobe {sum_mc} over {pixels} pixels"
    );
}

#[test]
fn aimed_caustic_rays_change_the_noise_not_the_light() {
    // Rays aimed at the mirror and glass objects from each floor point
    // estimate the same caustics as the bounce rays do by chance: the same
    // mean light on the caustic and diffuse floor, and two seeds closer.
    let cube = small_cube();
    let under = |caustic_rays: u32, bounce_samples: u32, seed: u64| {
        let t = Transport::precompute(
            &uniform_floor_scene(),
            &cube,
            &TransportOptions {
                samples: 2,
                specular_samples: 8,
                bounce_samples,
                caustic_rays,
                seed,
                progress: false,
                ..Default::default()
            },
        )
        .unwrap();
        let white = t.solid_picture(Side::Top, [1.0; 3]).unwrap();
        (t.render(Side::Top, &white).unwrap(), t.materials().to_vec())
    };
    let (plain, materials) = under(0, 4, 1);
    let (plain2, _) = under(0, 4, 2);
    let (aimed, _) = under(16, 4, 1);
    let (aimed2, _) = under(16, 4, 2);
    // The reference: many more bounce rays, none aimed.
    let (many, _) = under(0, 96, 3);
    let caustic: Vec<usize> = (0..64 * 48)
        .filter(|&i| materials[i] == Material::Caustic)
        .collect();
    assert!(caustic.len() >= 10, "{} caustic pixels", caustic.len());
    let total = |img: &hemi::RgbImage, px: &[usize]| -> f64 {
        px.iter().map(|&i| f64::from(img.data[i][1])).sum()
    };
    let diff = |a: &hemi::RgbImage, b: &hemi::RgbImage, px: &[usize]| -> f64 {
        px.iter()
            .map(|&i| (f64::from(a.data[i][1]) - f64::from(b.data[i][1])).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let floor: Vec<usize> = (0..64 * 48)
        .filter(|&i| matches!(materials[i], Material::Caustic | Material::Diffuse))
        .collect();
    for (name, px, tol) in [("floor", &floor, 0.02), ("caustic", &caustic, 0.04)] {
        let reference = total(&many, px);
        let aimed = 0.5 * (total(&aimed, px) + total(&aimed2, px));
        assert!(
            (aimed / reference - 1.0).abs() < tol,
            "{name} light {aimed} aimed vs {reference} with many bounce rays"
        );
    }
    let (noise_plain, noise_aimed) = (
        diff(&plain, &plain2, &caustic),
        diff(&aimed, &aimed2, &caustic),
    );
    assert!(
        noise_aimed < 0.6 * noise_plain,
        "seed-to-seed difference on the caustic {noise_aimed} aimed vs {noise_plain} by chance"
    );
}
