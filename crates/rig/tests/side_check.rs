//! The side check by direction, through the virtual lab: with the monitor
//! really on each of the four sides, the check accepts that side and
//! refuses every other confirmation, naming the expected and the apparent
//! side.

mod common;

use devices::sim::CameraView;
use hemi::Side;
use rig::{Engine, Session};

#[test]
fn each_side_is_accepted_where_the_monitor_is_and_refused_everywhere_else() {
    let dir = common::tmp();
    let cfg = common::small_lab("[\"top\", \"left\", \"back\", \"right\"]", "");
    assert_eq!(cfg.side_check(), rig::config::SideCheckMode::Direction);
    let session = Session::open(dir.path(), &cfg).unwrap();
    let devices = rig::backends::build(&cfg).unwrap();
    let lab = devices.sim.clone().unwrap();
    lab.world.set_view(CameraView::Scene);
    let mut engine = Engine::new(session, devices, true);
    let mut table = String::new();
    for actual in Side::ALL {
        lab.placement.move_to(actual);
        for expected in Side::ALL {
            let check = engine.check_side(expected).unwrap();
            table.push_str(&format!(
                "monitor {actual:>5}, confirmed {expected:>5}: apparent {:?}, {:?}, scores {:?}\n",
                check.apparent,
                check.measurement,
                check
                    .scores
                    .iter()
                    .map(|(s, v)| format!("{s} {v:+.2}"))
                    .collect::<Vec<_>>()
            ));
            assert_eq!(check.expected, expected);
            assert_eq!(check.apparent, Some(actual), "{table}");
            assert_eq!(
                engine.control().status().side_check.as_ref(),
                Some(&check),
                "the verdict is in the status"
            );
            if actual == expected {
                assert!(check.accepted(), "{table}{:?}", check.refusal);
            } else {
                let why = check.refusal.clone().expect("a wrong side is refused");
                assert!(
                    why.contains(&format!("the {actual} side, not the {expected} side")),
                    "{why}"
                );
            }
        }
    }
    eprintln!("{table}");
}

/// Says yes to everything, moves nothing; aims the camera.
struct Idle(rig::backends::SimLab);

impl rig::engine::Operator for Idle {
    fn request(&mut self, r: &rig::engine::OperatorRequest) -> rig::engine::OperatorReply {
        use rig::engine::OperatorRequest::*;
        match r {
            AimAtMonitor { .. } => self.0.world.set_view(CameraView::Monitor),
            AimAtObject { .. } => self.0.world.set_view(CameraView::Scene),
            _ => {}
        }
        rig::engine::OperatorReply::Done
    }
}

#[test]
fn an_unattended_run_with_the_monitor_on_the_wrong_side_fails_naming_both_sides() {
    let dir = common::tmp();
    let cfg = common::small_lab("[\"left\"]", "");
    let session = Session::open(dir.path(), &cfg).unwrap();
    let mut devices = rig::backends::build(&cfg).unwrap();
    let lab = devices.sim.clone().unwrap();
    devices.operator = Box::new(Idle(lab.clone()));
    lab.placement.move_to(Side::Back);
    let mut engine = Engine::new(session, devices, true);
    let events = engine.control().subscribe();
    let err = engine.run().unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("side check for left") && msg.contains("the back side, not the left side"),
        "{msg}"
    );
    assert!(events.try_iter().any(|e| matches!(
        e,
        rig::EngineEvent::SideRefused {
            side: Side::Left,
            ..
        }
    )));
    // Nothing of the side was photographed.
    assert_eq!(engine.control().status().shots_done, 0);
}
