//! The PoseRefer model: configurations, inputs, the networks, training, scoring, bundles and
//! evaluation.

pub mod bundle;
pub mod config;
pub mod embed;
pub mod eval;
pub mod findings;
pub mod net;
pub mod plots;
pub mod prepare;
pub mod runner;
pub mod serve;
pub mod tables;
pub mod train;

pub use config::{Anchor, CategoryEmbedding, GateKind, ModelConfig, ModelKind, TrainingConfig};
pub use net::{Mode, PoseRefer};
pub use prepare::{Prepared, Sample, TextEmbedder};
