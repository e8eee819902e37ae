//! Tethered DSLR backend over libgphoto2, run in a supervised child process.
//!
//! - [`Gphoto2Camera`] implements [`devices::Camera`]. It starts a camera
//!   host process (`gphoto2-camera-host`, or any binary calling
//!   [`host::serve_stdio`]) and talks to it in JSON lines
//!   ([`protocol`]); a call that outlives its deadline gets the host killed,
//!   the camera reopened and the settings applied again.
//! - [`host`] owns the `gphoto2` crate's camera: opens it by model and port
//!   (no autodetection), sets shutter, ISO and aperture by matching values
//!   ([`matching`]), keeps the capture target on the card, captures,
//!   downloads every file of the shot (RAW+JPEG gives two), checks EXIF
//!   against what was asked ([`exifcheck`]), deletes the files from the card.
//! - [`usb`] finds Canon bodies on the bus with rusb, follows them across
//!   re-enumeration and resets them as a recovery step.
//!
//! libgphoto2 runs in the C locale so choices are values, not translations.
#![deny(missing_docs)]

pub mod exifcheck;
pub mod host;
pub mod matching;
pub mod protocol;
pub mod supervisor;
pub mod usb;

pub use protocol::AutofocusPolicy;
pub use supervisor::{CardRecord, Gphoto2Camera, Gphoto2Config, HostCommand, RecoveryStats};
pub use usb::{UsbCamera, UsbChange, UsbTracker, CANON_VENDOR_ID};
