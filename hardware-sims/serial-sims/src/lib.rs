//! Photodiode and photometer simulators on pseudo-terminals.
//!
//! Each simulator opens a pty pair ([`pty::Pty`]), answers on the master in
//! the line protocol of [`aux_serial::protocol`], and gives the host the
//! slave's path to open with the real `serialport` code. The light it
//! reports comes from what the display shows: a [`devices::ScreenSource`]
//! (in-process [`devices::SharedScreen`], a [`devices::ScreenFile`], or the
//! X framebuffer through [`display_x11::XScreen`]) turned into radiance by
//! the virtual lab's CRT model ([`vlab::Crt`]) and averaged over the
//! sensor's region ([`light`]).
//!
//! - [`spawn_photodiode`]: the box on a corner, with a configurable lag
//!   after each picture change so lag measurement has something to find.
//! - [`spawn_photometer`]: a centred spot in cd/m^2 via a scale, with
//!   noise and an integration time on the simulator's clock.
//! - [`SimHandle`]: the running simulator: its path, faults on demand
//!   (dropped commands, unplug and replug behind a stable link), stop on
//!   drop.
//!
//! Architecture invariant: the simulators never see patterns; they see the
//! pictures on the screen, as the real sensors see the monitor's face.
#![deny(missing_docs)]

pub mod device;
pub mod light;
pub mod pty;
pub mod sensors;

pub use device::{LineDevice, SimHandle};
pub use light::{region_luminance, LightError, Region, ScreenLight};
pub use sensors::{spawn_photodiode, spawn_photometer, PhotodiodeSimConfig, PhotometerSimConfig};
