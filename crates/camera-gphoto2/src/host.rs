//! The camera host: the child process that owns libgphoto2.
//!
//! libgphoto2 calls are not thread-safe and a hung call cannot be
//! cancelled, so one process holds one camera and runs one call at a time;
//! the supervisor kills it when a call outlives its timeout. [`serve_stdio`]
//! is its whole life: read a [`HostRequest`] line, answer a [`HostReply`]
//! line, until `close` or end of input.

use crate::exifcheck;
use crate::matching::{
    is_card_target, is_manual_focus, is_single_drive, pick_aperture, pick_iso, pick_shutter,
};
use crate::protocol::{AutofocusPolicy, HostReply, HostRequest};
use devices::{
    CameraErrorKind, CameraEvent, CameraHealth, CameraInfo, CapturedFile, ExposureSettings,
    ImageFormat, SettingCorrection,
};
use gphoto2::error::ErrorKind;
use gphoto2::widget::{RadioWidget, Widget};
use gphoto2::{Camera, Context};
use std::collections::{HashSet, VecDeque};
use std::io::{self, BufRead, Write};
use std::path::Path;
use std::time::Duration;
use tracing::{info, warn};

/// A failure inside the host, as sent to the supervisor.
#[derive(Debug)]
struct Failure {
    kind: CameraErrorKind,
    operation: String,
    detail: String,
}

fn fail(kind: CameraErrorKind, operation: &str, detail: impl Into<String>) -> Failure {
    Failure {
        kind,
        operation: operation.into(),
        detail: detail.into(),
    }
}

/// Maps a libgphoto2 error to the kind that decides the recovery.
pub fn classify(kind: &ErrorKind) -> CameraErrorKind {
    match kind {
        ErrorKind::CameraBusy => CameraErrorKind::Busy,
        ErrorKind::NoSpace | ErrorKind::NoMemory => CameraErrorKind::CardFull,
        ErrorKind::Timeout => CameraErrorKind::Io,
        // libgphoto2's unspecified error is what a dropped transport gives.
        ErrorKind::Other => CameraErrorKind::Io,
        ErrorKind::Io
        | ErrorKind::IoRead
        | ErrorKind::IoWrite
        | ErrorKind::IoUpdate
        | ErrorKind::IoSerialSpeed
        | ErrorKind::IoUsbClearHalt
        | ErrorKind::IoLock
        | ErrorKind::IoUsbClaim
        | ErrorKind::CorruptedData => CameraErrorKind::Io,
        ErrorKind::IoUsbFind | ErrorKind::ModelNotFound | ErrorKind::UnknownPort => {
            CameraErrorKind::Disconnected
        }
        ErrorKind::NotSupported => CameraErrorKind::Unsupported,
        _ => CameraErrorKind::Protocol,
    }
}

fn gp(operation: &str) -> impl Fn(gphoto2::Error) -> Failure + '_ {
    move |e| fail(classify(&e.kind()), operation, e.to_string())
}

/// The open camera and what the host remembers about it.
struct Session {
    context: Context,
    camera: Option<Camera>,
    asked: Option<ExposureSettings>,
    seen: RecentFiles,
    /// What each setting that matters must read back as after a shot:
    /// widget names and the choice (shutter, ISO, aperture as set; focus
    /// mode and drive mode as made at opening).
    keep: Vec<(&'static [&'static str], String)>,
    /// Corrections made since the last shot's reply.
    pending: Vec<SettingCorrection>,
    /// The body stays on autofocus (the policy allows it).
    autofocus: bool,
    /// Shots may go to the body's RAM (it offers no card).
    allow_ram: bool,
}

const SHUTTER: &[&str] = &["shutterspeed", "shutterspeed2"];
const ISO: &[&str] = &["iso", "isospeed"];
const APERTURE: &[&str] = &["aperture", "f-number"];
const FOCUS_MODE: &[&str] = &["focusmode"];
const DRIVE_MODE: &[&str] = &["drivemode"];
const CAPTURE_TARGET: &[&str] = &["capturetarget"];

/// Tells libgphoto2's ptp2 driver to capture to the card (its
/// `capturetarget` setting, kept in `~/.gphoto/settings`): the driver
/// reads it when it opens a Canon and sets the body's destination from it,
/// so the card survives every reopening (the widget alone does not).
fn set_ptp2_capture_target_card() {
    use std::ffi::CString;
    let (Ok(mut id), Ok(mut key), Ok(mut value)) = (
        CString::new("ptp2").map(CString::into_bytes_with_nul),
        CString::new("capturetarget").map(CString::into_bytes_with_nul),
        CString::new("card").map(CString::into_bytes_with_nul),
    ) else {
        return;
    };
    // SAFETY: three NUL-terminated buffers owned here and alive for the
    // call; libgphoto2 copies them (its prototype lacks `const` only).
    let r = unsafe {
        gphoto2::libgphoto2_sys::gp_setting_set(
            id.as_mut_ptr().cast(),
            key.as_mut_ptr().cast(),
            value.as_mut_ptr().cast(),
        )
    };
    if r < 0 {
        warn!(
            code = r,
            "could not store libgphoto2's ptp2 capturetarget setting"
        );
    }
}

