//! A PTP/IP camera that the real libgphoto2 accepts as "PTP/IP Camera".
//!
//! The simulator lets CI exercise the rig's real camera path — libgphoto2,
//! the `camera-gphoto2` backend, the stock `gphoto2` command — without a
//! DSLR. Its parts:
//!
//! - [`wire`]: PTP/IP packets and PTP data-set encodings.
//! - [`camera::SimCamera`]: the body — ExposureTime, FNumber,
//!   ExposureIndex and BatteryLevel properties, a card with DCIM folders
//!   that roll over, captures, and [`camera::Faults`] on demand (busy,
//!   slow, dropped connection, hang, card full) and, for the Canon EOS
//!   personality, the failures bodies have in the field, each at a rate
//!   or in a window: capture target flipping to RAM, busy after release,
//!   dropping off until power-cycled, autofocus not finding focus,
//!   settings drifting between shots, and a second host holding the body.
//! - [`server::SimServer`]: command and event channels on 127.0.0.1,
//!   sessions, multi-packet data phases, and capture events sent after the
//!   reply (libgphoto2 gives every socket read only about 2.5 s).
//! - [`render::ShotRenderer`]: what turns a shot into files. The product
//!   renders through the virtual lab's camera model (the scene under what
//!   the display shows): [`vlab_render::VlabRenderer`], the CRT, light
//!   transport and DSLR models of `vlab`, as the in-process simulated
//!   camera uses them. [`model_render::PhotoModelRenderer`] photographs
//!   through any in-process [`devices::sim::PhotoModel`] (the rig's own
//!   lab model, injected as a trait object), aimed where a
//!   [`model_render::ViewSource`] says: the same photographs as the rig's
//!   in-process camera, calibration views included.
//!   [`render::DirectViewRenderer`] is a camera looking straight at the
//!   monitor, for protocol tests.
//!
//! The display's picture comes from a [`devices::ScreenSource`], usually a
//! [`devices::ScreenFile`] published by the rig's simulated display.
#![deny(missing_docs)]

pub mod camera;
pub mod eos;
pub mod model_render;
pub mod render;
pub mod server;
pub mod vlab_render;
pub mod wire;

pub use camera::{FaultCounts, Faults, SimCamera, SimConfig, Vendor};
pub use model_render::{PhotoModelRenderer, ViewSource};
pub use render::{DirectViewRenderer, RenderError, RenderedShot, ShotRenderer, ShotRequest};
pub use server::{ServerConfig, SimServer};
pub use vlab_render::VlabRenderer;
