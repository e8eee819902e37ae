//! Times the pattern window on an X server: show latency with Present and
//! with round-trip sync, and framebuffer read-back, at 1024x768.
//!
//! `cargo bench -p display-x11 --bench window` (starts its own Xvfb when
//! `$DISPLAY` has no 1024x768 output).

use devices::{Display, ScreenSource, SystemClock};
use display_x11::{
    pattern_picture, test_display, CalibrationLut, OutputSelector, SyncMethod, X11Display,
    X11DisplayConfig, XScreen,
};
use hemi::{PatchGrid, Pattern, Side};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

fn main() {
    let display = test_display(1024, 768).expect("an X server");
    let grid = PatchGrid::default();
    let lut = CalibrationLut::identity();
    let pictures: Vec<_> = (0..grid.n_patches())
        .map(|i| {
            pattern_picture(
                1024,
                768,
                grid.patch_rect(i, 1024, 768),
                Pattern::Gradient { angle_deg: 45 },
                &lut,
            )
        })
        .collect();
    println!("| what (1024x768, display {display}) | median | n |");
    println!("|---|---|---|");
    for sync in [SyncMethod::Present, SyncMethod::RoundTrip] {
        let cfg = X11DisplayConfig {
            display: Some(display.clone()),
            sync,
            settle_frames: 0,
            ..X11DisplayConfig::default()
        };
        let mut window = match X11Display::open(cfg, Arc::new(SystemClock::default())) {
            Ok(w) => w,
            Err(e) => {
                println!("| show, {sync:?} | unavailable: {e} | 0 |");
                continue;
            }
        };
        let times: Vec<Duration> = pictures
            .iter()
            .cycle()
            .take(48)
            .map(|p| {
                let t = Instant::now();
                window.show(p).expect("show");
                t.elapsed()
            })
            .collect();
        println!(
            "| show, {sync:?} sync | {:?} | {} |",
            median(times.clone()),
            times.len()
        );
    }
    let screen =
        XScreen::open(Some(&display), &OutputSelector::default(), Side::Back).expect("screen");
    let times: Vec<Duration> = (0..48)
        .map(|_| {
            let t = Instant::now();
            screen.current().expect("read back");
            t.elapsed()
        })
        .collect();
    println!(
        "| read back, screen unchanged (GetImage + compare) | {:?} | {} |",
        median(times.clone()),
        times.len()
    );
}