/// Camera paths downloaded lately: a name seen again means the camera handed
/// back an old file. Bounded, so a long session does not grow the host; it
/// keeps 64-bit hashes of the paths, not the paths, so that filling it up
/// costs ~100 KiB rather than ~0.5 MiB (which a 5,000-shot soak showed as a
/// steady creep of the host's memory).
#[derive(Default)]
struct RecentFiles {
    set: HashSet<u64>,
    order: VecDeque<u64>,
}

impl RecentFiles {
    const KEEP: usize = 4096;

    /// Records `path`; false if it was already there.
    fn insert(&mut self, path: &str) -> bool {
        use std::hash::{BuildHasher, Hasher};
        // A fixed-key hasher: the same path always gives the same key.
        let mut h =
            std::hash::BuildHasherDefault::<std::collections::hash_map::DefaultHasher>::default()
                .build_hasher();
        h.write(path.as_bytes());
        let key = h.finish();
        if !self.set.insert(key) {
            return false;
        }
        self.order.push_back(key);
        if self.order.len() > Self::KEEP {
            if let Some(old) = self.order.pop_front() {
                self.set.remove(&old);
            }
        }
        true
    }
}

impl Session {
    fn camera(&self, operation: &str) -> Result<&Camera, Failure> {
        self.camera
            .as_ref()
            .ok_or_else(|| fail(CameraErrorKind::Disconnected, operation, "camera not open"))
    }

    /// The processes holding the camera at `port` when opening failed
    /// with `e`, and what to tell the operator; `None` when nobody holds it.
    fn holders(port: &str, e: &gphoto2::Error) -> Option<(Vec<crate::usb::Holder>, String)> {
        if let Some((bus, address)) = crate::usb::parse_usb_port(port) {
            if e.kind() != ErrorKind::IoUsbClaim {
                return None;
            }
            let node = crate::usb::device_node(bus, address);
            let holders = crate::usb::holders_of(&node);
            let advice = crate::usb::claim_advice(&node, &holders);
            return Some((holders, advice));
        }
        let (ip, p) = crate::usb::parse_ptpip_port(port)?;
        let holders = crate::usb::socket_holders(ip, p);
        if holders.is_empty() {
            return None;
        }
        let advice = crate::usb::socket_advice(port, &holders);
        Some((holders, advice))
    }

    fn open(&mut self, model: &str, port: &str, opts: &OpenOptions) -> Result<HostReply, Failure> {
        self.camera = None;
        self.keep.clear();
        self.pending.clear();
        self.autofocus = false;
        self.allow_ram = opts.allow_ram_target;
        if !opts.allow_ram_target {
            set_ptp2_capture_target_card();
        }
        let desc = gphoto2::list::CameraDescriptor {
            model: model.to_string(),
            port: port.to_string(),
        };
        let mut tried_stopping = false;
        let camera = loop {
            // libgphoto2 connects at the first call after the camera is
            // made: the storage list makes that happen here, where a
            // refused connection is an opening that failed.
            let opened = self
                .context
                .get_camera(&desc)
                .wait()
                .and_then(|c| c.storages().wait().map(|_| c));
            match opened {
                Ok(c) => break c,
                Err(e) => {
                    let Some((holders, advice)) = Self::holders(port, &e) else {
                        return Err(gp("open")(e));
                    };
                    if opts.stop_holders && !holders.is_empty() && !tried_stopping {
                        tried_stopping = true;
                        let left = crate::usb::stop_holders(&holders, Duration::from_secs(3));
                        if left.is_empty() {
                            warn!("{advice}: stopped them (camera.gphoto2.stop_holders); opening again");
                            continue;
                        }
                    }
                    // Held by another process: retrying cannot help, the
                    // operator must free it; say by whom and how.
                    return Err(fail(
                        CameraErrorKind::Misconfigured,
                        "open",
                        format!("{e}: {advice}"),
                    ));
                }
            }
        };
        info!(model, port, "camera open");
        self.camera = Some(camera);
        self.card_target_at_open()?;
        self.autofocus = self.focus_at_open(opts.autofocus)?;
        self.drive_at_open()?;
        let info = CameraInfo {
            model: model.to_string(),
            port: port.to_string(),
        };
        let on_card = if opts.list_card {
            self.list_card()?
        } else {
            Vec::new()
        };
        Ok(HostReply::Opened {
            info,
            on_card,
            autofocus: self.autofocus,
        })
    }

