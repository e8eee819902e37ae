//! The dashboard and the relighting viewer in Debian's headless Chromium,
//! driven over the DevTools protocol: what the pages show against
//! `rigctl status` and against the fit library's relight, the buttons, the
//! uploads, and the refusals, with no console error allowed.

mod common;

use common::browser::{fnv1a, http, Browser, FNV_OF_IMG_JS};
use common::{plan_of, write_rig_config, Daemon};
use hemi::Side;
use rigd::engine::RunState;
use rigd::protocol::Request;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Where the screenshots go: `docs/img` with `UPDATE_SCREENSHOTS=1`, else
/// the test's scratch directory.
fn screenshot_path(name: &str) -> PathBuf {
    if std::env::var_os("UPDATE_SCREENSHOTS").is_some() {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../docs/img")
            .join(name)
    } else {
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(name)
    }
}

/// `progress  N/M photographs`, the state and the position in the
/// bracket, as `rigctl status` prints them.
fn rigctl_progress(socket: &Path) -> (String, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rigctl"))
        .arg("--socket")
        .arg(socket)
        .arg("status")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let line = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(key))
            .unwrap_or_else(|| panic!("no {key:?} in rigctl status:\n{text}"))
            .trim()
            .to_string()
    };
    let progress = line("progress")
        .split_whitespace()
        .next()
        .unwrap()
        .to_string();
    (progress, line("state"), line("bracket"))
}

/// The page's progress (`N/M`), state and bracket text, once the events
/// have brought it to `expect`.
fn page_progress(b: &mut Browser, expect: &str) -> (String, String, String) {
    b.wait_for(
        &format!("the page to show progress {expect}"),
        15.0,
        &format!("document.getElementById('progress') && document.getElementById('progress').textContent === {expect:?}"),
    );
    let v = b.eval(
        "['progress', 'state', 'bracket'].map(id => document.getElementById(id).textContent)",
    );
    let text = |i: usize| v[i].as_str().unwrap().to_string();
    (text(0), text(1), text(2))
}

