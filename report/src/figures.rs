//! The project's figures, drawn with plotters into PNG and SVG: grouped bars, stacked bars,
//! line panels and histograms, each with a title, labelled axes with units, tick labels and a
//! legend. Text is real `<text>` in the SVG (searchable, and tested), drawn with the embedded
//! font in the PNG.

use crate::font::{ensure_registered, FAMILY};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The series colours (matplotlib's tab10, which reads well in print and for most colour
/// vision deficiencies); the paper's values are always grey.
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
];
/// The paper's values.
pub const PAPER_GREY: RGBColor = RGBColor(150, 150, 150);

#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("drawing {what}: {reason}")]
    Draw { what: String, reason: String },
    #[error("{0}")]
    Data(String),
}

/// The files a figure was written to.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    pub png: PathBuf,
    pub svg: PathBuf,
}

/// A figure that can draw itself on any plotters backend.
pub trait Figure {
    /// Width and height in pixels (the SVG has the same size in user units).
    fn size(&self) -> (u32, u32);
    fn title(&self) -> &str;
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
}

fn drawing<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> String {
    e.to_string()
}

/// Renders the figure: PNG bytes and SVG text.
pub fn render(figure: &impl Figure) -> Result<(Vec<u8>, String), FigureError> {
    ensure_registered();
    let (w, h) = figure.size();
    let err = |reason: String| FigureError::Draw {
        what: figure.title().to_string(),
        reason,
    };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(drawing).map_err(err)?;
        figure.draw(&root).map_err(err)?;
        root.present().map_err(drawing).map_err(err)?;
    }
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        figure.draw(&root).map_err(err)?;
        root.present().map_err(drawing).map_err(err)?;
    }
    let img = image::RgbImage::from_raw(w, h, rgb).ok_or_else(|| err("bitmap size".into()))?;
    let mut png = std::io::Cursor::new(Vec::new());
    img.write_to(&mut png, image::ImageFormat::Png)
        .map_err(|e| err(format!("PNG encoding: {e}")))?;
    Ok((png.into_inner(), svg))
}

/// Renders the figure to `<stem>.png` and `<stem>.svg`.
pub fn write(stem: &Path, figure: &impl Figure) -> Result<Written, FigureError> {
    let (png_bytes, svg) = render(figure)?;
    let png = stem.with_extension("png");
    let svg_path = stem.with_extension("svg");
    if let Some(dir) = stem.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| FigureError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    for (path, bytes) in [(&png, png_bytes.as_slice()), (&svg_path, svg.as_bytes())] {
        std::fs::write(path, bytes).map_err(|source| FigureError::Io {
            path: path.clone(),
            source,
        })?;
    }
    Ok(Written { png, svg: svg_path })
}

fn font(size: u32) -> TextStyle<'static> {
    TextStyle::from((FAMILY, size as f64).into_font())
}

