//! Numerics the engine shares: angles and turns about the vertical, small dense linear
//! algebra for the mixtures, and statistics
//! (special functions, confidence intervals, summaries over seeds and repeats).
pub(crate) mod angle;
pub(crate) mod linalg;
pub(crate) mod stats;

pub use angle::{turn_about_vertical, wrap_angle_rad};
pub use stats::{mean_std, median, wilson_interval};
