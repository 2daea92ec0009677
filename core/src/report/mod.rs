//! Pictures of results: figures drawn with plotters (learning curves with bands, grouped bars,
//! heat maps), and the older minimal line charts (SVG and a bitmap-font PNG) for trajectories
//! and where no TrueType font is installed.
mod chart;
pub(crate) mod plot;

pub use chart::{
    BarSeries, Bars, Chart, ChartKind, Corner, Guide, HeatMap, Line, PALETTE, Rgb, SUCCESS_RANGE, font_available,
    mean_over_seeds,
};
pub use plot::{Series, line_chart, line_chart_rgb, write_chart, write_png};
