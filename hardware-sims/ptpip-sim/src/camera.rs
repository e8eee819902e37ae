//! The simulated camera behind the protocol: properties, card, objects,
//! faults, and the answers to each PTP operation.
//!
//! [`SimCamera`] knows nothing of sockets: the server hands it decoded
//! requests and writes out what it answers, so every operation is testable
//! without a network.

use crate::eos;
use crate::render::{RenderError, ShotRenderer, ShotRequest};
use crate::wire::Writer;
use devices::{ExposureSettings, ImageFormat};
use hemi::ShutterSpeed;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// PTP operation codes the simulator implements.
pub mod op {
    /// GetDeviceInfo.
    pub const GET_DEVICE_INFO: u16 = 0x1001;
    /// OpenSession.
    pub const OPEN_SESSION: u16 = 0x1002;
    /// CloseSession.
    pub const CLOSE_SESSION: u16 = 0x1003;
    /// GetStorageIDs.
    pub const GET_STORAGE_IDS: u16 = 0x1004;
    /// GetStorageInfo.
    pub const GET_STORAGE_INFO: u16 = 0x1005;
    /// GetNumObjects.
    pub const GET_NUM_OBJECTS: u16 = 0x1006;
    /// GetObjectHandles.
    pub const GET_OBJECT_HANDLES: u16 = 0x1007;
    /// GetObjectInfo.
    pub const GET_OBJECT_INFO: u16 = 0x1008;
    /// GetObject.
    pub const GET_OBJECT: u16 = 0x1009;
    /// DeleteObject.
    pub const DELETE_OBJECT: u16 = 0x100B;
    /// InitiateCapture.
    pub const INITIATE_CAPTURE: u16 = 0x100E;
    /// GetPartialObject (handle, offset, bytes).
    pub const GET_PARTIAL_OBJECT: u16 = 0x101B;
    /// GetDevicePropDesc.
    pub const GET_DEVICE_PROP_DESC: u16 = 0x1014;
    /// GetDevicePropValue.
    pub const GET_DEVICE_PROP_VALUE: u16 = 0x1015;
    /// SetDevicePropValue.
    pub const SET_DEVICE_PROP_VALUE: u16 = 0x1016;
}

/// PTP response codes the simulator answers.
pub mod rc {
    /// OK.
    pub const OK: u16 = 0x2001;
    /// General error.
    pub const GENERAL_ERROR: u16 = 0x2002;
    /// Session not open.
    pub const SESSION_NOT_OPEN: u16 = 0x2003;
    /// Operation not supported.
    pub const OPERATION_NOT_SUPPORTED: u16 = 0x2005;
    /// Invalid storage id.
    pub const INVALID_STORAGE_ID: u16 = 0x2008;
    /// Invalid object handle.
    pub const INVALID_OBJECT_HANDLE: u16 = 0x2009;
    /// Device property not supported.
    pub const DEVICE_PROP_NOT_SUPPORTED: u16 = 0x200A;
    /// Store full.
    pub const STORE_FULL: u16 = 0x200C;
    /// Device busy.
    pub const DEVICE_BUSY: u16 = 0x2019;
    /// Invalid device property value.
    pub const INVALID_DEVICE_PROP_VALUE: u16 = 0x201C;
    /// Session already open.
    pub const SESSION_ALREADY_OPEN: u16 = 0x201E;
}

/// PTP event codes the simulator sends.
pub mod ec {
    /// ObjectAdded (parameter: handle).
    pub const OBJECT_ADDED: u16 = 0x4002;
    /// ObjectRemoved.
    pub const OBJECT_REMOVED: u16 = 0x4003;
    /// DevicePropChanged.
    pub const DEVICE_PROP_CHANGED: u16 = 0x4006;
    /// StoreFull.
    pub const STORE_FULL: u16 = 0x400A;
    /// CaptureComplete (parameter: transaction of the InitiateCapture).
    pub const CAPTURE_COMPLETE: u16 = 0x400D;
}

/// Device property codes.
pub mod prop {
    /// BatteryLevel, UINT8 range 0..100.
    pub const BATTERY_LEVEL: u16 = 0x5001;
    /// FNumber, UINT16 enumeration in 1/100.
    pub const F_NUMBER: u16 = 0x5007;
    /// ExposureTime, UINT32 enumeration in 1/10000 s.
    pub const EXPOSURE_TIME: u16 = 0x500D;
    /// ExposureIndex (ISO), UINT16 enumeration.
    pub const EXPOSURE_INDEX: u16 = 0x500F;
}

/// The only storage: a removable card.
pub const STORAGE_ID: u32 = 0x0001_0001;
/// Object format of folders.
pub const FORMAT_ASSOCIATION: u16 = 0x3001;
/// Object format of raw files (TIFF-based; libgphoto2 will not download
/// objects of undefined format).
pub const FORMAT_RAW: u16 = 0x380D;
/// Object format of JPEG files.
pub const FORMAT_JPEG: u16 = 0x3801;

/// Apertures offered, in 1/100 f-stop units.
pub const APERTURES: [u16; 16] = [
    280, 350, 400, 450, 500, 560, 630, 710, 800, 900, 1000, 1100, 1300, 1400, 1600, 2200,
];
/// ISO values offered.
pub const ISOS: [u16; 13] = [
    100, 125, 160, 200, 250, 320, 400, 500, 640, 800, 1600, 3200, 6400,
];

/// ExposureTime value (1/10000 s) of a shutter speed: its label's time,
/// rounded down so that 1/4000 and 1/3200 stay distinct.
pub fn exposure_time_value(s: ShutterSpeed) -> u32 {
    (s.label_seconds() * 10_000.0 + 1e-6).floor() as u32
}

/// The shutter speed with that ExposureTime value, if it is one of the set.
pub fn shutter_for_value(v: u32) -> Option<ShutterSpeed> {
    ShutterSpeed::all().find(|&s| exposure_time_value(s) == v)
}

/// The shutter-time scale made safe: a NaN or infinite one is a real shutter.
fn shutter_wait(scale: f64) -> f64 {
    if scale.is_finite() {
        scale.clamp(0.0, 1e3)
    } else {
        1.0
    }
}

/// Which maker's protocol the body speaks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Vendor {
    /// Plain PTP, vendor extension 0: libgphoto2's generic code path.
    #[default]
    Generic,
    /// Canon EOS (vendor extension 0x0B): GetEvent polling,
    /// SetDevicePropValueEx, RemoteReleaseOn/Off, capture destination.
    CanonEos,
}

/// Static description and behaviour of the simulated body.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    /// Model in the device info and EXIF.
    pub model: String,
    /// Serial number in the device info.
    pub serial: String,
    /// What each capture writes.
    pub format: ImageFormat,
    /// Card size in bytes.
    pub card_capacity_bytes: u64,
    /// Files per folder before the camera opens the next (100CANON → 101CANON).
    pub files_per_folder: u32,
    /// Time between the end of the exposure and the files being on the card.
    pub capture_overhead: Duration,
    /// Wall-clock seconds the body waits per second of exposure: 1 is a
    /// real shutter; 0 puts the shot on the card after `capture_overhead`
    /// alone, so tests can shoot the seconds-long brackets of a real scan
    /// quickly. The photograph is exposed for the full time either way.
    pub shutter_time_scale: f64,
    /// Battery level reported.
    pub battery_percent: u8,
    /// Bytes per data packet in GetObject (multi-packet transfers).
    pub data_chunk: usize,
    /// Protocol personality.
    pub vendor: Vendor,
    /// Auto power off: after this long without an operation request the
    /// body switches itself off, dropping its connections (a host must
    /// reconnect). `None`: never.
    pub auto_power_off: Option<Duration>,
    /// Canon EOS: the lens's AF/MF switch is on AF, so the body reports an
    /// autofocus mode (One Shot) and focuses at each half press.
    pub lens_af: bool,
    /// Canon EOS: the host may change the focus mode (bodies whose lens
    /// switch owns it refuse).
    pub focus_mode_settable: bool,
    /// The power switch: once the body has dropped off (the vanish fault),
    /// it comes back only when this file appears (a power-cycle command
    /// touches it); the body deletes it on switching on.
    pub power_switch: Option<std::path::PathBuf>,
    /// Seed of the fault draws (rates), so a run's faults repeat.
    pub fault_seed: u64,
}

