//! The daemon's own settings (`rigd.toml`): worker commands, the control
//! group, and the rehearsal plan. The camera health thresholds are the
//! capture's, in the rig configuration (`[camera] min_battery_percent`,
//! `min_shots_margin`): one rule, configured in one place.
//!
//! The capture itself is configured by the rig's configuration; this file
//! holds only what the daemon adds around it. Every field has a default, so
//! an empty file (or none) is valid.

use crate::dryrun::DryRunPlan;
use crate::workers::WorkerConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Contents of `rigd.toml`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonConfig {
    /// Merge and fit worker commands.
    pub workers: WorkerConfig,
    /// Where the health thresholds once were: refused, naming where they
    /// are now.
    #[serde(skip_serializing)]
    pub health: Option<toml::Value>,
    /// Group whose members may use the control socket (mode 0660).
    pub control_group: Option<String>,
    /// The plan walked by `--dry-run`.
    pub dry_run: DryRunPlan,
}

impl DaemonConfig {
    /// Parses `text`, naming `origin` (a file name) and the line in errors.
    pub fn parse(text: &str, origin: &str) -> Result<DaemonConfig, String> {
        let config: DaemonConfig = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
                .map(|l| format!(":{l}"))
                .unwrap_or_default();
            format!("{origin}{line}: {}", e.message())
        })?;
        if config.health.is_some() {
            return Err(format!(
                "{origin}: [health] has moved: the daemon pauses on the capture's own thresholds, `[camera] min_battery_percent` and `min_shots_margin` of the rig configuration (for --dry-run, `[dry_run] min_battery_percent` and `min_shots_margin`)"
            ));
        }
        Ok(config)
    }

    /// Reads and parses a file.
    pub fn load(path: &Path) -> Result<DaemonConfig, String> {
        let text = hemi::Limits::from_env()
            .read_text(path)
            .map_err(|e| e.to_string())?;
        DaemonConfig::parse(&text, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_gives_defaults() {
        assert_eq!(
            DaemonConfig::parse("", "x").unwrap(),
            DaemonConfig::default()
        );
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let text = "control_group = \"video\"\n[workers]\nmax_parallel = \"two\"\n";
        let err = DaemonConfig::parse(text, "rigd.toml").unwrap_err();
        assert!(err.starts_with("rigd.toml:3"), "{err}");
        let err =
            DaemonConfig::parse("[health]\nmin_battery_percent = 15\n", "rigd.toml").unwrap_err();
        assert!(
            err.contains("[health] has moved") && err.contains("[camera] min_battery_percent"),
            "{err}"
        );
        let err = DaemonConfig::parse("[workers]\nmax_paralel = 2\n", "rigd.toml").unwrap_err();
        assert!(err.contains("max_paralel"), "{err}");
    }

    /// The unit (systemd/rigd.service, Group=rig) promises a socket its
    /// group may use; the shipped settings must say so.
    #[test]
    fn the_shipped_config_gives_the_socket_to_the_units_group() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/rigd.toml"
        ));
        let c = DaemonConfig::load(path).unwrap();
        assert_eq!(c.control_group.as_deref(), Some("rig"));
        let unit = include_str!("../../../systemd/rigd.service");
        assert!(
            unit.lines().any(|l| l == "Group=rig"),
            "the unit's group changed"
        );
        assert!(unit.contains("--daemon-config /etc/rig/rigd.toml"));
    }

    #[test]
    fn worker_steps_parse() {
        let text = r#"
[workers]
max_parallel = 2
steps = [ { name = "fit", command = ["fit", "side", "--side", "{side}"] } ]
"#;
        let c = DaemonConfig::parse(text, "rigd.toml").unwrap();
        assert_eq!(c.workers.max_parallel, 2);
        assert_eq!(c.workers.steps[0].command[3], "{side}");
    }
}
