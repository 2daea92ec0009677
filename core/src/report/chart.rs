//! Charts a paper would print, drawn with plotters in a TrueType font: learning curves with
//! their 95% bands on a fixed 0-100% axis, grouped bar charts with interval whiskers, heat
//! maps. A [`Chart`] is the data a figure shows (series, bands, axis ranges), built first and
//! drawn second, so that tests check what a figure says, not its pixels.
use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use crate::data::write_bytes_atomic;
use crate::error::{Error, Result};

/// An sRGB colour.
pub type Rgb = [u8; 3];

/// Colours kept for the same thing in every figure (a model, a run kind), in order of use.
pub const PALETTE: [Rgb; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

/// One line of a line chart, in the chart's units (success in %, not fractions).
#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    pub name: String,
    pub color: Rgb,
    /// Stroke width in pixels: 3 for a mean, 1 for one seed or a training rate.
    pub width: u32,
    pub points: Vec<(f64, f64)>,
    /// A shaded band (x, low, high), the 95% interval of the points.
    pub band: Option<Vec<(f64, f64, f64)>>,
    /// Listed in the legend (per-seed lines are not).
    pub in_legend: bool,
    /// Drawn dashed: points shown but not counted (a run before its detector is accurate).
    pub dashed: bool,
}

impl Line {
    pub fn new(name: impl Into<String>, color: Rgb, width: u32, points: Vec<(f64, f64)>) -> Line {
        Line {
            name: name.into(),
            color,
            width,
            points,
            band: None,
            in_legend: true,
            dashed: false,
        }
    }
}

/// A horizontal reference line (the 90% a study counts episodes to).
#[derive(Clone, Debug, PartialEq)]
pub struct Guide {
    pub y: f64,
    pub label: String,
}

/// Bars in groups (scenes or displacement levels), one bar per series (model) in each group,
/// each with its interval as a whisker. Values in %.
#[derive(Clone, Debug, PartialEq)]
pub struct Bars {
    pub groups: Vec<String>,
    pub series: Vec<BarSeries>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct BarSeries {
    pub name: String,
    pub color: Rgb,
    /// Per group: (value, low, high), None where the cell was not run.
    pub values: Vec<Option<(f64, f64, f64)>>,
}

/// A grid of values in % (rows by columns), coloured red at 0 to green at 100.
#[derive(Clone, Debug, PartialEq)]
pub struct HeatMap {
    pub rows: Vec<String>,
    pub columns: Vec<String>,
    pub values: Vec<Vec<Option<f64>>>,
}

#[derive(Clone, Debug, PartialEq)]
pub enum ChartKind {
    Lines { lines: Vec<Line>, guides: Vec<Guide> },
    Bars(Bars),
    Heat(HeatMap),
}

/// What a figure shows.
#[derive(Clone, Debug, PartialEq)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub kind: ChartKind,
    /// Where a line chart's legend sits (learning curves rise, so lower right by default).
    pub legend: Corner,
}

/// A corner of the plot area.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Corner {
    UpperLeft,
    UpperRight,
    LowerLeft,
    #[default]
    LowerRight,
}

/// Success rates are drawn on this axis, whatever the data: a dip from 100% to 96% looks like
/// the 4 points it is.
pub const SUCCESS_RANGE: (f64, f64) = (0.0, 100.0);

