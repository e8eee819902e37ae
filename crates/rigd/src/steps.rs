//! The worker steps `rigd merge-side` and `rigd fit-side`: thin calls into
//! the rig's merge and the fit crate's worker, run as separate processes by
//! the daemon's supervisor.

use hemi::{DatasetReader, Side, SideEntry};
use std::path::{Path, PathBuf};

/// Why a worker step failed, naming the session, dataset or file.
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    /// The session's recorded configuration cannot be read.
    #[error("{}: not a session directory ({source})", session.display())]
    NotASession {
        /// The directory given.
        session: PathBuf,
        /// Why `config.toml` cannot be read.
        source: std::io::Error,
    },
    /// The session's recorded configuration is not valid.
    #[error(transparent)]
    Config(#[from] rig::ConfigError),
    /// The session cannot be opened (journal, plan).
    #[error("session {}: {source}", session.display())]
    Session {
        /// The session directory.
        session: PathBuf,
        /// What the rig found.
        source: rig::session::SessionError,
    },
    /// The merge of the side failed.
    #[error("merging side {side} of {}: {reason}", session.display())]
    Merge {
        /// The session directory.
        session: PathBuf,
        /// The side.
        side: Side,
        /// The merge's account.
        reason: String,
    },
    /// The fit method's name is none the fit knows.
    #[error("unknown fit method `{name}` (fast, paper, paper-<n>px, paper-<p>%, lightstage)")]
    UnknownMethod {
        /// The name given.
        name: String,
    },
    /// The dataset's manifest cannot be read.
    #[error(transparent)]
    Dataset(#[from] hemi::Error),
    /// The field file's directory cannot be created.
    #[error("cannot create {}: {source}", dir.display())]
    CreateDir {
        /// The directory.
        dir: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The fit failed.
    #[error("fitting side {side} of {}: {source}", dataset.display())]
    Fit {
        /// The side.
        side: Side,
        /// The dataset directory.
        dataset: PathBuf,
        /// What the fit found.
        source: fit::Error,
    },
}

/// Merges one captured side of the session in `session` into its dataset
/// (`<session>/dataset`), with the configuration recorded in the session.
pub fn merge_side(session: &Path, side: Side) -> Result<SideEntry, StepError> {
    let cfg_path = session.join("config.toml");
    let text = std::fs::read_to_string(&cfg_path).map_err(|source| StepError::NotASession {
        session: session.to_path_buf(),
        source,
    })?;
    let cfg = rig::RigConfig::from_session_toml_str(&text, &cfg_path)?;
    // The daemon's engine owns the session while this worker runs: read only.
    let s = rig::Session::open_read_only(session, &cfg).map_err(|source| StepError::Session {
        session: session.to_path_buf(),
        source,
    })?;
    rig::merge_side(&s, side).map_err(|e| StepError::Merge {
        session: session.to_path_buf(),
        side,
        reason: e.to_string(),
    })
}

/// Fits one side of the dataset in `dataset` into the field file `out`
/// with the named method; returns a one-line report.
pub fn fit_side(dataset: &Path, side: Side, out: &Path, method: &str) -> Result<String, StepError> {
    let method = fit::Method::from_name(method).ok_or_else(|| StepError::UnknownMethod {
        name: method.to_string(),
    })?;
    let opts = fit::FitOptions {
        method,
        ..fit::FitOptions::default()
    };
    let reader = DatasetReader::open(dataset)?;
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).map_err(|source| StepError::CreateDir {
            dir: dir.to_path_buf(),
            source,
        })?;
    }
    let report = fit::fit_side_to_file(&reader, side, &opts, out, false).map_err(|source| {
        StepError::Fit {
            side,
            dataset: dataset.to_path_buf(),
            source,
        }
    })?;
    Ok(format!(
        "{side}: {} pixel-patches fitted ({} patches resumed) in {:.3} s fit + {:.3} s read -> {}",
        report.pixel_patches,
        report.resumed_patches,
        report.fit_s,
        report.read_s,
        out.display()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_directory_without_a_session_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let err = merge_side(dir.path(), Side::Top).unwrap_err();
        assert!(
            matches!(&err, StepError::NotASession { session, .. } if session == dir.path()),
            "{err:?}"
        );
        assert!(
            err.to_string().starts_with(&format!(
                "{}: not a session directory (",
                dir.path().display()
            )),
            "{err}"
        );
    }

    #[test]
    fn an_unknown_fit_method_lists_the_known_ones() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("top.rf");
        let err = fit_side(dir.path(), Side::Top, &out, "fastest").unwrap_err();
        assert!(
            matches!(&err, StepError::UnknownMethod { name } if name == "fastest"),
            "{err:?}"
        );
        assert!(err.to_string().contains("(fast, paper,"), "{err}");
        // A method it knows, on a directory without a dataset: the manifest
        // is named.
        let err = fit_side(dir.path(), Side::Top, &out, "fast").unwrap_err();
        assert!(matches!(err, StepError::Dataset(_)), "{err:?}");
        assert!(!out.exists());
    }
}
