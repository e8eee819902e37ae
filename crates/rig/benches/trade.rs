//! The capture trade: full against adaptive plans, the pattern sets, patch
//! grids 2x2, 4x4 and 8x8, on the virtual lab (`config/rig.sim.toml`: the
//! lab's light transport, CRT and DSLR; 48x36 camera, 64x48 monitors, back
//! and left sides), each captured, merged, fitted and relit by the product
//! and graded against the lab's ground truth (its transport under the same
//! environment projected onto the captured sides' monitors).
//!
//! - `cargo bench -p rig --bench trade`: the default scene, report9 and
//!   moments6, relit under a sky with a sun and stripes, graded over the
//!   whole picture; writes `target/rig-trade.png` and `target/rig-trade.csv`
//!   at the workspace root.
//! - `cargo bench -p rig --bench trade -- --family held-out` (or a list,
//!   `--family 1,3`; `--sets moments6,moments11` and `--grids 3,4` narrow
//!   it, `--monitor 256,192` sets the monitors' resolution): the relit error per photograph on members of the
//!   virtual lab's scene family (`vlab::family`, scene and poses; the
//!   held-out half is members 1, 3, 5 and 7), all three pattern sets, fitted
//!   by plain fast, fast + select, fast + select without the smooth
//!   weight, and fast and fast + select pooled over neighbours (`pool`),
//!   relit under the lab's three maps and
//!   graded over the objects and the floor (pixels that see a monitor or
//!   the dark room left out); writes `target/rig-trade-family.csv` and the
//!   plot, `docs/img/fit-error-per-photograph.png` for the documented run
//!   (`--family held-out`, nothing narrowed) and `target/rig-trade-family.png`
//!   for any other.

use hemi::{EnvMap, Hemicube, PatternSet, Side};
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use rig::{Engine, Outcome, RigConfig, Session};
use std::path::{Path, PathBuf};
use vlab::Material;

const GRIDS: [u32; 3] = [2, 4, 8];

/// The family mode's grids: more points on each curve.
const FAMILY_GRIDS: [u32; 5] = [2, 3, 4, 6, 8];

/// The maps of the family mode (those of fit's `vlab_acceptance`).
const FAMILY_MAPS: [&str; 3] = ["sky_with_sun", "studio", "interior"];

/// The fits of the family mode, by name; the plot shows the second (the
/// accurate configuration).
fn family_fits() -> [(&'static str, fit::FitOptions); 5] {
    let select = fit::FitOptions {
        select: true,
        ..fit::FitOptions::default()
    };
    [
        ("fast", fit::FitOptions::default()),
        ("fast + select", select.clone()),
        (
            "fast + select, no smooth",
            fit::FitOptions {
                smooth: false,
                ..select.clone()
            },
        ),
        (
            "fast + pool",
            fit::FitOptions {
                pool: true,
                ..fit::FitOptions::default()
            },
        ),
        (
            "fast + select + pool",
            fit::FitOptions {
                pool: true,
                ..select
            },
        ),
    ]
}

struct Row {
    member: Option<u64>,
    set: PatternSet,
    grid: u32,
    adaptive: bool,
    photos: u64,
    hours: f64,
    /// Default scene: the whole picture's error under [`env_map`].
    relit_err: f64,
    /// Family only: per fit of [`family_fits`], the RMS over the maps of the
    /// error over objects and floor.
    errors: Vec<f64>,
    /// Family only: plain fast's error per map.
    per_map: Vec<f64>,
    wall_s: f64,
}

/// A sky with a warm sun: a strong, small source over a dim gradient.
fn env_map() -> EnvMap {
    let (w, h) = (128, 64);
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
            let sky = [
                0.2 + 0.3 * (1.0 - v),
                0.25 + 0.3 * (1.0 - v),
                0.4 + 0.4 * (1.0 - v),
            ];
            let d = ((u - 0.55).powi(2) + (v - 0.35).powi(2)).sqrt();
            let sun = if d < 0.05 { 6.0 } else { 0.0 };
            let stripe = if (u * 8.0).fract() < 0.5 { 0.3 } else { 0.0 };
            data.push([
                sky[0] + sun + stripe,
                sky[1] + sun * 0.9,
                sky[2] + sun * 0.7,
            ]);
        }
    }
    EnvMap::new(w, h, data).expect("finite map")
}

