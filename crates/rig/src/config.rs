//! The rig's configuration file: what to capture, with which devices, and
//! how to recover from faults.
//!
//! TOML, every table `deny_unknown_fields`; [`RigConfig::load`] parses and
//! then validates, and every error names the file, the field and the reason
//! ([`ConfigError`]). See `config/rig.example.toml` for every field.

use hemi::{Hemicube, PatchGrid, PatternSet, ShutterSpeed, Side};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A configuration problem, with the field and the reason.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The TOML does not parse or a field has the wrong type or name (the
    /// message names line, column and field).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A value is out of range or inconsistent with another.
    #[error("{path}: field `{field}`: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Dotted path of the field (`capture.bracket[2]`).
        field: String,
        /// Why it is refused.
        reason: String,
    },
}

impl ConfigError {
    /// The field at fault, for [`ConfigError::Invalid`].
    pub fn field(&self) -> Option<&str> {
        match self {
            ConfigError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// The whole configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    /// Free text naming the capture.
    #[serde(default)]
    pub name: String,
    /// Camera and monitor geometry.
    #[serde(default)]
    pub geometry: GeometryConfig,
    /// What to photograph.
    pub capture: CaptureConfig,
    /// Monitor calibration.
    #[serde(default)]
    pub calibration: CalibrationConfig,
    /// The camera backend.
    #[serde(default)]
    pub camera: CameraConfig,
    /// The display backend.
    #[serde(default)]
    pub display: DisplayConfig,
    /// The recovery ladder.
    #[serde(default)]
    pub recovery: RecoveryConfig,
    /// Disk margins.
    #[serde(default)]
    pub disk: DiskConfig,
    /// The simulated lab (used by `sim` backends).
    #[serde(default)]
    pub sim: SimConfig,
    /// The photodiode on the monitor's corner; absent, the display's settle
    /// time alone says when a pattern is on screen.
    #[serde(default)]
    pub photodiode: Option<PhotodiodeConfig>,
}

/// Geometry: a hemicube file, or the default one, with overrides.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometryConfig {
    /// A `hemi::Hemicube` TOML file (relative to the configuration file).
    pub file: Option<PathBuf>,
    /// Camera image size `[width, height]`, overriding the geometry's.
    pub camera: Option<[u32; 2]>,
    /// Monitor resolution `[width, height]`, overriding every side's.
    pub monitor: Option<[u32; 2]>,
    /// Patch grid `[nu, nv]`, overriding every side's.
    pub grid: Option<[u32; 2]>,
}

/// What to photograph and how.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureConfig {
    /// Sides in capture order.
    pub sides: Vec<Side>,
    /// The pattern set shown in every patch.
    pub pattern_set: PatternSet,
    /// Adaptive capture: solid first, dark patches skipped, brackets planned
    /// from the measured range. Off: every pattern gets `bracket`.
    #[serde(default = "yes")]
    pub adaptive: bool,
    /// The full plan's bracket (and the metering bracket of adaptive
    /// capture), shortest first.
    pub bracket: Vec<ShutterSpeed>,
    /// ISO.
    #[serde(default = "default_iso")]
    pub iso: u32,
    /// Aperture f-number.
    #[serde(default = "default_aperture")]
    pub aperture: f32,
    /// Target signal-to-noise ratio of adaptive brackets.
    #[serde(default = "default_snr")]
    pub target_snr: f64,
    /// Noise floor, in units of the monitor's full white: a solid image
    /// with no pixel above it marks its patch dark.
    #[serde(default = "default_noise_floor")]
    pub noise_floor: f64,
    /// Dither the darkest steps of the 8-bit patterns.
    #[serde(default = "yes")]
    pub dither: bool,
    /// How the test photographs before a side are judged: `direction`
    /// (the light must come from the confirmed side, judged from the
    /// image's response to gradient patterns against the geometry), `light`
    /// (only: the monitor lights the object and the light differs from the
    /// sides already captured) or `auto` (the default: `direction`, except
    /// for the simulated `toy` model, whose pixels are not light transport
    /// and so have no direction).
    #[serde(default, skip_serializing_if = "SideCheckMode::is_auto")]
    pub side_check: SideCheckMode,
}

/// How the side check judges its test photographs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SideCheckMode {
    /// `direction`, except for the simulated `toy` model (`light`).
    #[default]
    Auto,
    /// The light must come from the confirmed side.
    Direction,
    /// The monitor must light the object, differently from the sides
    /// already captured.
    Light,
}

impl SideCheckMode {
    fn is_auto(&self) -> bool {
        *self == SideCheckMode::Auto
    }
}

/// The widest photograph of a rehearsal ([`RigConfig::rehearsal`]).
pub const REHEARSAL_CAMERA_WIDTH: u32 = 320;

impl RigConfig {
    /// The side check in force: `auto` resolved (`light` for the simulated
    /// `toy` model, else `direction`).
    pub fn side_check(&self) -> SideCheckMode {
        match self.capture.side_check {
            SideCheckMode::Auto if self.photographs_toy() => SideCheckMode::Light,
            SideCheckMode::Auto => SideCheckMode::Direction,
            m => m,
        }
    }

    /// Whether the camera is the simulated one photographing through the
    /// `toy` model (whose pixels are no light transport).
    pub fn photographs_toy(&self) -> bool {
        self.camera.backend == CameraKind::Sim && self.sim.model == SimModel::Toy
    }

    /// The rehearsal of this configuration (`rigd run --dry-run`): the same
    /// plan (geometry, sides, patterns, brackets, calibration, recovery,
    /// health thresholds, disk margins) taken by the simulated camera
    /// through its `toy` model, on the simulated monitor, on the virtual
    /// clock, without a photodiode, a power-cycle command or injected
    /// faults. The simulated battery and card (`[sim.battery]`,
    /// `sim.card_bytes`) are kept, so that the health watch can be
    /// rehearsed too. The toy writes raw files, and judges a side by its
    /// light (it has no light transport, so no direction). Its photographs
    /// are at most [`REHEARSAL_CAMERA_WIDTH`] pixels wide (the aspect
    /// kept), so that a ten-hour plan rehearses in minutes on a few
    /// hundred megabytes; where the calibration's tiles do not suit that
    /// size, at the camera's own. The result is checked; `origin` (the
    /// configuration file) names it in errors.
    pub fn rehearsal(&self, origin: &Path) -> Result<RigConfig, ConfigError> {
        let mut cfg = self.clone();
        cfg.name = format!("rehearsal of {:?}", self.name);
        cfg.camera.backend = CameraKind::Sim;
        cfg.camera.port = None;
        cfg.camera.format = devices::ImageFormat::Raw;
        cfg.camera.response_curve = None;
        cfg.camera.power_cycle = None;
        cfg.display.backend = DisplayKind::Sim;
        cfg.display.screen_file = None;
        cfg.photodiode = None;
        cfg.sim.model = SimModel::Toy;
        cfg.sim.scene = None;
        cfg.sim.virtual_clock = true;
        cfg.sim.faults = SimFaultsConfig::default();
        if cfg.capture.side_check == SideCheckMode::Direction {
            cfg.capture.side_check = SideCheckMode::Light;
        }
        let cube = cfg.hemicube()?;
        if cube.camera.width > REHEARSAL_CAMERA_WIDTH {
            let mut small = cfg.clone();
            let height = (u64::from(cube.camera.height) * u64::from(REHEARSAL_CAMERA_WIDTH))
                .div_ceil(u64::from(cube.camera.width)) as u32;
            small.geometry.camera = Some([REHEARSAL_CAMERA_WIDTH, height.max(1)]);
            // The same plan: the calibration keeps its tiles.
            let same_tiles = small
                .hemicube()
                .is_ok_and(|c| small.calibration_tiles(&c) == cfg.calibration_tiles(&cube));
            if same_tiles && small.validate(origin).is_ok() {
                return Ok(small);
            }
        }
        cfg.validate(origin)?;
        Ok(cfg)
    }
}

/// Monitor calibration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Screen places at which every level is sampled (each a differently
    /// arranged ramp picture).
    #[serde(default = "default_places")]
    pub places: u32,
    /// Bracket of the ramp photographs (default: the capture bracket).
    #[serde(default)]
    pub bracket: Option<Vec<ShutterSpeed>>,
    /// Ramp tiles per picture `[across, down]`; the 256 levels are spread
    /// over `ceil(256 / (across x down))` pictures per place. Absent: the
    /// finest grid up to 16x16 whose tiles are large enough for the monitor
    /// and the camera ([`RigConfig::calibration_tiles`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tiles: Option<[u32; 2]>,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            places: default_places(),
            bracket: None,
            tiles: None,
        }
    }
}

/// The camera backends a configuration can name (`[camera] backend`), by
/// their names in the file. Which of them a build holds is decided by its
/// cargo features (a backend's feature is named after it); the registry
/// `CAMERA_BACKENDS` of `backends` lists those compiled in
/// ([`CameraKind::compiled_in`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraKind {
    /// The simulated camera (`devices::sim`), photographing through the
    /// model of `[sim] model`.
    Sim,
    /// A tethered camera over libgphoto2 (`camera-gphoto2`, feature
    /// `gphoto2`), set up by `[camera.gphoto2]`.
    Gphoto2,
}

/// The display backends a configuration can name (`[display] backend`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DisplayKind {
    /// The simulated monitor.
    Sim,
    /// A full-screen window on an X server's output (`display-x11`,
    /// feature `x11`).
    X11,
}

/// The models the simulated camera photographs through (`[sim] model`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SimModel {
    /// The virtual lab's light transport, CRT and DSLR (the default;
    /// feature `sim`).
    Lab,
    /// The cheap stand-in of `devices::sim::toy`, for tests of the
    /// engine's bookkeeping only.
    Toy,
}

/// Names in the configuration file of the kinds above, one list each.
macro_rules! named_kinds {
    ($($t:ident { $($v:ident => $n:literal),+ $(,)? })+) => {$(
        impl $t {
            /// Every kind, in the order messages list them.
            pub const ALL: &'static [$t] = &[$($t::$v),+];

            /// The name in the configuration file.
            pub fn as_str(self) -> &'static str {
                match self {
                    $($t::$v => $n),+
                }
            }

            /// The kind of a name in the configuration file.
            pub fn from_name(name: &str) -> Option<$t> {
                $t::ALL.iter().copied().find(|k| k.as_str() == name)
            }

            /// Every name, comma-separated, for messages.
            pub fn names() -> String {
                $t::ALL.iter().map(|k| k.as_str()).collect::<Vec<_>>().join(", ")
            }
        }

        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.as_str())
            }
        }
    )+};
}

