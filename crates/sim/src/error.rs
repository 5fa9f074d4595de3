//! Errors of the simulator. Every variant names what was wrong so that a user
//! can fix the input (a mesh path, a config field, an action) without a debugger.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("mesh {path}: {reason}")]
    Mesh { path: PathBuf, reason: String },
    #[error("object folder {path}: {reason}")]
    ObjectFolder { path: PathBuf, reason: String },
    #[error("invalid simulator config: {0}")]
    Config(String),
    #[error("invalid grasp action: {0}")]
    Action(String),
    #[error("the episode is over (call reset first)")]
    EpisodeOver,
    #[error("physics became invalid: {0}")]
    Physics(String),
}

pub type Result<T> = std::result::Result<T, SimError>;