    /// Puts the capture target on the card, or refuses a body that offers
    /// none (no card in it) unless shots to RAM are allowed.
    fn card_target_at_open(&mut self) -> Result<(), Failure> {
        let Some(widget) = self.radio(CAPTURE_TARGET) else {
            // Generic PTP bodies always write to the card.
            return Ok(());
        };
        let choices: Vec<String> = widget.choices_iter().collect();
        if !choices.iter().any(|c| is_card_target(c)) {
            if self.allow_ram {
                warn!("the body offers no card as capture target: shooting to its RAM");
                return Ok(());
            }
            return Err(fail(
                CameraErrorKind::Misconfigured,
                "open",
                format!(
                    "the body offers no memory card as capture target (choices: {}): is a card in it? \
                     Shots held in its RAM are lost when their download fails; put a card in, or set \
                     camera.gphoto2.allow_ram_target = true",
                    choices.join(", ")
                ),
            ));
        }
        self.ensure_card_target()?;
        Ok(())
    }

    /// A body on autofocus: switched to manual focus, refused, or allowed
    /// (true: it stays on AF).
    fn focus_at_open(&mut self, policy: AutofocusPolicy) -> Result<bool, Failure> {
        let Some(widget) = self.radio(FOCUS_MODE) else {
            return Ok(false);
        };
        let mode = widget.choice();
        if is_manual_focus(&mode) {
            self.keep.push((FOCUS_MODE, mode));
            return Ok(false);
        }
        let choices: Vec<String> = widget.choices_iter().collect();
        match policy {
            AutofocusPolicy::Allow => {
                warn!(mode, "the body is on autofocus (allowed): each release waits for focus");
                Ok(true)
            }
            AutofocusPolicy::Refuse => Err(fail(
                CameraErrorKind::Misconfigured,
                "open",
                format!(
                    "the body is on autofocus ({mode}): set the lens's AF/MF switch to MF and focus \
                     once by hand (a dark pattern gives autofocus nothing to find), or set \
                     camera.gphoto2.autofocus = \"allow\""
                ),
            )),
            AutofocusPolicy::SwitchToManual => {
                let manual = choices.iter().find(|c| is_manual_focus(c)).cloned();
                let switched = manual.as_ref().is_some_and(|m| {
                    self.set_choice(FOCUS_MODE, "set focusmode", m).is_ok()
                });
                match manual {
                    Some(m) if switched => {
                        warn!(was = mode, "the body was on autofocus: switched to {m}");
                        self.keep.push((FOCUS_MODE, m));
                        Ok(false)
                    }
                    _ => Err(fail(
                        CameraErrorKind::Misconfigured,
                        "open",
                        format!(
                            "the body is on autofocus ({mode}) and does not let the host switch it \
                             to manual focus (choices: {}; its lens switch owns it): set the lens's \
                             AF/MF switch to MF and focus once by hand, or set camera.gphoto2.autofocus = \
                             \"allow\" to shoot with autofocus (a dark pattern may find no focus)",
                            choices.join(", ")
                        ),
                    )),
                }
            }
        }
    }

    /// One photograph per release: a body in another drive mode (a burst,
    /// a self-timer) is set to single shots.
    fn drive_at_open(&mut self) -> Result<(), Failure> {
        let Some(widget) = self.radio(DRIVE_MODE) else {
            return Ok(());
        };
        let mode = widget.choice();
        if is_single_drive(&mode) {
            self.keep.push((DRIVE_MODE, mode));
            return Ok(());
        }
        let single = widget.choices_iter().find(|c| is_single_drive(c));
        let Some(single) = single else {
            return Err(fail(
                CameraErrorKind::Misconfigured,
                "open",
                format!("the body's drive mode is {mode} and it offers no single-shot mode: set it to single shots"),
            ));
        };
        self.set_choice(DRIVE_MODE, "set drivemode", &single)?;
        self.pending.push(SettingCorrection {
            setting: "drivemode".into(),
            found: mode,
            restored: single.clone(),
        });
        self.keep.push((DRIVE_MODE, single));
        Ok(())
    }

    /// Sets the widget found under `names` to `choice` and reads it back.
    fn set_choice(&self, names: &[&str], op: &str, choice: &str) -> Result<(), Failure> {
        let camera = self.camera(op)?;
        let widget = self.radio(names).ok_or_else(|| {
            fail(
                CameraErrorKind::Unsupported,
                op,
                format!("no {} widget", names.join("/")),
            )
        })?;
        widget.set_choice(choice).map_err(gp(op))?;
        camera.set_config(&widget).wait().map_err(gp(op))?;
        let back = self.radio(names).map(|w| w.choice()).unwrap_or_default();
        if back != choice {
            return Err(fail(
                CameraErrorKind::Protocol,
                op,
                format!("set {choice}, camera reports {back}"),
            ));
        }
        Ok(())
    }

    /// Reads back every setting that matters and sets back what drifted,
    /// recording each correction.
    fn reassert_settings(&mut self) -> Result<(), Failure> {
        for (names, want) in self.keep.clone() {
            let Some(widget) = self.radio(names) else {
                continue;
            };
            let found = widget.choice();
            if found == want {
                continue;
            }
            warn!(
                setting = names[0],
                found, want, "setting drifted; setting it back"
            );
            self.set_choice(names, &format!("set {}", names[0]), &want)?;
            self.pending.push(SettingCorrection {
                setting: names[0].to_string(),
                found,
                restored: want,
            });
        }
        Ok(())
    }

