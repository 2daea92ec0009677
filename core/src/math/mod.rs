//! Numerics the engine shares: small dense linear algebra for the mixtures, and statistics
//! (special functions, confidence intervals, summaries over seeds and repeats).
pub(crate) mod linalg;
pub(crate) mod stats;

pub use stats::{mean_std, median, wilson_interval};
