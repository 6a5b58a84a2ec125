//! Where figures are drawn: the bundled font, the PNG and SVG backends (a figure is drawn once per backend by the
//! same code), the frame (title, legend column) and the drawing helpers every figure shares.
//!
//! Text never needs a system font: DejaVu Sans is compiled in and registered as "sans-serif" with plotters'
//! `ab_glyph` font backend before anything is drawn.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::backend::DrawingBackend;
use plotters::chart::ChartContext;
use plotters::coord::cartesian::Cartesian2d;
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::Shift;
use plotters::drawing::{DrawingArea, IntoDrawingArea};
use plotters::element::{Circle, Cross, EmptyElement, PathElement, Polygon, Rectangle, Text};
use plotters::series::DashedLineSeries;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{Color, FontStyle, IntoFont, RGBColor, ShapeStyle, TextStyle};

use super::error::FigureError;
use super::style::{
    fmt_number, ANNOTATION_PX, AXIS_LABEL_PX, FONT, LEGEND_PX, LEGEND_WIDTH, PANEL_TITLE_PX, SUBTITLE_PX, TEXT,
    TICK_PX, TITLE_PX, WHITE,
};

/// DejaVu Sans (see `assets/fonts/LICENSE-DejaVu.txt`).
static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Registers the bundled font as "sans-serif" (once per process; every later call is free).
pub(crate) fn register_font() -> Result<(), FigureError> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, DEJAVU_SANS)
                .map_err(|_| "the embedded file is not a font ab_glyph can read".to_string())
        })
        .clone()
        .map_err(FigureError::Font)
}

/// What drawing can fail with, whichever the backend.
pub(crate) type DrawResult<T = ()> = Result<T, Box<dyn std::error::Error + Send + Sync>>;

/// A rectangle of pixels, `x0..x1` × `y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct PixelRect {
    pub x0: i32,
    pub y0: i32,
    pub x1: i32,
    pub y1: i32,
}

impl PixelRect {
    pub(crate) fn of<DB: DrawingBackend, CT: plotters::coord::CoordTranslate>(area: &DrawingArea<DB, CT>) -> Self {
        let (x, y) = area.get_pixel_range();
        PixelRect { x0: x.start, y0: y.start, x1: x.end, y1: y.end }
    }

    #[cfg(test)]
    pub(crate) fn overlaps(&self, other: &PixelRect) -> bool {
        self.x0 < other.x1 && other.x0 < self.x1 && self.y0 < other.y1 && other.y0 < self.y1
    }
}

/// Where a drawn figure put its plots and its legend, in pixels (the same for PNG and SVG).
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Layout {
    /// The plotting area (inside the axes) of each panel.
    pub panels: Vec<PixelRect>,
    pub legend: Option<PixelRect>,
}

/// A figure with its data loaded, ready to draw on any backend.
pub(crate) trait Figure {
    /// The file name (without extension) and the name `--figure` accepts.
    fn name(&self) -> &'static str;

    /// Width and height, px.
    fn size(&self) -> (u32, u32);

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<Layout>
    where
        DB::ErrorType: 'static;
}

/// Draws `figure` into the PNG `file` (written beside it first, then renamed, so no half-written file is left).
pub(crate) fn write_png<F: Figure>(figure: &F, file: &Path) -> Result<Layout, FigureError> {
    register_font()?;
    let partial = partial_path(file, "png");
    let failed = |reason: String| FigureError::Draw { figure: figure.name(), file: file.to_path_buf(), reason };
    let drawn = {
        let root = plotters::backend::BitMapBackend::new(&partial, figure.size()).into_drawing_area();
        figure.draw(&root).and_then(|layout| root.present().map(|()| layout).map_err(Into::into))
    };
    let layout = drawn.map_err(|e| {
        let _ = std::fs::remove_file(&partial);
        failed(e.to_string())
    })?;
    std::fs::rename(&partial, file).map_err(|source| FigureError::Write { file: file.to_path_buf(), source })?;
    Ok(layout)
}

