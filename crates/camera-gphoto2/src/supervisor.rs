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

use crate::protocol::{AutofocusPolicy, HostReply, HostRequest};
use devices::{
    Camera, CameraError, CameraErrorKind, CameraEvent, CameraHealth, CameraInfo, CameraOp,
    CapturedFile, ExposureSettings, ImageFormat, Interrupter, SettingCorrection,
};
use std::collections::HashSet;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex, MutexGuard};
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
    /// On reopening, delete the files this run left on the card (shots
    /// whose download or deletion a killed host never finished), by name;
    /// files that were on the card when the run began are never touched.
    pub clear_card_on_open: bool,
    /// How long a shot waits for a file once the camera reported the
    /// capture complete, and for the rest of its files once the first came.
    pub complete_grace: Duration,
    /// What this run knows of the card; shared by every camera opened from
    /// clones of this configuration.
    pub card: CardRecord,
    /// Busy answers retried per capture.
    pub busy_retries: u32,
    /// Pause before the first retry of a busy camera; each later pause
    /// doubles, up to `busy_pause_max` (an EOS body stays busy for a while
    /// after a release, longer on a slow host).
    pub busy_pause: Duration,
    /// The longest pause between busy retries.
    pub busy_pause_max: Duration,
    /// Restarts of the host (and reopen) tried per call.
    pub recover_attempts: u32,
    /// A body on autofocus: switch it to manual focus, refuse it, or shoot
    /// with autofocus.
    pub autofocus: AutofocusPolicy,
    /// Let a body that offers no card shoot to its RAM.
    pub allow_ram_target: bool,
    /// Stop the processes that hold the camera when opening finds it held.
    pub stop_holders: bool,
    /// The USB body's serial number: opens that body among several (the
    /// port may then be just `usb:`) and follows it by it.
    pub serial: Option<String>,
    /// Restart the camera host between photographs once its resident
    /// memory passes this many bytes (measured after every capture):
    /// libgphoto2 leaks in long event loops. `None`: never.
    pub host_rss_limit: Option<u64>,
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
            complete_grace: Duration::from_secs(2),
            card: CardRecord::default(),
            busy_retries: 6,
            busy_pause: Duration::from_millis(250),
            busy_pause_max: Duration::from_secs(2),
            recover_attempts: 2,
            autofocus: AutofocusPolicy::default(),
            allow_ram_target: false,
            stop_holders: false,
            serial: None,
            host_rss_limit: None,
        }
    }

    /// The pause before busy retry `n` (1, 2, ...).
    pub fn busy_pause_before(&self, n: u32) -> Duration {
        let doubled = self
            .busy_pause
            .saturating_mul(1u32 << n.saturating_sub(1).min(20));
        doubled.min(self.busy_pause_max.max(self.busy_pause))
    }

    /// Every busy pause of one call together.
    pub fn busy_pauses_total(&self) -> Duration {
        (1..=self.busy_retries)
            .map(|n| self.busy_pause_before(n))
            .sum()
    }

    /// The longest one reopening may take: start a host, open the camera,
    /// delete what the run left on the card, apply the settings again, and
    /// the pause after a reopening that failed.
    pub fn reopen_budget(&self) -> Duration {
        self.open_timeout + self.call_timeout * 2 + REOPEN_PAUSE
    }

    /// The longest a call of `op` may take in this backend, every retry of
    /// a busy camera and every reopening included, with the shutter open
    /// for `shutter` (captures): `(1 + busy_retries + recover_attempts)`
    /// tries of the call's own deadline, the busy pauses
    /// ([`Self::busy_pauses_total`]), and
    /// `max(recover_attempts, 1)` reopenings ([`Self::reopen_budget`]).
    /// Whoever waits for the backend must wait longer than this.
    pub fn call_budget(&self, op: CameraOp, shutter: Duration) -> Duration {
        let reopen = self.reopen_budget();
        let per_try = match op {
            CameraOp::Open | CameraOp::Reopen => return reopen,
            // Up to 20 reopenings while the body re-enumerates.
            CameraOp::UsbReset => return (reopen + Duration::from_millis(500)) * 20,
            CameraOp::Capture => shutter + self.capture_timeout,
            CameraOp::SetExposure
            | CameraOp::Health
            | CameraOp::DrainEvents
            | CameraOp::KeepAwake => self.call_timeout,
        };
        let tries = 1 + self.busy_retries + self.recover_attempts;
        per_try * tries + self.busy_pauses_total() + reopen * self.recover_attempts.max(1)
    }
}

