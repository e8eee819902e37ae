//! The simulated camera: photographs what the screen shows, on the shared
//! clock, with faults on demand.

use super::faults::{CameraCall, FaultSource, SimFault};
use crate::camera::{
    Camera, CameraError, CameraErrorKind, CameraEvent, CameraHealth, CameraInfo, CapturedFile,
    ExposureSettings, ImageFormat, Interrupter,
};
use crate::clock::Clock;
use crate::screen::{ScreenSource, ScreenState};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// Where the simulated camera points.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CameraView {
    /// At the object on the table (the capture view).
    Scene,
    /// Square at the monitor, its screen filling the frame (calibration).
    Monitor,
}

/// Everything a photograph depends on.
#[derive(Clone, Debug)]
pub struct ShotRequest {
    /// Where the camera points.
    pub view: CameraView,
    /// What the monitor shows, if anything has been shown.
    pub screen: Option<ScreenState>,
    /// Shutter, ISO, aperture.
    pub settings: ExposureSettings,
    /// Which files to write.
    pub format: ImageFormat,
}

/// Why a photo model could not take a photograph.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PhotoError {
    /// The model does not deliver the format asked for.
    #[error("the {model} model does not write {format:?} files")]
    Format {
        /// The model.
        model: &'static str,
        /// The format asked for.
        format: ImageFormat,
    },
    /// Rendering the photograph failed.
    #[error("rendering the photograph: {0}")]
    Render(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// Writing its files failed.
    #[error("writing the photograph's files: {0}")]
    Write(#[source] Box<dyn std::error::Error + Send + Sync>),
}

/// Renders and writes one photograph: light transport, sensor, file format.
pub trait PhotoModel: Send + Sync {
    /// Image size in pixels.
    fn size(&self) -> (u32, u32);
    /// Writes the photograph(s) of `request` into `dest_dir` with names
    /// starting `stem`. Must be a deterministic function of `request`.
    fn photograph(
        &self,
        request: &ShotRequest,
        dest_dir: &Path,
        stem: &str,
    ) -> Result<Vec<CapturedFile>, PhotoError>;
    /// Bytes one shot takes in `format` (for card usage and plan estimates).
    fn bytes_per_shot(&self, format: ImageFormat) -> u64;
}

/// How long camera calls take on the clock.
pub trait ShotTiming: Send + Sync {
    /// Time from the capture call to the file being written, shutter
    /// included.
    fn capture(&self, settings: &ExposureSettings) -> Duration;
    /// Time to change settings.
    fn set_exposure(&self) -> Duration;
}

/// A DSLR's timing: fixed overhead per shot plus the shutter time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimTiming {
    /// Mirror, processing and download per shot.
    pub overhead: Duration,
    /// Changing shutter, ISO and aperture.
    pub settings_change: Duration,
}

impl Default for SimTiming {
    fn default() -> Self {
        SimTiming {
            overhead: Duration::from_millis(1800),
            settings_change: Duration::from_millis(250),
        }
    }
}

impl ShotTiming for SimTiming {
    fn capture(&self, settings: &ExposureSettings) -> Duration {
        self.overhead + Duration::from_secs_f64(settings.shutter.seconds())
    }
    fn set_exposure(&self) -> Duration {
        self.settings_change
    }
}

struct WorldState {
    faults: Box<dyn FaultSource>,
    call_idx: u64,
    usb_address: u32,
    /// Remaining failing reopen attempts while disconnected.
    disconnected: Option<u32>,
    card_used: u64,
    card_capacity: u64,
    view: CameraView,
    last_shot: Option<Vec<(Vec<u8>, ImageFormat)>>,
    events: Vec<CameraEvent>,
    connection: u64,
    faults_injected: Vec<(u64, SimFault)>,
}

/// The simulated camera's lasting state, shared by every connection to it.
pub struct SimWorld {
    clock: Arc<dyn Clock>,
    screen: Arc<dyn ScreenSource>,
    model: Arc<dyn PhotoModel>,
    timing: Arc<dyn ShotTiming>,
    format: ImageFormat,
    /// Clock time a hung call burns before it blocks.
    hang_clock: Duration,
    /// Wall time a hung call blocks before giving up (so that abandoned
    /// threads end).
    hang_wall: Duration,
    state: Mutex<WorldState>,
}

