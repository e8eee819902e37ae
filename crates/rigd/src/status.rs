//! The daemon's status snapshot on the wire, as `rigctl status`, the web
//! dashboard and its event stream read it.
//!
//! [`DaemonStatus`] is the status's data-transfer type: the `status` of a
//! control-socket [`crate::protocol::Response`], the body of the
//! dashboard's `/status.json` (its page and event stream render it). It carries
//! its own format version, [`STATUS_FORMAT`] (`"version": "1.0"`): a new
//! field raises the minor version, a field changed or removed the major
//! one, and every reader refuses a major version it does not know (see
//! [`StatusVersion`]) rather than misread it. The engine's part, `engine`,
//! is built from the rig's own `rig::Status` and `rig::RunState` by
//! [`EngineSnapshot::of_rig`], field for field. The format is documented in
//! `docs/daemon.md`.

use crate::engine::EngineSnapshot;
use crate::workers::{WorkerStage, WorkerStatus};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The version of the status format this daemon writes and reads.
pub const STATUS_FORMAT: StatusVersion = StatusVersion { major: 1, minor: 0 };

/// A status format version, `MAJOR.MINOR` on the wire (`"1.0"`).
///
/// Reading one whose major version is not [`STATUS_FORMAT`]'s fails with
/// an error that names both versions; a higher minor version of the same
/// major one is read (its new fields are ignored).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StatusVersion {
    /// Raised when a field changes meaning or goes.
    pub major: u32,
    /// Raised when a field is added.
    pub minor: u32,
}

impl std::fmt::Display for StatusVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}", self.major, self.minor)
    }
}

/// Why a status's version cannot be read.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum StatusVersionError {
    /// Not `MAJOR.MINOR`.
    #[error("status format version {0:?} is not MAJOR.MINOR (e.g. \"1.0\")")]
    Malformed(String),
    /// A major version this reader does not know.
    #[error(
        "status format version {found} is not readable here: this reader knows version {}.x; \
         use the rigctl of the daemon's own release",
        STATUS_FORMAT.major
    )]
    UnknownMajor {
        /// The version the status carries.
        found: StatusVersion,
    },
}

impl StatusVersion {
    /// Parses `MAJOR.MINOR` and checks that this reader knows the major
    /// version.
    pub fn parse_readable(text: &str) -> Result<StatusVersion, StatusVersionError> {
        let malformed = || StatusVersionError::Malformed(text.to_string());
        let (major, minor) = text.split_once('.').ok_or_else(malformed)?;
        let found = StatusVersion {
            major: major.parse().map_err(|_| malformed())?,
            minor: minor.parse().map_err(|_| malformed())?,
        };
        if found.major != STATUS_FORMAT.major {
            return Err(StatusVersionError::UnknownMajor { found });
        }
        Ok(found)
    }
}

impl Serialize for StatusVersion {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for StatusVersion {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<StatusVersion, D::Error> {
        let text = String::deserialize(d)?;
        StatusVersion::parse_readable(&text).map_err(serde::de::Error::custom)
    }
}

/// Everything an operator checking in wants to see: the status's
/// data-transfer type (see the module's documentation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DaemonStatus {
    /// The status format's version, [`STATUS_FORMAT`] when this daemon
    /// wrote it.
    pub version: StatusVersion,
    /// The daemon's process id.
    pub pid: u32,
    /// Wall-clock seconds since the daemon started.
    pub uptime_s: f64,
    /// The session directory.
    pub session: String,
    /// The engine's snapshot (state, progress, camera time, current side,
    /// patch and pattern, last error, camera health).
    pub engine: EngineSnapshot,
    /// Why the daemon paused the capture on its own (camera health), if it did.
    pub health_alarm: Option<String>,
    /// What the operator has to do now, if anything.
    pub operator_action: Option<String>,
    /// Each finished side's merge and fit job.
    pub workers: Vec<WorkerStatus>,
}

