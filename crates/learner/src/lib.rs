//! symgrasp-learner: the SymGrasp networks (and, as the project grows, the agent, replay,
//! training and evaluation).

pub mod networks;

pub use networks::{EquiNet, Q1Config, Q1Net, Q2Config, Q2Net, ResBlock};
