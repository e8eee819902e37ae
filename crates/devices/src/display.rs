//! The display trait: an output that shows 8-bit pictures.

use serde::{Deserialize, Serialize};
use std::time::Duration;

/// An 8-bit RGB picture at a monitor's native resolution.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Picture {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major drive levels.
    pub data: Vec<[u8; 3]>,
}

impl Picture {
    /// An all-black picture.
    pub fn black(width: u32, height: u32) -> Picture {
        Picture {
            width,
            height,
            data: vec![[0; 3]; (width * height) as usize],
        }
    }
}

/// Identity and mode of an output.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DisplayInfo {
    /// Output name (`DVI-0`, `screen 0`, `sim`).
    pub output: String,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Refresh rate in Hz.
    pub refresh_hz: f64,
}

/// When a picture reached the screen.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OnScreen {
    /// Clock time of the flip that put it on screen.
    pub flipped_at: Duration,
    /// Clock time from which it is steady (flip plus settle frames).
    pub steady_at: Duration,
}

/// A display failure.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DisplayError {
    /// The configured output does not exist.
    #[error("display output `{wanted}` not found (available: {available})")]
    NoSuchOutput {
        /// The output asked for.
        wanted: String,
        /// The outputs present.
        available: String,
    },
    /// The output's mode is not the configured one.
    #[error("display output `{output}` runs at {actual}, the configuration expects {expected}")]
    WrongMode {
        /// The output.
        output: String,
        /// Mode found.
        actual: String,
        /// Mode configured.
        expected: String,
    },
    /// The picture does not match the output's size.
    #[error("picture is {got}, the output is {expected}")]
    WrongSize {
        /// Picture size.
        got: String,
        /// Output size.
        expected: String,
    },
    /// Anything else from the backend.
    #[error("display: {0}")]
    Backend(String),
}

/// An output that shows pictures full-screen, pixel for pixel.
pub trait Display: Send {
    /// Output identity and mode.
    fn info(&self) -> DisplayInfo;
    /// Shows `picture` and returns when it is on screen.
    fn show(&mut self, picture: &Picture) -> Result<OnScreen, DisplayError>;
}
