//! One side captured by the rig's engine through the `gphoto2` camera
//! backend — the real libgphoto2, the `rig camera-host` child, the PTP/IP
//! camera simulator — against the same side captured with the in-process
//! `sim` camera: the two datasets agree within the noise the HDR merge
//! reports, and a third of a stop of exposure error is caught. Three
//! formats: DNG raw; JPEG, whose response curve the plan calibrates first
//! (no `[camera] response_curve`); RAW+JPEG, merged from the raws, its
//! curve's exponent pinned by them.
//!
//! The simulator photographs through the rig's own virtual-lab photo
//! model (`rig::lab_model::LabModel`, injected into `ptpip-sim` as a trait
//! object): it sees what the rig's simulated display shows, aimed where
//! the simulated operator turned the camera (the monitor for calibration,
//! the object for capture), at the exposure libgphoto2 set. Its noise is
//! drawn from another seed, so the comparison is one of two independent
//! photographs of the same physics. The gphoto2 run goes at the pace of
//! the system clock, the in-process one on the virtual clock; photographs
//! depend on what is shown and the settings, never on the time, so the
//! clocks do not enter the comparison (and the simulator's body skips the
//! wall-clock wait of its long exposures to keep the test short).

mod common;

use hemi::{DatasetManifest, RgbImage, Side};
use ptpip_sim::{
    DirectViewRenderer, PhotoModelRenderer, ServerConfig, SimCamera, SimConfig, SimServer,
};
use rig::{Engine, Outcome, RigConfig, Session};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

const SIDE: Side = Side::Back;

/// A small one-side scan of `config/rig.sim.toml` (its bracket of 0.5 to
/// 30 s) at an aperture the simulator's body offers, one calibration place.
fn scan_toml() -> String {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/rig.sim.toml"
    ))
    .unwrap();
    common::apply(
        &text,
        "geometry|camera = [24, 18]\n\
         geometry|monitor = [32, 24]\n\
         geometry|grid = [2, 2]\n\
         capture|sides = [\"back\"]\n\
         capture|aperture = 22.0\n\
         calibration|places = 1\n",
    )
}

/// A simulated body on 127.0.0.1 shooting `format`, with a stand-in
/// renderer: photographs are exposed for their full time, only the wait is
/// skipped (a side of 0.5-30 s brackets would take minutes).
fn sim_body(format: devices::ImageFormat) -> SimServer {
    SimServer::start(
        SimCamera::new(
            SimConfig {
                format,
                capture_overhead: Duration::from_millis(5),
                shutter_time_scale: 0.0,
                ..SimConfig::default()
            },
            Arc::new(DirectViewRenderer::new(
                Arc::new(devices::SharedScreen::new()),
                24,
                18,
            )),
        ),
        ServerConfig::default(),
    )
    .unwrap()
}

/// Configuration lines (for `common::apply`) naming the `gphoto2` backend
/// on `port`, served by the `rig camera-host` child with its HOME at
/// `home`, then `extra`.
fn gphoto2_camera(port: &str, home: &Path, extra: &str) -> String {
    format!(
        "camera|backend = \"gphoto2\"\n\
         camera.gphoto2|model = \"PTP/IP Camera\"\n\
         camera|port = \"{port}\"\n\
         camera.gphoto2|host = [\"{}\", \"camera-host\"]\n\
         camera.gphoto2|home = \"{}\"\n{extra}",
        env!("CARGO_BIN_EXE_rig"),
        home.display()
    )
}

fn capture(dir: &Path, cfg: &RigConfig, devices: rig::backends::Devices) {
    let session = Session::open(dir, cfg).unwrap();
    let mut engine = Engine::new(session, devices, true);
    assert_eq!(engine.run().unwrap(), Outcome::Complete);
    rig::merge_side(engine.session(), SIDE).unwrap();
}

/// How two datasets of one side agree, pixel by pixel, against the noise
/// the merge reports for each (`relvar`).
#[derive(Debug)]
struct Agreement {
    /// Images compared (patch x pattern).
    images: usize,
    /// Pixels compared (measured in both).
    pixels: usize,
    /// Mean of z² over every pixel, z = (a - b) / sqrt(var a + var b):
    /// 1 when the difference is the noise and nothing else.
    mean_z2: f64,
    /// The largest |mean z| x sqrt(n) of one image: a systematic offset of
    /// a whole image (a wrong exposure) shows here, noise stays near 1.
    worst_offset: f64,
    /// Where the worst offset is.
    worst_image: String,
}

fn agreement(a: &Path, b: &Path, scale_b: f64) -> Agreement {
    let ma = DatasetManifest::load(a).unwrap();
    let mb = DatasetManifest::load(b).unwrap();
    let (ea, eb) = (&ma.sides[0], &mb.sides[0]);
    assert_eq!((ea.side, eb.side), (SIDE, SIDE));
    assert!(ea.complete && eb.complete);
    let n_patches = ma.geometry.side(SIDE).unwrap().grid.n_patches();
    let (mut images, mut pixels, mut z2) = (0usize, 0usize, 0.0f64);
    let (mut worst_offset, mut worst_image) = (0.0f64, String::new());
    for patch in 0..n_patches {
        if ea.dark_patches.contains(&patch) || eb.dark_patches.contains(&patch) {
            continue;
        }
        for &pattern in ma.pattern_set.patterns().iter() {
            let rel = DatasetManifest::image_relpath(SIDE, patch, pattern);
            let ia = RgbImage::read_exr(&a.join(&rel)).unwrap();
            let ib = RgbImage::read_exr(&b.join(&rel)).unwrap();
            let (n, sum_z2, sum_z) = image_z(&ia, &ib, scale_b);
            images += 1;
            pixels += n;
            z2 += sum_z2;
            let offset = sum_z.abs() / (n.max(1) as f64).sqrt();
            eprintln!(
                "  image p{patch}/{}: {n} pixels, mean z² {:.2}, offset {:+.1}",
                pattern.name(),
                sum_z2 / n.max(1) as f64,
                sum_z / (n.max(1) as f64).sqrt()
            );
            if offset > worst_offset {
                worst_offset = offset;
                worst_image = format!("p{patch}/{}", pattern.name());
            }
        }
    }
    Agreement {
        images,
        pixels,
        mean_z2: z2 / pixels.max(1) as f64,
        worst_offset,
        worst_image,
    }
}