fn web_url(session: &Path) -> String {
    let path = session.join(rigd::daemon::WEB_URL_FILE);
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Ok(t) = std::fs::read_to_string(&path) {
            if !t.trim().is_empty() {
                return t.trim().to_string();
            }
        }
        assert!(
            Instant::now() < deadline,
            "{} never appeared",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `(host:port, token)` of a URL `http://host:port/?token=T`.
fn addr_and_token(url: &str) -> (String, String) {
    let rest = url.strip_prefix("http://").unwrap();
    let (addr, q) = rest.split_once('/').unwrap();
    (
        addr.to_string(),
        q.trim_start_matches("?token=").to_string(),
    )
}

#[test]
fn dashboard_shows_the_run_as_rigctl_does_and_its_buttons_drive_it() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("rigd.toml");
    std::fs::write(
        &cfg,
        r#"
[workers]
nice = 0
max_parallel = 1
steps = [ { name = "merge", command = ["true"] } ]
"#,
    )
    .unwrap();
    // A small plan of two sides, rehearsed.
    let rig = write_rig_config(dir.path(), r#"["top", "left"]"#, "");
    let plan = plan_of(&rig);
    let total = plan.stored_photos();
    let session = dir.path().join("session");
    let d = Daemon::start(
        &session,
        &[
            "--dry-run",
            "--config",
            rig.to_str().unwrap(),
            "--daemon-config",
            cfg.to_str().unwrap(),
            "--web",
            "127.0.0.1:0",
        ],
    );
    let url = web_url(&session);
    let (addr, _token) = addr_and_token(&url);
    let mode = std::os::unix::fs::PermissionsExt::mode(
        &std::fs::metadata(session.join(rigd::daemon::WEB_URL_FILE))
            .unwrap()
            .permissions(),
    );
    assert_eq!(mode & 0o777, 0o600, "the token's file is private");

    // Refusals first: control without the token, or with a wrong one, and
    // a Host that is not loopback; the run does not move.
    for path in [
        "/control/start".to_string(),
        "/control/start?token=0000000000000000".to_string(),
    ] {
        let (status, _, body) = http(&addr, "POST", &path, &[], b"");
        assert_eq!(status, 403, "{path}");
        assert!(String::from_utf8_lossy(&body).contains("token"), "{path}");
    }
    let (status, _, body) = http(&addr, "GET", "/", &[("Host", "rebind.example:80")], b"");
    assert_eq!(status, 403);
    assert!(String::from_utf8_lossy(&body).contains("rebind.example"));
    assert_eq!(d.status().engine.state, RunState::Idle);

    let mut b = Browser::launch();
    // Without the token the page reads but offers no control.
    b.goto(&format!("http://{addr}/"));
    assert_eq!(
        b.eval("!!document.getElementById('read-only')"),
        json!(true)
    );
    assert_eq!(
        b.eval("!!document.querySelector('#start button')"),
        json!(false)
    );

    // Moment 1: idle, nothing taken.
    b.goto(&url);
    let (p, state, bracket) = rigctl_progress(&d.socket);
    assert_eq!(p, format!("0/{total}"));
    assert_eq!(page_progress(&mut b, &p), (p.clone(), state, bracket));

    // The start button; the monitor's first place is confirmed like
    // every other.
    b.eval("document.querySelector('#start button').click(), true");
    b.wait_for("the start to be confirmed", 10.0, "!!document.getElementById('message') && document.getElementById('message').textContent.includes('capture started')");
    d.wait_for("the top side to be awaited", 30.0, |s| {
        s.engine.state == RunState::awaiting_side(Side::Top)
    });
    assert!(d.request(Request::ConfirmSide { side: Side::Top }).ok);

    // Moment 2: waiting for the monitor to go to the left side; the page
    // says so in large type, with the button.
    let s = d.wait_for("the move to the left side", 30.0, |s| {
        s.engine.state == RunState::awaiting_side(Side::Left)
    });
    assert_eq!(
        s.engine.photographs_done,
        plan.side_estimate(Side::Top).n_photos - plan.side_check_shots as u64
    );
    let (p, state, bracket) = rigctl_progress(&d.socket);
    assert_eq!(page_progress(&mut b, &p), (p.clone(), state, bracket));
    b.wait_for(
        "the confirm button",
        10.0,
        "!!document.querySelector('#confirm-side button')",
    );
    let action = b.eval("document.getElementById('action').textContent");
    assert!(
        action
            .as_str()
            .unwrap()
            .contains("move the monitor to the left side"),
        "{action}"
    );
    let font_px =
        b.eval("parseFloat(getComputedStyle(document.getElementById('action')).fontSize)");
    assert!(font_px.as_f64().unwrap() >= 28.0, "large type: {font_px}");
    b.screenshot(&screenshot_path("dashboard.png"));

    // The operator's hands, then the confirm button.
    assert!(d.request(Request::SimMoveMonitor { side: Side::Left }).ok);
    b.eval("document.querySelector('#confirm-side button').click(), true");
    b.wait_for("the confirmation", 30.0, "!!document.getElementById('message') && document.getElementById('message').textContent.includes('capture continues')");
    let s = d.status();
    assert!(
        !matches!(s.engine.state, RunState::WaitingForOperator { .. }),
        "{:?}",
        s.engine.state
    );

    // Moment 3: finished.
    d.wait_for("the end of capture", 30.0, |s| {
        s.engine.state == RunState::Finished
    });
    let (p, state, bracket) = rigctl_progress(&d.socket);
    // The status names the last photograph's exposure to the end.
    assert_eq!(p, format!("{total}/{total}"));
    assert_eq!(bracket, "2/2 at 2", "the last exposure of the last bracket");
    let shown = page_progress(&mut b, &p);
    assert_eq!((&shown.0, &shown.2), (&p, &bracket));
    // The state line follows the daemon's phase (processing, then finished).
    d.wait_for("the workers", 30.0, |s| s.all_done());
    b.wait_for("the finished state", 15.0, "document.getElementById('state').dataset.state === 'finished' && document.getElementById('state').textContent === 'finished'");
    // The side check's verdict, from the engine's status.
    let check = b.eval("document.getElementById('check-left').textContent");
    assert_eq!(
        check,
        json!("accepted: the light comes from the monitor (judged by the light alone)")
    );
    let (_, state_now, _) = rigctl_progress(&d.socket);
    assert_eq!(state_now, "finished", "{state}");
    assert!(
        b.console_errors.is_empty(),
        "console errors: {:?}",
        b.console_errors
    );
}

/// A small synthetic scan fitted into two fields (back and left) in
/// `<session>/fields`, by the daemon's own fit worker step.
fn fitted_session(dir: &Path) -> PathBuf {
    use fit::synth::{small_side, SynthScene};
    let session = dir.join("session");
    std::fs::create_dir_all(session.join("fields")).unwrap();
    for (side, seed) in [(Side::Back, 3), (Side::Left, 5)] {
        let data = dir.join(format!("data-{}", side.name()));
        let scene = SynthScene::bands(small_side(side, 48, 32, 2), 40, 30, seed);
        scene
            .write_dataset(&data, hemi::PatternSet::Report9, 1e-3, 1e-6)
            .unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_rigd"))
            .args(["fit-side", "--dataset"])
            .arg(&data)
            .args(["--side", side.name(), "--out"])
            .arg(session.join("fields").join(format!("{}.rf", side.name())))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    session
}

/// An environment map with a sun, varied enough that a rotation shows.
fn test_map() -> hemi::EnvMap {
    let (w, h) = (96, 48);
    let mut data = vec![[0.0f32; 3]; w * h];
    for y in 0..h {
        for x in 0..w {
            let t = x as f32 / w as f32;
            data[y * w + x] = [
                0.2 + 0.8 * t,
                0.5 * (1.0 - t) + 0.1,
                0.3 + 0.2 * (y as f32 / h as f32),
            ];
        }
    }
    data[20 * w + 30] = [300.0, 280.0, 250.0];
    hemi::EnvMap::new(w, h, data).unwrap()
}

struct Viewer {
    child: Child,
    url: String,
}

impl Drop for Viewer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_viewer(session: &Path, env_dir: &Path, extra: &[&str]) -> Viewer {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["view", "--session"])
        .arg(session)
        .arg("--env-dir")
        .arg(env_dir)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let url = line
        .trim()
        .strip_prefix("viewer: ")
        .unwrap_or_else(|| panic!("viewer printed {line:?}"))
        .to_string();
    Viewer { child, url }
}

#[test]
fn viewer_relights_as_the_fit_library_does_and_refuses_bad_uploads() {
    let dir = tempfile::tempdir().unwrap();
    let session = fitted_session(dir.path());
    let env_dir = dir.path().join("maps");
    std::fs::create_dir_all(&env_dir).unwrap();
    let map = test_map();
    map.write_exr(&env_dir.join("sunny.exr")).unwrap();
    let v = start_viewer(&session, &env_dir, &["--listen", "127.0.0.1:0"]);
    let (addr, token) = addr_and_token(&v.url);

    // The server's float picture at 30 degrees against the fit library's
    // relight of the same fields, as `fit relight --rotate-deg 30` does it
    // (fields laid out, geometry from their headers), and against its
    // direct per-entry form.
    let fields: Vec<fit::ReflectanceField> = ["back", "left"]
        .iter()
        .map(|s| {
            fit::ReflectanceField::load(&session.join("fields").join(format!("{s}.rf"))).unwrap()
        })
        .collect();
    let cube = hemi::Hemicube {
        sides: fields.iter().map(|f| f.header.side.clone()).collect(),
        ..hemi::Hemicube::default()
    };
    let map = hemi::EnvMap::load(&env_dir.join("sunny.exr")).unwrap();
    let rot = 30f64.to_radians();
    let reference = fit::relight::relight(&fields, &cube, &map, rot, 1.0).unwrap();
    let direct = fit::relight::relight_entries(&fields, &cube, &map, rot, 1.0).unwrap();
    let (status, _, exr) = http(
        &addr,
        "GET",
        "/relight.exr?env=sunny.exr&rot=30&stops=0",
        &[],
        b"",
    );
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&exr));
    let got_path = dir.path().join("got.exr");
    std::fs::write(&got_path, &exr).unwrap();
    let got = hemi::RgbImage::read_exr(&got_path).unwrap();
    let peak = reference.data.iter().flatten().fold(0f32, |m, v| m.max(*v)) as f64;
    assert!(peak > 0.0);
    for (name, want) in [("fit relight", &reference), ("relight_entries", &direct)] {
        let worst = got
            .data
            .iter()
            .zip(&want.data)
            .flat_map(|(a, b)| {
                (0..3).map(move |c| {
                    (a[c] as f64 - b[c] as f64).abs() / (b[c].abs() as f64).max(peak * 1e-3)
                })
            })
            .fold(0f64, f64::max);
        assert!(worst <= 1e-6, "{name}: worst relative difference {worst:e}");
    }
    // Another rotation gives another picture.
    let other = fit::relight::relight(&fields, &cube, &map, 120f64.to_radians(), 1.0).unwrap();
    assert!(other.data != reference.data);

    let mut b = Browser::launch();
    b.goto(&v.url);
    b.wait_for("the first picture", 15.0, "document.getElementById('relit').complete && document.getElementById('relit').naturalWidth > 0");
    assert!(b
        .eval("document.getElementById('message').textContent")
        .as_str()
        .unwrap()
        .contains("no ground truth"));
    b.eval("document.getElementById('env').value = 'sunny.exr', true");
    // Drag the slider: 40 positions at once, the last one 120 degrees.
    b.eval("(() => { const r = document.getElementById('rot'); for (let i = 0; i <= 40; i++) { r.value = String(i * 3); r.dispatchEvent(new Event('input')); } return true; })()");
    b.wait_for("the last position", 20.0, "document.body.dataset.idle === '1' && (document.body.dataset.query || '').includes('rot=120&')");
    let updates: u64 = b
        .eval("Number(document.body.dataset.updates)")
        .as_u64()
        .unwrap();
    assert!(
        updates < 41,
        "stale positions were dropped, not queued: {updates} updates for 41 moves"
    );
    let shown_120 = b
        .eval(&format!("{FNV_OF_IMG_JS}('relit')"))
        .as_u64()
        .unwrap();
    let (status, _, png120) = http(
        &addr,
        "GET",
        "/relight.png?env=sunny.exr&rot=120&stops=0&sides=",
        &[],
        b"",
    );
    assert_eq!(status, 200);
    assert_eq!(
        shown_120 as u32,
        fnv1a(&png120),
        "the page shows the server's relight at 120 degrees"
    );
    // Back to 30 degrees: another picture, the one at 30.
    b.eval("(() => { const r = document.getElementById('rot'); r.value = '30'; r.dispatchEvent(new Event('input')); return true; })()");
    b.wait_for("30 degrees", 20.0, "document.body.dataset.idle === '1' && (document.body.dataset.query || '').includes('rot=30&')");
    let shown_30 = b
        .eval(&format!("{FNV_OF_IMG_JS}('relit')"))
        .as_u64()
        .unwrap();
    assert_ne!(shown_30, shown_120, "the picture changes with the rotation");
    let (_, _, png30) = http(
        &addr,
        "GET",
        "/relight.png?env=sunny.exr&rot=30&stops=0&sides=",
        &[],
        b"",
    );
    assert_eq!(shown_30 as u32, fnv1a(&png30));
    b.screenshot(&screenshot_path("viewer.png"));

    // Bad uploads: refused with a message in the page.
    let uploads = dir.path().join("uploads");
    std::fs::create_dir_all(&uploads).unwrap();
    let not_image = uploads.join("notes.exr");
    std::fs::write(&not_image, b"these are my notes, not an image\n").unwrap();
    let lying = uploads.join("lying.hdr");
    std::fs::write(
        &lying,
        b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 200000 +X 200000\n\x02\x02\x00\x10",
    )
    .unwrap();
    let huge = uploads.join("huge.hdr");
    std::fs::write(
        &huge,
        vec![0u8; (rigd::web::viewer::UPLOAD_MAX_BYTES) + 1024],
    )
    .unwrap();
    let wrong_kind = uploads.join("picture.png");
    std::fs::write(&wrong_kind, b"\x89PNG\r\n").unwrap();
    for (file, expect) in [
        (&not_image, "notes.exr"),
        (&lying, "lying.hdr"),
        (&huge, "larger than"),
        (&wrong_kind, ".exr or .hdr"),
    ] {
        let before: u64 = b
            .eval("Number(document.body.dataset.uploaded || 0)")
            .as_u64()
            .unwrap();
        b.set_file("#upload", file);
        b.wait_for(
            "the upload's answer",
            20.0,
            &format!("Number(document.body.dataset.uploaded || 0) > {before}"),
        );
        let msg = b.eval("document.getElementById('message').textContent");
        let msg = msg.as_str().unwrap();
        assert!(msg.contains("refused"), "{}: {msg}", file.display());
        assert!(msg.contains(expect), "{}: {msg}", file.display());
        assert_eq!(
            b.eval("document.getElementById('message').className"),
            json!("error")
        );
    }
    // A good upload is used at once, and the server relights as before.
    let good = uploads.join("good.exr");
    test_map().write_exr(&good).unwrap();
    b.set_file("#upload", &good);
    b.wait_for(
        "the good upload",
        20.0,
        "document.getElementById('message').textContent.startsWith('loaded')",
    );
    b.wait_for("the relight under the upload", 20.0, "document.body.dataset.idle === '1' && (document.body.dataset.query || '').includes('upload')");
    let (status, _, again) = http(
        &addr,
        "GET",
        "/relight.exr?env=sunny.exr&rot=30&stops=0",
        &[],
        b"",
    );
    assert_eq!(status, 200);
    assert_eq!(
        again, exr,
        "the server is unaffected by the refused uploads"
    );
    // The server refuses a huge body itself, with its message.
    let huge_body = vec![0u8; rigd::web::viewer::UPLOAD_MAX_BYTES + 1024];
    let (status, _, body) = http(
        &addr,
        "POST",
        &format!("/upload?token={token}&name=huge.hdr"),
        &[],
        &huge_body,
    );
    assert_eq!(status, 413);
    assert!(
        String::from_utf8_lossy(&body).contains("larger than 32 MiB"),
        "{}",
        String::from_utf8_lossy(&body)
    );
    let (status, _, again) = http(
        &addr,
        "GET",
        "/relight.exr?env=sunny.exr&rot=30&stops=0",
        &[],
        b"",
    );
    assert_eq!((status, &again), (200, &exr));
    // An upload without the token is refused.
    let (status, _, body) = http(&addr, "POST", "/upload?name=x.exr", &[], b"abc");
    assert_eq!(status, 403, "{}", String::from_utf8_lossy(&body));
    // No script error; the only log entries are Chromium's notes of the
    // three uploads the server refused (400), one each.
    let refused =
        "log: \"Failed to load resource: the server responded with a status of 400 (Bad Request)\"";
    let (notes, unexpected): (Vec<&String>, Vec<&String>) = b
        .console_errors
        .iter()
        .partition(|e| e.starts_with(refused) && e.contains("/upload?"));
    assert!(unexpected.is_empty(), "console errors: {unexpected:?}");
    assert_eq!(notes.len(), 3, "{:?}", b.console_errors);
}

