//! The camera trait: a tethered DSLR seen as settings, captures and health.

use hemi::ShutterSpeed;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// What the shutter, sensor and lens are set to for one photograph.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExposureSettings {
    /// Shutter speed from the camera's 1/3-stop set.
    pub shutter: ShutterSpeed,
    /// ISO sensitivity (100, 200, ...).
    pub iso: u32,
    /// Aperture f-number (8.0 for f/8).
    pub aperture: f32,
}

/// What a capture writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ImageFormat {
    /// 8-bit JPEG with EXIF.
    Jpeg,
    /// Linear raw.
    Raw,
    /// Both, two files per shot.
    RawPlusJpeg,
}

/// One file written by a capture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CapturedFile {
    /// Where it was written (inside the destination directory).
    pub path: PathBuf,
    /// Whether this file is the JPEG or the raw of the shot.
    pub format: ImageFormat,
}

/// Battery, card and shots left; `None` where the camera does not say.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraHealth {
    /// Battery level in percent.
    pub battery_percent: Option<u8>,
    /// Free bytes on the capture target.
    pub free_bytes: Option<u64>,
    /// Shots the camera says still fit.
    pub available_shots: Option<u32>,
}

/// Something the camera reported on its own.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum CameraEvent {
    /// A new file appeared on the camera.
    ObjectAdded {
        /// The camera's name for it (folder/file).
        name: String,
    },
    /// A capture finished.
    CaptureComplete,
    /// A setting changed.
    PropertyChanged {
        /// The setting's name.
        name: String,
    },
    /// Anything else, as the backend describes it.
    Other(String),
}

/// Identity of an open camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Model name as the camera reports it.
    pub model: String,
    /// Port or address (`usb:001,007`, `ptpip:127.0.0.1:15740`, `sim`).
    pub port: String,
}

/// Kinds of camera failure, which decide the recovery step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CameraErrorKind {
    /// The camera is busy (PTP Device Busy): retry after a pause.
    Busy,
    /// A transfer failed: drain events and retry.
    Io,
    /// A call did not return in time: the camera process must be restarted.
    Timeout,
    /// The camera vanished from the bus: wait for it, reopen.
    Disconnected,
    /// The card is full: stop in a resumable state.
    CardFull,
    /// The camera returned a file that is not the one just taken.
    WrongFile,
    /// The process driving the camera died.
    Crashed,
    /// The camera does not support what was asked.
    Unsupported,
    /// The camera refused a setting or answered something unexpected.
    Protocol,
    /// The camera is set up so that it cannot deliver what the run asks
    /// (its capture target is not the card, or its image format is not the
    /// configured one): trying again cannot help, the camera's settings or
    /// the configuration must change.
    Misconfigured,
    /// The body is on autofocus and found no focus (it refuses the release:
    /// a dark pattern is a low-contrast scene); the lens must go to manual
    /// focus, or the scene must give the autofocus something to see.
    FocusNotFound,
}

/// A setting the camera was found to have changed on its own after a
/// photograph (read back after every one), and set back before the next.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SettingCorrection {
    /// The setting as the backend names it (`iso`, `capturetarget`, `drivemode`).
    pub setting: String,
    /// What the camera had.
    pub found: String,
    /// What it was set back to.
    pub restored: String,
}

impl std::fmt::Display for SettingCorrection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} had drifted to {}; set back to {}",
            self.setting, self.found, self.restored
        )
    }
}

/// A camera call, as far as its deadline is concerned.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CameraOp {
    /// Opening the camera (the backend's factory).
    Open,
    /// [`Camera::set_exposure`].
    SetExposure,
    /// [`Camera::capture`] at the settings last applied.
    Capture,
    /// [`Camera::health`].
    Health,
    /// [`Camera::drain_events`].
    DrainEvents,
    /// [`Camera::reopen`].
    Reopen,
    /// [`Camera::keep_awake`].
    KeepAwake,
    /// [`Camera::usb_reset`].
    UsbReset,
}

