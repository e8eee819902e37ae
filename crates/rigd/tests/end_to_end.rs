//! End to end on the simulated lab: the daemon process drives the rig's
//! capture engine through all four sides, driven only through the control
//! socket, with a pause and a resume, a wrong-side confirmation and a move
//! that did not happen (both refused), and a SIGTERM plus restart in the
//! middle; each side's merge and fit run as worker processes, and the
//! fields they write re-light the scene.

mod common;

use common::Daemon;
use hemi::Side;
use rigd::engine::EngineState;
use rigd::protocol::Request;
use rigd::workers::WorkerStage;
use std::path::Path;

/// A tiny scan: 16x12 camera, 32x24 monitors, 2x2 patches, two exposures.
const RIG_TOML: &str = r#"
name = "end-to-end"
[geometry]
camera = [16, 12]
monitor = [32, 24]
grid = [2, 2]
[capture]
sides = ["top", "left", "back", "right"]
pattern_set = "report9"
adaptive = true
bracket = ["1/8", "2"]
aperture = 22.0
target_snr = 20.0
noise_floor = 0.0005
[calibration]
places = 1
tiles = [16, 16]
[camera]
backend = "sim"
format = "raw"
overhead_s = 1.8
[display]
backend = "sim"
[disk]
reserve_bytes = 10000000
[sim]
model = "toy"
virtual_clock = true
"#;

fn write_configs(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, RIG_TOML).unwrap();
    let exe = env!("CARGO_BIN_EXE_rigd");
    let daemon = dir.join("rigd.toml");
    std::fs::write(
        &daemon,
        format!(
            r#"
[workers]
nice = 0
steps = [
  {{ name = "merge", command = ["{exe}", "merge-side", "--session", "{{session}}", "--side", "{{side}}"] }},
  {{ name = "fit", command = ["{exe}", "fit-side", "--dataset", "{{dataset}}", "--side", "{{side}}", "--out", "{{fields}}/{{side}}.rf"] }},
]
"#
        ),
    )
    .unwrap();
    (rig, daemon)
}

fn await_side(d: &Daemon, side: Side) {
    d.wait_for(&format!("the {side} side to be awaited"), 60.0, |s| {
        s.engine.state == EngineState::AwaitingSide { side }
    });
}

fn move_and_confirm(d: &Daemon, side: Side) {
    let r = d.request(Request::SimMoveMonitor { side });
    assert!(r.ok, "{r:?}");
    let r = d.request(Request::ConfirmSide { side });
    assert!(r.ok, "confirm-side {side} refused: {r:?}");
}

#[test]
fn capture_with_pause_refusals_and_restart_ends_in_relit_pictures() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, daemon_cfg) = write_configs(dir.path());
    let session = dir.path().join("session");
    let args = [
        "--config",
        rig.to_str().unwrap(),
        "--daemon-config",
        daemon_cfg.to_str().unwrap(),
    ];
    let d = Daemon::start(&session, &args);
    assert_eq!(d.status().engine.state, EngineState::Idle);
    assert!(d.request(Request::Start).ok);

    // The first side is confirmed like every other.
    await_side(&d, Side::Top);
    move_and_confirm(&d, Side::Top);
    // Pause during the top side; nothing is taken while paused.
    assert!(d.request(Request::Pause).ok);
    let a = d.wait_for("paused", 30.0, |s| s.engine.state == EngineState::Paused);
    std::thread::sleep(std::time::Duration::from_millis(100));
    assert_eq!(
        d.status().engine.photographs_done,
        a.engine.photographs_done
    );
    assert!(a.engine.photographs_done > 0);
    assert!(d.request(Request::Resume).ok);

    await_side(&d, Side::Left);
    // Naming a side other than the one awaited is refused at once.
    let r = d.request(Request::ConfirmSide { side: Side::Right });
    assert!(!r.ok);
    assert!(r.error.unwrap().contains("must go to the left side"));
    // Confirming without moving the monitor: the test photograph refuses.
    let r = d.request(Request::ConfirmSide { side: Side::Left });
    assert!(!r.ok, "{r:?}");
    let err = r.error.unwrap();
    assert!(
        err.contains("test photograph") && err.contains("top"),
        "{err}"
    );
    assert_eq!(
        d.status().engine.state,
        EngineState::AwaitingSide { side: Side::Left }
    );
    move_and_confirm(&d, Side::Left);

    // SIGTERM in the middle of the left side, then a restart.
    let s = d.wait_for("some of the left side", 60.0, |s| {
        s.engine.side == Some(Side::Left)
            && s.engine.photographs_done > a.engine.photographs_done + 70
    });
    let before = s.engine.photographs_done;
    d.terminate();
    let d = Daemon::start(&session, &args);
    let s = d.status();
    assert!(
        s.engine.photographs_done >= before,
        "lost photographs: {} < {before}",
        s.engine.photographs_done
    );
    // The restarted engine asks for the current side's monitor again (a
    // fresh simulated lab stands its monitor at the first side).
    await_side(&d, Side::Left);
    move_and_confirm(&d, Side::Left);
    for side in [Side::Back, Side::Right] {
        await_side(&d, side);
        move_and_confirm(&d, side);
    }
    let s = d.wait_for("capture and workers done", 90.0, |s| {
        s.all_done() && s.workers.len() == 4
    });
    assert_eq!(s.engine.state, EngineState::Finished, "{}", s.report());
    assert_eq!(s.engine.sides_captured.len(), 4);
    for w in &s.workers {
        assert_eq!(w.stage, WorkerStage::Done, "{w:?}");
    }
    d.terminate();

    // Re-light the scene from the fields the workers wrote.
    let manifest = hemi::DatasetManifest::load(&session.join("dataset")).unwrap();
    let fields: Vec<fit::ReflectanceField> = Side::ALL
        .iter()
        .map(|side| {
            fit::ReflectanceField::load(&session.join("fields").join(format!("{side}.rf"))).unwrap()
        })
        .collect();
    let env = hemi::EnvMap::new(8, 4, vec![[1.0, 0.9, 0.8]; 32]).unwrap();
    let img = fit::relight::relight(&fields, &manifest.geometry, &env, 0.0, 1.0).unwrap();
    assert_eq!((img.width, img.height), (16, 12));
    assert!(img.all_finite());
    let lit = img
        .data
        .iter()
        .filter(|p| p.iter().sum::<f32>() > 0.0)
        .count();
    assert!(lit > 16, "only {lit} pixels lit");
}
