//! Minimal line charts for learning curves and trajectories: SVG, and a PNG raster with the
//! same title, labels and legend in an 8x8 bitmap font.
use std::fmt::Write;
use std::path::Path;

use crate::error::Result;

/// One named polyline.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

const COLORS: [&str; 8] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
];

/// Tick positions covering [lo, hi] at a round step.
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= 6.0)
        .unwrap_or(10.0 * mag);
    let (first, last) = ((lo / step).ceil() as i64, (hi / step + 1e-9).floor() as i64);
    (first..=last).map(|k| k as f64 * step).collect()
}

/// The range of the series' finite points (x0, x1, y0, y1): the unit square without any, and
/// a flat axis widened by 0.5 each way, so that a flat series sits mid-axis.
fn bounds(series: &[Series]) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|p| p.0.is_finite() && p.1.is_finite())
    {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if !x0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 < 1e-9 {
        (x0, x1) = (x0 - 0.5, x1 + 0.5);
    }
    if y1 - y0 < 1e-9 {
        (y0, y1) = (y0 - 0.5, y1 + 0.5);
    }
    (x0, x1, y0, y1)
}

/// An SVG chart of the series; `equal_axes` keeps one unit the same length on both axes.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, series: &[Series], equal_axes: bool) -> String {
    let (w, h, ml, mr, mt, mb) = (720.0, 480.0, 80.0, 170.0, 40.0, 60.0);
    let (mut x0, mut x1, mut y0, mut y1) = bounds(series);
    let pad = |a: f64, b: f64| {
        let p = ((b - a) * 0.05).max(1e-9);
        (a - p, b + p)
    };
    (x0, x1) = pad(x0, x1);
    (y0, y1) = pad(y0, y1);
    let (pw, ph) = (w - ml - mr, h - mt - mb);
    if equal_axes {
        let scale = ((x1 - x0) / pw).max((y1 - y0) / ph);
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        (x0, x1) = (cx - scale * pw / 2.0, cx + scale * pw / 2.0);
        (y0, y1) = (cy - scale * ph / 2.0, cy + scale * ph / 2.0);
    }
    let sx = |x: f64| ml + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| mt + ph - (y - y0) / (y1 - y0) * ph;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="24" font-size="15" text-anchor="middle">{}</text>"#,
        ml + pw / 2.0,
        esc(title)
    );
    let _ = writeln!(
        s,
        r##"<rect x="{ml}" y="{mt}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>"##
    );
    for t in ticks(x0, x1) {
        let x = sx(t);
        let _ = writeln!(
            s,
            r##"<line x1="{x}" y1="{mt}" x2="{x}" y2="{}" stroke="#eee"/>"##,
            mt + ph
        );
        let _ = writeln!(
            s,
            r#"<text x="{x}" y="{}" text-anchor="middle">{}</text>"#,
            mt + ph + 16.0,
            fmt_tick(t)
        );
    }
    for t in ticks(y0, y1) {
        let y = sy(t);
        let _ = writeln!(
            s,
            r##"<line x1="{ml}" y1="{y}" x2="{}" y2="{y}" stroke="#eee"/>"##,
            ml + pw
        );
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" text-anchor="end">{}</text>"#,
            ml - 6.0,
            y + 4.0,
            fmt_tick(t)
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        ml + pw / 2.0,
        h - 18.0,
        esc(x_label)
    );
    let _ = writeln!(
        s,
        r#"<text x="20" y="{}" text-anchor="middle" transform="rotate(-90 20 {})">{}</text>"#,
        mt + ph / 2.0,
        mt + ph / 2.0,
        esc(y_label)
    );
    for (i, ser) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let path: Vec<String> = ser
            .points
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .map(|&(x, y)| format!("{:.2},{:.2}", sx(x), sy(y)))
            .collect();
        if path.len() == 1 {
            let (x, y) = path[0].split_once(',').unwrap_or(("0", "0"));
            let _ = writeln!(s, r#"<circle cx="{x}" cy="{y}" r="4" fill="{color}"/>"#);
        } else {
            let _ = writeln!(
                s,
                r#"<polyline fill="none" stroke="{color}" stroke-width="1.6" points="{}"/>"#,
                path.join(" ")
            );
        }
        let ly = mt + 14.0 + 18.0 * i as f64;
        let lx = ml + pw + 12.0;
        let _ = writeln!(
            s,
            r#"<line x1="{lx}" y1="{ly}" x2="{}" y2="{ly}" stroke="{color}" stroke-width="3"/>"#,
            lx + 20.0
        );
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}">{}</text>"#,
            lx + 26.0,
            ly + 4.0,
            esc(&ser.name)
        );
    }
    s.push_str("</svg>\n");
    s
}

