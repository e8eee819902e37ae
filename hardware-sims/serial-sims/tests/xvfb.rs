//! The whole display path in the loop: the pattern window on an X server,
//! the simulators reading its framebuffer back, the real serial drivers on
//! pseudo-terminals.

use aux_serial::{
    calibrate_monitor, CalibrationOptions, Confirmation, PatternWaiter, PortSettings, SensorRegion,
    SerialPhotodiode, SerialPhotometer, WaitConfig,
};
use calibration::{Calibration, N_LEVELS};
use devices::{Display, VirtualClock};
use display_x11::xvfb::screen_lock;
use display_x11::{test_display, OutputSelector, X11Display, X11DisplayConfig, XScreen};
use hemi::{PatchGrid, Pattern, Side};
use serial_sims::{spawn_photodiode, spawn_photometer, PhotodiodeSimConfig, PhotometerSimConfig};
use std::sync::Arc;
use std::time::{Duration, Instant};
use vlab::{Crt, CrtParams};

fn display_name() -> String {
    test_display(1024, 768).unwrap_or_else(|e| panic!("no X server for the display tests: {e}"))
}

/// The full-screen window on `display` and the framebuffer read-back of
/// its output, which the simulated devices watch.
fn window_and_screen(display: &str, clock: &VirtualClock) -> (X11Display, XScreen) {
    let window = X11Display::open(
        X11DisplayConfig {
            display: Some(display.to_string()),
            ..X11DisplayConfig::default()
        },
        Arc::new(clock.clone()),
    )
    .unwrap();
    let screen = XScreen::open(Some(display), &OutputSelector::default(), Side::Back).unwrap();
    (window, screen)
}

fn luminance(rgb: [f32; 3]) -> f64 {
    0.2126 * rgb[0] as f64 + 0.7152 * rgb[1] as f64 + 0.0722 * rgb[2] as f64
}

#[test]
fn calibration_through_the_photometer_recovers_the_crt_response_within_one_percent() {
    let display = display_name();
    let _lock = screen_lock();
    let clock = VirtualClock::new();
    let crt = Arc::new(Crt::new(CrtParams::default()).unwrap());
    let (mut window, screen) = window_and_screen(&display, &clock);
    let sim = spawn_photometer(
        PhotometerSimConfig::default(),
        Arc::new(screen),
        crt.clone(),
        Arc::new(clock.clone()),
        None,
    )
    .unwrap();
    let mut meter =
        SerialPhotometer::open(PortSettings::new(sim.path().to_str().unwrap())).unwrap();
    let started = Instant::now();
    let cal = calibrate_monitor(
        &mut window,
        &mut meter,
        &CalibrationOptions::default(),
        &mut |_, _| {},
    )
    .unwrap();
    eprintln!("calibration of 256 levels took {:?}", started.elapsed());
    // Truth: the CRT's own response at the centre, black taken off, white = 1.
    let y = |l: u8| luminance(crt.level_radiance(l));
    let (black, white) = (y(0), y(255));
    let mut worst = (0u8, 0.0f64);
    for level in 16..=255u8 {
        let truth = (y(level) - black) / (white - black);
        let rel = (cal.response[level as usize] - truth).abs() / truth;
        if rel > worst.1 {
            worst = (level, rel);
        }
    }
    eprintln!(
        "worst relative error {:.4}% at level {}; gamma {:.3}",
        worst.1 * 100.0,
        worst.0,
        cal.gamma
    );
    assert!(
        worst.1 < 0.01,
        "level {}: relative error {}",
        worst.0,
        worst.1
    );
    // The inverse table undoes the response: level inverse[k] gives k/255.
    for k in [64usize, 128, 192] {
        let d = cal.inverse[k];
        let got = (y(d) - black) / (white - black);
        assert!(
            (got - k as f64 / 255.0).abs() < 0.02,
            "step {k}: drive {d} gives {got}"
        );
    }
}

#[test]
fn the_photodiode_watching_the_x_screen_confirms_each_new_pattern() {
    let display = display_name();
    let _lock = screen_lock();
    let clock = VirtualClock::new();
    let crt = Arc::new(Crt::new(CrtParams::default()).unwrap());
    let (mut window, screen) = window_and_screen(&display, &clock);
    let config = PhotodiodeSimConfig {
        lag: Duration::from_millis(30),
        ..PhotodiodeSimConfig::default()
    };
    let sim = spawn_photodiode(
        config.clone(),
        Arc::new(screen),
        crt,
        Arc::new(clock.clone()),
        None,
    )
    .unwrap();
    let diode = SerialPhotodiode::open(PortSettings::new(sim.path().to_str().unwrap())).unwrap();
    let region = SensorRegion::with_gamma(config.region, 2.4);
    let mut waiter = PatternWaiter::new(
        Some(Box::new(diode)),
        Arc::new(clock.clone()),
        region.clone(),
        WaitConfig::default(),
    );
    let lag = waiter.measure_lag(&mut window).unwrap().unwrap();
    // The simulator dates a change to its previous look at the screen, the
    // last dark read a poll interval before the flip.
    assert!(
        lag.lag + Duration::from_millis(5) >= config.lag
            && lag.lag <= config.lag + Duration::from_millis(5),
        "{lag:?}"
    );
    let grid = PatchGrid::default();
    // The rig's pattern pictures, through a linear calibration.
    let calibration = Calibration {
        side: Side::Back,
        response: (0..N_LEVELS).map(|l| [l as f64 / 255.0; 3]).collect(),
        white: [1.0; 3],
        places: 1,
    };
    for (i, pattern) in [
        Pattern::Solid,
        Pattern::Gradient { angle_deg: 45 },
        Pattern::InverseGradient { angle_deg: 225 },
    ]
    .into_iter()
    .enumerate()
    {
        let mut picture = calibration.pattern_picture(&grid, 5, pattern, (1024, 768), false);
        // The sync marker under the box alternates, so every picture is a change.
        region.mark(&mut picture, i % 2 == 1);
        let on = window.show(&picture).unwrap();
        match waiter.wait_for(&picture, on).unwrap() {
            Confirmation::Confirmed { at, .. } => {
                assert!(
                    at + Duration::from_millis(5) >= on.flipped_at + config.lag,
                    "{at:?} {on:?}"
                )
            }
            other => panic!("{pattern}: {other:?}"),
        }
    }
}
