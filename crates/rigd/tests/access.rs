//! Access to the control socket: its file mode, and other users refused
//! both by the kernel (mode 0600) and by the daemon's peer-credential
//! check (when the mode is widened by mistake).

mod common;

use common::Daemon;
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
    let d = Daemon::start(&session, &["--dry-run"]);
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
    let d = Daemon::start(&session, &["--dry-run"]);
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
    let d = Daemon::start(&session, &["--dry-run"]);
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