/// Draws `figure` into the SVG `file`.
pub(crate) fn write_svg<F: Figure>(figure: &F, file: &Path) -> Result<Layout, FigureError> {
    let (text, layout) = svg_text(figure).map_err(|reason| FigureError::Draw {
        figure: figure.name(),
        file: file.to_path_buf(),
        reason,
    })?;
    let partial = partial_path(file, "svg");
    let write = |path: &Path| std::fs::write(path, &text);
    write(&partial)
        .and_then(|()| std::fs::rename(&partial, file))
        .map_err(|source| FigureError::Write { file: file.to_path_buf(), source })?;
    Ok(layout)
}

/// The SVG document of `figure`.
pub(crate) fn svg_text<F: Figure>(figure: &F) -> Result<(String, Layout), String> {
    register_font().map_err(|e| e.to_string())?;
    let mut text = String::new();
    let layout = {
        let root = plotters::backend::SVGBackend::with_string(&mut text, figure.size()).into_drawing_area();
        figure.draw(&root).and_then(|layout| root.present().map(|()| layout).map_err(Into::into))
    };
    layout.map(|layout| (text, layout)).map_err(|e| e.to_string())
}

/// `figure` drawn into memory: RGB bytes, row after row, and where it put things.
#[cfg(test)]
pub(crate) fn render_rgb<F: Figure>(figure: &F) -> (Vec<u8>, Layout) {
    register_font().unwrap();
    let (w, h) = figure.size();
    let mut buffer = vec![0u8; (w * h * 3) as usize];
    let layout = {
        let root = plotters::backend::BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
        let layout = figure.draw(&root).unwrap();
        root.present().unwrap();
        layout
    };
    (buffer, layout)
}

/// `dir/name.partial.ext` for `dir/name.ext`: the extension stays last, where the PNG encoder looks for the format.
fn partial_path(file: &Path, extension: &str) -> PathBuf {
    let stem = file.file_stem().map_or_else(|| "figure".into(), |s| s.to_string_lossy().into_owned());
    file.with_file_name(format!(".{stem}.partial.{extension}"))
}

/// A text style in the bundled font.
pub(crate) fn font(px: u32) -> TextStyle<'static> {
    (FONT, px).into_font().color(&TEXT)
}

/// Clears `root`, writes the title (shrunk to fit the width) and an optional subtitle, and returns the area below.
pub(crate) fn frame<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    subtitle: Option<&str>,
) -> DrawResult<DrawingArea<DB, Shift>>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let (width, _) = root.dim_in_pixel();
    let title_px = fit(root, title, TITLE_PX, width.saturating_sub(40))?;
    let mut height = 12 + title_px + 10;
    let sub_px = match subtitle {
        Some(text) => fit(root, text, SUBTITLE_PX, width.saturating_sub(40))?,
        None => 0,
    };
    if subtitle.is_some() {
        height += sub_px + 10;
    }
    let (top, body) = root.split_vertically(height + 6);
    let centre = Pos::new(HPos::Center, VPos::Top);
    top.draw(&Text::new(title.to_string(), (width as i32 / 2, 12), font(title_px).pos(centre)))?;
    if let Some(text) = subtitle {
        let y = (12 + title_px + 10) as i32;
        top.draw(&Text::new(text.to_string(), (width as i32 / 2, y), font(sub_px).pos(centre)))?;
    }
    Ok(body)
}

/// The largest size up to `px` (not below 14) at which `text` fits `width` pixels.
fn fit<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, text: &str, px: u32, width: u32) -> DrawResult<u32>
where
    DB::ErrorType: 'static,
{
    let mut size = px;
    while size > 14 && area.estimate_text_size(text, &font(size))?.0 > width {
        size -= 1;
    }
    Ok(size)
}

/// The panel-title style for `text` in `area`: `PANEL_TITLE_PX`, smaller if needed to fit the panel's width.
pub(crate) fn caption_font<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    text: &str,
) -> DrawResult<TextStyle<'static>>
where
    DB::ErrorType: 'static,
{
    let (width, _) = area.dim_in_pixel();
    Ok(font(fit(area, text, PANEL_TITLE_PX, width.saturating_sub(24))?))
}

