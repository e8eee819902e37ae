//! Shots through any in-process photo model: the simulator photographs
//! exactly as the rig's in-process simulated camera does.
//!
//! [`PhotoModelRenderer`] adapts a [`devices::sim::PhotoModel`] (the rig's
//! virtual-lab model, for one) to [`ShotRenderer`]: each shot asks the
//! model for the photograph of what a [`ScreenSource`] shows, with the
//! camera aimed where a [`ViewSource`] says (the object, or the monitor
//! for calibration), at the exposure the host set over PTP/IP. The model
//! writes its files through a private scratch directory; their bytes go on
//! the card. The simulator knows the model only as a trait object, so it
//! depends on no particular rig.

use crate::render::{RenderError, RenderedShot, ShotRenderer, ShotRequest};
use devices::sim::{CameraView, PhotoModel, SimWorld};
use devices::{ImageFormat, ScreenSource};
use std::path::PathBuf;
use std::sync::Arc;

/// Where the camera points at the moment of a shot.
pub trait ViewSource: Send + Sync {
    /// The camera's aim now.
    fn view(&self) -> CameraView;
}

/// A camera that never moves.
impl ViewSource for CameraView {
    fn view(&self) -> CameraView {
        *self
    }
}

/// The aim the rig's simulated operator records in the in-process
/// camera's world (turned to the monitor for calibration, back to the
/// object for capture).
impl ViewSource for SimWorld {
    fn view(&self) -> CameraView {
        SimWorld::view(self)
    }
}

/// A [`ShotRenderer`] over a [`PhotoModel`].
pub struct PhotoModelRenderer {
    model: Arc<dyn PhotoModel>,
    screen: Arc<dyn ScreenSource>,
    view: Arc<dyn ViewSource>,
    scratch: PathBuf,
}

impl PhotoModelRenderer {
    /// Photographs through `model` what `screen` shows, aimed as `view`
    /// says; the model's files pass through `scratch` (a private
    /// directory, created when needed).
    pub fn new(
        model: Arc<dyn PhotoModel>,
        screen: Arc<dyn ScreenSource>,
        view: Arc<dyn ViewSource>,
        scratch: PathBuf,
    ) -> PhotoModelRenderer {
        PhotoModelRenderer {
            model,
            screen,
            view,
            scratch,
        }
    }
}

impl ShotRenderer for PhotoModelRenderer {
    fn render(&self, shot: &ShotRequest) -> Result<RenderedShot, RenderError> {
        let bad = |detail: String| RenderError {
            sequence: shot.sequence,
            detail,
        };
        let request = devices::sim::ShotRequest {
            view: self.view.view(),
            screen: self.screen.current(),
            settings: shot.settings,
            format: shot.format,
        };
        std::fs::create_dir_all(&self.scratch)
            .map_err(|e| bad(format!("{}: {e}", self.scratch.display())))?;
        let stem = format!("shot{}", shot.sequence);
        let files = self
            .model
            .photograph(&request, &self.scratch, &stem)
            .map_err(|e| bad(format!("photo model: {e}")))?;
        let mut out = RenderedShot::default();
        for f in files {
            let bytes =
                std::fs::read(&f.path).map_err(|e| bad(format!("{}: {e}", f.path.display())))?;
            let _ = std::fs::remove_file(&f.path);
            let slot = match f.format {
                ImageFormat::Jpeg => &mut out.jpeg,
                _ => &mut out.raw,
            };
            if slot.replace(bytes).is_some() {
                return Err(bad(format!(
                    "the photo model wrote two files of one kind ({})",
                    f.path.display()
                )));
            }
        }
        let wanted = match shot.format {
            ImageFormat::Jpeg => out.jpeg.is_some(),
            ImageFormat::Raw => out.raw.is_some(),
            ImageFormat::RawPlusJpeg => out.jpeg.is_some() && out.raw.is_some(),
        };
        if !wanted {
            return Err(bad(format!(
                "the photo model wrote no {:?} file",
                shot.format
            )));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use devices::sim::toy::ToyModel;
    use devices::{ExposureSettings, Picture, SharedScreen};
    use hemi::{ShutterSpeed, Side};
    use std::sync::Mutex;

    /// Records what the model is asked, and writes a toy photograph.
    struct Recording {
        inner: ToyModel,
        asked: Mutex<Vec<(CameraView, Option<Side>, ShutterSpeed)>>,
    }

    impl PhotoModel for Recording {
        fn size(&self) -> (u32, u32) {
            self.inner.size()
        }
        fn photograph(
            &self,
            request: &devices::sim::ShotRequest,
            dest_dir: &std::path::Path,
            stem: &str,
        ) -> Result<Vec<devices::CapturedFile>, devices::sim::PhotoError> {
            self.asked.lock().unwrap().push((
                request.view,
                request.screen.as_ref().map(|s| s.side),
                request.settings.shutter,
            ));
            self.inner.photograph(request, dest_dir, stem)
        }
        fn bytes_per_shot(&self, format: ImageFormat) -> u64 {
            self.inner.bytes_per_shot(format)
        }
    }

    struct Aim(Mutex<CameraView>);
    impl ViewSource for Aim {
        fn view(&self) -> CameraView {
            *self.0.lock().unwrap()
        }
    }

    fn shot(shutter: &str, format: ImageFormat, sequence: u32) -> ShotRequest {
        ShotRequest {
            settings: ExposureSettings {
                shutter: ShutterSpeed::from_label(shutter).unwrap(),
                iso: 100,
                aperture: 8.0,
            },
            format,
            sequence,
            model: "Test".into(),
            taken_at: "2026:01:01 00:00:00".into(),
        }
    }

    #[test]
    fn shots_follow_the_screen_the_aim_and_the_exposure() {
        let model = Arc::new(Recording {
            inner: ToyModel {
                camera: (8, 6),
                ..ToyModel::default()
            },
            asked: Mutex::new(Vec::new()),
        });
        let screen = SharedScreen::new();
        let aim = Arc::new(Aim(Mutex::new(CameraView::Monitor)));
        let scratch = std::env::temp_dir().join(format!("ptpip-model-{}", std::process::id()));
        let r = PhotoModelRenderer::new(
            model.clone(),
            Arc::new(screen.clone()),
            aim.clone(),
            scratch.clone(),
        );
        let first = r.render(&shot("1/4", ImageFormat::Raw, 1)).unwrap();
        assert!(first.raw.is_some() && first.jpeg.is_none());
        screen.publish(Side::Left, Picture::black(4, 4));
        *aim.0.lock().unwrap() = CameraView::Scene;
        let second = r.render(&shot("1/30", ImageFormat::Raw, 2)).unwrap();
        assert!(second.raw.is_some());
        assert_ne!(first.raw, second.raw);
        // A format the model cannot write is an error, not an empty shot.
        assert!(r.render(&shot("1/30", ImageFormat::Jpeg, 3)).is_err());
        let asked = model.asked.lock().unwrap().clone();
        assert_eq!(
            asked[..2],
            vec![
                (
                    CameraView::Monitor,
                    None,
                    ShutterSpeed::from_label("1/4").unwrap()
                ),
                (
                    CameraView::Scene,
                    Some(Side::Left),
                    ShutterSpeed::from_label("1/30").unwrap()
                ),
            ]
        );
        // The scratch files are gone once their bytes are on the card.
        assert_eq!(std::fs::read_dir(&scratch).unwrap().count(), 0);
        let _ = std::fs::remove_dir_all(&scratch);
    }
}
