//! The PoseRefer method as a library: the stages and the `poserefer` CLI both use it, so the
//! code that trains is the code that serves. No transport here, and no stand-in generator
//! (that is the `poserefer-standin` crate: it is not the method).
//!
//! - [`dataset`]: readers for the published layouts, validation, the validity filter;
//! - [`vocab`]: the category vocabulary;
//! - [`gesture`]: the gesture classifier and the tiers T1-T5;
//! - [`hold`]: the hold-frame rule for references without one.

/// The code version a bundle records: the crate version and a hash of the method's and the
/// text encoder's sources, so it changes whenever the code that trains and serves does.
pub const CODE_VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    "+",
    env!("POSEREFER_METHOD_SOURCE_HASH")
);

pub mod affordance;
pub mod dataset;
pub mod error;
pub mod geometry;
pub mod gesture;
pub mod hold;
pub mod model;
pub mod skeleton;
pub mod vocab;

pub use error::{DataError, DataErrorKind};
