//! The rig's real display: a borderless full-screen X11 window, and the X
//! framebuffer as a screen source for simulated cameras.
//!
//! - [`X11Display`] implements [`devices::Display`]. It opens a window
//!   covering one output ([`OutputSelector`]: RandR name or index; a server
//!   without RandR outputs has the core screen, named `screen`), checks the
//!   output's mode against the configuration ([`ExpectedMode`]), hides the
//!   cursor, and shows each [`devices::Picture`] pixel for pixel as a 24-bit
//!   TrueColor image through the [`CalibrationLut`]: no scaling, no colour
//!   management, no dithering. Presentation is synchronised by the Present
//!   extension where the server has it (the completion event gives the
//!   flip), else by a round trip; then it waits the configured settle frames
//!   on the rig's [`devices::Clock`] and reports [`devices::OnScreen`].
//! - [`XScreen`] implements [`devices::ScreenSource`] by reading the output's
//!   pixels back from the root window, so simulated cameras and serial
//!   devices see what the window really put on the framebuffer.
//! - Pattern pictures are not drawn here: the rig draws them through its
//!   monitor calibration (`calibration::Calibration::pattern_picture`,
//!   the one definition, also used by this crate's tests and bench) and the
//!   window shows them as they are.
//! - [`xvfb`] starts private Xvfb servers for tests and simulations.
//!
//! ```no_run
//! use display_x11::{X11Display, X11DisplayConfig};
//! use devices::{Display, Picture, SystemClock};
//! use std::sync::Arc;
//! let mut display = X11Display::open(X11DisplayConfig::default(), Arc::new(SystemClock::default()))?;
//! let info = display.info();
//! let mut picture = Picture::black(info.width, info.height);
//! picture.data[0] = [255, 255, 255];
//! let on_screen = display.show(&picture)?;
//! println!("steady at {:?}", on_screen.steady_at);
//! # Ok::<(), devices::DisplayError>(())
//! ```
//!
//! Architecture invariant: the window shows pictures; it knows nothing about
//! patches or datasets.
#![deny(missing_docs)]

pub mod lut;
pub mod output;
pub mod pixels;
pub mod screen;
pub mod window;
pub mod xvfb;

pub use lut::{CalibrationLut, LutLengthError};
pub use output::{ExpectedMode, OutputInfo, OutputSelector};
pub use screen::XScreen;
pub use window::{
    PresentMethod, Presentation, SyncMethod, WindowMode, X11Display, X11DisplayConfig,
};
pub use xvfb::{test_display, Xvfb, XvfbError, XvfbOptions};
