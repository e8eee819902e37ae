//! The whole bench in one value: transport, CRT and DSLR, so that a
//! simulated capture is "show this 8-bit picture on that side, take a
//! photograph with these settings at this clock time".

use crate::crt::Crt;
use crate::dslr::{Dslr, Shot};
use crate::error::Result;
use crate::rng::Rng;
use crate::transport::Transport;
use devices::{ExposureSettings, Picture};
use hemi::{RgbImage, Side};

/// Transport, monitor and camera together.
#[derive(Clone, Debug)]
pub struct Lab {
    /// The scene's precomputed transport.
    pub transport: Transport,
    /// The monitor.
    pub crt: Crt,
    /// The camera.
    pub dslr: Dslr,
}

impl Lab {
    /// Assembles a lab.
    pub fn new(transport: Transport, crt: Crt, dslr: Dslr) -> Lab {
        Lab {
            transport,
            crt,
            dslr,
        }
    }

    /// Camera-pixel radiance (time average, before the camera) with
    /// `picture` shown on `side`'s monitor.
    pub fn radiance(&self, side: Side, picture: &Picture) -> Result<RgbImage> {
        let emitted = self.crt.emit(picture)?;
        self.transport.render(side, &emitted)
    }

    /// A photograph of the scene with `picture` on `side`, the shutter
    /// opening at clock time `start_s` for its real time: the CRT's
    /// refresh decides which rows' flashes a short exposure catches
    /// ([`Crt::emit_during`]).
    pub fn photograph(
        &self,
        side: Side,
        picture: &Picture,
        settings: &ExposureSettings,
        start_s: f64,
        rng: &mut Rng,
    ) -> Result<Shot> {
        let t = self.dslr.params().actual_seconds(settings.shutter);
        let emitted = self.crt.emit_during(picture, t, start_s)?;
        let radiance = self.transport.render(side, &emitted)?;
        self.dslr.expose(&radiance, settings, 1.0, rng)
    }

    /// A photograph of `side`'s monitor itself, the camera turned to face
    /// it ([`Transport::monitor_view`]), as monitor calibration takes it.
    pub fn photograph_monitor(
        &self,
        side: Side,
        picture: &Picture,
        settings: &ExposureSettings,
        start_s: f64,
        rng: &mut Rng,
    ) -> Result<Shot> {
        let t = self.dslr.params().actual_seconds(settings.shutter);
        let emitted = self.crt.emit_during(picture, t, start_s)?;
        let radiance = self.transport.monitor_view(side, &emitted)?;
        self.dslr.expose(&radiance, settings, 1.0, rng)
    }
}