/// The pause after a reopening that failed, before the next.
const REOPEN_PAUSE: Duration = Duration::from_millis(500);

/// What this run knows of the camera's card, kept outside the camera host
/// (and outside any one [`Gphoto2Camera`]) so that it outlives both: the
/// files that were on the card when the run first opened it, and the files
/// the run downloaded and left there on purpose (`delete_from_card` off).
/// Every other file on the card was left by one of the run's own shots (a
/// host killed before its download or deletion finished, a shot whose
/// events never came), and is what clearing the card deletes, by name.
#[derive(Clone, Default)]
pub struct CardRecord(Arc<Mutex<CardState>>);

#[derive(Default)]
struct CardState {
    /// The card at the run's first opening; `None` until then.
    before: Option<HashSet<String>>,
    /// Files downloaded and kept on the card on purpose.
    kept: HashSet<String>,
    /// Where the body was last seen on USB: a camera opened after a power
    /// cycle or a reset finds it again by its port path at a new address.
    usb: Option<crate::usb::UsbCamera>,
}

impl CardRecord {
    fn lock(&self) -> MutexGuard<'_, CardState> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The files among `on_card` that this run left; the first time, none:
    /// `on_card` is then the card as the run found it.
    pub fn left_by_run(&self, on_card: &[String]) -> Vec<String> {
        let mut st = self.lock();
        let Some(before) = &st.before else {
            st.before = Some(on_card.iter().cloned().collect());
            return Vec::new();
        };
        on_card
            .iter()
            .filter(|p| !before.contains(*p) && !st.kept.contains(*p))
            .cloned()
            .collect()
    }

    /// Records files downloaded and left on the card on purpose.
    pub fn keep(&self, paths: &[String]) {
        self.lock().kept.extend(paths.iter().cloned());
    }

    /// Whether the card as the run found it is known.
    pub fn started(&self) -> bool {
        self.lock().before.is_some()
    }

    /// Where the body was last seen on USB by a camera of this run.
    pub fn usb_last(&self) -> Option<crate::usb::UsbCamera> {
        self.lock().usb.clone()
    }

    fn set_usb_last(&self, cam: Option<crate::usb::UsbCamera>) {
        if cam.is_some() {
            self.lock().usb = cam;
        }
    }
}

impl PartialEq for CardRecord {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

impl std::fmt::Debug for CardRecord {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let st = self.lock();
        f.debug_struct("CardRecord")
            .field("before", &st.before.as_ref().map(|b| b.len()))
            .field("kept", &st.kept.len())
            .finish()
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
    /// Hosts restarted between photographs because their memory passed
    /// the bound.
    pub memory_restarts: u32,
    /// The host's resident memory after the last capture, KiB.
    pub host_rss_kib: u64,
}

struct Host {
    child: Child,
    stdin: ChildStdin,
    lines: Receiver<std::io::Result<String>>,
}

/// The running host's process id as the [`Interrupter`] sees it. The
/// owner clears `pid` under the lock before it reaps the child, and the
/// interrupter signals only under the lock while `pid` is set, so a signal
/// never reaches a reaped (and perhaps reused) process id.
#[derive(Default)]
struct HostSlot {
    pid: Option<u32>,
    /// Set by the interrupter: no host starts again.
    interrupted: bool,
}

fn lock_slot(slot: &Mutex<HostSlot>) -> MutexGuard<'_, HostSlot> {
    slot.lock().unwrap_or_else(|e| e.into_inner())
}

