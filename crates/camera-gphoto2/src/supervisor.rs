//! The supervisor: [`Gphoto2Camera`], a [`devices::Camera`] whose
//! libgphoto2 calls run in a child process that is killed and restarted
//! when a call hangs.
//!
//! Every call is a request line to the host with a deadline. A missed
//! deadline kills the host (a hung libgphoto2 call cannot be cancelled in
//! place); the camera is then reopened and the last settings applied again.
//! Captures recover on their own from hangs, crashes and dropped
//! connections, and retry a busy camera after a pause; a full card stops
//! with [`CameraErrorKind::CardFull`].

use crate::protocol::{HostReply, HostRequest};
use devices::{
    Camera, CameraError, CameraErrorKind, CameraEvent, CameraHealth, CameraInfo, CapturedFile,
    ExposureSettings, ImageFormat,
};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::Duration;
use tracing::{info, warn};

/// How to start the camera host process.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HostCommand {
    /// Program to run.
    pub program: PathBuf,
    /// Its arguments.
    pub args: Vec<String>,
}

impl HostCommand {
    /// The `gphoto2-camera-host` binary installed next to the running
    /// executable.
    pub fn sibling() -> Result<HostCommand, CameraError> {
        let exe = std::env::current_exe().map_err(|e| {
            CameraError::new(
                CameraErrorKind::Crashed,
                "locate camera host",
                e.to_string(),
            )
        })?;
        let dir = exe.parent().unwrap_or(Path::new("."));
        // Test binaries live one level below the binaries in target/*/deps.
        for d in [dir, dir.parent().unwrap_or(dir)] {
            let p = d.join("gphoto2-camera-host");
            if p.is_file() {
                return Ok(HostCommand {
                    program: p,
                    args: Vec::new(),
                });
            }
        }
        Err(CameraError::new(
            CameraErrorKind::Crashed,
            "locate camera host",
            format!("gphoto2-camera-host not found next to {}", exe.display()),
        ))
    }

    /// The running executable itself with one argument (`camera-host`): for
    /// binaries that call [`crate::host::serve_stdio`] in that mode.
    pub fn this_exe(mode_arg: &str) -> Result<HostCommand, CameraError> {
        let exe = std::env::current_exe().map_err(|e| {
            CameraError::new(
                CameraErrorKind::Crashed,
                "locate camera host",
                e.to_string(),
            )
        })?;
        Ok(HostCommand {
            program: exe,
            args: vec![mode_arg.to_string()],
        })
    }
}

/// Configuration of the gphoto2 backend.
#[derive(Clone, Debug, PartialEq)]
pub struct Gphoto2Config {
    /// Model as libgphoto2 lists it (`PTP/IP Camera`, `Canon EOS 5D Mark II`).
    pub model: String,
    /// Port: `usb:BUS,ADDR` or `ptpip:HOST:PORT[:EVENTPORT]`.
    pub port: String,
    /// The camera host process.
    pub host: HostCommand,
    /// HOME for the host (libgphoto2 writes `~/.gphoto/settings` there).
    pub home: Option<PathBuf>,
    /// Deadline for opening the camera.
    pub open_timeout: Duration,
    /// Deadline for settings, health and other short calls.
    pub call_timeout: Duration,
    /// Deadline for a capture beyond its exposure time (mirror, processing,
    /// download).
    pub capture_timeout: Duration,
    /// What the camera is set to write; the number of files is checked.
    pub format: ImageFormat,
    /// Check each JPEG's EXIF against the settings.
    pub check_exif: bool,
    /// Delete each file from the card once downloaded.
    pub delete_from_card: bool,
    /// Delete files left on the card when opening.
    pub clear_card_on_open: bool,
    /// Busy answers retried per capture.
    pub busy_retries: u32,
    /// Pause before retrying a busy camera.
    pub busy_pause: Duration,
    /// Restarts of the host (and reopen) tried per call.
    pub recover_attempts: u32,
}