/// A family member's scene and poses, written where a configuration can
/// name them.
struct Member {
    index: u64,
    /// Monitor resolution, where it is not the configuration's 64x48.
    monitor: Option<[u32; 2]>,
    scene: PathBuf,
    geometry: PathBuf,
    description: String,
}

impl Member {
    fn write(index: u64, dir: &Path, monitor: Option<[u32; 2]>) -> Member {
        let scene = vlab::family::member(index);
        let cube = vlab::family::poses(index, &Hemicube::default());
        let scene_file = dir.join(format!("member{index}.scene.toml"));
        let geometry = dir.join(format!("member{index}.geometry.toml"));
        std::fs::write(&scene_file, scene.to_toml()).unwrap();
        std::fs::write(&geometry, cube.to_toml()).unwrap();
        let description = scene
            .objects
            .iter()
            .map(|o| o.name.as_str())
            .collect::<Vec<_>>()
            .join(", ");
        Member {
            index,
            monitor,
            scene: scene_file,
            geometry,
            description,
        }
    }
}

fn config(set: PatternSet, grid: u32, adaptive: bool, member: Option<&Member>) -> RigConfig {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/rig.sim.toml"
    ))
    .unwrap();
    let mut text = text
        .replace("grid = [2, 2]", &format!("grid = [{grid}, {grid}]"))
        .replace(
            "pattern_set = \"report9\"",
            &format!("pattern_set = \"{}\"", set.name()),
        )
        .replace("adaptive = true", &format!("adaptive = {adaptive}"));
    if let Some([w, h]) = member.and_then(|m| m.monitor) {
        text = text.replace("monitor = [64, 48]", &format!("monitor = [{w}, {h}]"));
    }
    if let Some(m) = member {
        let quoted = |p: &Path| toml::Value::String(p.display().to_string()).to_string();
        text = text
            .replace(
                "[geometry]\n",
                &format!("[geometry]\nfile = {}\n", quoted(&m.geometry)),
            )
            .replace("[sim]\n", &format!("[sim]\nscene = {}\n", quoted(&m.scene)))
            // The direction rule's predictions for two sides can come within
            // its margin of each other under a member's poses (member 1:
            // agreement 0.95, lead 0.19 of the 0.2 needed); what is measured
            // here is the fit, so the side is checked by its light only.
            .replace("[capture]\n", "[capture]\nside_check = \"light\"\n");
    }
    RigConfig::from_toml_str(&text, Path::new("rig.sim.toml")).unwrap()
}

/// Captures, merges and fits every side of `cfg`; the fields of each fit
/// options, the photographs and camera hours.
fn capture(
    cfg: &RigConfig,
    options: &[fit::FitOptions],
) -> (Vec<Vec<fit::ReflectanceField>>, u64, f64) {
    let dir = tempfile::tempdir_in(if Path::new("/dev/shm").is_dir() {
        "/dev/shm"
    } else {
        "/tmp"
    })
    .unwrap();
    let session = Session::open(dir.path(), cfg).unwrap();
    let mut engine = Engine::new(session, rig::backends::build(cfg).unwrap(), true);
    assert_eq!(engine.run().unwrap(), Outcome::Complete);
    let status = engine.control().status();
    for &side in &cfg.capture.sides {
        rig::merge_side(engine.session(), side).unwrap();
    }
    let dataset = hemi::DatasetReader::open(&dir.path().join("dataset")).unwrap();
    let fields = options
        .iter()
        .map(|o| {
            cfg.capture
                .sides
                .iter()
                .map(|&side| fit::fit_side(&dataset, side, o).unwrap())
                .collect()
        })
        .collect();
    (fields, status.shots_done, status.camera_clock_s / 3600.0)
}

