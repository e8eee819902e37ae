//! The `gphoto2` camera backend from the registry, through the real
//! libgphoto2 and the `rig camera-host` child, against the PTP/IP camera
//! simulator in this process: the camera sees what the rig's simulated
//! display shows, with the virtual lab's physics, and its photograph
//! agrees within noise with the same renderer called in process.

use devices::{ExposureSettings, ImageFormat, Picture};
use hemi::ShutterSpeed;
use ptpip_sim::{
    RenderedShot, ServerConfig, ShotRenderer, ShotRequest, SimCamera, SimConfig, SimServer,
    VlabRenderer,
};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;
use vlab::{Crt, CrtParams, Dslr, DslrParams, Scene, Transport, TransportOptions};

fn channel_means(img: &image::RgbImage) -> [f64; 3] {
    let n = (img.width() * img.height()) as f64;
    let mut m = [0.0; 3];
    for p in img.pixels() {
        for (acc, v) in m.iter_mut().zip(p.0) {
            *acc += v as f64 / n;
        }
    }
    m
}

fn renderer(
    transport: &Arc<Transport>,
    screen: Arc<dyn devices::ScreenSource>,
    seed: u64,
    scratch: &Path,
) -> VlabRenderer {
    VlabRenderer::new(
        transport.clone(),
        Crt::new(CrtParams::default()).unwrap(),
        Dslr::new(DslrParams::default()).unwrap(),
        screen,
        seed,
        scratch.into(),
    )
}

#[test]
fn gphoto2_backend_photographs_the_rig_display_like_the_in_process_renderer() {
    let dir = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/rig.sim.toml"
    ))
    .unwrap()
    .replace("model = \"lab\"", "model = \"toy\"");
    let cfg0 = rig::RigConfig::from_toml_str(&base, Path::new("rig.sim.toml")).unwrap();
    let cube = cfg0.hemicube().unwrap();
    let transport = Arc::new(
        Transport::precompute(&Scene::default_scene(), &cube, &TransportOptions::quick()).unwrap(),
    );

    // The simulator's camera looks at a screen the rig's display publishes
    // to; it is connected once the rig's devices exist.
    let screen = devices::SharedScreen::new();
    let server = SimServer::start(
        SimCamera::new(
            SimConfig {
                capture_overhead: Duration::from_millis(20),
                ..SimConfig::default()
            },
            Arc::new(renderer(
                &transport,
                Arc::new(screen.clone()),
                11,
                &dir.path().join("scratch-sim"),
            )),
        ),
        ServerConfig::default(),
    )
    .unwrap();
    let camera = format!(
        "[camera]\nbackend = \"gphoto2\"\nmodel = \"PTP/IP Camera\"\nport = \"{}\"\n\
         host = [\"{}\", \"camera-host\"]\nhome = \"{}\"\nopen_timeout_s = 20.0\n\
         capture_timeout_s = 20.0\n",
        server.gphoto_port(),
        env!("CARGO_BIN_EXE_rig"),
        dir.path().join("home").display()
    );
    let text = base
        .replace("[camera]\nbackend = \"sim\"\n", &camera)
        .replace("format = \"raw\"", "format = \"jpeg\"");
    let cfg = rig::RigConfig::from_toml_str(&text, Path::new("rig.gphoto2.toml")).unwrap();
    assert_eq!(cfg.camera.backend, "gphoto2");
    let mut devices = rig::backends::build(&cfg).unwrap();

    // What the rig shows goes to the simulator's screen.
    let sim = devices.sim.clone().expect("the sim display's lab");
    let m = &cube.sides[0].monitor;
    let mut picture = Picture::black(m.px_w, m.px_h);
    for (i, p) in picture.data.iter_mut().enumerate() {
        *p = if (i as u32 % m.px_w) < m.px_w / 2 {
            [255, 240, 200]
        } else {
            [60, 60, 60]
        };
    }
    devices.display.show(&picture).unwrap();
    let shown = devices::ScreenSource::current(&sim.screen).expect("the display published");
    screen.publish(shown.side, (*shown.picture).clone());

    let settings = ExposureSettings {
        shutter: ShutterSpeed::from_label("1/4").unwrap(),
        iso: 100,
        aperture: 8.0,
    };
    let mut cam = (devices.camera)().unwrap();
    cam.set_exposure(&settings).unwrap();
    let files = cam.capture(&dir.path().join("incoming"), "shot").unwrap();
    let jpeg = files
        .iter()
        .find(|f| {
            f.path
                .extension()
                .is_some_and(|e| e == "jpg" || e == "jpeg")
        })
        .expect("a JPEG came back");
    let via_gphoto = image::open(&jpeg.path).unwrap().to_rgb8();
    drop(cam);

    // The same renderer in process, another noise draw.
    let local = renderer(
        &transport,
        Arc::new(sim.screen.clone()),
        99,
        &dir.path().join("scratch-local"),
    );
    let RenderedShot { jpeg, .. } = local
        .render(&ShotRequest {
            settings,
            format: ImageFormat::Jpeg,
            sequence: 1,
            model: "PTP/IP Camera".into(),
            taken_at: "2026:01:01 00:00:00".into(),
        })
        .unwrap();
    let in_process = image::load_from_memory(&jpeg.unwrap()).unwrap().to_rgb8();
    assert_eq!(via_gphoto.dimensions(), in_process.dimensions());
    let (a, b) = (channel_means(&via_gphoto), channel_means(&in_process));
    println!("mean levels through the gphoto2 backend {a:?}, in process {b:?}");
    for c in 0..3 {
        assert!(b[c] > 5.0, "in-process image is black: {b:?}");
        assert!(
            (a[c] - b[c]).abs() < 2.0 + 0.02 * b[c],
            "channel {c}: gphoto2 {a:?} vs in-process {b:?}"
        );
    }
}