impl Gphoto2Config {
    /// Defaults for a camera on `port`, with the host binary next to the
    /// running executable.
    pub fn new(model: &str, port: &str) -> Result<Gphoto2Config, CameraError> {
        Ok(Gphoto2Config::with_host(
            model,
            port,
            HostCommand::sibling()?,
        ))
    }

    /// Defaults for a camera on `port`, served by `host`.
    pub fn with_host(model: &str, port: &str, host: HostCommand) -> Gphoto2Config {
        Gphoto2Config {
            model: model.to_string(),
            port: port.to_string(),
            host,
            home: None,
            open_timeout: Duration::from_secs(30),
            call_timeout: Duration::from_secs(15),
            capture_timeout: Duration::from_secs(30),
            format: ImageFormat::Jpeg,
            check_exif: true,
            delete_from_card: true,
            clear_card_on_open: true,
            busy_retries: 5,
            busy_pause: Duration::from_millis(500),
            recover_attempts: 2,
        }
    }
}

/// What the supervisor had to do so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RecoveryStats {
    /// Host processes started (1 after a clean open).
    pub host_starts: u32,
    /// Hosts killed after a missed deadline.
    pub timeouts: u32,
    /// Busy answers retried.
    pub busy_retries: u32,
    /// Reopens after I/O errors, crashes or timeouts.
    pub reopens: u32,
    /// Capture-target drifts found and fixed.
    pub target_fixes: u32,
    /// Files deleted from the card on opening.
    pub cleared_files: u32,
}

struct Host {
    child: Child,
    stdin: ChildStdin,
    lines: Receiver<std::io::Result<String>>,
}

impl Host {
    fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A tethered camera driven through libgphoto2 in a supervised child.
pub struct Gphoto2Camera {
    config: Gphoto2Config,
    host: Option<Host>,
    info: CameraInfo,
    settings: Option<ExposureSettings>,
    stats: RecoveryStats,
    usb: Option<crate::usb::UsbTracker>,
}

fn err(kind: CameraErrorKind, op: &str, detail: impl Into<String>) -> CameraError {
    CameraError::new(kind, op, detail)
}

impl Gphoto2Camera {
    /// Starts the host and opens the camera.
    pub fn open(config: Gphoto2Config) -> Result<Gphoto2Camera, CameraError> {
        let mut cam = Gphoto2Camera {
            info: CameraInfo {
                model: config.model.clone(),
                port: config.port.clone(),
            },
            config,
            host: None,
            settings: None,
            stats: RecoveryStats::default(),
            usb: None,
        };
        if let Some((bus, address)) = crate::usb::parse_usb_port(&cam.config.port) {
            // Follow the body across re-enumeration; enumeration failing
            // here only means the port cannot be followed.
            let found = crate::usb::find_cameras(crate::usb::CANON_VENDOR_ID).unwrap_or_default();
            cam.usb = crate::usb::UsbTracker::at(&found, bus, address);
        }
        cam.restart()?;
        Ok(cam)
    }

    /// What recovery was needed so far.
    pub fn stats(&self) -> RecoveryStats {
        self.stats
    }

    /// Process id of the current host, if one runs.
    pub fn host_pid(&self) -> Option<u32> {
        self.host.as_ref().map(|h| h.child.id())
    }

