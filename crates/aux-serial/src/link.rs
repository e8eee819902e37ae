//! A line-oriented serial link with timeouts, retries and reconnection.
//!
//! A serial device may stop answering (a dropped byte, a power glitch) or
//! vanish and come back (USB adapters). Each request is a line out and a
//! line back: a missing answer is retried after the input is flushed, and
//! an I/O error reopens the port, up to the configured counts, before the
//! error reaches the caller with what to check.

use devices::SensorError;
use std::io::{Read, Write};
use std::time::{Duration, Instant};

/// Where a device is and how patient to be with it.
#[derive(Clone, Debug, PartialEq)]
pub struct PortSettings {
    /// Device path (`/dev/ttyUSB0`, a pseudo-terminal's slave).
    pub path: String,
    /// Baud rate (115200).
    pub baud: u32,
    /// How long to wait for one answer line (beyond the device's own time).
    pub timeout: Duration,
    /// Extra tries after a missing answer.
    pub retries: u32,
    /// Tries to reopen the port after an I/O error.
    pub reconnects: u32,
    /// Pause before each reopen.
    pub reconnect_delay: Duration,
}

impl PortSettings {
    /// Settings for `path` with the defaults (115200 baud, 500 ms, 2 retries,
    /// 5 reconnects 200 ms apart).
    pub fn new(path: impl Into<String>) -> PortSettings {
        PortSettings {
            path: path.into(),
            baud: 115_200,
            timeout: Duration::from_millis(500),
            retries: 2,
            reconnects: 5,
            reconnect_delay: Duration::from_millis(200),
        }
    }
}

/// An open line link to one device.
pub struct SerialLink {
    device: &'static str,
    settings: PortSettings,
    port: Option<Box<dyn serialport::SerialPort>>,
    pending: Vec<u8>,
    /// Number of times the port was reopened.
    pub reopened: u32,
}

impl SerialLink {
    /// Opens `settings.path` for `device` (`photodiode`, `photometer`).
    pub fn open(device: &'static str, settings: PortSettings) -> Result<SerialLink, SensorError> {
        let mut link = SerialLink {
            device,
            settings,
            port: None,
            pending: Vec::new(),
            reopened: 0,
        };
        link.port = Some(link.open_port()?);
        Ok(link)
    }

    /// The settings in use.
    pub fn settings(&self) -> &PortSettings {
        &self.settings
    }

    /// An error for this device and port.
    pub fn error(&self, reason: impl Into<String>) -> SensorError {
        SensorError {
            device: self.device.into(),
            port: self.settings.path.clone(),
            reason: reason.into(),
        }
    }

    fn open_port(&self) -> Result<Box<dyn serialport::SerialPort>, SensorError> {
        serialport::new(&self.settings.path, self.settings.baud)
            .timeout(Duration::from_millis(20))
            .open()
            .map_err(|e| {
                self.error(format!(
                    "cannot open the port: {e} (is the device plugged in, is the path right, \
                     may this user open it?)"
                ))
            })
    }

    fn reconnect(&mut self) -> Result<(), SensorError> {
        self.port = None;
        self.pending.clear();
        let mut last = None;
        for attempt in 1..=self.settings.reconnects.max(1) {
            std::thread::sleep(self.settings.reconnect_delay);
            match self.open_port() {
                Ok(p) => {
                    tracing::warn!(device = self.device, port = %self.settings.path, attempt, "reopened serial port");
                    self.port = Some(p);
                    self.reopened += 1;
                    return Ok(());
                }
                Err(e) => last = Some(e),
            }
        }
        Err(last.unwrap_or_else(|| self.error("cannot reopen the port")))
    }

    /// Sends one line (a newline is added).
    pub fn send(&mut self, line: &str) -> Result<(), SensorError> {
        if self.port.is_none() {
            self.reconnect()?;
        }
        let port = self.port.as_mut().expect("port open after reconnect");
        let mut bytes = line.as_bytes().to_vec();
        bytes.push(b'\n');
        let result = port.write_all(&bytes).and_then(|_| port.flush());
        result.map_err(|e| self.error(format!("write failed: {e}")))
    }

    /// Reads one line within `timeout`; `Ok(None)` when none came.
    pub fn read_line(&mut self, timeout: Duration) -> Result<Option<String>, SensorError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(nl) = self.pending.iter().position(|&b| b == b'\n') {
                let line: Vec<u8> = self.pending.drain(..=nl).collect();
                let text = String::from_utf8_lossy(&line).trim().to_string();
                if text.is_empty() {
                    continue;
                }
                return Ok(Some(text));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            let port = match self.port.as_mut() {
                Some(p) => p,
                None => return Err(self.error("port closed")),
            };
            let mut buf = [0u8; 256];
            match port.read(&mut buf) {
                Ok(0) => {}
                Ok(n) => {
                    self.pending.extend_from_slice(&buf[..n]);
                    if self.pending.len() > 64 * 1024 {
                        self.pending.clear();
                        return Err(self.error("the device sends data without line ends"));
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.error(format!("read failed: {e}"))),
            }
        }
    }

    /// Drops whatever the device sent that was not read yet.
    pub fn discard_input(&mut self) {
        self.pending.clear();
        if let Some(p) = self.port.as_ref() {
            let _ = p.clear(serialport::ClearBuffer::Input);
        }
        // Bytes already in flight arrive a moment later; read them away.
        let _ = self.read_line(Duration::from_millis(1));
        self.pending.clear();
    }

    /// Sends `line` and returns the first answer line `accept` takes;
    /// lines it does not take (stream leftovers) are skipped. `extra` is the
    /// device's own time for this command (integration).
    pub fn request(
        &mut self,
        line: &str,
        extra: Duration,
        accept: impl Fn(&str) -> bool,
    ) -> Result<String, SensorError> {
        let mut last_error = None;
        for attempt in 0..=self.settings.retries {
            let outcome = self.send(line).and_then(|_| {
                let deadline = Instant::now() + self.settings.timeout + extra;
                loop {
                    let left = deadline.saturating_duration_since(Instant::now());
                    match self.read_line(left)? {
                        Some(reply) if accept(&reply) => return Ok(Some(reply)),
                        Some(other) => {
                            tracing::debug!(device = self.device, %other, "skipped line")
                        }
                        None => return Ok(None),
                    }
                }
            });
            match outcome {
                Ok(Some(reply)) => return Ok(reply),
                Ok(None) => {
                    tracing::warn!(device = self.device, command = line, attempt, "no answer");
                    last_error = Some(self.error(format!(
                        "no answer to `{line}` within {:?} (is the device powered, at {} baud?)",
                        self.settings.timeout + extra,
                        self.settings.baud
                    )));
                    self.discard_input();
                }
                Err(e) => {
                    tracing::warn!(device = self.device, command = line, "link error: {e}");
                    last_error = Some(e);
                    self.reconnect()?;
                }
            }
        }
        Err(last_error.unwrap_or_else(|| self.error("no answer")))
    }
}