/// The machine's own non-loopback address, if it has one.
fn own_address() -> Option<std::net::IpAddr> {
    let s = std::net::UdpSocket::bind("0.0.0.0:0").ok()?;
    // No packet is sent: connecting a UDP socket only picks the route.
    s.connect("10.255.255.255:9").ok()?;
    let ip = s.local_addr().ok()?.ip();
    (!ip.is_loopback() && !ip.is_unspecified()).then_some(ip)
}

#[test]
fn non_loopback_peers_are_refused_unless_allowed_and_then_need_the_token() {
    let dir = tempfile::tempdir().unwrap();
    let session = fitted_session(dir.path());
    let env_dir = dir.path().join("maps");
    std::fs::create_dir_all(&env_dir).unwrap();
    // A non-loopback address without the explicit setting: rigd refuses.
    let out = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["view", "--session"])
        .arg(&session)
        .args(["--listen", "0.0.0.0:0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--web-allow-remote"), "{err}");

    let token = "remote-token-0123456789";
    let v = start_viewer(
        &session,
        &env_dir,
        &[
            "--listen",
            "0.0.0.0:0",
            "--web-allow-remote",
            "--web-token",
            token,
        ],
    );
    let port = v
        .url
        .rsplit_once(':')
        .unwrap()
        .1
        .split('/')
        .next()
        .unwrap()
        .to_string();
    let Some(ip) = own_address() else {
        panic!("this machine has no non-loopback address to test a remote peer from");
    };
    let remote = format!("{ip}:{port}");
    let (status, _, body) = http(&remote, "GET", "/", &[], b"");
    assert_eq!(status, 403);
    assert!(String::from_utf8_lossy(&body).contains("need the web token"));
    let (status, _, _) = http(&remote, "GET", &format!("/?token={token}"), &[], b"");
    assert_eq!(status, 200);
    let (status, _, _) = http(
        &remote,
        "GET",
        "/relight.png",
        &[("X-Rigd-Token", token)],
        b"",
    );
    assert_eq!(status, 200);
    // Loopback still reads without it.
    let (status, _, _) = http(&format!("127.0.0.1:{port}"), "GET", "/", &[], b"");
    assert_eq!(status, 200);
}