named_kinds! {
    CameraKind { Sim => "sim", Gphoto2 => "gphoto2" }
    DisplayKind { Sim => "sim", X11 => "x11" }
    SimModel { Lab => "lab", Toy => "toy" }
}

impl CameraKind {
    /// Whether this build holds the backend (its cargo feature is on); the
    /// registry of `backends`, `CAMERA_BACKENDS`, has a row for exactly
    /// these (a test of the registry checks it).
    pub fn compiled_in(self) -> bool {
        match self {
            CameraKind::Sim => true,
            CameraKind::Gphoto2 => cfg!(feature = "gphoto2"),
        }
    }
}

impl DisplayKind {
    /// Whether this build holds the backend (its cargo feature is on), as
    /// for [`CameraKind::compiled_in`].
    pub fn compiled_in(self) -> bool {
        match self {
            DisplayKind::Sim => true,
            DisplayKind::X11 => cfg!(feature = "x11"),
        }
    }
}

/// The names of the kinds in `all` this build holds, for messages.
fn compiled_names<K: Copy + std::fmt::Display>(all: &[K], compiled_in: fn(K) -> bool) -> String {
    all.iter()
        .filter(|&&k| compiled_in(k))
        .map(|k| k.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The camera backend: what every camera shares, and each backend's own
/// table (`[camera.gphoto2]`), checked by itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Backend (`sim`, `gphoto2`).
    #[serde(default = "default_camera_kind")]
    pub backend: CameraKind,
    /// Backend port (`usb:`, `ptpip:127.0.0.1:15740`).
    #[serde(default)]
    pub port: Option<String>,
    /// Seconds a camera call may take beyond its expected duration.
    #[serde(default = "default_call_timeout")]
    pub call_timeout_s: f64,
    /// Capture format.
    #[serde(default = "default_format")]
    pub format: devices::ImageFormat,
    /// Seconds per shot beyond the shutter time (mirror, processing,
    /// download), for estimates and the simulated camera.
    #[serde(default = "default_overhead")]
    pub overhead_s: f64,
    /// Camera health, read after every photograph: the capture pauses
    /// (stops, in an unattended run) when the battery is at or below this
    /// level, in percent, before it runs out.
    #[serde(default = "default_min_battery")]
    pub min_battery_percent: u8,
    /// Camera health: the capture pauses (stops, unattended) when fewer than
    /// this many photographs still fit on the card (by free bytes or by the
    /// camera's count of available shots) and more than that remain.
    #[serde(default = "default_min_shots")]
    pub min_shots_margin: u32,
    /// The camera's response curve (an `hdr calibrate` file) for merging
    /// JPEG brackets (`format = "jpeg"`); an absolute path, or relative to
    /// the working directory of the engine and of the merge workers. Raw
    /// brackets need none; a RAW+JPEG body is merged from its raws.
    #[serde(default)]
    pub response_curve: Option<PathBuf>,
    /// The last rung of the recovery ladder: a command that switches the
    /// camera's power off and on (`["uhubctl", "-a", "cycle", "-l", "1-1",
    /// "-p", "2"]`, a smart-plug script), run only after reopening and a
    /// USB reset have failed. Unset: the operator is asked instead.
    #[serde(default)]
    pub power_cycle: Option<Vec<String>>,
    /// Seconds to wait after the power-cycle command before looking for the
    /// body (it boots, then enumerates).
    #[serde(default = "default_power_cycle_settle")]
    pub power_cycle_settle_s: f64,
    /// Seconds to keep reopening the body after the settle wait, until it
    /// is back (at its new USB address, followed by its port path).
    #[serde(default = "default_power_cycle_wait")]
    pub power_cycle_wait_s: f64,
    /// The shortest time between two power cycles, in seconds: a body that
    /// drops off again sooner is failing, and the operator is asked.
    #[serde(default = "default_power_cycle_interval")]
    pub power_cycle_min_interval_s: f64,
    /// The `gphoto2` backend's own settings (`[camera.gphoto2]`).
    #[serde(default)]
    pub gphoto2: Gphoto2CameraConfig,
}

/// Settings of the `gphoto2` camera backend, `[camera.gphoto2]`: only that
/// backend reads them, and [`Gphoto2CameraConfig::validate`] checks them on
/// their own (whatever the backend, so a file is right before it is used).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gphoto2CameraConfig {
    /// The camera model as libgphoto2 names it (`Canon EOS 5D Mark II`,
    /// `PTP/IP Camera`); cameras are opened by model and port, never
    /// autodetected.
    #[serde(default)]
    pub model: Option<String>,
    /// Seconds to open the camera (default 30).
    #[serde(default)]
    pub open_timeout_s: Option<f64>,
    /// Seconds a capture may take beyond its shutter time (default 30).
    #[serde(default)]
    pub capture_timeout_s: Option<f64>,
    /// Seconds a shot waits for its file once the camera reported the
    /// capture complete, and for the rest of its files once the first came
    /// (default 2); then the camera is reported misconfigured.
    #[serde(default)]
    pub complete_grace_s: Option<f64>,
    /// HOME of the camera host, where libgphoto2 keeps its settings (`rig
    /// capture` puts it inside the session directory).
    #[serde(default)]
    pub home: Option<PathBuf>,
    /// The camera host's program and arguments (default: the
    /// `gphoto2-camera-host` binary next to the running program, else the
    /// `rig` binary's `camera-host` mode).
    #[serde(default)]
    pub host: Option<Vec<String>>,
    /// A body found on autofocus: `switch-to-manual` (default; refused when
    /// its lens switch owns the focus mode), `refuse`, or `allow` (each
    /// release waits for focus; a shot whose focus is not found fails as
    /// such).
    #[serde(default)]
    pub autofocus: AutofocusMode,
    /// Let a body that offers no memory card shoot to its RAM (each shot is
    /// downloaded from there; one whose download fails is lost on the body
    /// and taken again). Off: such a body is refused.
    #[serde(default)]
    pub allow_ram_target: bool,
    /// Stop (SIGTERM) the processes found holding the camera (the
    /// desktop's gphoto2 monitor, another capture program) and open it
    /// again. Off: the run stops naming them and the fix.
    #[serde(default)]
    pub stop_holders: bool,
    /// USB: the body's serial number (`gphoto2 --summary` prints it; `lsusb
    /// -v` as iSerial). With it the run opens that body among several of
    /// one model (`port = "usb:"` is then enough) and follows it by it
    /// after a power cycle or a move to another port, never taking another
    /// body for it. Unset: the body is followed by its physical port path.
    #[serde(default)]
    pub serial: Option<String>,
    /// Restart the camera host between photographs once its resident memory
    /// passes this many MiB (measured after every capture; libgphoto2 leaks
    /// in long event loops). Unset: never.
    #[serde(default)]
    pub host_rss_limit_mb: Option<f64>,
}

impl Gphoto2CameraConfig {
    /// The keys of this table, which older files set in `[camera]` itself.
    pub const KEYS: [&'static str; 11] = [
        "model",
        "open_timeout_s",
        "capture_timeout_s",
        "complete_grace_s",
        "home",
        "host",
        "autofocus",
        "allow_ram_target",
        "stop_holders",
        "serial",
        "host_rss_limit_mb",
    ];

    /// Checks the table's values; `bad` makes the error of a field
    /// (`camera.gphoto2.KEY`) and its reason.
    pub fn validate(&self, bad: &dyn Fn(&str, String) -> ConfigError) -> Result<(), ConfigError> {
        if let Some(mb) = self.host_rss_limit_mb {
            if !(mb.is_finite() && mb >= 16.0) {
                return Err(bad(
                    "camera.gphoto2.host_rss_limit_mb",
                    format!("{mb} MiB: a camera host needs more than that to run at all; give at least 16"),
                ));
            }
        }
        Ok(())
    }
}

/// What to do with a camera found on autofocus (`[camera.gphoto2] autofocus`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AutofocusMode {
    /// Switch it to manual focus; refuse it where the body does not let
    /// the host (its lens switch owns the focus mode).
    #[default]
    SwitchToManual,
    /// Refuse it: the operator sets the lens to MF.
    Refuse,
    /// Shoot with autofocus.
    Allow,
}

fn default_power_cycle_settle() -> f64 {
    10.0
}

fn default_power_cycle_wait() -> f64 {
    60.0
}

fn default_power_cycle_interval() -> f64 {
    600.0
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            backend: default_camera_kind(),
            port: None,
            call_timeout_s: default_call_timeout(),
            format: default_format(),
            overhead_s: default_overhead(),
            min_battery_percent: default_min_battery(),
            min_shots_margin: default_min_shots(),
            response_curve: None,
            power_cycle: None,
            power_cycle_settle_s: default_power_cycle_settle(),
            power_cycle_wait_s: default_power_cycle_wait(),
            power_cycle_min_interval_s: default_power_cycle_interval(),
            gphoto2: Gphoto2CameraConfig::default(),
        }
    }
}

/// The display backend.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisplayConfig {
    /// Backend: `sim` (the simulated monitor) or `x11` (a full-screen
    /// window on an X server's output, `display_x11`).
    #[serde(default = "default_display_kind")]
    pub backend: DisplayKind,
    /// `x11`: the output, by RandR name (`DVI-0`) or index (`0`, the
    /// default: the first active output).
    #[serde(default)]
    pub output: Option<String>,
    /// `x11`: the X display (`:0`); absent, `$DISPLAY`.
    #[serde(default)]
    pub x_display: Option<String>,
    /// `x11`: frames of black shown before each new pattern (0: none).
    #[serde(default)]
    pub black_between_frames: u32,
    /// `x11`: how a flip is confirmed: `auto` (Present where the server
    /// has it), `present` or `round-trip`.
    #[serde(default = "default_sync")]
    pub sync: String,
    /// `x11`: `override-redirect` (no window manager touches the window)
    /// or `fullscreen` (a managed window asking for full screen).
    #[serde(default = "default_window")]
    pub window: String,
    /// Refresh rate in Hz.
    #[serde(default = "default_refresh")]
    pub refresh_hz: f64,
    /// Frames to wait after a flip before the picture is steady.
    #[serde(default = "default_settle")]
    pub settle_frames: u32,
    /// Shortest exposure in refresh frames: a CRT is a scanned flash, and
    /// exposures of only a few frames catch a partial picture. A fraction
    /// counts as the next whole frame; 0 turns the rule off.
    #[serde(default = "default_min_frames")]
    pub min_exposure_frames: f64,
    /// What the plan does with shorter exposures: `refuse` (the
    /// configuration is an error) or `round-up` (the fastest camera speed
    /// spanning the minimum is used instead, and the plan says so).
    #[serde(default = "default_short_exposures")]
    pub short_exposures: String,
    /// `sim`: also publish what the monitor shows, and where the simulated
    /// operator aimed the camera, to this file (the `hemi-screen` format),
    /// with the virtual lab's spec beside it (`<file>.lab.json`), so that a
    /// camera simulator in another process (`ptpip-sim --screen-file FILE
    /// --lab FILE.lab.json`) photographs what the monitor shows. Relative to
    /// the configuration file.
    #[serde(default)]
    pub screen_file: Option<PathBuf>,
}

