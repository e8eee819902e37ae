//! The virtual lab's settings as plain data: its light transport
//! precomputation and its camera faults by script.
//!
//! The virtual lab (`hardware-sims/vlab`) works with these types, and the
//! rig's configuration (`[sim.transport]`, `[sim.faults] scripted`) reads
//! them as they are, in builds with the lab and without it: one definition,
//! below both, so a setting is never written twice and never translated.

use serde::{Deserialize, Serialize};

/// Knobs of the light transport precomputation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransportOptions {
    /// Sub-pixel samples for pixels whose first hit is diffuse (or nothing);
    /// each does next-event estimation to every cell of every monitor.
    pub samples: u32,
    /// Sub-pixel samples for pixels whose first hit is metal or glass (their
    /// footprints on the monitors are made of these samples).
    pub specular_samples: u32,
    /// Indirect rays from the first diffuse vertex of each sample (carry
    /// caustics and inter-reflection).
    pub bounce_samples: u32,
    /// Rays aimed from each primary diffuse point at each mirror or glass
    /// object (a cone holding its bounding sphere), so caustics are found
    /// by aim rather than by the bounce rays' chance; a rough metal object
    /// gets an eighth as many (each one makes a next-event estimate). 0
    /// leaves caustics to the bounce rays alone.
    pub caustic_rays: u32,
    /// Cells per monitor, `[across, down]`.
    pub cells: [u32; 2],
    /// Longest path, in scattering events.
    pub max_depth: u32,
    /// Seed: the same seed gives the same transport, on any thread count
    /// (the rig's simulated sensor noise is seeded from it too).
    pub seed: u64,
    /// Show a progress bar on a terminal.
    pub progress: bool,
}

impl Default for TransportOptions {
    fn default() -> Self {
        TransportOptions {
            samples: 4,
            specular_samples: 64,
            bounce_samples: 24,
            caustic_rays: 16,
            cells: [16, 12],
            max_depth: 6,
            seed: 1,
            progress: true,
        }
    }
}

/// A transport setting out of its range.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {reason}")]
pub struct TransportOptionsError {
    /// The setting (`samples`, `cells`, ...).
    pub key: &'static str,
    /// Why it cannot be used.
    pub reason: String,
}

impl TransportOptions {
    /// Fewer samples for tests at small resolutions (a 64x48 camera
    /// precomputes in about a second): noisier, same physics; no progress
    /// bar.
    pub fn quick() -> TransportOptions {
        TransportOptions {
            samples: 2,
            specular_samples: 16,
            bounce_samples: 4,
            caustic_rays: 16,
            progress: false,
            ..TransportOptions::default()
        }
    }

    /// Checks every setting's range.
    pub fn check(&self) -> Result<(), TransportOptionsError> {
        for (key, v, max) in [
            ("samples", self.samples, 4096),
            ("specular_samples", self.specular_samples, 65536),
            ("bounce_samples", self.bounce_samples, 4096),
            ("max_depth", self.max_depth, 64),
        ] {
            if v == 0 || v > max {
                return Err(TransportOptionsError {
                    key,
                    reason: format!("{v} is not between 1 and {max}"),
                });
            }
        }
        if self.caustic_rays > 4096 {
            return Err(TransportOptionsError {
                key: "caustic_rays",
                reason: format!("{} is not between 0 and 4096", self.caustic_rays),
            });
        }
        if self.cells.iter().any(|&c| c == 0 || c > 256) {
            return Err(TransportOptionsError {
                key: "cells",
                reason: format!("{:?} is not between 1 and 256 per axis", self.cells),
            });
        }
        Ok(())
    }
}

/// The camera call a simulated fault strikes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraOp {
    /// Opening the camera.
    Open,
    /// Applying exposure settings.
    SetExposure,
    /// Triggering a capture.
    Capture,
    /// Downloading a captured file.
    Download,
    /// Battery and card query.
    Health,
    /// Event polling.
    Events,
}

/// A fault the simulated camera acts out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// PTP Device Busy: the call fails, a retry after a pause succeeds.
    Busy,
    /// A transfer fails (mid-bracket for captures and downloads).
    IoError,
    /// The call never returns (past any timeout) until the camera is reopened.
    Hang,
    /// The camera leaves the bus and comes back at a new USB address.
    Disconnect,
    /// The card has no room for the shot.
    CardFull,
    /// The download returns an older file instead of the one just taken.
    StaleFile,
    /// The process driving the camera dies.
    Crash,
}

impl FaultKind {
    /// Whether this fault can happen during `op`.
    pub fn applies_to(self, op: CameraOp) -> bool {
        use CameraOp::*;
        match self {
            FaultKind::Busy | FaultKind::Hang | FaultKind::Disconnect | FaultKind::Crash => true,
            FaultKind::IoError => matches!(op, SetExposure | Capture | Download),
            FaultKind::CardFull => op == Capture,
            FaultKind::StaleFile => matches!(op, Capture | Download),
        }
    }
}

/// A fault fixed in advance: the `nth` call (1-based) of `op` fails so
/// (`{ op = "capture", nth = 3, kind = "io-error" }`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledFault {
    /// The operation.
    pub op: CameraOp,
    /// Which call of it, counting from 1.
    pub nth: u64,
    /// The fault.
    pub kind: FaultKind,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_are_checked_naming_the_setting() {
        TransportOptions::default().check().unwrap();
        TransportOptions::quick().check().unwrap();
        let e = TransportOptions {
            samples: 0,
            ..TransportOptions::default()
        }
        .check()
        .unwrap_err();
        assert_eq!(e.key, "samples");
        assert_eq!(e.to_string(), "samples: 0 is not between 1 and 4096");
        let e = TransportOptions {
            cells: [16, 300],
            ..TransportOptions::default()
        }
        .check()
        .unwrap_err();
        assert_eq!(e.key, "cells");
    }

    #[test]
    fn scheduled_faults_read_as_written() {
        let f: ScheduledFault =
            serde_json::from_str(r#"{"op": "set-exposure", "nth": 2, "kind": "stale-file"}"#)
                .unwrap();
        assert_eq!(
            f,
            ScheduledFault {
                op: CameraOp::SetExposure,
                nth: 2,
                kind: FaultKind::StaleFile
            }
        );
        let short = r#"{"op": "capture", "nth": 1, "kind": "io"}"#;
        assert!(serde_json::from_str::<ScheduledFault>(short).is_err());
        assert!(!FaultKind::CardFull.applies_to(CameraOp::Download));
    }
}