/// `(pixels, sum z², sum z)` over the pixels measured in both images
/// (luminance; saturated, dark and unmeasurable pixels left out).
fn image_z(a: &RgbImage, b: &RgbImage, scale_b: f64) -> (usize, f64, f64) {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let (ra, rb) = (
        a.relvar.as_ref().expect("merged images carry relvar"),
        b.relvar.as_ref().expect("merged images carry relvar"),
    );
    let (mut n, mut z2, mut z1) = (0usize, 0.0, 0.0);
    for i in 0..a.data.len() {
        if ra[i] >= hdr::RELVAR_MEASURED_MAX || rb[i] >= hdr::RELVAR_MEASURED_MAX {
            continue;
        }
        let la = a.data[i].iter().map(|&v| v as f64).sum::<f64>() / 3.0;
        let lb = scale_b * b.data[i].iter().map(|&v| v as f64).sum::<f64>() / 3.0;
        let var = ra[i] as f64 * la * la + rb[i] as f64 * lb * lb;
        if !(var > 0.0 && var.is_finite()) {
            continue;
        }
        let z = (la - lb) / var.sqrt();
        n += 1;
        z2 += z * z;
        z1 += z;
    }
    (n, z2, z1)
}

/// One side captured twice with the body shooting `format`: in process
/// (`sim` camera, virtual clock) and through libgphoto2 against the PTP/IP
/// simulator, the scan being [`scan_toml`] with `extra` lines. The runs lie
/// in `dir`'s `sim` and `gphoto2` folders.
fn two_runs(dir: &Path, format: devices::ImageFormat, extra: &str) {
    let text = scan_text(format, extra);
    let sim_s = in_process_run(dir, &text);
    let gp_s = gphoto2_run(dir, &text, format);
    eprintln!("one side ({format:?}): in process {sim_s:.1} s, through gphoto2 {gp_s:.1} s");
}

/// The scan's configuration with the body shooting `format`.
fn scan_text(format: devices::ImageFormat, extra: &str) -> String {
    let name = serde_json::to_value(format).unwrap();
    common::apply(
        &scan_toml(),
        &format!("camera|format = {name}\n{MONITOR_BRACKET}{extra}"),
    )
}

/// The side with the in-process simulated camera, on the virtual clock, in
/// `dir/sim`; returns its wall seconds.
fn in_process_run(dir: &Path, text: &str) -> f64 {
    let cfg_sim = RigConfig::from_toml_str(text, Path::new("sim.toml")).unwrap();
    let started = Instant::now();
    capture(
        &dir.join("sim"),
        &cfg_sim,
        rig::backends::build(&cfg_sim).unwrap(),
    );
    started.elapsed().as_secs_f64()
}

/// The same side through libgphoto2, in `dir/gphoto2`; returns its wall
/// seconds. The body starts with a stand-in renderer; the rig's display and
/// lab exist only once the devices of a configuration naming the body's
/// port are built.
fn gphoto2_run(dir: &Path, text: &str, format: devices::ImageFormat) -> f64 {
    let cfg_sim = RigConfig::from_toml_str(text, Path::new("sim.toml")).unwrap();
    let server = sim_body(format);
    let camera = gphoto2_camera(
        &server.gphoto_port(),
        &dir.join("home"),
        "camera.gphoto2|open_timeout_s = 20.0\n\
         camera.gphoto2|capture_timeout_s = 20.0\n",
    );
    let cfg_gp =
        RigConfig::from_toml_str(&common::apply(text, &camera), Path::new("gphoto2.toml")).unwrap();
    assert_eq!(cfg_gp.camera.backend, rig::config::CameraKind::Gphoto2);
    let devices = rig::backends::build(&cfg_gp).unwrap();
    assert!(devices.virtual_clock.is_none(), "gphoto2 runs in real time");
    let lab = devices.sim.clone().expect("the simulated display's lab");
    let model = rig::lab_model::LabModel::new(
        lab.lab.clone().expect("the lab model"),
        cfg_sim.sim.transport.seed ^ 0x9e37_79b9_7f4a_7c15,
    );
    server.set_renderer(Arc::new(PhotoModelRenderer::new(
        Arc::new(model),
        Arc::new(lab.screen.clone()),
        lab.world.clone(),
        dir.join("sim-scratch"),
    )));
    let started = Instant::now();
    capture(&dir.join("gphoto2"), &cfg_gp, devices);
    let took = started.elapsed().as_secs_f64();
    eprintln!("through gphoto2: {} captures", server.camera().shots());
    took
}

/// The calibrated white of a run: calibration went through the monitor
/// view in both runs, so the same white (a camera left aimed at the object
/// would see a fraction of it).
fn same_white(dir: &Path) {
    let white = |run: &str| {
        rig::calibration::Calibration::load(&dir.join(run).join(format!("calibration/{SIDE}.json")))
            .unwrap()
            .white
    };
    let (wg, ws) = (white("gphoto2"), white("sim"));
    eprintln!("calibrated white: gphoto2 {wg:?}, in process {ws:?}");
    for k in 0..3 {
        assert!((wg[k] / ws[k] - 1.0).abs() < 0.02, "{wg:?} vs {ws:?}");
    }
}

