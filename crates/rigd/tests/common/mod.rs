//! Helpers shared by the daemon's integration tests: a daemon process in a
//! session directory, and a control client that waits for it.
#![allow(dead_code)]

pub mod browser;

use rigd::control::Client;
use rigd::protocol::{Request, Response};
use rigd::status::DaemonStatus;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// `config/rig.example.toml`, the configuration docs/daemon.md rehearses
/// (`rigd run --dry-run --config config/rig.example.toml ...`).
pub fn example_rig_config() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/rig.example.toml")
        .display()
        .to_string()
}

/// A small rig configuration (a 2x2 grid at 48x36 pixels, no adaptive
/// brackets, so every count is the plan's) for real hardware: the
/// rehearsal must never open it. `extra` is appended.
pub fn write_rig_config(dir: &Path, sides: &str, extra: &str) -> PathBuf {
    let path = dir.join("rig.toml");
    std::fs::write(
        &path,
        format!(
            r#"
name = "rehearsal test"
[geometry]
camera = [48, 36]
monitor = [64, 48]
grid = [2, 2]
[capture]
sides = {sides}
pattern_set = "report9"
adaptive = false
bracket = ["0.5", "2"]
aperture = 22.0
[calibration]
places = 1
tiles = [4, 4]
[camera]
backend = "gphoto2"
port = "usb:"
[display]
backend = "x11"
min_exposure_frames = 40.0
[disk]
reserve_bytes = 1000000
{extra}
"#
        ),
    )
    .unwrap();
    path
}

/// The plan a rehearsal of `config` takes.
pub fn plan_of(config: &Path) -> rig::Plan {
    let cfg = rig::RigConfig::load(config)
        .unwrap()
        .rehearsal(config)
        .unwrap();
    rig::Plan::from_config(&cfg).unwrap()
}

/// A running `rigd` process.
pub struct Daemon {
    pub child: Child,
    pub socket: PathBuf,
}

impl Daemon {
    /// Starts `rigd run` with `args` and waits for its socket.
    pub fn start(session: &Path, args: &[&str]) -> Daemon {
        let socket = session.join("rigd.sock");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_rigd"));
        cmd.arg("run")
            .arg("--session")
            .arg(session)
            .arg("--socket")
            .arg(&socket)
            .args(args)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::from(
                std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(session.with_extension("stderr.log"))
                    .unwrap(),
            ));
        let child = cmd.spawn().expect("rigd starts");
        Daemon::attach(child, socket)
    }

    /// A `rigd run` started by the caller (as a document prints it), once
    /// its socket answers.
    pub fn attach(child: Child, socket: PathBuf) -> Daemon {
        let mut d = Daemon { child, socket };
        d.wait_for_socket();
        d
    }

    fn wait_for_socket(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(30);
        while Instant::now() < deadline {
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!("rigd exited early with {status}");
            }
            if Client::connect(&self.socket).is_ok() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("rigd socket {} never appeared", self.socket.display());
    }

    pub fn client(&self) -> Client {
        Client::connect(&self.socket).expect("connects")
    }

    pub fn request(&self, req: Request) -> Response {
        self.client().request(&req).expect("answer")
    }

    pub fn status(&self) -> DaemonStatus {
        *self.request(Request::Status).status.expect("status")
    }

    /// Polls the status until `f` holds.
    pub fn wait_for(
        &self,
        what: &str,
        timeout_s: f64,
        f: impl Fn(&DaemonStatus) -> bool,
    ) -> DaemonStatus {
        let deadline = Instant::now() + Duration::from_secs_f64(timeout_s);
        loop {
            let s = self.status();
            if f(&s) {
                return s;
            }
            if Instant::now() > deadline {
                panic!(
                    "timed out waiting for {what}; status:\n{}\n{s:?}",
                    s.report()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Sends SIGTERM and waits for a clean exit.
    pub fn terminate(mut self) {
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.child.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        )
        .unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                assert!(status.success(), "rigd exited with {status} on SIGTERM");
                break;
            }
            assert!(Instant::now() < deadline, "rigd did not stop on SIGTERM");
            std::thread::sleep(Duration::from_millis(10));
        }
        assert!(!self.socket.exists(), "socket left behind");
    }

    /// Waits for the daemon to exit on its own; returns whether it succeeded.
    pub fn wait_exit(mut self, timeout_s: f64) -> bool {
        let deadline = Instant::now() + Duration::from_secs_f64(timeout_s);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status.success();
            }
            assert!(Instant::now() < deadline, "rigd did not exit");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
