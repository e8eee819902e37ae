//! The daemon process driven through its control socket on a rehearsal
//! (`rigd run --dry-run --config RIG.toml`: the rig's own engine, taking
//! the configuration's plan with the simulated camera and monitor on the
//! virtual clock): operator flow, pause and resume, refusals, the health
//! watch, worker hand-off and rerun, SIGTERM and resume after restart.

mod common;

use common::{plan_of, write_rig_config, Daemon};
use hemi::Side;
use rigd::engine::RunState;
use rigd::protocol::Request;
use rigd::workers::WorkerStage;
use std::path::{Path, PathBuf};

/// A daemon configuration: shell-script workers that leave a trace per
/// side.
fn write_config(dir: &Path) -> PathBuf {
    let trace = dir.join("trace");
    let path = dir.join("rigd.toml");
    std::fs::write(
        &path,
        format!(
            r#"
[workers]
nice = 0
max_parallel = 2
steps = [
  {{ name = "merge", command = ["sh", "-c", "echo merge {{side}} >> {trace}; echo 100%"] }},
  {{ name = "fit", command = ["sh", "-c", "test ! -e {dir}/fail-{{side}} || {{ echo fit broke >&2; exit 4; }}; echo fit {{side}} >> {trace}"] }},
]
"#,
            trace = trace.display(),
            dir = dir.display()
        ),
    )
    .unwrap();
    path
}

/// `rigd run --dry-run` of the rig configuration `rig` with the daemon
/// settings `cfg`, and `extra` arguments.
fn rehearse(session: &Path, rig: &Path, cfg: &Path, extra: &[&str]) -> Daemon {
    let (rig, cfg) = (rig.to_str().unwrap(), cfg.to_str().unwrap());
    let mut args = vec!["--dry-run", "--config", rig, "--daemon-config", cfg];
    args.extend_from_slice(extra);
    Daemon::start(session, &args)
}

/// Every request of `requests` is refused with an error naming each of
/// `needles`.
fn all_refused<const N: usize>(d: &Daemon, requests: [Request; N], needles: &[&str]) {
    for req in requests {
        let r = d.request(req);
        assert!(!r.ok);
        let e = r.error.unwrap();
        assert!(needles.iter().all(|n| e.contains(n)), "{e}");
    }
}

/// The simulated operator: the monitor to `side`, then confirm it.
fn move_and_confirm(d: &Daemon, side: Side) {
    assert!(d.request(Request::SimMoveMonitor { side }).ok);
    let r = d.request(Request::ConfirmSide { side });
    assert!(r.ok, "confirm-side {side}: {r:?}");
}

