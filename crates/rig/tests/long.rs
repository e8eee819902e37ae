//! A ten-hour capture on the virtual clock runs in seconds.

mod common;

use rig::{Engine, Outcome, Session};
use std::time::{Duration, Instant};

#[test]
fn ten_camera_hours_in_under_a_minute() {
    let dir = common::tmp();
    let cfg = common::small(
        "[\"back\"]",
        "geometry|grid = [8, 8]\ncapture|pattern_set = \"moments11\"\ncapture|adaptive = false\ncapture|bracket = [\"4\", \"15\", \"30\"]\ncalibration|places = 1\ncalibration|bracket = [\"0.5\"]",
    );
    let plan = rig::Plan::from_config(&cfg).unwrap();
    assert!(
        plan.estimate().camera_time > Duration::from_secs(10 * 3600),
        "{}",
        plan.summary()
    );
    let wall = Instant::now();
    let session = Session::open(dir.path(), &cfg).unwrap();
    let mut e = Engine::new(session, rig::backends::build(&cfg).unwrap(), true);
    assert_eq!(e.run().unwrap(), Outcome::Complete);
    let status = e.control().status();
    assert!(status.camera_clock_s > 10.0 * 3600.0, "{status:?}");
    assert!(
        wall.elapsed() < Duration::from_secs(60),
        "{:?}",
        wall.elapsed()
    );
    // The estimate matches what the camera clock says, within 5 %.
    let est = plan.estimate().camera_time.as_secs_f64();
    assert!(
        (status.camera_clock_s / est - 1.0).abs() < 0.05,
        "{} vs {est}",
        status.camera_clock_s
    );
}
