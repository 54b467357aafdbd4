//! Errors of the renderer.

/// Why a render failed. Nothing is written when any of these is returned.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The screen content image could not be read or decoded.
    #[error("screen.content: cannot read image {path}: {reason}")]
    ContentImage {
        /// Path of the image.
        path: String,
        /// Why.
        reason: String,
    },
    /// A pixel of the window sees no screen plane (the ray misses or hits it behind the camera).
    #[error(
        "pixel ({x}, {y}) does not see the screen plane: the pose points the camera away from the screen"
    )]
    NotInView {
        /// Column in the delivered image.
        x: u32,
        /// Row in the delivered image.
        y: u32,
    },
    /// Writing an output file failed.
    #[error("{path}: cannot write: {source}")]
    Write {
        /// The file.
        path: String,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// Encoding an output image failed.
    #[error("{path}: cannot encode: {reason}")]
    Encode {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// The photo's JPEG bytes could not be decoded back to pixels ([`crate::Photo::rgb`]).
    #[error("{path}: cannot decode: {reason}")]
    Decode {
        /// The file the bytes are (or would be) written to.
        path: String,
        /// Why.
        reason: String,
    },
    /// The GPU backend was asked for but is not available.
    #[error("{0}")]
    NoGpu(String),
    /// A GPU operation failed.
    #[error("GPU error: {0}")]
    Gpu(String),
}