    /// Every file under the storage folders, as camera paths: the
    /// supervisor decides which of them this run left behind.
    fn list_card(&self) -> Result<Vec<String>, Failure> {
        let camera = self.camera("list card")?;
        let fs = camera.fs();
        let mut stack = vec!["/".to_string()];
        let mut paths = Vec::new();
        while let Some(folder) = stack.pop() {
            let base = folder.trim_end_matches('/');
            let files = fs.list_files(&folder).wait().map_err(gp("list files"))?;
            paths.extend(files.map(|f| format!("{base}/{f}")));
            let subs = fs
                .list_folders(&folder)
                .wait()
                .map_err(gp("list folders"))?;
            stack.extend(subs.map(|s| format!("{base}/{s}")));
        }
        Ok(paths)
    }

    /// Deletes the files at `paths`; a file already gone is skipped (its
    /// deletion may have been done by a host killed before it answered).
    fn delete_files(&self, paths: &[String]) -> Result<HostReply, Failure> {
        let camera = self.camera("delete files")?;
        let fs = camera.fs();
        let mut deleted = Vec::new();
        for path in paths {
            let (folder, name) = match path.rsplit_once('/') {
                Some(("", name)) => ("/", name),
                Some((folder, name)) => (folder, name),
                None => ("/", path.as_str()),
            };
            match fs.delete_file(folder, name).wait() {
                Ok(()) => {
                    warn!(path, "deleted a file this run left on the card");
                    deleted.push(path.clone());
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::FileNotFound | ErrorKind::DirectoryNotFound
                    ) => {}
                Err(e) => return Err(gp("delete from card")(e)),
            }
        }
        Ok(HostReply::Deleted { paths: deleted })
    }

    fn radio(&self, names: &[&str]) -> Option<RadioWidget> {
        let camera = self.camera.as_ref()?;
        names
            .iter()
            .find_map(|n| camera.config_key::<RadioWidget>(n).wait().ok())
    }

    fn set_radio(
        &self,
        names: &[&str],
        what: &str,
        pick: impl Fn(&[String]) -> Option<String>,
    ) -> Result<String, Failure> {
        let op = format!("set {what}");
        let camera = self.camera(&op)?;
        let widget = self.radio(names).ok_or_else(|| {
            fail(
                CameraErrorKind::Unsupported,
                &op,
                format!("no {} widget", names.join("/")),
            )
        })?;
        let choices: Vec<String> = widget.choices_iter().collect();
        let choice = pick(&choices).ok_or_else(|| {
            fail(
                CameraErrorKind::Unsupported,
                &op,
                format!("no matching choice among {}", choices.join(", ")),
            )
        })?;
        if widget.choice() != choice {
            widget.set_choice(&choice).map_err(gp(&op))?;
            camera.set_config(&widget).wait().map_err(gp(&op))?;
            // Read back: some bodies refuse a value without an error.
            let back = self.radio(names).map(|w| w.choice()).unwrap_or_default();
            if back != choice {
                return Err(fail(
                    CameraErrorKind::Protocol,
                    &op,
                    format!("set {choice}, camera reports {back}"),
                ));
            }
        }
        Ok(choice)
    }

    fn set_exposure(&mut self, s: &ExposureSettings) -> Result<HostReply, Failure> {
        let shutter = self.set_radio(SHUTTER, "shutterspeed", |c| pick_shutter(c, s.shutter))?;
        let iso = self.set_radio(ISO, "iso", |c| pick_iso(c, s.iso))?;
        let aperture = self.set_radio(APERTURE, "aperture", |c| {
            pick_aperture(c, s.aperture as f64)
        })?;
        self.keep
            .retain(|(n, _)| ![SHUTTER, ISO, APERTURE].contains(n));
        self.keep
            .extend([(SHUTTER, shutter), (ISO, iso), (APERTURE, aperture)]);
        self.asked = Some(*s);
        Ok(HostReply::Done)
    }

    /// Sets the capture target back to the card if it drifted to internal
    /// RAM (where shots vanish once downloaded or lost); true when fixed.
    fn ensure_card_target(&self) -> Result<Option<(String, String)>, Failure> {
        let Some(widget) = self.radio(CAPTURE_TARGET) else {
            // Generic PTP bodies always write to the card.
            return Ok(None);
        };
        let was = widget.choice();
        if is_card_target(&was) || self.allow_ram {
            return Ok(None);
        }
        let camera = self.camera("set capturetarget")?;
        let card = widget
            .choices_iter()
            .find(|c| is_card_target(c))
            .ok_or_else(|| {
                fail(
                    CameraErrorKind::Unsupported,
                    "set capturetarget",
                    "no card choice",
                )
            })?;
        warn!(
            was = widget.choice(),
            "capture target drifted off the card; setting it back"
        );
        widget.set_choice(&card).map_err(gp("set capturetarget"))?;
        camera
            .set_config(&widget)
            .wait()
            .map_err(gp("set capturetarget"))?;
        Ok(Some((was, card)))
    }