impl DisplayConfig {
    /// The CRT exposure rule of this display (`None` when
    /// `min_exposure_frames` is 0).
    pub fn crt_timing(&self) -> Option<hemi::crt::CrtTiming> {
        let frames = (self.min_exposure_frames - 1e-9).ceil();
        (frames >= 1.0).then(|| hemi::crt::CrtTiming {
            refresh_hz: self.refresh_hz,
            min_frames: frames.min(u32::MAX as f64) as u32,
            policy: if self.short_exposures == "round-up" {
                hemi::crt::ShortExposurePolicy::RoundUp
            } else {
                hemi::crt::ShortExposurePolicy::Refuse
            },
        })
    }
}

/// The photodiode box on a corner of the monitor (`aux_serial`'s line
/// protocol): before each shot the display waits until it reads the new
/// pattern, and the display's lag is measured with it once per session.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhotodiodeConfig {
    /// Serial port (give a stable path, `/dev/serial/by-id/...`).
    pub port: String,
    /// Baud rate.
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Milliseconds to wait for an answer before asking again.
    #[serde(default = "default_answer_ms")]
    pub answer_timeout_ms: u64,
    /// Monitor pixels under the box, `[x0, y0, x1, y1]` (end exclusive).
    #[serde(default = "default_region")]
    pub region: [u32; 4],
    /// Power law from drive level to light, for the level a picture should
    /// give under the box.
    #[serde(default = "default_diode_gamma")]
    pub gamma: f64,
    /// Seconds to wait for a pattern to be confirmed before the show fails.
    #[serde(default = "default_confirm_timeout")]
    pub confirm_timeout_s: f64,
    /// Milliseconds to wait after the display's steady time when the corner
    /// under the box does not change (the photodiode cannot tell).
    #[serde(default = "default_diode_settle")]
    pub settle_ms: f64,
    /// Milliseconds between reads.
    #[serde(default = "default_poll")]
    pub poll_ms: f64,
    /// Black-white cycles of the lag measurement.
    #[serde(default = "default_lag_trials")]
    pub lag_trials: u32,
}

impl Default for DisplayConfig {
    fn default() -> Self {
        DisplayConfig {
            backend: default_display_kind(),
            output: None,
            refresh_hz: default_refresh(),
            settle_frames: default_settle(),
            min_exposure_frames: default_min_frames(),
            x_display: None,
            black_between_frames: 0,
            sync: default_sync(),
            window: default_window(),
            short_exposures: default_short_exposures(),
            screen_file: None,
        }
    }
}

/// The recovery ladder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecoveryConfig {
    /// Retries of a busy camera before going up the ladder.
    #[serde(default = "default_busy_retries")]
    pub busy_retries: u32,
    /// First back-off pause in seconds (doubles each retry).
    #[serde(default = "default_backoff")]
    pub backoff_s: f64,
    /// Longest back-off pause in seconds.
    #[serde(default = "default_backoff_max")]
    pub backoff_max_s: f64,
    /// Reopen attempts before a USB reset.
    #[serde(default = "default_reopen")]
    pub reopen_attempts: u32,
    /// Failed attempts on one photograph before the operator is asked.
    #[serde(default = "default_max_attempts")]
    pub max_attempts: u32,
    /// Longest wait, in wall-clock seconds, for an operator (a monitor move,
    /// a camera check) in an attended run; then the run stops resumably.
    #[serde(default = "default_operator_timeout")]
    pub operator_timeout_s: f64,
}

fn default_operator_timeout() -> f64 {
    // A night: an operator who left in the evening answers in the morning.
    12.0 * 3600.0
}

impl Default for RecoveryConfig {
    fn default() -> Self {
        RecoveryConfig {
            busy_retries: default_busy_retries(),
            backoff_s: default_backoff(),
            backoff_max_s: default_backoff_max(),
            reopen_attempts: default_reopen(),
            max_attempts: default_max_attempts(),
            operator_timeout_s: default_operator_timeout(),
        }
    }
}

/// Disk margins.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiskConfig {
    /// Bytes to keep free beyond the plan's estimate.
    #[serde(default = "default_reserve")]
    pub reserve_bytes: u64,
    /// Pretend the disk has this many free bytes (tests, dry runs).
    #[serde(default)]
    pub assume_free_bytes: Option<u64>,
}

impl Default for DiskConfig {
    fn default() -> Self {
        DiskConfig {
            reserve_bytes: default_reserve(),
            assume_free_bytes: None,
        }
    }
}

/// The simulated lab behind `sim` backends.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Photograph model: `lab` (the default: the virtual lab's light
    /// transport, CRT and DSLR, `crate::lab_model::LabModel`, in builds
    /// with the `sim` feature) or `toy` (the cheap stand-in of
    /// `devices::sim::toy`, for tests of the engine's bookkeeping only).
    #[serde(default = "default_model")]
    pub model: SimModel,
    /// The virtual lab's scene: a `vlab::Scene` TOML file (relative to the
    /// configuration file); absent, the default scene.
    #[serde(default)]
    pub scene: Option<PathBuf>,
    /// Light transport precomputation of the `lab` model (samples, cells,
    /// seed; the seed also seeds the sensor noise).
    #[serde(default = "TransportOptions::quick")]
    pub transport: TransportOptions,
    /// Run on the virtual clock (else the system clock).
    #[serde(default = "yes")]
    pub virtual_clock: bool,
    /// Memory card capacity in bytes.
    #[serde(default = "default_card")]
    pub card_bytes: u64,
    /// The camera's battery.
    #[serde(default)]
    pub battery: SimBatteryConfig,
    /// Injected faults.
    #[serde(default)]
    pub faults: SimFaultsConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            model: default_model(),
            scene: None,
            transport: TransportOptions::quick(),
            virtual_clock: true,
            card_bytes: default_card(),
            battery: SimBatteryConfig::default(),
            faults: SimFaultsConfig::default(),
        }
    }
}

/// The simulated camera's battery: drained by every photograph; the camera
/// switches itself off when it is empty.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimBatteryConfig {
    /// Photographs one full charge lasts; 0: the camera runs on a mains
    /// adapter and never drains (the default).
    #[serde(default)]
    pub shots_per_charge: u64,
    /// Charge at the start, in percent.
    #[serde(default = "default_start_percent")]
    pub start_percent: f64,
}

impl Default for SimBatteryConfig {
    fn default() -> Self {
        SimBatteryConfig {
            shots_per_charge: 0,
            start_percent: default_start_percent(),
        }
    }
}

/// Injected camera faults.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimFaultsConfig {
    /// Fraction of camera calls that fail.
    #[serde(default)]
    pub rate: f64,
    /// Kinds the rate is shared among (the virtual lab's fault modes):
    /// `busy`, `io`, `hang`, `disconnect`, `stale`, `crash`. A full card
    /// comes from `sim.card_bytes`, or from `scripted`.
    #[serde(default)]
    pub kinds: Vec<String>,
    /// Seed of the draw.
    #[serde(default)]
    pub seed: u64,
    /// Camera call numbers at which the camera process crashes.
    #[serde(default)]
    pub crash_at: Vec<u64>,
    /// Faults at fixed calls, as the virtual lab scripts them: `{ op =
    /// "capture", nth = 3, kind = "io-error" }` (ops `set-exposure`,
    /// `capture`, `health`; kinds `busy`, `io-error`, `hang`, `disconnect`,
    /// `card-full`, `stale-file`, `crash`).
    #[serde(default)]
    pub scripted: Vec<ScheduledFault>,
}

/// The virtual lab's light transport precomputation (`[sim.transport]`):
/// the lab's own settings type, defined below both the lab and the rig so
/// that it reads the same with the lab compiled in or not. A key left out
/// takes the type's default; the whole table left out, the quick settings
/// of [`TransportOptions::quick`].
pub use devices::sim::lab_settings::TransportOptions;

/// A camera fault at a fixed call (`[[sim.faults.scripted]]`): the `nth`
/// call (from 1) of `op` fails as `kind`, the lab's own type.
pub use devices::sim::lab_settings::ScheduledFault;

fn yes() -> bool {
    true
}
fn default_iso() -> u32 {
    100
}
fn default_aperture() -> f32 {
    8.0
}
fn default_snr() -> f64 {
    20.0
}
fn default_noise_floor() -> f64 {
    2e-4
}
fn default_places() -> u32 {
    4
}
/// The finest calibration grid used when `calibration.tiles` is absent.
pub const DEFAULT_TILES: [u32; 2] = [16, 16];
fn default_camera_kind() -> CameraKind {
    CameraKind::Sim
}
fn default_display_kind() -> DisplayKind {
    DisplayKind::Sim
}
fn default_call_timeout() -> f64 {
    30.0
}
fn default_format() -> devices::ImageFormat {
    devices::ImageFormat::Raw
}
fn default_refresh() -> f64 {
    85.0
}
fn default_settle() -> u32 {
    3
}
fn default_min_frames() -> f64 {
    8.0
}
fn default_sync() -> String {
    "auto".into()
}
fn default_window() -> String {
    "override-redirect".into()
}
fn default_short_exposures() -> String {
    "refuse".into()
}
fn default_baud() -> u32 {
    115_200
}
fn default_answer_ms() -> u64 {
    500
}
fn default_region() -> [u32; 4] {
    [0, 0, 32, 32]
}
fn default_diode_gamma() -> f64 {
    2.2
}
fn default_confirm_timeout() -> f64 {
    2.0
}
fn default_diode_settle() -> f64 {
    100.0
}
fn default_poll() -> f64 {
    2.0
}
fn default_lag_trials() -> u32 {
    3
}

/// Values of `display.sync`.
pub const DISPLAY_SYNCS: [&str; 3] = ["auto", "present", "round-trip"];
/// Values of `display.window`.
pub const DISPLAY_WINDOWS: [&str; 2] = ["override-redirect", "fullscreen"];
/// Values of `display.short_exposures`.
pub const SHORT_EXPOSURE_POLICIES: [&str; 2] = ["refuse", "round-up"];
fn default_busy_retries() -> u32 {
    5
}
fn default_backoff() -> f64 {
    0.5
}
fn default_backoff_max() -> f64 {
    8.0
}
fn default_reopen() -> u32 {
    3
}
fn default_max_attempts() -> u32 {
    12
}
fn default_reserve() -> u64 {
    1 << 30
}
fn default_model() -> SimModel {
    SimModel::Lab
}
fn default_overhead() -> f64 {
    1.8
}
fn default_card() -> u64 {
    64 << 30
}
fn default_start_percent() -> f64 {
    100.0
}
fn default_min_battery() -> u8 {
    10
}
fn default_min_shots() -> u32 {
    10
}