/// One side of a small scan through the virtual lab (the end-to-end test's
/// scene), photographed by the rig's engine.
const LAB_RIG_TOML: &str = r#"
name = "dashboard"
[geometry]
camera = [32, 24]
monitor = [64, 48]
grid = [2, 2]
[capture]
sides = ["top"]
pattern_set = "report9"
adaptive = true
bracket = ["0.5", "2", "8", "30"]
iso = 100
aperture = 45.0
target_snr = 20.0
noise_floor = 0.0005
dither = true
[calibration]
places = 2
tiles = [4, 4]
[camera]
backend = "sim"
format = "raw"
overhead_s = 1.8
[display]
backend = "sim"
refresh_hz = 85.0
settle_frames = 3
min_exposure_frames = 40.0
[disk]
reserve_bytes = 10000000
[sim]
model = "lab"
virtual_clock = true
"#;

#[test]
fn dashboard_of_a_lab_capture_shows_its_photographs_and_the_side_results() {
    let dir = tempfile::tempdir().unwrap();
    let rig = dir.path().join("rig.toml");
    std::fs::write(&rig, LAB_RIG_TOML).unwrap();
    let exe = env!("CARGO_BIN_EXE_rigd");
    let daemon = dir.path().join("rigd.toml");
    std::fs::write(
        &daemon,
        format!(
            r#"
[workers]
nice = 0
steps = [
  {{ name = "merge", command = ["{exe}", "merge-side", "--session", "{{session}}", "--side", "{{side}}"] }},
  {{ name = "fit", command = ["{exe}", "fit-side", "--dataset", "{{dataset}}", "--side", "{{side}}", "--out", "{{fields}}/{{side}}.rf"] }},
]
"#
        ),
    )
    .unwrap();
    let session = dir.path().join("session");
    let d = Daemon::start(
        &session,
        &[
            "--config",
            rig.to_str().unwrap(),
            "--daemon-config",
            daemon.to_str().unwrap(),
            "--web",
            "127.0.0.1:0",
            "--start",
        ],
    );
    let (addr, _) = addr_and_token(&web_url(&session));
    d.wait_for("the top side to be awaited", 60.0, |s| {
        s.engine.state == RunState::awaiting_side(Side::Top)
    });
    assert!(d.request(Request::SimMoveMonitor { side: Side::Top }).ok);
    let r = d.request(Request::ConfirmSide { side: Side::Top });
    assert!(r.ok, "{:?}", r.error);
    // While it photographs patterns: the monitor's picture and the last
    // photograph with its histogram.
    let mut saw_monitor = false;
    let mut saw_photo = false;
    let deadline = Instant::now() + Duration::from_secs(120);
    while !(saw_monitor && saw_photo) && Instant::now() < deadline {
        let s = d.status();
        if s.engine.state.is_terminal() {
            break;
        }
        let (status, _, body) = http(&addr, "GET", "/live", &[], b"");
        assert_eq!(status, 200);
        let live = String::from_utf8_lossy(&body).to_string();
        if live.contains("id=\"monitor\"") {
            let (st, head, png) = http(&addr, "GET", "/img/monitor.png", &[], b"");
            if st == 200 {
                assert!(head.contains("image/png"));
                let img = image::load_from_memory(&png).unwrap().to_rgb8();
                assert_eq!(img.dimensions(), (64, 48));
                // One patch lit, the others black.
                let lit = img.pixels().filter(|p| p.0[0] > 0).count();
                assert!(lit > 0 && lit <= 64 * 48 / 4 + 64, "{lit} lit pixels");
                saw_monitor = true;
            }
        }
        if live.contains("saturated</p>") && live.contains("<svg") {
            let (st, _, png) = http(&addr, "GET", "/img/last-photo.png", &[], b"");
            if st == 200 {
                let img = image::load_from_memory(&png).unwrap();
                assert_eq!((img.width(), img.height()), (32, 24));
                saw_photo = true;
            }
        }
        std::thread::sleep(Duration::from_millis(30));
    }
    assert!(
        saw_monitor,
        "the dashboard never showed the monitor's picture"
    );
    assert!(saw_photo, "the dashboard never showed the last photograph");
    let s = d.wait_for("capture and workers", 180.0, |s| s.all_done());
    assert_eq!(
        s.engine.state,
        RunState::Finished,
        "{:?}",
        s.engine.last_error
    );
    // The finished side: merged previews, the fit's models and residuals.
    let (_, _, body) = http(&addr, "GET", "/live", &[], b"");
    let live = String::from_utf8_lossy(&body).to_string();
    assert!(live.contains("<h2>Side top</h2>"), "{live}");
    assert!(
        live.contains("id=\"check-top\" data-accepted=\"true\">accepted: "),
        "the side check's verdict: {live}"
    );
    assert!(live.contains("fit: models"), "{live}");
    let hdr = live
        .split("src=\"/img/hdr/")
        .nth(1)
        .and_then(|rest| rest.split('"').next())
        .unwrap_or_else(|| panic!("no merged preview in {live}"));
    let (st, _, png) = http(&addr, "GET", &format!("/img/hdr/{hdr}"), &[], b"");
    assert_eq!(st, 200);
    image::load_from_memory(&png).unwrap();
    let (st, _, png) = http(&addr, "GET", "/img/residual/top.png", &[], b"");
    assert_eq!(st, 200);
    assert_eq!(image::load_from_memory(&png).unwrap().width(), 32);
    // A side that has no field yet is named.
    let (st, _, body) = http(&addr, "GET", "/img/residual/left.png", &[], b"");
    assert_eq!(st, 404);
    assert!(String::from_utf8_lossy(&body).contains("left"));
}
