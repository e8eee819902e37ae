//! One side captured through the whole display path gives the same dataset,
//! within noise, as the all-in-process simulation.
//!
//! Both runs photograph through the virtual lab (`sim.model = "lab"`: the
//! scene's light transport, the CRT, the DSLR) and come from configuration
//! files through the rig's registry. The full-stack run differs only in
//! its `[display]` and `[photodiode]` sections: the pattern window (`x11`)
//! on an X server at the monitor's resolution, the simulated camera reading
//! that server's framebuffer back, and every picture confirmed by the
//! photodiode simulator on a pseudo-terminal, watching the same framebuffer.

use devices::VirtualClock;
use display_x11::xvfb::screen_lock;
use display_x11::{test_display, OutputSelector, XScreen};
use hemi::{DatasetManifest, RgbImage, Side};
use rig::{Engine, Outcome, RigConfig, Session};
use serial_sims::{spawn_photodiode, PhotodiodeSimConfig};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;
use vlab::{Crt, CrtParams};

/// `config/rig.sim.toml` on one side: the virtual lab's model.
fn one_side_text() -> String {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/rig.sim.toml"
    ))
    .unwrap();
    let text = text.replace("sides = [\"back\", \"left\"]", "sides = [\"back\"]");
    assert!(text.contains("sides = [\"back\"]") && text.contains("model = \"lab\""));
    text
}

fn capture(dir: &Path, cfg: &RigConfig, devices: rig::backends::Devices) {
    let session = Session::open(dir, cfg).unwrap();
    let mut engine = Engine::new(session, devices, true);
    assert_eq!(engine.run().unwrap(), Outcome::Complete);
    rig::merge_side(engine.session(), Side::Back).unwrap();
}

#[test]
fn a_side_through_xvfb_and_the_photodiode_matches_the_in_process_run() {
    let text = one_side_text();
    let cfg = RigConfig::from_toml_str(&text, Path::new("rig.sim.toml")).unwrap();
    assert_eq!(
        (cfg.sim.model.as_str(), cfg.display.backend.as_str()),
        ("lab", "sim")
    );
    let cube = cfg.hemicube().unwrap();
    let (w, h) = (cube.sides[0].monitor.px_w, cube.sides[0].monitor.px_h);

    let in_process = tempfile::tempdir().unwrap();
    capture(in_process.path(), &cfg, rig::backends::build(&cfg).unwrap());

    // An X server at the monitor's resolution (the lab's transport is per
    // monitor pixel): `$DISPLAY` if it has that size, else a private one.
    let display = test_display(w, h).unwrap_or_else(|e| panic!("no X server: {e}"));
    let _lock = screen_lock();
    let clock = VirtualClock::new();
    let screen = XScreen::open(Some(&display), &OutputSelector::default(), Side::Back).unwrap();
    let diode = spawn_photodiode(
        PhotodiodeSimConfig {
            region: hemi::PixelRect {
                x0: 0,
                y0: 0,
                x1: 4,
                y1: 4,
            },
            ..PhotodiodeSimConfig::default()
        },
        Arc::new(screen),
        Arc::new(Crt::new(CrtParams::default()).unwrap()),
        Arc::new(clock.clone()),
        None,
    )
    .unwrap();
    let full_text = text.replace(
        "[display]\nbackend = \"sim\"\n",
        &format!("[display]\nbackend = \"x11\"\nx_display = \"{display}\"\noutput = \"0\"\n"),
    ) + &format!(
        "\n[photodiode]\nport = \"{}\"\nregion = [0, 0, 4, 4]\ngamma = 2.4\n",
        diode.path().display()
    );
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("rig.fullstack.toml");
    std::fs::write(&cfg_path, full_text).unwrap();
    let full_cfg = RigConfig::load(&cfg_path).unwrap();
    assert_eq!(full_cfg.display.backend.as_str(), "x11");
    assert!(full_cfg.photodiode.is_some());
    let devices = rig::backends::build_with_clock(&full_cfg, clock.clone()).unwrap();
    // The lag was measured once, at build: three trials of black (five
    // reads) then white (read until it holds still, four reads at least).
    let after_lag = diode.commands_received();
    assert!(after_lag >= 3 * 9, "lag measurement read {after_lag} times");
    // The simulator's 25 ms show up behind the window's 3 settle frames
    // (35 ms at 85 Hz): reads start when `show` returns, so the lag reads
    // as the longer of the two, to within a poll.
    let lag = devices
        .display_lag
        .expect("the photodiode measured the lag");
    let sim_lag = PhotodiodeSimConfig::default().lag;
    let settle = Duration::from_secs_f64(full_cfg.display.settle_frames as f64 / 85.0);
    let expected = sim_lag.max(settle);
    assert!(
        lag.lag + Duration::from_millis(5) >= expected
            && lag.lag <= expected + Duration::from_millis(5),
        "{lag:?}"
    );
    assert!(lag.bright > 10.0 * lag.dark, "{lag:?}");
    assert_eq!(devices.display.info().width, w);
    let full_stack = dir.path().join("session");
    capture(&full_stack, &full_cfg, devices);

    let (a, b) = (
        in_process.path().join("dataset"),
        full_stack.join("dataset"),
    );
    let manifest = DatasetManifest::load(&a).unwrap();
    assert!(!manifest.sides.is_empty());
    let (mut err, mut norm, mut n_images) = (0.0f64, 0.0f64, 0);
    for patch_idx in 0..cube.sides[0].grid.n_patches() {
        for pattern in cfg.capture.pattern_set.patterns() {
            let rel = DatasetManifest::image_relpath(Side::Back, patch_idx, pattern);
            let (x, y) = (
                RgbImage::read_exr(&a.join(&rel)),
                RgbImage::read_exr(&b.join(&rel)),
            );
            // Adaptive capture skips the same images in both runs.
            assert_eq!(x.is_ok(), y.is_ok(), "{}", rel.display());
            let (Ok(x), Ok(y)) = (x, y) else { continue };
            n_images += 1;
            for (p, q) in x.data.iter().zip(&y.data) {
                for k in 0..3 {
                    err += (p[k] as f64 - q[k] as f64).abs();
                    norm += p[k].abs() as f64;
                }
            }
        }
    }
    assert!(n_images >= 4, "only {n_images} images to compare");
    assert!(norm > 0.0);
    eprintln!(
        "full stack vs in-process (lab model): mean relative difference {:.2e} over {n_images} images",
        err / norm
    );
    // The lab camera's noise is seeded from what it sees, so equal pictures
    // give equal photographs (the two runs agree exactly): any difference
    // is the display path's doing, a picture that did not reach the
    // framebuffer pixel for pixel.
    assert!(err / norm < 1e-4, "datasets differ by {:.2e}", err / norm);
    // Pictures went past the photodiode: those whose corner changes were
    // confirmed by it.
    let reads = diode.commands_received() - after_lag;
    assert!(reads > 20, "the photodiode was asked only {reads} times");
    eprintln!("photodiode commands: lag {after_lag}, capture {reads}");
}
