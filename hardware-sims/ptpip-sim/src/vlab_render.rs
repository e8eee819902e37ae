//! Shots through the virtual lab: the scene under what the display shows.
//!
//! [`VlabRenderer`] takes the monitor's picture from a
//! [`devices::ScreenSource`], and photographs it through a [`vlab::Lab`]:
//! drive levels to radiance by the lab's CRT model (the refresh scan
//! included), through the precomputed light transport to the camera, then
//! the lab's DSLR model at the settings of the shot (noise, clipping, JPEG
//! response and EXIF included): the same physics as the in-process
//! simulated camera. The camera looks at the object, or at the monitor when
//! the screen file says the operator turned it there (calibration).
//!
//! The lab is given, or read from a spec file ([`vlab::LabSpec`], written
//! by the rig's simulated display beside its screen file): read at the
//! first shot and again whenever the file changes, so a simulator started
//! before the rig stands in the rig's lab.

use crate::render::{RenderError, RenderedShot, ShotRenderer, ShotRequest};
use devices::sim::CameraView;
use devices::{Picture, ScreenSource};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use vlab::{Lab, LabSpec, Rng};

/// Where the renderer's lab comes from.
enum LabSource {
    /// One lab for the renderer's life.
    Fixed(Arc<Lab>),
    /// A spec file, and the lab built from its current text.
    SpecFile {
        path: PathBuf,
        current: Mutex<Option<(String, Arc<Lab>)>>,
    },
}

/// The virtual lab's camera model behind the PTP/IP protocol.
pub struct VlabRenderer {
    lab: LabSource,
    screen: Arc<dyn ScreenSource>,
    rng: Mutex<Rng>,
    scratch: PathBuf,
    started: std::time::Instant,
}

impl VlabRenderer {
    /// A renderer photographing through `lab`; files are written through
    /// `scratch` (a private directory) and read back as bytes.
    pub fn new(
        lab: Arc<Lab>,
        screen: Arc<dyn ScreenSource>,
        seed: u64,
        scratch: PathBuf,
    ) -> VlabRenderer {
        VlabRenderer::with_source(LabSource::Fixed(lab), screen, seed, scratch)
    }

    /// A renderer photographing through the lab that the spec file at
    /// `spec` describes, read at the first shot and whenever it changes.
    pub fn from_spec_file(
        spec: PathBuf,
        screen: Arc<dyn ScreenSource>,
        seed: u64,
        scratch: PathBuf,
    ) -> VlabRenderer {
        VlabRenderer::with_source(
            LabSource::SpecFile {
                path: spec,
                current: Mutex::new(None),
            },
            screen,
            seed,
            scratch,
        )
    }

    fn with_source(
        lab: LabSource,
        screen: Arc<dyn ScreenSource>,
        seed: u64,
        scratch: PathBuf,
    ) -> VlabRenderer {
        VlabRenderer {
            lab,
            screen,
            rng: Mutex::new(Rng::new(seed)),
            scratch,
            started: std::time::Instant::now(),
        }
    }

    /// The lab to photograph through now.
    fn lab(&self) -> Result<Arc<Lab>, String> {
        let (path, current) = match &self.lab {
            LabSource::Fixed(lab) => return Ok(lab.clone()),
            LabSource::SpecFile { path, current } => (path, current),
        };
        let text = std::fs::read_to_string(path).map_err(|e| {
            format!(
                "lab spec {}: {e} (the rig writes it when `[display] screen_file` is set)",
                path.display()
            )
        })?;
        let mut current = current.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((seen, lab)) = current.as_ref() {
            if *seen == text {
                return Ok(lab.clone());
            }
        }
        let spec = LabSpec::from_json_str(&text, path).map_err(|e| e.to_string())?;
        tracing::info!(spec = %path.display(), "precomputing the lab's light transport");
        let lab = Arc::new(
            spec.build()
                .map_err(|e| format!("{}: {e}", path.display()))?,
        );
        *current = Some((text, lab.clone()));
        Ok(lab)
    }
}

impl ShotRenderer for VlabRenderer {
    fn render(&self, shot: &ShotRequest) -> Result<RenderedShot, RenderError> {
        let bad = |detail: String| RenderError {
            sequence: shot.sequence,
            detail,
        };
        let lab = self.lab().map_err(bad)?;
        let cube = lab.transport.hemicube();
        let (side, picture, aim) = match self.screen.current() {
            Some(s) => (s.side, s.picture, s.aim.unwrap_or(CameraView::Scene)),
            // Nothing shown yet: the monitors are dark.
            None => (
                cube.sides.first().map_or(hemi::Side::Top, |s| s.side),
                Arc::new(Picture::black(1, 1)),
                CameraView::Scene,
            ),
        };
        let setup = cube
            .side(side)
            .ok_or_else(|| bad(format!("the lab has no monitor on side {}", side.name())))?;
        let picture = fit_picture(&picture, setup.monitor.px_w, setup.monitor.px_h);
        // The shutter opens where the wall clock is in the refresh cycle.
        let start_s = self.started.elapsed().as_secs_f64();
        let taken = {
            let mut rng = self.rng.lock().unwrap_or_else(|e| e.into_inner());
            match aim {
                CameraView::Scene => {
                    lab.photograph(side, &picture, &shot.settings, start_s, &mut rng)
                }
                CameraView::Monitor => {
                    lab.photograph_monitor(side, &picture, &shot.settings, start_s, &mut rng)
                }
            }
            .map_err(|e| bad(format!("lab: {e}")))?
        };
        std::fs::create_dir_all(&self.scratch)
            .map_err(|e| bad(format!("{}: {e}", self.scratch.display())))?;
        let stem = format!("shot{}", shot.sequence);
        let files = lab
            .dslr
            .write_files(&taken, &self.scratch, &stem, shot.format)
            .map_err(|e| bad(format!("writing files: {e}")))?;
        let mut out = RenderedShot::default();
        for f in files {
            let bytes =
                std::fs::read(&f.path).map_err(|e| bad(format!("{}: {e}", f.path.display())))?;
            let _ = std::fs::remove_file(&f.path);
            match f.format {
                devices::ImageFormat::Jpeg => out.jpeg = Some(bytes),
                // The lab's raw is one DNG, nothing beside it.
                _ => out.raw = Some(bytes),
            }
        }
        Ok(out)
    }
}

