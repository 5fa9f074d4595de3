//! Errors of the learner.

#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error(transparent)]
    Net(#[from] equi::EquiError),
    #[error(transparent)]
    Sim(#[from] sim::SimError),
    #[error("invalid learner config: {0}")]
    Config(String),
    /// Data handed to the agent that it cannot use: a heightmap of the wrong size or with
    /// NaN heights, an action outside the image.
    #[error("bad input: {0}")]
    Input(String),
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error("run folder: {0}")]
    Run(String),
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

pub type Result<T> = std::result::Result<T, LearnError>;