    /// Puts the capture target on the card again even though the widget
    /// already says so: libgphoto2's Canon widget shows its own setting, not
    /// the body's destination (0xD11C), so a body that drifted to RAM is only
    /// seen when a shot arrives from RAM. Choosing another value first marks
    /// the widget changed, so libgphoto2 writes the card target to the body.
    fn force_card_target(&self) -> Result<String, Failure> {
        let op = "set capturetarget";
        let camera = self.camera(op)?;
        let widget = self
            .radio(&["capturetarget"])
            .ok_or_else(|| fail(CameraErrorKind::Unsupported, op, "no capturetarget widget"))?;
        let choices: Vec<String> = widget.choices_iter().collect();
        let card = choices
            .iter()
            .find(|c| is_card_target(c))
            .ok_or_else(|| fail(CameraErrorKind::Unsupported, op, "no card choice"))?;
        if let Some(other) = choices.iter().find(|c| !is_card_target(c)) {
            widget.set_choice(other).map_err(gp(op))?;
        }
        widget.set_choice(card).map_err(gp(op))?;
        camera.set_config(&widget).wait().map_err(gp(op))?;
        Ok(card.clone())
    }

    fn capture(
        &mut self,
        dest_dir: &Path,
        stem: &str,
        shot: &ShotAsked,
    ) -> Result<HostReply, Failure> {
        if let Some((found, restored)) = self.ensure_card_target()? {
            self.pending.push(SettingCorrection {
                setting: "capturetarget".into(),
                found,
                restored,
            });
        }
        let target_fixed =
            !self.pending.is_empty() && self.pending.iter().any(|c| c.setting == "capturetarget");
        let asked = self.asked;
        let autofocus = self.autofocus;
        let camera = self
            .camera
            .as_ref()
            .ok_or_else(|| fail(CameraErrorKind::Disconnected, "capture", "camera not open"))?;
        // Trigger and collect the file-added events rather than
        // capture_image(): libgphoto2 reports only the last file of a
        // RAW+JPEG shot there, and its folder cache hides the other.
        trigger(camera, autofocus)?;
        let added = wait_for_files(camera, shot)?;
        let folder = added[0].0.clone();
        // libgphoto2 files a shot fetched from the body's RAM (a Canon whose
        // destination drifted off the card) in its virtual root, named
        // `captNNNN`: it is downloaded like any other, is not on the card,
        // and the target is put back on the card for the next shot.
        let from_ram = folder == "/";
        let mut target_fixed = target_fixed;
        if from_ram && !self.allow_ram {
            // Put back at once, before anything of this shot can fail: the
            // next shot must go to the card whatever becomes of this one.
            warn!("shot came from the camera's RAM: capture target drifted off the card");
            let card = self.force_card_target()?;
            self.pending.push(SettingCorrection {
                setting: "capturetarget".into(),
                found: "Internal RAM (the shot came from the body's RAM; downloaded)".into(),
                restored: card,
            });
            target_fixed = true;
        }
        let camera = self
            .camera
            .as_ref()
            .ok_or_else(|| fail(CameraErrorKind::Disconnected, "capture", "camera not open"))?;
        let seen = &mut self.seen;
        let names = names_in(&added, &folder);
        let fs = camera.fs();
        std::fs::create_dir_all(dest_dir).map_err(|e| {
            fail(
                CameraErrorKind::Io,
                "download",
                format!("{}: {e}", dest_dir.display()),
            )
        })?;
        let mut files = Vec::new();
        let mut camera_paths = Vec::new();
        for n in &names {
            let full = format!("{folder}/{n}");
            // RAM shots are fresh transfers whose names restart with each
            // connection, so they are not checked against earlier names.
            if !from_ram && !seen.insert(&full) {
                return Err(fail(
                    CameraErrorKind::WrongFile,
                    "capture",
                    format!("{full} was already downloaded in this session"),
                ));
            }
            let ext = download(
                &fs,
                &folder,
                n,
                dest_dir,
                stem,
                from_ram.then_some(files.len()),
            )?;
            let format = if ext == "jpg" || ext == "jpeg" {
                ImageFormat::Jpeg
            } else {
                ImageFormat::Raw
            };
            let dest = dest_dir.join(format!("{stem}.{ext}"));
            if format == ImageFormat::Jpeg && shot.check_exif {
                if let Some(asked) = &asked {
                    let ex = exifcheck::read_exposure(&dest).map_err(|e| {
                        fail(CameraErrorKind::WrongFile, "check exif", e.to_string())
                    })?;
                    exifcheck::check(&ex, asked).map_err(|e| {
                        fail(
                            CameraErrorKind::WrongFile,
                            "check exif",
                            format!("{}: {e}", dest.display()),
                        )
                    })?;
                }
            }
            files.push(CapturedFile { path: dest, format });
            camera_paths.push(full);
        }
        if shot.delete_from_card && !from_ram {
            for n in &names {
                fs.delete_file(&folder, n)
                    .wait()
                    .map_err(gp("delete from card"))?;
            }
        }
        self.reassert_settings()?;
        Ok(HostReply::Captured {
            files,
            camera_paths,
            target_fixed,
            corrections: std::mem::take(&mut self.pending),
        })
    }