/// A tick label: integers without decimals, other values with at most three.
pub fn tick(v: &f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{:.0}", v.round())
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// The range of finite values, widened a little (and never empty).
fn padded_range(values: impl Iterator<Item = f64>, zero_based: bool) -> (f64, f64) {
    let (mut lo, mut hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if zero_based {
        lo = lo.min(0.0);
        hi = hi.max(0.0);
    }
    if hi - lo < 1e-9 {
        hi = lo + 1.0;
    }
    let pad = (hi - lo) * 0.06;
    (if zero_based && lo >= 0.0 { lo } else { lo - pad }, hi + pad)
}

/// Bars side by side per category (e.g. occlusion level), one colour per group (variant).
#[derive(Debug, Clone)]
pub struct GroupedBars {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub categories: Vec<String>,
    /// (legend name, one value per category; None: no data, no bar).
    pub groups: Vec<(String, Vec<Option<f64>>)>,
    /// Fixed top of the y axis (100 for percentages); None: from the data.
    pub y_max: Option<f64>,
    /// Groups drawn in the paper's grey (by index).
    pub paper_groups: Vec<usize>,
}

impl Figure for GroupedBars {
    fn size(&self) -> (u32, u32) {
        (860, 440)
    }
    fn title(&self) -> &str {
        &self.title
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let n_cat = self.categories.len().max(1);
        let y_top = self.y_max.unwrap_or_else(|| {
            padded_range(
                self.groups.iter().flat_map(|g| g.1.iter().flatten().copied()),
                true,
            )
            .1
        });
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, font(20))
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(64)
            .build_cartesian_2d(0f64..n_cat as f64, 0f64..y_top)
            .map_err(drawing)?;
        let cats = self.categories.clone();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n_cat * 2 + 1)
            .x_label_formatter(&|x: &f64| {
                let i = x.floor() as usize;
                // Only the centre of each category is labelled.
                if (x - (i as f64 + 0.5)).abs() < 1e-6 {
                    cats.get(i).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .y_label_formatter(&tick)
            .light_line_style(WHITE.mix(0.0))
            .label_style(font(14))
            .axis_desc_style(font(16))
            .draw()
            .map_err(drawing)?;
        let n_groups = self.groups.len().max(1) as f64;
        let slot = 0.8 / n_groups;
        let mut colour_index = 0;
        for (gi, (name, values)) in self.groups.iter().enumerate() {
            let colour = if self.paper_groups.contains(&gi) {
                PAPER_GREY
            } else {
                let c = PALETTE[colour_index % PALETTE.len()];
                colour_index += 1;
                c
            };
            let bars = values.iter().enumerate().filter_map(|(ci, v)| {
                let v = (*v)?;
                let x0 = ci as f64 + 0.1 + gi as f64 * slot;
                Some(Rectangle::new(
                    [(x0, 0.0), (x0 + slot * 0.92, v.clamp(0.0, y_top))],
                    colour.filled(),
                ))
            });
            chart
                .draw_series(bars)
                .map_err(drawing)?
                .label(name.as_str())
                .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], colour.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(font(14))
            .draw()
            .map_err(drawing)?;
        Ok(())
    }
}

/// One bar per row, its height split into stacked components (e.g. the phases of a cycle).
#[derive(Debug, Clone)]
pub struct StackedBars {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub bars: Vec<String>,
    /// (component legend name, one value per bar).
    pub components: Vec<(String, Vec<f64>)>,
}

impl Figure for StackedBars {
    fn size(&self) -> (u32, u32) {
        (760, 440)
    }
    fn title(&self) -> &str {
        &self.title
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let n = self.bars.len().max(1);
        let totals: Vec<f64> = (0..n)
            .map(|b| {
                self.components
                    .iter()
                    .map(|c| {
                        c.1.get(b)
                            .copied()
                            .filter(|v| v.is_finite())
                            .unwrap_or(0.0)
                            .max(0.0)
                    })
                    .sum()
            })
            .collect();
        // Room above the tallest bar for the legend.
        let y_top = padded_range(totals.iter().copied(), true).1 * 1.35;
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, font(20))
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(64)
            .build_cartesian_2d(0f64..n as f64, 0f64..y_top)
            .map_err(drawing)?;
        let names = self.bars.clone();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n * 2 + 1)
            .x_label_formatter(&|x: &f64| {
                let i = x.floor() as usize;
                if (x - (i as f64 + 0.5)).abs() < 1e-6 {
                    names.get(i).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .y_label_formatter(&tick)
            .light_line_style(WHITE.mix(0.0))
            .label_style(font(14))
            .axis_desc_style(font(16))
            .draw()
            .map_err(drawing)?;
        let mut base = vec![0.0f64; n];
        for (ci, (name, values)) in self.components.iter().enumerate() {
            let colour = PALETTE[ci % PALETTE.len()];
            let rects: Vec<_> = (0..n)
                .map(|b| {
                    let v = values
                        .get(b)
                        .copied()
                        .filter(|v| v.is_finite())
                        .unwrap_or(0.0)
                        .max(0.0);
                    let r = Rectangle::new(
                        [(b as f64 + 0.2, base[b]), (b as f64 + 0.8, base[b] + v)],
                        colour.filled(),
                    );
                    base[b] += v;
                    r
                })
                .collect();
            chart
                .draw_series(rects)
                .map_err(drawing)?
                .label(name.as_str())
                .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], colour.filled()));
        }
        // The total above each bar.
        chart
            .draw_series(
                totals.iter().enumerate().map(|(b, t)| {
                    Text::new(format!("{t:.1}"), (b as f64 + 0.42, t + y_top * 0.05), font(14))
                }),
            )
            .map_err(drawing)?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(font(14))
            .draw()
            .map_err(drawing)?;
        Ok(())
    }
}

/// How a line series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LineLook {
    /// A thin grey line: the measured / observed input.
    Observed,
    /// A coloured line (palette index).
    Line(usize),
}

