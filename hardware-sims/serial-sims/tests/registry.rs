//! The `x11` display and the photodiode as the rig's registry builds them
//! from a configuration: `[display] backend = "x11"` opens the pattern
//! window on the named server and output; `[photodiode] port = ...` wraps
//! it so that `show` returns once the photodiode confirms the new picture
//! (the settle time where it cannot tell); without one the display's settle
//! frames alone count. Cheap: the `toy` photo model, a 64x48 server.

use devices::{Clock, Picture, VirtualClock};
use display_x11::xvfb::screen_lock;
use display_x11::{test_display, OutputSelector, XScreen};
use hemi::Side;
use rig::backends::{build_with_clock, BuildContext};
use rig::RigConfig;
use serial_sims::{spawn_photodiode, PhotodiodeSimConfig, SimHandle};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;
use vlab::{Crt, CrtParams};

const W: u32 = 64;
const H: u32 = 48;

fn text(display: &str, extra: &str) -> String {
    format!(
        r#"
[geometry]
camera = [48, 36]
monitor = [{W}, {H}]
grid = [2, 2]
[capture]
sides = ["back"]
pattern_set = "report9"
bracket = ["0.5", "2"]
[camera]
backend = "sim"
[display]
backend = "x11"
x_display = "{display}"
output = "screen"
refresh_hz = 85.0
settle_frames = 3
[sim]
model = "toy"
{extra}
"#
    )
}

fn load(text: &str) -> RigConfig {
    RigConfig::from_toml_str(text, Path::new("registry.toml")).unwrap()
}

fn diode(display: &str, clock: &VirtualClock, lag: Duration) -> SimHandle {
    let screen = XScreen::open(Some(display), &OutputSelector::default(), Side::Back).unwrap();
    spawn_photodiode(
        PhotodiodeSimConfig {
            region: hemi::PixelRect {
                x0: 0,
                y0: 0,
                x1: 8,
                y1: 8,
            },
            lag,
            ..PhotodiodeSimConfig::default()
        },
        Arc::new(screen),
        Arc::new(Crt::new(CrtParams::default()).unwrap()),
        Arc::new(clock.clone()),
        None,
    )
    .unwrap()
}

/// A picture whose top-left corner is `corner`, the rest mid grey.
fn picture(corner: u8) -> Picture {
    let mut p = Picture {
        width: W,
        height: H,
        data: vec![[128; 3]; (W * H) as usize],
    };
    for y in 0..8 {
        for x in 0..8 {
            p.data[(y * W + x) as usize] = [corner; 3];
        }
    }
    p
}

#[test]
fn with_a_photodiode_show_returns_once_the_new_pattern_is_confirmed() {
    let display = test_display(W, H).unwrap();
    let _lock = screen_lock();
    let clock = VirtualClock::new();
    let lag = Duration::from_millis(40);
    let sim = diode(&display, &clock, lag);
    let cfg = load(&text(
        &display,
        &format!(
            "[photodiode]\nport = \"{}\"\nregion = [0, 0, 8, 8]\ngamma = 2.4\nsettle_ms = 250\n",
            sim.path().display()
        ),
    ));
    let mut devices = build_with_clock(&cfg, clock.clone()).unwrap();
    let lag_reads = sim.commands_received();
    assert!(lag_reads > 0, "the lag was not measured at build");
    let measured = devices.display_lag.expect("a lag report");
    assert!(
        measured.lag + Duration::from_millis(5) >= lag
            && measured.lag <= lag + Duration::from_millis(5),
        "{measured:?}"
    );
    let frame = Duration::from_secs_f64(1.0 / 85.0);
    // The corner changes: confirmed by the photodiode, one lag after the
    // flip, later than the display's own settle frames.
    for corner in [0u8, 255, 60] {
        let on = devices.display.show(&picture(corner)).unwrap();
        assert!(
            // The simulator dates a change to its previous look at the
            // screen, up to a poll before the flip.
            on.steady_at + Duration::from_millis(5) >= on.flipped_at + lag
                && on.steady_at > on.flipped_at + frame * 3,
            "corner {corner}: {on:?}"
        );
        assert!(on.steady_at <= on.flipped_at + lag + Duration::from_millis(20));
    }
    // Two agreeing reads at least per confirmation.
    assert!(sim.commands_received() >= lag_reads + 3 * 2);
    // The corner stays: the photodiode cannot tell, so the settle time
    // passes after the display's steady time (3 frames).
    let reads = sim.commands_received();
    let mut other = picture(60);
    other.data[(40 * W + 40) as usize] = [255; 3];
    let on = devices.display.show(&other).unwrap();
    assert_eq!(
        on.steady_at,
        on.flipped_at + frame * 3 + Duration::from_millis(250)
    );
    assert_eq!(clock.now(), on.steady_at);
    assert_eq!(sim.commands_received(), reads, "no reads without a change");
}

#[test]
fn without_a_photodiode_the_settle_frames_alone_count() {
    let display = test_display(W, H).unwrap();
    let _lock = screen_lock();
    let clock = VirtualClock::new();
    let cfg = load(&text(&display, "").replace(
        "settle_frames = 3\n",
        "settle_frames = 5\nblack_between_frames = 2\n",
    ));
    let mut devices = build_with_clock(&cfg, clock.clone()).unwrap();
    assert!(devices.display_lag.is_none());
    let info = devices.display.info();
    assert_eq!(
        (info.width, info.height, info.output.as_str()),
        (W, H, "screen")
    );
    let frame = Duration::from_secs_f64(1.0 / 85.0);
    let before = clock.now();
    let on = devices.display.show(&picture(255)).unwrap();
    assert_eq!(on.flipped_at, before + frame * 2, "two black frames first");
    assert_eq!(on.steady_at, on.flipped_at + frame * 5);
    // The window really drew it: the camera's screen is the framebuffer.
    let screen = XScreen::open(Some(&display), &OutputSelector::default(), Side::Back).unwrap();
    assert_eq!(screen.grab().unwrap(), picture(255));
}

#[test]
fn a_missing_photodiode_output_or_mode_is_a_clear_error() {
    let display = test_display(W, H).unwrap();
    let _lock = screen_lock();
    let err = |cfg: &RigConfig| match build_with_clock(cfg, VirtualClock::new()) {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    };
    let e = err(&load(&text(
        &display,
        "[photodiode]\nport = \"/dev/no-such-photodiode\"\n",
    )));
    assert!(
        e.contains("photodiode.port") && e.contains("/dev/no-such-photodiode"),
        "{e}"
    );
    let e = err(&load(
        &text(&display, "").replace("\"screen\"", "\"DVI-9\""),
    ));
    assert!(e.contains("DVI-9") && e.contains("not found"), "{e}");
    // The window checks the output's mode against the configured monitor.
    let big = test_display(1024, 768).unwrap();
    let cfg = load(&text(&big, ""));
    let mut ctx = BuildContext {
        clock: Arc::new(VirtualClock::new()),
        virtual_clock: None,
        sim: None,
    };
    let e = match rig::x11_backend::x11_display(&cfg, &mut ctx) {
        Ok(_) => panic!("a 1024x768 output is not the 64x48 monitor"),
        Err(e) => e.to_string(),
    };
    assert!(
        e.contains("1024x768") && e.contains("64x48 @ 85.00 Hz"),
        "{e}"
    );
    // The simulated camera cannot watch a screen of another size.
    let e = err(&cfg);
    assert!(
        e.contains("1024x768") && e.contains("monitor's resolution"),
        "{e}"
    );
}
