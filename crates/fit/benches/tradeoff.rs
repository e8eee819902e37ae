//! The trade between accuracy and cost, on synthetic scenes whose
//! reflectance functions are not rectangles (Gaussian blobs, stretched
//! rotated lobes, diffuse, dark), relit under three environment maps (a sky
//! with a sun 10^5 times brighter, a studio, an interior) and compared with
//! the exact ground truth.
//!
//! `cargo bench -p fit --bench tradeoff` prints two tables and writes
//! `docs/img/fit-error-vs-time.png` and `docs/img/fit-error-vs-photos.png`.

use fit::synth::{small_side, Class, SynthScene};
use fit::{FitOptions, Method, ReflectanceField, Step};
use hemi::{EnvMap, Hemicube, PatternSet, Side};
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::time::Instant;

const MON: (u32, u32) = (128, 96);
const CAM: (usize, usize) = (30, 20);

fn envmaps() -> Vec<(&'static str, EnvMap)> {
    let (w, h) = (128usize, 64usize);
    let mut maps = Vec::new();
    let mut sky = vec![[0.0f32; 3]; w * h];
    let mut studio = sky.clone();
    let mut interior = sky.clone();
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
            sky[y * w + x] = if v < 0.5 {
                [0.4 + v, 0.6 + 0.5 * v, 1.0]
            } else {
                [0.2, 0.18, 0.15]
            };
            let soft = |cu: f32, cv: f32| {
                if (u - cu).abs() < 0.06 && (v - cv).abs() < 0.1 {
                    40.0
                } else {
                    0.0
                }
            };
            let s = 0.05 + soft(0.42, 0.4) + soft(0.6, 0.3);
            studio[y * w + x] = [s, s, s * 0.95];
            let window = if ((u * 8.0).fract() < 0.3) && (0.3..0.5).contains(&v) {
                8.0
            } else {
                0.0
            };
            interior[y * w + x] = [
                0.5 + 0.4 * u + window,
                0.35 + 0.2 * v + window,
                0.2 + window,
            ];
        }
    }
    // The sun: 1e5 times the sky, a little above the horizon behind the object.
    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
        sky[(24 + dy) * w + 66 + dx] = [1e5, 9.5e4, 9e4];
    }
    maps.push(("sky+sun", EnvMap::new(w, h, sky).unwrap()));
    maps.push(("studio", EnvMap::new(w, h, studio).unwrap()));
    maps.push(("interior", EnvMap::new(w, h, interior).unwrap()));
    maps
}

struct Case {
    scene: SynthScene,
    truths: Vec<hemi::RgbImage>,
    maps: Vec<(&'static str, EnvMap)>,
    cube: Hemicube,
}

impl Case {
    fn new(grid: u32) -> Case {
        let side = small_side(Side::Back, MON.0, MON.1, grid);
        let scene = SynthScene::bands(side.clone(), CAM.0, CAM.1, 11);
        let maps = envmaps();
        let truths = maps
            .iter()
            .map(|(_, m)| scene.ground_truth(&m.project_onto(&side.monitor, 0.0, 1.0)))
            .collect();
        let cube = Hemicube {
            sides: vec![side],
            ..Hemicube::default()
        };
        Case {
            scene,
            truths,
            maps,
            cube,
        }
    }

    /// Fits from the synthetic photographs; returns the field and CPU-ish seconds.
    fn fit(&self, set: PatternSet, opts: &FitOptions) -> (ReflectanceField, f64) {
        let basis = fit::basis::PatternBasis::new(set);
        let side = &self.scene.side;
        let mut patches = Vec::new();
        let mut secs = 0.0;
        for p in 0..side.grid.n_patches() {
            let imgs = self.scene.patch_images(set, p, 2e-3, 1e-6, 5);
            let refs: Vec<&hemi::RgbImage> = imgs.iter().collect();
            let frame = fit::support::PatchFrame::of(&side.patch_rect(p));
            let t = Instant::now();
            patches.push(fit::worker::fit_patch_images(&basis, frame, opts, &refs));
            secs += t.elapsed().as_secs_f64();
        }
        let mut histogram = fit::Histogram::default();
        for p in &patches {
            histogram.add_patch(p, CAM.0 * CAM.1);
        }
        let header = fit::FieldHeader {
            side: side.clone(),
            camera_width: CAM.0 as u32,
            camera_height: CAM.1 as u32,
            pattern_set: set,
            method: opts.method.name(),
            select: opts.select,
            aspect_free: !set.identifies_aspect(),
            histogram,
            source: "tradeoff bench".into(),
        };
        (ReflectanceField { header, patches }, secs)
    }