/// Smallest calibration tile, in monitor pixels each way: a CRT's beam
/// spreads over its neighbours, so a finer tile's radiance is not its level's.
pub const MIN_TILE_MONITOR_PX: u32 = 4;
/// Smallest calibration tile, in camera pixels each way when the screen fills
/// the frame: the tile's sampled inner half (a quarter of the tile kept
/// clear on each side) must hold whole camera pixels, not blends with the
/// neighbouring tiles' levels, even when the screen fills only 90 % of the
/// frame and its edges are found to half a pixel.
pub const MIN_TILE_CAMERA_PX: u32 = 4;

/// Fault kind names accepted in `sim.faults.kinds`.
pub const FAULT_KINDS: [&str; 6] = ["busy", "io", "hang", "disconnect", "stale", "crash"];

/// The checks of one file: every error names it.
struct Check<'a> {
    origin: &'a Path,
}

impl Check<'_> {
    /// The error of `field`.
    fn bad(&self, field: &str, reason: String) -> ConfigError {
        ConfigError::Invalid {
            path: self.origin.into(),
            field: field.into(),
            reason,
        }
    }

    /// `v` is a finite number in `(0, max]`.
    fn positive(&self, field: &str, v: f64, max: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v > 0.0 && v <= max {
            Ok(())
        } else {
            Err(self.bad(field, format!("{v} is not between 0 and {max}")))
        }
    }

    /// `value` is one of `known`.
    fn one_of(&self, field: &str, value: &str, known: &[&str]) -> Result<(), ConfigError> {
        if known.contains(&value) {
            Ok(())
        } else {
            Err(self.bad(
                field,
                format!("`{value}` is not one of {}", known.join(", ")),
            ))
        }
    }
}

/// A name the file may give: table, key, what it names, whether a name is
/// known, and the known ones.
type NameCheck = (
    &'static str,
    &'static str,
    &'static str,
    fn(&str) -> bool,
    fn() -> String,
);

/// What the typed reading cannot say well, checked on the file's table
/// first: a backend or model name nobody registered (the message lists the
/// known ones).
fn check_names(raw: &toml::Table, v: &Check) -> Result<(), ConfigError> {
    let name = |table: &str, key: &str| {
        raw.get(table)
            .and_then(|t| t.get(key))
            .and_then(|n| n.as_str())
            .map(str::to_string)
    };
    let named: [NameCheck; 3] = [
        (
            "camera",
            "backend",
            "camera backend",
            |n| CameraKind::from_name(n).is_some(),
            CameraKind::names,
        ),
        (
            "display",
            "backend",
            "display backend",
            |n| DisplayKind::from_name(n).is_some(),
            DisplayKind::names,
        ),
        (
            "sim",
            "model",
            "model",
            |n| SimModel::from_name(n).is_some(),
            SimModel::names,
        ),
    ];
    for (table, key, what, known, names) in named {
        if let Some(n) = name(table, key).filter(|n| !known(n)) {
            return Err(v.bad(
                &format!("{table}.{key}"),
                format!("`{n}` is not a known {what} (known: {})", names()),
            ));
        }
    }
    Ok(())
}

/// How settings that older rigs wrote in `[camera]` itself, and that now
/// have their own table, are taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum OldCameraKeys {
    /// A file the operator writes: refused, naming the key and its new
    /// place, so that the file is fixed once rather than warned about on
    /// every run.
    Refuse,
    /// A session's own `config.toml`, written by the rig that started the
    /// session: read in their new place, so that a session started before
    /// the move can still be resumed, merged and viewed.
    Move,
}

/// The gphoto2 backend's settings in `[camera]` itself, where older files
/// set them, in the order of [`Gphoto2CameraConfig::KEYS`].
fn old_gphoto2_keys(raw: &toml::Table) -> Vec<&'static str> {
    let Some(camera) = raw.get("camera").and_then(|c| c.as_table()) else {
        return Vec::new();
    };
    Gphoto2CameraConfig::KEYS
        .iter()
        .copied()
        .filter(|k| camera.contains_key(*k))
        .collect()
}