impl Chart {
    /// A line chart of success (%) against `x_label`, on the fixed 0-100% axis; the x range
    /// covers every line's points.
    pub fn success_lines(title: &str, x_label: &str, lines: Vec<Line>, guides: Vec<Guide>) -> Chart {
        let xs = lines
            .iter()
            .flat_map(|l| l.points.iter().map(|p| p.0))
            .filter(|x| x.is_finite());
        let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
        let x_range = if lo.is_finite() && hi > lo {
            (lo.min(0.0), hi)
        } else {
            (0.0, lo.max(0.0) + 1.0)
        };
        Chart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: "success (%)".into(),
            x_range,
            y_range: SUCCESS_RANGE,
            kind: ChartKind::Lines { lines, guides },
            legend: Corner::default(),
        }
    }

    /// A line chart in the data's own units (trajectories, losses): the ranges cover every
    /// finite point with a 5% margin; with `equal_axes` a metre is as long on both axes (a top
    /// view of a path is not squashed).
    pub fn lines(title: &str, x_label: &str, y_label: &str, lines: Vec<Line>, equal_axes: bool) -> Chart {
        let pts = || {
            lines
                .iter()
                .flat_map(|l| l.points.iter().copied())
                .filter(|p| p.0.is_finite() && p.1.is_finite())
        };
        let span = |vals: &mut dyn Iterator<Item = f64>| {
            let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
            if !lo.is_finite() {
                (0.0, 1.0)
            } else if hi - lo < 1e-12 {
                (lo - 0.5, hi + 0.5)
            } else {
                (lo, hi)
            }
        };
        let (mut x0, mut x1) = span(&mut pts().map(|p| p.0));
        let (mut y0, mut y1) = span(&mut pts().map(|p| p.1));
        if equal_axes {
            // The plot area's aspect (width / height) at SIZE with the label areas of draw_lines.
            let aspect = f64::from(SIZE.0 - 58 - 28) / f64::from(SIZE.1 - 46 - 28 - 30);
            let (w, h) = (x1 - x0, y1 - y0);
            if w / h < aspect {
                let grow = (h * aspect - w) / 2.0;
                (x0, x1) = (x0 - grow, x1 + grow);
            } else {
                let grow = (w / aspect - h) / 2.0;
                (y0, y1) = (y0 - grow, y1 + grow);
            }
        }
        let (mx, my) = (0.05 * (x1 - x0), 0.05 * (y1 - y0));
        Chart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_range: (x0 - mx, x1 + mx),
            y_range: (y0 - my, y1 + my),
            kind: ChartKind::Lines {
                lines,
                guides: Vec::new(),
            },
            legend: Corner::default(),
        }
    }

    /// A grouped bar chart of success (%).
    pub fn success_bars(title: &str, x_label: &str, bars: Bars) -> Chart {
        Chart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: "success (%)".into(),
            x_range: (0.0, bars.groups.len().max(1) as f64),
            y_range: SUCCESS_RANGE,
            kind: ChartKind::Bars(bars),
            legend: Corner::default(),
        }
    }

    /// A heat map of success (%).
    pub fn success_heat(title: &str, map: HeatMap) -> Chart {
        Chart {
            title: title.into(),
            x_label: String::new(),
            y_label: String::new(),
            x_range: (0.0, map.columns.len().max(1) as f64),
            y_range: (0.0, map.rows.len().max(1) as f64),
            kind: ChartKind::Heat(map),
            legend: Corner::default(),
        }
    }

    /// The chart with its legend in another corner.
    pub fn with_legend(mut self, corner: Corner) -> Chart {
        self.legend = corner;
        self
    }

    /// Writes `<dir>/<stem>.png` and `<dir>/<stem>.svg`.
    pub fn write(&self, dir: &Path, stem: &str) -> Result<()> {
        let png = dir.join(format!("{stem}.png"));
        let svg = dir.join(format!("{stem}.svg"));
        write_bytes_atomic(&svg, self.svg()?.as_bytes())?;
        let (w, h, rgb) = self.raster()?;
        crate::report::plot::write_png(&png, w, h, &rgb)
    }

    /// The chart as SVG text.
    pub fn svg(&self) -> Result<String> {
        font()?;
        let mut out = String::new();
        {
            let root = SVGBackend::with_string(&mut out, SIZE).into_drawing_area();
            self.draw(&root).map_err(draw_error)?;
            root.present().map_err(draw_error)?;
        }
        Ok(out)
    }

    /// The chart as an RGB raster (width, height, pixels).
    pub fn raster(&self) -> Result<(u32, u32, Vec<u8>)> {
        font()?;
        let mut buf = vec![255u8; (SIZE.0 * SIZE.1 * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
            self.draw(&root).map_err(draw_error)?;
            root.present().map_err(draw_error)?;
        }
        Ok((SIZE.0, SIZE.1, buf))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> std::result::Result<(), DrawError<DB>> {
        root.fill(&WHITE)?;
        match &self.kind {
            ChartKind::Lines { lines, guides } => self.draw_lines(root, lines, guides),
            ChartKind::Bars(bars) => self.draw_bars(root, bars),
            ChartKind::Heat(map) => self.draw_heat(root, map),
        }
    }

    fn draw_lines<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        lines: &[Line],
        guides: &[Guide],
    ) -> std::result::Result<(), DrawError<DB>> {
        let (x0, x1) = self.x_range;
        let (y0, y1) = self.y_range;
        let success = self.y_range == SUCCESS_RANGE;
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, (FONT, 22))
            .margin(14)
            .x_label_area_size(46)
            .y_label_area_size(58)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .y_labels(if success { 11 } else { 8 })
            .y_label_formatter(&|v| if success { format!("{v:.0}") } else { format_tick(*v) })
            .x_label_formatter(&|v| format_tick(*v))
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 16))
            .bold_line_style(RGBColor(225, 225, 225))
            .light_line_style(WHITE)
            .draw()?;
        for line in lines {
            if let Some(band) = &line.band {
                let c = rgb(line.color);
                let mut outline: Vec<(f64, f64)> = band.iter().map(|&(x, lo, _)| (x, lo)).collect();
                outline.extend(band.iter().rev().map(|&(x, _, hi)| (x, hi)));
                chart.draw_series(std::iter::once(Polygon::new(outline, c.mix(0.18).filled())))?;
            }
        }
        for g in guides {
            let style = RGBColor(90, 90, 90).stroke_width(1);
            chart
                .draw_series(std::iter::once(PathElement::new(vec![(x0, g.y), (x1, g.y)], style)))?
                .label(&g.label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], style));
        }
        for line in lines {
            let style = rgb(line.color).stroke_width(line.width);
            // A line of one point is a marker (a reference point in a top view), in the legend
            // too.
            if line.points.len() == 1 {
                let marker = rgb(line.color).filled();
                let radius = 3 + line.width;
                let drawn = chart.draw_series(line.points.iter().map(|&p| Circle::new(p, radius, marker)))?;
                if line.in_legend {
                    drawn
                        .label(&line.name)
                        .legend(move |(x, y)| Circle::new((x + 11, y), radius, marker));
                }
            } else if line.dashed {
                let drawn = chart.draw_series(DashedLineSeries::new(line.points.iter().copied(), 8, 5, style))?;
                if line.in_legend {
                    drawn
                        .label(&line.name)
                        .legend(move |(x, y)| DashedPathElement::new(vec![(x, y), (x + 22, y)], 6, 4, style));
                }
            } else {
                let drawn = chart.draw_series(LineSeries::new(line.points.iter().copied(), style))?;
                if line.in_legend {
                    drawn
                        .label(&line.name)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], style));
                }
            }
        }
        chart
            .configure_series_labels()
            .label_font((FONT, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .position(match self.legend {
                Corner::UpperLeft => SeriesLabelPosition::UpperLeft,
                Corner::UpperRight => SeriesLabelPosition::UpperRight,
                Corner::LowerLeft => SeriesLabelPosition::LowerLeft,
                Corner::LowerRight => SeriesLabelPosition::LowerRight,
            })
            .draw()?;
        Ok(())
    }

    fn draw_bars<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        bars: &Bars,
    ) -> std::result::Result<(), DrawError<DB>> {
        let (x0, x1) = self.x_range;
        let (y0, y1) = self.y_range;
        let (plot, legend) = root.split_horizontally(SIZE.0 - 290);
        let mut chart = ChartBuilder::on(&plot)
            .caption(&self.title, (FONT, 22))
            .margin(14)
            .x_label_area_size(46)
            .y_label_area_size(58)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .y_labels(11)
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 16))
            .bold_line_style(RGBColor(225, 225, 225))
            .light_line_style(WHITE)
            .draw()?;
        let n = bars.series.len().max(1) as f64;
        let width = 0.8 / n;
        for (s, series) in bars.series.iter().enumerate() {
            let c = rgb(series.color);
            for (g, v) in series.values.iter().enumerate() {
                let Some((value, lo, hi)) = *v else { continue };
                let left = g as f64 + 0.1 + s as f64 * width;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(left, y0), (left + width * 0.9, value)],
                    c.filled(),
                )))?;
                let mid = left + width * 0.45;
                chart.draw_series(std::iter::once(ErrorBar::new_vertical(
                    mid,
                    lo,
                    value,
                    hi,
                    BLACK.stroke_width(1),
                    6,
                )))?;
            }
        }
        // Group names under their groups.
        for (g, name) in bars.groups.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(g as f64 + 0.5, y0));
            root.draw(&Text::new(
                name.clone(),
                (px - 4 * name.len() as i32, py + 8),
                (FONT, 15).into_font().color(&BLACK),
            ))?;
        }
        for (s, series) in bars.series.iter().enumerate() {
            let y = 60 + 26 * s as i32;
            legend.draw(&Rectangle::new([(10, y), (28, y + 14)], rgb(series.color).filled()))?;
            legend.draw(&Text::new(
                series.name.clone(),
                (36, y),
                (FONT, 14).into_font().color(&BLACK),
            ))?;
        }
        Ok(())
    }

    fn draw_heat<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        map: &HeatMap,
    ) -> std::result::Result<(), DrawError<DB>> {
        let (x0, x1) = self.x_range;
        let (y0, y1) = self.y_range;
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, (FONT, 22))
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(250)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart.configure_mesh().disable_mesh().x_labels(0).y_labels(0).draw()?;
        let rows = map.rows.len();
        for (r, row) in map.values.iter().enumerate() {
            // The first row at the top.
            let y = (rows - 1 - r) as f64;
            for (c, v) in row.iter().enumerate() {
                let x = c as f64;
                let fill = v.map_or(RGBColor(225, 225, 225), heat_color);
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x, y), (x + 1.0, y + 1.0)],
                    fill.filled(),
                )))?;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x, y), (x + 1.0, y + 1.0)],
                    WHITE.stroke_width(2),
                )))?;
                let text = v.map_or("-".to_string(), |v| format!("{v:.0}"));
                let (px, py) = chart.backend_coord(&(x + 0.5, y + 0.5));
                root.draw(&Text::new(
                    text.clone(),
                    (px - 5 * text.len() as i32, py - 9),
                    (FONT, 17).into_font().color(&BLACK),
                ))?;
            }
        }
        for (r, name) in map.rows.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(0.0, (rows - 1 - r) as f64 + 0.5));
            root.draw(&Text::new(
                name.clone(),
                (px - 240, py - 8),
                (FONT, 15).into_font().color(&BLACK),
            ))?;
        }
        for (c, name) in map.columns.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(c as f64 + 0.5, 0.0));
            root.draw(&Text::new(
                name.clone(),
                (px - 4 * name.len() as i32, py + 8),
                (FONT, 15).into_font().color(&BLACK),
            ))?;
        }
        Ok(())
    }
}

