//! The line protocols of the photodiode and the photometer.
//!
//! Both devices speak ASCII lines ended by `\n` (a `\r` before it is
//! ignored), one reply line per command, at 115200 baud 8N1 by default.
//! The full description, with examples, is in `docs/display-and-serial.md`;
//! this module is its one implementation, used by the host drivers and by
//! the simulators in `hardware-sims/serial-sims`.
//!
//! Photodiode:
//!
//! | host sends     | device answers |
//! |----------------|----------------|
//! | `ID?`          | `ID <model> <protocol version> <serial>` |
//! | `READ`         | `L <level>` (linear units, >= 0) |
//! | `STREAM <hz>`  | `OK`, then `L <level>` lines at `<hz>` (0 < hz <= 1000) |
//! | `STREAM 0`     | `OK` (stops streaming) |
//!
//! Photometer:
//!
//! | host sends     | device answers |
//! |----------------|----------------|
//! | `ID?`          | `ID <model> <protocol version> <serial>` |
//! | `MEAS`         | `Y <cd/m^2>` after the integration time |
//! | `INT?`         | `INT <ms>` |
//! | `INT <ms>`     | `OK` (1 <= ms <= 10000) |
//!
//! Either device answers a command it cannot carry out with `ERR <reason>`
//! (`ERR OVERRANGE`, `ERR unknown command`, ...).

use std::fmt;

/// Version of both protocols described here.
pub const PROTOCOL_VERSION: u32 = 1;
/// Model name a photodiode reports in its `ID` line.
pub const PHOTODIODE_MODEL: &str = "hemi-photodiode";
/// Model name a photometer reports in its `ID` line.
pub const PHOTOMETER_MODEL: &str = "hemi-photometer";
/// Highest streaming rate a photodiode accepts.
pub const MAX_STREAM_HZ: f64 = 1000.0;
/// Longest photometer integration time in milliseconds.
pub const MAX_INTEGRATION_MS: u32 = 10_000;

/// A command to the photodiode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PhotodiodeCommand {
    /// `ID?`
    Identify,
    /// `READ`
    Read,
    /// `STREAM <hz>`; 0 stops.
    Stream(f64),
}

/// A command to the photometer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PhotometerCommand {
    /// `ID?`
    Identify,
    /// `MEAS`
    Measure,
    /// `INT?`
    QueryIntegration,
    /// `INT <ms>`
    SetIntegration(u32),
}

/// A line from either device.
#[derive(Clone, Debug, PartialEq)]
pub enum Reply {
    /// `ID <model> <version> <serial>`
    Id {
        /// Model name.
        model: String,
        /// Protocol version.
        version: u32,
        /// Serial number.
        serial: String,
    },
    /// `L <level>`
    Level(f64),
    /// `Y <cd/m^2>`
    Luminance(f64),
    /// `INT <ms>`
    Integration(u32),
    /// `OK`
    Ok,
    /// `ERR <reason>`
    Err(String),
}

/// A line that is neither a valid command nor a valid reply; the reason is
/// what a device answers with `ERR`.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{reason}")]
pub struct LineError {
    /// Why the line is refused.
    pub reason: String,
}

impl From<String> for LineError {
    fn from(reason: String) -> Self {
        LineError { reason }
    }
}

impl From<LineError> for String {
    fn from(e: LineError) -> Self {
        e.reason
    }
}

fn finite(word: &str, what: &str) -> Result<f64, String> {
    let v: f64 = word
        .parse()
        .map_err(|_| format!("{what} `{word}` is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{what} `{word}` is not finite"))
    }
}

fn words(line: &str) -> Vec<&str> {
    line.trim_end_matches(['\r', '\n'])
        .split_whitespace()
        .collect()
}

impl PhotodiodeCommand {
    /// The line to send, without the newline.
    pub fn to_line(&self) -> String {
        match self {
            PhotodiodeCommand::Identify => "ID?".into(),
            PhotodiodeCommand::Read => "READ".into(),
            PhotodiodeCommand::Stream(hz) => format!("STREAM {hz}"),
        }
    }

    /// Parses a line the host sent; the error is the `ERR` reason.
    pub fn parse(line: &str) -> Result<PhotodiodeCommand, LineError> {
        Self::parse_words(line).map_err(LineError::from)
    }

    fn parse_words(line: &str) -> Result<PhotodiodeCommand, String> {
        match words(line).as_slice() {
            ["ID?"] => Ok(PhotodiodeCommand::Identify),
            ["READ"] => Ok(PhotodiodeCommand::Read),
            ["STREAM", hz] => {
                let hz = finite(hz, "rate")?;
                if (0.0..=MAX_STREAM_HZ).contains(&hz) {
                    Ok(PhotodiodeCommand::Stream(hz))
                } else {
                    Err(format!("rate {hz} outside 0..={MAX_STREAM_HZ}"))
                }
            }
            [] => Err("empty command".into()),
            _ => Err(format!("unknown command `{}`", line.trim())),
        }
    }
}

impl PhotometerCommand {
    /// The line to send, without the newline.
    pub fn to_line(&self) -> String {
        match self {
            PhotometerCommand::Identify => "ID?".into(),
            PhotometerCommand::Measure => "MEAS".into(),
            PhotometerCommand::QueryIntegration => "INT?".into(),
            PhotometerCommand::SetIntegration(ms) => format!("INT {ms}"),
        }
    }

