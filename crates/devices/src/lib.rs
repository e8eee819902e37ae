//! Device traits of the rig and their simulated backends.
//!
//! - [`Camera`]: exposure settings, capture to files, health, events.
//! - [`Display`]: put an 8-bit [`Picture`] on an output and say when it is
//!   on screen.
//! - [`Clock`]: the time devices and the capture engine live on; the
//!   [`VirtualClock`] lets a ten-hour capture run in seconds.
//! - [`LightSensor`] and [`Photometer`]: serial auxiliaries.
//! - [`ScreenSource`]: where simulated cameras learn what the monitor shows.
//!
//! Real backends live in their own crates (`camera-gphoto2`, `display-x11`,
//! `aux-serial`) and implement these traits; the rig picks one per device
//! from configuration.
//!
//! Architecture invariant: devices know nothing about patterns, patches or
//! datasets. A display shows pictures; a camera takes photographs.
#![deny(missing_docs)]

pub mod camera;
pub mod clock;
pub mod display;
pub mod screen;
pub mod sensor;
pub mod sim;

pub use camera::{
    Camera, CameraError, CameraErrorKind, CameraEvent, CameraHealth, CameraInfo, CameraOp,
    CapturedFile, ExposureSettings, ImageFormat, Interrupter, SettingCorrection,
};
pub use clock::{Clock, SystemClock, VirtualClock};
pub use display::{Display, DisplayError, DisplayInfo, OnScreen, Picture};
pub use screen::{ScreenFile, ScreenSource, ScreenState, SharedScreen};
pub use sensor::{LightSensor, Photometer, SensorError};
