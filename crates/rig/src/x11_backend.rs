//! The `x11` display backend: the pattern window of `display_x11` on an X
//! server's output, built from `[display]`.
//!
//! The window must cover an output whose mode is the configured monitor's
//! (the first capture side's resolution at `display.refresh_hz`): a
//! different mode is an error at open, never a scaled picture. The rig
//! draws every pattern through its own calibration, so the window's table
//! stays at identity. With the simulated camera, [`x_screen_source`] gives
//! the camera the X framebuffer read back at the monitor's resolution, so
//! a full-stack simulation photographs what the window really drew.

use crate::build_context::{BackendError, BuildContext};
use crate::config::RigConfig;
use devices::sim::MonitorPlacement;
use devices::{Display, ScreenSource, ScreenState};
use display_x11::{
    CalibrationLut, ExpectedMode, OutputSelector, SyncMethod, WindowMode, X11Display,
    X11DisplayConfig, XScreen,
};
use std::sync::Arc;

fn error(reason: impl Into<String>) -> BackendError {
    BackendError {
        device: "display",
        backend: "x11".into(),
        reason: reason.into(),
    }
}

/// The monitor resolution the window must have: the first capture side's.
pub fn monitor_size(cfg: &RigConfig) -> Result<(u32, u32), BackendError> {
    let cube = cfg.hemicube().map_err(|e| error(e.to_string()))?;
    let side = cfg
        .capture
        .sides
        .first()
        .and_then(|s| cube.side(*s))
        .or(cube.sides.first())
        .ok_or_else(|| error("the geometry has no monitor"))?;
    Ok((side.monitor.px_w, side.monitor.px_h))
}

/// The output named by `display.output` (digits: an index; default `0`).
pub fn output_selector(cfg: &RigConfig) -> OutputSelector {
    match &cfg.display.output {
        Some(name) => name.parse().unwrap_or_default(),
        None => OutputSelector::default(),
    }
}

/// The window's configuration from `[display]`.
pub fn window_config(cfg: &RigConfig) -> Result<X11DisplayConfig, BackendError> {
    let d = &cfg.display;
    let (width, height) = monitor_size(cfg)?;
    let sync = match d.sync.as_str() {
        "auto" => SyncMethod::Auto,
        "present" => SyncMethod::Present,
        "round-trip" => SyncMethod::RoundTrip,
        other => return Err(error(format!("display.sync: unknown `{other}`"))),
    };
    let window_mode = match d.window.as_str() {
        "override-redirect" => WindowMode::OverrideRedirect,
        "fullscreen" => WindowMode::ManagedFullscreen,
        other => return Err(error(format!("display.window: unknown `{other}`"))),
    };
    Ok(X11DisplayConfig {
        display: d.x_display.clone(),
        output: output_selector(cfg),
        expected_mode: Some(ExpectedMode {
            width,
            height,
            refresh_hz: Some(d.refresh_hz),
        }),
        settle_frames: d.settle_frames,
        black_between_frames: d.black_between_frames,
        lut: CalibrationLut::identity(),
        sync,
        window_mode,
        // Xvfb reports no refresh rate; the configured one times the frames.
        fallback_refresh_hz: d.refresh_hz,
        ..X11DisplayConfig::default()
    })
}

/// Opens the pattern window (the `x11` entry of the display registry).
pub fn x11_display(
    cfg: &RigConfig,
    ctx: &mut BuildContext,
) -> Result<Box<dyn Display>, BackendError> {
    let window = X11Display::open(window_config(cfg)?, ctx.clock.clone())
        .map_err(|e| error(e.to_string()))?;
    Ok(Box::new(window))
}

/// The X framebuffer under the window, read back for the simulated camera;
/// the side comes from where the simulated operator put the monitor.
struct PlacedScreen {
    screen: XScreen,
    placement: MonitorPlacement,
}

impl ScreenSource for PlacedScreen {
    fn current(&self) -> Option<ScreenState> {
        self.screen.set_side(self.placement.side());
        self.screen.current()
    }
}