/// The datasets, against the noise model of the merge. Noise alone gives
/// a mean z² of 1 (the merge's relvar errs on the safe side: below 1),
/// within sqrt(2 / pixels) ~ 0.015; the bound leaves room for the two
/// runs' calibrations, measured with noise of their own. A whole image
/// off by more than 6 standard errors is a systematic difference, and so
/// is a third of a stop of exposure error.
fn agree_within_noise(dir: &Path, min_images: usize) {
    let (a, b) = (dir.join("gphoto2/dataset"), dir.join("sim/dataset"));
    let same = agreement(&a, &b, 1.0);
    eprintln!("gphoto2 vs in process: {same:?}");
    assert!(same.images >= min_images, "{same:?}");
    assert!(same.pixels > 1000, "{same:?}");
    assert!(same.mean_z2 < 2.0, "{same:?}");
    assert!(
        same.worst_offset < 6.0,
        "image {} is off: {same:?}",
        same.worst_image
    );
    let off = agreement(&a, &b, 2f64.powf(1.0 / 3.0));
    eprintln!("with a third of a stop more exposure: {off:?}");
    // A mis-set exposure fails the test by far: twice a bound at least.
    assert!(off.mean_z2 > 4.0 || off.worst_offset > 12.0, "{off:?}");
}

/// The curve a run's session calibrated, and the curve every merged image
/// of its dataset names (`hdr.curve`).
fn session_curve(run: &Path) -> (hdr::ResponseCurve, Vec<String>) {
    let curve = hdr::ResponseCurve::load(&run.join(rig::curve::CURVE_FILE)).unwrap();
    let manifest = DatasetManifest::load(&run.join("dataset")).unwrap();
    let mut named = Vec::new();
    for &pattern in manifest.pattern_set.patterns().iter() {
        let rel = DatasetManifest::image_relpath(SIDE, 0, pattern);
        let image = RgbImage::read_exr(&run.join("dataset").join(rel)).unwrap();
        named.push(image.meta.get("hdr.curve").cloned().unwrap_or_default());
    }
    (curve, named)
}

/// The monitor's brackets of the three acceptance sides. Seen directly,
/// the monitor at f/22 saturates the sensor at 0.5 s from drive level 110
/// on, so the calibrations (monitor and response curve) photograph it at
/// 1/60-1 s, with a 500 Hz refresh to keep seven refresh periods in the
/// shortest exposure.
const MONITOR_BRACKET: &str = "calibration|bracket = [\"1/60\", \"1/15\", \"1/4\", \"1\"]\n\
                               display|refresh_hz = 500.0\n\
                               display|min_exposure_frames = 7.0\n";

/// The JPEG side's bracket of the object. A JPEG keeps no headroom: the
/// object under a solid pattern is white in every JPEG of the raw bracket
/// (0.5 to 30 s), so it is photographed two stops shorter.
const JPEG_BRACKET: &str = "capture|bracket = [\"1/8\", \"0.5\", \"2\", \"8\"]\n";

/// Few patterns: the JPEG and RAW+JPEG runs cost a few seconds each.
const FEW_PATTERNS: &str = "capture|pattern_set = \"moments6\"\n";

/// Per image (patch x pattern), the median ratio of the two datasets'
/// luminance over the pixels well measured and lit in both (at least 1 %
/// of the monitor's white): a robust measure of a systematic difference
/// where the stated noise is not the whole story.
fn median_ratios(a: &Path, b: &Path) -> Vec<(String, f64)> {
    let ma = DatasetManifest::load(a).unwrap();
    let n_patches = ma.geometry.side(SIDE).unwrap().grid.n_patches();
    let mut out = Vec::new();
    for patch in 0..n_patches {
        for &pattern in ma.pattern_set.patterns().iter() {
            let rel = DatasetManifest::image_relpath(SIDE, patch, pattern);
            let (ia, ib) = (
                RgbImage::read_exr(&a.join(&rel)).unwrap(),
                RgbImage::read_exr(&b.join(&rel)).unwrap(),
            );
            let (ra, rb) = (ia.relvar.unwrap(), ib.relvar.unwrap());
            let lum = |p: &[f32; 3]| p.iter().map(|&v| v as f64).sum::<f64>() / 3.0;
            let mut ratios: Vec<f64> = (0..ia.data.len())
                .filter(|&i| ra[i] < 0.01 && rb[i] < 0.01)
                .map(|i| (lum(&ia.data[i]), lum(&ib.data[i])))
                .filter(|&(la, lb)| la > 0.01 && lb > 0.01)
                .map(|(la, lb)| la / lb)
                .collect();
            if ratios.len() < 10 {
                continue;
            }
            ratios.sort_by(f64::total_cmp);
            out.push((
                format!("p{patch}/{}", pattern.name()),
                ratios[ratios.len() / 2],
            ));
        }
    }
    out
}

#[test]
fn one_side_through_the_gphoto2_backend_gives_the_in_process_dataset_within_noise() {
    let dir = common::tmp();
    two_runs(dir.path(), devices::ImageFormat::Raw, "");
    same_white(dir.path());
    agree_within_noise(dir.path(), 9);
    // Raw needs no curve: the plan calibrates none.
    assert!(!dir
        .path()
        .join("gphoto2")
        .join(rig::curve::CURVE_FILE)
        .exists());
}