impl SimWorld {
    /// A camera world looking at `screen` through `model`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        clock: Arc<dyn Clock>,
        screen: Arc<dyn ScreenSource>,
        model: Arc<dyn PhotoModel>,
        timing: Arc<dyn ShotTiming>,
        faults: Box<dyn FaultSource>,
        format: ImageFormat,
        card_capacity: u64,
    ) -> Arc<SimWorld> {
        Arc::new(SimWorld {
            clock,
            screen,
            model,
            timing,
            format,
            hang_clock: Duration::from_secs(120),
            hang_wall: Duration::from_millis(300),
            state: Mutex::new(WorldState {
                faults,
                call_idx: 0,
                usb_address: 7,
                disconnected: None,
                card_used: 0,
                card_capacity,
                view: CameraView::Scene,
                last_shot: None,
                events: Vec::new(),
                connection: 0,
                faults_injected: Vec::new(),
            }),
        })
    }

    fn lock(&self) -> MutexGuard<'_, WorldState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Points the camera (what the operator does for calibration).
    pub fn set_view(&self, view: CameraView) {
        self.lock().view = view;
    }

    /// Where the camera points.
    pub fn view(&self) -> CameraView {
        self.lock().view
    }

    /// Empties the card (the operator swaps it).
    pub fn empty_card(&self) {
        self.lock().card_used = 0;
    }

    /// Sets the card's capacity in bytes.
    pub fn set_card_capacity(&self, bytes: u64) {
        self.lock().card_capacity = bytes;
    }

    /// Every fault injected so far: `(call number, fault)`.
    pub fn faults_injected(&self) -> Vec<(u64, SimFault)> {
        self.lock().faults_injected.clone()
    }

    /// Bytes one shot takes.
    pub fn bytes_per_shot(&self) -> u64 {
        self.model.bytes_per_shot(self.format)
    }

    /// The clock the camera lives on.
    pub fn clock(&self) -> &Arc<dyn Clock> {
        &self.clock
    }

    fn port(state: &WorldState) -> String {
        format!("usb:001,{:03}", state.usb_address)
    }
}

/// One connection to the simulated camera.
pub struct SimCamera {
    world: Arc<SimWorld>,
    settings: Option<ExposureSettings>,
    connection: u64,
    /// Set by an [`Interrupter`]: a hung call returns at once.
    interrupted: Arc<AtomicBool>,
}

impl SimCamera {
    /// Opens the camera; fails while it is off the bus.
    pub fn open(world: Arc<SimWorld>) -> Result<SimCamera, CameraError> {
        let connection = {
            let mut st = world.lock();
            if let Some(n) = st.disconnected {
                if n > 0 {
                    st.disconnected = Some(n - 1);
                    return Err(CameraError::new(
                        CameraErrorKind::Disconnected,
                        "open",
                        "no camera on the bus",
                    ));
                }
                st.disconnected = None;
                st.usb_address += 1;
            }
            st.connection += 1;
            st.connection
        };
        Ok(SimCamera {
            world,
            settings: None,
            connection,
            interrupted: Arc::new(AtomicBool::new(false)),
        })
    }

    /// The fault for this call, if any; also refuses calls on a stale
    /// connection or a camera off the bus.
    fn begin(&self, call: CameraCall, operation: &str) -> Result<Option<SimFault>, CameraError> {
        let mut st = self.world.lock();
        if st.disconnected.is_some() || st.connection != self.connection {
            return Err(CameraError::new(
                CameraErrorKind::Disconnected,
                operation,
                format!("camera no longer at {}", SimWorld::port(&st)),
            ));
        }
        let idx = st.call_idx;
        st.call_idx += 1;
        let fault = st.faults.next(idx, call);
        if let Some(f) = fault {
            st.faults_injected.push((idx, f));
            if let SimFault::Disconnect { reopen_failures } = f {
                st.disconnected = Some(reopen_failures);
            }
            if f == SimFault::CardFull {
                st.card_used = st.card_capacity;
            }
        }
        Ok(fault)
    }

    /// Acts out a fault that makes the call fail; `Ok` for faults that do not.
    fn fail(&self, fault: Option<SimFault>, operation: &str) -> Result<(), CameraError> {
        let err = |kind, detail: &str| Err(CameraError::new(kind, operation, detail));
        match fault {
            None | Some(SimFault::StaleFile) | Some(SimFault::CardFull) => Ok(()),
            Some(SimFault::Busy) => {
                self.world.clock.sleep(Duration::from_millis(50));
                err(CameraErrorKind::Busy, "PTP Device Busy (0x2019)")
            }
            Some(SimFault::Io) => {
                self.world.clock.sleep(Duration::from_millis(400));
                err(CameraErrorKind::Io, "I/O in progress: transfer aborted")
            }
            Some(SimFault::Disconnect { .. }) => {
                err(CameraErrorKind::Disconnected, "device disappeared from USB")
            }
            Some(SimFault::Hang) => {
                // Burn time on the clock, then block: whoever waits for this
                // call must give up and abandon it.
                self.world.clock.sleep(self.world.hang_clock);
                let until = std::time::Instant::now() + self.world.hang_wall;
                while std::time::Instant::now() < until && !self.interrupted.load(Ordering::SeqCst)
                {
                    std::thread::sleep(Duration::from_millis(5));
                }
                err(CameraErrorKind::Timeout, "call hung")
            }
            Some(SimFault::Crash) => {
                panic!("simulated camera process crash during {operation}")
            }
        }
    }
}