/// The configured output's framebuffer as the simulated camera's screen.
/// Its size must be the monitor's: the camera's light transport is
/// precomputed per monitor pixel, so a server of another size is an error
/// (start one at the monitor's resolution, `Xvfb -screen 0 64x48x24`).
pub fn x_screen_source(
    cfg: &RigConfig,
    placement: MonitorPlacement,
) -> Result<Arc<dyn ScreenSource>, BackendError> {
    let (width, height) = monitor_size(cfg)?;
    let screen = XScreen::open(
        cfg.display.x_display.as_deref(),
        &output_selector(cfg),
        placement.side(),
    )
    .map_err(|e| {
        error(format!(
            "reading the screen back for the simulated camera: {e}"
        ))
    })?;
    let o = screen.output();
    if (o.width, o.height) != (width, height) {
        return Err(error(format!(
            "output `{}` is {}x{}, the configured monitor {width}x{height}: the simulated \
             camera sees the screen at the monitor's resolution (run the X server at \
             {width}x{height})",
            o.name, o.width, o.height
        )));
    }
    Ok(Arc::new(PlacedScreen { screen, placement }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    const X11: &str = r#"
[geometry]
camera = [48, 36]
monitor = [64, 48]
grid = [2, 2]
[capture]
sides = ["left", "back"]
pattern_set = "report9"
bracket = ["1/8", "0.5", "2"]
[camera]
backend = "sim"
[display]
backend = "x11"
output = "DVI-0"
x_display = ":77"
settle_frames = 4
black_between_frames = 1
sync = "round-trip"
window = "fullscreen"
refresh_hz = 75.0
[sim]
model = "toy"
"#;

    #[test]
    fn the_window_follows_the_display_section() {
        let cfg = RigConfig::from_toml_str(X11, Path::new("x11.toml")).unwrap();
        let w = window_config(&cfg).unwrap();
        assert_eq!(w.display.as_deref(), Some(":77"));
        assert_eq!(w.output, OutputSelector::Name("DVI-0".into()));
        assert_eq!(
            w.expected_mode,
            Some(ExpectedMode {
                width: 64,
                height: 48,
                refresh_hz: Some(75.0)
            })
        );
        assert_eq!((w.settle_frames, w.black_between_frames), (4, 1));
        assert_eq!(w.sync, SyncMethod::RoundTrip);
        assert_eq!(w.window_mode, WindowMode::ManagedFullscreen);
        assert_eq!(w.fallback_refresh_hz, 75.0);
        let by_index =
            RigConfig::from_toml_str(&X11.replace("\"DVI-0\"", "\"1\""), Path::new("x.toml"))
                .unwrap();
        assert_eq!(output_selector(&by_index), OutputSelector::Index(1));
    }

    #[test]
    #[cfg_attr(not(feature = "sim"), ignore = "needs the virtual lab (feature `sim`)")]
    fn the_example_configuration_documents_the_display_keys() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/rig.example.toml"
        ));
        let cfg = RigConfig::load(path).unwrap();
        assert_eq!(cfg.display, crate::config::DisplayConfig::default());
        assert!(cfg.photodiode.is_none());
    }

    #[test]
    fn bad_window_settings_name_their_field() {
        for (from, to, field) in [
            ("\"round-trip\"", "\"vsync\"", "display.sync"),
            ("\"fullscreen\"", "\"borderless\"", "display.window"),
        ] {
            let e = RigConfig::from_toml_str(&X11.replace(from, to), Path::new("x.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(field) && e.contains("is not one of"), "{e}");
        }
        let e =
            RigConfig::from_toml_str(&X11.replace("\":77\"", "\":70000\""), Path::new("x.toml"))
                .unwrap_err()
                .to_string();
        assert!(
            e.contains("display.x_display") && e.contains(":70000"),
            "{e}"
        );
        // A server that is not there is an error naming it.
        let cfg =
            RigConfig::from_toml_str(&X11.replace("\":77\"", "\":599\""), Path::new("x.toml"))
                .unwrap();
        let e = match crate::backends::build(&cfg) {
            Ok(_) => panic!("no X server on :599"),
            Err(e) => e.to_string(),
        };
        assert!(e.contains("x11") && e.contains(":599"), "{e}");
    }
}
