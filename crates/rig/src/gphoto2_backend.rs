//! The `gphoto2` camera backend: a tethered camera through libgphoto2
//! (`camera_gphoto2::Gphoto2Camera`), run in a supervised camera host
//! process.
//!
//! Configuration: in `[camera]`, `backend = "gphoto2"`, `port`
//! (`usb:BUS,ADDR` or `ptpip:HOST:PORT[:EVENTPORT]`), `format` and
//! `call_timeout_s`; in the backend's own table `[camera.gphoto2]`,
//! `model` (as libgphoto2 names it), `open_timeout_s`, `capture_timeout_s`,
//! `complete_grace_s`, `home` (HOME of the host, where libgphoto2 keeps its
//! settings; `rig capture` puts it inside the session directory),
//! `autofocus`, `allow_ram_target`, `stop_holders`, `serial`,
//! `host_rss_limit_mb` (see `docs/camera.md`, "Field failures"). The host
//! is the `gphoto2-camera-host`
//! binary next to the running program, or else the `rig` binary itself in
//! its `camera-host` mode.
//!
//! Deadlines nest by construction: the camera declares its whole budget
//! for each call (`Gphoto2Config::call_budget`: every busy retry and
//! reopening of its own), and the engine's supervisor waits at least that
//! long plus a margin ([`crate::supervise::call_deadline`]), whatever
//! `call_timeout_s` says.

use crate::build_context::{BackendError, BuildContext, CameraFactory};
use crate::config::{AutofocusMode, RigConfig};
use camera_gphoto2::{AutofocusPolicy, Gphoto2Camera, Gphoto2Config, HostCommand};
use devices::Camera;
use std::sync::Arc;
use std::time::Duration;

/// Subcommand of the `rig` binary that serves as camera host.
pub const CAMERA_HOST_MODE: &str = "camera-host";