impl Camera for SimCamera {
    fn info(&self) -> CameraInfo {
        CameraInfo {
            model: "Simulated DSLR".into(),
            port: SimWorld::port(&self.world.lock()),
        }
    }

    fn set_exposure(&mut self, settings: &ExposureSettings) -> Result<(), CameraError> {
        let fault = self.begin(CameraCall::SetExposure, "set exposure")?;
        self.fail(fault, "set exposure")?;
        let valid = settings.aperture.is_finite()
            && settings.aperture >= 1.0
            && (50..=102_400).contains(&settings.iso);
        if !valid {
            return Err(CameraError::new(
                CameraErrorKind::Protocol,
                "set exposure",
                format!("ISO {} f/{} refused", settings.iso, settings.aperture),
            ));
        }
        self.world.clock.sleep(self.world.timing.set_exposure());
        self.settings = Some(*settings);
        Ok(())
    }

    fn capture(&mut self, dest_dir: &Path, stem: &str) -> Result<Vec<CapturedFile>, CameraError> {
        let fault = self.begin(CameraCall::Capture, "capture")?;
        self.fail(fault, "capture")?;
        let Some(settings) = self.settings else {
            return Err(CameraError::new(
                CameraErrorKind::Protocol,
                "capture",
                "no exposure set",
            ));
        };
        let (view, full) = {
            let st = self.world.lock();
            (
                st.view,
                st.card_used + self.world.bytes_per_shot() > st.card_capacity,
            )
        };
        if full {
            return Err(CameraError::new(
                CameraErrorKind::CardFull,
                "capture",
                "memory card full",
            ));
        }
        self.world.clock.sleep(self.world.timing.capture(&settings));
        let write_err = |e: std::io::Error| {
            CameraError::new(CameraErrorKind::Io, "capture", format!("writing file: {e}"))
        };
        if fault == Some(SimFault::StaleFile) {
            let last = self.world.lock().last_shot.clone();
            if let Some(last) = last {
                let mut out = Vec::new();
                for (k, (bytes, format)) in last.iter().enumerate() {
                    let path = dest_dir.join(format!("{stem}.stale{k}"));
                    std::fs::write(&path, bytes).map_err(write_err)?;
                    out.push(CapturedFile {
                        path,
                        format: *format,
                    });
                }
                return Ok(out);
            }
        }
        let request = ShotRequest {
            view,
            screen: self.world.screen.current(),
            settings,
            format: self.world.format,
        };
        let files = self
            .world
            .model
            .photograph(&request, dest_dir, stem)
            .map_err(|e| CameraError::new(CameraErrorKind::Io, "capture", e.to_string()))?;
        let mut kept = Vec::new();
        for f in &files {
            kept.push((std::fs::read(&f.path).map_err(write_err)?, f.format));
        }
        let mut st = self.world.lock();
        st.card_used += self.world.bytes_per_shot();
        st.last_shot = Some(kept);
        for f in &files {
            st.events.push(CameraEvent::ObjectAdded {
                name: f
                    .path
                    .file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into(),
            });
        }
        st.events.push(CameraEvent::CaptureComplete);
        // A camera's event queue is bounded: old events fall off when nobody
        // reads them.
        let excess = st.events.len().saturating_sub(64);
        st.events.drain(..excess);
        Ok(files)
    }

    fn health(&mut self) -> Result<CameraHealth, CameraError> {
        let fault = self.begin(CameraCall::Health, "health")?;
        self.fail(fault, "health")?;
        let st = self.world.lock();
        let free = st.card_capacity.saturating_sub(st.card_used);
        Ok(CameraHealth {
            battery_percent: Some(100),
            free_bytes: Some(free),
            available_shots: Some((free / self.world.bytes_per_shot().max(1)) as u32),
        })
    }

    fn drain_events(&mut self) -> Result<Vec<CameraEvent>, CameraError> {
        Ok(std::mem::take(&mut self.world.lock().events))
    }

    fn reopen(&mut self) -> Result<(), CameraError> {
        let mut fresh = SimCamera::open(self.world.clone())?;
        // An interrupter handed out before still reaches this connection.
        fresh.interrupted = self.interrupted.clone();
        *self = fresh;
        Ok(())
    }

    fn usb_reset(&mut self) -> Result<(), CameraError> {
        // A bus reset brings a vanished camera back at once.
        let mut st = self.world.lock();
        if st.disconnected.is_some() {
            st.disconnected = Some(0);
        }
        Ok(())
    }

    fn overhead_hint(&self, settings: &ExposureSettings) -> Option<Duration> {
        Some(
            self.world
                .timing
                .capture(settings)
                .saturating_sub(Duration::from_secs_f64(settings.shutter.seconds())),
        )
    }

    fn interrupter(&self) -> Option<Interrupter> {
        let flag = self.interrupted.clone();
        Some(Interrupter::new(move || flag.store(true, Ordering::SeqCst)))
    }
}
