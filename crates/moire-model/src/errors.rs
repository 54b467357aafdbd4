//! Errors of the model crate: everything that can be wrong with a device, a scene file or an
//! override, located as precisely as the input allows.

use std::fmt;

/// Where a problem was found: a file (with line and column when known) or a command-line override.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// A TOML file on disk, or the embedded catalog (`<catalog>`).
    File {
        /// Path of the file as given by the user.
        path: String,
        /// 1-based line, when the key could be located.
        line: Option<usize>,
        /// 1-based column, when the key could be located.
        column: Option<usize>,
    },
    /// A `--set key=value` override given on the command line.
    Override(String),
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::File {
                path,
                line: Some(l),
                column: Some(c),
            } => write!(f, "{path}:{l}:{c}"),
            Origin::File {
                path,
                line: Some(l),
                column: None,
            } => write!(f, "{path}:{l}"),
            Origin::File { path, .. } => write!(f, "{path}"),
            Origin::Override(s) => write!(f, "--set {s}"),
        }
    }
}

/// An error in a scene, a device description or an override.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// Path of the file.
        path: String,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid TOML.
    #[error("{origin}: TOML syntax error: {message}")]
    Syntax {
        /// Where.
        origin: Origin,
        /// What the parser said.
        message: String,
    },
    /// A key has the wrong type, is unknown, is missing, or has an impossible value.
    #[error("{origin}: key `{key}`: {message}")]
    Field {
        /// Where.
        origin: Origin,
        /// Dotted key path, e.g. `camera.pixel_pitch_um`.
        key: String,
        /// What is wrong, in words.
        message: String,
    },
    /// A device named by neither an existing file nor a catalog id.
    #[error("{kind} {spec}: neither a file nor a catalog id ({ids})")]
    UnknownDevice {
        /// `screen` or `camera`.
        kind: &'static str,
        /// The name as given.
        spec: String,
        /// The catalog's ids of that kind, comma-separated.
        ids: String,
    },
    /// A `--set` argument is not of the form `key=value`.
    #[error("--set {arg}: {message}")]
    BadOverride {
        /// The argument as given.
        arg: String,
        /// What is wrong.
        message: String,
    },
}

impl ModelError {
    /// The dotted key this error is about, if any.
    pub fn key(&self) -> Option<&str> {
        match self {
            ModelError::Field { key, .. } => Some(key),
            _ => None,
        }
    }
}