/// A JPEG side: the gphoto2 run's plan calibrates the curve (its bracket
/// and the repeat of its middle speed); the in-process run reuses that
/// curve through `[camera] response_curve`, as a lab reuses a body's
/// curve, so both runs' merges go through one curve, and the two datasets
/// agree within the noise the merges state: the variances raised to the
/// scatter of each merge's own samples (`hdr.noise_scale`; JPEG error grows
/// with the picture's detail, and the simulated sensor's repeat is the same
/// file, so no noise is measured from it).
#[test]
fn a_jpeg_side_through_gphoto2_calibrates_its_curve_and_agrees_within_noise() {
    let dir = common::tmp();
    let text = scan_text(
        devices::ImageFormat::Jpeg,
        &format!("{FEW_PATTERNS}{JPEG_BRACKET}"),
    );
    let gp_s = gphoto2_run(dir.path(), &text, devices::ImageFormat::Jpeg);
    let (curve, named) = session_curve(&dir.path().join("gphoto2"));
    assert!(!curve.exponent_pinned, "8-bit data alone");
    eprintln!("JPEG noise stored with the curve: {:?}", curve.noise);
    let repeat = dir
        .path()
        .join("gphoto2/photos")
        .join(SIDE.to_string())
        .join("curve-repeat");
    assert_eq!(
        std::fs::read_dir(&repeat).unwrap().count(),
        1,
        "one repeated photograph"
    );
    let noise_named = if curve.noise.is_some() {
        "measured"
    } else {
        "sensor model"
    };
    assert!(
        named.iter().all(|n| *n == curve.id),
        "{named:?} vs {}",
        curve.id
    );
    let reuse = format!(
        "camera|response_curve = {:?}\n",
        dir.path().join("gphoto2").join(rig::curve::CURVE_FILE)
    );
    let sim_s = in_process_run(dir.path(), &common::apply(&text, &reuse));
    eprintln!("one JPEG side: through gphoto2 {gp_s:.1} s, in process {sim_s:.1} s");
    // The reused curve: no calibration bracket in process, and every
    // merged image names it and whose noise it states.
    let sim_photos = dir.path().join("sim/photos").join(SIDE.to_string());
    assert!(sim_photos.join("black").exists());
    assert!(!sim_photos.join("curve").exists());
    let manifest = DatasetManifest::load(&dir.path().join("sim/dataset")).unwrap();
    for &pattern in manifest.pattern_set.patterns().iter() {
        let rel = DatasetManifest::image_relpath(SIDE, 0, pattern);
        let image = RgbImage::read_exr(&dir.path().join("sim/dataset").join(rel)).unwrap();
        assert_eq!(image.meta.get("hdr.curve"), Some(&curve.id));
        assert_eq!(
            image.meta.get("hdr.noise").map(String::as_str),
            Some(noise_named)
        );
        let scale: f64 = image.meta["hdr.noise_scale"].parse().unwrap();
        assert!(scale >= 1.0, "{scale}");
    }
    same_white(dir.path());
    agree_within_noise(dir.path(), 20);
    // And the robust measure: each image's median ratio.
    let ratios = median_ratios(
        &dir.path().join("gphoto2/dataset"),
        &dir.path().join("sim/dataset"),
    );
    eprintln!("JPEG median ratios: {ratios:?}");
    assert!(ratios.len() >= 20, "{ratios:?}");
    for (image, r) in &ratios {
        assert!((r - 1.0).abs() < 0.05, "{image}: median ratio {r:.3}");
    }
}

/// The `ptpip-sim` binary beside this test's own (built by `cargo build
/// --workspace`; built here when missing).
fn ptpip_sim_binary() -> std::path::PathBuf {
    let exe = std::env::current_exe().unwrap();
    let bin = exe
        .parent()
        .and_then(Path::parent)
        .unwrap()
        .join("ptpip-sim");
    if !bin.exists() {
        let status = std::process::Command::new(env!("CARGO"))
            .args(["build", "-p", "ptpip-sim"])
            .status()
            .unwrap();
        assert!(status.success(), "cargo build -p ptpip-sim");
    }
    bin
}

