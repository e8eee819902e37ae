//! The gphoto2 backend against the PTP/IP simulator, through the real
//! libgphoto2: settings, captures, RAW+JPEG, folder roll-over, and faults
//! (hang, dropped connection, busy, full card) with nothing lost.

use camera_gphoto2::{Gphoto2Camera, Gphoto2Config, HostCommand};
use devices::{Camera, CameraErrorKind, ExposureSettings, ImageFormat, Picture, SharedScreen};
use hemi::{ShutterSpeed, Side};
use ptpip_sim::{DirectViewRenderer, ServerConfig, ShotRequest, SimCamera, SimConfig, SimServer};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

struct Rig {
    server: SimServer,
    dir: PathBuf,
}

impl Drop for Rig {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn rig(name: &str, sim: SimConfig) -> Rig {
    let dir = std::env::temp_dir().join(format!("gphoto2-backend-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("home")).unwrap();
    let screen = SharedScreen::new();
    let mut pic = Picture::black(2, 2);
    pic.data[0] = [255, 255, 255];
    screen.publish(Side::Back, pic);
    let camera = SimCamera::new(
        sim,
        Arc::new(DirectViewRenderer::new(Arc::new(screen), 48, 32)),
    );
    let server = SimServer::start(camera, ServerConfig::default()).unwrap();
    Rig { server, dir }
}

fn sim_config() -> SimConfig {
    SimConfig {
        capture_overhead: Duration::from_millis(30),
        data_chunk: 4096,
        ..SimConfig::default()
    }
}

fn config(r: &Rig) -> Gphoto2Config {
    Gphoto2Config {
        model: "PTP/IP Camera".into(),
        port: r.server.gphoto_port(),
        host: HostCommand {
            program: env!("CARGO_BIN_EXE_gphoto2-camera-host").into(),
            args: vec![],
        },
        home: Some(r.dir.join("home")),
        open_timeout: Duration::from_secs(20),
        call_timeout: Duration::from_secs(10),
        capture_timeout: Duration::from_secs(10),
        format: ImageFormat::Jpeg,
        check_exif: true,
        delete_from_card: true,
        clear_card_on_open: true,
        complete_grace: Duration::from_millis(500),
        card: camera_gphoto2::CardRecord::default(),
        busy_retries: 3,
        busy_pause: Duration::from_millis(50),
        busy_pause_max: Duration::from_millis(50),
        recover_attempts: 2,
        autofocus: camera_gphoto2::AutofocusPolicy::default(),
        allow_ram_target: false,
        stop_holders: false,
        serial: None,
        host_rss_limit: None,
    }
}

fn settings(shutter: &str, iso: u32, aperture: f32) -> ExposureSettings {
    ExposureSettings {
        shutter: ShutterSpeed::from_label(shutter).unwrap(),
        iso,
        aperture,
    }
}

#[test]
fn settings_capture_download_health() {
    let r = rig("basic", sim_config());
    let mut cam = Gphoto2Camera::open(config(&r)).unwrap();
    assert_eq!(cam.info().model, "PTP/IP Camera");
    let s = settings("1/60", 200, 5.6);
    cam.set_exposure(&s).unwrap();
    assert_eq!(r.server.camera().settings(), s);
    let out = r.dir.join("session");
    let files = cam.capture(&out, "top_p0001_b00").unwrap();
    assert_eq!(files.len(), 1);
    assert_eq!(files[0].path, out.join("top_p0001_b00.jpg"));
    assert_eq!(files[0].format, ImageFormat::Jpeg);
    let ex = camera_gphoto2::exifcheck::read_exposure(&files[0].path).unwrap();
    assert_eq!(ex.iso, Some(200));
    assert!((ex.seconds.unwrap() - 1.0 / 60.0).abs() < 1e-9);
    // Downloaded shots do not stay on the card.
    assert!(r.server.camera().files().is_empty());
    let h = cam.health().unwrap();
    assert_eq!(h.battery_percent, Some(87));
    assert!(h.free_bytes.unwrap() > 1 << 30);
    assert!(h.available_shots.unwrap() > 1000);
    cam.keep_awake().unwrap();
    cam.drain_events().unwrap();
    // A second shot at other settings: the EXIF follows.
    cam.set_exposure(&settings("0.3", 100, 8.0)).unwrap();
    let files = cam.capture(&out, "top_p0001_b01").unwrap();
    let ex = camera_gphoto2::exifcheck::read_exposure(&files[0].path).unwrap();
    assert!((ex.seconds.unwrap() - 0.3).abs() < 1e-9);
    assert_eq!(cam.stats().host_starts, 1);
    // A speed the body lacks is refused, not rounded to a neighbour.
    let e = cam
        .set_exposure(&settings("1/4000", 100, 11.5))
        .unwrap_err();
    assert_eq!(e.kind, CameraErrorKind::Unsupported, "{e}");
}

#[test]
fn raw_plus_jpeg_across_a_folder_roll_over() {
    let r = rig(
        "rawjpeg",
        SimConfig {
            format: ImageFormat::RawPlusJpeg,
            files_per_folder: 2,
            ..sim_config()
        },
    );
    let mut cfg = config(&r);
    cfg.format = ImageFormat::RawPlusJpeg;
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    let out = r.dir.join("session");
    for i in 0..3 {
        let files = cam.capture(&out, &format!("shot{i}")).unwrap();
        assert_eq!(files.len(), 2, "{files:?}");
        for f in &files {
            assert!(f.path.is_file(), "{}", f.path.display());
        }
        assert!(files.iter().any(|f| f.path.extension().unwrap() == "dng"));
    }
    // The third shot went to 101CANON and still came down; nothing remains.
    assert_eq!(r.server.camera().shots(), 3);
    assert!(r.server.camera().files().is_empty());
}

/// Puts a photograph on the card as if taken before the run; its path.
fn shot_before_the_run(r: &Rig) -> String {
    let before = r.server.camera().files();
    r.server
        .camera()
        .store_shot(&ShotRequest {
            settings: settings("1/125", 100, 8.0),
            format: ImageFormat::Jpeg,
            sequence: 1,
            model: "PTP/IP Camera".into(),
            taken_at: "2026:01:01 12:00:00".into(),
        })
        .unwrap();
    let mut added: Vec<String> = r
        .server
        .camera()
        .files()
        .into_iter()
        .filter(|f| !before.contains(f))
        .collect();
    assert_eq!(added.len(), 1, "{added:?}");
    added.remove(0)
}

#[test]
fn a_hung_capture_kills_the_host_and_the_capture_goes_on() {
    let r = rig("hang", sim_config());
    let old = shot_before_the_run(&r);
    let mut cfg = config(&r);
    cfg.capture_timeout = Duration::from_secs(3);
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    // Opening deletes nothing the run did not leave.
    assert_eq!(cam.stats().cleared_files, 0);
    assert_eq!(r.server.camera().files(), vec![old.clone()]);
    cam.set_exposure(&settings("1/125", 400, 8.0)).unwrap();
    let first_pid = cam.host_pid().unwrap();
    r.server.set_faults(|f| f.hang_next_capture = true);
    let out = r.dir.join("session");
    let files = cam.capture(&out, "shot").unwrap();
    assert_eq!(files.len(), 1);
    let st = cam.stats();
    assert_eq!(st.timeouts, 1, "{st:?}");
    assert_eq!(st.host_starts, 2, "{st:?}");
    assert_ne!(cam.host_pid().unwrap(), first_pid);
    // The hung shot's file was left on the card and cleared on reopening,
    // the photograph from before the run was not; the settings were applied
    // again to the new host.
    assert_eq!(st.cleared_files, 1, "{st:?}");
    assert_eq!(r.server.camera().settings().iso, 400);
    assert_eq!(r.server.camera().files(), vec![old]);
    // One PTP session at a time throughout.
    assert_eq!(r.server.max_open_sessions(), 1);
    let ex = camera_gphoto2::exifcheck::read_exposure(&files[0].path).unwrap();
    assert_eq!(ex.iso, Some(400));
}

#[test]
fn a_dropped_connection_is_reopened_and_busy_is_retried() {
    let r = rig("drop", sim_config());
    let mut cam = Gphoto2Camera::open(config(&r)).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    let out = r.dir.join("session");
    r.server.set_faults(|f| f.drop_next_capture = true);
    let files = cam.capture(&out, "a").unwrap();
    assert_eq!(files.len(), 1);
    assert!(cam.stats().reopens >= 1, "{:?}", cam.stats());
    r.server.set_faults(|f| f.busy_captures = 2);
    let files = cam.capture(&out, "b").unwrap();
    assert_eq!(files.len(), 1);
    assert_eq!(cam.stats().busy_retries, 2);
    // Busy for longer than the retries allow: reported as Busy.
    r.server.set_faults(|f| f.busy_captures = 10);
    let e = cam.capture(&out, "c").unwrap_err();
    assert_eq!(e.kind, CameraErrorKind::Busy, "{e}");
    r.server.set_faults(|f| f.busy_captures = 0);
    assert_eq!(cam.capture(&out, "c").unwrap().len(), 1);
    assert!(
        out.join("a.jpg").is_file() && out.join("b.jpg").is_file() && out.join("c.jpg").is_file()
    );
}

#[test]
fn a_full_card_stops_resumably() {
    let r = rig("full", sim_config());
    let mut cam = Gphoto2Camera::open(config(&r)).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    let out = r.dir.join("session");
    r.server.set_faults(|f| f.card_full = true);
    let e = cam.capture(&out, "x").unwrap_err();
    assert_eq!(e.kind, CameraErrorKind::CardFull, "{e}");
    assert!(!out.join("x.jpg").exists());
    assert_eq!(cam.health().unwrap().available_shots, Some(0));
    r.server.set_faults(|f| f.card_full = false);
    assert_eq!(cam.capture(&out, "x").unwrap().len(), 1);
}

#[test]
fn a_slow_camera_is_waited_for() {
    let r = rig("slow", sim_config());
    // Every reply late by 150 ms: well inside libgphoto2's 2.5 s read timeout.
    r.server.set_faults(|f| f.slow = Duration::from_millis(150));
    let mut cam = Gphoto2Camera::open(config(&r)).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    let out = r.dir.join("session");
    assert_eq!(cam.capture(&out, "slow").unwrap().len(), 1);
    let st = cam.stats();
    assert_eq!(
        (st.timeouts, st.reopens, st.host_starts),
        (0, 0, 1),
        "{st:?}"
    );
}

#[test]
fn canon_eos_path_settings_capture_health_and_capture_target_drift() {
    let r = rig(
        "canon",
        SimConfig {
            capture_overhead: Duration::from_millis(30),
            data_chunk: 4096,
            ..SimConfig::canon_eos()
        },
    );
    let mut cam = Gphoto2Camera::open(config(&r)).unwrap();
    let s = settings("1/125", 400, 5.6);
    cam.set_exposure(&s).unwrap();
    assert_eq!(r.server.camera().settings(), s);
    let out = r.dir.join("session");
    let files = cam.capture(&out, "left_p0001_b00").unwrap();
    assert_eq!(files.len(), 1);
    let ex = camera_gphoto2::exifcheck::read_exposure(&files[0].path).unwrap();
    assert_eq!(ex.iso, Some(400));
    // libgphoto2's Canon default is RAM; the backend put the target on the card.
    assert_eq!(
        r.server.camera().capture_destination(),
        ptpip_sim::eos::DEST_CARD
    );
    assert!(r.server.camera().files().is_empty());
    let h = cam.health().unwrap();
    // EOS reports battery in steps: 87% is the 75% step.
    assert_eq!(h.battery_percent, Some(75));
    assert!(h.available_shots.unwrap() > 1000);
    cam.keep_awake().unwrap();
    let fixes = cam.stats().target_fixes;

    // The body silently switches to RAM at the next release: the shot still
    // arrives (from RAM), and the target goes back to the card.
    r.server.set_faults(|f| f.target_to_ram = true);
    cam.set_exposure(&settings("1/30", 400, 5.6)).unwrap();
    let files = cam.capture(&out, "left_p0001_b01").unwrap();
    assert_eq!(files.len(), 1);
    let ex = camera_gphoto2::exifcheck::read_exposure(&files[0].path).unwrap();
    assert!((ex.seconds.unwrap() - 1.0 / 30.0).abs() < 1e-9);
    assert_eq!(cam.stats().target_fixes, fixes + 1);
    assert_eq!(
        r.server.camera().capture_destination(),
        ptpip_sim::eos::DEST_CARD
    );
    let files = cam.capture(&out, "left_p0001_b02").unwrap();
    assert_eq!(files.len(), 1);
    assert_eq!(cam.stats().target_fixes, fixes + 1);
    assert_eq!(r.server.camera().shots(), 3);
    assert!(r.server.camera().files().is_empty());
    for stem in ["left_p0001_b00", "left_p0001_b01", "left_p0001_b02"] {
        assert!(out.join(format!("{stem}.jpg")).exists(), "{stem} lost");
    }
}

#[test]
fn keep_awake_stops_auto_power_off_during_a_long_side_change() {
    let r = rig(
        "awake",
        SimConfig {
            auto_power_off: Some(Duration::from_millis(1200)),
            ..sim_config()
        },
    );
    let mut cam = Gphoto2Camera::open(config(&r)).unwrap();
    cam.set_exposure(&settings("1/60", 200, 5.6)).unwrap();
    let out = r.dir.join("session");
    cam.capture(&out, "top_p0001_b00").unwrap();
    // A side change three times the power-off delay, kept awake.
    for _ in 0..9 {
        std::thread::sleep(Duration::from_millis(400));
        cam.keep_awake().unwrap();
    }
    assert_eq!(r.server.power_offs(), 0);
    assert_eq!(r.server.sessions(), 1);
    cam.capture(&out, "left_p0001_b00").unwrap();
    assert_eq!(cam.stats().host_starts, 1);
    // Without keep-awake the body does switch off (the fault is real)...
    std::thread::sleep(Duration::from_millis(2000));
    assert_eq!(r.server.power_offs(), 1);
    // ...and the backend reconnects for the next shot, nothing lost.
    cam.capture(&out, "right_p0001_b00").unwrap();
    for stem in ["top_p0001_b00", "left_p0001_b00", "right_p0001_b00"] {
        assert!(out.join(format!("{stem}.jpg")).exists(), "{stem} lost");
    }
}

#[test]
fn canon_eos_raw_plus_jpeg_rolls_folders() {
    let r = rig(
        "canonraw",
        SimConfig {
            format: ImageFormat::RawPlusJpeg,
            files_per_folder: 1,
            capture_overhead: Duration::from_millis(30),
            ..SimConfig::canon_eos()
        },
    );
    let mut cfg = config(&r);
    cfg.format = ImageFormat::RawPlusJpeg;
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    let out = r.dir.join("session");
    for i in 0..2 {
        let files = cam.capture(&out, &format!("shot{i}")).unwrap();
        assert_eq!(files.len(), 2, "{files:?}");
        // An EOS body names its raws `.CR3`.
        assert!(files.iter().any(|f| f.path.extension().unwrap() == "cr3"));
        assert!(files.iter().all(|f| f.path.is_file()));
    }
    // The second shot opened 101CANON; nothing remains on the card.
    assert_eq!(r.server.camera().shots(), 2);
    assert!(r.server.camera().files().is_empty());
}

#[test]
fn a_file_left_by_a_killed_host_is_deleted_by_the_next_camera_and_nothing_else() {
    let r = rig("left", sim_config());
    let old = shot_before_the_run(&r);
    let mut cfg = config(&r);
    cfg.capture_timeout = Duration::from_secs(1);
    cfg.recover_attempts = 0;
    let mut cam = Gphoto2Camera::open(cfg.clone()).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    r.server.set_faults(|f| f.hang_next_capture = true);
    let out = r.dir.join("session");
    let e = cam.capture(&out, "hung").unwrap_err();
    assert_eq!(e.kind, CameraErrorKind::Timeout, "{e}");
    drop(cam);
    // The hung shot stays on the card until the run opens the camera again
    // (a new camera from the same configuration: the record outlives it).
    assert_eq!(r.server.camera().files().len(), 2);
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    assert_eq!(cam.stats().cleared_files, 1, "{:?}", cam.stats());
    assert_eq!(r.server.camera().files(), vec![old.clone()]);
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    assert_eq!(cam.capture(&out, "next").unwrap().len(), 1);
    assert_eq!(r.server.camera().files(), vec![old]);
}

#[test]
fn an_interrupt_kills_the_host_and_the_hung_call_returns() {
    let r = rig("interrupt", sim_config());
    let mut cfg = config(&r);
    cfg.capture_timeout = Duration::from_secs(30);
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    let pid = cam.host_pid().unwrap();
    let interrupter = cam.interrupter().unwrap();
    r.server.set_faults(|f| f.hang_next_capture = true);
    let out = r.dir.join("session");
    let call = std::thread::spawn(move || {
        let res = cam.capture(&out, "hung");
        (res, cam.stats())
    });
    std::thread::sleep(Duration::from_millis(500));
    assert!(!call.is_finished(), "the capture hangs");
    let t = Instant::now();
    interrupter.interrupt();
    let (res, stats) = call.join().unwrap();
    let e = res.unwrap_err();
    assert!(t.elapsed() < Duration::from_secs(3), "{:?}", t.elapsed());
    assert_eq!(e.kind, CameraErrorKind::Crashed, "{e}");
    // Killed, reaped, and not started again.
    assert!(!std::path::Path::new(&format!("/proc/{pid}")).exists());
    assert_eq!(stats.host_starts, 1, "{stats:?}");
    assert_eq!(r.server.max_open_sessions(), 1);
}

#[test]
fn capture_complete_without_a_file_fails_at_once_as_misconfigured() {
    let r = rig("nofile", sim_config());
    let mut cam = Gphoto2Camera::open(config(&r)).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    r.server.set_faults(|f| f.complete_without_file = true);
    let out = r.dir.join("session");
    let t = Instant::now();
    let e = cam.capture(&out, "none").unwrap_err();
    // The grace (0.5 s here), not the 10 s capture deadline.
    assert!(t.elapsed() < Duration::from_secs(4), "{:?}", t.elapsed());
    assert_eq!(e.kind, CameraErrorKind::Misconfigured, "{e}");
    assert!(
        e.detail.contains("added no file") && e.detail.contains("capture target"),
        "{e}"
    );
    // Not retried: the same host, no reopening; the camera still works.
    assert_eq!((cam.stats().reopens, cam.stats().host_starts), (0, 1));
    assert_eq!(cam.capture(&out, "next").unwrap().len(), 1);
}

#[test]
fn a_format_the_camera_does_not_deliver_is_misconfigured() {
    // The rig asks RAW+JPEG of a body set to JPEG.
    let r = rig("format", sim_config());
    let mut cfg = config(&r);
    cfg.format = ImageFormat::RawPlusJpeg;
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    let out = r.dir.join("session");
    let t = Instant::now();
    let e = cam.capture(&out, "x").unwrap_err();
    assert!(t.elapsed() < Duration::from_secs(4), "{:?}", t.elapsed());
    assert_eq!(e.kind, CameraErrorKind::Misconfigured, "{e}");
    assert!(
        e.detail.contains("asks for RAW+JPEG") && e.detail.contains("delivered JPEG"),
        "{e}"
    );
    assert_eq!(r.server.camera().shots(), 1, "tried once");
    assert_eq!(cam.stats().reopens, 0);
}

#[test]
fn canon_eos_a_format_the_camera_does_not_deliver_is_misconfigured() {
    // Canon EOS sends no CaptureComplete: the shot ends the grace after its
    // first file, not at the capture deadline.
    let r = rig(
        "canonformat",
        SimConfig {
            capture_overhead: Duration::from_millis(30),
            ..SimConfig::canon_eos()
        },
    );
    let mut cfg = config(&r);
    cfg.format = ImageFormat::RawPlusJpeg;
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    let out = r.dir.join("session");
    let t = Instant::now();
    let e = cam.capture(&out, "x").unwrap_err();
    assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
    assert_eq!(e.kind, CameraErrorKind::Misconfigured, "{e}");
    assert!(e.detail.contains("delivered JPEG"), "{e}");
    assert_eq!(r.server.camera().shots(), 1, "tried once");
    // Downloaded and deleted like any shot: nothing is left on the card.
    assert!(r.server.camera().files().is_empty());
}

fn canon(lens_af: bool, focus_mode_settable: bool) -> SimConfig {
    SimConfig {
        capture_overhead: Duration::from_millis(30),
        data_chunk: 4096,
        lens_af,
        focus_mode_settable,
        ..SimConfig::canon_eos()
    }
}

/// Settings that drift after a shot (ISO, drive mode) and a capture
/// target that flips to RAM are read back after every photograph, set
/// back, and reported one by one; no shot is lost.
#[test]
fn canon_eos_drifted_settings_are_read_back_set_back_and_reported() {
    let r = rig("drift", canon(false, false));
    let mut cam = Gphoto2Camera::open(config(&r)).unwrap();
    let s = settings("1/125", 200, 8.0);
    cam.set_exposure(&s).unwrap();
    r.server.set_faults(|f| {
        f.drift_rate = 1.0;
        f.target_to_ram_rate = 0.5;
    });
    let out = r.dir.join("session");
    let mut corrections = Vec::new();
    for i in 0..6 {
        let files = cam.capture(&out, &format!("shot{i}")).unwrap();
        assert_eq!(files.len(), 1);
        assert!(files[0].path.is_file());
        let ex = camera_gphoto2::exifcheck::read_exposure(&files[0].path).unwrap();
        assert_eq!(ex.iso, Some(200), "shot {i} taken at a drifted ISO");
        // Set back before the next photograph.
        assert_eq!(r.server.camera().settings(), s);
        assert_eq!(r.server.camera().drive_mode(), ptpip_sim::eos::DRIVE_SINGLE);
        corrections.extend(cam.take_corrections());
    }
    let counts = r.server.camera().fault_counts();
    assert_eq!(counts.drifts, 6);
    let named = |what: &str| corrections.iter().filter(|c| c.setting == what).count() as u32;
    assert_eq!(
        named("iso") + named("drivemode"),
        counts.drifts,
        "{corrections:?}"
    );
    assert!(counts.to_ram > 0, "the seed flips the target at least once");
    assert_eq!(named("capturetarget"), counts.to_ram, "{corrections:?}");
    for c in &corrections {
        assert!(c.to_string().contains("set back to"), "{c}");
    }
    assert_eq!(r.server.camera().shots_in_ram(), 0, "a shot left in RAM");
    assert!(r.server.camera().files().is_empty());
}

/// An EOS busy for a while after each release is retried with a growing
/// pause until it takes the shot; one that stays busy is reported so.
#[test]
fn canon_eos_busy_after_release_is_waited_out_and_a_body_that_stays_busy_is_named() {
    let r = rig("busywindow", canon(false, false));
    let mut cfg = config(&r);
    cfg.busy_retries = 6;
    cfg.busy_pause = Duration::from_millis(40);
    cfg.busy_pause_max = Duration::from_millis(400);
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    r.server
        .set_faults(|f| f.busy_after_release = Duration::from_millis(700));
    let out = r.dir.join("session");
    for i in 0..3 {
        cam.capture(&out, &format!("shot{i}")).unwrap();
    }
    assert!(r.server.camera().fault_counts().busy > 0);
    assert!(cam.stats().busy_retries > 0);
    r.server.set_faults(|f| f.busy_captures = u32::MAX);
    let e = cam.capture(&out, "never").unwrap_err();
    assert_eq!(e.kind, CameraErrorKind::Busy, "{e}");
    assert!(
        e.detail
            .contains("stayed busy after the release through 6 retries"),
        "{e}"
    );
}

/// A body on autofocus: switched to MF where it lets the host; refused
/// with the fix where its lens switch owns the mode; allowed, a release
/// whose focus is not found is reported as such.
#[test]
fn canon_eos_on_autofocus_is_switched_refused_or_reports_focus_not_found() {
    let out;
    {
        let r = rig("af-switch", canon(true, true));
        let mut cam = Gphoto2Camera::open(config(&r)).unwrap();
        assert_eq!(r.server.camera().focus_mode(), ptpip_sim::eos::FOCUS_MANUAL);
        r.server.set_faults(|f| f.focus_fail_rate = 1.0);
        cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
        out = r.dir.join("session");
        cam.capture(&out, "mf").unwrap();
    }
    let r = rig("af-refuse", canon(true, false));
    let e = Gphoto2Camera::open(config(&r)).err().expect("refused");
    assert_eq!(e.kind, CameraErrorKind::Misconfigured, "{e}");
    assert!(e.detail.contains("AF/MF switch to MF"), "{e}");
    assert!(e.detail.contains("camera.gphoto2.autofocus"), "{e}");

    let mut cfg = config(&r);
    cfg.autofocus = camera_gphoto2::AutofocusPolicy::Allow;
    cfg.busy_retries = 1;
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    let out = r.dir.join("session");
    // libgphoto2 waits up to 2 s for focus at each half press of a body on AF.
    cam.capture(&out, "af").unwrap();
    r.server.set_faults(|f| f.focus_fail_rate = 1.0);
    let started = Instant::now();
    let e = cam.capture(&out, "dark").unwrap_err();
    assert_eq!(e.kind, CameraErrorKind::FocusNotFound, "{e}");
    assert!(e.detail.starts_with("focus not found"), "{e}");
    assert!(e.detail.contains("AF/MF switch to MF"), "{e}");
    assert_eq!(r.server.camera().fault_counts().focus_failures, 2);
    // The release wait is bounded: two tries of libgphoto2's 2 s focus wait.
    assert!(
        started.elapsed() < Duration::from_secs(8),
        "{:?}",
        started.elapsed()
    );
}

/// A second program holding the PTP/IP body (which takes one host) is
/// named with its PID and command line, and stopped when so configured.
#[test]
fn a_second_program_holding_the_body_is_named_and_stopped_when_configured() {
    let r = rig("held", canon(false, false));
    r.server.set_faults(|f| f.exclusive = true);
    let holder = std::process::Command::new("gphoto2")
        .args([
            "--camera",
            "PTP/IP Camera",
            "--port",
            &r.server.gphoto_port(),
            "--wait-event=60s",
        ])
        .env("HOME", r.dir.join("home"))
        .env("LC_ALL", "C")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("the gphoto2 command");
    let mut holder = ChildGuard(holder);
    let started = Instant::now();
    while r.server.sessions() == 0 {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "gphoto2 never connected"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut cfg = config(&r);
    cfg.recover_attempts = 0;
    let e = Gphoto2Camera::open(cfg.clone()).err().expect("held");
    assert_eq!(e.kind, CameraErrorKind::Misconfigured, "{e}");
    let pid = holder.0.id();
    assert!(e.detail.contains(&format!("PID {pid}")), "{e}");
    assert!(e.detail.contains("gphoto2"), "{e}");
    assert!(e.detail.contains("camera.gphoto2.stop_holders"), "{e}");
    cfg.stop_holders = true;
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    assert!(
        holder.0.try_wait().unwrap().is_some(),
        "the holder still runs"
    );
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    cam.capture(&r.dir.join("session"), "freed").unwrap();
    holder.0.kill().ok();
}

/// Kills a child on drop (a test that fails midway leaves no holder).
struct ChildGuard(std::process::Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The camera host is restarted between photographs once its memory
/// passes the bound; the photographs go on.
#[test]
fn the_camera_host_is_restarted_between_photographs_past_its_memory_bound() {
    let r = rig("rss", sim_config());
    let mut cfg = config(&r);
    // Any host is past 1 MiB: every photograph restarts it.
    cfg.host_rss_limit = Some(1 << 20);
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    cam.set_exposure(&settings("1/125", 100, 8.0)).unwrap();
    let out = r.dir.join("session");
    let first = cam.host_pid().unwrap();
    for i in 0..3 {
        let files = cam.capture(&out, &format!("shot{i}")).unwrap();
        assert!(files[0].path.is_file());
    }
    let st = cam.stats();
    assert_eq!(st.memory_restarts, 3, "{st:?}");
    assert_eq!(st.host_starts, 4, "{st:?}");
    assert!(st.host_rss_kib > 1024, "{st:?}");
    assert_ne!(cam.host_pid(), Some(first));
    // The settings were applied again to each new host.
    assert_eq!(r.server.camera().settings(), settings("1/125", 100, 8.0));
}
