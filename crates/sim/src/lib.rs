//! symgrasp's bin-picking simulator: a tray with 15 dropped objects on rapier3d, top-down
//! heightmap / RGB / id images by mesh rasterisation, and a parallel-jaw gripper that really
//! closes and lifts. The learner (and later a real robot) drives it through [`GraspEnv`].
//!
//! Start at [`env::BinPickingEnv`]; the pixel and angle conventions are in [`grid`].

pub mod clearance;
pub mod clock;
pub mod config;
pub mod env;
pub mod error;
pub mod grasp;
pub mod grid;
pub mod gripper;
pub mod heuristic;
pub mod mask;
pub mod mesh;
pub mod oracle;
pub mod procedural;
pub mod render;
pub mod scene;
pub mod shape;

pub use config::{SimConfig, MAX_MASK_DILATION};
pub use env::{BinPickingEnv, DoneReason, GraspAction, GraspEnv, Observation, ResetInfo, StepOutcome};
pub use error::{Result, SimError};
pub use grid::{Grid, View};
pub use heuristic::Heuristic;
pub use oracle::{Jitter, Oracle};