    /// Relative RMSE per class, averaged over the maps (RMS over maps).
    fn errors(&self, field: &ReflectanceField) -> BTreeMap<Class, f64> {
        let mut acc: BTreeMap<Class, (f64, f64)> = BTreeMap::new();
        for ((_, map), truth) in self.maps.iter().zip(&self.truths) {
            let img = fit::relight(std::slice::from_ref(field), &self.cube, map, 0.0, 1.0).unwrap();
            assert!(img.all_finite());
            let mut per: BTreeMap<Class, (f64, f64)> = BTreeMap::new();
            for (i, (a, b)) in img.data.iter().zip(&truth.data).enumerate() {
                let e = per.entry(self.scene.pixels[i].0).or_default();
                for c in 0..3 {
                    e.0 += (a[c] as f64 - b[c] as f64).powi(2);
                    e.1 += (b[c] as f64).powi(2);
                }
            }
            for (class, (num, den)) in per {
                let rel = if den > 0.0 {
                    (num / den).sqrt()
                } else {
                    num.sqrt()
                };
                let e = acc.entry(class).or_default();
                e.0 += rel * rel;
                e.1 += 1.0;
            }
        }
        acc.into_iter()
            .map(|(c, (s, n))| (c, (s / n).sqrt()))
            .collect()
    }
}

fn main() {
    let out_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/img");
    std::fs::create_dir_all(&out_dir).unwrap();
    let classes = [Class::Diffuse, Class::Glossy, Class::Mirror, Class::Glass];

    println!(
        "## Error against fit time (4x4 grid, {}x{} monitor, {}x{} camera, 3 maps incl. sun)",
        MON.0, MON.1, CAM.0, CAM.1
    );
    println!("relative RMSE of the relit image per class (dark pixels: absolute, all zero for every method)\n");
    println!("| set | method | fit s | diffuse | glossy | mirror | glass | all |");
    println!("|---|---|---|---|---|---|---|---|");
    let case = Case::new(4);
    let mut points: Vec<(String, f64, f64)> = Vec::new();
    let runs: Vec<(PatternSet, FitOptions)> = vec![
        (
            PatternSet::Report9,
            FitOptions::with_method(Method::Lightstage),
        ),
        (
            PatternSet::Report9,
            FitOptions::with_method(Method::Paper(Step::Pixels(1))),
        ),
        (
            PatternSet::Report9,
            FitOptions::with_method(Method::Paper(Step::Pixels(2))),
        ),
        (
            PatternSet::Report9,
            FitOptions::with_method(Method::Paper(Step::Fraction(0.05))),
        ),
        (
            PatternSet::Report9,
            FitOptions::with_method(Method::Paper(Step::Fraction(0.10))),
        ),
        (PatternSet::Report9, FitOptions::with_method(Method::Fast)),
        (
            PatternSet::Report9,
            FitOptions {
                polish: 1,
                ..FitOptions::default()
            },
        ),
        (
            PatternSet::Report9,
            FitOptions {
                select: true,
                ..FitOptions::default()
            },
        ),
        (
            PatternSet::Moments11,
            FitOptions::with_method(Method::Paper(Step::Pixels(1))),
        ),
        (PatternSet::Moments11, FitOptions::with_method(Method::Fast)),
        (
            PatternSet::Moments11,
            FitOptions {
                select: true,
                ..FitOptions::default()
            },
        ),
    ];
    for (set, opts) in &runs {
        let (field, secs) = case.fit(*set, opts);
        let errs = case.errors(&field);
        let all =
            (classes.iter().map(|c| errs[c].powi(2)).sum::<f64>() / classes.len() as f64).sqrt();
        let mut label = opts.method.name();
        if opts.select {
            label.push_str("+select");
        }
        if opts.polish > 0 {
            label.push_str("+polish");
        }
        print!("| {set} | {label} | {secs:.3} |");
        for c in &classes {
            print!(" {:.4} |", errs[c]);
        }
        println!(" {all:.4} |");
        points.push((format!("{set} {label}"), secs.max(1e-4), all));
    }

    // A picture: per map, the ground truth, fast (moments11) and the light
    // stage (report9), enlarged 8x.
    {
        let (fast, _) = case.fit(PatternSet::Moments11, &FitOptions::default());
        let (ls, _) = case.fit(
            PatternSet::Report9,
            &FitOptions::with_method(Method::Lightstage),
        );
        let big = |img: &hemi::RgbImage| {
            let k = 8;
            let mut out = hemi::RgbImage::new(img.width * k, img.height * k);
            for y in 0..out.height {
                for x in 0..out.width {
                    out.data[y * out.width + x] = img.get(x / k, y / k);
                }
            }
            out
        };
        let mut items = Vec::new();
        for ((_, map), truth) in case.maps.iter().zip(&case.truths) {
            items.push((big(truth), map));
            for f in [&fast, &ls] {
                let img = fit::relight(std::slice::from_ref(f), &case.cube, map, 0.0, 1.0).unwrap();
                items.push((big(&img), map));
            }
        }
        let sheet = fit::relight::contact_sheet(&items, 3);
        let path = out_dir.join("fit-contact-sheet.png");
        sheet.save(&path).unwrap();
        println!(
            "\ncontact sheet (rows: maps; columns: truth, fast moments11, lightstage): {}",
            path.display()
        );
    }

    println!("\n## Error against number of photographs (fast+select, 3 maps)\n");
    println!("| set | grid | photographs | diffuse | glossy | mirror | glass | all |");
    println!("|---|---|---|---|---|---|---|---|");
    let mut series: BTreeMap<&str, Vec<(f64, f64)>> = BTreeMap::new();
    for grid in [2u32, 4, 8] {
        let case = Case::new(grid);
        for set in PatternSet::ALL {
            let (field, _) = case.fit(
                set,
                &FitOptions {
                    select: true,
                    ..FitOptions::default()
                },
            );
            let errs = case.errors(&field);
            let all = (classes.iter().map(|c| errs[c].powi(2)).sum::<f64>() / classes.len() as f64)
                .sqrt();
            let photos = (grid * grid) as usize * set.patterns().len();
            print!("| {set} | {grid}x{grid} | {photos} |");
            for c in &classes {
                print!(" {:.4} |", errs[c]);
            }
            println!(" {all:.4} |");
            series
                .entry(set.name())
                .or_default()
                .push((photos as f64, all));
        }
    }

    // Plots.
    let path = out_dir.join("fit-error-vs-time.png");
    {
        let root = BitMapBackend::new(&path, (900, 600)).into_drawing_area();
        root.fill(&WHITE).unwrap();
        let tmin = points.iter().map(|p| p.1).fold(f64::MAX, f64::min) / 2.0;
        let tmax = points.iter().map(|p| p.1).fold(0.0, f64::max) * 2.0;
        let emax = points.iter().map(|p| p.2).fold(0.0, f64::max) * 2.0;
        let emin = points.iter().map(|p| p.2).fold(f64::MAX, f64::min) / 2.0;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "relit error vs fit time (4x4 grid, 3 maps)",
                ("sans-serif", 22),
            )
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d((tmin..tmax).log_scale(), (emin..emax).log_scale())
            .unwrap();
        chart
            .configure_mesh()
            .x_desc("fit seconds (log)")
            .y_desc("relative RMSE")
            .draw()
            .unwrap();
        for (i, (label, t, e)) in points.iter().enumerate() {
            let colour = Palette99::pick(i).to_rgba();
            chart
                .draw_series(std::iter::once(Circle::new((*t, *e), 6, colour.filled())))
                .unwrap()
                .label(label.clone())
                .legend(move |(x, y)| Circle::new((x, y), 5, colour.filled()));
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()
            .unwrap();
        root.present().unwrap();
    }
    let path2 = out_dir.join("fit-error-vs-photos.png");
    {
        let root = BitMapBackend::new(&path2, (900, 600)).into_drawing_area();
        root.fill(&WHITE).unwrap();
        let emax = series.values().flatten().map(|p| p.1).fold(0.0, f64::max) * 2.0;
        let emin = series
            .values()
            .flatten()
            .map(|p| p.1)
            .fold(f64::MAX, f64::min)
            / 2.0;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "relit error vs photographs per side (grids 2x2, 4x4, 8x8)",
                ("sans-serif", 22),
            )
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d((10.0f64..1000.0).log_scale(), (emin..emax).log_scale())
            .unwrap();
        chart
            .configure_mesh()
            .x_desc("photographs (log)")
            .y_desc("relative RMSE")
            .draw()
            .unwrap();
        for (i, (name, pts)) in series.iter().enumerate() {
            let colour = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))
                .unwrap()
                .label(name.to_string())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
            chart
                .draw_series(pts.iter().map(|p| Circle::new(*p, 5, colour.filled())))
                .unwrap();
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()
            .unwrap();
        root.present().unwrap();
    }
    println!("\nplots: {} and {}", path.display(), path2.display());
}
