//! End to end: a synthetic dataset on disk, validated, fitted by the worker
//! (library and binary), resumed after a simulated crash, and relit against
//! the exact ground truth.

use fit::synth::{small_side, Class, SynthScene};
use fit::{FitOptions, Method, ReflectanceField};
use hemi::{DatasetManifest, EnvMap, Hemicube, PatternSet, Side};
use std::process::Command;

fn sky_with_sun() -> EnvMap {
    let (w, h) = (64, 32);
    let mut data = vec![[0.0f32; 3]; w * h];
    for y in 0..h {
        for x in 0..w {
            let t = y as f32 / h as f32;
            data[y * w + x] = [0.3 + 0.4 * t, 0.5, 1.0 - 0.5 * t];
        }
    }
    // A sun behind the object, slightly above the horizon.
    data[14 * w + 34] = [1e5, 9e4, 8e4];
    EnvMap::new(w, h, data).unwrap()
}

fn rel_rmse(a: &hemi::RgbImage, b: &hemi::RgbImage, mask: impl Fn(usize) -> bool) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (i, (x, y)) in a.data.iter().zip(&b.data).enumerate() {
        if mask(i) {
            for c in 0..3 {
                num += (x[c] as f64 - y[c] as f64).powi(2);
                den += (y[c] as f64).powi(2);
            }
        }
    }
    (num / den.max(1e-300)).sqrt()
}