/// The lab's ground truth under `env`: its transport under the map
/// projected onto the captured sides' monitors (the camera photographed
/// through them).
fn truth(cfg: &RigConfig, cube: &Hemicube, env: &EnvMap) -> hemi::RgbImage {
    let lab = rig::backends::lab_of(cfg, cube).unwrap();
    let pictures: Vec<(Side, Vec<[f32; 3]>)> = cfg
        .capture
        .sides
        .iter()
        .map(|&side| {
            let m = &cube.side(side).unwrap().monitor;
            (side, env.project_onto(m, 0.0, 1.0))
        })
        .collect();
    let refs: Vec<(Side, &[[f32; 3]])> = pictures.iter().map(|(s, p)| (*s, p.as_slice())).collect();
    lab.transport.render_all(&refs).unwrap()
}

fn run(set: PatternSet, grid: u32, adaptive: bool, env: &EnvMap) -> Row {
    let cfg = config(set, grid, adaptive, None);
    let wall = std::time::Instant::now();
    let (fields, photos, hours) = capture(&cfg, &[fit::FitOptions::default()]);
    let cube = cfg.hemicube().unwrap();
    let relit = fit::relight(&fields[0], &cube, env, 0.0, 1.0).unwrap();
    let relit_err = vlab::grade::relative_error(&relit, &truth(&cfg, &cube, env).data);
    assert!(
        relit_err.is_finite(),
        "the relit picture or the truth is black"
    );
    Row {
        member: None,
        set,
        grid,
        adaptive,
        photos,
        hours,
        relit_err,
        errors: Vec::new(),
        per_map: Vec::new(),
        wall_s: wall.elapsed().as_secs_f64(),
    }
}

/// Errors over the pixels of `keep`, per map, after one scale for all the
/// maps (the dataset's calibrated white against the monitor's radiance is
/// one constant of the capture, not of a map).
fn masked_errors(relit: &[hemi::RgbImage], truths: &[hemi::RgbImage], keep: &[bool]) -> Vec<f64> {
    let (mut xy, mut xx) = (0.0f64, 0.0f64);
    for (img, t) in relit.iter().zip(truths) {
        for ((p, q), &k) in img.data.iter().zip(&t.data).zip(keep) {
            if k {
                for c in 0..3 {
                    xy += f64::from(p[c]) * f64::from(q[c]);
                    xx += f64::from(p[c]).powi(2);
                }
            }
        }
    }
    let scale = if xx > 0.0 { xy / xx } else { 0.0 };
    relit
        .iter()
        .zip(truths)
        .map(|(img, t)| {
            let (mut num, mut den) = (0.0f64, 0.0f64);
            for ((p, q), &k) in img.data.iter().zip(&t.data).zip(keep) {
                if k {
                    for c in 0..3 {
                        num += (scale * f64::from(p[c]) - f64::from(q[c])).powi(2);
                        den += f64::from(q[c]).powi(2);
                    }
                }
            }
            if den > 0.0 {
                (num / den).sqrt()
            } else {
                f64::INFINITY
            }
        })
        .collect()
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

fn run_member(member: &Member, set: PatternSet, grid: u32, adaptive: bool) -> Row {
    let cfg = config(set, grid, adaptive, Some(member));
    let wall = std::time::Instant::now();
    let options: Vec<fit::FitOptions> = family_fits().into_iter().map(|(_, o)| o).collect();
    let (fields, photos, hours) = capture(&cfg, &options);
    let cube = cfg.hemicube().unwrap();
    let lab = rig::backends::lab_of(&cfg, &cube).unwrap();
    let keep: Vec<bool> = lab
        .transport
        .materials()
        .iter()
        .map(|m| !matches!(m, Material::Monitor | Material::Background))
        .collect();
    let maps: Vec<EnvMap> = FAMILY_MAPS
        .iter()
        .map(|n| vlab::envmaps::by_name(n, 256, 128).unwrap())
        .collect();
    let truths: Vec<hemi::RgbImage> = maps.iter().map(|m| truth(&cfg, &cube, m)).collect();
    let errors: Vec<Vec<f64>> = fields
        .iter()
        .map(|f| {
            let relit: Vec<hemi::RgbImage> = maps
                .iter()
                .map(|m| {
                    let img = fit::relight(f, &cube, m, 0.0, 1.0).unwrap();
                    assert!(img.all_finite(), "NaN or inf in a relit picture");
                    img
                })
                .collect();
            masked_errors(&relit, &truths, &keep)
        })
        .collect();
    Row {
        member: Some(member.index),
        set,
        grid,
        adaptive,
        photos,
        hours,
        relit_err: rms(&errors[0]),
        errors: errors.iter().map(|e| rms(e)).collect(),
        per_map: errors[0].clone(),
        wall_s: wall.elapsed().as_secs_f64(),
    }
}

fn plan_name(adaptive: bool) -> &'static str {
    if adaptive {
        "adaptive"
    } else {
        "full"
    }
}