impl SimConfig {
    /// A Canon EOS 5D Mark II speaking the EOS extension.
    pub fn canon_eos() -> SimConfig {
        SimConfig {
            model: "Canon EOS 5D Mark II".into(),
            vendor: Vendor::CanonEos,
            ..SimConfig::default()
        }
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            model: "Hemi Simulated DSLR".into(),
            serial: "SIM0001".into(),
            format: ImageFormat::Jpeg,
            card_capacity_bytes: 8 << 30,
            files_per_folder: 9999,
            capture_overhead: Duration::from_millis(200),
            shutter_time_scale: 1.0,
            battery_percent: 87,
            data_chunk: 32 * 1024,
            vendor: Vendor::Generic,
            auto_power_off: None,
            lens_af: false,
            focus_mode_settable: false,
            power_switch: None,
            fault_seed: 1,
        }
    }
}

/// Faults that tests and the operator switch on at run time.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Faults {
    /// The next this many InitiateCapture requests answer DeviceBusy.
    pub busy_captures: u32,
    /// Delay before every reply (keep it under libgphoto2's 2.5 s read timeout).
    pub slow: Duration,
    /// The next InitiateCapture closes both connections without answering.
    pub drop_next_capture: bool,
    /// The next InitiateCapture is acknowledged but its events never come,
    /// so a host waiting for them hangs.
    pub hang_next_capture: bool,
    /// The next InitiateCapture is acknowledged and followed by
    /// CaptureComplete alone: no file is written, no ObjectAdded sent (what
    /// a body shooting to a target the host cannot see does).
    pub complete_without_file: bool,
    /// The card reports itself full.
    pub card_full: bool,
    /// Canon EOS: the next shot switches the capture destination to
    /// internal RAM (as bodies do after some menu visits), so it is held
    /// for the host instead of written to the card.
    pub target_to_ram: bool,
    /// Canon EOS: the chance that a release switches the capture
    /// destination to internal RAM (field reports: a third of runs).
    pub target_to_ram_rate: f64,
    /// Canon EOS: for this long after a release, another full press
    /// answers Device Busy (the body still writes the last shot; worse on
    /// slow hosts).
    pub busy_after_release: Duration,
    /// Canon EOS: each release's busy window is `busy_after_release` plus a
    /// uniform draw from zero to this (a body takes longer on some shots),
    /// so a run at a steady pace sees some presses busy, not all or none.
    pub busy_spread: Duration,
    /// The chance that a release drops the body off the bus (either
    /// personality): its
    /// connections close and it answers no host until it is power-cycled
    /// (see [`SimConfig::power_switch`]).
    pub vanish_rate: f64,
    /// The next release drops the body off (once; either personality, as
    /// `vanish_rate`).
    pub vanish_next: bool,
    /// Canon EOS with the lens on AF: the chance that a full press finds
    /// no focus (a dark pattern is a low-contrast scene), which the body
    /// answers with Device Busy, as real bodies do.
    pub focus_fail_rate: f64,
    /// Canon EOS: the chance that a setting changes after a shot (a dial
    /// or button bumped, a body that resets its drive mode): the ISO, the
    /// drive mode or (an AF lens the host may switch) the focus mode moves
    /// to another value, reported in the next events.
    pub drift_rate: f64,
    /// One host at a time: while one is connected, another is refused at
    /// its first packet, as a body held by another program (the desktop's
    /// gphoto2 monitor, a second capture tool) refuses it.
    pub exclusive: bool,
}

/// What the fault modes did so far (for tests and the acceptance run).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FaultCounts {
    /// Releases that switched the destination to RAM.
    pub to_ram: u32,
    /// Full presses answered busy inside the window after a release.
    pub busy: u32,
    /// Times the body dropped off.
    pub vanished: u32,
    /// Times it was switched on again by its power switch.
    pub power_cycles: u32,
    /// Full presses that found no focus.
    pub focus_failures: u32,
    /// Settings that drifted after a shot.
    pub drifts: u32,
}

/// A file or folder on the card.
#[derive(Clone, Debug)]
pub struct Object {
    /// PTP handle.
    pub handle: u32,
    /// Parent folder handle, 0 at the root.
    pub parent: u32,
    /// Object format code.
    pub format: u16,
    /// File or folder name.
    pub name: String,
    /// Contents (empty for folders).
    pub data: Arc<Vec<u8>>,
    /// `YYYYMMDDThhmmss`.
    pub date: String,
}

/// The answer to one request.
#[derive(Clone, Debug, PartialEq)]
pub enum Answer {
    /// A response, with a data phase first when `data` is set.
    Reply {
        /// Response code.
        code: u16,
        /// Response parameters.
        params: Vec<u32>,
        /// Data sent to the host before the response.
        data: Option<Arc<Vec<u8>>>,
    },
    /// Acknowledge, then take the shot in the background and send its events.
    Capture {
        /// The shot to take.
        shot: Box<ShotRequest>,
        /// When its files are on the card.
        delay: Duration,
        /// Whether to send events at all (no: the hang fault).
        send_events: bool,
        /// Write no file, send CaptureComplete alone (a fault).
        no_file: bool,
    },
    /// Close both connections without answering.
    Drop,
}

impl Answer {
    fn code(code: u16) -> Answer {
        Answer::Reply {
            code,
            params: Vec::new(),
            data: None,
        }
    }
    fn data(bytes: Vec<u8>) -> Answer {
        Answer::Reply {
            code: rc::OK,
            params: Vec::new(),
            data: Some(Arc::new(bytes)),
        }
    }
}

/// Mutable state of the body and its card.
#[derive(Debug)]
struct State {
    shutter: ShutterSpeed,
    iso: u16,
    aperture: u16,
    objects: BTreeMap<u32, Object>,
    next_handle: u32,
    file_number: u32,
    folder: u32,
    folder_number: u32,
    files_in_folder: u32,
    shots: u32,
    last_shot_bytes: u64,
    /// EOS GetEvent records not yet fetched.
    eos_events: Writer,
    /// EOS capture destination.
    capture_dest: u32,
    /// Shots held in RAM (EOS destination RAM), by handle.
    ram: BTreeMap<u32, Object>,
    /// EOS focus mode.
    focus_mode: u32,
    /// EOS drive mode.
    drive_mode: u32,
    /// When the last full press released the shutter.
    last_release: Option<std::time::Instant>,
    /// How long the body stays busy after that release.
    busy_window: Duration,
    /// The body dropped off and waits for its power switch.
    off: bool,
    /// State of the fault draws (xorshift64*).
    rng: u64,
    counts: FaultCounts,
}

