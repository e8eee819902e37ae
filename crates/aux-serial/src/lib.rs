//! The rig's serial auxiliaries and the timing rules around the display.
//!
//! - [`protocol`]: the line protocols of the photodiode and the photometer
//!   (commands, replies, parsing), shared with the simulators.
//! - [`link::SerialLink`]: a line link over the `serialport` crate with
//!   timeouts, retries and reconnection.
//! - [`SerialPhotodiode`] implements [`devices::LightSensor`] (single reads
//!   and streaming); [`SerialPhotometer`] implements [`devices::Photometer`].
//! - [`calibration`]: monitor calibration through a photometer
//!   ([`calibrate_monitor`] -> [`MonitorCalibration`]: measured levels,
//!   monotone response, inverse table, PNG plot).
//! - [`timing`]: the CRT exposure rule ([`CrtTiming`]: minimum whole frames,
//!   refuse or round up) and the photodiode checks ([`PatternWaiter`]: lag
//!   measurement once per session, confirmation before each shot, settle
//!   time where no confirmation is possible); [`ConfirmedDisplay`] wraps a
//!   display so that `show` returns only once the photodiode confirmed.
//!
//! ```no_run
//! use aux_serial::{PortSettings, SerialPhotodiode};
//! use devices::LightSensor;
//! let mut diode = SerialPhotodiode::open(PortSettings::new("/dev/ttyUSB0"))?;
//! println!("level {}", diode.read_level()?);
//! # Ok::<(), devices::SensorError>(())
//! ```
//!
//! Architecture invariant: nothing here knows patterns or patches; the
//! waiter compares what a picture should give in the photodiode's corner
//! with what it reads.
#![deny(missing_docs)]

pub mod calibration;
pub mod link;
pub mod photodiode;
pub mod photometer;
pub mod protocol;
pub mod timing;

pub use calibration::{
    calibrate_monitor, CalibrationError, CalibrationOptions, MonitorCalibration,
};
pub use link::{PortSettings, SerialLink};
pub use photodiode::SerialPhotodiode;
pub use photometer::SerialPhotometer;
pub use timing::{
    Confirmation, ConfirmedDisplay, CrtTiming, ExposureCheck, LagReport, PatternWaiter,
    SensorRegion, ShortExposurePolicy, TimingError, WaitConfig,
};