/// A tethered camera driven through libgphoto2 in a supervised child.
pub struct Gphoto2Camera {
    config: Gphoto2Config,
    host: Option<Host>,
    info: CameraInfo,
    settings: Option<ExposureSettings>,
    stats: RecoveryStats,
    usb: Option<crate::usb::UsbTracker>,
    slot: Arc<Mutex<HostSlot>>,
    /// The body stays on autofocus (as the host reported at opening).
    autofocus: bool,
    /// Settings found drifted and set back, not yet taken.
    corrections: Vec<SettingCorrection>,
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
            slot: Arc::default(),
            autofocus: false,
            corrections: Vec::new(),
        };
        cam.usb = cam.usb_tracker()?;
        cam.restart()?;
        Ok(cam)
    }

    /// How the USB body is followed across re-enumeration: from where an
    /// earlier camera of the run last saw it (its address changes when it
    /// re-enumerates), else by the configured serial number, else from the
    /// port given. `None` for a network camera, or when the bus cannot be
    /// enumerated (the port is then only not followed).
    fn usb_tracker(&mut self) -> Result<Option<crate::usb::UsbTracker>, CameraError> {
        if !self.config.port.starts_with("usb:") {
            return Ok(None);
        }
        if let Some(last) = self.config.card.usb_last() {
            return Ok(Some(crate::usb::UsbTracker::following(last)));
        }
        if let Some(serial) = self.config.serial.clone() {
            let found = crate::usb::find_cameras(crate::usb::CANON_VENDOR_ID)?;
            let body = crate::usb::find_by_serial(&found, &serial)?.clone();
            self.config.port = body.gphoto_port();
            return Ok(Some(crate::usb::UsbTracker::following(body)));
        }
        let Some((bus, address)) = crate::usb::parse_usb_port(&self.config.port) else {
            return Ok(None);
        };
        let found = crate::usb::find_cameras(crate::usb::CANON_VENDOR_ID).unwrap_or_default();
        Ok(crate::usb::UsbTracker::at(&found, bus, address))
    }

    /// What recovery was needed so far.
    pub fn stats(&self) -> RecoveryStats {
        self.stats
    }

    /// Process id of the current host, if one runs.
    pub fn host_pid(&self) -> Option<u32> {
        self.host.as_ref().map(|h| h.child.id())
    }

    fn interrupted(&self) -> bool {
        lock_slot(&self.slot).interrupted
    }

    fn spawn(&mut self) -> Result<(), CameraError> {
        // Held until the pid is recorded, so an interrupt cannot fall
        // between the start and the record.
        let slot = self.slot.clone();
        let mut slot = lock_slot(&slot);
        if slot.interrupted {
            return Err(err(
                CameraErrorKind::Crashed,
                "start camera host",
                "the camera was interrupted after a deadline passed; it is being closed",
            ));
        }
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
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(err(
                CameraErrorKind::Crashed,
                "start camera host",
                "the host's standard input or output was not piped",
            ));
        };
        slot.pid = Some(child.id());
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

    /// Stops the host: forgets its pid for the interrupter, then kills
    /// and reaps it.
    fn kill_host(&mut self) {
        if let Some(mut h) = self.host.take() {
            warn!(pid = h.child.id(), "killing the camera host");
            lock_slot(&self.slot).pid = None;
            let _ = h.child.kill();
            let _ = h.child.wait();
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
            self.config.card.set_usb_last(tracker.last().cloned());
        }
        self.spawn()?;
        let reply = self.call(
            HostRequest::Open {
                model: self.config.model.clone(),
                port: self.config.port.clone(),
                list_card: self.config.clear_card_on_open,
                autofocus: self.config.autofocus,
                allow_ram_target: self.config.allow_ram_target,
                stop_holders: self.config.stop_holders,
            },
            self.config.open_timeout,
        )?;
        match reply {
            HostReply::Opened {
                info,
                on_card,
                autofocus,
            } => {
                self.info = info;
                self.autofocus = autofocus;
                if self.config.clear_card_on_open {
                    self.clear_left_files(&on_card)?;
                }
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

    /// Deletes the files this run left on the card (see [`CardRecord`]).
    fn clear_left_files(&mut self, on_card: &[String]) -> Result<(), CameraError> {
        let left = self.config.card.left_by_run(on_card);
        if left.is_empty() {
            return Ok(());
        }
        match self.call(
            HostRequest::DeleteFiles { paths: left },
            self.config.call_timeout,
        )? {
            HostReply::Deleted { paths } => {
                self.stats.cleared_files += paths.len() as u32;
                Ok(())
            }
            other => Err(unexpected("delete files", &other)),
        }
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
                    corrections,
                } = reply
                {
                    self.corrections.extend(corrections);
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
        let mut busy_waited = Duration::ZERO;
        let capture = matches!(make(), HostRequest::Capture { .. });
        loop {
            if self.host.is_none() {
                self.restart_counted(&mut recoveries)?;
            }
            match self.call(make(), timeout) {
                Ok(r) => return Ok(r),
                // Whoever interrupted has given up on this call.
                Err(e) if self.interrupted() => return Err(e),
                Err(e) if e.kind == CameraErrorKind::Busy && busy < self.config.busy_retries => {
                    busy += 1;
                    self.stats.busy_retries += 1;
                    let pause = self.config.busy_pause_before(busy);
                    warn!("{e}; retrying after {pause:?}");
                    std::thread::sleep(pause);
                    busy_waited += pause;
                }
                Err(e) if e.kind == CameraErrorKind::Busy && capture => {
                    return Err(self.stayed_busy(&e, busy, busy_waited))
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

    /// A body still busy after every retry: with the lens on autofocus,
    /// focus not found (an EOS refuses the release with Device Busy when it
    /// finds none); otherwise a body that stays busy, for the recovery
    /// ladder.
    fn stayed_busy(&self, e: &CameraError, tries: u32, waited: Duration) -> CameraError {
        let over = format!(
            "{} retries over {:.1} s ({})",
            tries,
            waited.as_secs_f64(),
            e.detail
        );
        if self.autofocus {
            return err(
                CameraErrorKind::FocusNotFound,
                "capture",
                format!(
                    "focus not found: the body is on autofocus and refused the release through {over}; \
                     set the lens's AF/MF switch to MF and focus once by hand (a dark pattern gives \
                     autofocus no contrast), or set camera.gphoto2.autofocus = \"switch-to-manual\""
                ),
            );
        }
        err(
            CameraErrorKind::Busy,
            "capture",
            format!("the camera stayed busy after the release through {over}"),
        )
    }

    /// Restarts the host between photographs when its resident memory
    /// passed the configured bound (never during a transfer: the capture
    /// that measured it has returned).
    fn check_host_memory(&mut self) {
        let Some(pid) = self.host_pid() else {
            return;
        };
        let Some(kib) = rss_kib(pid) else {
            return;
        };
        self.stats.host_rss_kib = kib;
        let Some(limit) = self.config.host_rss_limit else {
            return;
        };
        if kib * 1024 <= limit {
            return;
        }
        warn!(
            rss_mib = kib as f64 / 1024.0,
            limit_mib = limit as f64 / (1 << 20) as f64,
            "camera host memory past its bound: restarting it between photographs"
        );
        self.stats.memory_restarts += 1;
        // A failed restart leaves no host; the next call starts one.
        if let Err(e) = self.restart() {
            warn!("restarting the camera host failed: {e}; the next call tries again");
            self.kill_host();
        }
    }

    fn restart_counted(&mut self, recoveries: &mut u32) -> Result<(), CameraError> {
        loop {
            *recoveries += 1;
            self.stats.reopens += 1;
            match self.restart() {
                Ok(()) => return Ok(()),
                Err(e) if *recoveries < self.config.recover_attempts && !self.interrupted() => {
                    warn!("reopen failed: {e}; trying again");
                    std::thread::sleep(REOPEN_PAUSE);
                }
                Err(e) => return Err(e),
            }
        }
    }
}

/// Resident memory of process `pid` in KiB (`VmRSS` of `/proc/PID/status`).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn op_name(req: &HostRequest) -> &'static str {
    match req {
        HostRequest::Open { .. } => "open",
        HostRequest::DeleteFiles { .. } => "delete files",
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

fn format_label(format: ImageFormat) -> &'static str {
    match format {
        ImageFormat::Jpeg => "JPEG",
        ImageFormat::Raw => "RAW",
        ImageFormat::RawPlusJpeg => "RAW+JPEG",
    }
}

/// Why a shot's files are not what `format` promises, if they are not: a
/// camera set to another image format than the configuration says is
/// `Misconfigured` (retrying cannot help); the right formats in the wrong
/// number is `WrongFile`.
pub fn format_error(
    files: &[CapturedFile],
    camera_paths: &[String],
    format: ImageFormat,
) -> Option<CameraError> {
    if files_match_format(files, format) {
        return None;
    }
    let has = |f: ImageFormat| files.iter().any(|x| x.format == f);
    let delivered = match (has(ImageFormat::Raw), has(ImageFormat::Jpeg)) {
        (true, true) => Some(ImageFormat::RawPlusJpeg),
        (true, false) => Some(ImageFormat::Raw),
        (false, true) => Some(ImageFormat::Jpeg),
        (false, false) => None,
    };
    let paths = camera_paths.join(", ");
    Some(match delivered {
        Some(d) if d != format => err(
            CameraErrorKind::Misconfigured,
            "capture",
            format!(
                "the configuration asks for {} but the camera delivered {} ({paths}): set the \
                 camera's image quality to {}, or camera.format to what it delivers",
                format_label(format),
                format_label(d),
                format_label(format)
            ),
        ),
        _ => err(
            CameraErrorKind::WrongFile,
            "capture",
            format!("expected {}, the camera gave {paths}", format_label(format)),
        ),
    })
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
        // A body may deliver more than one raw object per release.
        ImageFormat::Jpeg => (jpegs, raws) == (1, 0),
        ImageFormat::Raw => jpegs == 0 && raws >= 1,
        ImageFormat::RawPlusJpeg => jpegs == 1 && raws >= 1,
    }
}

impl Camera for Gphoto2Camera {
    fn info(&self) -> CameraInfo {
        self.info.clone()
    }

    fn call_budget(&self, op: CameraOp) -> Option<Duration> {
        let shutter = self
            .settings
            .map(|s| Duration::from_secs_f64(s.shutter.seconds()))
            .unwrap_or_default();
        Some(self.config.call_budget(op, shutter))
    }

    /// Kills the camera host (SIGKILL): the blocking call sees the host's
    /// output end and returns; no host starts again for this camera. The
    /// call's thread reaps the host.
    fn interrupter(&self) -> Option<Interrupter> {
        let slot = self.slot.clone();
        Some(Interrupter::new(move || {
            let mut s = lock_slot(&slot);
            s.interrupted = true;
            if let Some(pid) = s.pid.and_then(|p| libc::pid_t::try_from(p).ok()) {
                warn!(pid, "interrupting the camera: killing its host");
                // SAFETY: kill(2) on our own child, not reaped yet (see
                // `HostSlot`); it touches no memory.
                unsafe {
                    libc::kill(pid, libc::SIGKILL);
                }
            }
        }))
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
        let complete_grace = self.config.complete_grace;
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
                complete_grace,
            },
            timeout,
        )?;
        match reply {
            HostReply::Captured {
                files,
                target_fixed,
                camera_paths,
                corrections,
            } => {
                if target_fixed {
                    self.stats.target_fixes += 1;
                }
                self.corrections.extend(corrections);
                self.check_host_memory();
                if !delete {
                    // Left on the card on purpose: not the run's leftovers.
                    self.config.card.keep(&camera_paths);
                }
                match format_error(&files, &camera_paths, self.config.format) {
                    Some(e) => Err(e),
                    None => Ok(files),
                }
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

    fn take_corrections(&mut self) -> Vec<SettingCorrection> {
        std::mem::take(&mut self.corrections)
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
            lock_slot(&self.slot).pid = None;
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
            path: "a.dng".into(),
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
    fn the_budget_covers_every_retry_and_reopening() {
        let host = HostCommand {
            program: "h".into(),
            args: vec![],
        };
        let c = Gphoto2Config::with_host("m", "usb:001,002", host);
        let ms = Duration::from_millis;
        // Defaults: 1 + 6 busy retries + 2 recoveries = 9 tries, busy
        // pauses of 0.25, 0.5, 1, 2, 2, 2 s, 2 reopenings of 30 + 2 x 15 + 0.5 s.
        assert_eq!(c.busy_pause_before(1), ms(250));
        assert_eq!(c.busy_pause_before(3), ms(1000));
        assert_eq!(c.busy_pause_before(30), ms(2000));
        assert_eq!(c.busy_pauses_total(), ms(7_750));
        assert_eq!(c.reopen_budget(), ms(60_500));
        assert_eq!(
            c.call_budget(CameraOp::Capture, ms(100)),
            ms(9 * 30_100 + 7_750 + 2 * 60_500)
        );
        assert_eq!(
            c.call_budget(CameraOp::SetExposure, ms(100)),
            ms(9 * 15_000 + 7_750 + 2 * 60_500)
        );
        assert_eq!(c.call_budget(CameraOp::Open, Duration::ZERO), ms(60_500));
        // No recovery configured still allows the one reopening a call
        // makes when its host is gone.
        let c = Gphoto2Config {
            busy_retries: 0,
            recover_attempts: 0,
            ..c
        };
        assert_eq!(
            c.call_budget(CameraOp::Health, Duration::ZERO),
            ms(15_000 + 60_500)
        );
    }

    #[test]
    fn the_card_record_names_only_what_the_run_left() {
        let card = CardRecord::default();
        let p = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert!(!card.started());
        // The first opening records the card as the run found it.
        assert!(card
            .left_by_run(&p(&["/a/OLD1.JPG", "/a/OLD2.JPG"]))
            .is_empty());
        assert!(card.started());
        card.keep(&p(&["/a/KEPT.JPG"]));
        let left = card.left_by_run(&p(&["/a/OLD1.JPG", "/a/KEPT.JPG", "/a/NEW.JPG"]));
        assert_eq!(left, p(&["/a/NEW.JPG"]));
        // Clones share the record; other records are other runs.
        assert_eq!(card.clone(), card);
        assert_ne!(CardRecord::default(), card);
    }

    #[test]
    fn a_format_the_camera_does_not_deliver_is_misconfigured() {
        let j = CapturedFile {
            path: "a.jpg".into(),
            format: ImageFormat::Jpeg,
        };
        let paths = vec!["/DCIM/100CANON/IMG_0001.JPG".to_string()];
        let e = format_error(std::slice::from_ref(&j), &paths, ImageFormat::RawPlusJpeg)
            .expect("not the format asked");
        assert_eq!(e.kind, CameraErrorKind::Misconfigured);
        assert!(e.detail.contains("IMG_0001.JPG"), "{e}");
        let e = format_error(&[j.clone(), j.clone()], &paths, ImageFormat::Jpeg).expect("two");
        assert_eq!(e.kind, CameraErrorKind::WrongFile);
        assert!(format_error(&[j], &paths, ImageFormat::Jpeg).is_none());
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
            complete_grace: Duration::from_secs(1),
            card: CardRecord::default(),
            busy_retries: 0,
            busy_pause: Duration::ZERO,
            busy_pause_max: Duration::ZERO,
            recover_attempts: 0,
            autofocus: AutofocusPolicy::default(),
            allow_ram_target: false,
            stop_holders: false,
            serial: None,
            host_rss_limit: None,
        };
        let e = Gphoto2Camera::open(cfg).err().expect("cannot start");
        assert_eq!(e.kind, CameraErrorKind::Crashed);
        assert!(e.detail.contains("/nonexistent/gphoto2-camera-host"), "{e}");
    }
}
