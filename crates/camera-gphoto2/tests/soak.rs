//! Soak: thousands of captures through the gphoto2 backend against the
//! PTP/IP simulator, watching the memory of the camera host and of this
//! process. Opt-in (not in the default suite):
//! `SOAK_CAPTURES=5000 cargo test -p camera-gphoto2 --test soak -- --ignored --nocapture`
//! (default 5000; the first 10% are warm-up). Fails if either process grows
//! by 10% or more after warm-up. `SOAK_VENDOR=canon-eos` soaks the Canon EOS
//! personality (libgphoto2's EOS code path: GetEvent polling, remote
//! release) instead of the generic PTP one.

use camera_gphoto2::{Gphoto2Camera, Gphoto2Config, HostCommand};
use devices::{Camera, ExposureSettings, ImageFormat, Picture, SharedScreen};
use hemi::{ShutterSpeed, Side};
use ptpip_sim::{DirectViewRenderer, ServerConfig, SimCamera, SimConfig, SimServer};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

#[test]
#[ignore = "soak run, minutes long: run with --ignored"]
fn soak_captures_keep_memory_flat() {
    let n: usize = std::env::var("SOAK_CAPTURES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5000);
    let warm = (n / 10).max(1);
    let dir = std::env::temp_dir().join(format!("gphoto2-soak-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("home")).expect("temp dir");
    let screen = SharedScreen::new();
    screen.publish(Side::Top, Picture::black(2, 2));
    let vendor = std::env::var("SOAK_VENDOR").unwrap_or_else(|_| "generic".into());
    let body = match vendor.as_str() {
        "generic" => SimConfig::default(),
        "canon-eos" => SimConfig::canon_eos(),
        other => panic!("SOAK_VENDOR={other}: expected generic or canon-eos"),
    };
    println!("personality {vendor}, {n} captures");
    let camera = SimCamera::new(
        SimConfig {
            capture_overhead: Duration::ZERO,
            ..body
        },
        Arc::new(DirectViewRenderer::new(Arc::new(screen), 32, 24)),
    );
    let server = SimServer::start(camera, ServerConfig::default()).expect("simulator");
    let cfg = Gphoto2Config {
        model: "PTP/IP Camera".into(),
        port: server.gphoto_port(),
        host: HostCommand {
            program: env!("CARGO_BIN_EXE_gphoto2-camera-host").into(),
            args: vec![],
        },
        home: Some(dir.join("home")),
        open_timeout: Duration::from_secs(20),
        call_timeout: Duration::from_secs(10),
        capture_timeout: Duration::from_secs(10),
        format: ImageFormat::Jpeg,
        check_exif: true,
        delete_from_card: true,
        clear_card_on_open: true,
        complete_grace: Duration::from_secs(2),
        card: camera_gphoto2::CardRecord::default(),
        busy_retries: 3,
        busy_pause: Duration::from_millis(100),
        busy_pause_max: Duration::from_millis(100),
        recover_attempts: 2,
        autofocus: camera_gphoto2::AutofocusPolicy::default(),
        allow_ram_target: false,
        stop_holders: false,
        serial: None,
        host_rss_limit: None,
    };
    let mut cam = Gphoto2Camera::open(cfg).expect("open");
    cam.set_exposure(&ExposureSettings {
        shutter: ShutterSpeed::from_label("1/4000").expect("speed"),
        iso: 100,
        aperture: 8.0,
    })
    .expect("settings");
    let out = dir.join("session");
    let me = std::process::id();
    let start = Instant::now();
    let (mut host_warm, mut self_warm) = (0, 0);
    println!(
        "{:>7} {:>12} {:>12} {:>9}",
        "capture", "host RSS KiB", "self RSS KiB", "elapsed s"
    );
    for i in 1..=n {
        let files = cam.capture(&out, "soak").expect("capture");
        for f in files {
            let _ = std::fs::remove_file(f.path);
        }
        if i == warm {
            host_warm = rss_kib(cam.host_pid().expect("host"));
            self_warm = rss_kib(me);
        }
        if i == warm || i % (n / 10).max(1) == 0 || i == n {
            println!(
                "{i:>7} {:>12} {:>12} {:>9.1}",
                rss_kib(cam.host_pid().expect("host")),
                rss_kib(me),
                start.elapsed().as_secs_f64()
            );
        }
    }
    let host_end = rss_kib(cam.host_pid().expect("host"));
    let self_end = rss_kib(me);
    let growth = |a: u64, b: u64| 100.0 * (b as f64 - a as f64) / a.max(1) as f64;
    println!(
        "captures {n}, warm-up {warm}: host RSS {host_warm} -> {host_end} KiB ({:+.1}%), self {self_warm} -> {self_end} KiB ({:+.1}%), {:.1} ms/capture, recovery {:?}",
        growth(host_warm, host_end),
        growth(self_warm, self_end),
        start.elapsed().as_secs_f64() * 1000.0 / n as f64,
        cam.stats()
    );
    drop(cam);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        growth(host_warm, host_end) < 10.0,
        "camera host memory grew"
    );
    assert!(growth(self_warm, self_end) < 10.0, "supervisor memory grew");
}
