//! symgrasp-equi: E(2)-equivariant steerable CNNs on tch (libtorch), after e2cnn.
//!
//! - [`group`]: C_n and D_n, their composition, inverse and action on the plane and pixel grid;
//! - [`repr`]: trivial, regular, quotient and irreducible representations;
//! - [`field`]: field types and the typed tensor [`GTensor`];
//! - [`basis`]: steerable kernel bases (cached);
//! - [`conv`]: [`R2Conv`] with train / eval / plain (exported) modes;
//! - [`modules`]: ReLU, max-pool, upsampling, group pooling;
//! - [`weights`]: safetensors save/load with structure checks.
//!
//! The library knows nothing of grasping or simulation.

pub mod basis;
pub mod check;
pub mod conv;
pub mod error;
pub mod field;
pub mod group;
pub mod modules;
pub mod repr;
pub mod weights;

pub use conv::{ConvMode, ConvSpec, PlainConv, Precision, R2Conv};
pub use error::{EquiError, Result};
pub use field::{FieldType, GTensor};
pub use group::{Element, Group, GroupKind};
pub use modules::{GroupPool, Pointwise, PointwiseOp};
pub use repr::{Repr, ReprKind, Representation};
