//! The photometer used for monitor calibration, as a [`devices::Photometer`].

use crate::link::{PortSettings, SerialLink};
use crate::protocol::{PhotometerCommand, Reply, PHOTOMETER_MODEL};
use devices::{Photometer, SensorError};
use std::time::Duration;

/// A photometer on a serial port, speaking the protocol of [`crate::protocol`].
pub struct SerialPhotometer {
    link: SerialLink,
    serial: String,
    integration: Duration,
}

impl SerialPhotometer {
    /// Opens the port, checks the device and reads its integration time.
    pub fn open(settings: PortSettings) -> Result<SerialPhotometer, SensorError> {
        let mut link = SerialLink::open("photometer", settings)?;
        link.discard_input();
        let reply = link.request(
            &PhotometerCommand::Identify.to_line(),
            Duration::ZERO,
            |l| matches!(Reply::parse(l), Ok(Reply::Id { .. }) | Ok(Reply::Err(_))),
        )?;
        let serial = match Reply::parse(&reply) {
            Ok(Reply::Id { model, serial, .. }) if model == PHOTOMETER_MODEL => serial,
            _ => {
                return Err(link.error(format!(
                    "the device answered `{reply}` to ID?, not a {PHOTOMETER_MODEL} \
                     (is the photodiode on this port?)"
                )))
            }
        };
        let mut meter = SerialPhotometer {
            link,
            serial,
            integration: Duration::ZERO,
        };
        let reply = meter.link.request(
            &PhotometerCommand::QueryIntegration.to_line(),
            Duration::ZERO,
            |l| {
                matches!(
                    Reply::parse(l),
                    Ok(Reply::Integration(_)) | Ok(Reply::Err(_))
                )
            },
        )?;
        match Reply::parse(&reply) {
            Ok(Reply::Integration(ms)) => meter.integration = Duration::from_millis(ms as u64),
            _ => return Err(meter.link.error(format!("INT? answered `{reply}`"))),
        }
        tracing::info!(port = %meter.link.settings().path, serial = %meter.serial, "photometer open");
        Ok(meter)
    }

    /// The device's serial number.
    pub fn serial(&self) -> &str {
        &self.serial
    }

    /// The integration time of one measurement.
    pub fn integration(&self) -> Duration {
        self.integration
    }

    /// Sets the integration time (whole milliseconds; on a CRT, a whole
    /// number of refresh periods avoids flicker in the readings).
    pub fn set_integration(&mut self, integration: Duration) -> Result<(), SensorError> {
        let ms = integration.as_millis().min(u32::MAX as u128) as u32;
        let cmd = PhotometerCommand::SetIntegration(ms);
        PhotometerCommand::parse(&cmd.to_line()).map_err(|e| self.link.error(e))?;
        let reply = self.link.request(&cmd.to_line(), Duration::ZERO, |l| {
            matches!(Reply::parse(l), Ok(Reply::Ok) | Ok(Reply::Err(_)))
        })?;
        match Reply::parse(&reply) {
            Ok(Reply::Ok) => {
                self.integration = Duration::from_millis(ms as u64);
                Ok(())
            }
            _ => Err(self.link.error(format!("INT refused: {reply}"))),
        }
    }
}

impl Photometer for SerialPhotometer {
    fn measure(&mut self) -> Result<f64, SensorError> {
        let line = self.link.request(
            &PhotometerCommand::Measure.to_line(),
            self.integration,
            |l| matches!(Reply::parse(l), Ok(Reply::Luminance(_)) | Ok(Reply::Err(_))),
        )?;
        match Reply::parse(&line) {
            Ok(Reply::Luminance(y)) => Ok(y),
            Ok(Reply::Err(reason)) => Err(self.link.error(format!("device error: {reason}"))),
            _ => Err(self.link.error(format!("unexpected answer `{line}`"))),
        }
    }
}