impl State {
    /// A uniform draw in [0, 1).
    fn draw(&mut self) -> f64 {
        let mut x = self.rng;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.rng = x;
        (x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// True with probability `rate` (0 or a NaN: never).
    fn chance(&mut self, rate: f64) -> bool {
        rate > 0.0 && self.draw() < rate
    }
}

/// The simulated camera: configuration, state, faults and renderer.
pub struct SimCamera {
    config: SimConfig,
    state: Mutex<State>,
    faults: Arc<Mutex<Faults>>,
    // Replaceable while serving: a harness may connect the body to a
    // display that is built after the server (the server's port goes into
    // the display's configuration).
    renderer: Mutex<Arc<dyn ShotRenderer>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl SimCamera {
    /// A camera with an empty card except DCIM/100CANON.
    pub fn new(config: SimConfig, renderer: Arc<dyn ShotRenderer>) -> SimCamera {
        let mut objects = BTreeMap::new();
        let date = now_ptp_date();
        objects.insert(
            1,
            Object {
                handle: 1,
                parent: 0,
                format: FORMAT_ASSOCIATION,
                name: "DCIM".into(),
                data: Arc::new(Vec::new()),
                date: date.clone(),
            },
        );
        objects.insert(
            2,
            Object {
                handle: 2,
                parent: 1,
                format: FORMAT_ASSOCIATION,
                name: "100CANON".into(),
                data: Arc::new(Vec::new()),
                date,
            },
        );
        let (lens_af, seed) = (config.lens_af, config.fault_seed);
        SimCamera {
            config,
            state: Mutex::new(State {
                shutter: ShutterSpeed::from_label("1/125").expect("in the set"),
                iso: 100,
                aperture: 800,
                objects,
                next_handle: 3,
                file_number: 1,
                folder: 2,
                folder_number: 100,
                files_in_folder: 0,
                shots: 0,
                last_shot_bytes: 64 * 1024,
                eos_events: Writer::default(),
                capture_dest: eos::DEST_CARD,
                ram: BTreeMap::new(),
                focus_mode: if lens_af {
                    eos::FOCUS_ONE_SHOT
                } else {
                    eos::FOCUS_MANUAL
                },
                drive_mode: eos::DRIVE_SINGLE,
                last_release: None,
                busy_window: Duration::ZERO,
                off: false,
                // Never zero: xorshift would stay there.
                rng: (seed ^ 0x9E37_79B9_7F4A_7C15) | 1,
                counts: FaultCounts::default(),
            }),
            faults: Arc::new(Mutex::new(Faults::default())),
            renderer: Mutex::new(renderer),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Renders every later shot with `renderer`.
    pub fn set_renderer(&self, renderer: Arc<dyn ShotRenderer>) {
        *lock(&self.renderer) = renderer;
    }

    /// The fault switches, shared with whoever wants to flip them.
    pub fn faults(&self) -> Arc<Mutex<Faults>> {
        self.faults.clone()
    }

    /// Current settings.
    pub fn settings(&self) -> ExposureSettings {
        let s = lock(&self.state);
        ExposureSettings {
            shutter: s.shutter,
            iso: s.iso as u32,
            aperture: s.aperture as f32 / 100.0,
        }
    }

    /// Names (`/DCIM/100CANON/IMG_0001.JPG`) of the files on the card.
    pub fn files(&self) -> Vec<String> {
        let s = lock(&self.state);
        s.objects
            .values()
            .filter(|o| o.format != FORMAT_ASSOCIATION)
            .map(|o| path_of(&s.objects, o.handle))
            .collect()
    }

    /// Shots taken since the camera was made.
    pub fn shots(&self) -> u32 {
        lock(&self.state).shots
    }

    /// Delay before each reply (the slow fault).
    pub fn reply_delay(&self) -> Duration {
        lock(&self.faults).slow
    }

    fn used_bytes(s: &State) -> u64 {
        s.objects.values().map(|o| o.data.len() as u64).sum()
    }

    fn free_bytes(&self, s: &State) -> u64 {
        if lock(&self.faults).card_full {
            return 0;
        }
        self.config
            .card_capacity_bytes
            .saturating_sub(Self::used_bytes(s))
    }

    /// Whether the body speaks the Canon EOS extension.
    pub fn is_eos(&self) -> bool {
        self.config.vendor == Vendor::CanonEos
    }

    /// The extension a raw object is named with: a DNG payload (the
    /// virtual lab's raw) is named `.CR3` by the Canon personality, as an
    /// EOS body names its raws (no CR3 encoder exists, so the payload stays
    /// DNG, which the product reads by its content), and `.DNG` otherwise.
    /// A raw payload that is no camera raw is the renderer's error: a body
    /// has no other raw format to give.
    fn raw_extension(
        &self,
        shot: &ShotRequest,
        raw: Option<&[u8]>,
    ) -> Result<&'static str, RenderError> {
        match raw {
            Some(bytes) if !camera_raw::is_raw(bytes) => Err(RenderError {
                sequence: shot.sequence,
                detail: "the renderer's raw is not a camera raw (DNG)".into(),
            }),
            _ if self.is_eos() => Ok("CR3"),
            _ => Ok("DNG"),
        }
    }

    /// EOS capture destination ([`eos::DEST_CARD`] or [`eos::DEST_RAM`]).
    pub fn capture_destination(&self) -> u32 {
        lock(&self.state).capture_dest
    }

    /// EOS focus mode ([`eos::FOCUS_MANUAL`] when on MF).
    pub fn focus_mode(&self) -> u32 {
        lock(&self.state).focus_mode
    }

    /// EOS drive mode.
    pub fn drive_mode(&self) -> u32 {
        lock(&self.state).drive_mode
    }

    /// Shots held in the body's RAM and not yet fetched.
    pub fn shots_in_ram(&self) -> usize {
        lock(&self.state).ram.len()
    }

    /// What the fault modes did so far.
    pub fn fault_counts(&self) -> FaultCounts {
        lock(&self.state).counts
    }

    /// Whether the body has dropped off and waits for its power switch.
    pub fn is_off(&self) -> bool {
        lock(&self.state).off
    }

    /// Switches the body on again if it is off and its power switch file
    /// appeared (deleting it); true when it came back.
    pub fn poll_power_switch(&self) -> bool {
        let Some(switch) = &self.config.power_switch else {
            return false;
        };
        let mut s = lock(&self.state);
        if !s.off || !switch.exists() {
            return false;
        }
        let _ = std::fs::remove_file(switch);
        s.off = false;
        s.counts.power_cycles += 1;
        s.last_release = None;
        // A body switched on again starts with its own settings: the
        // destination is the card it was set to, RAM shots are gone, and
        // an AF lens focuses by itself again until the host switches it.
        s.ram.clear();
        if self.config.lens_af {
            s.focus_mode = eos::FOCUS_ONE_SHOT;
        }
        true
    }

    /// Answers one request; `data_in` is what the host sent in a data phase.
    pub fn handle(&self, code: u16, params: &[u32], data_in: &[u8], transaction: u32) -> Answer {
        let p = |i: usize| params.get(i).copied().unwrap_or(0);
        if self.is_eos() {
            if let Some(a) = self.handle_eos(code, params, data_in, transaction) {
                return a;
            }
        }
        match code {
            op::GET_DEVICE_INFO => Answer::data(self.device_info()),
            op::GET_STORAGE_IDS => {
                let mut w = Writer::default();
                w.array_u32(&[STORAGE_ID]);
                Answer::data(w.into_bytes())
            }
            op::GET_STORAGE_INFO => {
                if p(0) != STORAGE_ID {
                    return Answer::code(rc::INVALID_STORAGE_ID);
                }
                Answer::data(self.storage_info())
            }
            op::GET_NUM_OBJECTS | op::GET_OBJECT_HANDLES => {
                if p(0) != STORAGE_ID && p(0) != 0xFFFF_FFFF {
                    return Answer::code(rc::INVALID_STORAGE_ID);
                }
                let handles = self.handles(p(1) as u16, p(2));
                if code == op::GET_NUM_OBJECTS {
                    return Answer::Reply {
                        code: rc::OK,
                        params: vec![handles.len() as u32],
                        data: None,
                    };
                }
                let mut w = Writer::default();
                w.array_u32(&handles);
                Answer::data(w.into_bytes())
            }
            op::GET_OBJECT_INFO => match self.object_info(p(0)) {
                Some(d) => Answer::data(d),
                None => Answer::code(rc::INVALID_OBJECT_HANDLE),
            },
            op::GET_OBJECT => {
                let s = lock(&self.state);
                match s.objects.get(&p(0)).or_else(|| s.ram.get(&p(0))) {
                    Some(o) if o.format != FORMAT_ASSOCIATION => Answer::Reply {
                        code: rc::OK,
                        params: Vec::new(),
                        data: Some(o.data.clone()),
                    },
                    _ => Answer::code(rc::INVALID_OBJECT_HANDLE),
                }
            }
            op::DELETE_OBJECT => self.delete(p(0)),
            op::GET_DEVICE_PROP_DESC => match self.prop_desc(p(0) as u16) {
                Some(d) => Answer::data(d),
                None => Answer::code(rc::DEVICE_PROP_NOT_SUPPORTED),
            },
            op::GET_DEVICE_PROP_VALUE => match self.prop_value(p(0) as u16) {
                Some(d) => Answer::data(d),
                None => Answer::code(rc::DEVICE_PROP_NOT_SUPPORTED),
            },
            op::SET_DEVICE_PROP_VALUE => Answer::code(self.set_prop(p(0) as u16, data_in)),
            op::INITIATE_CAPTURE => match self.vanish_fault() {
                Some(off) => off,
                None => self.initiate_capture(transaction),
            },
            _ => Answer::code(rc::OPERATION_NOT_SUPPORTED),
        }
    }

    fn device_info(&self) -> Vec<u8> {
        let mut w = Writer::default();
        let eos = self.is_eos();
        w.u16(100); // standard version 1.00
        if eos {
            w.u32(eos::VENDOR_CANON);
            w.u16(100);
            w.string("");
        } else {
            // Vendor extension 0 keeps libgphoto2 on its generic PTP code path.
            w.u32(0);
            w.u16(0);
            w.string("");
        }
        w.u16(0); // functional mode
        let mut ops = vec![
            op::GET_DEVICE_INFO,
            op::OPEN_SESSION,
            op::CLOSE_SESSION,
            op::GET_STORAGE_IDS,
            op::GET_STORAGE_INFO,
            op::GET_NUM_OBJECTS,
            op::GET_OBJECT_HANDLES,
            op::GET_OBJECT_INFO,
            op::GET_OBJECT,
            op::DELETE_OBJECT,
            op::INITIATE_CAPTURE,
            op::GET_DEVICE_PROP_DESC,
            op::GET_DEVICE_PROP_VALUE,
            op::SET_DEVICE_PROP_VALUE,
        ];
        if eos {
            // EOS bodies capture by remote release only.
            ops.retain(|&o| o != op::INITIATE_CAPTURE);
            ops.extend_from_slice(&[
                op::GET_PARTIAL_OBJECT,
                eos::op::GET_STORAGE_IDS,
                eos::op::GET_STORAGE_INFO,
                eos::op::GET_OBJECT_INFO_EX,
                eos::op::SET_DEVICE_PROP_VALUE_EX,
                eos::op::SET_REMOTE_MODE,
                eos::op::SET_EVENT_MODE,
                eos::op::GET_EVENT,
                eos::op::TRANSFER_COMPLETE,
                eos::op::PC_HDD_CAPACITY,
                eos::op::KEEP_DEVICE_ON,
                eos::op::REMOTE_RELEASE_ON,
                eos::op::REMOTE_RELEASE_OFF,
            ]);
        }
        w.array_u16(&ops);
        w.array_u16(&[
            ec::OBJECT_ADDED,
            ec::OBJECT_REMOVED,
            ec::DEVICE_PROP_CHANGED,
            ec::STORE_FULL,
            ec::CAPTURE_COMPLETE,
        ]);
        if eos {
            // EOS properties come in GetEvent records, not GetDevicePropDesc.
            w.array_u16(&[]);
        } else {
            w.array_u16(&[
                prop::BATTERY_LEVEL,
                prop::F_NUMBER,
                prop::EXPOSURE_TIME,
                prop::EXPOSURE_INDEX,
            ]);
        }
        w.array_u16(&[FORMAT_JPEG, FORMAT_RAW]);
        w.array_u16(&[FORMAT_ASSOCIATION, FORMAT_JPEG, FORMAT_RAW]);
        // The generic body names a maker without "Canon"/"Nikon", so
        // libgphoto2 assumes no vendor quirks.
        w.string(if eos {
            "Canon Inc."
        } else {
            "Hemi Virtual Lab"
        });
        w.string(&self.config.model);
        w.string("1.0");
        w.string(&self.config.serial);
        w.into_bytes()
    }

    fn storage_info(&self) -> Vec<u8> {
        let s = lock(&self.state);
        let free = self.free_bytes(&s);
        let per_shot = s.last_shot_bytes.max(1);
        let mut w = Writer::default();
        w.u16(4); // removable RAM
        w.u16(2); // generic hierarchical
        w.u16(0); // read-write
        w.u64(self.config.card_capacity_bytes);
        w.u64(free);
        w.u32((free / per_shot).min(u32::MAX as u64) as u32);
        w.string("SD card");
        w.string("HEMI");
        w.into_bytes()
    }

    fn handles(&self, format: u16, parent: u32) -> Vec<u32> {
        let s = lock(&self.state);
        s.objects
            .values()
            .filter(|o| format == 0 || o.format == format)
            .filter(|o| match parent {
                0 => true,
                0xFFFF_FFFF => o.parent == 0,
                p => o.parent == p,
            })
            .map(|o| o.handle)
            .collect()
    }

    fn object_info(&self, handle: u32) -> Option<Vec<u8>> {
        let s = lock(&self.state);
        let o = s.objects.get(&handle).or_else(|| s.ram.get(&handle))?;
        let folder = o.format == FORMAT_ASSOCIATION;
        let mut w = Writer::default();
        w.u32(STORAGE_ID);
        w.u16(o.format);
        w.u16(0); // no protection
        w.u32(o.data.len() as u32);
        w.u16(0); // no thumbnail
        w.u32(0);
        w.u32(0);
        w.u32(0);
        w.u32(0); // image size not given
        w.u32(0);
        w.u32(0);
        w.u32(o.parent);
        w.u16(if folder { 1 } else { 0 }); // generic folder
        w.u32(0);
        w.u32(0);
        w.string(&o.name);
        w.string(&o.date);
        w.string(&o.date);
        w.string("");
        Some(w.into_bytes())
    }

    fn delete(&self, handle: u32) -> Answer {
        let mut s = lock(&self.state);
        if handle == 0xFFFF_FFFF {
            s.objects.retain(|_, o| o.format == FORMAT_ASSOCIATION);
            return Answer::code(rc::OK);
        }
        match s.objects.get(&handle) {
            Some(o) if o.format == FORMAT_ASSOCIATION => {
                let has_children = s.objects.values().any(|c| c.parent == handle);
                if has_children {
                    return Answer::code(rc::GENERAL_ERROR);
                }
            }
            Some(_) => {}
            None => return Answer::code(rc::INVALID_OBJECT_HANDLE),
        }
        s.objects.remove(&handle);
        Answer::code(rc::OK)
    }

    fn prop_desc(&self, code: u16) -> Option<Vec<u8>> {
        let s = lock(&self.state);
        let mut w = Writer::default();
        w.u16(code);
        match code {
            prop::EXPOSURE_TIME => {
                w.u16(0x0006);
                w.u8(1);
                let def = ShutterSpeed::from_label("1/125").expect("in the set");
                w.u32(exposure_time_value(def));
                w.u32(exposure_time_value(s.shutter));
                w.u8(2);
                let values: Vec<u32> = ShutterSpeed::all().map(exposure_time_value).collect();
                w.u16(values.len() as u16);
                for v in values {
                    w.u32(v);
                }
            }
            prop::F_NUMBER | prop::EXPOSURE_INDEX => {
                let (def, cur, values): (u16, u16, &[u16]) = if code == prop::F_NUMBER {
                    (800, s.aperture, &APERTURES)
                } else {
                    (100, s.iso, &ISOS)
                };
                w.u16(0x0004);
                w.u8(1);
                w.u16(def);
                w.u16(cur);
                w.u8(2);
                w.u16(values.len() as u16);
                for &v in values {
                    w.u16(v);
                }
            }
            prop::BATTERY_LEVEL => {
                w.u16(0x0002);
                w.u8(0);
                w.u8(100);
                w.u8(self.config.battery_percent);
                // A range form: libgphoto2 names the property only then.
                w.u8(1);
                w.u8(0);
                w.u8(100);
                w.u8(1);
            }
            _ => return None,
        }
        Some(w.into_bytes())
    }

    fn prop_value(&self, code: u16) -> Option<Vec<u8>> {
        let s = lock(&self.state);
        let mut w = Writer::default();
        match code {
            prop::EXPOSURE_TIME => w.u32(exposure_time_value(s.shutter)),
            prop::F_NUMBER => w.u16(s.aperture),
            prop::EXPOSURE_INDEX => w.u16(s.iso),
            prop::BATTERY_LEVEL => w.u8(self.config.battery_percent),
            _ => return None,
        }
        Some(w.into_bytes())
    }

    fn set_prop(&self, code: u16, data: &[u8]) -> u16 {
        let mut s = lock(&self.state);
        let u16_at = || data.get(..2).map(|b| u16::from_le_bytes([b[0], b[1]]));
        match code {
            prop::EXPOSURE_TIME => {
                let Some(v) = data
                    .get(..4)
                    .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                else {
                    return rc::INVALID_DEVICE_PROP_VALUE;
                };
                match shutter_for_value(v) {
                    Some(sp) => s.shutter = sp,
                    None => return rc::INVALID_DEVICE_PROP_VALUE,
                }
            }
            prop::F_NUMBER => match u16_at() {
                Some(v) if APERTURES.contains(&v) => s.aperture = v,
                _ => return rc::INVALID_DEVICE_PROP_VALUE,
            },
            prop::EXPOSURE_INDEX => match u16_at() {
                Some(v) if ISOS.contains(&v) => s.iso = v,
                _ => return rc::INVALID_DEVICE_PROP_VALUE,
            },
            prop::BATTERY_LEVEL => return rc::INVALID_DEVICE_PROP_VALUE,
            _ => return rc::DEVICE_PROP_NOT_SUPPORTED,
        }
        rc::OK
    }

    /// The whole property state as GetEvent records, as a body sends it
    /// when the host turns events on.
    fn queue_eos_state(&self, s: &mut State) {
        let shots = (self.free_bytes(s) / s.last_shot_bytes.max(1)).min(u32::MAX as u64) as u32;
        // Values first: libgphoto2 files an allowed-values list only under
        // a property it has already seen.
        let (shutter, aperture, iso, dest) = (s.shutter, s.aperture, s.iso, s.capture_dest);
        let (focus, drive) = (s.focus_mode, s.drive_mode);
        let w = &mut s.eos_events;
        eos::prop_value(w, eos::prop::SHUTTER_SPEED, eos::tv_code(shutter));
        eos::prop_value(w, eos::prop::APERTURE, eos::av_code(aperture));
        eos::prop_value(w, eos::prop::ISO, eos::iso_code(iso));
        eos::prop_value(w, eos::prop::CAPTURE_DESTINATION, dest);
        eos::prop_value(w, eos::prop::FOCUS_MODE, focus);
        eos::prop_value(w, eos::prop::DRIVE_MODE, drive);
        eos::prop_value(
            w,
            eos::prop::BATTERY_POWER,
            eos::battery_code(self.config.battery_percent),
        );
        eos::prop_value(w, eos::prop::AVAILABLE_SHOTS, shots);
        eos::prop_value(w, eos::prop::EVF_OUTPUT_DEVICE, 1);
        let tvs: Vec<u32> = ShutterSpeed::all().map(eos::tv_code).collect();
        let avs: Vec<u32> = APERTURES.iter().map(|&a| eos::av_code(a)).collect();
        let isos: Vec<u32> = ISOS.iter().map(|&i| eos::iso_code(i)).collect();
        eos::avail_list(w, eos::prop::SHUTTER_SPEED, &tvs);
        eos::avail_list(w, eos::prop::APERTURE, &avs);
        eos::avail_list(w, eos::prop::ISO, &isos);
        eos::avail_list(
            w,
            eos::prop::CAPTURE_DESTINATION,
            &[eos::DEST_CARD, eos::DEST_RAM],
        );
        // A lens switch that owns the focus mode leaves one choice: its own.
        if self.config.focus_mode_settable {
            eos::avail_list(w, eos::prop::FOCUS_MODE, &eos::FOCUS_MODES);
        } else {
            eos::avail_list(w, eos::prop::FOCUS_MODE, &[focus]);
        }
        eos::avail_list(
            w,
            eos::prop::DRIVE_MODE,
            &[eos::DRIVE_SINGLE, eos::DRIVE_CONTINUOUS],
        );
    }

    fn handle_eos(
        &self,
        code: u16,
        params: &[u32],
        data_in: &[u8],
        transaction: u32,
    ) -> Option<Answer> {
        let p = |i: usize| params.get(i).copied().unwrap_or(0);
        Some(match code {
            eos::op::SET_REMOTE_MODE
            | eos::op::KEEP_DEVICE_ON
            | eos::op::PC_HDD_CAPACITY
            | eos::op::REMOTE_RELEASE_OFF => Answer::code(rc::OK),
            eos::op::SET_EVENT_MODE => {
                let mut s = lock(&self.state);
                self.queue_eos_state(&mut s);
                Answer::code(rc::OK)
            }
            eos::op::GET_EVENT => {
                let mut s = lock(&self.state);
                let mut w = std::mem::take(&mut s.eos_events);
                eos::terminator(&mut w);
                Answer::data(w.into_bytes())
            }
            eos::op::GET_STORAGE_IDS => {
                let mut w = Writer::default();
                w.array_u32(&[STORAGE_ID]);
                Answer::data(w.into_bytes())
            }
            eos::op::GET_STORAGE_INFO => Answer::data(self.storage_info()),
            // Answered, but not listed among the operations: libgphoto2
            // 2.5.30, told of it, no longer sets its default capture target
            // (internal RAM) on the body, which the drift handling relies on.
            eos::op::GET_DEVICE_INFO_EX => Answer::data(eos::device_info_ex(
                &[
                    eos::rec::OBJECT_ADDED_EX,
                    eos::rec::REQUEST_OBJECT_TRANSFER,
                    eos::rec::PROP_VALUE_CHANGED,
                    eos::rec::AVAIL_LIST_CHANGED,
                ],
                &[
                    eos::prop::APERTURE,
                    eos::prop::SHUTTER_SPEED,
                    eos::prop::ISO,
                    eos::prop::FOCUS_MODE,
                    eos::prop::DRIVE_MODE,
                    eos::prop::BATTERY_POWER,
                    eos::prop::AVAILABLE_SHOTS,
                    eos::prop::CAPTURE_DESTINATION,
                    eos::prop::EVF_OUTPUT_DEVICE,
                ],
            )),
            eos::op::GET_OBJECT_INFO_EX => {
                if p(0) != STORAGE_ID {
                    return Some(Answer::code(rc::INVALID_STORAGE_ID));
                }
                // The folder's children; 0xFFFFFFFF (or 0) is the card's root.
                let parent = match p(1) {
                    0xFFFF_FFFF => 0,
                    h => h,
                };
                let s = lock(&self.state);
                if parent != 0
                    && s.objects.get(&parent).map(|o| o.format) != Some(FORMAT_ASSOCIATION)
                {
                    return Some(Answer::code(rc::INVALID_OBJECT_HANDLE));
                }
                let entries: Vec<eos::FolderEntry> = s
                    .objects
                    .values()
                    .filter(|o| o.parent == parent)
                    .map(|o| eos::FolderEntry {
                        handle: o.handle,
                        storage: STORAGE_ID,
                        format: o.format,
                        size: o.data.len() as u32,
                        parent: o.parent,
                        name: o.name.clone(),
                        time: unix_of_ptp_date(&o.date),
                    })
                    .collect();
                Answer::data(eos::folder_entries(&entries))
            }
            eos::op::SET_DEVICE_PROP_VALUE_EX => Answer::code(self.set_eos_prop(data_in)),
            eos::op::TRANSFER_COMPLETE => {
                lock(&self.state).ram.remove(&p(0));
                Answer::code(rc::OK)
            }
            op::GET_PARTIAL_OBJECT => {
                let s = lock(&self.state);
                match s.objects.get(&p(0)).or_else(|| s.ram.get(&p(0))) {
                    Some(o) if o.format != FORMAT_ASSOCIATION => {
                        let start = (p(1) as usize).min(o.data.len());
                        let end = start.saturating_add(p(2) as usize).min(o.data.len());
                        Answer::Reply {
                            code: rc::OK,
                            params: vec![(end - start) as u32],
                            data: Some(Arc::new(o.data[start..end].to_vec())),
                        }
                    }
                    _ => Answer::code(rc::INVALID_OBJECT_HANDLE),
                }
            }
            // Half press (1) focuses; full press (2, or 3 on EOS M) shoots.
            eos::op::REMOTE_RELEASE_ON if p(0) == 1 => Answer::code(rc::OK),
            eos::op::REMOTE_RELEASE_ON => {
                if let Some(refused) = self.eos_release_faults() {
                    return Some(refused);
                }
                self.initiate_capture(transaction)
            }
            op::INITIATE_CAPTURE => Answer::code(rc::OPERATION_NOT_SUPPORTED),
            _ => return None,
        })
    }

    /// The faults a full press meets before the shot: the body drops off,
    /// is still busy with the last shot, finds no focus, or switches its
    /// destination to RAM (the shot then goes on). `Some`: the answer
    /// instead of a shot.
    /// The vanish fault at a release (either personality): the body drops
    /// off until power-cycled.
    fn vanish_fault(&self) -> Option<Answer> {
        let (next, rate) = {
            let mut f = lock(&self.faults);
            (std::mem::take(&mut f.vanish_next), f.vanish_rate)
        };
        let mut s = lock(&self.state);
        if next || s.chance(rate) {
            s.off = true;
            s.counts.vanished += 1;
            tracing::info!("the body drops off until it is power-cycled (fault)");
            return Some(Answer::Drop);
        }
        None
    }

    fn eos_release_faults(&self) -> Option<Answer> {
        if let Some(off) = self.vanish_fault() {
            return Some(off);
        }
        let faults = lock(&self.faults).clone();
        let mut s = lock(&self.state);
        let now = std::time::Instant::now();
        if let Some(at) = s.last_release {
            if now.duration_since(at) < s.busy_window {
                s.counts.busy += 1;
                return Some(Answer::code(rc::DEVICE_BUSY));
            }
        }
        if s.focus_mode != eos::FOCUS_MANUAL && s.chance(faults.focus_fail_rate) {
            s.counts.focus_failures += 1;
            return Some(Answer::code(rc::DEVICE_BUSY));
        }
        let to_ram = std::mem::take(&mut lock(&self.faults).target_to_ram)
            || s.chance(faults.target_to_ram_rate);
        if to_ram && s.capture_dest != eos::DEST_RAM {
            s.capture_dest = eos::DEST_RAM;
            s.counts.to_ram += 1;
            eos::prop_value(
                &mut s.eos_events,
                eos::prop::CAPTURE_DESTINATION,
                eos::DEST_RAM,
            );
        }
        s.last_release = Some(now);
        s.busy_window = faults.busy_after_release
            + if faults.busy_spread.is_zero() {
                Duration::ZERO
            } else {
                faults.busy_spread.mul_f64(s.draw())
            };
        None
    }

    /// After a shot, with the drift fault's chance, the ISO or the drive
    /// mode moves to another value (reported in the next events).
    fn drift_after_shot(&self, s: &mut State) {
        let rate = lock(&self.faults).drift_rate;
        if !self.is_eos() || !s.chance(rate) {
            return;
        }
        s.counts.drifts += 1;
        let which = s.draw();
        if self.config.lens_af && self.config.focus_mode_settable && which > 0.67 {
            s.focus_mode = if s.focus_mode == eos::FOCUS_MANUAL {
                eos::FOCUS_ONE_SHOT
            } else {
                eos::FOCUS_MANUAL
            };
            let mode = s.focus_mode;
            eos::prop_value(&mut s.eos_events, eos::prop::FOCUS_MODE, mode);
        } else if which < 0.5 {
            let i = ISOS.iter().position(|&v| v == s.iso).unwrap_or(0);
            s.iso = ISOS[(i + 1 + (s.draw() * (ISOS.len() - 1) as f64) as usize) % ISOS.len()];
            let code = eos::iso_code(s.iso);
            eos::prop_value(&mut s.eos_events, eos::prop::ISO, code);
        } else {
            s.drive_mode = if s.drive_mode == eos::DRIVE_SINGLE {
                eos::DRIVE_CONTINUOUS
            } else {
                eos::DRIVE_SINGLE
            };
            let mode = s.drive_mode;
            eos::prop_value(&mut s.eos_events, eos::prop::DRIVE_MODE, mode);
        }
    }

    fn set_eos_prop(&self, data: &[u8]) -> u16 {
        let word = |i: usize| {
            data.get(4 * i..4 * i + 4)
                .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        };
        let (Some(code), Some(value)) = (word(1), word(2)) else {
            return rc::INVALID_DEVICE_PROP_VALUE;
        };
        let mut s = lock(&self.state);
        match code {
            eos::prop::SHUTTER_SPEED => match eos::shutter_for_tv(value) {
                Some(sp) => s.shutter = sp,
                None => return rc::INVALID_DEVICE_PROP_VALUE,
            },
            eos::prop::APERTURE => match APERTURES.iter().find(|&&a| eos::av_code(a) == value) {
                Some(&a) => s.aperture = a,
                None => return rc::INVALID_DEVICE_PROP_VALUE,
            },
            eos::prop::ISO => match ISOS.iter().find(|&&i| eos::iso_code(i) == value) {
                Some(&i) => s.iso = i,
                None => return rc::INVALID_DEVICE_PROP_VALUE,
            },
            eos::prop::CAPTURE_DESTINATION if value == eos::DEST_CARD || value == eos::DEST_RAM => {
                s.capture_dest = value
            }
            eos::prop::CAPTURE_DESTINATION => return rc::INVALID_DEVICE_PROP_VALUE,
            eos::prop::FOCUS_MODE if !self.config.focus_mode_settable => {
                return eos::RC_OPERATION_REFUSED
            }
            eos::prop::FOCUS_MODE if eos::FOCUS_MODES.contains(&value) => s.focus_mode = value,
            eos::prop::DRIVE_MODE
                if value == eos::DRIVE_SINGLE || value == eos::DRIVE_CONTINUOUS =>
            {
                s.drive_mode = value
            }
            eos::prop::FOCUS_MODE | eos::prop::DRIVE_MODE => return rc::INVALID_DEVICE_PROP_VALUE,
            _ => return rc::DEVICE_PROP_NOT_SUPPORTED,
        }
        // The body confirms the new value in its next event block.
        eos::prop_value(&mut s.eos_events, code, value);
        rc::OK
    }

    /// Queues the GetEvent records of a stored shot (EOS: files on the
    /// card, or transfer requests for shots held in RAM, then the shots
    /// left); false for a generic body, which sends PTP events instead.
    pub fn announce_eos(&self, handles: &[u32]) -> bool {
        if !self.is_eos() {
            return false;
        }
        let mut s = lock(&self.state);
        let mut w = std::mem::take(&mut s.eos_events);
        for &h in handles {
            if let Some(o) = s.ram.get(&h) {
                eos::transfer_request(
                    &mut w,
                    &eos::ObjectRecord {
                        handle: h,
                        storage: 0,
                        parent: 0,
                        format: o.format,
                        size: o.data.len() as u32,
                        name: &o.name,
                    },
                );
            } else if let Some(o) = s.objects.get(&h) {
                eos::object_added(
                    &mut w,
                    &eos::ObjectRecord {
                        handle: h,
                        storage: STORAGE_ID,
                        parent: o.parent,
                        format: o.format,
                        size: o.data.len() as u32,
                        name: &o.name,
                    },
                );
            }
        }
        let shots = (self.free_bytes(&s) / s.last_shot_bytes.max(1)).min(u32::MAX as u64) as u32;
        eos::prop_value(&mut w, eos::prop::AVAILABLE_SHOTS, shots);
        s.eos_events = w;
        true
    }

    fn initiate_capture(&self, _transaction: u32) -> Answer {
        let mut faults = lock(&self.faults);
        if faults.drop_next_capture {
            faults.drop_next_capture = false;
            return Answer::Drop;
        }
        if faults.busy_captures > 0 {
            faults.busy_captures -= 1;
            return Answer::code(rc::DEVICE_BUSY);
        }
        let hang = std::mem::take(&mut faults.hang_next_capture);
        let no_file = std::mem::take(&mut faults.complete_without_file);
        let slow = faults.slow;
        drop(faults);
        let s = lock(&self.state);
        if self.free_bytes(&s) < s.last_shot_bytes {
            return Answer::code(rc::STORE_FULL);
        }
        let settings = ExposureSettings {
            shutter: s.shutter,
            iso: s.iso as u32,
            aperture: s.aperture as f32 / 100.0,
        };
        let sequence = s.shots + 1;
        drop(s);
        Answer::Capture {
            shot: Box::new(ShotRequest {
                settings,
                format: self.config.format,
                sequence,
                model: self.config.model.clone(),
                taken_at: now_exif_date(),
            }),
            delay: Duration::from_secs_f64(
                settings.shutter.seconds() * shutter_wait(self.config.shutter_time_scale),
            ) + self.config.capture_overhead
                + slow,
            send_events: !hang,
            no_file,
        }
    }

    /// Renders and stores a shot; returns the handles to announce, a new
    /// folder first when the shot opened one.
    pub fn store_shot(&self, shot: &ShotRequest) -> Result<Vec<u32>, RenderError> {
        // Cloned out of the lock: rendering takes long, swapping must not wait.
        let renderer = lock(&self.renderer).clone();
        let files = renderer.render(shot)?;
        let raw_ext = self.raw_extension(shot, files.raw.as_deref())?;
        let mut s = lock(&self.state);
        let mut added = Vec::new();
        s.shots += 1;
        if self.is_eos() && s.capture_dest == eos::DEST_RAM {
            // Held in RAM for the host: no folder, no file number.
            let mut bytes = 0;
            for (data, ext, format) in [
                (files.raw, raw_ext, FORMAT_RAW),
                (files.jpeg, "JPG", FORMAT_JPEG),
            ] {
                let Some(data) = data else { continue };
                bytes += data.len() as u64;
                let handle = s.next_handle;
                s.next_handle += 1;
                let name = format!("IMG_{:04}.{ext}", s.file_number);
                s.ram.insert(
                    handle,
                    Object {
                        handle,
                        parent: 0,
                        format,
                        name,
                        data: Arc::new(data),
                        date: now_ptp_date(),
                    },
                );
                added.push(handle);
            }
            s.file_number += 1;
            s.last_shot_bytes = bytes.max(1);
            self.drift_after_shot(&mut s);
            return Ok(added);
        }
        if s.files_in_folder >= self.config.files_per_folder || s.file_number > 9999 {
            s.folder_number += 1;
            s.files_in_folder = 0;
            if s.file_number > 9999 {
                s.file_number = 1;
            }
            let handle = s.next_handle;
            s.next_handle += 1;
            let name = format!("{}CANON", s.folder_number);
            s.objects.insert(
                handle,
                Object {
                    handle,
                    parent: 1,
                    format: FORMAT_ASSOCIATION,
                    name,
                    data: Arc::new(Vec::new()),
                    date: now_ptp_date(),
                },
            );
            s.folder = handle;
            added.push(handle);
        }
        let number = s.file_number;
        s.file_number += 1;
        s.files_in_folder += 1;
        let mut bytes = 0;
        // Raw first, so the JPEG is the last object announced.
        for (data, ext, format) in [
            (files.raw, raw_ext, FORMAT_RAW),
            (files.jpeg, "JPG", FORMAT_JPEG),
        ] {
            let Some(data) = data else { continue };
            bytes += data.len() as u64;
            let handle = s.next_handle;
            s.next_handle += 1;
            let parent = s.folder;
            s.objects.insert(
                handle,
                Object {
                    handle,
                    parent,
                    format,
                    name: format!("IMG_{number:04}.{ext}"),
                    data: Arc::new(data),
                    date: now_ptp_date(),
                },
            );
            added.push(handle);
        }
        s.last_shot_bytes = bytes.max(1);
        self.drift_after_shot(&mut s);
        Ok(added)
    }
}

fn path_of(objects: &BTreeMap<u32, Object>, handle: u32) -> String {
    let mut parts = Vec::new();
    let mut h = handle;
    while let Some(o) = objects.get(&h) {
        parts.push(o.name.clone());
        h = o.parent;
        if parts.len() > 16 {
            break;
        }
    }
    parts.reverse();
    format!("/{}", parts.join("/"))
}

/// Civil date (UTC) of a Unix time: (year, month, day, hour, minute, second).
pub fn civil(unix: u64) -> (i64, u32, u32, u32, u32, u32) {
    let days = (unix / 86_400) as i64;
    let secs = unix % 86_400;
    // Days-to-civil conversion on the proleptic Gregorian calendar.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + if m <= 2 { 1 } else { 0 };
    (
        y,
        m,
        d,
        (secs / 3600) as u32,
        (secs / 60 % 60) as u32,
        (secs % 60) as u32,
    )
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// Unix seconds of a `YYYYMMDDThhmmss` date (0 if it is not one).
fn unix_of_ptp_date(date: &str) -> u32 {
    let num = |r: std::ops::Range<usize>| date.get(r).and_then(|t| t.parse::<i64>().ok());
    let (Some(y), Some(mo), Some(d), Some(h), Some(mi), Some(s)) = (
        num(0..4),
        num(4..6),
        num(6..8),
        num(9..11),
        num(11..13),
        num(13..15),
    ) else {
        return 0;
    };
    // Civil-to-days on the proleptic Gregorian calendar (inverse of `civil`).
    let y = if mo <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y.rem_euclid(400);
    let mp = if mo > 2 { mo - 3 } else { mo + 9 };
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    (days * 86_400 + h * 3600 + mi * 60 + s).clamp(0, u32::MAX as i64) as u32
}

fn now_ptp_date() -> String {
    let (y, mo, d, h, mi, s) = civil(unix_now());
    format!("{y:04}{mo:02}{d:02}T{h:02}{mi:02}{s:02}")
}

fn now_exif_date() -> String {
    let (y, mo, d, h, mi, s) = civil(unix_now());
    format!("{y:04}:{mo:02}:{d:02} {h:02}:{mi:02}:{s:02}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::DirectViewRenderer;
    use crate::wire::Reader;
    use devices::SharedScreen;

    fn camera(config: SimConfig) -> SimCamera {
        SimCamera::new(
            config,
            Arc::new(DirectViewRenderer::new(Arc::new(SharedScreen::new()), 8, 8)),
        )
    }

    fn data(a: Answer) -> Vec<u8> {
        match a {
            Answer::Reply {
                code: rc::OK,
                data: Some(d),
                ..
            } => d.to_vec(),
            other => panic!("expected data, got {other:?}"),
        }
    }

    #[test]
    fn exposure_time_values_are_distinct_and_map_back() {
        let values: Vec<u32> = ShutterSpeed::all().map(exposure_time_value).collect();
        let mut sorted = values.clone();
        sorted.dedup();
        assert_eq!(sorted.len(), values.len());
        assert_eq!(
            exposure_time_value(ShutterSpeed::from_label("1/125").unwrap()),
            80
        );
        assert_eq!(
            exposure_time_value(ShutterSpeed::from_label("30").unwrap()),
            300_000
        );
        for s in ShutterSpeed::all() {
            assert_eq!(shutter_for_value(exposure_time_value(s)), Some(s));
        }
    }

    #[test]
    fn properties_set_and_read_back_and_bad_values_are_refused() {
        let cam = camera(SimConfig::default());
        let v = exposure_time_value(ShutterSpeed::from_label("1/30").unwrap());
        let a = cam.handle(
            op::SET_DEVICE_PROP_VALUE,
            &[prop::EXPOSURE_TIME as u32],
            &v.to_le_bytes(),
            1,
        );
        assert_eq!(a, Answer::code(rc::OK));
        assert_eq!(cam.settings().shutter.label(), "1/30");
        let a = cam.handle(
            op::SET_DEVICE_PROP_VALUE,
            &[prop::EXPOSURE_TIME as u32],
            &7u32.to_le_bytes(),
            2,
        );
        assert_eq!(a, Answer::code(rc::INVALID_DEVICE_PROP_VALUE));
        let a = cam.handle(
            op::SET_DEVICE_PROP_VALUE,
            &[prop::EXPOSURE_INDEX as u32],
            &400u16.to_le_bytes(),
            3,
        );
        assert_eq!(a, Answer::code(rc::OK));
        let d = data(cam.handle(
            op::GET_DEVICE_PROP_VALUE,
            &[prop::EXPOSURE_INDEX as u32],
            &[],
            4,
        ));
        assert_eq!(d, 400u16.to_le_bytes());
        let desc = data(cam.handle(
            op::GET_DEVICE_PROP_DESC,
            &[prop::BATTERY_LEVEL as u32],
            &[],
            5,
        ));
        // code, type, getset, default, current, form=range, min, max, step
        assert_eq!(desc, vec![0x01, 0x50, 0x02, 0x00, 0, 100, 87, 1, 0, 100, 1]);
        assert_eq!(
            cam.handle(op::GET_DEVICE_PROP_DESC, &[0x5555], &[], 6),
            Answer::code(rc::DEVICE_PROP_NOT_SUPPORTED)
        );
        assert_eq!(
            cam.handle(0x9999, &[], &[], 7),
            Answer::code(rc::OPERATION_NOT_SUPPORTED)
        );
    }

    #[test]
    fn captures_roll_folders_and_fill_the_card() {
        let cam = camera(SimConfig {
            files_per_folder: 2,
            format: ImageFormat::RawPlusJpeg,
            ..SimConfig::default()
        });
        let mut announced = Vec::new();
        for _ in 0..3 {
            let Answer::Capture {
                shot, send_events, ..
            } = cam.handle(op::INITIATE_CAPTURE, &[], &[], 9)
            else {
                panic!("capture refused");
            };
            assert!(send_events);
            announced.push(cam.store_shot(&shot).unwrap());
        }
        assert_eq!(announced[0].len(), 2);
        // Third shot: the new folder, then its raw and JPEG.
        assert_eq!(announced[2].len(), 3);
        let files = cam.files();
        assert!(
            files.contains(&"/DCIM/100CANON/IMG_0002.JPG".to_string()),
            "{files:?}"
        );
        assert!(
            files.contains(&"/DCIM/101CANON/IMG_0003.DNG".to_string()),
            "{files:?}"
        );
        let info = data(cam.handle(op::GET_OBJECT_INFO, &[announced[2][0]], &[], 10));
        let mut r = Reader::new(&info);
        assert_eq!(r.u32().unwrap(), STORAGE_ID);
        assert_eq!(r.u16().unwrap(), FORMAT_ASSOCIATION);
        // Folders with files cannot be deleted; files can.
        assert_eq!(
            cam.handle(op::DELETE_OBJECT, &[2], &[], 11),
            Answer::code(rc::GENERAL_ERROR)
        );
        assert_eq!(
            cam.handle(op::DELETE_OBJECT, &[announced[0][1]], &[], 12),
            Answer::code(rc::OK)
        );
        assert_eq!(cam.files().len(), 5);
        cam.faults().lock().unwrap().card_full = true;
        assert_eq!(
            cam.handle(op::INITIATE_CAPTURE, &[], &[], 13),
            Answer::code(rc::STORE_FULL)
        );
    }

    #[test]
    fn faults_answer_busy_then_drop_then_hang() {
        let cam = camera(SimConfig::default());
        {
            let f = cam.faults();
            let mut f = f.lock().unwrap();
            f.busy_captures = 1;
            f.drop_next_capture = true;
        }
        assert_eq!(cam.handle(op::INITIATE_CAPTURE, &[], &[], 1), Answer::Drop);
        assert_eq!(
            cam.handle(op::INITIATE_CAPTURE, &[], &[], 2),
            Answer::code(rc::DEVICE_BUSY)
        );
        cam.faults().lock().unwrap().hang_next_capture = true;
        let Answer::Capture { send_events, .. } = cam.handle(op::INITIATE_CAPTURE, &[], &[], 3)
        else {
            panic!("expected a capture");
        };
        assert!(!send_events);
        assert!(matches!(
            cam.handle(op::INITIATE_CAPTURE, &[], &[], 4),
            Answer::Capture {
                send_events: true,
                no_file: false,
                ..
            }
        ));
        // A capture complete without a file, once.
        cam.faults().lock().unwrap().complete_without_file = true;
        assert!(matches!(
            cam.handle(op::INITIATE_CAPTURE, &[], &[], 5),
            Answer::Capture { no_file: true, .. }
        ));
        assert!(matches!(
            cam.handle(op::INITIATE_CAPTURE, &[], &[], 6),
            Answer::Capture { no_file: false, .. }
        ));
    }

    #[test]
    fn civil_dates() {
        assert_eq!(civil(0), (1970, 1, 1, 0, 0, 0));
        assert_eq!(civil(951_782_400 + 3661), (2000, 2, 29, 1, 1, 1));
        assert_eq!(unix_of_ptp_date("20000229T010101"), 951_782_400 + 3661);
        assert_eq!(unix_of_ptp_date("19700101T000000"), 0);
        assert_eq!(unix_of_ptp_date("garbage"), 0);
    }

    #[test]
    fn eos_lists_folders_in_one_block_and_describes_itself() {
        let cam = camera(SimConfig::canon_eos());
        let le = |b: &[u8], at: usize| u32::from_le_bytes(b[at..at + 4].try_into().unwrap());
        let name = |b: &[u8], at: usize| {
            let raw = &b[at..at + 16];
            String::from_utf8(raw.iter().take_while(|&&c| c != 0).copied().collect()).unwrap()
        };
        // The root holds DCIM, DCIM holds 100CANON.
        let root = data(cam.handle(
            eos::op::GET_OBJECT_INFO_EX,
            &[STORAGE_ID, 0xFFFF_FFFF, 0x10_0000],
            &[],
            1,
        ));
        assert_eq!(le(&root, 0), 1);
        assert_eq!(le(&root, 4), eos::FOLDER_ENTRY_LEN);
        assert_eq!(root.len(), 4 + eos::FOLDER_ENTRY_LEN as usize);
        let dcim = le(&root, 8);
        assert_eq!(le(&root, 16) as u16, FORMAT_ASSOCIATION);
        assert_eq!(name(&root, 8 + 32), "DCIM");
        assert!(le(&root, 8 + 48) > 1_700_000_000, "a current time");
        let sub = data(cam.handle(
            eos::op::GET_OBJECT_INFO_EX,
            &[STORAGE_ID, dcim, 0x10_0000],
            &[],
            2,
        ));
        assert_eq!(le(&sub, 0), 1);
        assert_eq!(name(&sub, 8 + 32), "100CANON");
        assert_eq!(le(&sub, 8 + 24), dcim, "parent");
        // Bad storage or a file as folder are refused.
        assert!(matches!(
            cam.handle(eos::op::GET_OBJECT_INFO_EX, &[7, 0xFFFF_FFFF, 0], &[], 3),
            Answer::Reply {
                code: rc::INVALID_STORAGE_ID,
                ..
            }
        ));
        // Device info: length, then events, properties, an empty list.
        let di = data(cam.handle(eos::op::GET_DEVICE_INFO_EX, &[], &[], 4));
        assert_eq!(le(&di, 0) as usize, di.len());
        let n_events = le(&di, 4) as usize;
        assert!(n_events >= 4);
        let props_at = 8 + 4 * n_events;
        let n_props = le(&di, props_at) as usize;
        let props: Vec<u32> = (0..n_props)
            .map(|i| le(&di, props_at + 4 + 4 * i))
            .collect();
        assert!(
            props.contains(&eos::prop::SHUTTER_SPEED) && props.contains(&eos::prop::FOCUS_MODE)
        );
        assert_eq!(le(&di, props_at + 4 + 4 * n_props), 0);
    }

    #[test]
    fn eos_field_faults_at_their_rates_and_the_power_switch() {
        let full_press =
            |cam: &SimCamera, t: u32| cam.handle(eos::op::REMOTE_RELEASE_ON, &[2], &[], t);
        // Target flips at about the rate asked, each counted once.
        let cam = camera(SimConfig {
            fault_seed: 7,
            ..SimConfig::canon_eos()
        });
        cam.faults().lock().unwrap().target_to_ram_rate = 0.3;
        let mut flips = 0;
        for t in 0..1000 {
            assert!(matches!(full_press(&cam, t), Answer::Capture { .. }));
            if cam.capture_destination() == eos::DEST_RAM {
                flips += 1;
                lock(&cam.state).capture_dest = eos::DEST_CARD;
            }
        }
        assert!((250..350).contains(&flips), "{flips} flips of 1000");
        assert_eq!(cam.fault_counts().to_ram, flips);

        // Busy inside the window after a release, free after it.
        let cam = camera(SimConfig::canon_eos());
        cam.faults().lock().unwrap().busy_after_release = Duration::from_millis(150);
        assert!(matches!(full_press(&cam, 1), Answer::Capture { .. }));
        assert_eq!(full_press(&cam, 2), Answer::code(rc::DEVICE_BUSY));
        std::thread::sleep(Duration::from_millis(200));
        assert!(matches!(full_press(&cam, 3), Answer::Capture { .. }));

        // AF on: focus failures answer busy; on MF none happen.
        let cam = camera(SimConfig {
            lens_af: true,
            ..SimConfig::canon_eos()
        });
        cam.faults().lock().unwrap().focus_fail_rate = 1.0;
        assert_eq!(full_press(&cam, 1), Answer::code(rc::DEVICE_BUSY));
        assert_eq!(cam.fault_counts().focus_failures, 1);
        // The lens switch owns the focus mode: the host cannot change it.
        let mut set = Writer::default();
        set.u32(12);
        set.u32(eos::prop::FOCUS_MODE);
        set.u32(eos::FOCUS_MANUAL);
        let set = set.into_bytes();
        assert_eq!(
            cam.handle(eos::op::SET_DEVICE_PROP_VALUE_EX, &[], &set, 2),
            Answer::code(eos::RC_OPERATION_REFUSED)
        );
        let cam = camera(SimConfig {
            lens_af: true,
            focus_mode_settable: true,
            ..SimConfig::canon_eos()
        });
        cam.faults().lock().unwrap().focus_fail_rate = 1.0;
        assert_eq!(
            cam.handle(eos::op::SET_DEVICE_PROP_VALUE_EX, &[], &set, 1),
            Answer::code(rc::OK)
        );
        assert_eq!(cam.focus_mode(), eos::FOCUS_MANUAL);
        assert!(matches!(full_press(&cam, 2), Answer::Capture { .. }));

        // A body that drops off stays off until its power switch file appears.
        let switch = std::env::temp_dir().join(format!("ptpip-sim-switch-{}", std::process::id()));
        let _ = std::fs::remove_file(&switch);
        let cam = camera(SimConfig {
            power_switch: Some(switch.clone()),
            ..SimConfig::canon_eos()
        });
        cam.faults().lock().unwrap().vanish_rate = 1.0;
        assert_eq!(full_press(&cam, 1), Answer::Drop);
        assert!(cam.is_off());
        assert!(!cam.poll_power_switch());
        std::fs::write(&switch, b"").unwrap();
        assert!(cam.poll_power_switch());
        assert!(!cam.is_off() && !switch.exists());
        assert_eq!(cam.fault_counts().power_cycles, 1);
    }

    #[test]
    fn eos_settings_drift_after_a_shot_and_are_reported() {
        let cam = camera(SimConfig::canon_eos());
        cam.faults().lock().unwrap().drift_rate = 1.0;
        let before = (cam.settings().iso, cam.drive_mode());
        let Answer::Capture { shot, .. } = cam.handle(eos::op::REMOTE_RELEASE_ON, &[2], &[], 1)
        else {
            panic!("no shot");
        };
        // The shot is taken at the settings asked; they move afterwards.
        assert_eq!(shot.settings.iso, before.0);
        cam.store_shot(&shot).unwrap();
        assert_ne!((cam.settings().iso, cam.drive_mode()), before);
        assert_eq!(cam.fault_counts().drifts, 1);
    }
}
