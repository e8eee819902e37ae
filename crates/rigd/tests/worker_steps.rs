//! The worker steps' failures as the supervisor sees them: the last line
//! of standard error is the whole account.

use std::process::Command;

#[test]
fn a_failed_step_ends_its_output_with_the_whole_reason_even_with_backtraces_on() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-session");
    let out = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["merge-side", "--session"])
        .arg(&missing)
        .args(["--side", "top"])
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let last = stderr
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("");
    assert!(
        last.contains("no-session") && last.contains("not a session directory"),
        "last line {last:?} of {stderr}"
    );
}
