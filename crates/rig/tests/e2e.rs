//! One full simulated scan through capture and HDR merge.

mod common;

use hemi::{DatasetManifest, Pattern, RgbImage, Side};
use rig::{Engine, Outcome, Session};

#[test]
fn full_simulated_scan_captures_and_merges_a_linear_dataset() {
    let dir = common::tmp();
    let cfg = common::small("[\"back\", \"left\"]", "");
    let plan = rig::Plan::from_config(&cfg).unwrap();
    plan.check_disk(dir.path(), &cfg).unwrap();
    let session = Session::open(dir.path(), &cfg).unwrap();
    let devices = rig::backends::build(&cfg).unwrap();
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
        let entry = rig::merge_side(engine.session(), side).unwrap();
        // The toy scene's bottom-right quarter of the screen lights nothing.
        assert_eq!(entry.dark_patches, vec![3], "{side}");
    }
    let ds = dir.path().join("dataset");
    let manifest = DatasetManifest::load(&ds).unwrap();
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
    assert!(
        err / norm < 0.03,
        "gradient + inverse differs from solid by {:.3}",
        err / norm
    );
    // In units of calibrated white: the toy's mirror region reflects 0.9 of
    // the screen (which falls off towards its edges).
    let mirror = solid.get(18, 4)[1];
    assert!((0.6..1.0).contains(&mirror), "mirror pixel reads {mirror}");
}