/// A child process killed when dropped.
struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `ptpip-sim` standing in the lab the rig's display publishes at
/// `screen` (its spec beside it); returns the process and its gphoto2 port.
fn standalone_body(screen: &Path, format: &str) -> (Child, String) {
    use std::io::BufRead;
    let mut child = std::process::Command::new(ptpip_sim_binary())
        .arg("--port")
        .arg("0")
        .arg("--screen-file")
        .arg(screen)
        .arg("--lab")
        .arg(rig::backends::lab_spec_path(screen))
        .args(["--format", format, "--overhead-ms", "5"])
        .args(["--shutter-time-scale", "0", "--seed", "77"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut line = String::new();
    std::io::BufReader::new(stdout)
        .read_line(&mut line)
        .unwrap();
    let port = line
        .trim()
        .strip_prefix("ptpip-sim listening on ")
        .unwrap_or_else(|| panic!("ptpip-sim said {line:?}"))
        .to_string();
    (Child(child), port)
}

#[test]
#[ignore = "under load one run in twelve still has one image just past the bound (offset 7 against 6), though the side's brackets now share surveyed shutter times; the process's CRT phase comes from its real clock, so a failing run cannot be replayed; run with --ignored"]
fn a_ptpip_sim_process_photographs_what_the_rig_display_publishes_to_its_screen_file() {
    // Both sides of the comparison stand in one lab: the in-process camera
    // in the rig's, the simulator in another process in the lab whose spec
    // the rig's simulated display writes beside its screen file, aimed
    // where the screen file says the simulated operator turned the camera.
    let dir = common::tmp();
    let text = common::apply(
        &scan_toml(),
        &format!("camera|format = \"raw\"\n{MONITOR_BRACKET}{FEW_PATTERNS}"),
    );
    let cfg_sim = RigConfig::from_toml_str(&text, Path::new("sim.toml")).unwrap();
    capture(
        &dir.path().join("sim"),
        &cfg_sim,
        rig::backends::build(&cfg_sim).unwrap(),
    );

    let screen = dir.path().join("run/screen");
    std::fs::create_dir_all(screen.parent().unwrap()).unwrap();
    let (_body, port) = standalone_body(&screen, "raw");
    let camera = gphoto2_camera(
        &port,
        &dir.path().join("home"),
        &format!(
            "camera.gphoto2|open_timeout_s = 20.0\n\
             camera.gphoto2|capture_timeout_s = 60.0\n\
             display|screen_file = \"{}\"\n",
            screen.display()
        ),
    );
    let cfg_gp =
        RigConfig::from_toml_str(&common::apply(&text, &camera), Path::new("gphoto2.toml"))
            .unwrap();
    let devices = rig::backends::build(&cfg_gp).unwrap();
    let spec = vlab::LabSpec::load(&rig::backends::lab_spec_path(&screen)).unwrap();
    assert_eq!(spec.cube, cfg_gp.hemicube().unwrap());
    capture(&dir.path().join("gphoto2"), &cfg_gp, devices);
    let state = devices::ScreenFile::new(&screen).read().unwrap();
    assert_eq!(state.aim, Some(devices::sim::CameraView::Scene));
    same_white(dir.path());
    agree_within_noise(dir.path(), 6);
}

#[test]
fn a_raw_plus_jpeg_side_through_gphoto2_pins_its_curve_and_merges_the_raws() {
    let dir = common::tmp();
    two_runs(dir.path(), devices::ImageFormat::RawPlusJpeg, FEW_PATTERNS);
    for run in ["gphoto2", "sim"] {
        let (curve, named) = session_curve(&dir.path().join(run));
        assert!(curve.exponent_pinned, "{run}: the raws' times pin it");
        assert!(named.iter().all(|n| n == "linear"), "{run}: {named:?}");
    }
    same_white(dir.path());
    agree_within_noise(dir.path(), 6);
}

/// A body on 127.0.0.1 writing JPEGs, a rig configuration for it (the `rig
/// camera-host` child, `extra` lines added), and the backend's factory.
fn body_and_factory(
    dir: &Path,
    extra: &str,
) -> (SimServer, RigConfig, rig::backends::CameraFactory) {
    let server = sim_body(devices::ImageFormat::Jpeg);
    let camera = gphoto2_camera(
        &server.gphoto_port(),
        &dir.join("home"),
        &format!("camera|format = \"jpeg\"\n{extra}"),
    );
    let cfg = RigConfig::from_toml_str(
        &common::apply(&scan_toml(), &camera),
        Path::new("gphoto2.toml"),
    )
    .unwrap();
    let mut ctx = rig::backends::BuildContext {
        clock: Arc::new(devices::SystemClock::default()),
        virtual_clock: None,
        sim: None,
    };
    let factory = rig::gphoto2_backend::gphoto2_camera(&cfg, &mut ctx).unwrap();
    (server, cfg, factory)
}

/// Child processes of this test process whose HOME is `home` (the camera
/// hosts of one test; other tests run beside it).
fn hosts_in(home: &Path) -> Vec<u32> {
    let me = std::process::id();
    let want = format!("HOME={}", home.display());
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        // `pid (comm) state ppid ...`: the command may contain spaces.
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        let env = std::fs::read(e.path().join("environ")).unwrap_or_default();
        let mine = env.split(|&b| b == 0).any(|v| v == want.as_bytes());
        if ppid == Some(me) && mine {
            out.push(pid);
        }
    }
    out
}

fn one_125() -> devices::ExposureSettings {
    devices::ExposureSettings {
        shutter: hemi::ShutterSpeed::from_label("1/125").unwrap(),
        iso: 100,
        aperture: 8.0,
    }
}

/// The engine gives up on a capture (its deadline passes on its clock
/// while the body withholds the shot's events, long before the backend's
/// own 20 s): the worker is interrupted, its camera host killed and reaped
/// before the replacement opens, and the body never sees two sessions.
#[test]
fn an_abandoned_camera_worker_and_its_host_are_gone_before_another_opens() {
    use devices::{CameraOp, VirtualClock};
    use rig::supervise::SupervisedCamera;
    let dir = common::tmp();
    let (server, _cfg, factory) =
        body_and_factory(dir.path(), "camera.gphoto2|capture_timeout_s = 20.0\n");
    let clock = VirtualClock::new();
    let mut cam = SupervisedCamera::new(factory, Arc::new(clock.clone()), Duration::from_secs(30));
    let s = one_125();
    cam.call(CameraOp::SetExposure, Duration::from_secs(2), move |c| {
        c.set_exposure(&s)
    })
    .unwrap();
    let home = dir.path().join("home");
    let hosts = hosts_in(&home);
    assert_eq!(hosts.len(), 1, "one camera host: {hosts:?}");
    server.set_faults(|f| f.hang_next_capture = true);
    let tick = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(800));
        clock.advance(Duration::from_secs(3600));
    });
    let out = dir.path().join("incoming");
    let o = out.clone();
    let started = Instant::now();
    let e = cam
        .call(CameraOp::Capture, Duration::from_secs(1), move |c| {
            c.capture(&o, "shot")
        })
        .unwrap_err();
    tick.join().unwrap();
    assert_eq!(e.kind, devices::CameraErrorKind::Timeout, "{e}");
    assert!(
        started.elapsed() < Duration::from_secs(10),
        "{:?}",
        started.elapsed()
    );
    // Killed and reaped: no process, not even a zombie, before any reopening.
    assert!(
        !Path::new(&format!("/proc/{}", hosts[0])).exists(),
        "the abandoned host {} still exists",
        hosts[0]
    );
    assert!(hosts_in(&home).is_empty(), "{:?}", hosts_in(&home));
    // The replacement opens and shoots; one session at a time throughout.
    let files = cam
        .call(CameraOp::Capture, Duration::from_secs(1), move |c| {
            c.set_exposure(&s)?;
            c.capture(&out, "shot")
        })
        .unwrap();
    assert_eq!(files.len(), 1);
    assert_eq!(cam.n_started, 2);
    assert_eq!(server.max_open_sessions(), 1);
    // The hung shot's file was deleted on reopening: the card is empty.
    assert!(
        server.camera().files().is_empty(),
        "{:?}",
        server.camera().files()
    );
}

