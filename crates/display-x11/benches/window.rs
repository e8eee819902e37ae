//! Times the pattern window on an X server: show latency with Present and
//! with round-trip sync, and framebuffer read-back, at 1024x768.
//!
//! `cargo bench -p display-x11 --bench window` (starts its own Xvfb when
//! `$DISPLAY` has no 1024x768 output).

use calibration::{Calibration, N_LEVELS};
use devices::{Display, ScreenSource, SystemClock};
use display_x11::{
    test_display, OutputSelector, SyncMethod, X11Display, X11DisplayConfig, XScreen,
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
    // The rig's pattern pictures, through a 2.2 power-law calibration.
    let calibration = Calibration {
        side: Side::Back,
        response: (0..N_LEVELS)
            .map(|l| [(l as f64 / 255.0).powf(2.2); 3])
            .collect(),
        white: [1.0; 3],
        places: 1,
    };
    let pictures: Vec<_> = (0..grid.n_patches())
        .map(|i| {
            calibration.pattern_picture(
                &grid,
                i,
                Pattern::Gradient { angle_deg: 45 },
                (1024, 768),
                true,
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
