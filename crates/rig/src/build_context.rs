//! What every backend constructor shares, below the registry
//! (`crate::backends`) that lists them: the camera factory type, the
//! backend error, the build context and the simulated lab it holds. The
//! registry names each backend's constructor; the backends use these types;
//! neither needs the other's module, so no circle ties them.

use devices::sim::{MonitorPlacement, SimWorld};
use devices::{Camera, CameraError, Clock, SharedScreen, VirtualClock};
use std::sync::Arc;

/// Opens a camera; called again whenever the camera must be reopened from
/// scratch (after a crash or a hang of its worker).
pub type CameraFactory = Arc<dyn Fn() -> Result<Box<dyn Camera>, CameraError> + Send + Sync>;

/// A backend could not be built.
#[derive(Debug, thiserror::Error)]
#[error("{device} backend `{backend}`: {reason}")]
pub struct BackendError {
    /// `camera` or `display`.
    pub device: &'static str,
    /// The backend's name.
    pub backend: String,
    /// Why.
    pub reason: String,
}

/// State shared while building the backends of one configuration.
pub struct BuildContext {
    /// The clock every device runs on.
    pub clock: Arc<dyn Clock>,
    /// The same clock when it is virtual (so a session can restore it).
    pub virtual_clock: Option<VirtualClock>,
    /// The simulated lab, once a `sim` backend asked for it.
    pub sim: Option<SimLab>,
}

/// The simulated lab shared by the `sim` backends.
#[derive(Clone)]
pub struct SimLab {
    /// What the monitor shows.
    pub screen: SharedScreen,
    /// Where the monitor stands.
    pub placement: MonitorPlacement,
    /// The camera's lasting state.
    pub world: Arc<SimWorld>,
    /// The virtual lab photographed through (`lab` model): its transport
    /// gives the ground truth of re-lighting.
    #[cfg(feature = "sim")]
    pub lab: Option<Arc<vlab::Lab>>,
    /// The camera's battery (outlives every connection, like the card).
    pub battery: SimBattery,
    /// The screen file the simulated display publishes to as well
    /// (`display.screen_file`), for camera simulators in other processes.
    pub published: Option<Arc<devices::sim::PublishedScreen>>,
}

impl SimLab {
    /// The camera was turned: a screen file gets the new aim at once (the
    /// picture may stay for a while).
    pub(crate) fn aim_changed(&self) {
        if let Some(published) = &self.published {
            if let Err(e) = published.republish() {
                tracing::warn!(error = %e, "the screen file keeps the previous aim");
            }
        }
    }
}

/// The simulated camera's battery: every photograph drains
/// `100 / shots_per_charge` percent; an empty battery switches the camera
/// off (calls fail as if it left the bus) until it is charged. With
/// `shots_per_charge = 0` the camera runs on a mains adapter and reports a
/// full battery forever.
#[derive(Clone, Debug)]
pub struct SimBattery {
    state: Arc<std::sync::Mutex<(f64, f64)>>,
}

impl SimBattery {
    /// A battery at `percent` that lasts `shots_per_charge` photographs
    /// (0: mains power).
    pub fn new(percent: f64, shots_per_charge: u64) -> SimBattery {
        let per_shot = if shots_per_charge == 0 {
            0.0
        } else {
            100.0 / shots_per_charge as f64
        };
        SimBattery {
            state: Arc::new(std::sync::Mutex::new((percent.clamp(0.0, 100.0), per_shot))),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, (f64, f64)> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Charge left, percent.
    pub fn level(&self) -> f64 {
        self.lock().0
    }

    /// Whether it is empty (the camera is off).
    pub fn is_empty(&self) -> bool {
        self.level() <= 0.0
    }

    /// The operator puts in a charged battery.
    pub fn charge(&self) {
        self.lock().0 = 100.0;
    }

    pub(crate) fn drain_one_shot(&self) {
        let mut st = self.lock();
        st.0 = (st.0 - st.1).max(0.0);
    }

    /// The level as a camera reports it: whole percent, rounded down, and
    /// never 0 % while any charge is left.
    pub(crate) fn reported(&self) -> u8 {
        let l = self.level();
        if l <= 0.0 {
            0
        } else {
            (l.floor() as u8).max(1)
        }
    }
}
