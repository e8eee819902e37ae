//! The whole bench in one value: transport, CRT and DSLR, so that a
//! simulated capture is "show this 8-bit picture on that side, take a
//! photograph with these settings at this clock time".

use crate::crt::{Crt, CrtParams};
use crate::dslr::{Dslr, DslrParams, Shot};
use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::scene::Scene;
use crate::transport::{Transport, TransportOptions};
use devices::{ExposureSettings, Picture};
use hemi::{Hemicube, RgbImage, Side};
use serde::{Deserialize, Serialize};
use std::path::Path;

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

/// Everything a lab is built from: scene, rig geometry, transport options,
/// monitor and camera. Two labs of one spec photograph alike, so a spec
/// written to a file lets a camera simulator in another process stand in
/// the same lab as the simulated display that wrote it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LabSpec {
    /// The scene.
    pub scene: Scene,
    /// The rig's geometry (camera resolution from its camera pose).
    pub cube: Hemicube,
    /// Transport precomputation options.
    pub options: TransportOptions,
    /// The monitor.
    pub crt: CrtParams,
    /// The camera.
    pub dslr: DslrParams,
}

impl LabSpec {
    /// A digest of every input: equal keys, equal labs.
    pub fn key(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Precomputes the transport and assembles the lab (seconds to minutes).
    pub fn build(&self) -> Result<Lab> {
        let transport = Transport::precompute(&self.scene, &self.cube, &self.options)?;
        Ok(Lab::new(
            transport,
            Crt::new(self.crt.clone())?,
            Dslr::new(self.dslr.clone())?,
        ))
    }

    /// Writes the spec as JSON (atomically: a reader never sees half).
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        hemi::files::write_atomically(path, text.as_bytes()).map_err(|e| Error::File {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })
    }

    /// Parses and validates a spec written by [`LabSpec::save`].
    pub fn from_json_str(text: &str, origin: &Path) -> Result<LabSpec> {
        let parse = |message: String| Error::Parse {
            path: origin.to_path_buf(),
            message,
        };
        let spec: LabSpec = serde_json::from_str(text).map_err(|e| parse(e.to_string()))?;
        spec.scene.validate().map_err(|e| parse(e.to_string()))?;
        spec.cube.validate().map_err(|e| parse(e.to_string()))?;
        Ok(spec)
    }

    /// Reads a spec file.
    pub fn load(path: &Path) -> Result<LabSpec> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        LabSpec::from_json_str(&text, path)
    }
}