/// The error of gphoto2 settings written in `[camera]` (`old`, not empty):
/// the first names the field; the message says where each goes.
fn moved_gphoto2_keys(old: &[&str], v: &Check) -> ConfigError {
    let first = old[0];
    let others = match &old[1..] {
        [] => String::new(),
        rest => format!(
            " (and so do {})",
            rest.iter()
                .map(|k| format!("`{k}`"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    v.bad(
        &format!("camera.{first}"),
        format!(
            "the gphoto2 backend's settings moved to their own table: write `{first}` under `[camera.gphoto2]`, as `camera.gphoto2.{first}`{others}"
        ),
    )
}

/// Moves the gphoto2 settings of an older session's `[camera]` into
/// `[camera.gphoto2]`; one note per key moved, naming the file, the key and
/// its new place. A key set in both places is refused: which of the two is
/// meant cannot be told.
fn move_old_gphoto2_keys(raw: &mut toml::Table, v: &Check) -> Result<Vec<String>, ConfigError> {
    let old = old_gphoto2_keys(raw);
    let Some(camera) = raw.get_mut("camera").and_then(|c| c.as_table_mut()) else {
        return Ok(Vec::new());
    };
    if old.is_empty() {
        return Ok(Vec::new());
    }
    let values: Vec<(&str, toml::Value)> = old
        .iter()
        .filter_map(|k| camera.remove(*k).map(|value| (*k, value)))
        .collect();
    let table = camera
        .entry("gphoto2")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .ok_or_else(|| {
            v.bad(
                "camera.gphoto2",
                "is not a table: the gphoto2 backend's settings go in `[camera.gphoto2]`".into(),
            )
        })?;
    let mut notes = Vec::new();
    for (key, value) in values {
        if table.contains_key(key) {
            return Err(v.bad(
                &format!("camera.{key}"),
                format!(
                    "set both here and in `[camera.gphoto2]`: keep only `camera.gphoto2.{key}`"
                ),
            ));
        }
        table.insert(key.to_string(), value);
        notes.push(format!(
            "{}: `camera.{key}` is read as `camera.gphoto2.{key}`: the session was started by an older rig, which kept the gphoto2 backend's settings in `[camera]`",
            v.origin.display()
        ));
    }
    Ok(notes)
}

impl PhotodiodeConfig {
    /// `[photodiode]`: port, timing and the region under the box.
    fn validate(&self, v: &Check) -> Result<(), ConfigError> {
        if self.port.trim().is_empty() {
            return Err(v.bad("photodiode.port", "name the serial port".into()));
        }
        if !(300..=4_000_000).contains(&self.baud) {
            return Err(v.bad(
                "photodiode.baud",
                format!("{} is not between 300 and 4000000", self.baud),
            ));
        }
        if !(1..=60_000).contains(&self.answer_timeout_ms) {
            return Err(v.bad(
                "photodiode.answer_timeout_ms",
                format!("{} is not between 1 and 60000", self.answer_timeout_ms),
            ));
        }
        let [x0, y0, x1, y1] = self.region;
        if x1 <= x0 || y1 <= y0 {
            return Err(v.bad(
                "photodiode.region",
                format!("[{x0}, {y0}, {x1}, {y1}] is empty: give [x0, y0, x1, y1] with x1 > x0 and y1 > y0"),
            ));
        }
        v.positive("photodiode.gamma", self.gamma, 10.0)?;
        v.positive(
            "photodiode.confirm_timeout_s",
            self.confirm_timeout_s,
            600.0,
        )?;
        v.positive("photodiode.poll_ms", self.poll_ms, 10_000.0)?;
        if !(self.settle_ms.is_finite() && (0.0..=60_000.0).contains(&self.settle_ms)) {
            return Err(v.bad(
                "photodiode.settle_ms",
                format!("{} is not between 0 and 60000", self.settle_ms),
            ));
        }
        if !(1..=100).contains(&self.lag_trials) {
            return Err(v.bad(
                "photodiode.lag_trials",
                format!("{} is not between 1 and 100", self.lag_trials),
            ));
        }
        Ok(())
    }
}

impl RecoveryConfig {
    /// `[recovery]`: back-off, attempts and the operator's time.
    fn validate(&self, v: &Check) -> Result<(), ConfigError> {
        v.positive("recovery.backoff_s", self.backoff_s, 600.0)?;
        v.positive("recovery.backoff_max_s", self.backoff_max_s, 3600.0)?;
        if self.backoff_max_s < self.backoff_s {
            return Err(v.bad(
                "recovery.backoff_max_s",
                format!(
                    "{} is below recovery.backoff_s = {}",
                    self.backoff_max_s, self.backoff_s
                ),
            ));
        }
        v.positive(
            "recovery.operator_timeout_s",
            self.operator_timeout_s,
            7.0 * 86400.0,
        )?;
        if self.max_attempts == 0 {
            return Err(v.bad("recovery.max_attempts", "must be at least 1".into()));
        }
        Ok(())
    }
}

impl SimFaultsConfig {
    /// `[sim.faults]`: rate, kinds and script (the virtual lab's fault
    /// plan, so only in builds with the `sim` feature, where the simulated
    /// camera would act them out).
    fn validate(&self, v: &Check, simulated: bool) -> Result<(), ConfigError> {
        if !(self.rate.is_finite() && (0.0..=0.5).contains(&self.rate)) {
            return Err(v.bad(
                "sim.faults.rate",
                format!("{} is not between 0 and 0.5", self.rate),
            ));
        }
        for (i, k) in self.kinds.iter().enumerate() {
            if k == "card-full" {
                return Err(v.bad(
                    &format!("sim.faults.kinds[{i}]"),
                    "the virtual lab's card fills by itself: set sim.card_bytes, or script it in sim.faults.scripted".into(),
                ));
            }
            if !FAULT_KINDS.contains(&k.as_str()) {
                return Err(v.bad(
                    &format!("sim.faults.kinds[{i}]"),
                    format!(
                        "`{k}` is not a fault kind (known: {})",
                        FAULT_KINDS.join(", ")
                    ),
                ));
            }
        }
        if self.rate > 0.0 && self.kinds.is_empty() {
            return Err(v.bad(
                "sim.faults.kinds",
                "a fault rate needs at least one kind".into(),
            ));
        }
        #[cfg(feature = "sim")]
        {
            let _ = simulated;
            vlab::FaultPlan::new(self.lab_fault_config())
                .map_err(|e| v.bad("sim.faults", e.to_string()))?;
        }
        #[cfg(not(feature = "sim"))]
        if simulated && self.any() {
            return Err(v.bad(
                "sim.faults",
                "injected faults are the virtual lab's fault plan, not compiled into this build: build with the `sim` cargo feature".into(),
            ));
        }
        Ok(())
    }

    /// Whether any fault is asked for.
    pub fn any(&self) -> bool {
        self.rate > 0.0 || !self.crash_at.is_empty() || !self.scripted.is_empty()
    }
}

// The virtual lab's form of `[sim.faults]`: the operator's rate shared
// among named kinds, handed to the lab when it is compiled in.

#[cfg(feature = "sim")]
impl SimFaultsConfig {
    /// The virtual lab's fault configuration: `rate` shared evenly among
    /// `kinds`, the scripted faults as they are.
    pub fn lab_fault_config(&self) -> vlab::faults::FaultConfig {
        let mut rates = vlab::faults::FaultRates::default();
        let each = self.rate / self.kinds.len().max(1) as f64;
        for k in &self.kinds {
            match k.as_str() {
                "busy" => rates.busy = each,
                "io" => rates.io_error = each,
                "hang" => rates.hang = each,
                "disconnect" => rates.disconnect = each,
                "stale" => rates.stale_file = each,
                "crash" => rates.crash = each,
                _ => {}
            }
        }
        vlab::faults::FaultConfig {
            scripted: self.scripted.clone(),
            rates,
            disconnect_downtime_s: 0.0,
        }
    }
}

/// The text of a configuration file, bounded before it is read: a
/// configuration is a few kilobytes.
fn read_config_text(path: &Path) -> Result<String, ConfigError> {
    hemi::Limits::from_env()
        .read_text(path)
        .map_err(|e| ConfigError::Parse {
            path: path.into(),
            message: e.to_string(),
        })
}

impl RigConfig {
    /// Reads, parses and validates a configuration file.
    pub fn load(path: &Path) -> Result<RigConfig, ConfigError> {
        RigConfig::from_toml_str(&read_config_text(path)?, path)
    }

    /// Reads, parses and validates a session's `config.toml` (the one
    /// [`crate::Session::open`] writes). A session started by an older rig
    /// may have the gphoto2 backend's settings in `[camera]`; they are read
    /// in `[camera.gphoto2]`, with a warning, where a file of the
    /// operator's ([`RigConfig::load`]) is refused.
    pub fn load_session(path: &Path) -> Result<RigConfig, ConfigError> {
        RigConfig::from_session_toml_str(&read_config_text(path)?, path)
    }

    /// Parses and validates TOML text; `origin` names it in errors and
    /// anchors relative paths.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<RigConfig, ConfigError> {
        RigConfig::parse(text, origin, OldCameraKeys::Refuse)
    }

    /// Parses and validates the text of a session's `config.toml`, as
    /// [`RigConfig::load_session`] does.
    pub fn from_session_toml_str(text: &str, origin: &Path) -> Result<RigConfig, ConfigError> {
        RigConfig::parse(text, origin, OldCameraKeys::Move)
    }

    fn parse(text: &str, origin: &Path, old_keys: OldCameraKeys) -> Result<RigConfig, ConfigError> {
        let parse = |e: toml::de::Error| ConfigError::Parse {
            path: origin.into(),
            message: e.to_string(),
        };
        let v = Check { origin };
        let mut raw: toml::Table = toml::from_str(text).map_err(parse)?;
        check_names(&raw, &v)?;
        let old = old_gphoto2_keys(&raw);
        if !old.is_empty() && old_keys == OldCameraKeys::Refuse {
            return Err(moved_gphoto2_keys(&old, &v));
        }
        let moved = move_old_gphoto2_keys(&mut raw, &v)?;
        for note in &moved {
            tracing::warn!("{note}");
        }
        // Read from the text itself where nothing moved, so that errors
        // keep their line and column.
        let mut cfg: RigConfig = if moved.is_empty() {
            toml::from_str(text).map_err(parse)?
        } else {
            toml::Value::Table(raw).try_into().map_err(parse)?
        };
        if let Some(file) = &cfg.geometry.file {
            if file.is_relative() {
                let base = origin.parent().unwrap_or(Path::new("."));
                cfg.geometry.file = Some(base.join(file));
            }
        }
        if let Some(file) = &cfg.sim.scene {
            if file.is_relative() {
                let base = origin.parent().unwrap_or(Path::new("."));
                cfg.sim.scene = Some(base.join(file));
            }
        }
        if let Some(file) = &cfg.display.screen_file {
            if file.is_relative() {
                let base = origin.parent().unwrap_or(Path::new("."));
                cfg.display.screen_file = Some(base.join(file));
            }
        }
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// The configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("configuration serialises")
    }

    /// The geometry: file or default, with the overrides applied.
    pub fn hemicube(&self) -> Result<Hemicube, ConfigError> {
        let origin = self.geometry.file.clone().unwrap_or_default();
        let mut cube = match &self.geometry.file {
            Some(f) => Hemicube::load(f).map_err(|e| ConfigError::Invalid {
                path: origin.clone(),
                field: "geometry.file".into(),
                reason: e.to_string(),
            })?,
            None => Hemicube::default(),
        };
        if let Some([w, h]) = self.geometry.camera {
            cube.camera.width = w;
            cube.camera.height = h;
        }
        if let Some([w, h]) = self.geometry.monitor {
            cube = cube.with_monitor_resolution(w, h);
        }
        if let Some([nu, nv]) = self.geometry.grid {
            cube = cube.with_grid(PatchGrid { nu, nv });
        }
        cube.validate().map_err(|e| ConfigError::Invalid {
            path: origin,
            field: "geometry".into(),
            reason: e.to_string(),
        })?;
        Ok(cube)
    }

    /// Checks every value, section by section.
    pub fn validate(&self, origin: &Path) -> Result<(), ConfigError> {
        let v = Check { origin };
        self.validate_capture(&v)?;
        self.validate_calibration(&v)?;
        self.validate_display(&v)?;
        if let Some(p) = &self.photodiode {
            p.validate(&v)?;
        }
        self.recovery.validate(&v)?;
        self.validate_backends(&v)?;
        self.validate_sim(&v)?;
        self.validate_camera(&v)?;
        self.validate_geometry(&v)
    }

    /// `[capture]`: sides, bracket, exposure and targets.
    fn validate_capture(&self, v: &Check) -> Result<(), ConfigError> {
        let c = &self.capture;
        if c.sides.is_empty() {
            return Err(v.bad("capture.sides", "at least one side is needed".into()));
        }
        for (i, s) in c.sides.iter().enumerate() {
            if c.sides[..i].contains(s) {
                return Err(v.bad(
                    &format!("capture.sides[{i}]"),
                    format!("`{s}` is listed twice"),
                ));
            }
        }
        if c.bracket.is_empty() {
            return Err(v.bad(
                "capture.bracket",
                "at least one shutter speed is needed".into(),
            ));
        }
        for i in 1..c.bracket.len() {
            if c.bracket[i] <= c.bracket[i - 1] {
                return Err(v.bad(
                    &format!("capture.bracket[{i}]"),
                    format!(
                        "`{}` does not follow `{}`: list speeds shortest first, each once",
                        c.bracket[i],
                        c.bracket[i - 1]
                    ),
                ));
            }
        }
        if !(50..=102_400).contains(&c.iso) {
            return Err(v.bad(
                "capture.iso",
                format!("{} is not between 50 and 102400", c.iso),
            ));
        }
        if !(c.aperture.is_finite() && (1.0..=64.0).contains(&c.aperture)) {
            return Err(v.bad(
                "capture.aperture",
                format!("f/{} is not between f/1 and f/64", c.aperture),
            ));
        }
        if !(c.target_snr.is_finite() && c.target_snr > 0.0 && c.target_snr <= 10_000.0) {
            return Err(v.bad(
                "capture.target_snr",
                format!("{} is not between 0 and 10000", c.target_snr),
            ));
        }
        if !(c.noise_floor.is_finite() && c.noise_floor > 0.0 && c.noise_floor < 1.0) {
            return Err(v.bad(
                "capture.noise_floor",
                format!(
                    "{} is not a fraction of white between 0 and 1",
                    c.noise_floor
                ),
            ));
        }
        if c.side_check == SideCheckMode::Direction && self.photographs_toy() {
            return Err(v.bad(
                "capture.side_check",
                "`direction` needs light transport; the `toy` model has none (use `light` or `auto`)"
                    .into(),
            ));
        }
        Ok(())
    }

    /// `[calibration]`: places, tiles and bracket.
    fn validate_calibration(&self, v: &Check) -> Result<(), ConfigError> {
        let cal = &self.calibration;
        if !(1..=16).contains(&cal.places) {
            return Err(v.bad(
                "calibration.places",
                format!("{} is not between 1 and 16", cal.places),
            ));
        }
        if let Some([tx, ty]) = cal.tiles {
            if !(1..=64).contains(&tx) || !(1..=64).contains(&ty) || tx * ty < 2 {
                return Err(v.bad(
                    "calibration.tiles",
                    format!("{tx}x{ty} is not between 1x2 and 64x64 tiles"),
                ));
            }
        }
        if let Some(b) = &cal.bracket {
            if b.is_empty() {
                return Err(v.bad(
                    "calibration.bracket",
                    "give at least one shutter speed or leave it out".into(),
                ));
            }
        }
        Ok(())
    }

    /// `[display]`: timing, the `x11` window's settings, and the CRT rule
    /// over every bracket.
    fn validate_display(&self, v: &Check) -> Result<(), ConfigError> {
        let d = &self.display;
        v.positive("display.refresh_hz", d.refresh_hz, 500.0)?;
        if !(d.min_exposure_frames.is_finite() && d.min_exposure_frames >= 0.0) {
            return Err(v.bad(
                "display.min_exposure_frames",
                format!("{} is not a frame count", d.min_exposure_frames),
            ));
        }
        v.one_of(
            "display.short_exposures",
            &d.short_exposures,
            &SHORT_EXPOSURE_POLICIES,
        )?;
        v.one_of("display.sync", &d.sync, &DISPLAY_SYNCS)?;
        v.one_of("display.window", &d.window, &DISPLAY_WINDOWS)?;
        if let Some(x) = &d.x_display {
            // `[host]:number[.screen]`; X11 TCP ports are 6000 + number.
            let number = x
                .rsplit_once(':')
                .map(|(_, n)| n.split('.').next().unwrap_or(""))
                .and_then(|n| n.parse::<u32>().ok());
            if !matches!(number, Some(n) if n <= 59_535) {
                return Err(v.bad(
                    "display.x_display",
                    format!("`{x}` is not an X display name such as `:0` or `host:1.0`"),
                ));
            }
        }
        if d.black_between_frames > 1000 {
            return Err(v.bad(
                "display.black_between_frames",
                format!("{} is not between 0 and 1000", d.black_between_frames),
            ));
        }
        // The CRT rule: refused speeds are errors here; rounded ones are
        // listed by the plan.
        if let Some(crt) = d.crt_timing() {
            let brackets = [
                ("capture.bracket", Some(&self.capture.bracket)),
                ("calibration.bracket", self.calibration.bracket.as_ref()),
            ];
            for (name, b) in brackets {
                for (i, s) in b.into_iter().flatten().enumerate() {
                    if let Err(e) = crt.check(*s) {
                        return Err(v.bad(&format!("{name}[{i}]"), e.to_string()));
                    }
                }
            }
        }
        Ok(())
    }

    /// The backends named are compiled into this build, and the simulated
    /// camera has a display it can watch.
    fn validate_backends(&self, v: &Check) -> Result<(), ConfigError> {
        let camera = self.camera.backend;
        if !camera.compiled_in() {
            return Err(v.bad(
                "camera.backend",
                format!(
                    "`{camera}` is not compiled into this build (build with the `{camera}` cargo feature; compiled in: {})",
                    compiled_names(CameraKind::ALL, CameraKind::compiled_in)
                ),
            ));
        }
        let display = self.display.backend;
        if !display.compiled_in() {
            return Err(v.bad(
                "display.backend",
                format!(
                    "`{display}` is not compiled into this build (build with the `{display}` cargo feature; compiled in: {})",
                    compiled_names(DisplayKind::ALL, DisplayKind::compiled_in)
                ),
            ));
        }
        // The simulated display alone is fine: a camera simulator outside the
        // process (PTP/IP) can watch the screen it publishes. The simulated
        // camera watches the simulated display, or the X server's
        // framebuffer under the `x11` window (the display path in the loop);
        // a display backend added later must give it a screen to watch.
        let watchable = matches!(display, DisplayKind::Sim | DisplayKind::X11);
        if camera == CameraKind::Sim && !watchable {
            return Err(v.bad(
                "display.backend",
                format!(
                    "the simulated camera needs a display it can watch, `sim` or `x11` (camera `{camera}`, display `{display}`)"
                ),
            ));
        }
        if self.display.screen_file.is_some() && display != DisplayKind::Sim {
            return Err(v.bad(
                "display.screen_file",
                format!("only the simulated display publishes a screen file (display `{display}`)"),
            ));
        }
        Ok(())
    }

    /// `[sim]`: the model (the virtual lab only in builds with the `sim`
    /// feature), its scene and transport, the faults and the battery.
    fn validate_sim(&self, v: &Check) -> Result<(), ConfigError> {
        let s = &self.sim;
        let simulated = self.camera.backend == CameraKind::Sim;
        if s.model == SimModel::Lab && simulated && !cfg!(feature = "sim") {
            return Err(v.bad(
                "sim.model",
                "`lab`, the virtual lab, is not compiled into this build: build with the `sim` cargo feature, or choose `model = \"toy\"`".into(),
            ));
        }
        if s.model == SimModel::Lab && self.display.screen_file.is_some() && !cfg!(feature = "sim")
        {
            return Err(v.bad(
                "display.screen_file",
                "the virtual lab's spec beside the screen file (`<file>.lab.json`) needs the virtual lab, not compiled into this build: build with the `sim` cargo feature, or choose `[sim] model = \"toy\"`".into(),
            ));
        }
        #[cfg(feature = "sim")]
        if s.model == SimModel::Lab {
            if let Some(scene) = &s.scene {
                vlab::Scene::load(scene).map_err(|e| v.bad("sim.scene", e.to_string()))?;
            }
        }
        s.transport
            .check()
            .map_err(|e| v.bad(&format!("sim.transport.{}", e.key), e.reason))?;
        s.faults.validate(v, simulated)?;
        if self.photographs_toy() && self.camera.format != devices::ImageFormat::Raw {
            return Err(v.bad(
                "camera.format",
                "the `toy` model writes raw files only".into(),
            ));
        }
        let b = &s.battery;
        if !(b.start_percent.is_finite() && b.start_percent > 0.0 && b.start_percent <= 100.0) {
            return Err(v.bad(
                "sim.battery.start_percent",
                format!("{} is not a charge between 0 and 100 %", b.start_percent),
            ));
        }
        Ok(())
    }

    /// `[camera]`: what every camera shares, then the backends' own
    /// tables.
    fn validate_camera(&self, v: &Check) -> Result<(), ConfigError> {
        let c = &self.camera;
        v.positive("camera.call_timeout_s", c.call_timeout_s, 3600.0)?;
        v.positive("camera.overhead_s", c.overhead_s, 600.0)?;
        if c.min_battery_percent >= 100 {
            return Err(v.bad(
                "camera.min_battery_percent",
                format!(
                    "{} % would pause at once: give a level below 100",
                    c.min_battery_percent
                ),
            ));
        }
        if let Some(cmd) = &c.power_cycle {
            if cmd.first().is_none_or(|p| p.trim().is_empty()) {
                return Err(v.bad(
                    "camera.power_cycle",
                    "empty: give the program, then its arguments (e.g. [\"uhubctl\", \"-a\", \"cycle\", \"-l\", \"1-1\", \"-p\", \"2\"])".into(),
                ));
            }
        }
        for (field, s) in [
            ("camera.power_cycle_settle_s", c.power_cycle_settle_s),
            ("camera.power_cycle_wait_s", c.power_cycle_wait_s),
            (
                "camera.power_cycle_min_interval_s",
                c.power_cycle_min_interval_s,
            ),
        ] {
            if !(s.is_finite() && s >= 0.0) {
                return Err(v.bad(field, format!("{s} is not a number of seconds >= 0")));
            }
        }
        if c.min_shots_margin == 0 {
            return Err(v.bad(
                "camera.min_shots_margin",
                "must be at least 1: the photograph after the pause must still fit".into(),
            ));
        }
        c.gphoto2.validate(&|field, reason| v.bad(field, reason))
    }

    /// The geometry (file and overrides) and the calibration tiles on it.
    fn validate_geometry(&self, v: &Check) -> Result<(), ConfigError> {
        let cube = self.hemicube().map_err(|e| match e {
            ConfigError::Invalid { field, reason, .. } if field == "geometry" => {
                ConfigError::Invalid {
                    path: v.origin.into(),
                    field,
                    reason,
                }
            }
            other => other,
        })?;
        self.check_tiles(&cube)
            .map_err(|reason| v.bad("calibration.tiles", reason))
    }

    /// The calibration's ramp tiles: `calibration.tiles`, or when absent
    /// the finest grid up to [`DEFAULT_TILES`] whose tiles pass
    /// [`MIN_TILE_MONITOR_PX`] and [`MIN_TILE_CAMERA_PX`] on `cube`.
    pub fn calibration_tiles(&self, cube: &Hemicube) -> [u32; 2] {
        if let Some(t) = self.calibration.tiles {
            return t;
        }
        let mut mon = (u32::MAX, u32::MAX);
        for side in &self.capture.sides {
            if let Some(s) = cube.side(*side) {
                mon = (mon.0.min(s.monitor.px_w), mon.1.min(s.monitor.px_h));
            }
        }
        let fit = |finest: u32, monitor: u32, camera: u32| {
            finest
                .min(monitor / MIN_TILE_MONITOR_PX)
                .min(camera / MIN_TILE_CAMERA_PX)
                .max(1)
        };
        let tx = fit(DEFAULT_TILES[0], mon.0, cube.camera.width);
        let ty = fit(DEFAULT_TILES[1], mon.1, cube.camera.height);
        // At least two tiles: one picture cannot hold black and white alone.
        if tx * ty < 2 {
            [2, 1]
        } else {
            [tx, ty]
        }
    }

    /// Whether the ramp tiles are coarse enough for every captured side's
    /// monitor and for the camera: each tile at least
    /// [`MIN_TILE_MONITOR_PX`] monitor pixels and [`MIN_TILE_CAMERA_PX`]
    /// camera pixels each way (the camera aimed so that the screen fills
    /// the frame, the most it can). Finer tiles blend with their
    /// neighbours' levels, and the response measured from them makes
    /// patterns dark.
    fn check_tiles(&self, cube: &Hemicube) -> Result<(), String> {
        let [tx, ty] = self.calibration_tiles(cube);
        for side in &self.capture.sides {
            let Some(setup) = cube.side(*side) else {
                continue;
            };
            let (mw, mh) = (setup.monitor.px_w, setup.monitor.px_h);
            // Tiles are cut at floor(i * len / n): the narrowest has floor(len / n).
            let (w, h) = (mw / tx, mh / ty);
            let max = |len: u32, min: u32| (len / min).max(1);
            if w < MIN_TILE_MONITOR_PX || h < MIN_TILE_MONITOR_PX {
                return Err(format!(
                    "{tx}x{ty} tiles on the {side} side's {mw}x{mh} monitor are {w}x{h} pixels: \
                     a tile needs at least {MIN_TILE_MONITOR_PX}x{MIN_TILE_MONITOR_PX} monitor pixels \
                     (at most {}x{} tiles), else its light blends with its neighbours' levels",
                    max(mw, MIN_TILE_MONITOR_PX),
                    max(mh, MIN_TILE_MONITOR_PX),
                ));
            }
        }
        let (cw, ch) = (cube.camera.width, cube.camera.height);
        let (w, h) = (cw / tx, ch / ty);
        if w < MIN_TILE_CAMERA_PX || h < MIN_TILE_CAMERA_PX {
            return Err(format!(
                "{tx}x{ty} tiles cover {w}x{h} pixels of the {cw}x{ch} camera even with the screen \
                 filling the frame: a tile needs at least {MIN_TILE_CAMERA_PX}x{MIN_TILE_CAMERA_PX} \
                 camera pixels (at most {}x{} tiles)",
                (cw / MIN_TILE_CAMERA_PX).max(1),
                (ch / MIN_TILE_CAMERA_PX).max(1),
            ));
        }
        Ok(())
    }

    /// Stable hash of the configuration (its canonical TOML).
    pub fn hash(&self) -> String {
        blake3::hash(self.to_toml().as_bytes()).to_hex().to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const SMALL: &str = r#"
name = "small"
[geometry]
camera = [48, 36]
monitor = [64, 48]
grid = [2, 2]
[capture]
sides = ["back", "left"]
pattern_set = "report9"
bracket = ["1/8", "0.5", "2"]
aperture = 22.0
"#;

    fn check(text: &str, field: &str, reason: &str) {
        let e = RigConfig::from_toml_str(text, Path::new("cfg/rig.toml")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("cfg/rig.toml"), "{msg}");
        assert!(msg.contains(field), "wanted field `{field}` in: {msg}");
        assert!(msg.contains(reason), "wanted `{reason}` in: {msg}");
    }

    #[test]
    #[cfg_attr(not(feature = "sim"), ignore = "needs the virtual lab (feature `sim`)")]
    fn small_config_loads_and_roundtrips() {
        let cfg = RigConfig::from_toml_str(SMALL, Path::new("x.toml")).unwrap();
        assert_eq!(cfg.capture.sides, vec![Side::Back, Side::Left]);
        assert!(cfg.capture.adaptive);
        let cube = cfg.hemicube().unwrap();
        assert_eq!((cube.camera.width, cube.sides[0].monitor.px_w), (48, 64));
        let again = RigConfig::from_toml_str(&cfg.to_toml(), Path::new("x.toml")).unwrap();
        assert_eq!(again, cfg);
        assert_eq!(again.hash(), cfg.hash());
        // The virtual lab is the simulated camera's default model.
        assert_eq!(cfg.sim.model, SimModel::Lab);
    }

    /// The rehearsal of a configuration for real hardware (camera over
    /// gphoto2 in JPEG with its curve, an X window, the photodiode, faults,
    /// the light check) is a valid configuration of the simulated
    /// devices with the same plan; its battery and card are kept.
    #[test]
    fn a_hardware_configuration_rehearses_its_plan_on_the_simulated_devices() {
        let text = format!(
            "{SMALL}side_check = \"light\"\n[camera]\nbackend = \"gphoto2\"\nport = \"usb:\"\nformat = \"jpeg\"\nresponse_curve = \"/etc/rig/cam.json\"\npower_cycle = [\"uhubctl\"]\nmin_battery_percent = 30\n[display]\nbackend = \"x11\"\noutput = \"DVI-0\"\n[photodiode]\nport = \"/dev/ttyUSB0\"\n[sim]\nmodel = \"lab\"\nvirtual_clock = false\ncard_bytes = 5000000\n[sim.battery]\nshots_per_charge = 40\n[sim.faults]\nrate = 0.2\nkinds = [\"busy\"]\n"
        );
        let hardware: RigConfig = toml::from_str(&text).unwrap();
        let r = hardware.rehearsal(Path::new("rehearsal")).unwrap();
        r.validate(Path::new("rehearsal")).unwrap();
        assert_eq!(
            (r.camera.backend, r.display.backend, r.sim.model),
            (CameraKind::Sim, DisplayKind::Sim, SimModel::Toy)
        );
        assert!(r.sim.virtual_clock && !r.sim.faults.any());
        assert!(r.photodiode.is_none() && r.camera.power_cycle.is_none());
        assert_eq!(r.camera.format, devices::ImageFormat::Raw);
        assert_eq!(r.side_check(), SideCheckMode::Light);
        assert_eq!(
            (r.sim.card_bytes, r.sim.battery.shots_per_charge),
            (5000000, 40)
        );
        assert_eq!(r.camera.min_battery_percent, 30);
        let (a, b) = (
            crate::Plan::from_config(&hardware).unwrap().estimate(),
            crate::Plan::from_config(&r).unwrap().estimate(),
        );
        assert_eq!((a.n_photos, a.camera_time), (b.n_photos, b.camera_time));
        assert_eq!(r.capture, hardware.capture);
        // The toy has no light transport: a side is judged by its light.
        let mut direction = hardware.clone();
        direction.capture.side_check = SideCheckMode::Direction;
        let r = direction.rehearsal(Path::new("rehearsal")).unwrap();
        r.validate(Path::new("rehearsal")).unwrap();
        assert_eq!(r.side_check(), SideCheckMode::Light);
        // A full-size camera photographs thumbnails in rehearsal, the plan
        // unchanged (the calibration keeps its tiles).
        let example = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/rig.example.toml"
        ));
        // Parsed, not checked: builds without the virtual lab refuse the
        // example's `lab` model, which the rehearsal replaces.
        let mut big: RigConfig =
            toml::from_str(&std::fs::read_to_string(example).unwrap()).unwrap();
        big.geometry.camera = Some([5616, 3744]);
        big.capture.side_check = SideCheckMode::Light;
        let r = big.rehearsal(Path::new("rehearsal")).unwrap();
        r.validate(Path::new("rehearsal")).unwrap();
        let c = r.hemicube().unwrap().camera;
        assert_eq!((c.width, c.height), (REHEARSAL_CAMERA_WIDTH, 214));
        let (a, b) = (
            crate::Plan::from_config(&big).unwrap().estimate(),
            crate::Plan::from_config(&r).unwrap().estimate(),
        );
        assert_eq!((a.n_photos, a.camera_time), (b.n_photos, b.camera_time));
        assert!(b.disk_bytes * 300 < a.disk_bytes, "{b:?} {a:?}");
    }

    /// Backend and model names read as their kinds and are written back
    /// as the same names.
    #[test]
    fn backend_names_read_and_write_as_in_the_file() {
        let text = format!(
            "{SMALL}[camera]\nbackend = \"gphoto2\"\nport = \"usb:\"\n[camera.gphoto2]\nmodel = \"PTP/IP Camera\"\nautofocus = \"refuse\"\n[display]\nbackend = \"x11\"\n[sim]\nmodel = \"toy\"\n"
        );
        let cfg: RigConfig = toml::from_str(&text).unwrap();
        assert_eq!(cfg.camera.backend, CameraKind::Gphoto2);
        assert_eq!(cfg.display.backend, DisplayKind::X11);
        assert_eq!(cfg.sim.model, SimModel::Toy);
        assert_eq!(cfg.camera.gphoto2.model.as_deref(), Some("PTP/IP Camera"));
        assert_eq!(cfg.camera.gphoto2.autofocus, AutofocusMode::Refuse);
        let again = cfg.to_toml();
        for line in [
            "backend = \"gphoto2\"",
            "backend = \"x11\"",
            "model = \"toy\"",
            "[camera.gphoto2]",
        ] {
            assert!(again.contains(line), "{line} in:\n{again}");
        }
        let back: RigConfig = toml::from_str(&again).unwrap();
        assert_eq!(back, cfg);
        for kind in CameraKind::ALL {
            assert_eq!(CameraKind::from_name(kind.as_str()), Some(*kind));
        }
        assert_eq!(DisplayKind::names(), "sim, x11");
        assert_eq!(SimModel::from_name("lab"), Some(SimModel::Lab));
        assert_eq!(SimModel::from_name("Lab"), None);
    }

    /// A value of each gphoto2 setting, as TOML.
    fn gphoto2_value(key: &str) -> &'static str {
        match key {
            "host" => "[\"h\"]",
            "allow_ram_target" | "stop_holders" => "true",
            "autofocus" => "\"allow\"",
            "open_timeout_s" | "capture_timeout_s" | "complete_grace_s" | "host_rss_limit_mb" => {
                "30.0"
            }
            _ => "\"x\"",
        }
    }

    /// A gphoto2 setting written in `[camera]`, as older files did, is
    /// refused with the file, the field and the place it moved to, not as
    /// an unknown field; so is each of several, named in one message.
    #[test]
    fn gphoto2_settings_in_the_camera_table_are_refused_naming_their_new_place() {
        for key in Gphoto2CameraConfig::KEYS {
            let value = gphoto2_value(key);
            let old = format!("{SMALL}[camera]\nbackend = \"gphoto2\"\n{key} = {value}\n");
            let e = RigConfig::from_toml_str(&old, Path::new("cfg/rig.toml")).unwrap_err();
            assert_eq!(e.field(), Some(format!("camera.{key}").as_str()), "{e}");
            let msg = e.to_string();
            assert!(
                msg.starts_with(&format!("cfg/rig.toml: field `camera.{key}`")),
                "{msg}"
            );
            assert!(
                msg.contains(&format!(
                    "write `{key}` under `[camera.gphoto2]`, as `camera.gphoto2.{key}`"
                )),
                "{msg}"
            );
            assert!(!msg.contains("unknown field"), "{msg}");
            // Where the message says, it is read.
            let new = format!(
                "{SMALL}[camera]\nbackend = \"gphoto2\"\n[camera.gphoto2]\n{key} = {value}\n"
            );
            let cfg = RigConfig::from_toml_str(&new, Path::new("cfg/rig.toml")).unwrap();
            assert_ne!(cfg.camera.gphoto2, Gphoto2CameraConfig::default(), "{key}");
        }
        // Several: the first in the table's order is the field, the others
        // are named too.
        check(
            &format!("{SMALL}[camera]\nstop_holders = true\nmodel = \"x\"\nserial = \"1\"\n"),
            "camera.model",
            "(and so do `stop_holders`, `serial`)",
        );
        // A file on disk names its path.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rig.toml");
        std::fs::write(&path, format!("{SMALL}[camera]\nhome = \"/var/lib/rig\"\n")).unwrap();
        let msg = RigConfig::load(&path).unwrap_err().to_string();
        assert!(
            msg.starts_with(&format!("{}: field `camera.home`", path.display())),
            "{msg}"
        );
        assert!(msg.contains("`camera.gphoto2.home`"), "{msg}");
        check(
            &format!("{SMALL}[camera.gphoto2]\nbackend = \"sim\"\n"),
            "backend",
            "unknown field",
        );
    }

    /// A session's `config.toml` written by an older rig, with the gphoto2
    /// settings in `[camera]`, reads as the same settings in
    /// `[camera.gphoto2]` (so the session can still be resumed, merged and
    /// viewed); set in both places they are refused.
    #[test]
    #[cfg_attr(not(feature = "sim"), ignore = "needs the virtual lab (feature `sim`)")]
    fn an_older_sessions_gphoto2_settings_are_read_in_their_new_place() {
        for key in Gphoto2CameraConfig::KEYS {
            let value = gphoto2_value(key);
            let old = format!("{SMALL}[camera]\nbackend = \"gphoto2\"\n{key} = {value}\n");
            let new = format!(
                "{SMALL}[camera]\nbackend = \"gphoto2\"\n[camera.gphoto2]\n{key} = {value}\n"
            );
            let origin = Path::new("session/config.toml");
            let read_old = RigConfig::from_session_toml_str(&old, origin).unwrap();
            let read_new = RigConfig::from_session_toml_str(&new, origin).unwrap();
            assert_eq!(read_old, read_new, "{key}");
            assert_eq!(read_new, RigConfig::from_toml_str(&new, origin).unwrap());
            let mut raw: toml::Table = toml::from_str(&old).unwrap();
            let notes = move_old_gphoto2_keys(
                &mut raw,
                &Check {
                    origin: Path::new("s/config.toml"),
                },
            )
            .unwrap();
            assert_eq!(notes.len(), 1, "{notes:?}");
            assert!(
                notes[0].starts_with(&format!(
                    "s/config.toml: `camera.{key}` is read as `camera.gphoto2.{key}`"
                )),
                "{}",
                notes[0]
            );
            let both = format!("{old}[camera.gphoto2]\n{key} = {value}\n");
            let msg = RigConfig::from_session_toml_str(&both, Path::new("cfg/rig.toml"))
                .unwrap_err()
                .to_string();
            assert!(msg.contains(&format!("camera.{key}")), "{msg}");
            assert!(
                msg.contains(&format!("keep only `camera.gphoto2.{key}`")),
                "{msg}"
            );
        }
        // The whole `[camera]` of an older session's config.toml, with the
        // keys it always wrote, reads as the same settings.
        let session = format!(
            "{SMALL}[camera]\nbackend = \"sim\"\ncall_timeout_s = 30.0\nformat = \"raw\"\noverhead_s = 1.8\n\
             min_battery_percent = 10\nmin_shots_margin = 10\nautofocus = \"refuse\"\n\
             allow_ram_target = false\nstop_holders = true\npower_cycle_settle_s = 5.0\n"
        );
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, &session).unwrap();
        let cfg = RigConfig::load_session(&path).unwrap();
        assert_eq!(cfg.camera.gphoto2.autofocus, AutofocusMode::Refuse);
        assert!(cfg.camera.gphoto2.stop_holders);
        assert!(!cfg.camera.gphoto2.allow_ram_target);
        assert_eq!(cfg.camera.power_cycle_settle_s, 5.0);
        // Its canonical form is today's, which any reader takes.
        let again = RigConfig::from_toml_str(&cfg.to_toml(), Path::new("x.toml")).unwrap();
        assert_eq!(again, cfg);
        let msg = RigConfig::from_session_toml_str(
            &format!("{SMALL}[camera]\nmodel = \"x\"\ngphoto2 = 3\n"),
            Path::new("cfg/rig.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            msg.contains("camera.gphoto2") && msg.contains("is not a table"),
            "{msg}"
        );
    }

    /// `[sim.transport]` is the lab's own settings type: a key left out
    /// takes its default, the table left out the quick settings.
    #[test]
    fn transport_settings_are_the_labs_own() {
        let cfg = RigConfig::from_toml_str(SMALL, Path::new("t.toml")).unwrap();
        assert_eq!(cfg.sim.transport, TransportOptions::quick());
        let cfg = RigConfig::from_toml_str(
            &format!("{SMALL}[sim.transport]\nsamples = 3\n"),
            Path::new("t.toml"),
        )
        .unwrap();
        assert_eq!(
            cfg.sim.transport,
            TransportOptions {
                samples: 3,
                ..TransportOptions::default()
            }
        );
        let text = format!(
            "{SMALL}[[sim.faults.scripted]]\nop = \"capture\"\nnth = 3\nkind = \"io-error\"\n"
        );
        let cfg = RigConfig::from_toml_str(&text, Path::new("t.toml")).unwrap();
        assert_eq!(
            cfg.sim.faults.scripted,
            [ScheduledFault {
                op: devices::sim::lab_settings::CameraOp::Capture,
                nth: 3,
                kind: devices::sim::lab_settings::FaultKind::IoError,
            }]
        );
    }

    /// Without the virtual lab compiled in, a configuration photographing
    /// through it is refused, naming the feature; the `toy` model runs.
    #[cfg(not(feature = "sim"))]
    #[test]
    fn the_lab_model_needs_the_sim_feature() {
        check(SMALL, "sim.model", "build with the `sim` cargo feature");
        let toy = format!("{SMALL}[sim]\nmodel = \"toy\"\n");
        RigConfig::from_toml_str(&toy, Path::new("t.toml")).unwrap();
        check(
            &format!("{toy}[sim.faults]\ncrash_at = [3]\n"),
            "sim.faults",
            "build with the `sim` cargo feature",
        );
    }

    #[test]
    #[cfg_attr(not(feature = "sim"), ignore = "needs the virtual lab (feature `sim`)")]
    fn bad_configurations_name_field_and_reason() {
        check(
            &SMALL.replace("\"left\"]", "\"back\"]"),
            "capture.sides[1]",
            "listed twice",
        );
        check(
            &SMALL.replace("\"0.5\"", "\"1/7\""),
            "line 10",
            "`1/7` is not a shutter speed",
        );
        check(
            &SMALL.replace("\"0.5\", \"2\"", "\"2\", \"0.5\""),
            "capture.bracket[2]",
            "shortest first",
        );
        check(
            &SMALL.replace("\"1/8\"", "\"1/250\""),
            "capture.bracket[0]",
            "partial picture",
        );
        check(
            &SMALL.replace("grid = [2, 2]", "grid = [0, 2]"),
            "geometry",
            "between 1x1 and 64x64",
        );
        check(
            &format!("{SMALL}iso = 3\n"),
            "capture.iso",
            "between 50 and 102400",
        );
        check(
            &format!("{SMALL}frobnicate = 1\n"),
            "frobnicate",
            "unknown field",
        );
        check(
            &format!("{SMALL}[camera]\nbackend = \"canon\"\n"),
            "camera.backend",
            "not a known camera backend",
        );
        check(
            &format!("{SMALL}[camera]\ncall_timeout_s = -1\n"),
            "camera.call_timeout_s",
            "between 0",
        );
        check(
            &format!("{SMALL}[recovery]\nbackoff_s = 4\nbackoff_max_s = 1\n"),
            "recovery.backoff_max_s",
            "below",
        );
        check(
            &format!("{SMALL}[sim]\nscene = \"no-such-scene.toml\"\n"),
            "sim.scene",
            "no-such-scene.toml",
        );
        check(
            &format!("{SMALL}[sim.transport]\nsamples = 0\n"),
            "sim.transport.samples",
            "0 is not between 1 and 4096",
        );
        check(
            &format!("{SMALL}[sim.faults]\nrate = 0.05\nkinds = [\"gremlins\"]\n"),
            "sim.faults.kinds[0]",
            "not a fault kind",
        );
        check(
            &format!("{SMALL}[sim.faults]\nrate = 0.05\n"),
            "sim.faults.kinds",
            "at least one kind",
        );
        check(
            &SMALL.replace("pattern_set = \"report9\"", "pattern_set = \"report10\""),
            "pattern_set",
            "report10",
        );
        check(
            &SMALL.replace("sides = [\"back\", \"left\"]", "sides = [\"front\"]"),
            "sides",
            "front",
        );
        let e = RigConfig::load(Path::new("/nonexistent/rig.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/rig.toml"), "{e}");
        check(
            &format!("{SMALL}[sim.faults]\nrate = 0.05\nkinds = [\"card-full\"]\n"),
            "sim.faults.kinds[0]",
            "fills by itself",
        );
        check(
            &format!(
                "{SMALL}[[sim.faults.scripted]]\nop = \"health\"\nnth = 1\nkind = \"io-error\"\n"
            ),
            "sim.faults",
            "cannot happen during",
        );
        check(
            &format!("{SMALL}[camera]\nmin_battery_percent = 100\n"),
            "camera.min_battery_percent",
            "below 100",
        );
        check(
            &format!("{SMALL}[camera]\npower_cycle = []\n"),
            "camera.power_cycle",
            "give the program",
        );
        check(
            &format!("{SMALL}[camera]\npower_cycle_settle_s = -1.0\n"),
            "camera.power_cycle_settle_s",
            "number of seconds",
        );
        check(
            &format!("{SMALL}[camera.gphoto2]\nhost_rss_limit_mb = 2.0\n"),
            "camera.gphoto2.host_rss_limit_mb",
            "at least 16",
        );
        check(
            &format!("{SMALL}[camera]\nmin_shots_margin = 0\n"),
            "camera.min_shots_margin",
            "at least 1",
        );
        check(
            &format!("{SMALL}[sim.battery]\nshots_per_charge = 500\nstart_percent = 0\n"),
            "sim.battery.start_percent",
            "between 0 and 100",
        );
        check(
            &format!("{SMALL}side_check = \"direction\"\n[sim]\nmodel = \"toy\"\n"),
            "capture.side_check",
            "needs light transport",
        );
    }

    #[test]
    #[cfg_attr(not(feature = "sim"), ignore = "needs the virtual lab (feature `sim`)")]
    fn calibration_tiles_must_suit_the_monitor_and_the_camera() {
        // 32x16 tiles on the 64x48 monitor are 2x3 pixels.
        check(
            &format!("{SMALL}[calibration]\ntiles = [32, 16]\n"),
            "calibration.tiles",
            "32x16 tiles on the back side's 64x48 monitor are 2x3 pixels",
        );
        check(
            &format!("{SMALL}[calibration]\ntiles = [32, 16]\n"),
            "calibration.tiles",
            "at most 16x12 tiles",
        );
        // 8x8 tiles suit the monitor (8x6 pixels) but not a 16x12 camera.
        check(
            &format!(
                "{}[calibration]\ntiles = [8, 8]\n",
                SMALL.replace("[48, 36]", "[16, 12]")
            ),
            "calibration.tiles",
            "cover 2x1 pixels of the 16x12 camera",
        );
        let ok = |text: &str| RigConfig::from_toml_str(text, Path::new("t.toml")).unwrap();
        let explicit = ok(&format!("{SMALL}[calibration]\ntiles = [4, 4]\n"));
        let cube = explicit.hemicube().unwrap();
        assert_eq!(explicit.calibration_tiles(&cube), [4, 4]);
        // Absent, the finest grid up to 16x16 that passes both rules.
        let auto = ok(SMALL);
        assert_eq!(auto.calibration.tiles, None);
        assert_eq!(auto.calibration_tiles(&cube), [12, 9]);
        let big = ok(&SMALL
            .replace("camera = [48, 36]", "camera = [640, 480]")
            .replace("monitor = [64, 48]", "monitor = [1024, 768]"));
        assert_eq!(big.calibration_tiles(&big.hemicube().unwrap()), [16, 16]);
        // The resolved default passes the check it is built from.
        let tiny = ok(&SMALL
            .replace("camera = [48, 36]", "camera = [8, 6]")
            .replace("monitor = [64, 48]", "monitor = [8, 8]"));
        assert_eq!(tiny.calibration_tiles(&tiny.hemicube().unwrap()), [2, 1]);
    }
}
