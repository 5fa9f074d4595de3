//! Errors of the equivariant library. Every fallible public function returns [`EquiError`].

use thiserror::Error;

#[derive(Debug, Error)]
pub enum EquiError {
    /// A group was asked for with impossible parameters (n = 0, a quotient by a subgroup that
    /// does not exist, ...).
    #[error("invalid group: {0}")]
    InvalidGroup(String),
    /// A representation or field type was built from parts that do not fit together.
    #[error("invalid field type: {0}")]
    InvalidFieldType(String),
    /// A layer was wired to a field type other than the one it was built for.
    #[error("field type mismatch in {layer}: expected {expected}, got {got}")]
    FieldTypeMismatch { layer: String, expected: String, got: String },
    /// A tensor's shape does not agree with its field type or with the layer.
    #[error("shape error in {layer}: {msg}")]
    Shape { layer: String, msg: String },
    /// A layer was configured with parameters it cannot honour.
    #[error("invalid layer {layer}: {msg}")]
    InvalidLayer { layer: String, msg: String },
    /// The steerable basis for a field pair could not be built.
    #[error("kernel basis {key}: {msg}")]
    Basis { key: String, msg: String },
    /// Reading or writing weights failed, or the file does not fit the network.
    #[error("weights file {path}: {msg}")]
    Weights { path: String, msg: String },
    /// An error raised by libtorch.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

pub type Result<T> = std::result::Result<T, EquiError>;
