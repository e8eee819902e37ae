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

#[test]
fn calibrate_takes_times_from_a_raw_bracket() {
    use hdr::synth::{radiance_ramp, SynthCamera};
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (96, 48);
    let cam = SynthCamera::new(w, h);
    let truth = radiance_ramp(w, h, 0.5, 1000.0);
    let raw_dir = dir.path().join("raw");
    std::fs::create_dir_all(&raw_dir).unwrap();
    let mut jpegs = Vec::new();
    for (k, label) in ["1/250", "1/60", "1/15", "1/4"].iter().enumerate() {
        let s = hemi::ShutterSpeed::from_label(label).unwrap();
        let p = dir.path().join(format!("shot{k}.jpg"));
        std::fs::write(&p, cam.jpeg(&truth, s, s.seconds(), k as u64).unwrap()).unwrap();
        jpegs.push(p);
        cam.write_raw(
            &truth,
            s,
            s.seconds(),
            10 + k as u64,
            &raw_dir,
            &format!("raw{k}"),
        )
        .unwrap();
    }
    let out = dir.path().join("cam.json");
    let run = |ratios_from: &std::path::Path| {
        Command::new(env!("CARGO_BIN_EXE_hdr"))
            .arg("calibrate")
            .arg("--out")
            .arg(&out)
            .arg("--ratios-from")
            .arg(ratios_from)
            .args(&jpegs)
            .output()
            .expect("run hdr")
    };
    let ok = run(&raw_dir);
    let stderr = String::from_utf8_lossy(&ok.stderr);
    assert!(ok.status.success(), "stderr: {stderr}");
    assert!(hdr::ResponseCurve::load(&out).is_ok());
    // The curve merges the JPEGs.
    let exr = dir.path().join("merged.exr");
    let merged = Command::new(env!("CARGO_BIN_EXE_hdr"))
        .arg("merge")
        .arg("--out")
        .arg(&exr)
        .arg("--curve")
        .arg(&out)
        .args(&jpegs)
        .output()
        .expect("run hdr");
    let stderr = String::from_utf8_lossy(&merged.stderr);
    assert!(merged.status.success(), "stderr: {stderr}");
    let stdout = String::from_utf8_lossy(&merged.stdout);
    assert!(stdout.contains("merged 4 shots"), "stdout: {stdout}");
    let image = hemi::RgbImage::read_exr(&exr).expect("merged EXR");
    assert_eq!((image.width, image.height), (w, h));
    assert!(image.all_finite());
    // A folder without raw files is refused, naming it.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let bad = run(&empty);
    assert!(!bad.status.success());
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        stderr.contains("empty") && stderr.contains("no raw files"),
        "stderr: {stderr}"
    );
}