    fn text(&self, name: &str) -> Option<String> {
        let camera = self.camera.as_ref()?;
        match camera.config_key::<Widget>(name).wait().ok()? {
            Widget::Text(t) => Some(t.value()),
            Widget::Radio(r) => Some(r.choice()),
            Widget::Range(r) => Some(format!("{}", r.value())),
            _ => None,
        }
    }

    fn health(&self) -> Result<HostReply, Failure> {
        let camera = self.camera("health")?;
        let battery_percent = self
            .text("batterylevel")
            .and_then(|t| t.trim().trim_end_matches('%').trim().parse::<f64>().ok())
            .filter(|v| v.is_finite() && (0.0..=100.0).contains(v))
            .map(|v| v.round() as u8);
        let storages = camera.storages().wait().map_err(gp("storage info"))?;
        // gphoto2's `free_kb` already multiplies libgphoto2's kilobytes out to bytes.
        let free_bytes = storages
            .iter()
            .filter_map(|s| s.free_kb())
            .reduce(|a, b| a + b);
        let available_shots = self
            .text("availableshots")
            .and_then(|t| t.trim().parse::<f64>().ok())
            .map(|v| v.max(0.0) as u32)
            .or_else(|| {
                storages
                    .iter()
                    .filter_map(|s| s.free_images())
                    .reduce(|a, b| a + b)
                    .map(|v| v.min(u32::MAX as u64) as u32)
            });
        Ok(HostReply::Health {
            health: CameraHealth {
                battery_percent,
                free_bytes,
                available_shots,
            },
        })
    }

    fn drain_events(&self) -> Result<HostReply, Failure> {
        let camera = self.camera("drain events")?;
        let mut events = Vec::new();
        for _ in 0..100 {
            let ev = camera
                .wait_event(Duration::from_millis(5))
                .wait()
                .map_err(gp("drain events"))?;
            events.push(match ev {
                gphoto2::camera::CameraEvent::Timeout => break,
                gphoto2::camera::CameraEvent::NewFile(p) => CameraEvent::ObjectAdded {
                    name: format!("{}/{}", p.folder(), p.name()),
                },
                gphoto2::camera::CameraEvent::CaptureComplete => CameraEvent::CaptureComplete,
                gphoto2::camera::CameraEvent::Unknown(s) => CameraEvent::Other(s),
                gphoto2::camera::CameraEvent::NewFolder(p) => {
                    CameraEvent::Other(format!("folder added {}/{}", p.folder(), p.name()))
                }
                gphoto2::camera::CameraEvent::FileChanged(p) => {
                    CameraEvent::Other(format!("file changed {}/{}", p.folder(), p.name()))
                }
            });
        }
        Ok(HostReply::Events { events })
    }

    fn handle(&mut self, req: HostRequest) -> Result<HostReply, Failure> {
        match req {
            HostRequest::Open {
                model,
                port,
                list_card,
                autofocus,
                allow_ram_target,
                stop_holders,
            } => self.open(
                &model,
                &port,
                &OpenOptions {
                    list_card,
                    autofocus,
                    allow_ram_target,
                    stop_holders,
                },
            ),
            HostRequest::DeleteFiles { paths } => self.delete_files(&paths),
            HostRequest::SetExposure { settings } => self.set_exposure(&settings),
            HostRequest::Capture {
                dest_dir,
                stem,
                check_exif,
                delete_from_card,
                expect_files,
                complete_grace,
            } => self.capture(
                &dest_dir,
                &stem,
                &ShotAsked {
                    check_exif,
                    delete_from_card,
                    expect_files: expect_files.max(1) as usize,
                    complete_grace,
                },
            ),
            HostRequest::Health => self.health(),
            HostRequest::KeepAwake => {
                // The storage info is read from the body every time (property
                // reads are served from libgphoto2's cache for 2 s), so it
                // is a real transaction and resets the auto-power-off timer.
                // The config read also lets libgphoto2 send a Canon EOS its
                // KeepDeviceOn.
                let camera = self.camera("keep awake")?;
                camera.storages().wait().map_err(gp("keep awake"))?;
                self.text("batterylevel");
                Ok(HostReply::Done)
            }
            HostRequest::DrainEvents => self.drain_events(),
            HostRequest::Close => {
                self.camera = None;
                Ok(HostReply::Done)
            }
        }
    }
}

