//! The photodiode box on a monitor corner, as a [`devices::LightSensor`].

use crate::link::{PortSettings, SerialLink};
use crate::protocol::{PhotodiodeCommand, Reply, PHOTODIODE_MODEL};
use devices::{LightSensor, SensorError};
use std::time::Duration;

/// A photodiode on a serial port, speaking the protocol of [`crate::protocol`].
pub struct SerialPhotodiode {
    link: SerialLink,
    serial: String,
    streaming: Option<f64>,
}

fn is_level_or_err(line: &str) -> bool {
    matches!(Reply::parse(line), Ok(Reply::Level(_)) | Ok(Reply::Err(_)))
}

fn is_ok_or_err(line: &str) -> bool {
    matches!(Reply::parse(line), Ok(Reply::Ok) | Ok(Reply::Err(_)))
}

impl SerialPhotodiode {
    /// Opens the port and checks that a photodiode answers `ID?`.
    pub fn open(settings: PortSettings) -> Result<SerialPhotodiode, SensorError> {
        let mut link = SerialLink::open("photodiode", settings)?;
        link.discard_input();
        // A device left streaming by an earlier session is stopped first.
        let _ = link.send(&PhotodiodeCommand::Stream(0.0).to_line());
        link.discard_input();
        let reply = link.request(
            &PhotodiodeCommand::Identify.to_line(),
            Duration::ZERO,
            |l| matches!(Reply::parse(l), Ok(Reply::Id { .. }) | Ok(Reply::Err(_))),
        )?;
        let serial = match Reply::parse(&reply) {
            Ok(Reply::Id { model, serial, .. }) if model == PHOTODIODE_MODEL => serial,
            _ => {
                return Err(link.error(format!(
                    "the device answered `{reply}` to ID?, not a {PHOTODIODE_MODEL} \
                     (is the photometer on this port?)"
                )))
            }
        };
        tracing::info!(port = %link.settings().path, %serial, "photodiode open");
        Ok(SerialPhotodiode {
            link,
            serial,
            streaming: None,
        })
    }

    /// The device's serial number.
    pub fn serial(&self) -> &str {
        &self.serial
    }

    /// How many times the port had to be reopened.
    pub fn reconnects(&self) -> u32 {
        self.link.reopened
    }

    /// Starts continuous readings at `hz`; read them with [`Self::next_streamed`].
    pub fn start_stream(&mut self, hz: f64) -> Result<(), SensorError> {
        let cmd = PhotodiodeCommand::Stream(hz);
        PhotodiodeCommand::parse(&cmd.to_line()).map_err(|e| self.link.error(e))?;
        let reply = self
            .link
            .request(&cmd.to_line(), Duration::ZERO, is_ok_or_err)?;
        match Reply::parse(&reply) {
            Ok(Reply::Ok) => {
                self.streaming = (hz > 0.0).then_some(hz);
                Ok(())
            }
            _ => Err(self.link.error(format!("STREAM refused: {reply}"))),
        }
    }

    /// Stops streaming.
    pub fn stop_stream(&mut self) -> Result<(), SensorError> {
        self.start_stream(0.0)?;
        self.link.discard_input();
        Ok(())
    }

    /// The next streamed level.
    pub fn next_streamed(&mut self) -> Result<f64, SensorError> {
        let Some(hz) = self.streaming else {
            return Err(self.link.error("not streaming"));
        };
        let timeout = self.link.settings().timeout + Duration::from_secs_f64(2.0 / hz);
        match self.link.read_line(timeout)? {
            Some(line) => self.level_of(&line),
            None => Err(self
                .link
                .error(format!("no streamed level within {timeout:?}"))),
        }
    }

    fn level_of(&self, line: &str) -> Result<f64, SensorError> {
        match Reply::parse(line) {
            Ok(Reply::Level(l)) if l >= 0.0 => Ok(l),
            Ok(Reply::Err(reason)) => Err(self.link.error(format!("device error: {reason}"))),
            _ => Err(self.link.error(format!("unexpected answer `{line}`"))),
        }
    }
}

impl LightSensor for SerialPhotodiode {
    fn read_level(&mut self) -> Result<f64, SensorError> {
        if self.streaming.is_some() {
            return self.next_streamed();
        }
        let line = self.link.request(
            &PhotodiodeCommand::Read.to_line(),
            Duration::ZERO,
            is_level_or_err,
        )?;
        self.level_of(&line)
    }
}

impl Drop for SerialPhotodiode {
    fn drop(&mut self) {
        if self.streaming.is_some() {
            let _ = self.link.send(&PhotodiodeCommand::Stream(0.0).to_line());
        }
    }
}