#[derive(Debug, Clone)]
pub struct Curve {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub look: LineLook,
}

/// One panel of a [`LinePanels`] figure.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Printed in the panel's top left corner ("q = 0.01").
    pub note: String,
    pub y_label: String,
    pub series: Vec<Curve>,
}

/// Panels stacked vertically, sharing the x axis (labelled under the last one).
#[derive(Debug, Clone)]
pub struct LinePanels {
    pub title: String,
    pub x_label: String,
    pub panels: Vec<Panel>,
    pub panel_height_px: u32,
    pub width_px: u32,
}

impl Figure for LinePanels {
    fn size(&self) -> (u32, u32) {
        (
            self.width_px,
            40 + self.panel_height_px * self.panels.len().max(1) as u32 + 30,
        )
    }
    fn title(&self) -> &str {
        &self.title
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let root = root.titled(&self.title, font(20)).map_err(drawing)?;
        let (_, h) = root.dim_in_pixel();
        let n = self.panels.len().max(1);
        // The last panel gets the x axis labels' room.
        let extra = 30u32;
        let each = (h.saturating_sub(extra)) / n as u32;
        let mut rest = root;
        let x_all = self
            .panels
            .iter()
            .flat_map(|p| p.series.iter().flat_map(|s| s.points.iter().map(|p| p.0)));
        let (x_lo, x_hi) = {
            let (lo, hi) = x_all
                .filter(|v| v.is_finite())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                    (a.min(v), b.max(v))
                });
            if lo.is_finite() && hi > lo {
                (lo, hi)
            } else {
                (0.0, 1.0)
            }
        };
        for (i, panel) in self.panels.iter().enumerate() {
            let last = i + 1 == n;
            let (area, below) = if last {
                (rest.clone(), None)
            } else {
                let (a, b) = rest.split_vertically(each);
                (a, Some(b))
            };
            let (y_lo, y_hi) = padded_range(
                panel.series.iter().flat_map(|s| s.points.iter().map(|p| p.1)),
                false,
            );
            let mut chart = ChartBuilder::on(&area)
                .margin_left(8)
                .margin_right(16)
                .margin_top(10)
                .margin_bottom(4)
                .x_label_area_size(if last { 44 } else { 0 })
                .y_label_area_size(72)
                .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
                .map_err(drawing)?;
            let mut mesh = chart.configure_mesh();
            mesh.y_desc(&panel.y_label)
                .y_labels(4)
                .x_label_formatter(&tick)
                .y_label_formatter(&tick)
                .label_style(font(13))
                .axis_desc_style(font(15))
                .light_line_style(WHITE.mix(0.0));
            if last {
                mesh.x_desc(&self.x_label);
            }
            mesh.draw().map_err(drawing)?;
            for s in &panel.series {
                let (style, legend_colour): (ShapeStyle, RGBColor) = match s.look {
                    LineLook::Observed => (PAPER_GREY.stroke_width(1), PAPER_GREY),
                    LineLook::Line(c) => {
                        let col = PALETTE[c % PALETTE.len()];
                        (col.stroke_width(2), col)
                    }
                };
                chart
                    .draw_series(LineSeries::new(s.points.iter().copied(), style))
                    .map_err(drawing)?
                    .label(s.name.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], legend_colour.stroke_width(2))
                    });
            }
            if !panel.note.is_empty() {
                chart
                    .plotting_area()
                    .draw(&Text::new(
                        panel.note.clone(),
                        (x_lo + (x_hi - x_lo) * 0.01, y_hi - (y_hi - y_lo) * 0.04),
                        font(14),
                    ))
                    .map_err(drawing)?;
            }
            if !panel.series.is_empty() {
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperRight)
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font(font(13))
                    .draw()
                    .map_err(drawing)?;
            }
            match below {
                Some(b) => rest = b,
                None => break,
            }
        }
        Ok(())
    }
}

