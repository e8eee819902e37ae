//! Errors of fitting and relighting, each naming the file, field or value at fault.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong, and where.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A problem from the shared vocabulary (manifest, image, env map).
    #[error(transparent)]
    Hemi(#[from] hemi::Error),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A field or tile file is malformed.
    #[error("{path}: at byte {offset}: {reason}")]
    Field {
        /// The file.
        path: PathBuf,
        /// Byte offset of the problem.
        offset: usize,
        /// What is wrong.
        reason: String,
    },
    /// The dataset cannot be fitted as asked.
    #[error("{path}: {reason}")]
    Dataset {
        /// The dataset directory or file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Inputs that do not belong together (field and geometry, options).
    #[error("{0}")]
    Mismatch(String),
    /// Another process is writing the same field file.
    #[error(transparent)]
    Locked(#[from] hemi::lock::LockError),
}

impl Error {
    /// Shorthand for [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
