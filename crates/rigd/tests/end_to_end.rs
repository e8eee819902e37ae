//! End to end on the simulated lab: the daemon process drives the rig's
//! capture engine through all four sides, photographing through the
//! virtual lab (its light transport, CRT and DSLR), driven only through the
//! control socket, with a pause and a resume, a wrong-side confirmation and
//! a move that did not happen (both refused), and a SIGTERM plus restart in
//! the middle; each side's merge and fit run as worker processes, and the
//! fields they write re-light the scene like the lab's ground truth.

mod common;

use common::Daemon;
use hemi::Side;
use rigd::engine::RunState;
use rigd::protocol::Request;
use rigd::workers::WorkerStage;
use std::path::Path;

/// A small scan through the virtual lab: 32x24 camera, 64x48 monitors,
/// 2x2 patches, four exposures, the lab's quick transport.
const RIG_TOML: &str = r#"
name = "end-to-end"
[geometry]
camera = [32, 24]
monitor = [64, 48]
grid = [2, 2]
[capture]
sides = ["top", "left", "back", "right"]
pattern_set = "report9"
adaptive = true
bracket = ["0.5", "2", "8", "30"]
iso = 100
aperture = 45.0
target_snr = 20.0
noise_floor = 0.0005
dither = true
[calibration]
places = 2
tiles = [4, 4]
[camera]
backend = "sim"
format = "raw"
overhead_s = 1.8
[display]
backend = "sim"
refresh_hz = 85.0
settle_frames = 3
min_exposure_frames = 40.0
[disk]
reserve_bytes = 10000000
[sim]
model = "lab"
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
    d.wait_for(&format!("the {side} side to be awaited"), 300.0, |s| {
        s.engine.state == RunState::awaiting_side(side)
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
    assert_eq!(d.status().engine.state, RunState::Idle);
    assert!(d.request(Request::Start).ok);

    // The first side is confirmed like every other.
    await_side(&d, Side::Top);
    move_and_confirm(&d, Side::Top);
    // Pause during the top side; nothing is taken while paused.
    assert!(d.request(Request::Pause).ok);
    let a = d.wait_for("paused", 30.0, |s| s.engine.state == RunState::Paused);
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
    assert_eq!(d.status().engine.state, RunState::awaiting_side(Side::Left));
    move_and_confirm(&d, Side::Left);

    // SIGTERM in the middle of the left side, then a restart.
    let s = d.wait_for("some of the left side", 300.0, |s| {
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
    let s = d.wait_for("capture and workers done", 300.0, |s| {
        s.all_done() && s.workers.len() == 4
    });
    assert_eq!(s.engine.state, RunState::Finished, "{}", s.report());
    assert_eq!(s.engine.sides_captured.len(), 4);
    for w in &s.workers {
        assert_eq!(w.stage, WorkerStage::Done, "{w:?}");
    }
    d.terminate();

    // Re-light the scene from the fields the workers wrote, and compare
    // with the lab's ground truth: the same transport the daemon's camera
    // photographed through (seeded: the same configuration gives the same
    // transport), under the map projected onto the four monitors.
    let manifest = hemi::DatasetManifest::load(&session.join("dataset")).unwrap();
    let fields: Vec<fit::ReflectanceField> = Side::ALL
        .iter()
        .map(|side| {
            fit::ReflectanceField::load(&session.join("fields").join(format!("{side}.rf"))).unwrap()
        })
        .collect();
    let cfg = rig::RigConfig::from_toml_str(RIG_TOML, Path::new("rig.toml")).unwrap();
    let lab = rig::backends::lab_of(&cfg, &cfg.hemicube().unwrap()).unwrap();
    let sky = vlab::envmaps::by_name("sky", 128, 64).unwrap();
    let img = fit::relight::relight(&fields, &manifest.geometry, &sky, 0.0, 1.0).unwrap();
    assert_eq!((img.width, img.height), (32, 24));
    assert!(img.all_finite());
    let truth = lab.transport.ground_truth(&sky, 0.0, 1.0).unwrap();
    let err = vlab::grade::relative_error(&img, &truth.data);
    eprintln!(
        "relit error against ground truth (sky): {:.1} %",
        100.0 * err
    );
    assert!(err < 0.10, "relit error {:.1} %", 100.0 * err);
    // The check can fail: another map's truth is much further off.
    let studio = vlab::envmaps::by_name("studio", 128, 64).unwrap();
    let other = lab.transport.ground_truth(&studio, 0.0, 1.0).unwrap();
    let wrong = vlab::grade::relative_error(&img, &other.data);
    assert!(wrong > 2.0 * err, "sky {err:.3} vs studio truth {wrong:.3}");
}

/// The rig's engine reads the camera's health after every photograph: on a
/// simulated battery that runs down, the capture pauses before it is empty,
/// the status says why, and a resume is refused while it is still low.
/// (The cheap toy photo model: this checks bookkeeping, not pictures.)
#[test]
fn camera_health_pauses_the_rig_before_the_battery_runs_out() {
    let dir = tempfile::tempdir().unwrap();
    // 17 % at the start, 0.1 % per photograph: the pause threshold (15 %)
    // comes after about 20 photographs, an empty battery after 170, and the
    // plan holds several hundred.
    let rig_toml = r#"
name = "battery"
[geometry]
camera = [32, 24]
monitor = [32, 24]
grid = [2, 2]
[capture]
sides = ["top", "left"]
pattern_set = "report9"
adaptive = false
bracket = ["1/8", "2"]
aperture = 22.0
[calibration]
places = 1
tiles = [4, 4]
[camera]
backend = "sim"
format = "raw"
overhead_s = 1.8
min_battery_percent = 15
[display]
backend = "sim"
[disk]
reserve_bytes = 10000000
[sim]
model = "toy"
virtual_clock = true
[sim.battery]
shots_per_charge = 1000
start_percent = 17.0
"#;
    let rig = dir.path().join("rig.toml");
    std::fs::write(&rig, rig_toml).unwrap();
    let session = dir.path().join("session");
    let d = Daemon::start(&session, &["--config", rig.to_str().unwrap(), "--start"]);
    await_side(&d, Side::Top);
    move_and_confirm(&d, Side::Top);
    let s = d.wait_for("the health pause", 300.0, |s| {
        s.health_alarm.is_some()
            && matches!(
                s.engine.state,
                RunState::Paused | RunState::WaitingForOperator { .. }
            )
    });
    let alarm = s.health_alarm.clone().unwrap();
    assert!(alarm.contains("battery"), "{alarm}");
    let battery = s.engine.health.unwrap().battery_percent.unwrap();
    assert!((13..=15).contains(&battery), "paused at {battery}%");
    assert!(s.engine.photographs_done < s.engine.photographs_total);
    assert!(s.report().contains("ALARM"), "{}", s.report());
    assert!(s.operator_action.unwrap().contains("battery"));
    // Still paused a moment later, and resuming on a low battery is refused.
    std::thread::sleep(std::time::Duration::from_millis(100));
    assert_eq!(
        d.status().engine.photographs_done,
        s.engine.photographs_done
    );
    let r = d.request(Request::Resume);
    assert!(!r.ok, "{r:?}");
    assert!(r.error.unwrap().contains("battery"));
    d.terminate();
}
