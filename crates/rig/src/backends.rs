//! The backend registry: configuration names to device constructors.
//!
//! Each device kind has a static table ([`CAMERA_BACKENDS`],
//! [`DISPLAY_BACKENDS`]) of `(name, constructor)`. Adding a backend (the
//! `gphoto2` camera, the `x11` display) is one entry in a table plus its
//! constructor function; nothing else in the engine changes. The simulated
//! backends share one [`SimLab`] (clock, screen, monitor placement, camera
//! world), built on first use inside the [`BuildContext`].
//!
//! The simulated camera photographs through the model named by `sim.model`:
//! `lab` (the default) is the virtual lab (`crate::lab_model::LabModel`:
//! the scene's light transport, precomputed once per process by
//! `lab_of`, the CRT and the DSLR), whose transport also gives the ground
//! truth of re-lighting (`SimLab::lab`); `toy` is a cheap stand-in kept
//! for tests of the engine's bookkeeping (journal, crashes, faults, long
//! runs), never the default. The virtual lab, and with it the `lab` model
//! and injected faults, is compiled in with the `sim` cargo feature only.
//!
//! A new camera backend is its own crate, its name in
//! [`crate::config::CameraKind`], its row in [`CAMERA_BACKENDS`] and its own
//! table in the configuration (`[camera.NAME]`); docs/camera.md lists the
//! files.

pub use crate::build_context::{BackendError, BuildContext, CameraFactory, SimBattery, SimLab};
use crate::config::{CameraKind, DisplayKind, RigConfig, SimModel};
#[cfg(feature = "sim")]
use crate::lab_model::{shared_lab, LabFaults, LabModel, LabSpec, LabTiming};
use crate::operator::{Operator, OperatorReply};
use crate::run_state::OperatorRequest;
use devices::sim::toy::ToyModel;
use devices::sim::{
    CameraView, FaultSource, MonitorPlacement, NoFaults, ShotTiming, SimCamera, SimDisplay,
    SimTiming, SimWorld,
};
use devices::{Camera, CameraError, Clock, Display, SharedScreen, SystemClock, VirtualClock};
use std::sync::Arc;
use std::time::Duration;

/// Builds a display from the configuration.
pub type DisplayBuilder =
    fn(&RigConfig, &mut BuildContext) -> Result<Box<dyn Display>, BackendError>;

/// A camera backend.
pub struct CameraBackend {
    /// The backend `[camera] backend` names.
    pub kind: CameraKind,
    /// Builds the factory.
    pub build: fn(&RigConfig, &mut BuildContext) -> Result<CameraFactory, BackendError>,
}

/// A display backend.
pub struct DisplayBackend {
    /// The backend `[display] backend` names.
    pub kind: DisplayKind,
    /// Opens the display.
    pub build: DisplayBuilder,
}

/// Known camera backends.
pub const CAMERA_BACKENDS: &[CameraBackend] = &[
    CameraBackend {
        kind: CameraKind::Sim,
        build: sim_camera,
    },
    #[cfg(feature = "gphoto2")]
    CameraBackend {
        kind: CameraKind::Gphoto2,
        build: crate::gphoto2_backend::gphoto2_camera,
    },
];

/// Known display backends.
pub const DISPLAY_BACKENDS: &[DisplayBackend] = &[
    DisplayBackend {
        kind: DisplayKind::Sim,
        build: sim_display,
    },
    #[cfg(feature = "x11")]
    DisplayBackend {
        kind: DisplayKind::X11,
        build: crate::x11_backend::x11_display,
    },
];