/// The family's held-out members that the documented run grades.
const HELD_OUT: [u64; 4] = [1, 3, 5, 7];

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let family = args.iter().position(|a| a == "--family").map(|i| {
        match args.get(i + 1).map(String::as_str) {
            Some("held-out") | None => HELD_OUT.to_vec(),
            Some(list) => list
                .split(',')
                .map(|n| n.trim().parse::<u64>().expect("--family: member numbers"))
                .collect(),
        }
    });
    let list = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .map(|v| {
                v.split(',')
                    .map(str::trim)
                    .map(String::from)
                    .collect::<Vec<_>>()
            })
    };
    let sets: Vec<PatternSet> = list("--sets").map_or(PatternSet::ALL.to_vec(), |v| {
        v.iter()
            .map(|n| PatternSet::from_name(n).expect("--sets: pattern set names"))
            .collect()
    });
    let grids: Vec<u32> = list("--grids").map_or(FAMILY_GRIDS.to_vec(), |v| {
        v.iter()
            .map(|n| n.parse().expect("--grids: numbers"))
            .collect()
    });
    let monitor = list("--monitor").map(|v| {
        let n: Vec<u32> = v
            .iter()
            .map(|x| x.parse().expect("--monitor W,H"))
            .collect();
        [n[0], n[1]]
    });
    match family {
        Some(members) => family_main(&members, &sets, &grids, monitor),
        None => default_main(),
    }
}

fn default_main() {
    let env = env_map();
    let mut rows = Vec::new();
    for set in [PatternSet::Report9, PatternSet::Moments6] {
        for grid in GRIDS {
            for adaptive in [false, true] {
                let row = run(set, grid, adaptive, &env);
                eprintln!(
                    "{} {grid}x{grid} {}: done in {:.1} s",
                    set,
                    plan_name(adaptive),
                    row.wall_s
                );
                rows.push(row);
            }
        }
    }
    println!("| pattern set | grid | plan     | photographs | camera hours | relit error (RMS rel.) | saved photos | saved hours |");
    println!("|-------------|------|----------|-------------|--------------|------------------------|--------------|-------------|");
    for pair in rows.chunks(2) {
        let full = &pair[0];
        for r in pair {
            let (dp, dh) = if r.adaptive {
                (
                    format!(
                        "{:.0} %",
                        100.0 * (1.0 - r.photos as f64 / full.photos as f64)
                    ),
                    format!("{:.2}", full.hours - r.hours),
                )
            } else {
                ("".into(), "".into())
            };
            println!(
                "| {:<11} | {}x{}  | {:<8} | {:>11} | {:>12.2} | {:>22.4} | {:>12} | {:>11} |",
                r.set.name(),
                r.grid,
                r.grid,
                plan_name(r.adaptive),
                r.photos,
                r.hours,
                r.relit_err,
                dp,
                dh
            );
        }
    }
    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target");
    std::fs::create_dir_all(&out).unwrap();
    let mut csv = String::from("pattern_set,grid,adaptive,photographs,camera_hours,relit_error\n");
    for r in &rows {
        csv.push_str(&format!(
            "{},{},{},{},{:.4},{:.6}\n",
            r.set.name(),
            r.grid,
            r.adaptive,
            r.photos,
            r.hours,
            r.relit_err
        ));
    }
    std::fs::write(out.join("rig-trade.csv"), csv).unwrap();
    let series: Vec<Series> = [PatternSet::Report9, PatternSet::Moments6]
        .into_iter()
        .flat_map(|set| [false, true].map(|adaptive| (set, adaptive)))
        .map(|(set, adaptive)| Series {
            name: format!("{} {}", set.name(), plan_name(adaptive)),
            colour: colour_of(set, adaptive),
            points: rows
                .iter()
                .filter(|r| r.set == set && r.adaptive == adaptive)
                .map(|r| (r.hours, r.relit_err, format!("{}x{}", r.grid, r.grid)))
                .collect(),
        })
        .collect();
    plot(
        &series,
        "Capture trade: camera hours vs relit error",
        "camera hours",
        &out.join("rig-trade.png"),
        false,
    );
    println!("plot: {}", out.join("rig-trade.png").display());
}