    fn spawn(&mut self) -> Result<(), CameraError> {
        let mut cmd = Command::new(&self.config.host.program);
        cmd.args(&self.config.host.args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            // Values, not translated labels: run libgphoto2 in the C locale.
            .env("LC_ALL", "C")
            .env("LANG", "C")
            .env("LANGUAGE", "");
        if let Some(home) = &self.config.home {
            cmd.env("HOME", home);
        }
        let mut child = cmd.spawn().map_err(|e| {
            err(
                CameraErrorKind::Crashed,
                "start camera host",
                format!("{}: {e}", self.config.host.program.display()),
            )
        })?;
        let stdin = child.stdin.take().expect("piped stdin");
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let end = line.is_err();
                if tx.send(line).is_err() || end {
                    break;
                }
            }
        });
        self.stats.host_starts += 1;
        self.host = Some(Host {
            child,
            stdin,
            lines: rx,
        });
        Ok(())
    }

    fn kill_host(&mut self) {
        if let Some(h) = self.host.take() {
            warn!(pid = h.child.id(), "killing the camera host");
            h.kill();
        }
    }

    /// Kills any host, starts a new one, opens the camera and applies the
    /// last settings again.
    fn restart(&mut self) -> Result<(), CameraError> {
        self.kill_host();
        if let Some(tracker) = self.usb.as_mut() {
            let found = crate::usb::find_cameras(crate::usb::CANON_VENDOR_ID)?;
            let port = tracker.port_after(&found, &self.config.port)?;
            self.config.port = port;
        }
        self.spawn()?;
        let reply = self.call(
            HostRequest::Open {
                model: self.config.model.clone(),
                port: self.config.port.clone(),
                clear_card: self.config.clear_card_on_open,
            },
            self.config.open_timeout,
        )?;
        match reply {
            HostReply::Opened { info, cleared } => {
                self.info = info;
                self.stats.cleared_files += cleared;
            }
            other => return Err(unexpected("open", &other)),
        }
        if let Some(s) = self.settings {
            self.call(
                HostRequest::SetExposure { settings: s },
                self.config.call_timeout,
            )?;
        }
        info!(
            model = self.info.model,
            port = self.info.port,
            "camera ready"
        );
        Ok(())
    }

    /// One request with a deadline; a missed deadline kills the host.
    fn call(&mut self, req: HostRequest, timeout: Duration) -> Result<HostReply, CameraError> {
        let op = op_name(&req);
        let host = self
            .host
            .as_mut()
            .ok_or_else(|| err(CameraErrorKind::Crashed, op, "no camera host running"))?;
        let line = serde_json::to_string(&req)
            .map_err(|e| err(CameraErrorKind::Protocol, op, e.to_string()))?;
        if writeln!(host.stdin, "{line}")
            .and_then(|_| host.stdin.flush())
            .is_err()
        {
            self.kill_host();
            return Err(err(CameraErrorKind::Crashed, op, "camera host exited"));
        }
        match host.lines.recv_timeout(timeout) {
            Ok(Ok(text)) => {
                let reply: HostReply = serde_json::from_str(&text).map_err(|e| {
                    err(
                        CameraErrorKind::Protocol,
                        op,
                        format!("bad reply {text:?}: {e}"),
                    )
                })?;
                if let HostReply::Failed {
                    kind,
                    operation,
                    detail,
                } = reply
                {
                    return Err(CameraError::new(kind, operation, detail));
                }
                Ok(reply)
            }
            Ok(Err(e)) => {
                self.kill_host();
                Err(err(
                    CameraErrorKind::Crashed,
                    op,
                    format!("reading the host: {e}"),
                ))
            }
            Err(RecvTimeoutError::Timeout) => {
                self.stats.timeouts += 1;
                self.kill_host();
                Err(err(
                    CameraErrorKind::Timeout,
                    op,
                    format!(
                        "no answer within {:.1} s; camera host killed",
                        timeout.as_secs_f64()
                    ),
                ))
            }
            Err(RecvTimeoutError::Disconnected) => {
                self.kill_host();
                Err(err(CameraErrorKind::Crashed, op, "camera host exited"))
            }
        }
    }

    /// A call that restarts the host and tries again after hangs, crashes
    /// and transport errors, and retries busy answers after a pause.
    fn call_recovering(
        &mut self,
        make: impl Fn() -> HostRequest,
        timeout: Duration,
    ) -> Result<HostReply, CameraError> {
        let mut recoveries = 0;
        let mut busy = 0;
        loop {
            if self.host.is_none() {
                self.restart_counted(&mut recoveries)?;
            }
            match self.call(make(), timeout) {
                Ok(r) => return Ok(r),
                Err(e) if e.kind == CameraErrorKind::Busy && busy < self.config.busy_retries => {
                    busy += 1;
                    self.stats.busy_retries += 1;
                    warn!("{e}; retrying after {:?}", self.config.busy_pause);
                    std::thread::sleep(self.config.busy_pause);
                }
                Err(e)
                    if matches!(
                        e.kind,
                        CameraErrorKind::Timeout
                            | CameraErrorKind::Crashed
                            | CameraErrorKind::Io
                            | CameraErrorKind::Disconnected
                    ) && recoveries < self.config.recover_attempts =>
                {
                    warn!("{e}; reopening the camera");
                    self.kill_host();
                    self.restart_counted(&mut recoveries)?;
                }
                Err(e) => return Err(e),
            }
        }
    }

    fn restart_counted(&mut self, recoveries: &mut u32) -> Result<(), CameraError> {
        loop {
            *recoveries += 1;
            self.stats.reopens += 1;
            match self.restart() {
                Ok(()) => return Ok(()),
                Err(e) if *recoveries < self.config.recover_attempts => {
                    warn!("reopen failed: {e}; trying again");
                    std::thread::sleep(Duration::from_millis(500));
                }
                Err(e) => return Err(e),
            }
        }
    }
}

