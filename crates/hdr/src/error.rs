//! Errors of the merge pipeline, each naming the file, shot or field at fault.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong, and where.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A shot file is truncated, corrupt, or not a supported kind.
    #[error("{path}: {reason}")]
    BadShot {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A metadata field (EXIF or raw tag, curve entry) is missing or invalid.
    #[error("{path}: field `{field}`: {reason}")]
    BadField {
        /// The file holding the field.
        path: PathBuf,
        /// The field's name (`ExposureTime`, `black_level`, `channels.R[12]`).
        field: String,
        /// Why it is refused.
        reason: String,
    },
    /// The shots of a bracket do not fit together (sizes, encodings, count).
    #[error("bracket: {0}")]
    Bracket(String),
    /// An option or argument is out of range.
    #[error("invalid option `{option}`: {reason}")]
    Invalid {
        /// The option's name.
        option: String,
        /// Why it is refused.
        reason: String,
    },
    /// Response recovery could not find enough data.
    #[error("response curve: {0}")]
    Curve(String),
    /// Errors from the shared vocabulary (EXR writing and reading).
    #[error(transparent)]
    Hemi(#[from] hemi::Error),
}

impl Error {
    /// Shorthand for [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// Shorthand for [`Error::BadShot`].
    pub fn bad_shot(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::BadShot {
            path: path.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`Error::BadField`].
    pub fn bad_field(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Error::BadField {
            path: path.into(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`Error::Invalid`].
    pub fn invalid(option: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Invalid {
            option: option.into(),
            reason: reason.into(),
        }
    }
}
