//! The simulated camera's photographs from the virtual lab: light transport
//! through the scene, the CRT and the DSLR of [`vlab`].
//!
//! [`LabModel`] is the [`PhotoModel`] of the `sim` camera (model name
//! `lab`, the default): the camera sees what the simulated display shows
//! through the virtual scene ([`vlab::Lab::photograph`]), or the monitor
//! itself when aimed at it for calibration ([`vlab::Lab::photograph_monitor`]),
//! and writes the DSLR's files ([`vlab::Dslr::write_files`]: a DNG raw
//! and/or a JPEG with EXIF). [`LabTiming`] is the camera's
//! [`ShotTiming`] from [`vlab::DslrTiming`].
//!
//! The precomputed transport is the expensive part (seconds to minutes), so
//! [`shared_lab`] builds one [`vlab::Lab`] per scene, geometry and transport
//! options and hands out the same `Arc` to every caller in the process (the
//! engine's camera and the ground truth of tests and the demo).
//!
//! Photographs are deterministic in the request: the sensor noise and the
//! instant the shutter opens within the CRT's refresh cycle are seeded from
//! a hash of what the camera sees and its settings, so a photograph taken
//! again after a crash is the same file and a resumed scan equals an
//! uninterrupted one. The refresh phase still varies from shot to shot, so
//! short exposures catch the partial scans a real CRT shows.

use devices::sim::faults::CameraCall;
use devices::sim::{
    CameraView, FaultSource, PhotoError, PhotoModel, ShotRequest, ShotTiming, SimFault,
};
use devices::{CapturedFile, ExposureSettings, ImageFormat};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use vlab::{DslrParams, DslrTiming, Lab, Transport};

/// Photographs through the virtual lab.
#[derive(Clone)]
pub struct LabModel {
    lab: Arc<Lab>,
    seed: u64,
}

impl LabModel {
    /// A model photographing through `lab`; `seed` is mixed into every
    /// shot's noise (the same seed gives the same files).
    pub fn new(lab: Arc<Lab>, seed: u64) -> LabModel {
        LabModel { lab, seed }
    }

    /// The lab photographed through.
    pub fn lab(&self) -> &Arc<Lab> {
        &self.lab
    }

    /// The precomputed transport (for ground truth and material masks).
    pub fn transport(&self) -> &Transport {
        &self.lab.transport
    }

    /// The shot's seed: every input of the photograph, hashed.
    fn request_seed(&self, request: &ShotRequest) -> u64 {
        let mut h = blake3::Hasher::new();
        h.update(&self.seed.to_le_bytes());
        h.update(&(request.settings.shutter.index() as u64).to_le_bytes());
        h.update(&request.settings.iso.to_le_bytes());
        h.update(&request.settings.aperture.to_bits().to_le_bytes());
        h.update(&[matches!(request.view, CameraView::Monitor) as u8]);
        if let Some(screen) = &request.screen {
            h.update(&[screen.side as u8]);
            h.update(&screen.picture.width.to_le_bytes());
            h.update(&screen.picture.height.to_le_bytes());
            for p in &screen.picture.data {
                h.update(p);
            }
        }
        let bytes = h.finalize();
        u64::from_le_bytes(bytes.as_bytes()[..8].try_into().expect("8 bytes"))
    }
}

impl PhotoModel for LabModel {
    fn size(&self) -> (u32, u32) {
        (
            self.lab.transport.width() as u32,
            self.lab.transport.height() as u32,
        )
    }

    fn photograph(
        &self,
        request: &ShotRequest,
        dest_dir: &Path,
        stem: &str,
    ) -> Result<Vec<CapturedFile>, PhotoError> {
        let seed = self.request_seed(request);
        let mut rng = vlab::Rng::new(seed);
        // Where in the refresh cycle the shutter opens: from the request,
        // so a retaken photograph is the same file.
        let start_s = (seed >> 11) as f64 / (1u64 << 53) as f64 * self.lab.crt.frame_period_s();
        let shot = match &request.screen {
            Some(screen) => match request.view {
                CameraView::Scene => self.lab.photograph(
                    screen.side,
                    &screen.picture,
                    &request.settings,
                    start_s,
                    &mut rng,
                ),
                CameraView::Monitor => self.lab.photograph_monitor(
                    screen.side,
                    &screen.picture,
                    &request.settings,
                    start_s,
                    &mut rng,
                ),
            },
            None => {
                // Nothing shown yet: the room is dark.
                let (w, h) = (self.lab.transport.width(), self.lab.transport.height());
                let dark = hemi::RgbImage::new(w, h);
                self.lab
                    .dslr
                    .expose(&dark, &request.settings, 1.0, &mut rng)
            }
        }
        .map_err(|e| PhotoError::Render(e.into()))?;
        self.lab
            .dslr
            .write_files(&shot, dest_dir, stem, request.format)
            .map_err(|e| PhotoError::Write(e.into()))
    }

