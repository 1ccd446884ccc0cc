//! The report's figures as PNGs, made to be read: a title, named axes with units, a
//! legend, a colour bar on every heat map, and lines told apart in grey print by their
//! dashes and markers as well as their colours.

use std::path::Path;

use anyhow::{anyhow, bail, Result};
use plotters::coord::Shift;
use plotters::element::{Drawable, PointCollection};
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use plotters_backend::DrawingErrorKind;

use crate::plot::{font_available, Grid2};

const TITLE: u32 = 26;
const LABEL: u32 = 20;
const TICKS: u32 = 16;
const FONT: &str = "sans-serif";

fn draw_error(err: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("draw the figure: {err}")
}

/// The figures need a font for their words: refuse to draw them mute.
pub fn require_font() -> Result<()> {
    if font_available() {
        Ok(())
    } else {
        bail!(
            "no sans-serif TrueType font found (DejaVuSans or LiberationSans under \
             /usr/share/fonts): install one, e.g. the package fonts-dejavu-core"
        )
    }
}

/// One line of a chart: a mean with a band of ± `half_width` around it.
#[derive(Clone, Debug)]
pub struct Series {
    pub label: String,
    /// (x, mean, half-width of the band); a half-width of 0 draws no band.
    pub points: Vec<(f64, f64, f64)>,
}

/// A chart of lines over a shared x axis.
#[derive(Clone, Debug)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Fixed y range; none: the data's (bands included) with a margin.
    pub y_range: Option<(f64, f64)>,
    /// Where the legend goes.
    pub legend: SeriesLabelPosition,
}

/// How line number `index` is drawn: colour, dash pattern and marker, all three different
/// between neighbours so that a grey print still tells them apart.
#[derive(Clone, Copy)]
struct LineStyle {
    colour: RGBColor,
    /// (dash, gap) in pixels; none: solid.
    dash: Option<(u32, u32)>,
    marker: Marker,
}

#[derive(Clone, Copy)]
enum Marker {
    Circle,
    Triangle,
    Square,
    Cross,
    Diamond,
    None,
}

const STYLES: [LineStyle; 6] = [
    LineStyle {
        colour: RGBColor(0, 0, 0),
        dash: None,
        marker: Marker::Circle,
    },
    LineStyle {
        colour: RGBColor(213, 94, 0),
        dash: Some((14, 6)),
        marker: Marker::Triangle,
    },
    LineStyle {
        colour: RGBColor(0, 114, 178),
        dash: Some((4, 4)),
        marker: Marker::Square,
    },
    LineStyle {
        colour: RGBColor(0, 158, 115),
        dash: Some((18, 5)),
        marker: Marker::Cross,
    },
    LineStyle {
        colour: RGBColor(204, 121, 167),
        dash: None,
        marker: Marker::Diamond,
    },
    LineStyle {
        colour: RGBColor(120, 120, 120),
        dash: Some((8, 8)),
        marker: Marker::None,
    },
];

fn style_of(index: usize) -> LineStyle {
    let base = STYLES[index % STYLES.len()];
    if index < STYLES.len() {
        base
    } else {
        // Past six lines the markers repeat with other dashes.
        LineStyle {
            dash: STYLES[(index + 2) % STYLES.len()].dash,
            ..base
        }
    }
}

/// A line's sample: its marker, and with `line` a 40-pixel stretch of its dash pattern
/// (the marker in its middle) for the legend. Drawn in pixels from its anchor.
struct Glyph {
    at: (i32, i32),
    style: LineStyle,
    line: bool,
}

impl<'a> PointCollection<'a, (i32, i32)> for &'a Glyph {
    type Point = &'a (i32, i32);
    type IntoIter = std::iter::Once<&'a (i32, i32)>;

    fn point_iter(self) -> Self::IntoIter {
        std::iter::once(&self.at)
    }
}

impl<DB: DrawingBackend> Drawable<DB> for Glyph {
    fn draw<I: Iterator<Item = (i32, i32)>>(
        &self,
        mut points: I,
        backend: &mut DB,
        _parent: (u32, u32),
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        let Some((x, y)) = points.next() else {
            return Ok(());
        };
        let colour = self.style.colour;
        let (fill, stroke) = (colour.filled(), colour.stroke_width(2));
        let cx = if self.line {
            let segments: &[(i32, i32)] = match self.style.dash {
                None => &[(0, 40)],
                Some(_) => &[(0, 10), (15, 25), (30, 40)],
            };
            for &(a, b) in segments {
                backend.draw_line((x + a, y), (x + b, y), &colour.stroke_width(3))?;
            }
            x + 20
        } else {
            x
        };
        match self.style.marker {
            Marker::Circle => backend.draw_circle((cx, y), 5, &fill, true),
            Marker::Triangle => {
                backend.fill_polygon(vec![(cx, y - 7), (cx - 6, y + 5), (cx + 6, y + 5)], &fill)
            }
            Marker::Square => backend.draw_rect((cx - 5, y - 5), (cx + 5, y + 5), &fill, true),
            Marker::Cross => {
                backend.draw_line((cx - 5, y - 5), (cx + 5, y + 5), &stroke)?;
                backend.draw_line((cx - 5, y + 5), (cx + 5, y - 5), &stroke)
            }
            Marker::Diamond => backend.fill_polygon(
                vec![(cx, y - 7), (cx + 6, y), (cx, y + 7), (cx - 6, y)],
                &fill,
            ),
            Marker::None => Ok(()),
        }
    }
}