/// The extension of a downloaded file by its first bytes (JPEG, CR2, CR3,
/// another TIFF-based raw), when the camera's name for it cannot be
/// trusted. A TIFF-based raw other than CR2 is named `.dng` (what the
/// simulator serves); the product reads raws by their content whatever
/// their name.
fn sniff_extension(path: &Path) -> Option<String> {
    use std::io::Read;
    let mut head = [0u8; 12];
    let n = std::fs::File::open(path).ok()?.read(&mut head).ok()?;
    let head = &head[..n];
    let tiff = head.starts_with(b"II*\0") || head.starts_with(b"MM\0*");
    Some(
        if head.starts_with(&[0xFF, 0xD8]) {
            "jpg"
        } else if tiff && head.get(8..10) == Some(b"CR") {
            "cr2"
        } else if tiff {
            "dng"
        } else if head.get(4..8) == Some(b"ftyp") && head.get(8..11) == Some(b"crx") {
            "cr3"
        } else {
            return None;
        }
        .to_string(),
    )
}

/// What an open request asks of the host.
struct OpenOptions {
    list_card: bool,
    autofocus: AutofocusPolicy,
    allow_ram_target: bool,
    stop_holders: bool,
}

/// What a capture request asks of the host.
struct ShotAsked {
    check_exif: bool,
    delete_from_card: bool,
    /// Files the shot makes (at least 1).
    expect_files: usize,
    complete_grace: Duration,
}

/// The names of the files added in `folder`, sorted, each once.
fn names_in(added: &[(String, String)], folder: &str) -> Vec<String> {
    let mut names: Vec<String> = added
        .iter()
        .filter(|(f, _)| f == folder)
        .map(|(_, n)| n.clone())
        .collect();
    names.sort();
    names.dedup();
    names
}

/// Releases the shutter. libgphoto2 reports PTP Store Full as an
/// unspecified error, so a failed release asks the storage info whether the
/// card is full; a busy body on autofocus may have found no focus.
fn trigger(camera: &Camera, autofocus: bool) -> Result<(), Failure> {
    if let Err(e) = camera.trigger_capture().wait() {
        // libgphoto2 reports PTP Store Full as an unspecified error;
        // the storage info tells a full card from a broken link.
        let full = camera
            .storages()
            .wait()
            .map(|st| !st.is_empty() && st.iter().all(|s| s.free_images() == Some(0)))
            .unwrap_or(false);
        if full {
            return Err(fail(
                CameraErrorKind::CardFull,
                "capture",
                format!("card full ({e})"),
            ));
        }
        let mut f = gp("capture")(e);
        if autofocus && f.kind == CameraErrorKind::Busy {
            // An EOS on AF that finds no focus refuses the full press
            // with Device Busy, as it does while still writing a shot.
            f.detail
                .push_str(" (the lens is on autofocus: focus may not have been found)");
        }
        return Err(f);
    }
    Ok(())
}

/// Downloads `name` of `folder` to `<stem>.<ext>` in `dest_dir` and
/// returns the extension: the camera's, or, for the `ram_index`-th file of
/// a shot from the body's RAM (which libgphoto2 names `captNNNN.jpg`
/// whatever it is), the one its bytes say.
fn download(
    fs: &gphoto2::filesys::CameraFS<'_>,
    folder: &str,
    name: &str,
    dest_dir: &Path,
    stem: &str,
    ram_index: Option<usize>,
) -> Result<String, Failure> {
    let named = name
        .rsplit_once('.')
        .map_or("", |(_, e)| e)
        .to_ascii_lowercase();
    let ext = if let Some(k) = ram_index {
        let tmp = dest_dir.join(format!("{stem}.ram-{k}"));
        fs.download_to(folder, name, &tmp)
            .wait()
            .map_err(gp("download"))?;
        let ext = sniff_extension(&tmp).unwrap_or(named);
        let dest = dest_dir.join(format!("{stem}.{ext}"));
        std::fs::rename(&tmp, &dest).map_err(|e| {
            fail(
                CameraErrorKind::Io,
                "download",
                format!("{}: {e}", dest.display()),
            )
        })?;
        ext
    } else {
        let dest = dest_dir.join(format!("{stem}.{named}"));
        fs.download_to(folder, name, &dest)
            .wait()
            .map_err(gp("download"))?;
        named
    };
    Ok(ext)
}