fn fmt_tick(t: f64) -> String {
    let a = t.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{t:.1e}")
    } else {
        let s = format!("{t:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_text_is_drawn_left_to_right_with_the_glyphs_upright() {
        let mut c = Canvas::new(16, 8);
        c.text(0, 0, "A", [0, 0, 0], false);
        // The font's 'A' is 0x0C over 0x1E over 0x33: its apex two pixels in, its legs apart.
        let dark = |c: &Canvas, x: usize, y: usize| c.rgb[(y * 16 + x) * 3] == 0;
        assert!(dark(&c, 2, 0) && dark(&c, 3, 0) && !dark(&c, 0, 0) && !dark(&c, 1, 0));
        assert!(dark(&c, 0, 2) && dark(&c, 1, 2) && dark(&c, 4, 2) && dark(&c, 5, 2));
        assert!((8..16).all(|x| (0..8).all(|y| !dark(&c, x, y))));
    }

    #[test]
    fn the_png_chart_carries_its_title_axis_labels_and_legend() {
        let s = vec![Series {
            name: "refine in B".into(),
            points: vec![(0.0, 0.1), (50.0, 0.9)],
        }];
        let (w, h) = (400, 240);
        let full = line_chart_rgb("success", "episodes", "rate", &s, w, h);
        let bare = line_chart_rgb("", "", "", &s, w, h);
        let dark = |img: &[u8], xs: std::ops::Range<usize>, ys: std::ops::Range<usize>| {
            ys.flat_map(|y| xs.clone().map(move |x| (x, y)))
                .filter(|&(x, y)| img[(y * w + x) * 3..(y * w + x) * 3 + 3].iter().all(|&v| v < 100))
                .count()
        };
        // Title band, x label under the tick labels, y label at the left edge.
        for (what, xs, ys) in [
            ("title", 0..w, 0..26),
            ("x label", 0..w, h - 16..h),
            ("y label", 0..20, 0..h),
        ] {
            assert!(dark(&full, xs.clone(), ys.clone()) > 20, "{what} missing");
            assert_eq!(dark(&bare, xs, ys), 0, "{what} without text");
        }
        // Tick labels left of the plot, the legend's name right of it.
        assert!(dark(&bare, 20..60, 26..h - 42) > 20);
        assert!(dark(&bare, w - 110..w, 26..50) > 20);
    }

    #[test]
    fn chart_has_every_series_and_round_ticks() {
        let svg = line_chart(
            "t",
            "x",
            "y",
            &[
                Series {
                    name: "a".into(),
                    points: vec![(0.0, 0.0), (1.0, 2.0)],
                },
                Series {
                    name: "b<".into(),
                    points: vec![(0.5, 1.0)],
                },
            ],
            false,
        );
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
        assert_eq!(svg.matches("<polyline").count(), 1);
        assert_eq!(svg.matches("<circle").count(), 1);
        assert!(svg.contains("b&lt;"));
        let t = ticks(0.0, 1.0);
        assert_eq!(t.len(), 6);
        assert!(
            t.iter()
                .zip([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
                .all(|(a, b)| (a - b).abs() < 1e-12)
        );
    }
}

/// Glyph cell of the PNG charts' bitmap font (pixels).
const GLYPH_PX: i64 = 8;

/// An RGB raster being drawn on; pixels outside it are dropped.
struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn new(width: usize, height: usize) -> Canvas {
        Canvas {
            width,
            height,
            rgb: vec![255u8; width * height * 3],
        }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// `text` in the 8x8 font (ASCII; anything else as `?`) from its top-left corner at
    /// (x, y), left to right, or bottom to top when `upward` (a y-axis label).
    fn text(&mut self, x: i64, y: i64, text: &str, c: [u8; 3], upward: bool) {
        for (k, ch) in text.chars().enumerate() {
            let code = if ch.is_ascii() { ch as usize } else { '?' as usize };
            let glyph = font8x8::legacy::BASIC_LEGACY[code];
            let k = k as i64 * GLYPH_PX;
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        let (r, col) = (row as i64, col as i64);
                        if upward {
                            self.put(x + r, y - k - col, c);
                        } else {
                            self.put(x + k + col, y + r, c);
                        }
                    }
                }
            }
        }
    }
}

/// Pixel width of `text` in the PNG charts' font.
fn text_px(text: &str) -> i64 {
    text.chars().count() as i64 * GLYPH_PX
}

