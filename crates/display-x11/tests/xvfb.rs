//! The window backend against a real X server (Xvfb): pixel-exact read-back
//! of every pattern, mode and output errors, cursor, timing.
//!
//! Pattern pictures come from the rig's one definition
//! (`calibration::Calibration::pattern_picture`), drawn through a
//! CRT-like calibration with dithering on: the drive levels the rig really
//! sends.

use calibration::{Calibration, N_LEVELS};
use devices::{Clock, Display, DisplayError, Picture, ScreenSource, VirtualClock};
use display_x11::xvfb::screen_lock;
use display_x11::{
    test_display, CalibrationLut, ExpectedMode, OutputSelector, PresentMethod, SyncMethod,
    WindowMode, X11Display, X11DisplayConfig, XScreen,
};
use hemi::{PatchGrid, Pattern, PatternSet, Side};
use std::sync::Arc;
use std::time::Duration;
use x11rb::protocol::xfixes::ConnectionExt as _;

const W: u32 = 1024;
const H: u32 = 768;

fn display_name() -> String {
    test_display(W, H).unwrap_or_else(|e| panic!("no X server for the display tests: {e}"))
}

fn config(display: &str) -> X11DisplayConfig {
    X11DisplayConfig {
        display: Some(display.to_string()),
        ..X11DisplayConfig::default()
    }
}

/// A monitor calibration with a 2.2 power-law response.
fn crt_calibration() -> Calibration {
    Calibration {
        side: Side::Back,
        response: (0..N_LEVELS)
            .map(|l| [(l as f64 / 255.0).powf(2.2); 3])
            .collect(),
        white: [1.0; 3],
        places: 1,
    }
}

/// `pattern` drawn by the rig into every patch of the 4x4 grid, so every
/// pixel of the screen carries a pattern value.
fn tiled(pattern: Pattern) -> Picture {
    let calibration = crt_calibration();
    let grid = PatchGrid::default();
    let mut picture = Picture::black(W, H);
    for patch_idx in 0..grid.n_patches() {
        let one = calibration.pattern_picture(&grid, patch_idx, pattern, (W, H), true);
        let r = grid.patch_rect(patch_idx, W, H);
        for y in r.y0..r.y1 {
            let row = (y * W) as usize;
            picture.data[row + r.x0 as usize..row + r.x1 as usize]
                .copy_from_slice(&one.data[row + r.x0 as usize..row + r.x1 as usize]);
        }
    }
    picture
}

fn first_difference(a: &Picture, b: &Picture) -> Option<(u32, u32, [u8; 3], [u8; 3])> {
    a.data
        .iter()
        .zip(&b.data)
        .position(|(x, y)| x != y)
        .map(|i| (i as u32 % a.width, i as u32 / a.width, a.data[i], b.data[i]))
}

#[test]
fn every_pattern_of_both_sets_reads_back_pixel_exact() {
    let display = display_name();
    let _lock = screen_lock();
    let clock = VirtualClock::new();
    let mut window = X11Display::open(config(&display), Arc::new(clock.clone())).unwrap();
    let screen = XScreen::open(Some(&display), &OutputSelector::default(), Side::Back).unwrap();
    let info = window.info();
    assert_eq!((info.width, info.height), (W, H));
    let mut patterns = PatternSet::Report9.patterns();
    patterns.extend(PatternSet::Moments11.patterns());
    assert!(PatternSet::Moments6
        .patterns()
        .iter()
        .all(|p| patterns.contains(p)));
    let mut last_generation = 0;
    for pattern in patterns {
        let picture = tiled(pattern);
        // Not a blank screen: the gradients use most of the 256 levels.
        let mut levels = [false; 256];
        picture
            .data
            .iter()
            .for_each(|p| levels[p[0] as usize] = true);
        assert!(
            pattern == Pattern::Solid || levels.iter().filter(|&&l| l).count() > 100,
            "{pattern}"
        );
        window.show(&picture).unwrap();
        let state = screen.current().expect("the screen reads back");
        assert_eq!(state.side, Side::Back);
        assert!(
            state.generation > last_generation || *state.picture == picture,
            "generation did not move for {pattern}"
        );
        last_generation = state.generation;
        assert_eq!(
            first_difference(&state.picture, &picture),
            None,
            "pattern {pattern}: (x, y, read back, shown)"
        );
    }
}

#[test]
fn the_calibration_table_is_applied_and_round_trip_sync_is_exact_too() {
    let display = display_name();
    let _lock = screen_lock();
    let mut table = [0u8; 256];
    for (i, t) in table.iter_mut().enumerate() {
        *t = (((i as f64) / 255.0).powf(1.0 / 2.2) * 255.0).round() as u8;
    }
    let lut = CalibrationLut::from_grey(table);
    let cfg = X11DisplayConfig {
        lut: lut.clone(),
        sync: SyncMethod::RoundTrip,
        settle_frames: 0,
        ..config(&display)
    };
    let mut window = X11Display::open(cfg, Arc::new(VirtualClock::new())).unwrap();
    assert!(!window.uses_present());
    let screen = XScreen::open(Some(&display), &OutputSelector::Index(0), Side::Top).unwrap();
    let linear = tiled(Pattern::Gradient { angle_deg: 135 });
    window.show(&linear).unwrap();
    assert_eq!(
        window.last_presentation().unwrap().method,
        PresentMethod::RoundTrip
    );
    let expected = Picture {
        data: linear.data.iter().map(|p| lut.apply(*p)).collect(),
        ..linear
    };
    assert_eq!(first_difference(&screen.grab().unwrap(), &expected), None);
}