fn family_main(members: &[u64], sets: &[PatternSet], grids: &[u32], monitor: Option<[u32; 2]>) {
    let fits = family_fits();
    let fit_names: Vec<&str> = fits.iter().map(|f| f.0).collect();
    let dir = tempfile::tempdir().unwrap();
    let mut rows = Vec::new();
    for &index in members {
        let member = Member::write(index, dir.path(), monitor);
        println!(
            "# member {index} ({}): {}",
            if vlab::family::held_out(index) {
                "held out"
            } else {
                "tuning half"
            },
            member.description
        );
        for &set in sets {
            for &grid in grids {
                for adaptive in [false, true] {
                    let row = run_member(&member, set, grid, adaptive);
                    eprintln!(
                        "member {index} {set} {grid}x{grid} {}: done in {:.1} s",
                        plan_name(adaptive),
                        row.wall_s
                    );
                    rows.push(row);
                }
            }
        }
    }
    println!("\nRelit error over objects and floor (RMS over the maps {}; relative, after one scale per capture):\n", FAMILY_MAPS.join(", "));
    println!(
        "| member | pattern set | grid | plan | photographs | camera hours | {} | {} (fast) |",
        fit_names.join(" | "),
        FAMILY_MAPS.join(" | ")
    );
    println!(
        "|---|---|---|---|---|---|{}{}",
        "---|".repeat(fits.len()),
        "---|".repeat(FAMILY_MAPS.len())
    );
    let join = |v: &[f64]| {
        v.iter()
            .map(|e| format!("{e:.4}"))
            .collect::<Vec<_>>()
            .join(" | ")
    };
    for r in &rows {
        println!(
            "| {} | {} | {}x{} | {} | {} | {:.2} | {} | {} |",
            r.member.unwrap_or_default(),
            r.set.name(),
            r.grid,
            r.grid,
            plan_name(r.adaptive),
            r.photos,
            r.hours,
            join(&r.errors),
            join(&r.per_map)
        );
    }
    // Over the members: mean photographs, geometric mean error (members'
    // errors differ by their scenes, not by the plan).
    let mut series = Vec::new();
    println!("\nOver members {members:?} (photographs: mean; error: geometric mean):\n");
    println!(
        "| pattern set | plan | grid | photographs | {} |",
        fit_names.join(" | ")
    );
    println!("|---|---|---|---|{}", "---|".repeat(fits.len()));
    for &set in sets {
        for adaptive in [false, true] {
            let mut points = Vec::new();
            for &grid in grids {
                let of: Vec<&Row> = rows
                    .iter()
                    .filter(|r| r.set == set && r.adaptive == adaptive && r.grid == grid)
                    .collect();
                let n = of.len() as f64;
                let photos = of.iter().map(|r| r.photos as f64).sum::<f64>() / n;
                let geo: Vec<f64> = (0..fits.len())
                    .map(|k| (of.iter().map(|r| r.errors[k].ln()).sum::<f64>() / n).exp())
                    .collect();
                println!(
                    "| {} | {} | {grid}x{grid} | {photos:.0} | {} |",
                    set.name(),
                    plan_name(adaptive),
                    join(&geo)
                );
                points.push((photos, geo[1], format!("{grid}x{grid}")));
            }
            series.push(Series {
                name: format!("{} {}", set.name(), plan_name(adaptive)),
                colour: colour_of(set, adaptive),
                points,
            });
        }
    }
    let target = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target");
    std::fs::create_dir_all(&target).unwrap();
    let mut csv = format!(
        "member,pattern_set,grid,adaptive,photographs,camera_hours,{}\n",
        fit_names
            .iter()
            .map(|n| format!("relit_error {n}"))
            .collect::<Vec<_>>()
            .join(",")
    );
    for r in &rows {
        csv.push_str(&format!(
            "{},{},{},{},{},{:.4},{}\n",
            r.member.unwrap_or_default(),
            r.set.name(),
            r.grid,
            r.adaptive,
            r.photos,
            r.hours,
            r.errors
                .iter()
                .map(|e| format!("{e:.6}"))
                .collect::<Vec<_>>()
                .join(",")
        ));
    }
    std::fs::write(target.join("rig-trade-family.csv"), csv).unwrap();
    // Only the documented run (the held-out members, every set and grid,
    // the default monitors) replaces the docs' picture; a narrowed one
    // would leave docs/fit.md showing a partial curve.
    let full = members == HELD_OUT
        && sets == PatternSet::ALL.as_slice()
        && grids == FAMILY_GRIDS.as_slice()
        && monitor.is_none();
    let png = if full {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/img/fit-error-per-photograph.png")
    } else {
        target.join("rig-trade-family.png")
    };
    plot(
        &series,
        &format!("Relit error per photograph, family members {members:?} (fast + select)"),
        "photographs (mean over members; logarithmic)",
        &png,
        true,
    );
    println!("\nplot: {}", png.display());
}