/// Draw `charts` side by side into one PNG of `size` pixels.
pub fn write_line_charts(path: &Path, charts: &[LineChart], size: (u32, u32)) -> Result<()> {
    require_font()?;
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let panels = root.split_evenly((1, charts.len().max(1)));
    for (chart, area) in charts.iter().zip(&panels) {
        draw_line_chart(area, chart)?;
    }
    root.present().map_err(draw_error)
}

fn data_range(values: impl Iterator<Item = (f64, f64)>) -> (f64, f64) {
    let (low, high) = values
        .filter(|(lo, hi)| lo.is_finite() && hi.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (lo, hi)| {
            (a.min(lo), b.max(hi))
        });
    if !low.is_finite() {
        return (0.0, 1.0);
    }
    if high > low {
        (low, high)
    } else {
        (low - 0.5, high + 0.5)
    }
}

fn draw_line_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    chart: &LineChart,
) -> Result<()> {
    let all = || chart.series.iter().flat_map(|s| s.points.iter());
    let (x_low, x_high) = data_range(all().map(|p| (p.0, p.0)));
    let (y_low, y_high) = chart.y_range.unwrap_or_else(|| {
        let (mut low, high) = data_range(all().map(|p| (p.1 - p.2, p.1 + p.2)));
        // Steps and non-negative returns: a band below zero says nothing.
        if all().all(|p| p.1 >= 0.0) {
            low = low.max(0.0);
        }
        let margin = 0.05 * (high - low);
        // Head room for a legend in an upper corner: one line per series.
        let legend_room = match chart.legend {
            SeriesLabelPosition::UpperLeft | SeriesLabelPosition::UpperRight => {
                0.06 * chart.series.len() as f64 * (high - low)
            }
            _ => 0.0,
        };
        (low - margin, high + margin + legend_room)
    });
    let x_ticks = tick_format(x_high - x_low);
    let y_ticks = tick_format(y_high - y_low);
    let mut built = ChartBuilder::on(area)
        .margin(14)
        .margin_right(34)
        .caption(&chart.title, (FONT, TITLE))
        .x_label_area_size(56)
        .y_label_area_size(78)
        .build_cartesian_2d(x_low..x_high, y_low..y_high)
        .map_err(draw_error)?;
    built
        .configure_mesh()
        .x_desc(&chart.x_label)
        .y_desc(&chart.y_label)
        .axis_desc_style((FONT, LABEL))
        .label_style((FONT, TICKS))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .x_labels(7)
        .y_labels(7)
        .x_label_formatter(&x_ticks)
        .y_label_formatter(&y_ticks)
        .draw()
        .map_err(draw_error)?;
    for (index, series) in chart.series.iter().enumerate() {
        let style = style_of(index);
        if series.points.iter().any(|p| p.2 > 0.0) {
            let upper = series.points.iter().map(|p| (p.0, (p.1 + p.2).min(y_high)));
            let lower = series
                .points
                .iter()
                .rev()
                .map(|p| (p.0, (p.1 - p.2).max(y_low)));
            built
                .draw_series(std::iter::once(Polygon::new(
                    upper.chain(lower).collect::<Vec<_>>(),
                    style.colour.mix(0.18).filled(),
                )))
                .map_err(draw_error)?;
        }
    }
    for (index, series) in chart.series.iter().enumerate() {
        let style = style_of(index);
        let line = series.points.iter().map(|p| (p.0, p.1));
        let stroke = style.colour.stroke_width(3);
        let drawn = match style.dash {
            None => built.draw_series(LineSeries::new(line, stroke)),
            Some((dash, gap)) => built.draw_series(DashedLineSeries::new(line, dash, gap, stroke)),
        }
        .map_err(draw_error)?;
        drawn.label(&series.label).legend(move |at| Glyph {
            at,
            style,
            line: true,
        });
    }
    // Markers on about ten points of each line, staggered so that coinciding lines
    // still show each marker.
    for (index, series) in chart.series.iter().enumerate() {
        let style = style_of(index);
        let every = (series.points.len() / 10).max(1);
        let offset = (index * every / chart.series.len().max(1)) % every;
        let shown = series
            .points
            .iter()
            .skip(offset)
            .step_by(every)
            .filter(|p| p.1 >= y_low && p.1 <= y_high);
        built
            .draw_series(shown.map(|p| {
                EmptyElement::at((p.0, p.1))
                    + Glyph {
                        at: (0, 0),
                        style,
                        line: false,
                    }
            }))
            .map_err(draw_error)?;
    }
    built
        .configure_series_labels()
        .position(chart.legend.clone())
        .margin(12)
        .legend_area_size(48)
        .label_font((FONT, TICKS))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .draw()
        .map_err(draw_error)?;
    Ok(())
}