impl DaemonStatus {
    /// Fraction of the plan's photographs taken, in [0, 1].
    pub fn fraction_done(&self) -> f64 {
        let e = &self.engine;
        if e.photographs_total == 0 {
            return 0.0;
        }
        (e.photographs_done as f64 / e.photographs_total as f64).clamp(0.0, 1.0)
    }

    /// Captured sides whose merge and fit have not finished (or failed),
    /// those whose workers have not started yet included.
    fn sides_in_work(&self) -> usize {
        self.engine
            .sides_captured
            .iter()
            .filter(|side| {
                !self.workers.iter().any(|w| {
                    w.side == **side && matches!(w.stage, WorkerStage::Done | WorkerStage::Failed)
                })
            })
            .count()
    }

    /// Whether capture is over and every captured side's workers have
    /// finished (or failed): a side whose workers have not started yet
    /// counts as not done.
    pub fn all_done(&self) -> bool {
        self.engine.state.is_terminal()
            && self.sides_in_work() == 0
            && self
                .workers
                .iter()
                .all(|w| matches!(w.stage, WorkerStage::Done | WorkerStage::Failed))
    }

    /// The run as a whole: the engine's state, except that a finished
    /// capture whose workers are still busy is `processing`.
    pub fn phase(&self) -> String {
        if self.engine.state == crate::engine::RunState::Finished && !self.all_done() {
            format!(
                "processing (capture finished, {} side(s) still merging or fitting)",
                self.sides_in_work()
            )
        } else {
            self.engine.state.name().to_string()
        }
    }

    /// One line: state, progress, camera time left.
    pub fn summary(&self) -> String {
        let e = &self.engine;
        let mut s = format!(
            "{} {}/{} photographs ({:.1}%), camera time {} spent, {} to go",
            self.phase(),
            e.photographs_done,
            e.photographs_total,
            100.0 * self.fraction_done(),
            format_duration(e.camera_elapsed_s),
            format_duration(e.camera_remaining_s)
        );
        if let Some(side) = e.side {
            s += &format!(", side {}", side.name());
            if let Some(p) = e.patch {
                s += &format!(" patch {p}");
            }
            if let Some(p) = &e.pattern {
                s += &format!(" pattern {p}");
            }
            if let Some(b) = &e.bracket {
                s += &format!(" exposure {}", b.describe());
            }
        }
        s
    }

    /// Several lines for a terminal.
    pub fn report(&self) -> String {
        let e = &self.engine;
        let mut out = String::new();
        out += &format!("session   {}\n", self.session);
        out += &format!("state     {}\n", self.phase());
        out += &format!(
            "progress  {}/{} photographs ({:.1}%)\n",
            e.photographs_done,
            e.photographs_total,
            100.0 * self.fraction_done()
        );
        out += &format!(
            "camera    {} spent, ETA {} (camera clock)\n",
            format_duration(e.camera_elapsed_s),
            format_duration(e.camera_remaining_s)
        );
        let at = match (e.side, e.patch, &e.pattern) {
            (Some(s), p, pat) => format!(
                "side {}{}{}",
                s.name(),
                p.map(|p| format!(", patch {p}")).unwrap_or_default(),
                pat.as_ref()
                    .map(|p| format!(", pattern {p}"))
                    .unwrap_or_default()
            ),
            _ => "-".into(),
        };
        out += &format!("at        {at}\n");
        out += &format!(
            "bracket   {}\n",
            e.bracket.as_ref().map_or("-".into(), |b| b.describe())
        );
        let captured: Vec<&str> = e.sides_captured.iter().map(|s| s.name()).collect();
        out += &format!(
            "captured  {}\n",
            if captured.is_empty() {
                "-".into()
            } else {
                captured.join(", ")
            }
        );
        out += &format!("health    {}\n", format_health(e));
        if let Some(a) = &self.health_alarm {
            out += &format!("ALARM     {a}\n");
        }
        if let Some(err) = &e.last_error {
            out += &format!("error     {err}\n");
        }
        if let Some(a) = &self.operator_action {
            out += &format!("ACTION    {a}\n");
        }
        for w in &self.workers {
            out += &format!(
                "worker    {:<5} {:<7} {}{}{}\n",
                w.side.name(),
                serde_json::to_value(w.stage)
                    .ok()
                    .and_then(|v| v.as_str().map(String::from))
                    .unwrap_or_default(),
                w.step
                    .as_ref()
                    .map(|s| format!("{s} ({}/{}) ", w.step_idx + 1, w.n_steps))
                    .unwrap_or_default(),
                w.progress
                    .map(|p| format!("{:.0}% ", 100.0 * p))
                    .unwrap_or_default(),
                w.error
                    .as_ref()
                    .or(w.last_output.as_ref())
                    .cloned()
                    .unwrap_or_default()
            );
        }
        out
    }
}

