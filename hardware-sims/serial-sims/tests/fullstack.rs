//! One side captured through the whole display path (the pattern window on
//! Xvfb, the simulated camera watching the X framebuffer, every picture
//! confirmed by the photodiode simulator on a pseudo-terminal) gives the
//! same dataset, within noise, as the all-in-process simulation.

use aux_serial::{
    ConfirmedDisplay, PatternWaiter, PortSettings, SensorRegion, SerialPhotodiode, WaitConfig,
};
use devices::sim::toy::ToyModel;
use devices::sim::{CameraView, NoFaults, SimCamera, SimTiming, SimWorld};
use devices::Camera;
use display_x11::xvfb::screen_lock;
use display_x11::{test_display, OutputSelector, X11Display, X11DisplayConfig, XScreen};
use hemi::{DatasetManifest, Pattern, PixelRect, RgbImage, Side};
use rig::engine::{Operator, OperatorReply, OperatorRequest};
use rig::{Engine, Outcome, RigConfig, Session};
use serial_sims::{spawn_photodiode, PhotodiodeSimConfig};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;
use vlab::{Crt, CrtParams};

fn one_side_config() -> RigConfig {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/rig.sim.toml"
    ))
    .unwrap();
    // Both runs must photograph with the same model: the full-stack world
    // below is built on the toy model, so the in-process run uses it too.
    let text = text
        .replace("sides = [\"back\", \"left\"]", "sides = [\"back\"]")
        .replace("model = \"lab\"", "model = \"toy\"");
    RigConfig::from_toml_str(&text, Path::new("rig.sim.toml")).unwrap()
}

struct AimOperator {
    world: Arc<SimWorld>,
}

impl Operator for AimOperator {
    fn request(&mut self, request: &OperatorRequest) -> OperatorReply {
        match request {
            OperatorRequest::MoveMonitor { .. } => OperatorReply::Done,
            OperatorRequest::AimAtMonitor { .. } => {
                self.world.set_view(CameraView::Monitor);
                OperatorReply::Done
            }
            OperatorRequest::AimAtObject { .. } => {
                self.world.set_view(CameraView::Scene);
                OperatorReply::Done
            }
            _ => OperatorReply::Pending,
        }
    }
}

fn capture(dir: &Path, cfg: &RigConfig, devices: rig::backends::Devices) {
    let session = Session::open(dir, cfg).unwrap();
    let mut engine = Engine::new(session, devices, true);
    assert_eq!(engine.run().unwrap(), Outcome::Complete);
    rig::merge_side(engine.session(), Side::Back).unwrap();
}

#[test]
fn a_side_through_xvfb_and_the_photodiode_matches_the_in_process_run() {
    let cfg = one_side_config();
    let cube = cfg.hemicube().unwrap();
    let (w, h) = (cube.sides[0].monitor.px_w, cube.sides[0].monitor.px_h);

    let in_process = tempfile::tempdir().unwrap();
    capture(in_process.path(), &cfg, rig::backends::build(&cfg).unwrap());

    let display = test_display(w, h).unwrap_or_else(|e| panic!("no X server: {e}"));
    let _lock = screen_lock();
    let mut devices = rig::backends::build(&cfg).unwrap();
    let clock = devices.clock.clone();
    let screen =
        Arc::new(XScreen::open(Some(&display), &OutputSelector::default(), Side::Back).unwrap());
    let world = SimWorld::new(
        clock.clone(),
        screen.clone(),
        Arc::new(ToyModel {
            camera: (cube.camera.width, cube.camera.height),
            refresh_hz: cfg.display.refresh_hz,
            ..ToyModel::default()
        }),
        Arc::new(SimTiming {
            overhead: Duration::from_secs_f64(cfg.camera.overhead_s),
            ..SimTiming::default()
        }),
        Box::new(NoFaults),
        cfg.camera.format,
        cfg.sim.card_bytes,
    );
    let camera_world = world.clone();
    devices.camera = Arc::new(move || {
        SimCamera::open(camera_world.clone()).map(|c| Box::new(c) as Box<dyn Camera>)
    });
    devices.operator = Box::new(AimOperator { world });
    devices.sim = None;
    let window = X11Display::open(
        X11DisplayConfig {
            display: Some(display.clone()),
            settle_frames: cfg.display.settle_frames,
            fallback_refresh_hz: cfg.display.refresh_hz,
            ..X11DisplayConfig::default()
        },
        clock.clone(),
    )
    .unwrap();
    let corner = PixelRect {
        x0: 0,
        y0: 0,
        x1: 4,
        y1: 4,
    };
    let sim = spawn_photodiode(
        PhotodiodeSimConfig {
            region: corner,
            ..PhotodiodeSimConfig::default()
        },
        screen,
        Arc::new(Crt::new(CrtParams::default()).unwrap()),
        clock.clone(),
        None,
    )
    .unwrap();
    let diode = SerialPhotodiode::open(PortSettings::new(sim.path().to_str().unwrap())).unwrap();
    let waiter = PatternWaiter::new(
        Some(Box::new(diode)),
        clock.clone(),
        SensorRegion::with_gamma(corner, 2.4),
        WaitConfig::default(),
    );
    let mut confirmed = ConfirmedDisplay::new(window, waiter);
    let lag = confirmed.measure_lag().unwrap().unwrap();
    assert!(lag.lag >= Duration::from_millis(15), "{lag:?}");
    devices.display = Box::new(confirmed);
    let full_stack = tempfile::tempdir().unwrap();
    capture(full_stack.path(), &cfg, devices);

    let (a, b) = (
        in_process.path().join("dataset"),
        full_stack.path().join("dataset"),
    );
    let manifest = DatasetManifest::load(&a).unwrap();
    let (mut err, mut norm, mut n_images) = (0.0f64, 0.0f64, 0);
    for patch_idx in 0..cube.sides[0].grid.n_patches() {
        for pattern in [
            Pattern::Solid,
            Pattern::Gradient { angle_deg: 45 },
            Pattern::InverseGradient { angle_deg: 225 },
        ] {
            let rel = DatasetManifest::image_relpath(Side::Back, patch_idx, pattern);
            let (Ok(x), Ok(y)) = (
                RgbImage::read_exr(&a.join(&rel)),
                RgbImage::read_exr(&b.join(&rel)),
            ) else {
                continue;
            };
            n_images += 1;
            for (p, q) in x.data.iter().zip(&y.data) {
                for k in 0..3 {
                    err += (p[k] as f64 - q[k] as f64).abs();
                    norm += p[k].abs() as f64;
                }
            }
        }
    }
    assert!(!manifest.sides.is_empty());
    assert!(n_images > 0, "no images to compare");
    assert!(norm > 0.0);
    eprintln!(
        "full stack vs in-process: mean relative difference {:.4} over {n_images} images",
        err / norm
    );
    // The simulated camera's noise is seeded per shot, so equal pictures give
    // equal photographs: anything above rounding is the display path's doing
    // (a 12% dimmer table on the window gives 0.02 even after calibration).
    assert!(err / norm < 0.005, "datasets differ by {:.4}", err / norm);
    // Every picture went past the photodiode.
    let reads = sim.commands_received();
    assert!(reads > 50, "the photodiode was asked only {reads} times");
    eprintln!("photodiode commands: {reads}");
}
