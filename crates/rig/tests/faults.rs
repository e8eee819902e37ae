//! Fault soak, card full, resume after damage, changed configuration,
//! operator control.

mod common;

use devices::sim::SimFault;
use hemi::Side;
use rig::{Engine, EngineEvent, Outcome, RunState, Session};

use common::engine;

#[test]
fn fault_soak_completes_and_logs_every_recovery() {
    let dir = common::tmp();
    let cfg = common::small(
        "[\"back\"]",
        "sim.faults|rate = 0.05\nsim.faults|kinds = [\"busy\", \"io\", \"hang\", \"disconnect\"]\nsim.faults|seed = 11\nsim.faults|crash_at = [60]",
    );
    let mut e = engine(dir.path(), &cfg, true);
    let faults_world = e.devices().sim.as_ref().unwrap().world.clone();
    assert_eq!(e.run().unwrap(), Outcome::Complete);
    let injected = faults_world.faults_injected();
    let steps: Vec<String> = common::incidents(dir.path(), &cfg)
        .into_iter()
        .map(|(kind, _)| kind)
        .collect();
    assert!(
        injected.len() >= 8,
        "too few faults to be a soak: {injected:?}"
    );
    assert!(injected.iter().any(|f| f.1 == SimFault::Crash));
    // Every fault made the call fail, and every failure took a step.
    assert!(
        steps.len() >= injected.len(),
        "{} steps for {} faults",
        steps.len(),
        injected.len()
    );
    let has = |f: &dyn Fn(&SimFault) -> bool| injected.iter().any(|(_, k)| f(k));
    if has(&|k| *k == SimFault::Busy) {
        assert!(steps.iter().any(|s| s == "backoff"));
    }
    if has(&|k| *k == SimFault::Io) {
        assert!(steps.iter().any(|s| s == "drain-events"));
    }
    if has(&|k| matches!(k, SimFault::Disconnect { .. })) {
        assert!(steps.iter().any(|s| s == "reopen"));
    }
    assert!(
        steps.iter().any(|s| s == "restart-worker"),
        "crash and hangs restart the worker"
    );
    rig::merge_side(e.session(), Side::Back).unwrap();
}

#[test]
fn card_full_stops_cleanly_and_resumes() {
    let dir = common::tmp();
    // A card for 60 photographs: every run stops as it nearly fills (the
    // health watch's margin), and a new run (a fresh card) continues.
    let cfg = common::small(
        "[\"back\"]",
        &format!("sim|card_bytes = {}", 60 * (48 * 36 * 6 + 1024)),
    );
    let mut runs = 0;
    loop {
        runs += 1;
        let mut e = engine(dir.path(), &cfg, true);
        match e.run().unwrap() {
            Outcome::Complete => break,
            Outcome::Stopped(reason) => {
                assert!(reason.contains("camera card nearly full"), "{reason}");
                assert!(matches!(
                    e.control().status().state,
                    RunState::Failed { .. }
                ));
            }
        }
        assert!(runs < 10);
    }
    assert!(runs >= 2);
    let reference = common::tmp();
    let cfg_ref = common::small("[\"back\"]", "");
    assert_eq!(
        engine(reference.path(), &cfg_ref, true).run().unwrap(),
        Outcome::Complete
    );
    assert_eq!(
        common::photo_hashes(dir.path()).len(),
        common::photo_hashes(reference.path()).len()
    );
}

#[test]
fn damaged_last_file_is_retaken_and_changed_config_refused() {
    let dir = common::tmp();
    let cfg = common::small("[\"back\"]", "");
    let mut e = engine(dir.path(), &cfg, true);
    let control = e.control();
    let handle = std::thread::spawn(move || {
        let out = e.run().unwrap();
        (out, e)
    });
    // Abort early from another thread.
    while control.status().shots_done < 20 {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    control.abort().unwrap();
    let (out, e) = handle.join().unwrap();
    assert!(matches!(out, Outcome::Stopped(_)));
    let last = e.session().journal.path().to_path_buf();
    drop(e);
    // Damage the newest photograph.
    let hashes = common::photo_hashes(dir.path());
    assert!(hashes.len() >= 20);
    let text = std::fs::read_to_string(&last).unwrap();
    let last_shot = text
        .lines()
        .rev()
        .find(|l| l.contains("\"type\":\"shot\""))
        .unwrap();
    let json: serde_json::Value =
        serde_json::from_str(last_shot.split_once(' ').unwrap().1).unwrap();
    let file = dir.path().join(json["files"][0]["path"].as_str().unwrap());
    let mut bytes = std::fs::read(&file).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 0xFF;
    std::fs::write(&file, bytes).unwrap();
    let s = Session::open(dir.path(), &cfg).unwrap();
    assert_eq!(s.retake, vec![json["key"].as_str().unwrap().to_string()]);
    drop(s);
    // A changed configuration is refused.
    let changed = common::small("[\"back\"]", "capture|bracket = [\"0.5\", \"2\"]");
    let err = Session::open(dir.path(), &changed)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("another configuration"), "{err}");
    // Resume completes with the same photographs as an uninterrupted run.
    assert_eq!(
        engine(dir.path(), &cfg, true).run().unwrap(),
        Outcome::Complete
    );
    let reference = common::tmp();
    engine(reference.path(), &cfg, true).run().unwrap();
    assert_eq!(
        common::photo_hashes(dir.path()),
        common::photo_hashes(reference.path())
    );
}

