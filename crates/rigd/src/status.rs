//! The daemon's status snapshot, as `rigctl status` shows it.

use crate::engine::EngineSnapshot;
use crate::workers::{WorkerStage, WorkerStatus};
use serde::{Deserialize, Serialize};

/// Everything an operator checking in wants to see.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DaemonStatus {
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
    fn durations_read_naturally() {
        assert_eq!(format_duration(3723.4), "1h 02m 03s");
        assert_eq!(format_duration(61.0), "1m 01s");
        assert_eq!(format_duration(5.0), "5s");
        assert_eq!(format_duration(f64::NAN), "unknown");
    }
}
