//! Why a bench or range run failed (an estimator's failure is a row of `results.csv`, not an
//! error). Each variant keeps the error it wraps as its `source`.

use std::path::PathBuf;

/// Why a bench or range run failed.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A plan or spec names a device the catalog does not hold.
    #[error("bench plan: {0}")]
    Device(#[source] moire_model::ModelError),
    /// A plan that cannot run (no estimator, another plan in the folder).
    #[error("bench plan: {0}")]
    Plan(String),
    /// A job does not make a valid scene.
    #[error("bench job {job}: {source}")]
    Scene {
        /// Job index.
        job: usize,
        /// The scene's error.
        #[source]
        source: moire_model::ModelError,
    },
    /// A photo could not be rendered.
    #[error("render of job {job}: {source}")]
    Render {
        /// Job index.
        job: usize,
        /// The renderer's error.
        #[source]
        source: moire_render::RenderError,
    },
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file (baseline, spec, shard) is unreadable, or a value cannot be written as JSON.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's error (with its line and column).
        #[source]
        source: serde_json::Error,
    },
    /// A TOML file of external estimators is unreadable.
    #[error("{} line {line} column {column}: {}", path.display(), source.message())]
    Toml {
        /// The file.
        path: PathBuf,
        /// Line of the error, from 1 (0: unknown).
        line: usize,
        /// Column of the error, from 1 (0: unknown).
        column: usize,
        /// The parser's error (boxed: it is larger than every other variant, and every
        /// `Result` of the crate would carry its size).
        #[source]
        source: Box<toml::de::Error>,
    },
    /// The worker pool could not be built.
    #[error("worker threads: {0}")]
    Threads(#[source] rayon::ThreadPoolBuildError),
    /// A worker panicked while holding shared state.
    #[error("{0} poisoned by a panicked worker")]
    Poisoned(&'static str),
    /// A range spec, shard, external estimator or output folder that does not fit (the field
    /// or file is named).
    #[error("ranges: {0}")]
    Spec(String),
}
