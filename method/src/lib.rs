//! The PoseRefer method as a library: the stages and the `poserefer` CLI both use it, so the
//! code that trains is the code that serves. No transport here.
//!
//! - [`dataset`]: readers for the published layouts, validation, the validity filter;
//! - [`vocab`]: the category vocabulary;
//! - [`synth`]: the stand-in dataset generator;
//! - [`gesture`]: the gesture classifier and the tiers T1-T5;
//! - [`hold`]: the hold-frame rule for references without one.

pub mod affordance;
pub mod dataset;
pub mod error;
pub mod geometry;
pub mod gesture;
pub mod hold;
pub mod model;
pub mod skeleton;
pub mod synth;
pub mod vocab;

pub use error::{DataError, DataErrorKind};
