//! The `hdr` command as a user runs it: a reader that stops early (`| head`)
//! ends it quietly, and errors still say what went wrong.

use std::process::{Command, Stdio};

#[test]
fn closed_stdout_ends_quietly() {
    // A pipe whose reading end is already closed: every write gets EPIPE.
    let (reader, writer) = std::io::pipe().expect("pipe");
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_hdr"))
        .args(["plan", "--range", "0.01:500", "--snr", "20"])
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .expect("run hdr");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "status {:?}, stderr {stderr}",
        out.status
    );
    assert!(!stderr.contains("panicked"), "stderr: {stderr}");
    assert!(!stderr.contains("error"), "stderr: {stderr}");
}

#[test]
fn bad_range_is_an_error_on_stderr() {
    let out = Command::new(env!("CARGO_BIN_EXE_hdr"))
        .args(["plan", "--range", "nonsense", "--snr", "20"])
        .output()
        .expect("run hdr");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("MIN:MAX"), "stderr: {stderr}");
}