#[test]
fn a_managed_fullscreen_window_is_exact_as_well() {
    let display = display_name();
    let _lock = screen_lock();
    let cfg = X11DisplayConfig {
        window_mode: WindowMode::ManagedFullscreen,
        ..config(&display)
    };
    let mut window = X11Display::open(cfg, Arc::new(VirtualClock::new())).unwrap();
    let screen = XScreen::open(Some(&display), &OutputSelector::default(), Side::Left).unwrap();
    let picture = tiled(Pattern::InverseGradient { angle_deg: 315 });
    window.show(&picture).unwrap();
    assert_eq!(first_difference(&screen.grab().unwrap(), &picture), None);
    // Moving the monitor is a new state even when the picture stays.
    let before = screen.current().unwrap();
    assert_eq!(screen.current().unwrap().generation, before.generation);
    screen.set_side(Side::Right);
    let moved = screen.current().unwrap();
    assert_eq!(
        (moved.side, moved.generation),
        (Side::Right, before.generation + 1)
    );
}

#[test]
fn a_missing_output_names_the_present_ones() {
    let display = display_name();
    for selector in [
        OutputSelector::Name("DVI-9".into()),
        OutputSelector::Index(3),
    ] {
        let cfg = X11DisplayConfig {
            output: selector.clone(),
            ..config(&display)
        };
        let err = X11Display::open(cfg, Arc::new(VirtualClock::new()))
            .err()
            .expect("a missing output is an error");
        match &err {
            DisplayError::NoSuchOutput { wanted, available } => {
                assert_eq!(wanted, &selector.to_string());
                assert!(available.contains("1024x768"), "{available}");
            }
            other => panic!("expected NoSuchOutput, got {other}"),
        }
        let msg = err.to_string();
        assert!(
            msg.contains("not found") && msg.contains("available"),
            "{msg}"
        );
        assert!(XScreen::open(Some(&display), &selector, Side::Back).is_err());
    }
}

#[test]
fn a_wrong_mode_is_refused_with_both_modes_named() {
    let display = display_name();
    let cfg = X11DisplayConfig {
        expected_mode: Some(ExpectedMode {
            width: 1280,
            height: 1024,
            refresh_hz: Some(85.0),
        }),
        ..config(&display)
    };
    let err = X11Display::open(cfg, Arc::new(VirtualClock::new()))
        .err()
        .expect("a wrong mode is an error");
    let msg = err.to_string();
    assert!(matches!(err, DisplayError::WrongMode { .. }), "{msg}");
    assert!(
        msg.contains("1024x768") && msg.contains("1280x1024 @ 85.00 Hz"),
        "{msg}"
    );
    // The right size opens.
    let cfg = X11DisplayConfig {
        expected_mode: Some(ExpectedMode {
            width: W,
            height: H,
            refresh_hz: None,
        }),
        ..config(&display)
    };
    let _lock = screen_lock();
    assert!(X11Display::open(cfg, Arc::new(VirtualClock::new())).is_ok());
}

#[test]
fn wrong_picture_size_is_an_error_not_a_scaled_picture() {
    let display = display_name();
    let _lock = screen_lock();
    let mut window = X11Display::open(config(&display), Arc::new(VirtualClock::new())).unwrap();
    let err = window.show(&Picture::black(800, 600)).unwrap_err();
    assert!(matches!(err, DisplayError::WrongSize { .. }), "{err}");
    assert!(err.to_string().contains("800x600") && err.to_string().contains("1024x768"));
}

#[test]
fn on_screen_times_count_settle_and_black_frames_on_the_clock() {
    let display = display_name();
    let _lock = screen_lock();
    let clock = VirtualClock::new();
    clock.set(Duration::from_secs(100));
    let cfg = X11DisplayConfig {
        settle_frames: 3,
        black_between_frames: 2,
        fallback_refresh_hz: 85.0,
        ..config(&display)
    };
    let mut window = X11Display::open(cfg, Arc::new(clock.clone())).unwrap();
    let hz = window.info().refresh_hz;
    assert!(hz > 0.0);
    let frame = Duration::from_secs_f64(1.0 / hz);
    let picture = tiled(Pattern::Solid);
    let before = clock.now();
    let on = window.show(&picture).unwrap();
    // Black first (two frames), then the picture, then three settle frames.
    assert_eq!(on.flipped_at, before + frame * 2);
    assert_eq!(on.steady_at, on.flipped_at + frame * 3);
    assert_eq!(clock.now(), on.steady_at);
    let p = window.last_presentation().unwrap();
    if window.uses_present() {
        assert!(matches!(p.method, PresentMethod::Present { ust_us, .. } if ust_us > 0));
    }
    assert!(p.latency < Duration::from_secs(2));
    eprintln!("presentation: {p:?}");
}

#[test]
fn the_cursor_over_the_window_is_invisible() {
    let display = display_name();
    let _lock = screen_lock();
    let mut window = X11Display::open(config(&display), Arc::new(VirtualClock::new())).unwrap();
    window.show(&tiled(Pattern::Solid)).unwrap();
    let (conn, _) = x11rb::connect(Some(&display)).unwrap();
    conn.xfixes_query_version(4, 0).unwrap().reply().unwrap();
    let image = conn.xfixes_get_cursor_image().unwrap().reply().unwrap();
    assert!(!image.cursor_image.is_empty());
    assert!(
        image.cursor_image.iter().all(|argb| argb >> 24 == 0),
        "the cursor has visible pixels"
    );
}