/// Tick labels with as many decimals as an axis spanning `span` needs.
fn tick_format(span: f64) -> impl Fn(&f64) -> String {
    let decimals = if span >= 20.0 {
        0
    } else if span >= 2.0 {
        1
    } else if span >= 0.2 {
        2
    } else {
        3
    };
    move |value: &f64| {
        // No "-0".
        let value = if value.abs() < 0.5 * 10f64.powi(-decimals) {
            0.0
        } else {
            *value
        };
        format!("{value:.prec$}", prec = decimals as usize)
    }
}

/// How values map to colours.
#[derive(Clone, Debug)]
pub struct ColourScale {
    pub low: f64,
    pub high: f64,
    /// The colour bar's label, with units.
    pub label: String,
    /// Blue–white–red around zero instead of viridis.
    pub diverging: bool,
}

impl ColourScale {
    fn colour(&self, value: f64) -> RGBColor {
        if !value.is_finite() {
            return RGBColor(255, 255, 255);
        }
        let span = if self.high > self.low {
            self.high - self.low
        } else {
            1.0
        };
        let t = ((value - self.low) / span).clamp(0.0, 1.0);
        if self.diverging {
            // 0 → blue (33, 102, 172), 0.5 → white, 1 → red (178, 24, 43).
            let mix =
                |a: u8, b: u8, f: f64| (f64::from(a) + (f64::from(b) - f64::from(a)) * f) as u8;
            if t < 0.5 {
                let f = t / 0.5;
                RGBColor(mix(33, 247, f), mix(102, 247, f), mix(172, 247, f))
            } else {
                let f = (t - 0.5) / 0.5;
                RGBColor(mix(247, 178, f), mix(247, 24, f), mix(247, 43, f))
            }
        } else {
            ViridisRGB::get_color_normalized(t, 0.0, 1.0)
        }
    }
}

/// One heat map with optional paths drawn over it.
#[derive(Clone, Debug)]
pub struct HeatPanel<'a> {
    pub title: String,
    pub grid: &'a Grid2,
    pub x_label: String,
    pub y_label: String,
    /// Trajectories over the map: state sequences (x, y).
    pub paths: Vec<Vec<(f64, f64)>>,
}