/// An axis tick: whole numbers without decimals (episodes), others with at most four
/// decimals and no trailing zeros (0.35, not 0.35000000000000003).
fn format_tick(v: f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// Red (0%) through yellow to green (100%).
fn heat_color(v: f64) -> RGBColor {
    let t = (v / 100.0).clamp(0.0, 1.0);
    let (r, g) = if t < 0.5 { (1.0, 2.0 * t) } else { (2.0 - 2.0 * t, 1.0) };
    let lift = |c: f64| (90.0 + 150.0 * c) as u8;
    RGBColor(lift(r), lift(g), 100)
}

fn rgb(c: Rgb) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

type DrawError<DB> = DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>;

fn draw_error<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> Error {
    Error::Numerical(format!("cannot draw the chart: {e}"))
}

/// The figure size in pixels.
const SIZE: (u32, u32) = (960, 600);
/// The family the charts' text is registered under.
const FONT: &str = "sans-serif";

/// TrueType fonts searched for, in order (Debian's fonts-dejavu-core, which `./dev` installs,
/// first). `KISGMM_FONT` names another.
const FONT_FILES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
];

/// Registers the charts' font once (plotters draws text only in registered fonts); an error
/// names the files looked for where none is there.
fn font() -> Result<()> {
    static FONT_LOADED: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    FONT_LOADED
        .get_or_init(|| {
            let wanted = std::env::var("KISGMM_FONT").ok();
            let candidates = wanted.iter().map(String::as_str).chain(FONT_FILES.iter().copied());
            for path in candidates {
                let Ok(bytes) = std::fs::read(path) else { continue };
                // plotters keeps the font for the process: it is loaded once and kept.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_ok() {
                    return Ok(());
                }
            }
            Err(format!(
                "no TrueType font found for the charts (looked for {}; install fonts-dejavu-core or set KISGMM_FONT)",
                FONT_FILES.join(", ")
            ))
        })
        .clone()
        .map_err(|e| Error::arg("chart font", e))
}

