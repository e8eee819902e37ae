//! Access to the control socket: its file mode, and other users refused
//! both by the kernel (mode 0600) and by the daemon's peer-credential
//! check (when the mode is widened by mistake).

mod common;

use common::{example_rig_config, Daemon};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::process::CommandExt;
use std::process::Command;

const NOBODY: u32 = 65534;

fn session_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    // Let other users reach the socket's directory, so only the socket's own
    // mode and the daemon's check stand in their way.
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    dir
}

fn rigctl_as_nobody(socket: &std::path::Path) -> std::process::Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_rigctl"));
    cmd.arg("--socket").arg(socket).arg("status");
    // SAFETY: these calls only change the child's own credentials, between
    // fork and exec: root's supplementary groups are dropped, then the group
    // and user become nobody's.
    unsafe {
        cmd.pre_exec(|| {
            use nix::unistd::{setgid, setgroups, setuid, Gid, Uid};
            setgroups(&[]).map_err(std::io::Error::from)?;
            setgid(Gid::from_raw(NOBODY)).map_err(std::io::Error::from)?;
            setuid(Uid::from_raw(NOBODY)).map_err(std::io::Error::from)
        });
    }
    cmd.output().expect("rigctl runs as nobody")
}

fn is_root() -> bool {
    nix::unistd::Uid::effective().is_root()
}

#[test]
fn socket_is_created_with_mode_0600_and_answers_its_owner() {
    let dir = session_dir();
    let session = dir.path().join("session");
    let d = Daemon::start(&session, &["--dry-run", "--config", &example_rig_config()]);
    let mode = std::fs::metadata(&d.socket).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    let out = Command::new(env!("CARGO_BIN_EXE_rigctl"))
        .arg("--socket")
        .arg(&d.socket)
        .args(["--json", "status"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let resp: rigd::Response = serde_json::from_slice(&out.stdout).unwrap();
    assert!(resp.ok);
    d.terminate();
}

#[test]
fn another_user_is_refused_by_the_socket_mode() {
    if !is_root() {
        // Switching to another user needs root; CI runs as root.
        eprintln!("not root: the refusal of another user cannot be exercised here");
        assert!(!nix::unistd::Uid::effective().is_root());
        return;
    }
    let dir = session_dir();
    let session = dir.path().join("session");
    std::fs::create_dir_all(&session).unwrap();
    std::fs::set_permissions(&session, std::fs::Permissions::from_mode(0o755)).unwrap();
    let d = Daemon::start(&session, &["--dry-run", "--config", &example_rig_config()]);
    let out = rigctl_as_nobody(&d.socket);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("Permission denied") || err.contains("permission denied"),
        "{err}"
    );
    d.terminate();
}

#[test]
fn another_user_is_refused_by_the_peer_check_even_on_a_widened_socket() {
    if !is_root() {
        eprintln!("not root: the refusal of another user cannot be exercised here");
        assert!(!nix::unistd::Uid::effective().is_root());
        return;
    }
    let dir = session_dir();
    let session = dir.path().join("session");
    std::fs::create_dir_all(&session).unwrap();
    std::fs::set_permissions(&session, std::fs::Permissions::from_mode(0o755)).unwrap();
    let d = Daemon::start(&session, &["--dry-run", "--config", &example_rig_config()]);
    std::fs::set_permissions(&d.socket, std::fs::Permissions::from_mode(0o666)).unwrap();
    let out = rigctl_as_nobody(&d.socket);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("permission denied: uid 65534"), "{err}");
    // The daemon is unharmed and still answers its owner.
    assert!(d.status().pid > 0);
    let logs = d.request(rigd::Request::Logs { n: 100 }).logs.unwrap();
    assert!(logs.iter().any(|l| l.contains("refused")), "{logs:?}");
    d.terminate();
}

/// Waits for the dashboard's socket and its URL file.
fn web_socket_url(session: &std::path::Path, socket: &std::path::Path) -> String {
    let file = session.join(rigd::daemon::WEB_URL_FILE);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    loop {
        if let Ok(t) = std::fs::read_to_string(&file) {
            if socket.exists() && !t.trim().is_empty() {
                return t.trim().to_string();
            }
        }
        assert!(std::time::Instant::now() < deadline, "no web socket");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

#[test]
fn dashboard_on_a_unix_socket_reads_freely_and_lets_its_owner_act() {
    use common::browser::http_unix;
    let dir = session_dir();
    let session = dir.path().join("session");
    let web = dir.path().join("web.sock");
    // A stale socket file (no server behind it) is replaced.
    drop(std::os::unix::net::UnixListener::bind(&web).unwrap());
    let arg = format!("unix:{}", web.display());
    let d = Daemon::start(
        &session,
        &[
            "--dry-run",
            "--config",
            &example_rig_config(),
            "--web",
            &arg,
        ],
    );
    let url = web_socket_url(&session, &web);
    assert!(url.starts_with("http+unix://"), "{url}");
    let mode = std::fs::metadata(&web).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);

    let (status, _, body) = http_unix(&web, "GET", "/", &[], b"");
    let page = String::from_utf8_lossy(&body);
    assert_eq!(status, 200, "{page}");
    // This user passes the control socket's check: the page has the
    // buttons without the token.
    assert!(page.contains("id=\"start\""), "{page}");
    assert!(!page.contains("id=\"read-only\""), "{page}");
    let (status, _, json) = http_unix(&web, "GET", "/status.json", &[], b"");
    assert_eq!(status, 200);
    let st: rigd::status::DaemonStatus = serde_json::from_slice(&json).unwrap();
    assert_eq!(st.engine.state, rigd::engine::RunState::Idle);

    // A cross-site page reaching a forwarded socket may not act as its
    // forwarder; a foreign Host is refused.
    let foreign = [
        ("Origin", "https://evil.example"),
        ("Accept", "application/json"),
    ];
    let (status, _, body) = http_unix(&web, "POST", "/control/start", &foreign, b"");
    assert_eq!(status, 403, "{}", String::from_utf8_lossy(&body));
    let (status, _, _) = http_unix(&web, "GET", "/", &[("Host", "evil.example")], b"");
    assert_eq!(status, 403);
    assert_eq!(d.status().engine.state, rigd::engine::RunState::Idle);

    // The owner starts the capture with no token.
    let json = [("Accept", "application/json")];
    let (status, _, body) = http_unix(&web, "POST", "/control/start", &json, b"");
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    d.wait_for("the capture to start", 20.0, |s| {
        s.engine.state != rigd::engine::RunState::Idle
    });

    // A second daemon may not take the live socket.
    let other = dir.path().join("other");
    let out = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["run", "--dry-run", "--config", &example_rig_config()])
        .args(["--web", &arg, "--session"])
        .arg(&other)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("in use"), "{err}");
    assert!(web.exists(), "the live socket stays");

    d.terminate();
    assert!(!web.exists(), "the socket is removed on exit");
}