impl CameraOp {
    /// The name used in errors and logs (`capture`, `set exposure`, ...).
    pub fn name(self) -> &'static str {
        match self {
            CameraOp::Open => "open",
            CameraOp::SetExposure => "set exposure",
            CameraOp::Capture => "capture",
            CameraOp::Health => "health",
            CameraOp::DrainEvents => "drain events",
            CameraOp::Reopen => "reopen",
            CameraOp::KeepAwake => "keep awake",
            CameraOp::UsbReset => "usb reset",
        }
    }
}

/// Stops a camera's blocking call from another thread: whoever gives up
/// waiting for a call (after its deadline) interrupts it, so that the call
/// returns and the camera lets go of the body before another session opens.
/// After an interrupt the camera only fails; it is to be dropped.
#[derive(Clone)]
pub struct Interrupter(Arc<dyn Fn() + Send + Sync>);

impl Interrupter {
    /// An interrupter that runs `f` (kill a child process, set a flag).
    pub fn new(f: impl Fn() + Send + Sync + 'static) -> Interrupter {
        Interrupter(Arc::new(f))
    }

    /// Interrupts the camera; harmless when repeated.
    pub fn interrupt(&self) {
        (self.0)()
    }
}

impl std::fmt::Debug for Interrupter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Interrupter")
    }
}

/// A camera failure: its kind, what was being done, and details.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("camera {operation}: {kind:?}: {detail}")]
pub struct CameraError {
    /// What kind of failure.
    pub kind: CameraErrorKind,
    /// The operation that failed (`capture`, `set shutterspeed`, ...).
    pub operation: String,
    /// Backend details for the operator.
    pub detail: String,
}

impl CameraError {
    /// Builds an error.
    pub fn new(
        kind: CameraErrorKind,
        operation: impl Into<String>,
        detail: impl Into<String>,
    ) -> CameraError {
        CameraError {
            kind,
            operation: operation.into(),
            detail: detail.into(),
        }
    }
}

/// A tethered camera.
///
/// Calls may block (a real DSLR takes seconds per shot); the engine applies
/// timeouts around them and runs real backends where a hung call can be killed.
pub trait Camera: Send {
    /// Model and port.
    fn info(&self) -> CameraInfo;
    /// Applies shutter, ISO and aperture.
    fn set_exposure(&mut self, settings: &ExposureSettings) -> Result<(), CameraError>;
    /// Takes one photograph with the current settings and writes its file(s)
    /// into `dest_dir` with names starting `stem`.
    fn capture(&mut self, dest_dir: &Path, stem: &str) -> Result<Vec<CapturedFile>, CameraError>;
    /// Battery, free space, shots left.
    fn health(&mut self) -> Result<CameraHealth, CameraError>;
    /// Events the camera queued since the last call.
    fn drain_events(&mut self) -> Result<Vec<CameraEvent>, CameraError> {
        Ok(Vec::new())
    }
    /// Closes and opens the camera again (after a disconnect or a hang).
    fn reopen(&mut self) -> Result<(), CameraError>;
    /// Keeps the camera from powering itself off during a long pause.
    fn keep_awake(&mut self) -> Result<(), CameraError> {
        Ok(())
    }
    /// The settings found drifted and set back since the last call (read
    /// back after every photograph), for the journal; none by default.
    fn take_corrections(&mut self) -> Vec<SettingCorrection> {
        Vec::new()
    }
    /// Resets the camera's USB device, if the backend can.
    fn usb_reset(&mut self) -> Result<(), CameraError> {
        Err(CameraError::new(
            CameraErrorKind::Unsupported,
            "usb reset",
            "this backend has no USB device",
        ))
    }
    /// Expected duration of one capture at `settings` beyond the shutter
    /// time (mirror, processing, download), if the backend knows it.
    fn overhead_hint(&self, _settings: &ExposureSettings) -> Option<Duration> {
        None
    }
    /// The longest the backend itself may spend on `op` (at the settings
    /// last applied), all its own retries and reopens included, if it
    /// bounds its calls. A caller's deadline must exceed it, or the caller
    /// gives up on a call the backend is still recovering.
    fn call_budget(&self, _op: CameraOp) -> Option<Duration> {
        None
    }
    /// A handle that makes a blocking call of this camera return from
    /// another thread, if the backend has one.
    fn interrupter(&self) -> Option<Interrupter> {
        None
    }
}
