//! Simulated backends: a monitor, a camera and the faults they can show.
//!
//! - [`SimDisplay`] publishes every picture to a [`ScreenSink`] (a
//!   [`crate::SharedScreen`] in process; [`PublishedScreen`] also to a
//!   [`crate::ScreenFile`], with the camera's aim, for camera simulators in
//!   other processes) and takes its on-screen time from the refresh rate and settle
//!   frames, on the shared [`crate::Clock`].
//! - [`SimCamera`] photographs whatever the screen shows through a
//!   [`PhotoModel`] (the virtual lab's light transport and DSLR, plugged in
//!   by the rig; [`toy::ToyModel`] is a small stand-in for tests of the
//!   capture machinery alone), spends time on the clock through a
//!   [`ShotTiming`] and fails on demand through a [`FaultSource`].
//! - [`SimWorld`] is the state that outlives one camera connection (card
//!   usage, USB address, where the camera points, pending faults), so a
//!   camera reopened after a crash continues where the old one stopped.
//! - [`MonitorPlacement`] is the side the monitor stands on; a simulated
//!   operator moves it.
//!
//! - [`lab_settings`]: the virtual lab's settings as plain data (transport
//!   precomputation, scripted faults), read by the rig's configuration in
//!   every build and used by the lab as they are.
//!
//! Photographs are deterministic functions of what the camera sees and its
//! settings (noise is seeded from them), so a photograph taken again after a
//! crash is the same file.

pub mod camera;
pub mod display;
pub mod faults;
pub mod lab_settings;
pub mod toy;

pub use camera::{
    CameraView, PhotoError, PhotoModel, ShotRequest, ShotTiming, SimCamera, SimTiming, SimWorld,
};
pub use display::{MonitorPlacement, PublishedScreen, ScreenSink, SimDisplay};
pub use faults::{FaultSource, NoFaults, RandomFaults, SimFault};