/// The chart as an RGB raster (width x height) for a PNG: the SVG chart's title, axis labels,
/// tick labels, grid at round ticks, one coloured polyline per series in its colours, and
/// the legend, in an 8x8 bitmap font.
pub fn line_chart_rgb(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    width: usize,
    height: usize,
) -> Vec<u8> {
    let mut img = Canvas::new(width, height);
    let legend_px = series.iter().map(|s| text_px(&s.name)).max().unwrap_or(0);
    let legend_w = if series.is_empty() {
        0.0
    } else {
        (legend_px + 40) as f64
    };
    let (ml, mr, mt, mb) = (64.0, 14.0 + legend_w, 30.0, 42.0);
    let (x0, x1, y0, y1) = bounds(series);
    let (pw, ph) = ((width as f64 - ml - mr).max(1.0), (height as f64 - mt - mb).max(1.0));
    let sx = |x: f64| ml + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| mt + ph - (y - y0) / (y1 - y0) * ph;
    let (grey, black, ink) = ([220, 220, 220], [0, 0, 0], [40, 40, 40]);
    let (plot_left, plot_bottom) = (ml as i64, (mt + ph) as i64);
    for t in ticks(x0, x1) {
        let x = sx(t).round() as i64;
        for y in mt as i64..plot_bottom {
            img.put(x, y, grey);
        }
        let label = fmt_tick(t);
        img.text(x - text_px(&label) / 2, plot_bottom + 5, &label, ink, false);
    }
    for t in ticks(y0, y1) {
        let y = sy(t).round() as i64;
        for x in plot_left..(ml + pw) as i64 {
            img.put(x, y, grey);
        }
        let label = fmt_tick(t);
        img.text(plot_left - 5 - text_px(&label), y - GLYPH_PX / 2, &label, ink, false);
    }
    for x in plot_left..=(ml + pw) as i64 {
        img.put(x, plot_bottom, black);
    }
    for y in mt as i64..=plot_bottom {
        img.put(plot_left, y, black);
    }
    img.text((ml + pw / 2.0) as i64 - text_px(title) / 2, 10, title, black, false);
    img.text(
        (ml + pw / 2.0) as i64 - text_px(x_label) / 2,
        height as i64 - 8 - GLYPH_PX,
        x_label,
        ink,
        false,
    );
    img.text(8, (mt + ph / 2.0) as i64 + text_px(y_label) / 2, y_label, ink, true);
    for (si, s) in series.iter().enumerate() {
        let hex = COLORS[si % COLORS.len()];
        let c = |i: usize| u8::from_str_radix(&hex[i..i + 2], 16).unwrap_or(0);
        let colour = [c(1), c(3), c(5)];
        let p: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        for w in p.windows(2) {
            let (ax, ay, bx, by) = (sx(w[0].0), sy(w[0].1), sx(w[1].0), sy(w[1].1));
            let n = ((bx - ax).abs().max((by - ay).abs()).ceil() as usize).max(1);
            for k in 0..=n {
                let f = k as f64 / n as f64;
                let (x, y) = ((ax + (bx - ax) * f).round() as i64, (ay + (by - ay) * f).round() as i64);
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    img.put(x + dx, y + dy, colour);
                }
            }
        }
        for &(x, y) in &p {
            for dx in -2..=2 {
                for dy in -2..=2 {
                    img.put(sx(x).round() as i64 + dx, sy(y).round() as i64 + dy, colour);
                }
            }
        }
        let (lx, ly) = ((ml + pw) as i64 + 12, mt as i64 + 4 + 16 * si as i64);
        for dx in 0..20 {
            for dy in 3..6 {
                img.put(lx + dx, ly + dy, colour);
            }
        }
        img.text(lx + 26, ly, &s.name, ink, false);
    }
    img.rgb
}

/// Writes an RGB image as a PNG file, atomically.
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    crate::data::fsio::write_atomic(path, |w| {
        let mut enc = png::Encoder::new(w, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(std::io::Error::other)?;
        writer.write_image_data(rgb).map_err(std::io::Error::other)?;
        writer.finish().map_err(std::io::Error::other)
    })?;
    Ok(())
}

/// Writes a chart as `<stem>.svg` and `<stem>.png` (800 x 480), both titled and labelled, in
/// `dir`.
pub fn write_chart(dir: &Path, stem: &str, title: &str, x_label: &str, y_label: &str, series: &[Series]) -> Result<()> {
    let svg = line_chart(title, x_label, y_label, series, false);
    crate::data::fsio::write_bytes_atomic(&dir.join(format!("{stem}.svg")), svg.as_bytes())?;
    let (w, h) = (800, 480);
    write_png(
        &dir.join(format!("{stem}.png")),
        w as u32,
        h as u32,
        &line_chart_rgb(title, x_label, y_label, series, w, h),
    )
}
