//! A shot through libgphoto2 and the PTP/IP simulator has the physics of
//! the in-process simulated camera: same scene, same display picture, same
//! settings give the same image within noise.

use camera_gphoto2::{Gphoto2Camera, Gphoto2Config, HostCommand};
use devices::{Camera, ExposureSettings, ImageFormat, Picture, SharedScreen};
use hemi::{Hemicube, ShutterSpeed, Side};
use ptpip_sim::{ServerConfig, SimCamera, SimConfig, SimServer, VlabRenderer};
use std::sync::Arc;
use std::time::Duration;
use vlab::{Crt, CrtParams, Dslr, DslrParams, Rng, Scene, Transport, TransportOptions};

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

#[test]
fn gphoto2_capture_matches_the_in_process_camera() {
    let mut cube = Hemicube::default().with_monitor_resolution(16, 12);
    cube.camera.width = 32;
    cube.camera.height = 24;
    let opts = TransportOptions {
        samples: 1,
        specular_samples: 4,
        bounce_samples: 1,
        cells: [4, 3],
        progress: false,
        ..Default::default()
    };
    let transport = Arc::new(Transport::precompute(&Scene::default_scene(), &cube, &opts).unwrap());
    let mut picture = Picture::black(16, 12);
    for (i, p) in picture.data.iter_mut().enumerate() {
        *p = if i % 16 < 8 {
            [255, 240, 200]
        } else {
            [60, 60, 60]
        };
    }
    let screen = SharedScreen::new();
    screen.publish(Side::Top, picture.clone());
    let settings = ExposureSettings {
        shutter: ShutterSpeed::from_label("1/4").unwrap(),
        iso: 100,
        aperture: 8.0,
    };

    let dir = std::env::temp_dir().join(format!("gphoto2-physics-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("home")).unwrap();
    let renderer = VlabRenderer::new(
        Arc::new(vlab::Lab::new(
            (*transport).clone(),
            Crt::new(CrtParams::default()).unwrap(),
            Dslr::new(DslrParams::default()).unwrap(),
        )),
        Arc::new(screen),
        11,
        dir.join("scratch"),
    );
    let server = SimServer::start(
        SimCamera::new(
            SimConfig {
                capture_overhead: Duration::from_millis(20),
                ..SimConfig::default()
            },
            Arc::new(renderer),
        ),
        ServerConfig::default(),
    )
    .unwrap();
    let mut cfg = Gphoto2Config::new("PTP/IP Camera", &server.gphoto_port())
        .unwrap_or_else(|_| panic!("config"));
    cfg.host = HostCommand {
        program: env!("CARGO_BIN_EXE_gphoto2-camera-host").into(),
        args: vec![],
    };
    cfg.home = Some(dir.join("home"));
    cfg.format = ImageFormat::Jpeg;
    let mut cam = Gphoto2Camera::open(cfg).unwrap();
    cam.set_exposure(&settings).unwrap();
    let files = cam.capture(&dir.join("session"), "top").unwrap();
    let via_gphoto = image::open(&files[0].path).unwrap().to_rgb8();

    // The in-process camera: the same models, another noise draw.
    let crt = Crt::new(CrtParams::default()).unwrap();
    let dslr = Dslr::new(DslrParams::default()).unwrap();
    let radiance = transport
        .render(Side::Top, &crt.emit(&picture).unwrap())
        .unwrap();
    let t = dslr.params().actual_seconds(settings.shutter);
    let shot = dslr
        .expose(
            &radiance,
            &settings,
            crt.exposure_fraction(t, 0.0),
            &mut Rng::new(99),
        )
        .unwrap();
    let in_process = dslr.develop(&shot);

    assert_eq!(via_gphoto.dimensions(), in_process.dimensions());
    let (a, b) = (channel_means(&via_gphoto), channel_means(&in_process));
    println!("mean levels through gphoto2 {a:?}, in process {b:?}");
    for c in 0..3 {
        assert!(b[c] > 5.0, "in-process image is black: {b:?}");
        // Noise and JPEG rounding only: a few levels at most on the mean.
        assert!(
            (a[c] - b[c]).abs() < 2.0 + 0.02 * b[c],
            "channel {c}: gphoto2 {a:?} vs in-process {b:?}"
        );
    }
    drop(cam);
    let _ = std::fs::remove_dir_all(&dir);
}
