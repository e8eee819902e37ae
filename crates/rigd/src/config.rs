//! The daemon's own settings (`rigd.toml`): worker commands and the
//! control group. The camera health thresholds are the
//! capture's, in the rig configuration (`[camera] min_battery_percent`,
//! `min_shots_margin`): one rule, configured in one place.
//!
//! The capture itself is configured by the rig's configuration; this file
//! holds only what the daemon adds around it. Every field has a default, so
//! an empty file (or none) is valid.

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
    /// Where the rehearsal's own plan once was: refused, naming what a
    /// rehearsal runs now.
    #[serde(skip_serializing)]
    pub dry_run: Option<toml::Value>,
}

/// Why `rigd.toml` cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read (missing, too large, not UTF-8).
    #[error("daemon settings: {source}")]
    Read {
        /// What went wrong, naming the file.
        source: hemi::Error,
    },
    /// The text is not valid TOML, or a field is unknown or of the wrong
    /// type.
    #[error("{origin}{}: {}{message}", line_suffix(*.line), field_prefix(.field.as_deref()))]
    Syntax {
        /// The file (or other origin) of the text.
        origin: String,
        /// The line of the offending text, counted from 1, where known.
        line: Option<usize>,
        /// The field at that line (`workers.max_parallel`), where one is
        /// named there.
        field: Option<String>,
        /// The parser's account.
        message: String,
    },
    /// The old `[health]` table: its thresholds are the capture's now.
    #[error("{origin}: [health] has moved: the daemon pauses on the capture's own thresholds, `[camera] min_battery_percent` and `min_shots_margin` of the rig configuration")]
    HealthMoved {
        /// The file (or other origin) of the text.
        origin: String,
    },
    /// The old `[dry_run]` plan: a rehearsal takes the rig configuration's
    /// own plan now.
    #[error("{origin}: [dry_run] is gone: `rigd run --dry-run --config RIG.toml` rehearses the rig configuration's own plan on the simulated camera and monitor (its battery and card in `[sim.battery]` and `sim.card_bytes`, the health thresholds in `[camera]`)")]
    DryRunMoved {
        /// The file (or other origin) of the text.
        origin: String,
    },
}

fn line_suffix(line: Option<usize>) -> String {
    line.map(|l| format!(":{l}")).unwrap_or_default()
}

fn field_prefix(field: Option<&str>) -> String {
    field.map(|f| format!("{f}: ")).unwrap_or_default()
}

impl DaemonConfig {
    /// Parses `text`, naming `origin` (a file name), the line and the field
    /// in errors.
    pub fn parse(text: &str, origin: &str) -> Result<DaemonConfig, ConfigError> {
        let config: DaemonConfig = toml::from_str(text).map_err(|e| {
            // The span's start, moved back to a character boundary.
            let start = e.span().map(|s| {
                (0..=s.start.min(text.len()))
                    .rev()
                    .find(|&i| text.is_char_boundary(i))
                    .unwrap_or(0)
            });
            ConfigError::Syntax {
                origin: origin.to_string(),
                line: start.map(|at| text[..at].matches('\n').count() + 1),
                field: start.and_then(|at| field_at(text, at)),
                message: e.message().to_string(),
            }
        })?;
        if config.health.is_some() {
            return Err(ConfigError::HealthMoved {
                origin: origin.to_string(),
            });
        }
        if config.dry_run.is_some() {
            return Err(ConfigError::DryRunMoved {
                origin: origin.to_string(),
            });
        }
        Ok(config)
    }

    /// Reads and parses a file.
    pub fn load(path: &Path) -> Result<DaemonConfig, ConfigError> {
        let text = hemi::Limits::from_env()
            .read_text(path)
            .map_err(|source| ConfigError::Read { source })?;
        DaemonConfig::parse(&text, &path.display().to_string())
    }
}

/// The dotted name of the field set on the line holding byte `at`
/// (`workers.max_parallel`), under the table header above it; `None` where
/// the line sets no plain key (a header, an inline table).
fn field_at(text: &str, at: usize) -> Option<String> {
    let line_start = text[..at].rfind('\n').map_or(0, |i| i + 1);
    let line = text[line_start..].lines().next().unwrap_or("");
    let key = line.split_once('=')?.0.trim();
    let bare = |k: &str| {
        !k.is_empty()
            && k.chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
    };
    if !bare(key) {
        return None;
    }
    let table = text[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| l.trim_matches(|c| c == '[' || c == ']').trim());
    Some(match table {
        Some(t) if bare(t) => format!("{t}.{key}"),
        _ => key.to_string(),
    })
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
        assert!(
            matches!(&err, ConfigError::Syntax { line: Some(3), field: Some(f), .. } if f == "workers.max_parallel"),
            "{err:?}"
        );
        let err = err.to_string();
        assert!(
            err.starts_with("rigd.toml:3: workers.max_parallel: "),
            "{err}"
        );
        let err = DaemonConfig::parse("[health]\nmin_battery_percent = 15\n", "rigd.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("[health] has moved") && err.contains("[camera] min_battery_percent"),
            "{err}"
        );
        let err = DaemonConfig::parse("[dry_run]\nn_patches = 4\n", "rigd.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("rigd.toml: [dry_run] is gone")
                && err.contains("rigd run --dry-run --config RIG.toml"),
            "{err}"
        );
        let err = DaemonConfig::parse("[workers]\nmax_paralel = 2\n", "rigd.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("rigd.toml:2: workers.max_paralel: "),
            "{err}"
        );
        assert!(err.contains("unknown field `max_paralel`"), "{err}");
        // A line that sets no plain key: file and line alone.
        let err = DaemonConfig::parse("[workers\n", "rigd.toml").unwrap_err();
        assert!(
            matches!(
                &err,
                ConfigError::Syntax {
                    line: Some(1),
                    field: None,
                    ..
                }
            ),
            "{err:?}"
        );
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