#[test]
fn operator_flow_pause_refusals_restart_and_workers() {
    let dir = tempfile::tempdir().unwrap();
    let rig = write_rig_config(dir.path(), r#"["top", "left", "back", "right"]"#, "");
    let plan = plan_of(&rig);
    let cfg = write_config(dir.path());
    let session = dir.path().join("session");
    std::fs::write(dir.path().join("fail-left"), "").unwrap();
    let d = rehearse(&session, &rig, &cfg, &[]);

    let s = d.status();
    assert_eq!(s.engine.state, RunState::Idle);
    // The photographs the plan stores (its test photographs are apart).
    assert_eq!(s.engine.photographs_total, plan.stored_photos());
    assert!(s.operator_action.unwrap().contains("rigctl start"));

    assert!(d.request(Request::Start).ok);
    assert!(!d.request(Request::Start).ok, "a second start is refused");
    // The first side's place is confirmed like every other.
    d.wait_for("the top side to be awaited", 20.0, |s| {
        s.engine.state == RunState::awaiting_side(Side::Top)
    });
    move_and_confirm(&d, Side::Top);
    // Pause in the middle of the first side, check nothing moves, resume.
    let paused = d.request(Request::Pause);
    assert!(paused.ok, "{paused:?}");
    let a = d.wait_for("paused", 10.0, |s| s.engine.state == RunState::Paused);
    std::thread::sleep(std::time::Duration::from_millis(50));
    let b = d.status();
    assert_eq!(
        a.engine.photographs_done, b.engine.photographs_done,
        "paused capture moved on"
    );
    assert!(a.engine.photographs_done < plan.side_estimate(Side::Top).n_photos);
    assert!(d.request(Request::Resume).ok);

    let s = d.wait_for("the left side to be awaited", 20.0, |s| {
        s.engine.state == RunState::awaiting_side(Side::Left)
    });
    // The plan's photographs of the side, less the side check's test
    // photographs (kept apart, in `checks/`).
    let first = plan.side_estimate(Side::Top).n_photos - plan.side_check_shots as u64;
    assert_eq!(
        s.engine.photographs_done, first,
        "the first side is the plan's"
    );
    assert_eq!(s.engine.side, Some(Side::Left), "{:?}", s.engine);
    assert!(s.operator_action.unwrap().contains("confirm-side left"));
    // Naming the wrong side is refused; so is a move that did not happen.
    let r = d.request(Request::ConfirmSide { side: Side::Back });
    assert!(!r.ok);
    assert!(r.error.unwrap().contains("must go to the left side"));
    let r = d.request(Request::ConfirmSide { side: Side::Left });
    assert!(!r.ok);
    let e = r.error.unwrap();
    assert!(
        e.contains("test photograph") && e.contains("the top side"),
        "{e}"
    );
    assert!(
        !d.request(Request::Resume).ok,
        "resume cannot skip a monitor move"
    );
    let s = d.status();
    let refused = s.engine.side_checks.iter().find(|v| v.side == Side::Left);
    assert!(refused.is_some_and(|v| !v.accepted), "{:?}", s.engine);
    move_and_confirm(&d, Side::Left);

    let logs = d.request(Request::Logs { n: 500 }).logs.unwrap();
    assert!(
        logs.iter().any(|l| l.contains("monitor move refused")),
        "{logs:?}"
    );

    // Stop in the middle of the left side with SIGTERM.
    let s = d.wait_for("some of the left side", 20.0, |s| {
        s.engine.photographs_done > first + 10
    });
    d.terminate();
    let stopped = s;
    let stopped_at = stopped.engine.photographs_done;
    let journal = std::fs::read_to_string(session.join("journal.log")).unwrap();
    assert!(journal.contains("left"), "the journal holds the left side");

    // A restart resumes by itself (the capture was started) where it
    // stopped, its camera clock and what is left shown from the start.
    let d = rehearse(&session, &rig, &cfg, &[]);
    let s = d.status();
    assert!(s.engine.photographs_done >= stopped_at);
    assert!(
        s.engine.camera_elapsed_s >= stopped.engine.camera_elapsed_s
            && s.engine.camera_remaining_s > 0.0,
        "{:?}",
        s.engine
    );
    assert!(
        s.engine.photographs_done < first + plan.side_estimate(Side::Left).n_photos,
        "{:?}",
        s.engine
    );
    // The monitor may have moved while the daemon was down: the side in
    // progress is confirmed again (the simulated monitor of the new
    // process stands at the first side until the operator's hands move it).
    for side in [Side::Left, Side::Back, Side::Right] {
        d.wait_for("the next side to be awaited", 20.0, |s| {
            s.engine.state == RunState::awaiting_side(side)
        });
        move_and_confirm(&d, side);
    }
    let s = d.wait_for("capture and workers done", 30.0, |s| {
        s.all_done() && s.workers.len() == 4
    });
    assert_eq!(s.engine.state, RunState::Finished);
    assert_eq!(s.engine.photographs_done, s.engine.photographs_total);
    assert_eq!(
        s.engine.photographs_total,
        plan.stored_photos(),
        "the total moved"
    );
    assert_eq!(s.engine.camera_remaining_s, 0.0);
    assert!(
        s.engine.camera_elapsed_s >= plan.estimate().camera_time.as_secs_f64() * 0.9,
        "{:?}",
        s.engine
    );
    let left = s.workers.iter().find(|w| w.side == Side::Left).unwrap();
    assert_eq!(left.stage, WorkerStage::Failed);
    assert!(
        left.error.as_ref().unwrap().contains("fit broke"),
        "{left:?}"
    );
    assert!(s.operator_action.unwrap().contains("rerun-worker left"));
    for w in s.workers.iter().filter(|w| w.side != Side::Left) {
        assert_eq!(w.stage, WorkerStage::Done, "{w:?}");
    }
    // Fix the cause and rerun the failed worker by command.
    std::fs::remove_file(dir.path().join("fail-left")).unwrap();
    let r = d.request(Request::RerunWorker { side: Side::Left });
    assert!(r.ok, "{r:?}");
    let s = d.wait_for("left rerun", 20.0, |s| {
        s.workers
            .iter()
            .any(|w| w.side == Side::Left && w.stage == WorkerStage::Done)
    });
    assert_eq!(
        s.workers
            .iter()
            .find(|w| w.side == Side::Left)
            .unwrap()
            .attempts,
        2
    );
    let trace = std::fs::read_to_string(dir.path().join("trace")).unwrap();
    for side in ["top", "left", "back", "right"] {
        assert!(trace.contains(&format!("fit {side}")), "{trace}");
    }
    let logs = d.request(Request::Logs { n: 500 }).logs.unwrap();
    assert!(
        logs.iter().any(|l| l.contains("resumed after restart")),
        "{logs:?}"
    );
    assert_eq!(d.request(Request::Logs { n: 3 }).logs.unwrap().len(), 3);
    // The rehearsal took its photographs with the simulated camera: the
    // session records the rehearsal's configuration, so a real capture on
    // this session is refused.
    let recorded = rig::RigConfig::load_session(&session.join("config.toml")).unwrap();
    assert!(recorded.photographs_toy(), "{recorded:?}");
    d.terminate();
}

#[test]
fn health_watch_pauses_before_the_battery_runs_out() {
    let dir = tempfile::tempdir().unwrap();
    // Battery 20% at the start, 0.5% per photograph (200 to a charge):
    // after 9 photographs it holds 15.5%, which the camera reports as 15%,
    // the pause threshold.
    let rig = write_rig_config(
        dir.path(),
        r#"["top", "left"]"#,
        "[sim.battery]\nshots_per_charge = 200\nstart_percent = 20.0\n",
    );
    let text = std::fs::read_to_string(&rig).unwrap().replace(
        "port = \"usb:\"",
        "port = \"usb:\"\nmin_battery_percent = 15",
    );
    std::fs::write(&rig, text).unwrap();
    let cfg = write_config(dir.path());
    let session = dir.path().join("session");
    let d = rehearse(&session, &rig, &cfg, &["--start"]);
    d.wait_for("the top side to be awaited", 20.0, |s| {
        s.engine.state == RunState::awaiting_side(Side::Top)
    });
    move_and_confirm(&d, Side::Top);
    // The engine reads the camera's health after every photograph and
    // pauses before the next one, however late the daemon's own tick runs
    // on a loaded machine: photograph 10 is not taken. The side check's two
    // test photographs drained the battery too, and are not the plan's.
    let s = d.wait_for("the pause for the battery", 20.0, |s| {
        s.health_alarm.is_some() && s.engine.state != RunState::Running
    });
    assert!(
        s.health_alarm.as_ref().unwrap().contains("battery at 15 %"),
        "{s:?}"
    );
    assert!(
        s.operator_action.as_ref().unwrap().contains("battery"),
        "{s:?}"
    );
    assert!(s.report().contains("battery at 15 %"), "{}", s.report());
    let taken = 9 - plan_of(&rig).side_check_shots as u64;
    assert_eq!(s.engine.photographs_done, taken, "paused late or early");
    assert_eq!(s.engine.health.unwrap().battery_percent, Some(15));
    // Nothing more is taken while paused.
    std::thread::sleep(std::time::Duration::from_millis(50));
    assert_eq!(d.status().engine.photographs_done, taken);
    let r = d.request(Request::Resume);
    assert!(
        !r.ok && r.error.unwrap().contains("battery"),
        "resume while still low is refused"
    );
    assert!(d.request(Request::Abort).ok);
    d.wait_for("aborted", 10.0, |s| s.engine.state == RunState::Aborted);
    // After an abort every command says so, with the way back.
    all_refused(
        &d,
        [
            Request::Start,
            Request::Resume,
            Request::Pause,
            Request::Abort,
        ],
        &["(state aborted)", "resume the session"],
    );
    assert_eq!(d.status().engine.state, RunState::Aborted);
    d.terminate();
}

#[test]
fn commands_an_idle_or_running_capture_cannot_take_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let rig = write_rig_config(dir.path(), r#"["back", "left"]"#, "");
    let cfg = write_config(dir.path());
    let session = dir.path().join("session");
    let d = rehearse(&session, &rig, &cfg, &[]);
    all_refused(
        &d,
        [Request::Abort, Request::Pause, Request::Resume],
        &["(state idle)", "rigctl start"],
    );
    assert_eq!(d.status().engine.state, RunState::Idle);
    assert!(d.request(Request::Start).ok);
    let r = d.request(Request::Start);
    assert!(!r.ok && r.error.unwrap().contains("already started"));
    let r = d.request(Request::ConfirmSide { side: Side::Left });
    let e = r.error.unwrap();
    assert!(
        e.contains("confirm-side refused") && !e.contains("refused: confirm-side"),
        "{e}"
    );
    d.terminate();
}

#[test]
fn bad_daemon_config_names_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("rigd.toml");
    std::fs::write(&cfg, "[workers]\nnice = 0\nmax_paralel = 3\n").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["run", "--dry-run", "--session"])
        .arg(dir.path().join("s"))
        .arg("--config")
        .arg(write_rig_config(dir.path(), r#"["back", "left"]"#, ""))
        .arg("--daemon-config")
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("rigd.toml:3") && err.contains("max_paralel"),
        "{err}"
    );
}

