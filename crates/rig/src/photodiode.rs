//! The photodiode of `[photodiode]`: every display the registry builds is
//! wrapped so that a pattern counts as on screen only once the photodiode
//! confirms it.
//!
//! [`confirm_display`] opens the serial photodiode (`aux_serial`), measures
//! the display's lag once (black and white pictures in turn; the result is
//! logged and returned), and wraps the display in
//! [`aux_serial::ConfirmedDisplay`]: `show` returns once the box reads the
//! level the new picture should give in its corner. Where the corner does
//! not change between two pictures the photodiode cannot tell, and the
//! wrapper waits `photodiode.settle_ms` after the display's own steady time
//! instead. Without `[photodiode]` the display is returned as it is, and
//! its settle frames alone say when a picture is steady.

use crate::build_context::BackendError;
use crate::config::{PhotodiodeConfig, RigConfig};
use aux_serial::{
    ConfirmedDisplay, LagReport, PatternWaiter, PortSettings, SensorRegion, SerialPhotodiode,
    WaitConfig,
};
use devices::{Clock, Display, DisplayError, DisplayInfo, OnScreen, Picture};
use hemi::PixelRect;
use std::sync::Arc;
use std::time::Duration;

fn error(reason: impl Into<String>) -> BackendError {
    BackendError {
        device: "photodiode",
        backend: "serial".into(),
        reason: reason.into(),
    }
}

/// A boxed display as a concrete one, for the generic wrapper.
struct Boxed(Box<dyn Display>);

impl Display for Boxed {
    fn info(&self) -> DisplayInfo {
        self.0.info()
    }

    fn show(&mut self, picture: &Picture) -> Result<OnScreen, DisplayError> {
        self.0.show(picture)
    }
}

/// The port settings of `[photodiode]`.
pub fn port_settings(p: &PhotodiodeConfig) -> PortSettings {
    PortSettings {
        baud: p.baud,
        timeout: Duration::from_millis(p.answer_timeout_ms),
        ..PortSettings::new(p.port.clone())
    }
}

/// The waiter's patience from `[photodiode]`.
pub fn wait_config(p: &PhotodiodeConfig) -> WaitConfig {
    WaitConfig {
        poll_interval: Duration::from_secs_f64(p.poll_ms / 1000.0),
        timeout: Duration::from_secs_f64(p.confirm_timeout_s),
        settle: Duration::from_secs_f64(p.settle_ms / 1000.0),
        lag_trials: p.lag_trials,
        ..WaitConfig::default()
    }
}

/// Wraps `display` with the configured photodiode, after measuring the
/// display's lag once; without `[photodiode]` returns it unchanged (and no
/// lag). Errors name the port: a missing device, another device on the
/// port, a box that sees no change from black to white.
pub fn confirm_display(
    cfg: &RigConfig,
    display: Box<dyn Display>,
    clock: Arc<dyn Clock>,
) -> Result<(Box<dyn Display>, Option<LagReport>), BackendError> {
    let Some(p) = &cfg.photodiode else {
        return Ok((display, None));
    };
    let info = display.info();
    let [x0, y0, x1, y1] = p.region;
    if x1 > info.width || y1 > info.height {
        return Err(error(format!(
            "photodiode.region [{x0}, {y0}, {x1}, {y1}] reaches past the {}x{} output `{}`",
            info.width, info.height, info.output
        )));
    }
    let diode = SerialPhotodiode::open(port_settings(p))
        .map_err(|e| error(format!("photodiode.port `{}`: {e}", p.port)))?;
    let serial = diode.serial().to_string();
    let waiter = PatternWaiter::new(
        Some(Box::new(diode)),
        clock,
        SensorRegion::with_gamma(PixelRect { x0, y0, x1, y1 }, p.gamma),
        wait_config(p),
    );
    let mut confirmed = ConfirmedDisplay::new(Boxed(display), waiter);
    let lag = confirmed.measure_lag().map_err(|e| {
        error(format!(
            "photodiode.port `{}`: measuring the lag: {e}",
            p.port
        ))
    })?;
    if let Some(l) = &lag {
        tracing::info!(
            port = %p.port,
            %serial,
            output = %info.output,
            lag_ms = l.lag.as_secs_f64() * 1e3,
            min_ms = l.min.as_secs_f64() * 1e3,
            max_ms = l.max.as_secs_f64() * 1e3,
            dark = l.dark,
            bright = l.bright,
            "display lag measured by the photodiode; every pattern waits for its confirmation"
        );
    }
    Ok((Box::new(confirmed), lag))
}