fn op_name(req: &HostRequest) -> &'static str {
    match req {
        HostRequest::Open { .. } => "open",
        HostRequest::SetExposure { .. } => "set exposure",
        HostRequest::Capture { .. } => "capture",
        HostRequest::Health => "health",
        HostRequest::KeepAwake => "keep awake",
        HostRequest::DrainEvents => "drain events",
        HostRequest::Close => "close",
    }
}

fn unexpected(op: &str, reply: &HostReply) -> CameraError {
    err(
        CameraErrorKind::Protocol,
        op,
        format!("unexpected reply {reply:?}"),
    )
}

/// Whether a shot's files are what the configured format promises.
pub fn files_match_format(files: &[CapturedFile], format: ImageFormat) -> bool {
    let jpegs = files
        .iter()
        .filter(|f| f.format == ImageFormat::Jpeg)
        .count();
    let raws = files
        .iter()
        .filter(|f| f.format == ImageFormat::Raw)
        .count();
    match format {
        // A raw may come with sidecar files (counted as raw).
        ImageFormat::Jpeg => (jpegs, raws) == (1, 0),
        ImageFormat::Raw => jpegs == 0 && raws >= 1,
        ImageFormat::RawPlusJpeg => jpegs == 1 && raws >= 1,
    }
}

impl Camera for Gphoto2Camera {
    fn info(&self) -> CameraInfo {
        self.info.clone()
    }

    fn set_exposure(&mut self, settings: &ExposureSettings) -> Result<(), CameraError> {
        let s = *settings;
        let timeout = self.config.call_timeout;
        self.call_recovering(|| HostRequest::SetExposure { settings: s }, timeout)?;
        self.settings = Some(s);
        Ok(())
    }

    fn capture(&mut self, dest_dir: &Path, stem: &str) -> Result<Vec<CapturedFile>, CameraError> {
        let exposure = self
            .settings
            .map(|s| Duration::from_secs_f64(s.shutter.seconds()))
            .unwrap_or_default();
        let timeout = exposure + self.config.capture_timeout;
        let (dest, stem_s) = (dest_dir.to_path_buf(), stem.to_string());
        let (check_exif, delete) = (self.config.check_exif, self.config.delete_from_card);
        let expect_files = match self.config.format {
            ImageFormat::RawPlusJpeg => 2,
            _ => 1,
        };
        let reply = self.call_recovering(
            || HostRequest::Capture {
                dest_dir: dest.clone(),
                stem: stem_s.clone(),
                check_exif,
                delete_from_card: delete,
                expect_files,
            },
            timeout,
        )?;
        match reply {
            HostReply::Captured {
                files,
                target_fixed,
                camera_paths,
            } => {
                if target_fixed {
                    self.stats.target_fixes += 1;
                }
                if !files_match_format(&files, self.config.format) {
                    return Err(err(
                        CameraErrorKind::WrongFile,
                        "capture",
                        format!(
                            "expected {:?}, the camera gave {}",
                            self.config.format,
                            camera_paths.join(", ")
                        ),
                    ));
                }
                Ok(files)
            }
            other => Err(unexpected("capture", &other)),
        }
    }