/// Splits a legend column off the right of `body`: (plots, legend).
pub(crate) fn legend_column<DB: DrawingBackend>(
    body: &DrawingArea<DB, Shift>,
) -> (DrawingArea<DB, Shift>, DrawingArea<DB, Shift>) {
    let (width, _) = body.dim_in_pixel();
    body.split_horizontally(width.saturating_sub(LEGEND_WIDTH))
}

/// How a line is stroked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Dash {
    Solid,
    Dashed,
    Dotted,
    /// Long dashes with short gaps: a fourth line style, for the analytical MPPI baseline.
    LongDashed,
    /// Dots far apart: a fifth, for the analytical CEM baseline.
    SparseDotted,
}

/// The symbol beside a legend entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Mark {
    Line {
        colour: RGBColor,
        width: u32,
        dash: Dash,
    },
    /// A filled or hollow circle.
    Dot {
        colour: RGBColor,
        filled: bool,
    },
    Cross {
        colour: RGBColor,
    },
    /// A filled rectangle with a border, as a bar.
    Swatch {
        fill: RGBColor,
        border: RGBColor,
    },
    /// A translucent band with its median line.
    Band {
        colour: RGBColor,
        alpha: f64,
        dash: Dash,
    },
    /// A vertical error bar.
    ErrorBar {
        colour: RGBColor,
    },
    /// No symbol: a heading over the entries below it.
    Heading,
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LegendEntry {
    pub label: String,
    pub mark: Mark,
}

impl LegendEntry {
    pub(crate) fn new(label: impl Into<String>, mark: Mark) -> Self {
        LegendEntry { label: label.into(), mark }
    }
}

/// Draws `entries` top down in `area` (the legend column) and returns the box they fill.
pub(crate) fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
) -> DrawResult<Option<PixelRect>>
where
    DB::ErrorType: 'static,
{
    if entries.is_empty() {
        return Ok(None);
    }
    let (width, _) = area.dim_in_pixel();
    let (left, mark_width, gap) = (16i32, 44i32, 10i32);
    let text_width = (width as i32 - left - mark_width - gap - 8).max(40) as u32;
    let line_height = LEGEND_PX as i32 + 6;
    let mut y = 24i32;
    let top = y - 10;
    for entry in entries {
        let (indent, wrap_width) = if entry.mark == Mark::Heading {
            (left, text_width + (mark_width + gap) as u32)
        } else {
            (left + mark_width + gap, text_width)
        };
        let lines = wrap(area, &entry.label, LEGEND_PX, wrap_width)?;
        if entry.mark == Mark::Heading && y > 24 {
            y += 8;
        }
        let centre = y + line_height / 2 - 2;
        draw_mark(area, entry.mark, (left, centre), mark_width)?;
        for (i, line) in lines.iter().enumerate() {
            let pos = Pos::new(HPos::Left, VPos::Center);
            area.draw(&Text::new(line.clone(), (indent, centre + i as i32 * line_height), font(LEGEND_PX).pos(pos)))?;
        }
        y += line_height * lines.len() as i32 + 8;
    }
    let (x, y0) = {
        let rect = PixelRect::of(area);
        (rect.x0, rect.y0)
    };
    Ok(Some(PixelRect { x0: x + 4, y0: y0 + top, x1: x + width as i32 - 4, y1: y0 + y }))
}