/// A `[camera]` or `[camera.gphoto2]` setting the gphoto2 backend cannot
/// use.
#[derive(Debug, thiserror::Error)]
pub enum Gphoto2ConfigError {
    /// A setting the backend needs is not given.
    #[error("{field}: required by the gphoto2 backend ({example})")]
    Missing {
        /// The setting, dotted (`camera.gphoto2.model`).
        field: &'static str,
        /// What a value looks like.
        example: &'static str,
    },
    /// The port names no bus libgphoto2 can reach.
    #[error("camera.port: `{0}` is neither `usb:BUS,ADDR` nor `ptpip:HOST:PORT[:EVENTPORT]`")]
    Port(String),
    /// `host = []`.
    #[error("camera.gphoto2.host: empty (give the program, then its arguments)")]
    EmptyHost,
    /// A time that is not a positive number of seconds.
    #[error("{field}: {value} is not a positive number of seconds")]
    Seconds {
        /// The setting, dotted.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// No camera host program could be found.
    #[error("camera host: {0}")]
    Host(#[from] devices::CameraError),
}

fn seconds(
    field: &'static str,
    v: Option<f64>,
    default: f64,
) -> Result<Duration, Gphoto2ConfigError> {
    let s = v.unwrap_or(default);
    if s.is_finite() && s > 0.0 {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(Gphoto2ConfigError::Seconds { field, value: s })
    }
}

/// The backend's settings from the configuration.
pub fn gphoto2_config(cfg: &RigConfig) -> Result<Gphoto2Config, Gphoto2ConfigError> {
    let c = &cfg.camera;
    let g = &c.gphoto2;
    let model = g.model.as_deref().ok_or(Gphoto2ConfigError::Missing {
        field: "camera.gphoto2.model",
        example: "e.g. \"Canon EOS 5D Mark II\"",
    })?;
    let port = c.port.as_deref().ok_or(Gphoto2ConfigError::Missing {
        field: "camera.port",
        example: "`usb:BUS,ADDR` or `ptpip:HOST:PORT`",
    })?;
    if !(port.starts_with("usb:") || port.starts_with("ptpip:")) {
        return Err(Gphoto2ConfigError::Port(port.to_string()));
    }
    let host = match &g.host {
        Some(cmd) => {
            let (program, args) = cmd.split_first().ok_or(Gphoto2ConfigError::EmptyHost)?;
            HostCommand {
                program: program.into(),
                args: args.to_vec(),
            }
        }
        None => default_host()?,
    };
    // Everything the configuration leaves out is the backend's default.
    let d = Gphoto2Config::with_host(model, port, host);
    Ok(Gphoto2Config {
        home: g.home.clone(),
        open_timeout: seconds(
            "camera.gphoto2.open_timeout_s",
            g.open_timeout_s,
            d.open_timeout.as_secs_f64(),
        )?,
        call_timeout: seconds(
            "camera.call_timeout_s",
            Some(c.call_timeout_s),
            d.call_timeout.as_secs_f64(),
        )?,
        capture_timeout: seconds(
            "camera.gphoto2.capture_timeout_s",
            g.capture_timeout_s,
            d.capture_timeout.as_secs_f64(),
        )?,
        complete_grace: seconds(
            "camera.gphoto2.complete_grace_s",
            g.complete_grace_s,
            d.complete_grace.as_secs_f64(),
        )?,
        format: c.format,
        autofocus: match g.autofocus {
            AutofocusMode::SwitchToManual => AutofocusPolicy::SwitchToManual,
            AutofocusMode::Refuse => AutofocusPolicy::Refuse,
            AutofocusMode::Allow => AutofocusPolicy::Allow,
        },
        allow_ram_target: g.allow_ram_target,
        stop_holders: g.stop_holders,
        serial: g.serial.clone(),
        host_rss_limit: g
            .host_rss_limit_mb
            .map(|mb| (mb * (1u64 << 20) as f64) as u64),
        ..d
    })
}

fn default_host() -> Result<HostCommand, Gphoto2ConfigError> {
    match HostCommand::sibling() {
        Ok(h) => Ok(h),
        // The rig binary serves as its own host.
        Err(_) if is_rig_binary() => Ok(HostCommand::this_exe(CAMERA_HOST_MODE)?),
        Err(e) => Err(e.into()),
    }
}

fn is_rig_binary() -> bool {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.file_stem().map(|s| s == "rig"))
        .unwrap_or(false)
}

/// Constructor registered as camera backend `gphoto2`. Every camera the
/// factory opens shares one record of the card (files there when the run
/// began, files kept on purpose), so a worker opened after another stopped
/// deletes only what the run left.
pub fn gphoto2_camera(
    cfg: &RigConfig,
    _ctx: &mut BuildContext,
) -> Result<CameraFactory, BackendError> {
    let g = gphoto2_config(cfg).map_err(|e| BackendError {
        device: "camera",
        backend: "gphoto2".into(),
        reason: e.to_string(),
    })?;
    if let Some(home) = &g.home {
        std::fs::create_dir_all(home).map_err(|e| BackendError {
            device: "camera",
            backend: "gphoto2".into(),
            reason: format!("camera.gphoto2.home: {}: {e}", home.display()),
        })?;
    }
    Ok(Arc::new(move || {
        Gphoto2Camera::open(g.clone()).map(|c| Box::new(c) as Box<dyn Camera>)
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(camera: &str) -> RigConfig {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/rig.sim.toml"
        ))
        .unwrap();
        // Read, not checked: its `lab` model is refused by a build without
        // the virtual lab, and these tests replace its camera anyway.
        let mut cfg: RigConfig = toml::from_str(&text).unwrap();
        let c: crate::config::CameraConfig = toml::from_str(camera).unwrap();
        cfg.camera = c;
        cfg
    }

    /// The engine's deadline for each call exceeds the backend's whole
    /// budget for it, for the defaults and for configured timeouts.
    #[test]
    fn engine_deadlines_exceed_the_backends_whole_retry_budget() {
        use crate::supervise::{call_deadline, NEST_MARGIN};
        use devices::CameraOp;
        let base = "backend = \"gphoto2\"\nport = \"usb:001,002\"";
        let table = "[gphoto2]\nmodel = \"PTP/IP Camera\"\nhost = [\"h\"]";
        for (camera, gphoto2) in [
            ("", ""),
            (
                "\ncall_timeout_s = 1.0",
                "\nopen_timeout_s = 60.0\ncapture_timeout_s = 5.0",
            ),
            (
                "\ncall_timeout_s = 120.0",
                "\ncapture_timeout_s = 1.0\ncomplete_grace_s = 0.5",
            ),
        ] {
            let extra = format!("{camera}{gphoto2}");
            let rig = cfg(&format!("{base}{camera}\n{table}{gphoto2}"));
            let g = gphoto2_config(&rig).unwrap();
            let timeout = Duration::from_secs_f64(rig.camera.call_timeout_s);
            for (op, expected) in [
                (CameraOp::Capture, Duration::from_secs(32)),
                (CameraOp::Capture, Duration::from_millis(100)),
                (CameraOp::SetExposure, Duration::from_secs(2)),
                (CameraOp::Health, Duration::from_secs(1)),
                (CameraOp::DrainEvents, Duration::from_secs(1)),
                (CameraOp::UsbReset, Duration::from_secs(5)),
            ] {
                // The engine's expected duration includes the shutter time.
                let budget = g.call_budget(op, expected);
                let deadline = call_deadline(expected, timeout, Some(budget));
                assert!(
                    deadline >= budget + NEST_MARGIN,
                    "{extra:?} {op:?}: engine {deadline:?}, backend {budget:?}"
                );
            }
        }
        // The figures the documentation gives: with the rig's defaults
        // (`call_timeout_s` 30 serves the backend's short calls too) a
        // 1/10 s capture may take the backend 9 x 30.1 + 7.75 (busy
        // pauses 0.25 .. 2 s) + 2 x (30 + 2 x 30 + 0.5) = 459.65 s; the
        // engine waits 464.65 s.
        let g = gphoto2_config(&cfg(&format!("{base}\n{table}"))).unwrap();
        let b = g.call_budget(CameraOp::Capture, Duration::from_millis(100));
        assert_eq!(b, Duration::from_millis(459_650));
        assert_eq!(
            call_deadline(
                Duration::from_millis(1_900),
                Duration::from_secs(30),
                Some(b)
            ),
            Duration::from_millis(464_650)
        );
        assert_eq!(g.complete_grace, Duration::from_secs(2));
    }

    #[test]
    fn settings_come_from_the_configuration_and_bad_ones_are_named() {
        let g = gphoto2_config(&cfg(
            "backend = \"gphoto2\"\nport = \"ptpip:127.0.0.1:15740:15741\"\n[gphoto2]\nmodel = \"PTP/IP Camera\"\n\
             open_timeout_s = 5.0\nhost = [\"/usr/bin/host\", \"camera-host\"]\nhome = \"/tmp/h\"",
        ))
        .unwrap();
        assert_eq!(g.model, "PTP/IP Camera");
        assert_eq!(g.port, "ptpip:127.0.0.1:15740:15741");
        assert_eq!(g.open_timeout, Duration::from_secs(5));
        assert_eq!(g.host.args, vec!["camera-host".to_string()]);
        assert_eq!(g.home.as_deref(), Some(std::path::Path::new("/tmp/h")));
        let e = gphoto2_config(&cfg("backend = \"gphoto2\"\nport = \"usb:001,002\""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("camera.gphoto2.model"), "{e}");
        let e = gphoto2_config(&cfg(
            "backend = \"gphoto2\"\nport = \"serial:/dev/ttyS0\"\n[gphoto2]\nmodel = \"x\"\nhost = [\"h\"]",
        ))
        .unwrap_err()
        .to_string();
        assert!(e.contains("camera.port"), "{e}");
        let e = gphoto2_config(&cfg(
            "backend = \"gphoto2\"\nport = \"usb:1,2\"\n[gphoto2]\nmodel = \"x\"\nhost = [\"h\"]\ncapture_timeout_s = -1.0",
        ))
        .unwrap_err()
        .to_string();
        assert!(e.contains("camera.gphoto2.capture_timeout_s"), "{e}");
    }
}
