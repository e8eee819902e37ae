//! One full simulated scan through the virtual lab: capture, HDR merge and
//! fit, and the re-lit picture checked against the lab's ground truth.

mod common;

use hemi::{DatasetManifest, Pattern, RgbImage, Side};
use rig::{Engine, Outcome, Session};

#[test]
fn full_simulated_scan_captures_merges_fits_and_relights_like_ground_truth() {
    let dir = common::tmp();
    let cfg = common::small_lab("[\"back\", \"left\"]", "");
    let plan = rig::Plan::from_config(&cfg).unwrap();
    plan.check_disk(dir.path(), &cfg).unwrap();
    let session = Session::open(dir.path(), &cfg).unwrap();
    let devices = rig::backends::build(&cfg).unwrap();
    let lab = devices
        .sim
        .as_ref()
        .unwrap()
        .lab
        .clone()
        .expect("the lab model");
    let mut engine = Engine::new(session, devices, true);
    let control = engine.control();
    let events = control.subscribe();
    assert_eq!(engine.run().unwrap(), Outcome::Complete);
    let got: Vec<_> = events.try_iter().collect();
    assert!(got.contains(&rig::EngineEvent::SideCaptured(Side::Back)));
    assert!(got.contains(&rig::EngineEvent::SideCaptured(Side::Left)));
    let status = control.status();
    assert!(
        status.shots_skipped > 0,
        "adaptive capture skipped nothing: {status:?}"
    );
    assert!(status.shots_done + status.shots_skipped <= plan.estimate().n_photos);
    assert!(status.camera_clock_s > 100.0);
    for side in [Side::Back, Side::Left] {
        rig::merge_side(engine.session(), side).unwrap();
    }
    let ds = dir.path().join("dataset");
    let dataset = hemi::DatasetReader::open(&ds).unwrap();
    let manifest = dataset.manifest();
    assert_eq!(manifest.sides.len(), 2);
    let problems = manifest.validate_images(&ds);
    assert!(problems.is_empty(), "{problems:?}");
    // Linearity through the calibrated monitor: gradient + inverse = solid.
    let read = |p: Pattern| {
        RgbImage::read_exr(&ds.join(DatasetManifest::image_relpath(Side::Back, 0, p))).unwrap()
    };
    let solid = read(Pattern::Solid);
    let g = read(Pattern::Gradient { angle_deg: 45 });
    let inv = read(Pattern::InverseGradient { angle_deg: 45 });
    let (mut err, mut norm) = (0.0f64, 0.0f64);
    for i in 0..solid.data.len() {
        for k in 0..3 {
            let s = solid.data[i][k] as f64;
            if s > 0.05 {
                err += (g.data[i][k] as f64 + inv.data[i][k] as f64 - s).abs();
                norm += s;
            }
        }
    }
    assert!(norm > 0.0);
    eprintln!(
        "gradient + inverse against solid: {:.2} %",
        100.0 * err / norm
    );
    // Every bracket of a side is merged with the side's one set of times.
    let times: Vec<&str> = [&solid, &g, &inv]
        .iter()
        .map(|img| img.meta["rig.exposure_times"].as_str())
        .collect();
    assert!(
        times.iter().all(|t| t.contains("over the side's")),
        "{times:?}"
    );
    // With its evidence: the raws of the lab's DSLR measure every speed.
    let decisions = &solid.meta["rig.exposure_decisions"];
    assert!(
        decisions
            .split(',')
            .all(|d| d.starts_with("corrected:") || d.starts_with("nominal:")),
        "{decisions}"
    );
    assert!(
        // The lab's calibration is measured through a noisy DSLR and a CRT
        // with edge falloff: a few per cent.
        err / norm < 0.05,
        "gradient + inverse differs from solid by {:.3}",
        err / norm
    );
    // Fit both sides and re-light under the sky; the lab's transport under
    // the same map projected onto the captured sides' monitors is the truth.
    let opts = fit::FitOptions {
        method: fit::Method::from_name("fast").unwrap(),
        ..fit::FitOptions::default()
    };
    let mut fields = Vec::new();
    for side in [Side::Back, Side::Left] {
        let out = dir.path().join(format!("{side}.rf"));
        fit::fit_side_to_file(&dataset, side, &opts, &out, false).unwrap();
        fields.push(fit::ReflectanceField::load(&out).unwrap());
    }
    let env = vlab::envmaps::by_name("sky", 128, 64).unwrap();
    let relit = fit::relight::relight(&fields, &manifest.geometry, &env, 0.0, 1.0).unwrap();
    let pictures: Vec<(Side, Vec<[f32; 3]>)> = manifest
        .geometry
        .sides
        .iter()
        .filter(|s| [Side::Back, Side::Left].contains(&s.side))
        .map(|s| (s.side, env.project_onto(&s.monitor, 0.0, 1.0)))
        .collect();
    let refs: Vec<(Side, &[[f32; 3]])> = pictures.iter().map(|(s, p)| (*s, p.as_slice())).collect();
    let truth = lab.transport.render_all(&refs).unwrap();
    let err = vlab::grade::relative_error(&relit, &truth.data);
    eprintln!(
        "relit error against ground truth (sky): {:.1} %",
        100.0 * err
    );
    assert!(err < 0.10, "relit error {:.1} %", 100.0 * err);
    // A wrong truth (another map) is far off: the check can fail.
    let studio = vlab::envmaps::by_name("studio", 128, 64).unwrap();
    let other = lab.transport.ground_truth(&studio, 1.0, 1.0).unwrap();
    assert!(vlab::grade::relative_error(&relit, &other.data) > err);
}
