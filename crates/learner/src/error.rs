//! Errors of the learner.

#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error(transparent)]
    Net(#[from] equi::EquiError),
    #[error(transparent)]
    Sim(#[from] sim::SimError),
    #[error("invalid learner config: {0}")]
    Config(String),
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error("run folder: {0}")]
    Run(String),
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

pub type Result<T> = std::result::Result<T, LearnError>;
