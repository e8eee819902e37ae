//! Camera health: read after every photograph, shown in the status, and the
//! capture pauses (attended) or stops resumably (unattended) before the
//! battery or the card runs out, with the configured margins.

mod common;

use hemi::Side;
use rig::engine::{Operator, OperatorReply, OperatorRequest};
use rig::{Engine, EngineEvent, HealthAlarm, Outcome, RunState, Session};

use common::{engine, incidents};

#[test]
fn unattended_capture_stops_before_the_battery_is_empty_and_resumes_on_a_charged_one() {
    let dir = common::tmp();
    // One charge lasts 120 photographs; the plan takes more. Pause at 25 %.
    let cfg = common::small(
        "[\"back\"]",
        "sim.battery|shots_per_charge = 120\ncamera|min_battery_percent = 25",
    );
    let mut runs = 0;
    loop {
        runs += 1;
        assert!(runs < 10, "no progress");
        let mut e = engine(dir.path(), &cfg, true);
        let battery = e.devices().sim.as_ref().unwrap().battery.clone();
        match e.run().unwrap() {
            Outcome::Complete => break,
            Outcome::Stopped(reason) => {
                assert!(reason.contains("camera battery at 25 %"), "{reason}");
                let status = e.control().status();
                assert!(
                    matches!(status.state, RunState::Failed { .. }),
                    "{:?}",
                    status.state
                );
                let reading = status.health_reading.expect("health read after each shot");
                assert_eq!(
                    reading.alarm,
                    Some(HealthAlarm::Battery {
                        percent: 25,
                        threshold: 25
                    })
                );
                assert_eq!(status.health.unwrap().battery_percent, Some(25));
                // Stopped as the level reached the threshold, a quarter of
                // the charge still in hand.
                let level = battery.level();
                assert!((25.0..26.0).contains(&level), "{level}");
                assert!(e.shots_this_run() > 0);
            }
        }
    }
    assert!(runs >= 2, "the battery never ran low");
    // Nothing failed for want of power.
    let inc = incidents(dir.path(), &cfg);
    assert!(
        inc.iter().all(|(_, d)| !d.contains("battery is empty")),
        "{inc:?}"
    );
    assert!(inc.iter().any(|(k, _)| k == "health-pause"), "{inc:?}");
    let reference = common::tmp();
    let cfg_ref = common::small("[\"back\"]", "");
    assert_eq!(
        engine(reference.path(), &cfg_ref, true).run().unwrap(),
        Outcome::Complete
    );
    assert_eq!(
        common::photo_hashes(dir.path()),
        common::photo_hashes(reference.path())
    );
}

/// Moves the monitor and aims the camera at once; leaves the battery to
/// the test.
struct Hands(rig::backends::SimLab);

impl Operator for Hands {
    fn request(&mut self, r: &OperatorRequest) -> OperatorReply {
        use devices::sim::CameraView;
        match r {
            OperatorRequest::MoveMonitor { side } => self.0.placement.move_to(*side),
            OperatorRequest::AimAtMonitor { .. } => self.0.world.set_view(CameraView::Monitor),
            OperatorRequest::AimAtObject { .. } => self.0.world.set_view(CameraView::Scene),
            _ => return OperatorReply::Pending,
        }
        OperatorReply::Done
    }
}

#[test]
fn attended_capture_pauses_for_the_battery_and_continues_after_the_operator() {
    let dir = common::tmp();
    let cfg = common::small(
        "[\"back\"]",
        "sim.battery|shots_per_charge = 400\nsim.battery|start_percent = 40\ncamera|min_battery_percent = 15",
    );
    let session = Session::open(dir.path(), &cfg).unwrap();
    let mut devices = rig::backends::build(&cfg).unwrap();
    let lab = devices.sim.clone().unwrap();
    devices.operator = Box::new(Hands(lab.clone()));
    let mut e = Engine::new(session, devices, false);
    let control = e.control();
    let events = control.subscribe();
    let handle = std::thread::spawn(move || e.run().unwrap());
    let next = || {
        events
            .recv_timeout(std::time::Duration::from_secs(60))
            .expect("engine stalled")
    };
    let mut paused = 0;
    loop {
        match next() {
            EngineEvent::OperatorNeeded(OperatorRequest::MoveMonitor { side }) => {
                control.confirm_side(side).unwrap()
            }
            EngineEvent::OperatorNeeded(OperatorRequest::CheckCamera { detail }) => {
                assert!(detail.contains("camera battery at 15 %"), "{detail}");
                let st = control.status();
                assert!(
                    matches!(st.state, RunState::WaitingForOperator { .. }),
                    "{:?}",
                    st.state
                );
                // Paused before it ran out, with the margin in hand.
                assert!(lab.battery.level() > 14.0, "{}", lab.battery.level());
                paused += 1;
                lab.battery.charge();
                control.resume().unwrap();
            }
            EngineEvent::Finished => break,
            EngineEvent::Stopped(r) => panic!("stopped: {r}"),
            _ => {}
        }
    }
    assert_eq!(handle.join().unwrap(), Outcome::Complete);
    assert_eq!(paused, 1);
    let st = control.status();
    assert_eq!(st.side, Some(Side::Back));
    let reading = st.health_reading.unwrap();
    assert!(reading.alarm.is_none(), "{reading:?}");
    assert!(reading.health.battery_percent.unwrap() < 100);
}

#[test]
fn unattended_capture_stops_while_the_card_still_holds_the_margin() {
    let dir = common::tmp();
    // A card for about 70 photographs, a margin of 12.
    let plan = rig::Plan::from_config(&common::small("[\"back\"]", "")).unwrap();
    let cfg = common::small(
        "[\"back\"]",
        &format!(
            "sim|card_bytes = {}\ncamera|min_shots_margin = 12",
            70 * plan.bytes_per_shot
        ),
    );
    let mut e = engine(dir.path(), &cfg, true);
    let Outcome::Stopped(reason) = e.run().unwrap() else {
        panic!("the card should have filled");
    };
    assert!(reason.contains("camera card nearly full"), "{reason}");
    let reading = e.control().status().health_reading.unwrap();
    let Some(HealthAlarm::Card {
        shots_fit, margin, ..
    }) = reading.alarm
    else {
        panic!("{reading:?}");
    };
    assert_eq!(margin, 12);
    // The pause comes as the room drops below the margin, not at zero.
    assert_eq!(shots_fit, 11, "{reading:?}");
    let inc = incidents(dir.path(), &cfg);
    assert!(
        inc.iter().all(|(k, _)| k != "stop"),
        "the card never filled: {inc:?}"
    );
}