    /// Parses a line the host sent; the error is the `ERR` reason.
    pub fn parse(line: &str) -> Result<PhotometerCommand, LineError> {
        Self::parse_words(line).map_err(LineError::from)
    }

    fn parse_words(line: &str) -> Result<PhotometerCommand, String> {
        match words(line).as_slice() {
            ["ID?"] => Ok(PhotometerCommand::Identify),
            ["MEAS"] => Ok(PhotometerCommand::Measure),
            ["INT?"] => Ok(PhotometerCommand::QueryIntegration),
            ["INT", ms] => match ms.parse::<u32>() {
                Ok(ms) if (1..=MAX_INTEGRATION_MS).contains(&ms) => {
                    Ok(PhotometerCommand::SetIntegration(ms))
                }
                _ => Err(format!(
                    "integration `{ms}` is not a whole number of ms in 1..={MAX_INTEGRATION_MS}"
                )),
            },
            [] => Err("empty command".into()),
            _ => Err(format!("unknown command `{}`", line.trim())),
        }
    }
}

impl Reply {
    /// Parses a device line.
    pub fn parse(line: &str) -> Result<Reply, LineError> {
        Self::parse_words(line).map_err(LineError::from)
    }

    fn parse_words(line: &str) -> Result<Reply, String> {
        let trimmed = line.trim_end_matches(['\r', '\n']);
        if let Some(reason) = trimmed.strip_prefix("ERR") {
            return Ok(Reply::Err(reason.trim().to_string()));
        }
        match words(trimmed).as_slice() {
            ["ID", model, version, serial] => Ok(Reply::Id {
                model: model.to_string(),
                version: version
                    .parse()
                    .map_err(|_| format!("protocol version `{version}` is not a number"))?,
                serial: serial.to_string(),
            }),
            ["L", level] => finite(level, "level").map(Reply::Level),
            ["Y", y] => {
                let y = finite(y, "luminance")?;
                if y < 0.0 {
                    return Err(format!("luminance {y} is negative"));
                }
                Ok(Reply::Luminance(y))
            }
            ["INT", ms] => ms
                .parse()
                .map(Reply::Integration)
                .map_err(|_| format!("integration `{ms}` is not a number")),
            ["OK"] => Ok(Reply::Ok),
            _ => Err(format!("unexpected line `{trimmed}`")),
        }
    }
}

impl fmt::Display for Reply {
    /// The line as a device sends it, without the newline.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reply::Id {
                model,
                version,
                serial,
            } => write!(f, "ID {model} {version} {serial}"),
            Reply::Level(l) => write!(f, "L {l:.6e}"),
            Reply::Luminance(y) => write!(f, "Y {y:.6e}"),
            Reply::Integration(ms) => write!(f, "INT {ms}"),
            Reply::Ok => f.write_str("OK"),
            Reply::Err(reason) => write!(f, "ERR {reason}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_roundtrip() {
        for c in [
            PhotodiodeCommand::Identify,
            PhotodiodeCommand::Read,
            PhotodiodeCommand::Stream(250.0),
            PhotodiodeCommand::Stream(0.0),
        ] {
            assert_eq!(PhotodiodeCommand::parse(&c.to_line()).unwrap(), c);
        }
        for c in [
            PhotometerCommand::Identify,
            PhotometerCommand::Measure,
            PhotometerCommand::QueryIntegration,
            PhotometerCommand::SetIntegration(40),
        ] {
            assert_eq!(PhotometerCommand::parse(&c.to_line()).unwrap(), c);
        }
        assert_eq!(
            PhotodiodeCommand::parse("READ\r\n").unwrap(),
            PhotodiodeCommand::Read
        );
    }

    #[test]
    fn bad_commands_say_why() {
        assert!(PhotodiodeCommand::parse("STREAM 5000")
            .unwrap_err()
            .reason
            .contains("5000"));
        assert!(PhotodiodeCommand::parse("STREAM nan")
            .unwrap_err()
            .reason
            .contains("not finite"));
        assert!(PhotodiodeCommand::parse("JUMP")
            .unwrap_err()
            .reason
            .contains("unknown command"));
        assert!(PhotometerCommand::parse("INT 0")
            .unwrap_err()
            .reason
            .contains("1..=10000"));
        assert!(PhotometerCommand::parse("")
            .unwrap_err()
            .reason
            .contains("empty"));
    }

    #[test]
    fn replies_roundtrip_and_reject_garbage() {
        for r in [
            Reply::Id {
                model: PHOTODIODE_MODEL.into(),
                version: 1,
                serial: "SIM0001".into(),
            },
            Reply::Level(0.125),
            Reply::Luminance(97.5),
            Reply::Integration(40),
            Reply::Ok,
            Reply::Err("OVERRANGE".into()),
        ] {
            assert_eq!(Reply::parse(&format!("{r}\r\n")).unwrap(), r);
        }
        assert!(Reply::parse("L inf")
            .unwrap_err()
            .reason
            .contains("not finite"));
        assert!(Reply::parse("Y -1")
            .unwrap_err()
            .reason
            .contains("negative"));
        assert!(Reply::parse("HELLO")
            .unwrap_err()
            .reason
            .contains("unexpected"));
    }
}
