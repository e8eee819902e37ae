//! Camera health watch: pause before the battery, the card or the shot
//! counter runs out, not after.
//!
//! The rule is the capture engine's own (`rig::engine::health_alarm`),
//! with the thresholds the engine runs with (the rig configuration's
//! `[camera] min_battery_percent` and `min_shots_margin`), so the daemon
//! and the engine never disagree on when to pause or in what words. The
//! engine checks after every photograph and pauses itself before the next
//! one, so the pause never comes late however fast photographs follow each
//! other; [`HealthWatch`] holds the thresholds and the raised alarm of the
//! daemon's own check on every status tick (the alarm it shows, and the
//! condition `rigctl resume` waits on).

use devices::CameraHealth;
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex};

/// When to pause. All margins are kept in hand, so that the photograph in
/// flight and the one after it still succeed when the pause fires.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HealthThresholds {
    /// Pause when the battery is at or below this level, in percent.
    pub min_battery_percent: u8,
    /// Pause when fewer than this many photographs fit on the card (by free
    /// bytes or by the camera's own count of available shots) and more than
    /// that remain to be taken.
    pub min_shots_margin: u32,
}

impl HealthThresholds {
    /// The thresholds of a rig configuration (`[camera]`).
    pub fn of(cfg: &rig::RigConfig) -> HealthThresholds {
        HealthThresholds {
            min_battery_percent: cfg.camera.min_battery_percent,
            min_shots_margin: cfg.camera.min_shots_margin,
        }
    }
}

impl Default for HealthThresholds {
    /// The rig configuration's defaults.
    fn default() -> HealthThresholds {
        let camera = rig::config::CameraConfig::default();
        HealthThresholds {
            min_battery_percent: camera.min_battery_percent,
            min_shots_margin: camera.min_shots_margin,
        }
    }
}

/// Why the health watch wants a pause, in words for the operator.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct HealthAlarm {
    /// What runs out.
    pub reason: String,
}

/// Checks one health report against the thresholds, given how many
/// photographs remain and how many bytes each takes: the engine's rule.
pub fn check(
    health: &CameraHealth,
    photographs_remaining: u64,
    bytes_per_photograph: Option<u64>,
    thresholds: &HealthThresholds,
) -> Option<HealthAlarm> {
    let mut health = *health;
    if bytes_per_photograph.is_none() {
        // Free bytes say nothing in photographs without their size.
        health.free_bytes = None;
    }
    let (_, alarm) = rig::engine::health_alarm(
        &health,
        photographs_remaining,
        bytes_per_photograph.unwrap_or(1),
        thresholds.min_battery_percent,
        thresholds.min_shots_margin,
    );
    alarm.map(|a| HealthAlarm {
        reason: a.to_string(),
    })
}

/// The daemon's health watch: the thresholds and the alarm raised, if any,
/// until the operator resumes.
#[derive(Clone, Debug, Default)]
pub struct HealthWatch {
    thresholds: HealthThresholds,
    alarm: Arc<Mutex<Option<HealthAlarm>>>,
}

impl HealthWatch {
    /// A watch with these thresholds and no alarm raised.
    pub fn new(thresholds: HealthThresholds) -> HealthWatch {
        HealthWatch {
            thresholds,
            alarm: Arc::default(),
        }
    }

    /// The thresholds.
    pub fn thresholds(&self) -> &HealthThresholds {
        &self.thresholds
    }

    /// Checks a report (see [`check`]); when it fires the alarm is raised
    /// (and kept until [`HealthWatch::clear`]) and returned.
    pub fn check(
        &self,
        health: &CameraHealth,
        photographs_remaining: u64,
        bytes_per_photograph: Option<u64>,
    ) -> Option<HealthAlarm> {
        let alarm = check(
            health,
            photographs_remaining,
            bytes_per_photograph,
            &self.thresholds,
        )?;
        *self.lock() = Some(alarm.clone());
        Some(alarm)
    }

    /// The alarm raised, if any.
    pub fn alarm(&self) -> Option<HealthAlarm> {
        self.lock().clone()
    }

    /// Clears the alarm (the operator resumed with the condition gone).
    pub fn clear(&self) {
        *self.lock() = None;
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Option<HealthAlarm>> {
        self.alarm.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The thresholds these tests use (the daemon's earlier defaults).
    fn t15() -> HealthThresholds {
        HealthThresholds {
            min_battery_percent: 15,
            min_shots_margin: 20,
        }
    }

    #[test]
    fn the_watch_keeps_its_alarm_until_cleared() {
        let w = HealthWatch::new(t15());
        assert!(w.check(&health(Some(50), None, None), 10, None).is_none());
        assert!(w.alarm().is_none());
        let a = w.check(&health(Some(10), None, None), 10, None).unwrap();
        // A later report that is fine does not lower the alarm by itself.
        assert!(w.check(&health(Some(50), None, None), 10, None).is_none());
        assert_eq!(w.clone().alarm(), Some(a));
        w.clear();
        assert!(w.alarm().is_none());
    }

    fn health(b: Option<u8>, free: Option<u64>, shots: Option<u32>) -> CameraHealth {
        CameraHealth {
            battery_percent: b,
            free_bytes: free,
            available_shots: shots,
        }
    }

    #[test]
    fn low_battery_pauses_before_it_is_empty() {
        let t = t15();
        assert!(check(&health(Some(16), None, None), 100, None, &t).is_none());
        let alarm = check(&health(Some(15), None, None), 100, None, &t).unwrap();
        assert!(alarm.reason.contains("battery at 15 %"), "{}", alarm.reason);
        // The engine's rule, in the engine's words.
        let (_, engine) = rig::engine::health_alarm(&health(Some(15), None, None), 100, 1, 15, 20);
        assert_eq!(alarm.reason, engine.unwrap().to_string());
    }

    #[test]
    fn card_space_counts_photographs_not_bytes() {
        let t = t15();
        // 30 photographs fit, 25 remain: fine.
        assert!(check(&health(None, Some(30_000), None), 25, Some(1000), &t).is_none());
        // 19 fit (below the margin of 20), 100 remain: pause now.
        let alarm = check(&health(None, Some(19_000), None), 100, Some(1000), &t).unwrap();
        assert!(alarm.reason.contains("19 more"), "{}", alarm.reason);
        // 19 fit and only 5 remain: they all fit, no pause.
        assert!(check(&health(None, Some(19_000), None), 5, Some(1000), &t).is_none());
    }

    #[test]
    fn available_shots_reported_by_the_camera_are_watched() {
        let t = t15();
        assert!(check(&health(None, None, Some(500)), 100, None, &t).is_none());
        assert!(check(&health(None, None, Some(10)), 100, None, &t).is_some());
        assert!(check(&health(None, None, Some(10)), 3, None, &t).is_none());
    }

    #[test]
    fn nothing_fires_when_the_capture_is_done_or_unknown() {
        let t = t15();
        assert!(check(&health(Some(1), Some(0), Some(0)), 0, Some(1000), &t).is_none());
        assert!(check(&CameraHealth::default(), 100, None, &t).is_none());
    }
}
