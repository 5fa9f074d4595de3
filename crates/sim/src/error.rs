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
    /// Every dropped object left the tray while the scene settled: an episode without objects
    /// would end at once and a caller that resets until it gets one would never stop.
    #[error("reset (seed {seed}): none of the {dropped} dropped objects stayed in the tray (check drop.height, drop.xy_range and the tray's size)")]
    EmptyReset { seed: u64, dropped: usize },
    #[error("no progress: {0}")]
    Stalled(String),
    #[error("physics became invalid: {0}")]
    Physics(String),
}

pub type Result<T> = std::result::Result<T, SimError>;