fn draw_mark<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, mark: Mark, (x, y): (i32, i32), w: i32) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let mid = x + w / 2;
    match mark {
        Mark::Heading => {}
        Mark::Line { colour, width, dash } => {
            let style = colour.stroke_width(width);
            match dash {
                Dash::Solid => area.draw(&PathElement::new(vec![(x, y), (x + w, y)], style))?,
                Dash::Dashed | Dash::Dotted | Dash::LongDashed | Dash::SparseDotted => {
                    let (on, off) = dash_pattern(dash);
                    let mut start = x;
                    while start < x + w {
                        let end = (start + on as i32).min(x + w);
                        area.draw(&PathElement::new(vec![(start, y), (end, y)], style))?;
                        start = end + off as i32;
                    }
                }
            }
        }
        Mark::Dot { colour, filled } => {
            let style = if filled { colour.filled() } else { colour.stroke_width(2) };
            area.draw(&Circle::new((mid, y), 7, style))?;
        }
        Mark::Cross { colour } => area.draw(&Cross::new((mid, y), 7, colour.stroke_width(3)))?,
        Mark::Swatch { fill, border } => {
            area.draw(&Rectangle::new([(x + 6, y - 10), (x + w - 6, y + 10)], fill.filled()))?;
            area.draw(&Rectangle::new([(x + 6, y - 10), (x + w - 6, y + 10)], border.stroke_width(2)))?;
        }
        Mark::Band { colour, alpha, dash } => {
            area.draw(&Rectangle::new([(x, y - 10), (x + w, y + 10)], colour.mix(alpha).filled()))?;
            draw_mark(area, Mark::Line { colour, width: 3, dash }, (x, y), w)?;
        }
        Mark::ErrorBar { colour } => {
            let style = colour.stroke_width(2);
            area.draw(&PathElement::new(vec![(mid, y - 11), (mid, y + 11)], style))?;
            area.draw(&PathElement::new(vec![(mid - 7, y - 11), (mid + 7, y - 11)], style))?;
            area.draw(&PathElement::new(vec![(mid - 7, y + 11), (mid + 7, y + 11)], style))?;
        }
    }
    Ok(())
}

/// `text` broken at spaces into lines of at most `width` pixels at `px`.
fn wrap<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, text: &str, px: u32, width: u32) -> DrawResult<Vec<String>>
where
    DB::ErrorType: 'static,
{
    let style = font(px);
    let mut lines: Vec<String> = vec![];
    let mut current = String::new();
    for word in text.split_whitespace() {
        let candidate = if current.is_empty() { word.to_string() } else { format!("{current} {word}") };
        if !current.is_empty() && area.estimate_text_size(&candidate, &style)?.0 > width {
            lines.push(std::mem::replace(&mut current, word.to_string()));
        } else {
            current = candidate;
        }
    }
    if !current.is_empty() || lines.is_empty() {
        lines.push(current);
    }
    Ok(lines)
}

/// Writes `message` in the middle of `area`: a panel whose data is missing says so instead of staying blank.
pub(crate) fn draw_message<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, message: &str) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (w, h) = area.dim_in_pixel();
    let lines = wrap(area, message, ANNOTATION_PX + 2, w.saturating_sub(40).max(100))?;
    let line_height = (ANNOTATION_PX + 8) as i32;
    let top = h as i32 / 2 - line_height * lines.len() as i32 / 2;
    for (i, line) in lines.iter().enumerate() {
        let pos = Pos::new(HPos::Center, VPos::Top);
        area.draw(&Text::new(
            line.clone(),
            (w as i32 / 2, top + i as i32 * line_height),
            font(ANNOTATION_PX + 2).pos(pos),
        ))?;
    }
    Ok(())
}

/// The y axis of a panel: linear, or logarithmic for values spanning decades.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum YScale {
    Linear(f64, f64),
    Log(f64, f64),
}

impl YScale {
    /// A linear axis over `values` padded by 6 % (from zero when `from_zero` and all are positive), or a log axis
    /// when `allow_log`, all values are positive and they span more than `decades` decades.
    pub(crate) fn fit(values: &[f64], from_zero: bool, log_above_ratio: Option<f64>) -> YScale {
        let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
        let (lo, hi) = finite.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
        if finite.is_empty() {
            return YScale::Linear(0.0, 1.0);
        }
        if let Some(ratio) = log_above_ratio {
            if lo > 0.0 && hi / lo > ratio {
                return YScale::Log(lo / 1.5, hi * 1.5);
            }
        }
        let (mut lo, hi) = (lo, hi);
        if from_zero && lo >= 0.0 {
            lo = 0.0;
        }
        if (hi - lo).abs() < 1e-12 * hi.abs().max(1.0) {
            let pad = if hi == 0.0 { 1.0 } else { hi.abs() * 0.1 };
            return YScale::Linear(lo - pad, hi + pad);
        }
        let pad = (hi - lo) * 0.06;
        YScale::Linear(if from_zero && lo == 0.0 { 0.0 } else { lo - pad }, hi + pad)
    }