/// Deadlines nest: the engine's timeout (1 s beyond the expected time)
/// is shorter than the backend's own busy retries (4 x 0.5 s), yet the
/// engine waits for the backend's whole budget and the capture succeeds.
#[test]
fn the_engine_waits_out_the_backends_own_retries() {
    use devices::{CameraOp, SystemClock};
    use rig::supervise::SupervisedCamera;
    let dir = common::tmp();
    let (server, cfg, factory) = body_and_factory(dir.path(), "camera|call_timeout_s = 1.0\n");
    assert_eq!(cfg.camera.call_timeout_s, 1.0);
    let mut cam = SupervisedCamera::new(
        factory,
        Arc::new(SystemClock::default()),
        Duration::from_secs(1),
    );
    let s = one_125();
    cam.call(CameraOp::SetExposure, Duration::from_secs(1), move |c| {
        c.set_exposure(&s)
    })
    .unwrap();
    server.set_faults(|f| f.busy_captures = 4);
    let out = dir.path().join("incoming");
    let started = Instant::now();
    let files = cam
        .call(CameraOp::Capture, Duration::from_millis(100), move |c| {
            c.capture(&out, "shot")
        })
        .unwrap();
    let took = started.elapsed();
    assert_eq!(files.len(), 1);
    // Longer than the engine's own timeout: only the nesting let it finish.
    assert!(took > Duration::from_millis(1_500), "{took:?}");
    assert_eq!(cam.n_started, 1);
    assert_eq!(server.max_open_sessions(), 1);
}

/// How an unattended one-side run through libgphoto2 ends against a body
/// with `faults` (set before the run) and the configuration lines `extra`:
/// its outcome, the state it stopped in, and the wall time it took. The
/// recovery ladder is short (few attempts, short pauses) so that each case
/// ends in seconds; the outcome is the one the defaults reach, later.
fn unattended_against(
    faults: impl FnOnce(&mut ptpip_sim::Faults),
    port: Option<String>,
    extra: &str,
) -> (Outcome, rig::RunState, Duration) {
    let dir = common::tmp();
    let server = sim_body(devices::ImageFormat::Jpeg);
    server.set_faults(faults);
    let slow = server.camera().faults().lock().unwrap().slow > Duration::ZERO;
    let camera = gphoto2_camera(
        &port.unwrap_or_else(|| server.gphoto_port()),
        &dir.path().join("home"),
        &format!(
            "camera|call_timeout_s = 2.0\n\
             camera.gphoto2|open_timeout_s = 4.0\n\
             camera.gphoto2|capture_timeout_s = 3.0\n\
             recovery|busy_retries = 1\n\
             recovery|backoff_s = 0.05\n\
             recovery|backoff_max_s = 0.1\n\
             recovery|reopen_attempts = 1\n\
             recovery|max_attempts = 3\n{extra}"
        ),
    );
    let cfg = RigConfig::from_toml_str(&common::apply(&scan_toml(), &camera), Path::new("gp.toml"))
        .unwrap();
    let session = Session::open(&dir.path().join("scan"), &cfg).unwrap();
    let mut engine = Engine::new(session, rig::backends::build(&cfg).unwrap(), true);
    let started = Instant::now();
    let outcome = engine.run().unwrap();
    let state = engine.control().status().state;
    eprintln!(
        "stopped after {:.1} s: {state:?}",
        started.elapsed().as_secs_f64()
    );
    // One session at a time, whatever happened (a body that answers late
    // is left out: its simulator counts a session until the connection's
    // thread, asleep in the delay, sees that the host has gone).
    if !slow {
        assert!(
            server.max_open_sessions() <= 1,
            "{}",
            server.max_open_sessions()
        );
    }
    (outcome, state, started.elapsed())
}

fn stopped_because(state: &rig::RunState, words: &[&str]) {
    let rig::RunState::Failed { reason, next_step } = state else {
        panic!("not a resumable stop: {state:?}")
    };
    let r = reason.to_lowercase();
    assert!(
        words.iter().any(|w| r.contains(w)),
        "{words:?} not in {reason}"
    );
    assert!(next_step.contains("then resume the session"), "{next_step}");
}

#[test]
fn an_unattended_run_on_a_body_busy_forever_stops_with_the_next_step() {
    let (outcome, state, took) = unattended_against(|f| f.busy_captures = u32::MAX, None, "");
    assert!(matches!(outcome, Outcome::Stopped(_)), "{outcome:?}");
    stopped_because(&state, &["busy"]);
    assert!(took < Duration::from_secs(90), "{took:?}");
}

#[test]
fn an_unattended_run_on_an_absent_camera_stops_with_the_next_step() {
    // A port nobody listens on.
    let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = free.local_addr().unwrap().port();
    drop(free);
    let (outcome, state, took) =
        unattended_against(|_| {}, Some(format!("ptpip:127.0.0.1:{port}")), "");
    assert!(matches!(outcome, Outcome::Stopped(_)), "{outcome:?}");
    stopped_because(&state, &["open", "connect", "camera"]);
    assert!(took < Duration::from_secs(90), "{took:?}");
}

#[test]
fn an_unattended_run_on_a_body_that_delivers_another_format_stops_at_once() {
    let (outcome, state, took) =
        unattended_against(|_| {}, None, "camera|format = \"raw-plus-jpeg\"\n");
    assert!(matches!(outcome, Outcome::Stopped(_)), "{outcome:?}");
    stopped_because(&state, &["delivered"]);
    assert!(took < Duration::from_secs(30), "{took:?}");
}

