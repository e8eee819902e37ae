//! The daemon as the README prints it, with every default: `rigd run
//! --config config/rig.sim.toml --session DIR --start`, run from the
//! repository's root, no daemon configuration, the default socket and the
//! built-in worker steps. Driven through the control socket like an
//! operator with `rigctl` would, it must end with a fitted field per side
//! that re-lights. A second engine on the same session (another daemon on
//! another socket, or `rig capture`) is refused before it opens anything,
//! naming the first.

use hemi::Side;
use rigd::control::Client;
use rigd::protocol::Request;
use rigd::status::DaemonStatus;
use rigd::workers::WorkerStage;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `rigd run --config config/rig.sim.toml --session SESSION --start`.
fn readme_daemon(session: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_rigd"))
        .current_dir(repo_root())
        .args(["run", "--config", "config/rig.sim.toml", "--session"])
        .arg(session)
        .arg("--start")
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(
            std::fs::File::create(session.with_extension("stderr.log")).unwrap(),
        ))
        .spawn()
        .expect("rigd starts")
}

fn connect(socket: &Path, child: &mut Child) -> Client {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("rigd exited early with {status}");
        }
        if let Ok(c) = Client::connect(socket) {
            return c;
        }
        assert!(
            Instant::now() < deadline,
            "no socket at {}",
            socket.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn status(c: &mut Client) -> DaemonStatus {
    *c.request(&Request::Status).unwrap().status.unwrap()
}

struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn the_readme_daemon_command_runs_to_fitted_fields_and_owns_its_session() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("scan");
    std::fs::create_dir_all(&session).unwrap();
    let mut daemon = Killed(readme_daemon(&session));
    let mut c = connect(&session.join("rigd.sock"), &mut daemon.0);

    // A second daemon on the same session, with a socket of its own, is
    // refused at once, naming the first; the first's journal is untouched.
    let journal = session.join("journal.log");
    let before = std::fs::read(&journal).unwrap();
    let other = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .current_dir(repo_root())
        .args(["run", "--config", "config/rig.sim.toml", "--session"])
        .arg(&session)
        .arg("--socket")
        .arg(dir.path().join("other.sock"))
        .arg("--start")
        .output()
        .unwrap();
    assert!(!other.status.success());
    let err = String::from_utf8_lossy(&other.stderr);
    assert!(
        err.contains(&format!("is in use by PID {}", daemon.0.id())) && err.contains("rigd run"),
        "{err}"
    );
    assert!(!dir.path().join("other.sock").exists());
    let after = std::fs::read(&journal).unwrap();
    assert!(after.starts_with(&before), "the journal was rewritten");
    // So is a rehearsal engine on it.
    let rehearsal = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .current_dir(repo_root())
        .args([
            "run",
            "--dry-run",
            "--config",
            "config/rig.sim.toml",
            "--session",
        ])
        .arg(&session)
        .arg("--socket")
        .arg(dir.path().join("third.sock"))
        .output()
        .unwrap();
    assert!(!rehearsal.status.success());
    assert!(
        String::from_utf8_lossy(&rehearsal.stderr).contains("is in use by PID"),
        "{}",
        String::from_utf8_lossy(&rehearsal.stderr)
    );

    // The operator's part: move the monitor and confirm each side.
    let deadline = Instant::now() + Duration::from_secs(600);
    let s = loop {
        let s = status(&mut c);
        if let Some(side) = s.engine.state.awaited_side() {
            assert!(c.request(&Request::SimMoveMonitor { side }).unwrap().ok);
            let r = c.request(&Request::ConfirmSide { side }).unwrap();
            assert!(r.ok, "confirm-side {side}: {r:?}");
        }
        assert!(
            !matches!(s.engine.state, rigd::RunState::Failed { .. }),
            "{}",
            s.report()
        );
        if s.all_done() {
            break s;
        }
        assert!(Instant::now() < deadline, "not done:\n{}", s.report());
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(s.engine.state, rigd::RunState::Finished);
    assert_eq!(s.phase(), "finished");
    assert_eq!(s.engine.photographs_done, s.engine.photographs_total);
    assert_eq!(s.engine.camera_remaining_s, 0.0);
    for w in &s.workers {
        assert_eq!(w.stage, WorkerStage::Done, "{}", s.report());
    }
    // Commands on a finished capture are refused with the state and a next step.
    for req in [
        Request::Start,
        Request::Pause,
        Request::Resume,
        Request::Abort,
    ] {
        let r = c.request(&req).unwrap();
        assert!(!r.ok);
        let e = r.error.unwrap();
        assert!(e.contains("(state finished)"), "{e}");
    }
    drop(c);
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(daemon.0.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    assert!(daemon.0.wait().unwrap().success());

    // The fields the default workers wrote load and re-light.
    let manifest = hemi::DatasetManifest::load(&session.join("dataset")).unwrap();
    let fields: Vec<fit::ReflectanceField> = [Side::Back, Side::Left]
        .iter()
        .map(|side| {
            fit::ReflectanceField::load(&session.join("fields").join(format!("{side}.rf"))).unwrap()
        })
        .collect();
    let sky = vlab::envmaps::by_name("sky", 64, 32).unwrap();
    let img = fit::relight::relight(&fields, &manifest.geometry, &sky, 0.0, 1.0).unwrap();
    assert!(img.all_finite());
    assert!(img.data.iter().any(|p| p[0] > 0.0));
}