/// `fit side --dataset DATA --side back --method fast ARGS... --quiet --out
/// OUT`, which must succeed.
fn fit_side_cli(
    exe: &str,
    data: &std::path::Path,
    args: &[&str],
    out: &std::path::Path,
) -> std::process::Output {
    let o = Command::new(exe)
        .args(["side", "--dataset"])
        .arg(data)
        .args(["--side", "back", "--method", "fast"])
        .args(args)
        .args(["--quiet", "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

/// `fit side ... ARGS` as printed in docs/fit.md, which must give the
/// field the library fits with `opts`; returns that field.
fn cli_field_as_library(
    exe: &str,
    dataset: &hemi::DatasetReader,
    args: &[&str],
    opts: &FitOptions,
    out: &std::path::Path,
) -> ReflectanceField {
    fit_side_cli(exe, dataset.dir(), args, out);
    let field = ReflectanceField::load(out).unwrap();
    assert_eq!(
        field.patches,
        fit::fit_side(dataset, Side::Back, opts).unwrap().patches,
        "{args:?}"
    );
    field
}

#[test]
fn dataset_fit_resume_relight() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("scan");
    let side = small_side(Side::Back, 64, 48, 4);
    let scene = SynthScene::bands(side.clone(), 20, 15, 3);
    let manifest = scene
        .write_dataset(&data, PatternSet::Moments11, 1e-3, 1e-6)
        .unwrap();
    let dataset = hemi::DatasetReader::open(&data).unwrap();
    assert_eq!(dataset.manifest(), &manifest);
    assert!(fit::validate_dataset(&data).unwrap().is_empty());

    // The binary: validate, then fit.
    let exe = env!("CARGO_BIN_EXE_fit");
    let st = Command::new(exe)
        .args(["validate", "--dataset"])
        .arg(&data)
        .status()
        .unwrap();
    assert!(st.success());
    let out = dir.path().join("back.rf");
    let o = fit_side_cli(exe, &data, &["--select"], &out);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("diffuse+support"), "{stdout}");
    let from_cli = ReflectanceField::load(&out).unwrap();
    assert!(!out.with_extension("rf.tiles").exists());

    // The library gives the same field.
    let opts = FitOptions {
        select: true,
        ..FitOptions::default()
    };
    let lib = fit::fit_side(&dataset, Side::Back, &opts).unwrap();
    assert_eq!(lib.patches, from_cli.patches);
    // `--no-smooth`: the library's `smooth: false`, and no smooth weight in
    // the field where the default has some.
    let no_smooth = FitOptions {
        smooth: false,
        ..opts.clone()
    };
    let plain = cli_field_as_library(
        exe,
        &dataset,
        &["--select", "--no-smooth"],
        &no_smooth,
        &dir.path().join("no-smooth.rf"),
    );
    assert_eq!(plain.header.histogram.smooth, 0);
    assert!(
        from_cli.header.histogram.smooth > 0,
        "{}",
        from_cli.header.histogram
    );
    // `--pool`: the library's `pool: true`, which moves some supports on
    // this noisy scene's shared lobes.
    let pool = FitOptions {
        pool: true,
        ..FitOptions::default()
    };
    let pooled = cli_field_as_library(
        exe,
        &dataset,
        &["--pool"],
        &pool,
        &dir.path().join("pool.rf"),
    );
    assert_ne!(
        pooled.patches,
        fit::fit_side(&dataset, Side::Back, &FitOptions::default())
            .unwrap()
            .patches
    );
    // `--select --cp`: the library's `cp: true`, which keeps some of this
    // noisy scene's lobes the nested test drops.
    let cp = FitOptions {
        cp: true,
        ..opts.clone()
    };
    let by_cp = cli_field_as_library(
        exe,
        &dataset,
        &["--select", "--cp"],
        &cp,
        &dir.path().join("cp.rf"),
    );
    // (`lib` is the default `--select`'s field.)
    assert_ne!(by_cp.patches, lib.patches);
    // `--select --no-shrink`: the library's `shrink: false`, whose supports
    // this noisy scene's default shrinks.
    let no_shrink = FitOptions {
        shrink: false,
        ..opts.clone()
    };
    let unshrunk = cli_field_as_library(
        exe,
        &dataset,
        &["--select", "--no-shrink"],
        &no_shrink,
        &dir.path().join("no-shrink.rf"),
    );
    assert_ne!(unshrunk.patches, lib.patches);

    // Resume: a run that dies at patch 9 (an image not there yet) keeps the
    // tiles of patches 0..9; the rerun fits only the rest and gives the same
    // field. A damaged tile and a tile from other options are refitted.
    let out2 = dir.path().join("again.rf");
    let late = data.join(DatasetManifest::image_relpath(
        Side::Back,
        9,
        hemi::Pattern::Moment(hemi::Monomial::Uv),
    ));
    let hidden = dir.path().join("hidden.exr");
    std::fs::rename(&late, &hidden).unwrap();
    let e = fit::fit_side_to_file(&dataset, Side::Back, &opts, &out2, false).unwrap_err();
    assert!(e.to_string().contains("p009/uv.exr"), "{e}");
    assert!(!out2.exists());
    let tiles = dir.path().join("again.rf.tiles");
    assert_eq!(std::fs::read_dir(&tiles).unwrap().count(), 9);
    std::fs::write(tiles.join("p003.tile"), b"HEMIRFTL garbage").unwrap();
    std::fs::write(
        tiles.join("p004.tile"),
        fit::field::tile_to_bytes(1, 4, &from_cli.patches[4]),
    )
    .unwrap();
    std::fs::rename(&hidden, &late).unwrap();
    let report = fit::fit_side_to_file(&dataset, Side::Back, &opts, &out2, false).unwrap();
    assert_eq!(report.resumed_patches, 7);
    assert_eq!(
        ReflectanceField::load(&out2).unwrap().patches,
        from_cli.patches
    );
    let field = from_cli.clone();

    // Relight against the ground truth.
    let env = sky_with_sun();
    let cube = Hemicube {
        sides: vec![side.clone()],
        ..Hemicube::default()
    };
    let relit = fit::relight(&[lib], &cube, &env, 0.3, 1.0).unwrap();
    assert!(relit.all_finite());
    let picture = env.project_onto(&side.monitor, 0.3, 1.0);
    let truth = scene.ground_truth(&picture);
    let lit = |i: usize| scene.pixels[i].0 != Class::Dark;
    let err = rel_rmse(&relit, &truth, lit);
    assert!(err < 0.5, "relative RMSE {err}");

    // Relight through the binary, two maps -> outputs and a contact sheet.
    let env_a = dir.path().join("sun.exr");
    env.write_exr(&env_a).unwrap();
    let env_b = dir.path().join("grey.exr");
    EnvMap::new(4, 2, vec![[1.0; 3]; 8])
        .unwrap()
        .write_exr(&env_b)
        .unwrap();
    let rel_dir = dir.path().join("relit");
    let o = Command::new(exe)
        .args(["relight", "--field"])
        .arg(&out)
        .arg("--env")
        .arg(&env_a)
        .arg("--env")
        .arg(&env_b)
        .arg("--out")
        .arg(&rel_dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(rel_dir.join("contact_sheet.png").exists());
    assert!(rel_dir.join("sun.png").exists());
    let grey = hemi::RgbImage::read_exr(&rel_dir.join("grey.exr")).unwrap();
    // Under a uniform white environment every pixel shows its total R.
    let p = 3 * 20 + 5; // a diffuse-band pixel
    let total: f32 = field
        .patches
        .iter()
        .flatten()
        .filter(|e| e.pixel as usize == p)
        .map(|e| e.r[1] + e.rd[1])
        .sum();
    assert!(
        (grey.data[p][1] - total).abs() < 1e-4 * total.max(1e-3),
        "{} vs {total}",
        grey.data[p][1]
    );
}

#[test]
fn bad_input_exits_non_zero_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let exe = env!("CARGO_BIN_EXE_fit");
    // No manifest.
    let o = Command::new(exe)
        .args(["side", "--dataset"])
        .arg(dir.path())
        .args(["--side", "back", "--out", "x.rf"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("dataset.toml"));
    // A dataset with one image missing and another damaged.
    let data = dir.path().join("scan");
    let side = small_side(Side::Left, 32, 24, 2);
    let scene = SynthScene::bands(side, 6, 5, 1);
    scene
        .write_dataset(&data, PatternSet::Report9, 0.0, 0.0)
        .unwrap();
    let missing = data.join(DatasetManifest::image_relpath(
        Side::Left,
        1,
        hemi::Pattern::Gradient { angle_deg: 135 },
    ));
    std::fs::remove_file(&missing).unwrap();
    let damaged = data.join(DatasetManifest::image_relpath(
        Side::Left,
        2,
        hemi::Pattern::Solid,
    ));
    std::fs::write(&damaged, b"not an exr").unwrap();
    let problems = fit::validate_dataset(&data).unwrap();
    assert_eq!(problems.len(), 2, "{problems:?}");
    let o = Command::new(exe)
        .args(["validate", "--dataset"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("p001/grad135.exr") && err.contains("p002/solid.exr"),
        "{err}"
    );
    let o = Command::new(exe)
        .args(["side", "--dataset"])
        .arg(&data)
        .args(["--side", "left", "--out"])
        .arg(dir.path().join("l.rf"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("grad135.exr"));
    // Wrong side, unknown method.
    let o = Command::new(exe)
        .args(["side", "--dataset"])
        .arg(&data)
        .args(["--side", "top", "--out", "t.rf"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("not in the dataset"));
    let o = Command::new(exe)
        .args(["side", "--dataset"])
        .arg(&data)
        .args(["--side", "left", "--method", "magic", "--out", "t.rf"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown method"));
    let _ = Method::Fast;
}