    /// A log axis over the positive values, if there are any.
    pub(crate) fn log(values: &[f64]) -> Option<YScale> {
        let positive: Vec<f64> = values.iter().copied().filter(|v| v.is_finite() && *v > 0.0).collect();
        let lo = positive.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = positive.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if positive.is_empty() {
            return None;
        }
        if hi / lo < 1.01 {
            return Some(YScale::Log(lo / 2.0, hi * 2.0));
        }
        Some(YScale::Log(lo / 1.25, hi * 1.25))
    }

    pub(crate) fn is_log(&self) -> bool {
        matches!(self, YScale::Log(..))
    }

    /// The lowest value on the axis (where bars start).
    pub(crate) fn bottom(&self) -> f64 {
        match *self {
            YScale::Linear(lo, _) | YScale::Log(lo, _) => lo,
        }
    }

    /// `v` if the axis can show it, else NaN (which the line helpers skip).
    pub(crate) fn keep(&self, v: f64) -> f64 {
        if self.is_log() && v <= 0.0 {
            f64::NAN
        } else {
            v
        }
    }
}

/// Tick values for a log axis over `lo..hi`: powers of ten when the range spans decades, else 1-2-5 or finer steps
/// within each decade, so that even a range narrower than a decade gets at least four labels.
pub(crate) fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    const STEPS: [&[f64]; 4] =
        [&[1.0], &[1.0, 2.0, 5.0], &[1.0, 2.0, 3.0, 5.0, 7.0], &[1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]];
    if !(lo > 0.0 && hi > lo && hi.is_finite()) {
        return vec![];
    }
    let (first, last) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let mut ticks = vec![];
    for mantissas in STEPS {
        ticks = (first..=last)
            .flat_map(|e| mantissas.iter().map(move |m| m * 10f64.powi(e)))
            .filter(|v| (lo..=hi).contains(v))
            .collect();
        if ticks.len() >= 4 {
            break;
        }
    }
    // Wide ranges: every k-th power of ten, at most ten labels.
    let stride = ticks.len().div_ceil(10).max(1);
    ticks.into_iter().step_by(stride).collect()
}

/// A range padded by 2 % on both sides (or ±1 around a single value).
pub(crate) fn padded(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * hi.abs().max(1.0) {
        return (lo - 1.0, hi + 1.0);
    }
    let pad = (hi - lo) * 0.02;
    (lo - pad, hi + pad)
}

/// Builds a chart with x linear over `$x` and y per `$scale` (a `YScale`), and runs `$body` with it bound to
/// `$chart`; the body is compiled once per scale, so it may call the generic helpers below.
macro_rules! with_chart {
    ($builder:expr, $x:expr, $scale:expr, |$chart:ident| $body:block) => {
        match $scale {
            $crate::figures::canvas::YScale::Linear(lo, hi) => {
                #[allow(unused_mut)]
                let mut $chart = $builder.build_cartesian_2d($x, lo..hi)?;
                $body
            }
            $crate::figures::canvas::YScale::Log(lo, hi) => {
                use plotters::coord::combinators::{BindKeyPoints as _, IntoLogRange as _};
                let ticks = $crate::figures::canvas::log_ticks(lo, hi);
                #[allow(unused_mut)]
                let mut $chart = $builder.build_cartesian_2d($x, (lo..hi).log_scale().with_key_points(ticks))?;
                $body
            }
        }
    };
}
pub(crate) use with_chart;

/// The chart type the helpers take: linear x, any y.
pub(crate) type Chart<'a, DB, X, Y> = ChartContext<'a, DB, Cartesian2d<X, Y>>;

