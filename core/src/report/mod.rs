//! Pictures of results: line charts as SVG and PNG.
pub(crate) mod plot;

pub use plot::{Series, line_chart, line_chart_rgb, write_chart, write_png};