#[test]
fn an_unattended_run_on_a_body_that_stops_answering_stops_with_the_next_step() {
    // Every answer later than libgphoto2 waits for.
    let (outcome, state, took) = unattended_against(|f| f.slow = Duration::from_secs(4), None, "");
    assert!(matches!(outcome, Outcome::Stopped(_)), "{outcome:?}");
    stopped_because(&state, &["camera"]);
    assert!(took < Duration::from_secs(120), "{took:?}");
}

/// A body on 127.0.0.1 (`base`: a personality), its power switch a file
/// in `dir`, shooting raws at once; [`canon_run`] aims it through the
/// rig's lab model.
fn canon_body(dir: &Path, base: SimConfig, body: impl FnOnce(SimConfig) -> SimConfig) -> SimServer {
    SimServer::start(
        SimCamera::new(
            body(SimConfig {
                format: devices::ImageFormat::Raw,
                capture_overhead: Duration::from_millis(5),
                shutter_time_scale: 0.0,
                power_switch: Some(dir.join("power-switch")),
                ..base
            }),
            Arc::new(DirectViewRenderer::new(
                Arc::new(devices::SharedScreen::new()),
                24,
                18,
            )),
        ),
        ServerConfig::default(),
    )
    .unwrap()
}

/// What an unattended run against a Canon body left: its outcome, the
/// state it ended in, its journal, and how long it took.
struct CanonRun {
    outcome: Outcome,
    state: rig::RunState,
    records: Vec<rig::journal::Record>,
    shots: usize,
    took: Duration,
}

impl CanonRun {
    fn incidents(&self, kind: &str) -> Vec<String> {
        self.records
            .iter()
            .filter_map(|r| match r {
                rig::journal::Record::Incident {
                    kind: k, detail, ..
                } if k == kind => Some(detail.clone()),
                _ => None,
            })
            .collect()
    }
}

/// An unattended one-side run (`scan` lines over [`scan_toml`]) through
/// libgphoto2 against `server`, with the power-cycle command touching
/// the body's power switch, and `extra` configuration lines.
fn canon_run(dir: &Path, server: &SimServer, scan: &str, extra: &str) -> CanonRun {
    let switch = dir.join("power-switch");
    let camera = gphoto2_camera(
        &server.gphoto_port(),
        &dir.join("home"),
        &format!(
            "camera|format = \"raw\"\n\
             camera|call_timeout_s = 3.0\n\
             camera.gphoto2|open_timeout_s = 4.0\n\
             camera.gphoto2|capture_timeout_s = 4.0\n\
             camera|power_cycle = [\"touch\", \"{}\"]\n\
             camera|power_cycle_settle_s = 0.2\n\
             camera|power_cycle_wait_s = 10.0\n\
             camera|power_cycle_min_interval_s = 0.0\n\
             recovery|busy_retries = 1\n\
             recovery|backoff_s = 0.05\n\
             recovery|backoff_max_s = 0.1\n\
             recovery|reopen_attempts = 1\n\
             recovery|max_attempts = 8\n{extra}",
            switch.display()
        ),
    );
    let text = common::apply(&common::apply(&scan_toml(), scan), &camera);
    let cfg = RigConfig::from_toml_str(&text, Path::new("canon.toml")).unwrap();
    let session = Session::open(&dir.join("scan"), &cfg).unwrap();
    let devices = rig::backends::build(&cfg).unwrap();
    let lab = devices.sim.clone().expect("the simulated display's lab");
    let model = rig::lab_model::LabModel::new(lab.lab.clone().expect("the lab model"), 0x5eed);
    server.set_renderer(Arc::new(PhotoModelRenderer::new(
        Arc::new(model),
        Arc::new(lab.screen.clone()),
        lab.world.clone(),
        dir.join("sim-scratch"),
    )));
    let mut engine = Engine::new(session, devices, true);
    let started = Instant::now();
    let outcome = engine.run().unwrap();
    let took = started.elapsed();
    let state = engine.control().status().state;
    let session_dir = engine.session().dir.clone();
    let path = engine.session().journal.path().to_path_buf();
    drop(engine);
    // The journal as written (photographs and incidents are kept only in
    // the file): `checksum json` per line.
    let records: Vec<rig::journal::Record> = std::fs::read_to_string(&path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l.split_once(' ').unwrap().1).unwrap())
        .collect();
    let mut shots = 0;
    // Every photograph the journal lists is on disk.
    for r in &records {
        if let rig::journal::Record::Shot { key, files, .. } = r {
            shots += 1;
            for f in files {
                let p = session_dir.join(&f.path);
                assert!(p.is_file(), "{key}: {} missing", p.display());
            }
        }
    }
    CanonRun {
        outcome,
        state,
        records,
        shots,
        took,
    }
}

/// A short side for the fault runs: six patterns, two fixed brackets.
const SHORT_SIDE: &str = "capture|pattern_set = \"moments6\"\n\
                          capture|bracket = [\"0.5\", \"2\"]\n\
                          capture|adaptive = false\n";

/// A body that drops off the bus comes back only when power-cycled: the
/// engine climbs reopen and USB reset, runs `camera.power_cycle`, waits
/// for the body, and completes the side; the journal tells each step.
#[test]
fn a_body_that_drops_off_is_power_cycled_and_the_side_completes() {
    let dir = common::tmp();
    let server = canon_body(dir.path(), SimConfig::default(), |c| c);
    server.set_faults(|f| f.vanish_next = true);
    let run = canon_run(dir.path(), &server, SHORT_SIDE, "");
    eprintln!("{} shots in {:.1} s", run.shots, run.took.as_secs_f64());
    assert_eq!(run.outcome, Outcome::Complete, "{:?}", run.state);
    let counts = server.camera().fault_counts();
    assert_eq!((counts.vanished, counts.power_cycles), (1, 1), "{counts:?}");
    assert_eq!(run.incidents("power-cycle").len(), 1);
    let cmd = run.incidents("power-cycle-command");
    assert!(
        cmd.len() == 1 && cmd[0].contains("touch") && cmd[0].contains("done"),
        "{cmd:?}"
    );
    assert_eq!(run.incidents("camera-back").len(), 1);
    // The lower rungs came first.
    let kinds: Vec<&str> = run
        .records
        .iter()
        .filter_map(|r| match r {
            rig::journal::Record::Incident { kind, .. } => Some(kind.as_str()),
            _ => None,
        })
        .collect();
    let at = |k: &str| kinds.iter().position(|x| *x == k).unwrap_or(usize::MAX);
    assert!(at("usb-reset") < at("power-cycle"), "{kinds:?}");
    assert!(run.took < Duration::from_secs(60), "{:?}", run.took);
}