    fn health(&mut self) -> Result<CameraHealth, CameraError> {
        let timeout = self.config.call_timeout;
        match self.call_recovering(|| HostRequest::Health, timeout)? {
            HostReply::Health { health } => Ok(health),
            other => Err(unexpected("health", &other)),
        }
    }

    fn drain_events(&mut self) -> Result<Vec<CameraEvent>, CameraError> {
        let timeout = self.config.call_timeout;
        match self.call_recovering(|| HostRequest::DrainEvents, timeout)? {
            HostReply::Events { events } => Ok(events),
            other => Err(unexpected("drain events", &other)),
        }
    }

    fn reopen(&mut self) -> Result<(), CameraError> {
        self.stats.reopens += 1;
        self.restart()
    }

    fn keep_awake(&mut self) -> Result<(), CameraError> {
        let timeout = self.config.call_timeout;
        self.call_recovering(|| HostRequest::KeepAwake, timeout)?;
        Ok(())
    }

    fn usb_reset(&mut self) -> Result<(), CameraError> {
        let Some((bus, address)) = crate::usb::parse_usb_port(&self.config.port) else {
            return Err(err(
                CameraErrorKind::Unsupported,
                "usb reset",
                format!("port {} is not a USB port", self.config.port),
            ));
        };
        // The host holds the device open; let it go before resetting.
        self.kill_host();
        crate::usb::reset_device(bus, address)?;
        // The body re-enumerates, usually at a new address, within seconds.
        let mut last = None;
        for _ in 0..20 {
            std::thread::sleep(Duration::from_millis(500));
            match self.restart() {
                Err(e) if e.kind == CameraErrorKind::Disconnected => last = Some(e),
                other => return other,
            }
        }
        Err(last.unwrap_or_else(|| {
            err(
                CameraErrorKind::Disconnected,
                "usb reset",
                "camera did not come back",
            )
        }))
    }
}

impl Drop for Gphoto2Camera {
    fn drop(&mut self) {
        if self.host.is_some() {
            let _ = self.call(HostRequest::Close, Duration::from_secs(5));
        }
        if let Some(mut h) = self.host.take() {
            // Give a clean close a moment, then make sure.
            for _ in 0..20 {
                if matches!(h.child.try_wait(), Ok(Some(_))) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(25));
            }
            let _ = h.child.kill();
            let _ = h.child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_checks_count_files() {
        let j = CapturedFile {
            path: "a.jpg".into(),
            format: ImageFormat::Jpeg,
        };
        let r = CapturedFile {
            path: "a.tif".into(),
            format: ImageFormat::Raw,
        };
        assert!(files_match_format(
            std::slice::from_ref(&j),
            ImageFormat::Jpeg
        ));
        assert!(!files_match_format(
            std::slice::from_ref(&j),
            ImageFormat::RawPlusJpeg
        ));
        assert!(files_match_format(
            &[r.clone(), j.clone()],
            ImageFormat::RawPlusJpeg
        ));
        assert!(!files_match_format(&[j.clone(), j], ImageFormat::Jpeg));
        assert!(!files_match_format(&[], ImageFormat::Raw));
        assert!(files_match_format(&[r], ImageFormat::Raw));
    }

    #[test]
    fn a_missing_host_is_a_clear_error() {
        let cfg = Gphoto2Config {
            model: "PTP/IP Camera".into(),
            port: "ptpip:127.0.0.1:1:1".into(),
            host: HostCommand {
                program: "/nonexistent/gphoto2-camera-host".into(),
                args: vec![],
            },
            home: None,
            open_timeout: Duration::from_secs(1),
            call_timeout: Duration::from_secs(1),
            capture_timeout: Duration::from_secs(1),
            format: ImageFormat::Jpeg,
            check_exif: true,
            delete_from_card: true,
            clear_card_on_open: true,
            busy_retries: 0,
            busy_pause: Duration::ZERO,
            recover_attempts: 0,
        };
        let e = Gphoto2Camera::open(cfg).err().expect("cannot start");
        assert_eq!(e.kind, CameraErrorKind::Crashed);
        assert!(e.detail.contains("/nonexistent/gphoto2-camera-host"), "{e}");
    }
}