struct Series {
    name: String,
    colour: RGBColor,
    /// (x, relit error, label)
    points: Vec<(f64, f64, String)>,
}

fn colour_of(set: PatternSet, adaptive: bool) -> RGBColor {
    match (set, adaptive) {
        (PatternSet::Report9, false) => RED,
        (PatternSet::Report9, true) => MAGENTA,
        (PatternSet::Moments6, false) => BLUE,
        (PatternSet::Moments6, true) => CYAN,
        (PatternSet::Moments11, false) => RGBColor(0, 140, 0),
        (PatternSet::Moments11, true) => RGBColor(150, 200, 0),
    }
}

/// Draws `series` on linear axes, or with `log_x` on a logarithmic x axis
/// from the least x.
fn plot(series: &[Series], caption: &str, x_desc: &str, path: &Path, log_x: bool) {
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).unwrap();
    let all = series.iter().flat_map(|s| &s.points);
    let max_x = all.clone().map(|p| p.0).fold(0.0, f64::max) * 1.1;
    let min_x = all.clone().map(|p| p.0).fold(f64::INFINITY, f64::min) * 0.9;
    let max_e = all.map(|p| p.1).fold(0.0, f64::max) * 1.2;
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(caption, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60);
    if log_x {
        let mut chart = builder
            .build_cartesian_2d(
                (min_x.max(1.0)..max_x.max(2.0)).log_scale(),
                0.0..max_e.max(1e-3),
            )
            .unwrap();
        draw_series(&mut chart, x_desc, series);
    } else {
        let mut chart = builder
            .build_cartesian_2d(0.0..max_x.max(0.1), 0.0..max_e.max(1e-3))
            .unwrap();
        draw_series(&mut chart, x_desc, series);
    }
    root.present().unwrap();
}

/// The mesh, each series' line, points and labels, and the legend.
fn draw_series<'a, X>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, Cartesian2d<X, RangedCoordf64>>,
    x_desc: &str,
    series: &[Series],
) where
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("relit error (RMS, relative)")
        .draw()
        .unwrap();
    for s in series {
        let colour = s.colour;
        let pts: Vec<(f64, f64)> = s.points.iter().map(|p| (p.0, p.1)).collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
            .unwrap()
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))
            .unwrap();
        for p in &s.points {
            chart
                .draw_series(std::iter::once(Text::new(
                    p.2.clone(),
                    (p.0, p.1),
                    ("sans-serif", 13),
                )))
                .unwrap();
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .unwrap();
}
