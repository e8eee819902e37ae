//! The capture trade: full against adaptive plans, both pattern sets,
//! patch grids 2x2, 4x4 and 8x8, on the virtual lab (`config/rig.sim.toml`:
//! the default scene's light transport, CRT and DSLR; 48x36 camera, 64x48
//! monitors, back and left sides): photographs, camera hours and relit
//! error against the lab's ground truth (its transport under the same
//! environment projected onto the captured sides' monitors), as a table
//! and a plot.
//!
//! `cargo bench -p rig --bench trade` (writes `target/rig-trade.png` and
//! `target/rig-trade.csv` at the workspace root).

use hemi::{EnvMap, PatternSet, Side};
use plotters::prelude::*;
use rig::{Engine, Outcome, RigConfig, Session};
use std::path::Path;

struct Row {
    set: PatternSet,
    grid: u32,
    adaptive: bool,
    photos: u64,
    hours: f64,
    relit_err: f64,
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

fn run(set: PatternSet, grid: u32, adaptive: bool, env: &EnvMap) -> Row {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/rig.sim.toml"
    ))
    .unwrap();
    let text = text
        .replace("grid = [2, 2]", &format!("grid = [{grid}, {grid}]"))
        .replace(
            "pattern_set = \"report9\"",
            &format!("pattern_set = \"{}\"", set.name()),
        )
        .replace("adaptive = true", &format!("adaptive = {adaptive}"));
    let cfg = RigConfig::from_toml_str(&text, Path::new("rig.sim.toml")).unwrap();
    let dir = tempfile::tempdir_in(if std::path::Path::new("/dev/shm").is_dir() {
        "/dev/shm"
    } else {
        "/tmp"
    })
    .unwrap();
    let wall = std::time::Instant::now();
    let session = Session::open(dir.path(), &cfg).unwrap();
    let mut engine = Engine::new(session, rig::backends::build(&cfg).unwrap(), true);
    assert_eq!(engine.run().unwrap(), Outcome::Complete);
    let status = engine.control().status();
    let cube = cfg.hemicube().unwrap();
    let mut fields = Vec::new();
    for &side in &cfg.capture.sides {
        rig::merge_side(engine.session(), side).unwrap();
    }
    let ds = dir.path().join("dataset");
    let dataset = hemi::DatasetReader::open(&ds).unwrap();
    for &side in &cfg.capture.sides {
        fields.push(fit::fit_side(&dataset, side, &fit::FitOptions::default()).unwrap());
    }
    let relit = fit::relight(&fields, &cube, env, 0.0, 1.0).unwrap();
    // The truth: the same lab's transport under the map projected onto the
    // captured sides' monitors (the camera photographed through it).
    let lab = rig::backends::lab_of(&cfg, &cube).unwrap();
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
    let truth = lab.transport.render_all(&refs).unwrap();
    let relit_err = vlab::grade::relative_error(&relit, &truth.data);
    assert!(
        relit_err.is_finite(),
        "the relit picture or the truth is black"
    );
    Row {
        set,
        grid,
        adaptive,
        photos: status.shots_done,
        hours: status.camera_clock_s / 3600.0,
        relit_err,
        wall_s: wall.elapsed().as_secs_f64(),
    }
}

fn main() {
    let env = env_map();
    let mut rows = Vec::new();
    for set in [PatternSet::Report9, PatternSet::Moments6] {
        for grid in [2, 4, 8] {
            for adaptive in [false, true] {
                let row = run(set, grid, adaptive, &env);
                eprintln!(
                    "{} {grid}x{grid} {}: done in {:.1} s",
                    set,
                    if adaptive { "adaptive" } else { "full" },
                    row.wall_s
                );
                rows.push(row);
            }
        }
    }
    println!("| pattern set | grid | plan     | photographs | camera hours | relit error (RMS rel.) | saved photos | saved hours |");
    println!("|-------------|------|----------|-------------|--------------|------------------------|--------------|-------------|");
    for pair in rows.chunks(2) {
        let (full, ad) = (&pair[0], &pair[1]);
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
                if r.adaptive { "adaptive" } else { "full" },
                r.photos,
                r.hours,
                r.relit_err,
                dp,
                dh
            );
        }
        let _ = ad;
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
    plot(&rows, &out.join("rig-trade.png"));
    println!("plot: {}", out.join("rig-trade.png").display());
}

fn plot(rows: &[Row], path: &Path) {
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).unwrap();
    let max_h = rows.iter().map(|r| r.hours).fold(0.0, f64::max) * 1.1;
    let max_e = rows.iter().map(|r| r.relit_err).fold(0.0, f64::max) * 1.2;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Capture trade: camera hours vs relit error",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..max_h.max(0.1), 0.0..max_e.max(1e-3))
        .unwrap();
    chart
        .configure_mesh()
        .x_desc("camera hours")
        .y_desc("relit error (RMS, relative)")
        .draw()
        .unwrap();
    let series = [
        (PatternSet::Report9, false, RED, "report9 full"),
        (PatternSet::Report9, true, MAGENTA, "report9 adaptive"),
        (PatternSet::Moments6, false, BLUE, "moments6 full"),
        (PatternSet::Moments6, true, CYAN, "moments6 adaptive"),
    ];
    for (set, adaptive, colour, name) in series {
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.set == set && r.adaptive == adaptive)
            .map(|r| (r.hours, r.relit_err))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
            .unwrap()
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))
            .unwrap();
        for (r, p) in rows
            .iter()
            .filter(|r| r.set == set && r.adaptive == adaptive)
            .zip(&pts)
        {
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{}x{}", r.grid, r.grid),
                    (p.0, p.1),
                    ("sans-serif", 13),
                )))
                .unwrap();
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .unwrap();
    root.present().unwrap();
}