/// Without a power-cycle command the same body stops the run naming the
/// fix; a power cycle that does not bring it back says so too.
#[test]
fn a_body_that_stays_off_stops_the_run_naming_the_power_cycle() {
    let dir = common::tmp();
    let server = canon_body(dir.path(), SimConfig::default(), |c| SimConfig {
        power_switch: Some(dir.path().join("elsewhere")),
        ..c
    });
    server.set_faults(|f| f.vanish_next = true);
    let run = canon_run(
        dir.path(),
        &server,
        SHORT_SIDE,
        "camera|power_cycle_wait_s = 1.0\n",
    );
    assert!(
        matches!(run.outcome, Outcome::Stopped(_)),
        "{:?}",
        run.outcome
    );
    stopped_because(&run.state, &["did not come back within"]);
    let rig::RunState::Failed { reason, .. } = &run.state else {
        unreachable!()
    };
    assert!(reason.contains("power-cycling it with `touch"), "{reason}");
}

/// Every fault of the field at once, at rates well above the field's,
/// through a whole side: capture target flipping to RAM, busy windows
/// after release, settings drifting, the AF lens switched to MF at every
/// opening, and a body dropping off that is power-cycled. Every
/// photograph is on disk, every correction is in the journal, no shot
/// is left in the body's RAM.
fn every_field_fault(scan: &str, seed: u64) -> (CanonRun, ptpip_sim::FaultCounts) {
    let dir = common::tmp();
    let server = canon_body(dir.path(), SimConfig::canon_eos(), |c| SimConfig {
        lens_af: true,
        focus_mode_settable: true,
        fault_seed: seed,
        ..c
    });
    server.set_faults(|f| {
        f.target_to_ram_rate = 0.05;
        // Busy for up to twice the usual interval between releases here
        // (about 0.4 s), so that some presses find the body still busy.
        f.busy_spread = Duration::from_millis(800);
        f.drift_rate = 0.05;
        f.vanish_rate = 0.005;
        f.focus_fail_rate = 0.5;
    });
    let run = canon_run(
        dir.path(),
        &server,
        scan,
        "camera.gphoto2|host_rss_limit_mb = 400.0\n",
    );
    let counts = server.camera().fault_counts();
    eprintln!(
        "{} photographs in {:.1} s, faults {counts:?}",
        run.shots,
        run.took.as_secs_f64()
    );
    assert_eq!(run.outcome, Outcome::Complete, "{:?}", run.state);
    let corrected = run.incidents("setting-corrected");
    let to_ram = corrected
        .iter()
        .filter(|d| d.contains("capturetarget"))
        .count() as u32;
    // A flip found by a shot from RAM is corrected once; a body that
    // dropped off right after a flip comes back on the card.
    assert!(
        to_ram <= counts.to_ram && to_ram + counts.vanished >= counts.to_ram,
        "{counts:?}: {to_ram} target corrections in {:#?}",
        run.records
            .iter()
            .filter(|r| matches!(r, rig::journal::Record::Incident { .. }))
            .collect::<Vec<_>>()
    );
    let drifts = corrected.len() as u32 - to_ram;
    // Each drift is set back once (a drift lost to a power cycle is reset
    // by the body itself, and the focus mode set at opening).
    assert!(
        drifts <= counts.drifts && drifts + counts.vanished >= counts.drifts,
        "{counts:?}: {corrected:?}"
    );
    assert_eq!(
        run.incidents("power-cycle-command").len() as u32,
        counts.power_cycles
    );
    assert_eq!(counts.vanished, counts.power_cycles, "{counts:?}");
    assert_eq!(server.camera().shots_in_ram(), 0);
    assert_eq!(counts.focus_failures, 0, "a shot was released on AF");
    (run, counts)
}

/// The acceptance run, opt-in: `FIELD_GRID=9 cargo test -p rig --test
/// gphoto2 -- --ignored --nocapture every_field` photographs a side of
/// FIELD_GRID x FIELD_GRID patches (default 2: 86 photographs; 9: about
/// 1,000 with the short side's six patterns and two brackets).
#[test]
#[ignore = "minutes long (a body that drops off costs seconds of reopening); run with --ignored"]
fn a_side_with_every_field_fault_completes_with_every_correction_journaled() {
    let grid: u32 = std::env::var("FIELD_GRID")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    // Patches of at least 2x2 monitor pixels.
    let (mw, mh) = ((4 * grid).max(32), (3 * grid).max(24));
    let scan =
        format!("{SHORT_SIDE}geometry|grid = [{grid}, {grid}]\ngeometry|monitor = [{mw}, {mh}]\n");
    let (run, counts) = every_field_fault(&scan, 3);
    assert!(counts.to_ram + counts.drifts > 0, "{counts:?}");
    assert!(counts.busy > 0, "no press found the body busy: {counts:?}");
    eprintln!(
        "{} photographs, {:.2} s each",
        run.shots,
        run.took.as_secs_f64() / run.shots.max(1) as f64
    );
}