#[test]
fn systemd_hears_ready_watchdog_and_stopping() {
    let dir = tempfile::tempdir().unwrap();
    let notify = dir.path().join("notify.sock");
    let listener = std::os::unix::net::UnixDatagram::bind(&notify).unwrap();
    listener
        .set_read_timeout(Some(std::time::Duration::from_secs(20)))
        .unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["run", "--dry-run", "--session"])
        .arg(dir.path().join("session"))
        .arg("--config")
        .arg(write_rig_config(dir.path(), r#"["back", "left"]"#, ""))
        .env("NOTIFY_SOCKET", &notify)
        .env("WATCHDOG_USEC", "200000")
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut seen = Vec::new();
    let mut buf = [0u8; 512];
    while !(seen.iter().any(|m: &String| m.starts_with("READY=1"))
        && seen.iter().any(|m| m == "WATCHDOG=1"))
    {
        let n = listener.recv(&mut buf).expect("a notification");
        seen.push(String::from_utf8_lossy(&buf[..n]).into_owned());
    }
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    loop {
        let n = listener.recv(&mut buf).expect("a notification");
        if String::from_utf8_lossy(&buf[..n]).starts_with("STOPPING=1") {
            break;
        }
    }
    assert!(child.wait().unwrap().success());
    assert!(seen[0].contains("STATUS=idle"), "{seen:?}");
}

/// The rehearsal as the README prints it, from the repository's root with
/// every default (`rigd run --dry-run --config config/rig.example.toml
/// --session DIR`): it takes the example's plan with the simulated camera
/// at thumbnail size, and the operator's first steps go through.
#[test]
fn the_readme_rehearsal_takes_the_examples_plan() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("rehearsal");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_rigd"))
        .current_dir(&root)
        .args([
            "run",
            "--dry-run",
            "--config",
            "config/rig.example.toml",
            "--session",
        ])
        .arg(&session)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let d = Daemon::attach(child, session.join("rigd.sock"));
    let plan = plan_of(&root.join("config/rig.example.toml"));
    let s = d.status();
    assert_eq!(s.engine.state, RunState::Idle);
    assert_eq!(s.engine.photographs_total, plan.stored_photos());
    assert!(d.request(Request::Start).ok);
    let first = plan.sides[0];
    d.wait_for("the first side to be awaited", 20.0, |s| {
        s.engine.state == RunState::awaiting_side(first)
    });
    move_and_confirm(&d, first);
    d.wait_for("photographs", 30.0, |s| s.engine.photographs_done > 20);
    let recorded = rig::RigConfig::load_session(&session.join("config.toml")).unwrap();
    assert!(recorded.photographs_toy(), "{recorded:?}");
    let camera = recorded.hemicube().unwrap().camera;
    assert!(
        camera.width <= rig::config::REHEARSAL_CAMERA_WIDTH,
        "{camera:?}"
    );
    d.terminate();
}