/// Heat maps in groups, each group on one colour scale followed by its colour bar, all
/// side by side in one PNG of `size` pixels.
pub fn write_heat_maps(
    path: &Path,
    groups: &[(Vec<HeatPanel<'_>>, ColourScale)],
    size: (u32, u32),
) -> Result<()> {
    require_font()?;
    const BAR: u32 = 120;
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let panels: usize = groups.iter().map(|(p, _)| p.len()).sum();
    let panel_width = (size.0 - BAR * groups.len() as u32) / panels.max(1) as u32;
    let mut rest = root.clone();
    for (group, scale) in groups {
        for panel in group {
            let (left, right) = rest.split_horizontally(panel_width);
            draw_heat_map(&left, panel, scale)?;
            rest = right;
        }
        let (bar, right) = rest.split_horizontally(BAR);
        draw_colour_bar(&bar, scale)?;
        rest = right;
    }
    root.present().map_err(draw_error)
}

fn cell_range(axis: &[f64], k: usize) -> (f64, f64) {
    let step = if axis.len() > 1 {
        axis[1] - axis[0]
    } else {
        1.0
    };
    (axis[k] - step / 2.0, axis[k] + step / 2.0)
}

fn draw_heat_map<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &HeatPanel<'_>,
    scale: &ColourScale,
) -> Result<()> {
    let grid = panel.grid;
    if grid.xs.is_empty() || grid.ys.is_empty() {
        bail!("an empty grid");
    }
    let x_range = cell_range(&grid.xs, 0).0..cell_range(&grid.xs, grid.xs.len() - 1).1;
    let y_range = cell_range(&grid.ys, 0).0..cell_range(&grid.ys, grid.ys.len() - 1).1;
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .caption(&panel.title, (FONT, LABEL + 2))
        .x_label_area_size(54)
        .y_label_area_size(74)
        .build_cartesian_2d(x_range, y_range)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .axis_desc_style((FONT, LABEL))
        .label_style((FONT, TICKS))
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&tick_format(grid.xs[grid.xs.len() - 1] - grid.xs[0]))
        .y_label_formatter(&tick_format(grid.ys[grid.ys.len() - 1] - grid.ys[0]))
        .draw()
        .map_err(draw_error)?;
    let cells = (0..grid.xs.len()).flat_map(|i| (0..grid.ys.len()).map(move |j| (i, j)));
    chart
        .draw_series(cells.map(|(i, j)| {
            let (x0, x1) = cell_range(&grid.xs, i);
            let (y0, y1) = cell_range(&grid.ys, j);
            Rectangle::new([(x0, y0), (x1, y1)], scale.colour(grid.at(i, j)).filled())
        }))
        .map_err(draw_error)?;
    let span =
        |axis: &[f64]| axis.last().copied().unwrap_or(0.0) - axis.first().copied().unwrap_or(0.0);
    let (width, height) = (span(&grid.xs).abs(), span(&grid.ys).abs());
    for path in &panel.paths {
        // A white line on a black one: visible on dark and light colours alike.
        for piece in unwrapped_pieces(path, width, height) {
            chart
                .draw_series(LineSeries::new(
                    piece.iter().copied(),
                    BLACK.stroke_width(4),
                ))
                .map_err(draw_error)?;
            chart
                .draw_series(LineSeries::new(
                    piece.iter().copied(),
                    WHITE.stroke_width(2),
                ))
                .map_err(draw_error)?;
        }
        if let (Some(&start), Some(&end)) = (path.first(), path.last()) {
            chart
                .draw_series([
                    Circle::new(start, 6, WHITE.filled()).into_dyn(),
                    Circle::new(start, 6, BLACK.stroke_width(2)).into_dyn(),
                    Cross::new(end, 7, BLACK.stroke_width(4)).into_dyn(),
                    Cross::new(end, 6, WHITE.stroke_width(2)).into_dyn(),
                ])
                .map_err(draw_error)?;
        }
    }
    Ok(())
}

/// A path cut where it jumps by more than half the map in one step: a periodic
/// coordinate (the pole's angle) wrapping from one edge to the other, which a straight
/// line across the map would misdraw.
fn unwrapped_pieces(path: &[(f64, f64)], width: f64, height: f64) -> Vec<&[(f64, f64)]> {
    let mut pieces = Vec::new();
    let mut start = 0;
    for i in 1..path.len() {
        let (a, b) = (path[i - 1], path[i]);
        if (b.0 - a.0).abs() > width / 2.0 || (b.1 - a.1).abs() > height / 2.0 {
            pieces.push(&path[start..i]);
            start = i;
        }
    }
    if start < path.len() {
        pieces.push(&path[start..]);
    }
    pieces
}

fn draw_colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scale: &ColourScale,
) -> Result<()> {
    let (low, high) = if scale.high > scale.low {
        (scale.low, scale.high)
    } else {
        (scale.low - 0.5, scale.low + 0.5)
    };
    let mut chart = ChartBuilder::on(area)
        .margin_top(46)
        .margin_bottom(66)
        .margin_right(6)
        .y_label_area_size(0)
        .right_y_label_area_size(62)
        .build_cartesian_2d(0.0..1.0, low..high)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(&scale.label)
        .axis_desc_style((FONT, TICKS))
        .label_style((FONT, TICKS - 2))
        .y_labels(8)
        .y_label_formatter(&tick_format(high - low))
        .draw()
        .map_err(draw_error)?;
    let steps = 200;
    chart
        .draw_series((0..steps).map(|k| {
            let y0 = low + (high - low) * k as f64 / steps as f64;
            let y1 = low + (high - low) * (k + 1) as f64 / steps as f64;
            Rectangle::new(
                [(0.0, y0), (1.0, y1)],
                scale.colour((y0 + y1) / 2.0).filled(),
            )
        }))
        .map_err(draw_error)?;
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(0.0, low), (1.0, high)],
            BLACK.stroke_width(1),
        )))
        .map_err(draw_error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_is_cut_where_an_angle_wraps() {
        let path = [(6.0, 0.0), (6.2, 0.1), (0.1, 0.2), (0.3, 0.3)];
        let pieces = unwrapped_pieces(&path, std::f64::consts::TAU, 40.0);
        assert_eq!(pieces, [&path[..2], &path[2..]]);
        assert_eq!(
            unwrapped_pieces(&path[..2], std::f64::consts::TAU, 40.0),
            [&path[..2]]
        );
        assert!(unwrapped_pieces(&[], 1.0, 1.0).is_empty());
    }
}
