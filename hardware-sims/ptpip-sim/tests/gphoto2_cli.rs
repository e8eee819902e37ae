//! The stock `gphoto2` command against the simulator, in process.
//!
//! Needs the `gphoto2` binary (scripts/setup.sh installs it); without it
//! the tests fail with that reason.

use devices::{Picture, SharedScreen};
use hemi::Side;
use ptpip_sim::{DirectViewRenderer, ServerConfig, SimCamera, SimConfig, SimServer};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// These tests are the acceptance of the simulator against the stock
/// command, so a missing command is a failure, not a skip.
fn require_gphoto2() {
    let found = Command::new("gphoto2")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok();
    assert!(
        found,
        "the gphoto2 command is not installed (scripts/setup.sh installs it)"
    );
}

/// Runs gphoto2 with a hard kill timeout (its generic capture loop never
/// gives up on missing events).
fn gphoto2(home: &Path, cwd: &Path, port: &str, args: &[&str]) -> Output {
    let mut child = Command::new("gphoto2")
        .args(["--port", port, "--camera", "PTP/IP Camera"])
        .args(args)
        .env("HOME", home)
        .env("LC_ALL", "C")
        .env("LANGUAGE", "")
        .current_dir(cwd)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start gphoto2");
    let start = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if start.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("gphoto2 {args:?} still running after 30 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().expect("output")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ptpip-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("home")).unwrap();
    d
}

#[test]
fn stock_gphoto2_sets_captures_downloads_lists_and_deletes() {
    require_gphoto2();
    let dir = temp_dir("cli");
    let home = dir.join("home");
    let screen = SharedScreen::new();
    let mut pic = Picture::black(4, 4);
    pic.data.iter_mut().for_each(|p| *p = [200, 200, 200]);
    screen.publish(Side::Top, pic);
    let camera = SimCamera::new(
        SimConfig {
            capture_overhead: Duration::from_millis(50),
            // Small chunks so the download is many data packets.
            data_chunk: 1000,
            ..SimConfig::default()
        },
        Arc::new(DirectViewRenderer::new(Arc::new(screen), 64, 48)),
    );
    let server = SimServer::start(camera, ServerConfig::default()).unwrap();
    let port = server.gphoto_port();

    let o = gphoto2(&home, &dir, &port, &["--summary"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("Hemi Simulated DSLR"), "{}", text(&o));

    let o = gphoto2(&home, &dir, &port, &["--list-config"]);
    let t = text(&o);
    for w in ["/shutterspeed", "/f-number", "/iso", "/batterylevel"] {
        assert!(t.contains(w), "{w} missing from {t}");
    }

    let o = gphoto2(
        &home,
        &dir,
        &port,
        &[
            "--set-config",
            "shutterspeed=1/30",
            "--set-config",
            "iso=400",
            "--set-config",
            "f-number=f/5.6",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let s = server.camera().settings();
    assert_eq!((s.shutter.label(), s.iso, s.aperture), ("1/30", 400, 5.6));
    let o = gphoto2(&home, &dir, &port, &["--get-config", "shutterspeed"]);
    assert!(text(&o).contains("Current: 0.0333s"), "{}", text(&o));

    let shot = dir.join("shot.jpg");
    let o = gphoto2(
        &home,
        &dir,
        &port,
        &[
            "--capture-image-and-download",
            "--filename",
            shot.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let bytes = std::fs::read(&shot).unwrap();
    let ex = exif::Reader::new()
        .read_from_container(&mut std::io::Cursor::new(&bytes))
        .unwrap();
    let t = ex
        .get_field(exif::Tag::ExposureTime, exif::In::PRIMARY)
        .unwrap();
    assert_eq!(t.display_value().to_string(), "1/30");
    assert!(image::load_from_memory(&bytes).is_ok());
    // gphoto2 deletes the shot from the card after downloading it.
    assert!(
        server.camera().files().is_empty(),
        "{:?}",
        server.camera().files()
    );

    let o = gphoto2(
        &home,
        &dir,
        &port,
        &[
            "--capture-image-and-download",
            "--keep",
            "--filename",
            "kept.jpg",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let o = gphoto2(&home, &dir, &port, &["--list-files"]);
    assert!(text(&o).contains("IMG_0002.JPG"), "{}", text(&o));
    let o = gphoto2(&home, &dir, &port, &["--delete-all-files", "--recurse"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(server.camera().files().is_empty());
    // libgphoto2 kept its settings file in our HOME, not the real one.
    assert!(home.join(".gphoto").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn stock_gphoto2_reports_a_full_card_and_a_busy_camera() {
    require_gphoto2();
    let dir = temp_dir("faults");
    let home = dir.join("home");
    let camera = SimCamera::new(
        SimConfig {
            capture_overhead: Duration::from_millis(20),
            ..SimConfig::default()
        },
        Arc::new(DirectViewRenderer::new(
            Arc::new(SharedScreen::new()),
            16,
            16,
        )),
    );
    let server = SimServer::start(camera, ServerConfig::default()).unwrap();
    let port = server.gphoto_port();
    server.set_faults(|f| f.card_full = true);
    let o = gphoto2(&home, &dir, &port, &["--capture-image-and-download"]);
    assert!(!o.status.success(), "{}", text(&o));
    server.set_faults(|f| {
        f.card_full = false;
        f.busy_captures = 1;
    });
    // Busy: gphoto2's capture loop would wait for events that never come,
    // so trigger without waiting; the refusal comes back at once.
    let o = gphoto2(&home, &dir, &port, &["--trigger-capture"]);
    assert!(!o.status.success(), "{}", text(&o));
    let o = gphoto2(&home, &dir, &port, &["--trigger-capture"]);
    assert!(o.status.success(), "{}", text(&o));
    let start = Instant::now();
    while server.camera().files().is_empty() && start.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(server.camera().files().len(), 1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn stock_gphoto2_takes_its_canon_eos_path_against_the_canon_personality() {
    require_gphoto2();
    let dir = temp_dir("canon");
    let home = dir.join("home");
    let camera = SimCamera::new(
        SimConfig {
            capture_overhead: Duration::from_millis(50),
            data_chunk: 1000,
            ..SimConfig::canon_eos()
        },
        Arc::new(DirectViewRenderer::new(
            Arc::new(SharedScreen::new()),
            32,
            24,
        )),
    );
    let server = SimServer::start(camera, ServerConfig::default()).unwrap();
    let port = server.gphoto_port();

    let o = gphoto2(&home, &dir, &port, &["--summary"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("Manufacturer: Canon Inc."), "{t}");
    assert!(t.contains("Model: Canon EOS 5D Mark II"), "{t}");
    assert!(t.contains("Canon EOS Capture"), "{t}");

    let o = gphoto2(&home, &dir, &port, &["--get-config", "shutterspeed"]);
    let t = text(&o);
    assert!(t.contains("Current: 1/125"), "{t}");
    assert!(t.contains(" 1/4000\n") && t.contains(" 30\n"), "{t}");
    let o = gphoto2(
        &home,
        &dir,
        &port,
        &[
            "--set-config",
            "shutterspeed=1/125",
            "--set-config",
            "shutterspeed=1/60",
            "--set-config",
            "iso=800",
            "--set-config",
            "aperture=11",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let s = server.camera().settings();
    assert_eq!((s.shutter.label(), s.iso, s.aperture), ("1/60", 800, 11.0));

    // libgphoto2's default target is internal RAM: the shot is fetched
    // with GetPartialObject and never reaches the card.
    let o = gphoto2(
        &home,
        &dir,
        &port,
        &["--capture-image-and-download", "--filename", "ram.jpg"],
    );
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("/capt0000.jpg"), "{t}");
    // (libgphoto2 sets the target back to the card when it closes.)
    assert!(server.camera().files().is_empty());
    let bytes = std::fs::read(dir.join("ram.jpg")).unwrap();
    assert!(image::load_from_memory(&bytes).is_ok());

    let o = gphoto2(
        &home,
        &dir,
        &port,
        &[
            "--set-config",
            "capturetarget=Memory card",
            "--capture-image-and-download",
            "--keep",
            "--filename",
            "card.jpg",
        ],
    );
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert_eq!(
        server.camera().capture_destination(),
        ptpip_sim::eos::DEST_CARD
    );
    assert!(t.contains("DCIM/100CANON/IMG_0002.JPG"), "{t}");
    assert_eq!(server.camera().files(), vec!["/DCIM/100CANON/IMG_0002.JPG"]);
    let bytes = std::fs::read(dir.join("card.jpg")).unwrap();
    let ex = exif::Reader::new()
        .read_from_container(&mut std::io::Cursor::new(&bytes))
        .unwrap();
    let t = ex
        .get_field(exif::Tag::ExposureTime, exif::In::PRIMARY)
        .unwrap();
    assert_eq!(t.display_value().to_string(), "1/60");
    let _ = std::fs::remove_dir_all(&dir);
}