fn format_health(e: &EngineSnapshot) -> String {
    let Some(h) = &e.health else {
        return match e.session_free_bytes {
            Some(f) => format!(
                "camera not reported yet; session disk {:.1} MB free",
                f as f64 / 1e6
            ),
            None => "not reported yet".into(),
        };
    };
    let mut parts = Vec::new();
    if let Some(b) = h.battery_percent {
        parts.push(format!("battery {b}%"));
    }
    if let Some(f) = h.free_bytes {
        parts.push(format!("{:.1} MB free", f as f64 / 1e6));
    }
    if let Some(s) = h.available_shots {
        parts.push(format!("{s} shots available"));
    }
    let camera = if parts.is_empty() {
        "camera reports nothing".to_string()
    } else {
        format!("camera {}", parts.join(", "))
    };
    match e.session_free_bytes {
        Some(f) => format!("{camera}; session disk {:.1} MB free", f as f64 / 1e6),
        None => camera,
    }
}

/// `1h 02m 03s` style, for camera times.
pub fn format_duration(seconds: f64) -> String {
    if !seconds.is_finite() || seconds < 0.0 {
        return "unknown".into();
    }
    let s = seconds.round() as u64;
    let (h, m, s) = (s / 3600, (s / 60) % 60, s % 60);
    if h > 0 {
        format!("{h}h {m:02}m {s:02}s")
    } else if m > 0 {
        format!("{m}m {s:02}s")
    } else {
        format!("{s}s")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_status_carries_its_version_and_unknown_majors_are_refused() {
        let status = DaemonStatus {
            version: STATUS_FORMAT,
            pid: 7,
            uptime_s: 1.5,
            session: "/s".into(),
            engine: EngineSnapshot::of_rig(&rig::Status::default(), &Default::default()),
            health_alarm: None,
            operator_action: None,
            workers: vec![],
        };
        let mut json = serde_json::to_value(&status).unwrap();
        assert_eq!(json["version"], "1.0");
        assert_eq!(json["engine"]["photographs_done"], 0);
        let back: DaemonStatus = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(back, status);
        // A later minor version with a new field is read.
        json["version"] = "1.4".into();
        json["added_later"] = true.into();
        let newer: DaemonStatus = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(newer.version, StatusVersion { major: 1, minor: 4 });
        // Another major version is refused, naming both.
        json["version"] = "2.0".into();
        let e = serde_json::from_value::<DaemonStatus>(json.clone())
            .unwrap_err()
            .to_string();
        assert!(e.contains("2.0") && e.contains("1.x"), "{e}");
        json["version"] = "one".into();
        let e = serde_json::from_value::<DaemonStatus>(json.clone())
            .unwrap_err()
            .to_string();
        assert!(e.contains("MAJOR.MINOR"), "{e}");
        json.as_object_mut().unwrap().remove("version");
        let e = serde_json::from_value::<DaemonStatus>(json)
            .unwrap_err()
            .to_string();
        assert!(e.contains("version"), "{e}");
    }

    #[test]
    fn durations_read_naturally() {
        assert_eq!(format_duration(3723.4), "1h 02m 03s");
        assert_eq!(format_duration(61.0), "1m 01s");
        assert_eq!(format_duration(5.0), "5s");
        assert_eq!(format_duration(f64::NAN), "unknown");
    }
}