/// The picture at the monitor's resolution: as is when it matches, else
/// resampled to the nearest pixel (a screen source grabbed at another size).
pub fn fit_picture(picture: &Picture, width: u32, height: u32) -> Picture {
    if picture.width == width && picture.height == height {
        return picture.clone();
    }
    let (pw, ph) = (
        picture.width.max(1) as usize,
        picture.height.max(1) as usize,
    );
    let mut data = Vec::with_capacity(width as usize * height as usize);
    for y in 0..height as usize {
        for x in 0..width as usize {
            let sx = x * pw / width.max(1) as usize;
            let sy = y * ph / height.max(1) as usize;
            data.push(picture.data.get(sy * pw + sx).copied().unwrap_or([0; 3]));
        }
    }
    Picture {
        width,
        height,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::ShotRequest;
    use devices::{ExposureSettings, ImageFormat, SharedScreen};
    use hemi::{Hemicube, ShutterSpeed, Side};
    use vlab::{CrtParams, DslrParams, Scene, TransportOptions};

    #[test]
    fn lab_shots_follow_the_display_and_the_exposure() {
        let mut cube = Hemicube::default().with_monitor_resolution(16, 12);
        cube.camera.width = 12;
        cube.camera.height = 8;
        let opts = TransportOptions {
            samples: 1,
            specular_samples: 2,
            bounce_samples: 1,
            cells: [4, 3],
            progress: false,
            ..Default::default()
        };
        let t = vlab::Transport::precompute(&Scene::default_scene(), &cube, &opts).unwrap();
        let screen = SharedScreen::new();
        let scratch = std::env::temp_dir().join(format!("ptpip-vlab-{}", std::process::id()));
        let r = VlabRenderer::new(
            Arc::new(Lab::new(
                t,
                vlab::Crt::new(CrtParams::default()).unwrap(),
                vlab::Dslr::new(DslrParams::default()).unwrap(),
            )),
            Arc::new(screen.clone()),
            7,
            scratch.clone(),
        );
        let shot = |shutter: &str, format| ShotRequest {
            settings: ExposureSettings {
                shutter: ShutterSpeed::from_label(shutter).unwrap(),
                iso: 100,
                aperture: 8.0,
            },
            format,
            sequence: 1,
            model: "Lab".into(),
            taken_at: "2026:01:01 00:00:00".into(),
        };
        let mean = |bytes: &[u8]| {
            let img = image::load_from_memory(bytes).unwrap().to_rgb8();
            img.pixels().map(|p| p.0[1] as f64).sum::<f64>() / (img.width() * img.height()) as f64
        };
        let dark = r.render(&shot("1/4", ImageFormat::Jpeg)).unwrap();
        let mut white = Picture::black(8, 6);
        white.data.iter_mut().for_each(|p| *p = [255; 3]);
        screen.publish(Side::Top, white);
        let lit = r.render(&shot("1/4", ImageFormat::RawPlusJpeg)).unwrap();
        let short = r.render(&shot("1/250", ImageFormat::Jpeg)).unwrap();
        let (d, l, s) = (
            mean(dark.jpeg.as_ref().unwrap()),
            mean(lit.jpeg.as_ref().unwrap()),
            mean(short.jpeg.as_ref().unwrap()),
        );
        assert!(l > d + 5.0, "lit {l} vs dark {d}");
        assert!(l > s, "1/4 s {l} vs 1/250 s {s}");
        assert!(camera_raw::is_raw(lit.raw.as_deref().unwrap()));
        let _ = std::fs::remove_dir_all(&scratch);
    }

    #[test]
    fn pictures_are_fitted_to_the_monitor() {
        let mut p = Picture::black(2, 1);
        p.data[1] = [9, 9, 9];
        let f = fit_picture(&p, 4, 2);
        assert_eq!(f.data.len(), 8);
        assert_eq!(f.data[3], [9, 9, 9]);
        assert_eq!(f.data[0], [0, 0, 0]);
        assert_eq!(fit_picture(&p, 2, 1), p);
    }
}