#[test]
fn side_check_refuses_an_unmoved_monitor_until_it_is_moved() {
    struct Lazy;
    impl rig::engine::Operator for Lazy {
        fn request(&mut self, r: &rig::engine::OperatorRequest) -> rig::engine::OperatorReply {
            match r {
                rig::engine::OperatorRequest::CheckCamera { .. }
                | rig::engine::OperatorRequest::ReplaceCard => rig::engine::OperatorReply::Pending,
                // Says yes, moves nothing, aims nothing.
                _ => rig::engine::OperatorReply::Done,
            }
        }
    }
    let dir = common::tmp();
    let cfg = common::small(
        "[\"back\", \"left\"]",
        "capture|adaptive = false\ncalibration|places = 1",
    );
    let session = Session::open(dir.path(), &cfg).unwrap();
    let mut devices = rig::backends::build(&cfg).unwrap();
    let lab = devices.sim.clone().unwrap();
    // Calibration needs the camera aimed; this operator aims through the lab.
    struct Aims(rig::backends::SimLab, Lazy);
    impl rig::engine::Operator for Aims {
        fn request(&mut self, r: &rig::engine::OperatorRequest) -> rig::engine::OperatorReply {
            use devices::sim::CameraView;
            match r {
                rig::engine::OperatorRequest::AimAtMonitor { .. } => {
                    self.0.world.set_view(CameraView::Monitor)
                }
                rig::engine::OperatorRequest::AimAtObject { .. } => {
                    self.0.world.set_view(CameraView::Scene)
                }
                _ => {}
            }
            self.1.request(r)
        }
    }
    devices.operator = Box::new(Aims(lab.clone(), Lazy));
    let mut e = Engine::new(session, devices, false);
    let control = e.control();
    let events = control.subscribe();
    let handle = std::thread::spawn(move || e.run().unwrap());
    let wait = |want: &dyn Fn(&EngineEvent) -> bool| loop {
        let ev = events
            .recv_timeout(std::time::Duration::from_secs(60))
            .expect("engine stalled");
        if want(&ev) {
            return ev;
        }
    };
    wait(&|e| {
        matches!(
            e,
            EngineEvent::OperatorNeeded(rig::engine::OperatorRequest::MoveMonitor {
                side: Side::Back
            })
        )
    });
    control.confirm_side(Side::Back).unwrap();
    wait(&|e| *e == EngineEvent::SideCaptured(Side::Back));
    wait(&|e| {
        matches!(
            e,
            EngineEvent::OperatorNeeded(rig::engine::OperatorRequest::MoveMonitor {
                side: Side::Left
            })
        )
    });
    control.confirm_side(Side::Left).unwrap(); // the monitor is still at the back
    let refused = wait(&|e| matches!(e, EngineEvent::SideRefused { .. }));
    assert!(format!("{refused:?}").contains("back"), "{refused:?}");
    // The status keeps each side's last verdict: the back accepted, the
    // left refused.
    let verdicts = |control: &rig::Control| -> Vec<(Side, bool)> {
        let st = control.status();
        st.side_checks
            .iter()
            .map(|c| (c.expected, c.accepted()))
            .collect()
    };
    assert_eq!(
        verdicts(&control),
        vec![(Side::Back, true), (Side::Left, false)]
    );
    lab.placement.move_to(Side::Left);
    control.confirm_side(Side::Left).unwrap();
    wait(&|e| *e == EngineEvent::SideCaptured(Side::Left));
    assert_eq!(handle.join().unwrap(), Outcome::Complete);
    assert_eq!(
        verdicts(&control),
        vec![(Side::Back, true), (Side::Left, true)]
    );
    // The journal keeps them for the next run on the session.
    let reopened = common::engine(dir.path(), &cfg, false);
    assert_eq!(
        verdicts(&reopened.control()),
        vec![(Side::Back, true), (Side::Left, true)]
    );
}