    fn bytes_per_shot(&self, format: ImageFormat) -> u64 {
        let (w, h) = self.size();
        let pixels = w as u64 * h as u64;
        // A DNG of one 2x2 cell of 16-bit photosites per pixel; a JPEG at
        // quality 92 stays under one byte per pixel (plus headers and EXIF).
        let raw = pixels * 8 + 2048;
        let jpeg = pixels + 8192;
        match format {
            ImageFormat::Raw => raw,
            ImageFormat::Jpeg => jpeg,
            ImageFormat::RawPlusJpeg => raw + jpeg,
        }
    }
}

/// The virtual lab DSLR's timing for one file format.
#[derive(Clone, Debug, PartialEq)]
pub struct LabTiming {
    /// Overheads of the camera.
    pub timing: DslrTiming,
    /// Files each shot writes (their download time counts).
    pub format: ImageFormat,
    /// The real shutter time of each nominal speed.
    pub dslr: DslrParams,
}

impl ShotTiming for LabTiming {
    fn capture(&self, settings: &ExposureSettings) -> Duration {
        let shutter = self.dslr.actual_seconds(settings.shutter);
        Duration::from_secs_f64(shutter + self.timing.overhead_s(self.format, false))
    }

    fn set_exposure(&self) -> Duration {
        Duration::from_secs_f64(self.timing.set_exposure_s)
    }
}

/// Everything the shared lab is built from (the virtual lab's own spec).
pub use vlab::LabSpec;

type LabCache = Mutex<Vec<(String, Arc<Lab>)>>;
static LABS: LabCache = Mutex::new(Vec::new());

/// The lab of `spec`, precomputed on first use and shared afterwards (one
/// precomputation per distinct spec per process).
pub fn shared_lab(spec: &LabSpec) -> vlab::Result<Arc<Lab>> {
    let key = spec.key();
    // Held across the precomputation so two callers wait for one result.
    let mut labs = LABS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, lab)) = labs.iter().find(|(k, _)| *k == key) {
        return Ok(lab.clone());
    }
    tracing::info!(
        camera = format!("{}x{}", spec.cube.camera.width, spec.cube.camera.height),
        samples = spec.options.samples,
        "precomputing the virtual lab's light transport"
    );
    let lab = Arc::new(spec.build()?);
    tracing::info!(
        seconds = lab.transport.precompute_seconds(),
        "light transport ready"
    );
    // Few specs per process (tests build a handful); keep the last few.
    if labs.len() >= 4 {
        labs.remove(0);
    }
    labs.push((key, lab.clone()));
    Ok(lab)
}

/// The virtual lab's fault plan ([`vlab::FaultPlan`]) as the simulated
/// camera's fault source: the plan decides, call by call, which fault of the
/// lab's modes (busy, I/O error, hang, disconnect with a new USB address,
/// stale file, crash; card-full when scripted) the call acts out, from its
/// script and its seeded rates; `sim.faults.crash_at` adds camera process
/// crashes at chosen call numbers (counted over every call).
pub struct LabFaults {
    plan: vlab::FaultPlan,
    rng: vlab::Rng,
    crash_at: Vec<u64>,
}

impl LabFaults {
    /// The plan of the lab's fault configuration (for `sim.faults`, its
    /// `SimFaultsConfig::lab_fault_config`), its draws seeded by `seed`,
    /// with crashes at the call numbers `crash_at`. The lab's own types,
    /// not the configuration's: the lab model knows nothing of the file.
    pub fn new(
        faults: vlab::faults::FaultConfig,
        seed: u64,
        crash_at: Vec<u64>,
    ) -> vlab::Result<LabFaults> {
        Ok(LabFaults {
            plan: vlab::FaultPlan::new(faults)?,
            rng: vlab::Rng::new(seed),
            crash_at,
        })
    }

    /// The plan (faults fired so far, calls counted per operation).
    pub fn plan(&self) -> &vlab::FaultPlan {
        &self.plan
    }
}

