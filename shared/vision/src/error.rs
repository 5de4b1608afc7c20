//! The error type of the crate.

use std::path::PathBuf;

/// Everything that can go wrong in `vap-vision`. Every variant names what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// A file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// An image file could not be decoded or encoded.
    #[error("{path}: {message}")]
    Format {
        /// The file (or `<memory>` for in-memory data).
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// The two images (or an image and a map) do not have the same size.
    #[error("size mismatch: {what} is {a_width}x{a_height} but {b_width}x{b_height} was expected")]
    SizeMismatch {
        /// What was compared.
        what: String,
        /// Width found.
        a_width: usize,
        /// Height found.
        a_height: usize,
        /// Width expected.
        b_width: usize,
        /// Height expected.
        b_height: usize,
    },
    /// A parameter is outside what is supported.
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// Raw views given with a different number of cameras and images.
    #[error("{cameras} cameras but {images} images: give one image per camera")]
    ViewCount {
        /// Cameras given.
        cameras: usize,
        /// Images given.
        images: usize,
    },
    /// Raw views could not be rectified (cameras, rig, buffers).
    #[error(transparent)]
    Rectify(#[from] vap_geometry::RectifyError),
    /// Pixel data does not match the declared size.
    #[error("image data has {len} values but {width}x{height} needs {expected}")]
    BadData {
        /// Declared width.
        width: usize,
        /// Declared height.
        height: usize,
        /// Values needed.
        expected: usize,
        /// Values given.
        len: usize,
    },
}

impl VisionError {
    pub(crate) fn format(path: &std::path::Path, message: impl Into<String>) -> Self {
        VisionError::Format { path: path.to_path_buf(), message: message.into() }
    }
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        VisionError::Io { path: path.to_path_buf(), source }
    }
}