/// The key (`side/stage/shutter`) of the last photograph in the journal.
fn last_journalled_shot(journal: &std::path::Path) -> String {
    let text = std::fs::read_to_string(journal).unwrap();
    let line = text
        .lines()
        .rev()
        .find(|l| l.contains("\"type\":\"shot\""))
        .expect("a photograph in the journal");
    let json: serde_json::Value = serde_json::from_str(line.split_once(' ').unwrap().1).unwrap();
    json["key"].as_str().unwrap().to_string()
}

#[test]
fn status_names_the_exposure_of_the_bracket_of_the_last_photograph() {
    let dir = common::tmp();
    let cfg = common::small("[\"back\"]", "");
    let plan = rig::Plan::from_config(&cfg).unwrap();
    let mut e = engine(dir.path(), &cfg, true);
    let control = e.control();
    assert_eq!(control.status().bracket, None, "nothing taken yet");
    let journal = e.session().journal.path().to_path_buf();
    let handle = std::thread::spawn(move || e.run().unwrap());
    // Past the calibration, into the object's brackets.
    while control.status().shots_done < 40 {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    control.abort().unwrap();
    assert!(matches!(handle.join().unwrap(), Outcome::Stopped(_)));
    let check = |status: rig::Status| {
        let b = status.bracket.expect("the bracket position");
        let key = last_journalled_shot(&journal);
        let (stage_dir, stem) = key.rsplit_once('/').unwrap();
        assert_eq!(rig::plan::shutter_stem(b.shutter), stem, "{key}: {b:?}");
        assert_eq!(
            Some(stage_dir.split_once('/').unwrap().1),
            status.stage.as_deref()
        );
        assert!(b.index < b.count, "{b:?}");
        if stage_dir.contains("/cal/") {
            let cal = &plan.calibration_bracket;
            assert_eq!((b.count, cal[b.index]), (cal.len(), b.shutter), "{key}");
        } else {
            // Adaptive capture's brackets are subsets of the plan's.
            assert!(b.count <= plan.bracket.len(), "{key}: {b:?}");
            assert!(plan.bracket.contains(&b.shutter), "{key}: {b:?}");
        }
        b
    };
    check(control.status());
    // The resumed run ends on the last exposure of the last bracket.
    let mut e = engine(dir.path(), &cfg, true);
    let control = e.control();
    assert_eq!(e.run().unwrap(), Outcome::Complete);
    let end = check(control.status());
    assert_eq!(end.index + 1, end.count, "{end:?}");
}

/// A JPEG side without a configured curve: the plan's response-curve
/// bracket is taken first and journaled, the curve lands in the session,
/// and a run stopped later resumes with neither the bracket taken again
/// nor the curve changed (recovered from the journaled photographs when
/// the file is gone).
#[test]
fn a_resumed_jpeg_run_keeps_its_calibrated_curve_and_takes_no_curve_photograph_again() {
    let dir = common::tmp();
    let cfg = common::small_lab("[\"back\"]", "camera|format = \"jpeg\"\n");
    let plan = rig::Plan::from_config(&cfg).unwrap();
    let curve_keys: Vec<String> = plan.curve_shots().iter().map(|k| k.id()).collect();
    // The calibration bracket and the repeat of its middle speed.
    assert_eq!(curve_keys.len(), plan.calibration_bracket.len() + 1);
    let mut e = engine(dir.path(), &cfg, true);
    let control = e.control();
    let handle = std::thread::spawn(move || e.run().unwrap());
    let stop_at = curve_keys.len() as u64 + 10;
    while control.status().shots_done < stop_at {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    control.abort().unwrap();
    assert!(matches!(handle.join().unwrap(), Outcome::Stopped(_)));
    let curve_path = dir.path().join(rig::curve::CURVE_FILE);
    let first = hdr::ResponseCurve::load(&curve_path).unwrap();
    assert!(!first.exponent_pinned);
    std::fs::remove_file(&curve_path).unwrap();
    let mut e = engine(dir.path(), &cfg, true);
    assert_eq!(e.run().unwrap(), Outcome::Complete);
    let again = hdr::ResponseCurve::load(&curve_path).unwrap();
    assert_eq!(again.id, first.id);
    let journal = std::fs::read_to_string(e.session().journal.path()).unwrap();
    for key in &curve_keys {
        let taken = journal.matches(&format!("\"key\":\"{key}\"")).count();
        assert_eq!(taken, 1, "{key} taken {taken} times");
    }
    // The merged images name the session's curve.
    rig::merge_side(e.session(), Side::Back).unwrap();
    let rel = hemi::DatasetManifest::image_relpath(Side::Back, 0, hemi::Pattern::Solid);
    let image = hemi::RgbImage::read_exr(&dir.path().join("dataset").join(rel)).unwrap();
    assert_eq!(image.meta.get("hdr.curve"), Some(&first.id));
}