/// Draws the axes, grid, ticks and axis labels of `chart`.
pub(crate) fn draw_axes<DB, X, Y>(chart: &mut Chart<'_, DB, X, Y>, x_desc: &str, y_desc: &str) -> DrawResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    draw_axes_with(chart, x_desc, y_desc, 7, &|v: &f64| fmt_number(*v))
}

/// `draw_axes` with at most `x_labels` x ticks written by `x_format`.
pub(crate) fn draw_axes_with<DB, X, Y>(
    chart: &mut Chart<'_, DB, X, Y>,
    x_desc: &str,
    y_desc: &str,
    x_labels: usize,
    x_format: &dyn Fn(&f64) -> String,
) -> DrawResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let ticks = |v: &f64| fmt_number(*v);
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(font(TICK_PX))
        .axis_desc_style(font(AXIS_LABEL_PX))
        .x_label_formatter(x_format)
        .y_label_formatter(&ticks)
        .x_labels(x_labels)
        .y_labels(7)
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(0, 0, 0).mix(0.12))
        .axis_style(TEXT.stroke_width(1))
        .draw()?;
    Ok(())
}

/// The dash and gap lengths, px.
fn dash_pattern(dash: Dash) -> (u32, u32) {
    match dash {
        Dash::Solid => (1, 0),
        Dash::Dashed => (14, 9),
        Dash::Dotted => (4, 6),
        Dash::LongDashed => (28, 7),
        Dash::SparseDotted => (4, 16),
    }
}

/// Draws `points` as a line, broken where a coordinate is not finite.
pub(crate) fn draw_line<DB, X, Y>(
    chart: &mut Chart<'_, DB, X, Y>,
    points: &[(f64, f64)],
    colour: impl Into<ShapeStyle>,
    dash: Dash,
) -> DrawResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let style: ShapeStyle = colour.into();
    for run in finite_runs(points) {
        match dash {
            Dash::Solid => {
                chart.draw_series(std::iter::once(PathElement::new(run, style)))?;
            }
            Dash::Dashed | Dash::Dotted | Dash::LongDashed | Dash::SparseDotted => {
                let (on, off) = dash_pattern(dash);
                chart.draw_series(DashedLineSeries::new(run, on, off, style))?;
            }
        }
    }
    Ok(())
}

/// The stretches of `points` whose coordinates are all finite.
fn finite_runs(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut runs = vec![];
    let mut current = vec![];
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            current.push((x, y));
        } else if !current.is_empty() {
            runs.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        runs.push(current);
    }
    runs
}

/// Fills the band between `lower` and `upper` (same x values) with `colour` at `alpha`.
pub(crate) fn draw_band<DB, X, Y>(
    chart: &mut Chart<'_, DB, X, Y>,
    lower: &[(f64, f64)],
    upper: &[(f64, f64)],
    colour: RGBColor,
    alpha: f64,
) -> DrawResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    // A band breaks where either side is missing, like a line.
    type Pairs = Vec<((f64, f64), (f64, f64))>;
    let mut run: Pairs = vec![];
    let mut flush = |run: &mut Pairs| -> DrawResult {
        if run.len() > 1 {
            let mut outline: Vec<(f64, f64)> = run.iter().map(|(lo, _)| *lo).collect();
            outline.extend(run.iter().rev().map(|(_, hi)| *hi));
            chart.draw_series(std::iter::once(Polygon::new(outline, colour.mix(alpha).filled())))?;
        }
        run.clear();
        Ok(())
    };
    for (lo, hi) in lower.iter().zip(upper) {
        if lo.0.is_finite() && lo.1.is_finite() && hi.1.is_finite() {
            run.push((*lo, *hi));
        } else {
            flush(&mut run)?;
        }
    }
    flush(&mut run)
}

