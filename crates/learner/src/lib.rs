//! symgrasp-learner: SymGrasp's equivariant networks and the ASR contextual-bandit agent that
//! learns grasping from its own attempts: replay with SE(2) augmentation, training with
//! checkpoints and resume, and evaluation.

pub mod adam;
pub mod agent;
pub mod augment;
pub mod config;
pub mod error;
pub mod networks;
pub mod replay;
pub mod summary;
pub mod train;

pub use agent::{Agent, Choice, LossTerms};
pub use config::LearnerConfig;
pub use error::{LearnError, Result};
pub use networks::{EquiNet, Q1Config, Q1Net, Q2Config, Q2Net, ResBlock};