/// Names of the camera backends compiled in, for messages.
pub fn camera_backend_names() -> String {
    CAMERA_BACKENDS
        .iter()
        .map(|b| b.kind.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Names of the display backends compiled in, for messages.
pub fn display_backend_names() -> String {
    DISPLAY_BACKENDS
        .iter()
        .map(|b| b.kind.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The simulated camera with its battery: a [`SimCamera`] whose captures
/// drain the [`SimBattery`] and whose health reports its level.
struct SimBody {
    camera: SimCamera,
    battery: SimBattery,
}

impl SimBody {
    fn powered(&self, operation: &str) -> Result<(), CameraError> {
        if self.battery.is_empty() {
            return Err(CameraError::new(
                devices::CameraErrorKind::Disconnected,
                operation,
                "the battery is empty: the camera switched itself off",
            ));
        }
        Ok(())
    }
}

impl Camera for SimBody {
    fn info(&self) -> devices::CameraInfo {
        self.camera.info()
    }
    fn set_exposure(&mut self, settings: &devices::ExposureSettings) -> Result<(), CameraError> {
        self.powered("set exposure")?;
        self.camera.set_exposure(settings)
    }
    fn capture(
        &mut self,
        dest_dir: &std::path::Path,
        stem: &str,
    ) -> Result<Vec<devices::CapturedFile>, CameraError> {
        self.powered("capture")?;
        let files = self.camera.capture(dest_dir, stem)?;
        self.battery.drain_one_shot();
        Ok(files)
    }
    fn health(&mut self) -> Result<devices::CameraHealth, CameraError> {
        self.powered("health")?;
        let mut h = self.camera.health()?;
        h.battery_percent = Some(self.battery.reported());
        Ok(h)
    }
    fn drain_events(&mut self) -> Result<Vec<devices::CameraEvent>, CameraError> {
        self.camera.drain_events()
    }
    fn reopen(&mut self) -> Result<(), CameraError> {
        self.powered("open")?;
        self.camera.reopen()
    }
    fn usb_reset(&mut self) -> Result<(), CameraError> {
        self.camera.usb_reset()
    }
    fn overhead_hint(&self, settings: &devices::ExposureSettings) -> Option<Duration> {
        self.camera.overhead_hint(settings)
    }
}

impl BuildContext {
    fn sim_lab(&mut self, cfg: &RigConfig) -> Result<SimLab, BackendError> {
        if let Some(lab) = &self.sim {
            return Ok(lab.clone());
        }
        let cube = cfg.hemicube().map_err(|e| BackendError {
            device: "camera",
            backend: "sim".into(),
            reason: e.to_string(),
        })?;
        let first = cfg.capture.sides[0];
        let placement = MonitorPlacement::new(first);
        let screen = SharedScreen::new();
        // Under the `x11` window the camera watches the X framebuffer (opened
        // before the lab's precomputation, so a missing server fails fast).
        let source: Arc<dyn devices::ScreenSource> = match cfg.display.backend {
            #[cfg(feature = "x11")]
            DisplayKind::X11 => crate::x11_backend::x_screen_source(cfg, placement.clone())?,
            // Not compiled in, an `x11` display is refused before it comes
            // to this.
            #[cfg(not(feature = "x11"))]
            DisplayKind::X11 => Arc::new(screen.clone()),
            DisplayKind::Sim => Arc::new(screen.clone()),
        };
        let toy_timing = || -> Arc<dyn ShotTiming> {
            Arc::new(SimTiming {
                overhead: Duration::from_secs_f64(cfg.camera.overhead_s),
                ..SimTiming::default()
            })
        };
        let toy = || -> (Arc<dyn devices::sim::PhotoModel>, Arc<dyn ShotTiming>) {
            (
                Arc::new(ToyModel {
                    camera: (cube.camera.width, cube.camera.height),
                    refresh_hz: cfg.display.refresh_hz,
                    ..ToyModel::default()
                }),
                toy_timing(),
            )
        };
        #[cfg(feature = "sim")]
        let mut vlab_lab = None;
        let (model, timing): (Arc<dyn devices::sim::PhotoModel>, Arc<dyn ShotTiming>) =
            match cfg.sim.model {
                #[cfg(feature = "sim")]
                SimModel::Lab => {
                    let lab = lab_of(cfg, &cube)?;
                    vlab_lab = Some(lab.clone());
                    let dslr = lab.dslr.params().clone();
                    let timing = LabTiming {
                        // `camera.overhead_s` is the whole per-shot overhead
                        // (download included), as the plan estimates it.
                        timing: vlab::DslrTiming {
                            per_shot_overhead_s: cfg.camera.overhead_s,
                            download_jpeg_s: 0.0,
                            download_raw_s: 0.0,
                            ..vlab::DslrTiming::default()
                        },
                        format: cfg.camera.format,
                        dslr,
                    };
                    (
                        Arc::new(LabModel::new(lab, cfg.sim.transport.seed)),
                        Arc::new(timing),
                    )
                }
                #[cfg(not(feature = "sim"))]
                SimModel::Lab if cfg.camera.backend == CameraKind::Sim => {
                    return Err(BackendError {
                        device: "camera",
                        backend: "sim".into(),
                        reason: "model `lab`: the virtual lab is not compiled into this build (build with the `sim` cargo feature)".into(),
                    })
                }
                // Without the virtual lab, a simulated display that no
                // simulated camera of this process photographs (the camera
                // is real, or a simulator in another process) needs no
                // model of the lab: the toy stands in and is never used.
                #[cfg(not(feature = "sim"))]
                SimModel::Lab => toy(),
                SimModel::Toy => toy(),
            };
        let faults = fault_source(cfg)?;
        let world = SimWorld::new(
            self.clock.clone(),
            source,
            model,
            timing,
            faults,
            cfg.camera.format,
            cfg.sim.card_bytes,
        );
        let published = match &cfg.display.screen_file {
            Some(path) => Some(publish_screen(cfg, &cube, path, &screen, &world)?),
            None => None,
        };
        let lab = SimLab {
            screen,
            placement,
            world,
            published,
            #[cfg(feature = "sim")]
            lab: vlab_lab,
            battery: SimBattery::new(
                cfg.sim.battery.start_percent,
                cfg.sim.battery.shots_per_charge,
            ),
        };
        self.sim = Some(lab.clone());
        Ok(lab)
    }
}

/// The simulated camera's fault source: the virtual lab's fault plan of
/// `sim.faults` ([`LabFaults`](crate::lab_model::LabFaults)), or none when
/// no fault is asked for.
fn fault_source(cfg: &RigConfig) -> Result<Box<dyn FaultSource>, BackendError> {
    if !cfg.sim.faults.any() {
        return Ok(Box::new(NoFaults));
    }
    #[cfg(feature = "sim")]
    {
        let f = &cfg.sim.faults;
        let plan =
            LabFaults::new(f.lab_fault_config(), f.seed, f.crash_at.clone()).map_err(|e| {
                BackendError {
                    device: "camera",
                    backend: "sim".into(),
                    reason: e.to_string(),
                }
            })?;
        Ok(Box::new(plan))
    }
    #[cfg(not(feature = "sim"))]
    Err(BackendError {
        device: "camera",
        backend: "sim".into(),
        reason: "sim.faults: injected faults are the virtual lab's fault plan, not compiled into this build (build with the `sim` cargo feature)".into(),
    })
}

/// The virtual lab of a configuration: its scene, the geometry `cube`
/// (camera resolution from the camera pose), the transport options and the
/// display's refresh rate; precomputed once per process and shared.
#[cfg(feature = "sim")]
pub fn lab_of(cfg: &RigConfig, cube: &hemi::Hemicube) -> Result<Arc<vlab::Lab>, BackendError> {
    let spec = lab_spec_of(cfg, cube)?;
    shared_lab(&spec).map_err(|e| BackendError {
        device: "camera",
        backend: "sim".into(),
        reason: e.to_string(),
    })
}

/// The virtual lab a configuration describes: its scene, geometry,
/// transport options, monitor and camera.
#[cfg(feature = "sim")]
pub fn lab_spec_of(cfg: &RigConfig, cube: &hemi::Hemicube) -> Result<LabSpec, BackendError> {
    let scene = match &cfg.sim.scene {
        Some(path) => vlab::Scene::load(path).map_err(|e| BackendError {
            device: "camera",
            backend: "sim".into(),
            reason: format!("sim.scene: {e}"),
        })?,
        None => vlab::Scene::default_scene(),
    };
    Ok(LabSpec {
        scene,
        cube: cube.clone(),
        options: cfg.sim.transport.clone(),
        crt: vlab::CrtParams {
            refresh_hz: cfg.display.refresh_hz,
            ..vlab::CrtParams::default()
        },
        dslr: vlab::DslrParams::default(),
    })
}

/// Where the lab's spec is written beside a screen file.
pub fn lab_spec_path(screen_file: &std::path::Path) -> std::path::PathBuf {
    let mut name = screen_file.as_os_str().to_owned();
    name.push(".lab.json");
    name.into()
}

/// The simulated display's publication to `display.screen_file`: the
/// screen file (with the camera's aim), and for the `lab` model the lab's
/// spec beside it, so that a camera simulator in another process stands in
/// the same lab.
fn publish_screen(
    cfg: &RigConfig,
    cube: &hemi::Hemicube,
    path: &std::path::Path,
    screen: &SharedScreen,
    world: &Arc<SimWorld>,
) -> Result<Arc<devices::sim::PublishedScreen>, BackendError> {
    if cfg.sim.model == SimModel::Lab {
        publish_lab_spec(cfg, cube, path)?;
    }
    let published = devices::sim::PublishedScreen::new(
        screen.clone(),
        devices::ScreenFile::new(path),
        world.clone(),
    );
    // A fresh file from the start: a simulator never photographs a picture
    // of an earlier run.
    let _ = std::fs::remove_file(path);
    Ok(Arc::new(published))
}

/// The error of the screen file `path`.
fn screen_file_error(path: &std::path::Path, reason: String) -> BackendError {
    BackendError {
        device: "display",
        backend: "sim".into(),
        reason: format!("display.screen_file {}: {reason}", path.display()),
    }
}

/// Writes the virtual lab's spec beside the screen file
/// ([`lab_spec_path`]).
#[cfg(feature = "sim")]
fn publish_lab_spec(
    cfg: &RigConfig,
    cube: &hemi::Hemicube,
    screen_file: &std::path::Path,
) -> Result<(), BackendError> {
    let spec_path = lab_spec_path(screen_file);
    lab_spec_of(cfg, cube)?
        .save(&spec_path)
        .map_err(|e| screen_file_error(screen_file, e.to_string()))?;
    tracing::info!(screen = %screen_file.display(), lab = %spec_path.display(), "publishing the monitor's pictures");
    Ok(())
}

/// Without the virtual lab there is no spec to write. The configuration's
/// check refuses such a screen file first; this refuses devices built from
/// a configuration that was never checked.
#[cfg(not(feature = "sim"))]
fn publish_lab_spec(
    _cfg: &RigConfig,
    _cube: &hemi::Hemicube,
    screen_file: &std::path::Path,
) -> Result<(), BackendError> {
    Err(screen_file_error(
        screen_file,
        "the virtual lab's spec beside it (`<file>.lab.json`) needs the virtual lab, not compiled into this build: build with the `sim` cargo feature, or choose `[sim] model = \"toy\"`".into(),
    ))
}

fn sim_camera(cfg: &RigConfig, ctx: &mut BuildContext) -> Result<CameraFactory, BackendError> {
    let lab = ctx.sim_lab(cfg)?;
    Ok(Arc::new(move || {
        let body = SimBody {
            camera: SimCamera::open(lab.world.clone())?,
            battery: lab.battery.clone(),
        };
        body.powered("open")?;
        Ok(Box::new(body) as Box<dyn Camera>)
    }))
}

fn sim_display(cfg: &RigConfig, ctx: &mut BuildContext) -> Result<Box<dyn Display>, BackendError> {
    let lab = ctx.sim_lab(cfg)?;
    let cube = cfg.hemicube().map_err(|e| BackendError {
        device: "display",
        backend: "sim".into(),
        reason: e.to_string(),
    })?;
    let m = &cube.sides[0].monitor;
    let sink: Arc<dyn devices::sim::ScreenSink> = match &lab.published {
        Some(published) => published.clone(),
        None => Arc::new(lab.screen.clone()),
    };
    Ok(Box::new(SimDisplay::new(
        sink,
        ctx.clock.clone(),
        lab.placement.clone(),
        (m.px_w, m.px_h),
        cfg.display.refresh_hz,
        cfg.display.settle_frames,
    )))
}

/// The simulated operator: moves the monitor and aims the camera at once;
/// cannot swap a card or look at a camera.
pub struct SimOperator {
    lab: SimLab,
}

impl Operator for SimOperator {
    fn request(&mut self, request: &OperatorRequest) -> OperatorReply {
        match request {
            OperatorRequest::MoveMonitor { side } => {
                self.lab.placement.move_to(*side);
                OperatorReply::Done
            }
            OperatorRequest::AimAtMonitor { .. } => {
                self.lab.world.set_view(CameraView::Monitor);
                self.lab.aim_changed();
                OperatorReply::Done
            }
            OperatorRequest::AimAtObject { .. } => {
                self.lab.world.set_view(CameraView::Scene);
                self.lab.aim_changed();
                OperatorReply::Done
            }
            _ => OperatorReply::Pending,
        }
    }
}

/// An operator reached only through the control handle (real rigs: the
/// daemon shows the request and the person confirms).
pub struct RemoteOperator;

impl Operator for RemoteOperator {
    fn request(&mut self, _request: &OperatorRequest) -> OperatorReply {
        OperatorReply::Pending
    }
}

/// The devices of one configuration.
pub struct Devices {
    /// The clock all devices run on.
    pub clock: Arc<dyn Clock>,
    /// The same clock when virtual.
    pub virtual_clock: Option<VirtualClock>,
    /// Opens the camera (again).
    pub camera: CameraFactory,
    /// The display.
    pub display: Box<dyn Display>,
    /// Who moves the monitor and aims the camera.
    pub operator: Box<dyn Operator>,
    /// The simulated lab, for `sim` backends (tests look inside).
    pub sim: Option<SimLab>,
    /// The display's lag as the photodiode measured it while the devices
    /// were built (`[photodiode]`; `None` without one).
    pub display_lag: Option<aux_serial::LagReport>,
}

/// Builds the devices named by the configuration.
pub fn build(cfg: &RigConfig) -> Result<Devices, BackendError> {
    let virtual_clock =
        (cfg.camera.backend == CameraKind::Sim && cfg.sim.virtual_clock).then(VirtualClock::new);
    build_on(cfg, virtual_clock)
}

/// Builds the devices on a virtual clock the caller holds, so that
/// simulators outside the registry (a photodiode simulator on a
/// pseudo-terminal, named by `photodiode.port`) run on the same time.
pub fn build_with_clock(cfg: &RigConfig, clock: VirtualClock) -> Result<Devices, BackendError> {
    build_on(cfg, Some(clock))
}

fn build_on(cfg: &RigConfig, virtual_clock: Option<VirtualClock>) -> Result<Devices, BackendError> {
    let clock: Arc<dyn Clock> = match &virtual_clock {
        Some(v) => Arc::new(v.clone()),
        None => Arc::new(SystemClock::default()),
    };
    let mut ctx = BuildContext {
        clock: clock.clone(),
        virtual_clock: virtual_clock.clone(),
        sim: None,
    };
    let unknown = |device: &'static str, backend: &'static str| BackendError {
        device,
        backend: backend.into(),
        reason: format!("not compiled into this build (build with the `{backend}` cargo feature)"),
    };
    let cam = CAMERA_BACKENDS
        .iter()
        .find(|b| b.kind == cfg.camera.backend)
        .ok_or_else(|| unknown("camera", cfg.camera.backend.as_str()))?;
    let camera = (cam.build)(cfg, &mut ctx)?;
    let disp = DISPLAY_BACKENDS
        .iter()
        .find(|b| b.kind == cfg.display.backend)
        .ok_or_else(|| unknown("display", cfg.display.backend.as_str()))?;
    let display = (disp.build)(cfg, &mut ctx)?;
    let (display, display_lag) =
        crate::photodiode::confirm_display(cfg, display, ctx.clock.clone())?;
    let operator: Box<dyn Operator> = match &ctx.sim {
        Some(lab) => Box::new(SimOperator { lab: lab.clone() }),
        None => Box::new(RemoteOperator),
    };
    Ok(Devices {
        clock,
        virtual_clock,
        camera,
        display,
        operator,
        sim: ctx.sim,
        display_lag,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The configuration's notion of what this build holds is the registry's.
    #[test]
    fn the_registry_holds_exactly_the_kinds_the_configuration_accepts() {
        for &kind in CameraKind::ALL {
            let listed = CAMERA_BACKENDS.iter().any(|b| b.kind == kind);
            assert_eq!(listed, kind.compiled_in(), "{kind}");
        }
        for &kind in DisplayKind::ALL {
            let listed = DISPLAY_BACKENDS.iter().any(|b| b.kind == kind);
            assert_eq!(listed, kind.compiled_in(), "{kind}");
        }
    }
}