/// A text anchored as `pos` at data coordinates `at`, moved by `offset` pixels.
pub(crate) fn draw_label<DB, X, Y>(
    chart: &mut Chart<'_, DB, X, Y>,
    text: &str,
    at: (f64, f64),
    offset: (i32, i32),
    px: u32,
    pos: Pos,
) -> DrawResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    if at.0.is_finite() && at.1.is_finite() {
        let label = EmptyElement::at(at) + Text::new(text.to_string(), offset, font(px).pos(pos));
        chart.draw_series(std::iter::once(label))?;
    }
    Ok(())
}

/// The median, minimum and maximum of `values` (NaNs skipped); `None` when none is finite.
pub(crate) fn median_min_max(values: &[f64]) -> Option<(f64, f64, f64)> {
    let mut finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return None;
    }
    finite.sort_by(f64::total_cmp);
    let n = finite.len();
    let median = if n % 2 == 1 { finite[n / 2] } else { 0.5 * (finite[n / 2 - 1] + finite[n / 2]) };
    Some((median, finite[0], finite[n - 1]))
}

/// Mean and sample standard deviation (n − 1; `None` below two values).
pub(crate) fn mean_std(values: &[f64]) -> Option<(f64, Option<f64>)> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = (values.len() > 1).then(|| (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt());
    Some((mean, std))
}

/// Rows × columns for `n` panels at most `max_columns` wide.
pub(crate) fn grid(n: usize, max_columns: usize) -> (usize, usize) {
    let columns = n.clamp(1, max_columns.max(1));
    (n.div_ceil(columns).max(1), columns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scales_pick_log_only_for_positive_values_spanning_decades() {
        assert_eq!(YScale::fit(&[1.0, 3.0], true, Some(30.0)), YScale::Linear(0.0, 3.0 + 3.0 * 0.06));
        assert!(YScale::fit(&[1.0, 300.0], true, Some(30.0)).is_log());
        assert!(!YScale::fit(&[-1.0, 300.0], true, Some(30.0)).is_log());
        assert!(!YScale::fit(&[1.0, 300.0], true, None).is_log());
        assert_eq!(YScale::fit(&[], true, None), YScale::Linear(0.0, 1.0));
        assert_eq!(YScale::fit(&[2.0, 2.0], false, None), YScale::Linear(1.8, 2.2));
        assert_eq!(YScale::log(&[0.0, -1.0]), None);
        assert!(YScale::log(&[0.0, 1.0, 10.0]).unwrap().is_log());
        assert!(YScale::Log(1.0, 2.0).keep(0.0).is_nan());
        let ticks = |lo, hi| log_ticks(lo, hi).into_iter().map(fmt_number).collect::<Vec<_>>();
        assert_eq!(ticks(1e-3, 20.0), ["0.001", "0.01", "0.1", "1", "10"]);
        assert_eq!(ticks(0.04, 0.6), ["0.05", "0.1", "0.2", "0.5"]);
        assert_eq!(ticks(0.15, 0.45), ["0.15", "0.2", "0.3", "0.4"]);
        assert!(log_ticks(1e-30, 1e30).len() <= 10);
        assert!(log_ticks(0.0, 1.0).is_empty());
    }

    #[test]
    fn statistics_and_grids() {
        assert_eq!(median_min_max(&[3.0, f64::NAN, 1.0, 2.0, 10.0]), Some((2.5, 1.0, 10.0)));
        assert_eq!(median_min_max(&[f64::NAN]), None);
        let (mean, std) = mean_std(&[1.0, 2.0, 3.0]).unwrap();
        assert_eq!((mean, std), (2.0, Some(1.0)));
        assert_eq!(mean_std(&[4.0]), Some((4.0, None)));
        assert_eq!(grid(5, 3), (2, 3));
        assert_eq!(grid(1, 3), (1, 1));
        assert_eq!(grid(0, 2), (1, 1));
        assert_eq!(finite_runs(&[(0.0, 1.0), (1.0, f64::NAN), (2.0, 2.0), (3.0, 3.0)]).len(), 2);
        assert_eq!(partial_path(Path::new("/x/fig.png"), "png"), PathBuf::from("/x/.fig.partial.png"));
    }
}