/// Histograms of one or more samples over shared bins, drawn as outlined, translucent bars.
#[derive(Debug, Clone)]
pub struct Histogram {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// (legend name, samples).
    pub samples: Vec<(String, Vec<f64>)>,
    pub bins: usize,
    /// Vertical marker lines: (legend name, x), e.g. a target.
    pub markers: Vec<(String, f64)>,
}

/// Bin edges and counts of `samples` over `[lo, hi]`.
pub fn bin_counts(samples: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<u32> {
    let bins = bins.max(1);
    let mut counts = vec![0u32; bins];
    let width = (hi - lo) / bins as f64;
    for &v in samples.iter().filter(|v| v.is_finite()) {
        if width <= 0.0 {
            counts[0] += 1;
            continue;
        }
        let i = (((v - lo) / width).floor().max(0.0) as usize).min(bins - 1);
        counts[i] += 1;
    }
    counts
}

impl Figure for Histogram {
    fn size(&self) -> (u32, u32) {
        (760, 420)
    }
    fn title(&self) -> &str {
        &self.title
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let all = self
            .samples
            .iter()
            .flat_map(|s| s.1.iter().copied())
            .chain(self.markers.iter().map(|m| m.1));
        let (lo, hi) = padded_range(all, true);
        let bins = self.bins.max(1);
        let counts: Vec<Vec<u32>> = self
            .samples
            .iter()
            .map(|s| bin_counts(&s.1, lo, hi, bins))
            .collect();
        let top = counts.iter().flatten().copied().max().unwrap_or(0).max(1) as f64 * 1.3;
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, font(20))
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(64)
            .build_cartesian_2d(lo..hi, 0f64..top)
            .map_err(drawing)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .light_line_style(WHITE.mix(0.0))
            .label_style(font(14))
            .axis_desc_style(font(16))
            .draw()
            .map_err(drawing)?;
        let width = (hi - lo) / bins as f64;
        for (si, ((name, _), c)) in self.samples.iter().zip(&counts).enumerate() {
            let colour = PALETTE[si % PALETTE.len()];
            let rects = c.iter().enumerate().filter(|(_, n)| **n > 0).map(move |(i, n)| {
                let x0 = lo + i as f64 * width;
                Rectangle::new([(x0, 0.0), (x0 + width, *n as f64)], colour.mix(0.55).filled())
            });
            chart
                .draw_series(rects)
                .map_err(drawing)?
                .label(format!("{name} (n = {})", c.iter().sum::<u32>()))
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 14, y + 6)], colour.mix(0.55).filled())
                });
        }
        for (mi, (name, x)) in self.markers.iter().enumerate() {
            let colour = if mi == 0 {
                BLACK
            } else {
                PALETTE[(mi + 3) % PALETTE.len()]
            };
            let style = colour.stroke_width(2);
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(*x, 0.0), (*x, top)],
                    style,
                )))
                .map_err(drawing)?
                .label(name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(font(14))
            .draw()
            .map_err(drawing)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pepper-report-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).expect("dir");
        d.join(name)
    }

    /// The SVG, and the text of its `<text>` elements, trimmed.
    fn svg_text(w: &Written) -> String {
        let svg = std::fs::read_to_string(&w.svg).expect("svg");
        assert!(svg.starts_with("<svg"), "not an SVG");
        svg
    }

    fn texts(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| {
                let body = &t[t.find('>')? + 1..];
                Some(body[..body.find("</text>")?].trim().to_string())
            })
            .collect()
    }

    fn png_is_drawn(w: &Written) {
        let img = image::open(&w.png).expect("png").to_rgb8();
        let non_white = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
        assert!(
            non_white > 1000,
            "{} has only {non_white} drawn pixels",
            w.png.display()
        );
        // Text drawn with the embedded font leaves anti-aliased grey pixels (not only the
        // palette's colours and black).
        let greys = img
            .pixels()
            .filter(|p| p.0[0] == p.0[1] && p.0[1] == p.0[2] && p.0[0] > 30 && p.0[0] < 220)
            .count();
        assert!(greys > 50, "no anti-aliased text in {}", w.png.display());
    }

    #[test]
    fn grouped_bars_have_axes_ticks_and_legend_in_the_svg_text() {
        let f = GroupedBars {
            title: "Harvest success by occlusion level".into(),
            x_label: "occlusion level".into(),
            y_label: "success (%)".into(),
            categories: vec!["none".into(), "light".into(), "moderate".into(), "heavy".into()],
            groups: vec![
                (
                    "paper (Table 7)".into(),
                    vec![Some(90.0), Some(80.0), Some(70.0), Some(40.0)],
                ),
                (
                    "this system".into(),
                    vec![Some(95.0), None, Some(50.0), Some(10.0)],
                ),
            ],
            y_max: Some(100.0),
            paper_groups: vec![0],
        };
        let w = write(&tmp("bars"), &f).expect("write");
        let svg = svg_text(&w);
        let t = texts(&svg);
        for text in [
            "Harvest success by occlusion level",
            "occlusion level",
            "success (%)",
            "moderate",
            "paper (Table 7)",
            "this system",
            "100",
            "0",
        ] {
            assert!(
                t.iter().any(|s| s == text),
                "{text} missing from the SVG's text: {t:?}"
            );
        }
        png_is_drawn(&w);
    }

    #[test]
    fn stacked_bars_lines_and_histograms_carry_their_labels() {
        let s = StackedBars {
            title: "Cycle time by phase".into(),
            x_label: "system".into(),
            y_label: "time (s)".into(),
            bars: vec!["paper".into(), "ours".into()],
            components: vec![
                ("to the pre-picking point".into(), vec![3.0, 2.5]),
                ("cutting".into(), vec![2.0, 1.0]),
            ],
        };
        let svg = svg_text(&write(&tmp("stacked"), &s).expect("write"));
        for t in [
            "time (s)",
            "to the pre-picking point",
            "cutting",
            "paper",
            "ours",
            "5.0",
            "3.5",
        ] {
            assert!(svg.contains(t), "{t} missing");
        }
        let l = LinePanels {
            title: "Kalman filter".into(),
            x_label: "frame".into(),
            panels: vec![
                Panel {
                    note: "q = 0.01".into(),
                    y_label: "x (mm)".into(),
                    series: vec![
                        Curve {
                            name: "observed".into(),
                            points: (0..10).map(|i| (i as f64, (i * i) as f64)).collect(),
                            look: LineLook::Observed,
                        },
                        Curve {
                            name: "filtered".into(),
                            points: (0..10).map(|i| (i as f64, (i * 9) as f64)).collect(),
                            look: LineLook::Line(1),
                        },
                    ],
                },
                Panel {
                    note: String::new(),
                    y_label: "y (mm)".into(),
                    series: vec![],
                },
            ],
            panel_height_px: 150,
            width_px: 720,
        };
        let w = write(&tmp("lines"), &l).expect("write");
        let svg = svg_text(&w);
        for t in ["frame", "x (mm)", "y (mm)", "observed", "filtered", "q = 0.01"] {
            assert!(svg.contains(t), "{t} missing");
        }
        png_is_drawn(&w);
        let h = Histogram {
            title: "Restart time".into(),
            x_label: "restart time (ms)".into(),
            y_label: "restarts".into(),
            samples: vec![("capture".into(), vec![100.0, 120.0, 130.0, 400.0])],
            bins: 10,
            markers: vec![("target 100 ms".into(), 100.0)],
        };
        let svg = svg_text(&write(&tmp("hist"), &h).expect("write"));
        for t in [
            "restart time (ms)",
            "restarts",
            "capture (n = 4)",
            "target 100 ms",
        ] {
            assert!(svg.contains(t), "{t} missing");
        }
    }

    #[test]
    fn bins_count_every_finite_sample_once() {
        assert_eq!(
            bin_counts(&[0.0, 0.5, 1.0, 9.99, 10.0, f64::NAN], 0.0, 10.0, 10),
            vec![2, 1, 0, 0, 0, 0, 0, 0, 0, 2]
        );
        assert_eq!(bin_counts(&[-5.0, 50.0], 0.0, 10.0, 2), vec![1, 1]);
    }
}