impl FaultSource for LabFaults {
    fn next(&mut self, call_idx: u64, call: CameraCall) -> Option<SimFault> {
        if self.crash_at.contains(&call_idx) {
            return Some(SimFault::Crash);
        }
        let op = match call {
            CameraCall::SetExposure => vlab::CameraOp::SetExposure,
            CameraCall::Capture => vlab::CameraOp::Capture,
            CameraCall::Health => vlab::CameraOp::Health,
        };
        Some(match self.plan.next_fault(op, &mut self.rng)? {
            vlab::FaultKind::Busy => SimFault::Busy,
            vlab::FaultKind::IoError => SimFault::Io,
            vlab::FaultKind::Hang => SimFault::Hang,
            // Two reopen attempts fail before the camera is back on the bus,
            // at a new address.
            vlab::FaultKind::Disconnect => SimFault::Disconnect { reopen_failures: 2 },
            vlab::FaultKind::CardFull => SimFault::CardFull,
            vlab::FaultKind::StaleFile => SimFault::StaleFile,
            vlab::FaultKind::Crash => SimFault::Crash,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use devices::{Picture, ScreenState};
    use hemi::{Hemicube, ShutterSpeed, Side};
    use vlab::{CrtParams, Scene, TransportOptions};

    fn spec() -> LabSpec {
        let mut cube = Hemicube::default().with_monitor_resolution(32, 24);
        cube.camera.width = 32;
        cube.camera.height = 24;
        LabSpec {
            scene: Scene::default_scene(),
            cube,
            options: TransportOptions {
                cells: [8, 6],
                ..TransportOptions::quick()
            },
            crt: CrtParams::default(),
            dslr: DslrParams::default(),
        }
    }

    fn request(level: u8, shutter: &str, view: CameraView) -> ShotRequest {
        let mut pic = Picture::black(32, 24);
        for p in &mut pic.data {
            *p = [level; 3];
        }
        ShotRequest {
            view,
            screen: Some(ScreenState {
                side: Side::Top,
                picture: Arc::new(pic),
                generation: 1,
                aim: None,
            }),
            settings: ExposureSettings {
                shutter: ShutterSpeed::from_label(shutter).unwrap(),
                iso: 100,
                aperture: 8.0,
            },
            format: ImageFormat::RawPlusJpeg,
        }
    }

    fn raw_of(files: &[CapturedFile]) -> Vec<u8> {
        let tiff = files
            .iter()
            .find(|f| f.path.extension().is_some_and(|e| e == "dng"))
            .expect("a raw file");
        std::fs::read(&tiff.path).unwrap()
    }

    #[test]
    fn photographs_are_deterministic_light_transport() {
        let lab = shared_lab(&spec()).unwrap();
        assert!(Arc::ptr_eq(&lab, &shared_lab(&spec()).unwrap()));
        let model = LabModel::new(lab.clone(), 3);
        assert_eq!(model.size(), (32, 24));
        let dir = tempfile::tempdir().unwrap();
        let a = model
            .photograph(&request(255, "1/4", CameraView::Scene), dir.path(), "a")
            .unwrap();
        let b = model
            .photograph(&request(255, "1/4", CameraView::Scene), dir.path(), "b")
            .unwrap();
        assert_eq!(raw_of(&a), raw_of(&b));
        // Raw and JPEG.
        assert_eq!(a.len(), 2, "{a:?}");
        assert!(a.iter().all(|f| f.path.exists()));
        assert!(a.iter().any(|f| f.format == ImageFormat::Jpeg));
        // The files hold the transport's image: brighter screen, more signal.
        let bright = hdr_mean(&a);
        let dark = model
            .photograph(&request(0, "1/4", CameraView::Scene), dir.path(), "c")
            .unwrap();
        assert!(
            bright > hdr_mean(&dark) * 5.0,
            "{bright} vs {}",
            hdr_mean(&dark)
        );
        // Aimed at the monitor, the frame is mostly screen: far brighter.
        let mon = model
            .photograph(&request(255, "1/4", CameraView::Monitor), dir.path(), "d")
            .unwrap();
        assert!(hdr_mean(&mon) > bright);
    }

    /// Mean raw DN above black of a shot's DNG, read as the merge reads it.
    fn hdr_mean(files: &[CapturedFile]) -> f64 {
        let dng = files
            .iter()
            .find(|f| f.path.extension().is_some_and(|e| e == "dng"))
            .unwrap();
        let shot = hdr::read_shot(&dng.path, &hdr::ReadOptions::default()).unwrap();
        let hdr::Pixels::Linear16 { data, black, .. } = &shot.pixels else {
            panic!("a raw reads as linear")
        };
        data.iter().map(|&v| v as f64 - *black as f64).sum::<f64>() / data.len() as f64
    }

    #[test]
    fn timing_and_sizes_follow_the_dslr() {
        let t = LabTiming {
            timing: DslrTiming::default(),
            format: ImageFormat::Raw,
            dslr: DslrParams::default(),
        };
        let s = request(0, "2", CameraView::Scene).settings;
        let d = t.capture(&s).as_secs_f64();
        let want = DslrParams::default().actual_seconds(s.shutter) + 2.65 + 1.6;
        assert!((d - want).abs() < 1e-6, "{d} vs {want}");
        assert!((t.set_exposure().as_secs_f64() - 0.35).abs() < 1e-9);
        let model = LabModel::new(shared_lab(&spec()).unwrap(), 0);
        let raw = model.bytes_per_shot(ImageFormat::Raw);
        assert!(raw >= 32 * 24 * 6);
        assert_eq!(
            model.bytes_per_shot(ImageFormat::RawPlusJpeg),
            raw + model.bytes_per_shot(ImageFormat::Jpeg)
        );
    }
}