/// Whether the charts' font is there (charts are drawn by the older bitmap-font code where not).
pub fn font_available() -> bool {
    font().is_ok()
}

/// The mean over seeds of several curves at the union of their x values (each curve
/// interpolated linearly, none extrapolated), with the band from the lowest to the highest
/// seed there: (x, mean, low, high).
pub fn mean_over_seeds(curves: &[Vec<(f64, f64)>]) -> Vec<(f64, f64, f64, f64)> {
    let curves: Vec<&Vec<(f64, f64)>> = curves.iter().filter(|c| !c.is_empty()).collect();
    if curves.is_empty() {
        return Vec::new();
    }
    let lo = curves.iter().map(|c| c[0].0).fold(f64::NEG_INFINITY, f64::max);
    let hi = curves.iter().map(|c| c[c.len() - 1].0).fold(f64::INFINITY, f64::min);
    let mut xs: Vec<f64> = curves
        .iter()
        .flat_map(|c| c.iter().map(|p| p.0))
        .filter(|&x| x >= lo && x <= hi)
        .collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    let at = |c: &Vec<(f64, f64)>, x: f64| -> f64 {
        let i = c.partition_point(|p| p.0 < x);
        match (c.get(i.wrapping_sub(1)), c.get(i)) {
            (_, Some(b)) if b.0 == x => b.1,
            (Some(a), Some(b)) => a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0),
            (Some(a), None) => a.1,
            (None, Some(b)) => b.1,
            (None, None) => f64::NAN,
        }
    };
    xs.into_iter()
        .map(|x| {
            let v: Vec<f64> = curves.iter().map(|c| at(c, x)).collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let (mn, mx) = v
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| (a.min(y), b.max(y)));
            (x, mean, mn, mx)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn success_lines_keep_the_full_axis_whatever_the_data() {
        let line = Line::new("eval", PALETTE[0], 3, vec![(0.0, 96.0), (50.0, 100.0), (100.0, 98.0)]);
        let c = Chart::success_lines("t", "episodes", vec![line], vec![]);
        assert_eq!(c.y_range, (0.0, 100.0));
        assert_eq!(c.x_range, (0.0, 100.0));
    }

    #[test]
    fn equal_axes_give_a_metre_the_same_length_on_both_axes() {
        let path = Line::new("p", PALETTE[0], 2, vec![(0.0, 0.0), (0.1, 0.4)]);
        let c = Chart::lines("t", "x (m)", "y (m)", vec![path], true);
        let (w, h) = (c.x_range.1 - c.x_range.0, c.y_range.1 - c.y_range.0);
        let aspect = f64::from(SIZE.0 - 58 - 28) / f64::from(SIZE.1 - 46 - 28 - 30);
        assert!((w / h - aspect).abs() < 1e-9, "{w} / {h}");
        assert!(c.x_range.0 < 0.0 && c.x_range.1 > 0.1 && c.y_range.0 < 0.0 && c.y_range.1 > 0.4);
        assert_eq!(format_tick(0.35000000000000003), "0.35");
        assert_eq!(format_tick(-2.0), "-2");
    }

    #[test]
    fn the_mean_over_seeds_interpolates_within_the_common_range() {
        let a = vec![(0.0, 0.0), (10.0, 100.0)];
        let b = vec![(0.0, 50.0), (5.0, 50.0), (20.0, 50.0)];
        let m = mean_over_seeds(&[a, b]);
        assert_eq!(
            m,
            vec![
                (0.0, 25.0, 0.0, 50.0),
                (5.0, 50.0, 50.0, 50.0),
                (10.0, 75.0, 50.0, 100.0)
            ]
        );
    }

    #[test]
    fn a_chart_draws_to_png_and_svg_when_a_font_is_there() {
        if !font_available() {
            return;
        }
        let mut line = Line::new("eval", PALETTE[1], 3, vec![(0.0, 50.0), (10.0, 90.0)]);
        line.band = Some(vec![(0.0, 40.0, 60.0), (10.0, 80.0, 95.0)]);
        let c = Chart::success_lines(
            "t",
            "episodes",
            vec![line],
            vec![Guide {
                y: 90.0,
                label: "90%".into(),
            }],
        );
        let svg = c.svg().unwrap();
        assert!(
            svg.contains("<svg") && svg.contains("90%"),
            "{}",
            &svg[..200.min(svg.len())]
        );
        let (w, h, px) = c.raster().unwrap();
        assert_eq!(px.len(), (w * h * 3) as usize);
        // The band's tint is on the raster (not only white and the line's colour).
        assert!(
            px.chunks(3)
                .any(|p| p[0] > 230 && p[1] > 200 && p[2] < 230 && p != [255, 255, 255])
        );
    }
}
