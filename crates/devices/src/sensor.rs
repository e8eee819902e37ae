//! Auxiliary sensors: a photodiode on a monitor corner and a photometer.

/// A sensor failure (port, protocol, timeout), with what to check.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{device} on {port}: {reason}")]
pub struct SensorError {
    /// Which device (`photodiode`, `photometer`).
    pub device: String,
    /// Its port.
    pub port: String,
    /// What went wrong.
    pub reason: String,
}

/// A photodiode that reports the light level at one spot of the screen.
pub trait LightSensor: Send {
    /// Current level, in the sensor's linear units.
    fn read_level(&mut self) -> Result<f64, SensorError>;
}

/// A photometer that measures the luminance of the screen area it faces.
pub trait Photometer: Send {
    /// One measurement in cd/m^2.
    fn measure(&mut self) -> Result<f64, SensorError>;
}