/// Collects the files a triggered shot adds, as (folder, name), from the
/// camera's events. A camera that reports the capture complete and adds no
/// file within the grace is misconfigured (shooting to a target the host
/// cannot see, or to no file at all); a shot whose first files came but
/// not all ends after the same grace with what it has, which the
/// supervisor then finds is not the format asked.
fn wait_for_files(camera: &Camera, shot: &ShotAsked) -> Result<Vec<(String, String)>, Failure> {
    let started = std::time::Instant::now();
    let mut added: Vec<(String, String)> = Vec::new();
    let mut complete_at = None;
    let mut last_added = started;
    loop {
        let ev = camera
            .wait_event(Duration::from_millis(100))
            .wait()
            .map_err(gp("capture"))?;
        let quiet = matches!(ev, gphoto2::camera::CameraEvent::Timeout);
        match ev {
            gphoto2::camera::CameraEvent::NewFile(p) => {
                added.push((p.folder().to_string(), p.name().to_string()));
                last_added = std::time::Instant::now();
            }
            gphoto2::camera::CameraEvent::CaptureComplete => {
                complete_at.get_or_insert_with(std::time::Instant::now);
            }
            _ => {}
        }
        let all_in = added.len() >= shot.expect_files;
        if all_in && complete_at.is_some() {
            break;
        }
        // Canon EOS bodies send no CaptureComplete: a quiet moment once the
        // expected files are in ends the shot there.
        if quiet && !added.is_empty() && (all_in || complete_at.is_some()) {
            break;
        }
        if !added.is_empty() && last_added.elapsed() > shot.complete_grace {
            break;
        }
        if let Some(at) = complete_at.filter(|_| added.is_empty()) {
            if at.elapsed() > shot.complete_grace {
                return Err(fail(
                    CameraErrorKind::Misconfigured,
                    "capture",
                    format!(
                        "the camera reported the capture complete but added no file within \
                         {:.1} s: check the capture target (card, not RAM) and the image format",
                        shot.complete_grace.as_secs_f64()
                    ),
                ));
            }
        }
        // The supervisor's deadline is the real limit; this one only
        // keeps an orphaned host from spinning for ever.
        if started.elapsed() > Duration::from_secs(600) {
            return Err(fail(
                CameraErrorKind::Timeout,
                "capture",
                "no capture events in 600 s",
            ));
        }
    }
    Ok(added)
}

/// Serves requests from `input` to `output` until `close` or end of input.
pub fn serve(input: impl BufRead, mut output: impl Write) -> io::Result<()> {
    let context =
        Context::new().map_err(|e| io::Error::other(format!("libgphoto2 context: {e}")))?;
    let mut session = Session {
        context,
        camera: None,
        asked: None,
        seen: RecentFiles::default(),
        keep: Vec::new(),
        pending: Vec::new(),
        autofocus: false,
        allow_ram: false,
    };
    for line in input.lines() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let (reply, close) = match serde_json::from_str::<HostRequest>(&line) {
            Ok(req) => {
                let close = req == HostRequest::Close;
                let reply = match session.handle(req) {
                    Ok(r) => r,
                    Err(f) => {
                        // A broken transport leaves libgphoto2's camera
                        // unusable; drop it so the next open starts clean.
                        if matches!(f.kind, CameraErrorKind::Io | CameraErrorKind::Disconnected) {
                            session.camera = None;
                        }
                        HostReply::Failed {
                            kind: f.kind,
                            operation: f.operation,
                            detail: f.detail,
                            corrections: std::mem::take(&mut session.pending),
                        }
                    }
                };
                (reply, close)
            }
            Err(e) => (
                HostReply::Failed {
                    kind: CameraErrorKind::Protocol,
                    operation: "parse request".into(),
                    detail: format!("{e}: {line}"),
                    corrections: Vec::new(),
                },
                false,
            ),
        };
        let text = serde_json::to_string(&reply).map_err(io::Error::other)?;
        writeln!(output, "{text}")?;
        output.flush()?;
        if close {
            break;
        }
    }
    Ok(())
}

/// Runs the host on stdin/stdout, as the supervisor starts it.
///
/// The protocol gets a private copy of stdout and fd 1 is pointed at stderr,
/// so nothing a C library prints can corrupt the reply stream.
pub fn serve_stdio() -> io::Result<()> {
    use std::os::fd::FromRawFd;
    // SAFETY: dup/dup2 on the process's own standard descriptors; the new
    // descriptor is owned by the File created from it and nothing else.
    let proto = unsafe {
        let fd = libc::dup(1);
        if fd < 0 || libc::dup2(2, 1) < 0 {
            return Err(io::Error::last_os_error());
        }
        std::fs::File::from_raw_fd(fd)
    };
    let stdin = io::stdin();
    serve(stdin.lock(), io::BufWriter::new(proto))
}

#[cfg(test)]
mod tests {
    use super::RecentFiles;

    #[test]
    fn recent_files_spot_repeats_and_forget_the_oldest() {
        let mut r = RecentFiles::default();
        assert!(r.insert("/DCIM/100CANON/IMG_0001.JPG"));
        assert!(!r.insert("/DCIM/100CANON/IMG_0001.JPG"));
        assert!(r.insert("/DCIM/101CANON/IMG_0001.JPG"));
        for i in 0..RecentFiles::KEEP {
            assert!(r.insert(&format!("/DCIM/200CANON/IMG_{i:05}.JPG")));
        }
        assert_eq!(r.set.len(), RecentFiles::KEEP);
        // The first path has been forgotten; the newest is still known.
        assert!(r.insert("/DCIM/100CANON/IMG_0001.JPG"));
        assert!(!r.insert(&format!(
            "/DCIM/200CANON/IMG_{:05}.JPG",
            RecentFiles::KEEP - 1
        )));
    }
}
