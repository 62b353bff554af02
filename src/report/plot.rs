//! Figures: line plots with optional ±std bands, scatter plots, predicted-vs-measured,
//! histograms, calibration curves, heat maps with a colour bar and cell labels, and track
//! maps coloured by a value.
//!
//! Every function takes a path *stem* (`reports/gp/pred_vs_meas_y1`) and writes
//! `<stem>.png`, `<stem>.svg` and `<stem>.json` (the run's header plus a description of
//! what was plotted: kind, title, axes, series names and sizes), each atomically. Non-finite
//! values are skipped when drawing and counted in the sidecar.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;

use super::{ReportError, register_fonts};
use crate::artefact::{self, Header};

const FONT: &str = "sans-serif";

/// Title, axis labels and size of a figure.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Figure {
    /// Title above the plot.
    pub title: String,
    /// Horizontal axis label (with unit).
    pub x_label: String,
    /// Vertical axis label (with unit).
    pub y_label: String,
    /// Pixel size of the PNG (the SVG uses the same units).
    pub size: (u32, u32),
}

impl Figure {
    /// A 1000 x 650 figure.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            size: (1000, 650),
        }
    }

    /// Same figure at another size.
    pub fn with_size(mut self, width: u32, height: u32) -> Self {
        self.size = (width, height);
        self
    }
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Marker {
    /// Connected line.
    Line,
    /// Dots.
    Points,
    /// Line with dots.
    LineAndPoints,
}

/// One data series.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend entry (empty: no legend entry).
    pub label: String,
    /// Abscissae.
    pub x: Vec<f64>,
    /// Ordinates.
    pub y: Vec<f64>,
    /// Half-width of a shaded band around `y` (e.g. one or two standard deviations).
    pub band: Option<Vec<f64>>,
    /// Drawing style.
    pub marker: Marker,
}

impl Series {
    /// A line.
    #[track_caller]
    pub fn line(label: &str, x: Vec<f64>, y: Vec<f64>) -> Self {
        assert_eq!(x.len(), y.len(), "x and y of series `{label}`");
        Self {
            label: label.into(),
            x,
            y,
            band: None,
            marker: Marker::Line,
        }
    }

    /// Dots.
    #[track_caller]
    pub fn points(label: &str, x: Vec<f64>, y: Vec<f64>) -> Self {
        Self {
            marker: Marker::Points,
            ..Self::line(label, x, y)
        }
    }

    /// Adds a shaded band `y ± half_width`.
    #[track_caller]
    pub fn with_band(mut self, half_width: Vec<f64>) -> Self {
        assert_eq!(
            half_width.len(),
            self.y.len(),
            "band of series `{}`",
            self.label
        );
        self.band = Some(half_width);
        self
    }

    fn finite_points(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.x
            .iter()
            .zip(&self.y)
            .map(|(&x, &y)| (x, y))
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    }
}

/// The files one figure was written to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Written {
    /// Raster image.
    pub png: PathBuf,
    /// Vector image.
    pub svg: PathBuf,
    /// Sidecar with the header.
    pub json: PathBuf,
}

impl Written {
    /// All three paths.
    pub fn paths(&self) -> [&Path; 3] {
        [&self.png, &self.svg, &self.json]
    }
}

#[derive(Serialize)]
struct SeriesInfo {
    label: String,
    points: usize,
    skipped_non_finite: usize,
}

#[derive(Serialize)]
struct Sidecar<'a> {
    kind: &'a str,
    figure: &'a Figure,
    series: Vec<SeriesInfo>,
    files: [String; 2],
}

/// Something that can draw itself on any plotters backend.
trait Draw {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
}

fn with_ext(stem: &Path, ext: &str) -> PathBuf {
    let mut s = stem.as_os_str().to_owned();
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

fn err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

fn render<D: Draw>(
    stem: &Path,
    kind: &str,
    fig: &Figure,
    series: Vec<SeriesInfo>,
    d: &D,
    header: &Header,
) -> Result<Written, ReportError> {
    register_fonts();
    let png = with_ext(stem, "png");
    let svg = with_ext(stem, "svg");
    let json = with_ext(stem, "json");
    let plot_err = |path: &Path, message: String| ReportError::Plot {
        path: path.to_path_buf(),
        message,
    };

    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, fig.size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(&svg, err(e)))?;
        d.draw(&root).map_err(|m| plot_err(&svg, m))?;
        root.present().map_err(|e| plot_err(&svg, err(e)))?;
    }
    artefact::write_bytes_atomic(&svg, text.as_bytes())?;

    // The bitmap backend writes a path itself: draw into a temporary `.png` beside the target
    // and rename it, the same guarantee as `write_atomic`.
    let dir = match png.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let io = |source| artefact::ArtefactError::Io {
        path: png.clone(),
        source,
    };
    std::fs::create_dir_all(&dir).map_err(io)?;
    let tmp = artefact::temp_builder(".png")
        .tempfile_in(&dir)
        .map_err(io)?;
    {
        let root = BitMapBackend::new(tmp.path(), fig.size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(&png, err(e)))?;
        d.draw(&root).map_err(|m| plot_err(&png, m))?;
        root.present().map_err(|e| plot_err(&png, err(e)))?;
    }
    tmp.persist(&png).map_err(|e| io(e.error))?;

    let file_name = |p: &Path| {
        p.file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let sidecar = Sidecar {
        kind,
        figure: fig,
        series,
        files: [file_name(&png), file_name(&svg)],
    };
    artefact::write_json(&json, header, &sidecar)?;
    Ok(Written { png, svg, json })
}

fn info(label: &str, x: &[f64], y: &[f64]) -> SeriesInfo {
    let ok = x
        .iter()
        .zip(y)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .count();
    SeriesInfo {
        label: label.into(),
        points: ok,
        skipped_non_finite: x.len().max(y.len()) - ok,
    }
}

/// `[lo, hi]` of finite values, padded by 5 % (or ±1 when empty or flat).
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    if hi - lo <= 1e-12 * (1.0 + lo.abs()) {
        return (lo - 1.0, hi + 1.0);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

fn colour(i: usize) -> RGBColor {
    // Matplotlib's tab10: distinguishable, print- and colour-blind-tolerant.
    const TAB10: [(u8, u8, u8); 10] = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ];
    let (r, g, b) = TAB10[i % TAB10.len()];
    RGBColor(r, g, b)
}

/// Viridis (matplotlib's default colour map) at `t` in [0, 1], by linear interpolation of 8
/// stops (plotters' `colormaps` feature is not enabled in this build, so the table is here).
fn viridis(t: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 8] = [
        (68.0, 1.0, 84.0),
        (70.0, 50.0, 127.0),
        (54.0, 92.0, 141.0),
        (39.0, 127.0, 143.0),
        (31.0, 162.0, 136.0),
        (74.0, 194.0, 110.0),
        (160.0, 219.0, 57.0),
        (254.0, 232.0, 37.0),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    } * (STOPS.len() - 1) as f64;
    let i = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |p: f64, q: f64| (p + f * (q - p)).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

fn font_px(fig: &Figure, base: f64) -> u32 {
    (base * fig.size.1 as f64 / 650.0).round().max(8.0) as u32
}

struct Lines<'a> {
    fig: &'a Figure,
    series: &'a [Series],
    /// Extra dashed reference line `y = x`.
    diagonal: bool,
    /// Fixed ranges (calibration plots).
    fixed: Option<((f64, f64), (f64, f64))>,
}

impl Draw for Lines<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let fig = self.fig;
        let ((x0, x1), (y0, y1)) = self.fixed.unwrap_or_else(|| {
            let xs = range(self.series.iter().flat_map(|s| s.x.iter().copied()));
            let ys = range(self.series.iter().flat_map(|s| {
                let b = s.band.as_ref();
                s.y.iter().enumerate().flat_map(move |(i, &y)| {
                    let w = b.map_or(0.0, |b| b[i].abs());
                    [y - w, y + w]
                })
            }));
            if self.diagonal {
                let r = (xs.0.min(ys.0), xs.1.max(ys.1));
                (r, r)
            } else {
                (xs, ys)
            }
        });
        let mut chart = ChartBuilder::on(root)
            .caption(&fig.title, (FONT, font_px(fig, 26.0)))
            .margin(16)
            .x_label_area_size(font_px(fig, 52.0))
            .y_label_area_size(font_px(fig, 78.0))
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(err)?;
        // Whole-number x (iterations, counts): label only whole ticks, without decimals, so
        // that an axis of iterations reads 0, 1, 2 rather than 0.0, 0.5, 1.0.
        let whole_x = self
            .series
            .iter()
            .all(|s| s.x.iter().all(|x| x.fract() == 0.0));
        let whole = |x: &f64| {
            if (x - x.round()).abs() < 1e-9 {
                format!("{x:.0}")
            } else {
                String::new()
            }
        };
        let mut mesh = chart.configure_mesh();
        mesh.x_desc(&fig.x_label)
            .y_desc(&fig.y_label)
            .label_style((FONT, font_px(fig, 15.0)))
            .axis_desc_style((FONT, font_px(fig, 17.0)))
            .light_line_style(WHITE.mix(0.0));
        if whole_x {
            mesh.x_label_formatter(&whole);
        }
        mesh.draw().map_err(err)?;
        if self.diagonal {
            let lo = x0.max(y0);
            let hi = x1.min(y1);
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(lo, lo), (hi, hi)],
                    8,
                    6,
                    BLACK.mix(0.6).stroke_width(1),
                ))
                .map_err(err)?
                .label("y = x")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.6)));
        }
        let mut any_label = self.diagonal;
        for (i, s) in self.series.iter().enumerate() {
            let c = colour(i);
            if let Some(b) = &s.band {
                let mut up: Vec<(f64, f64)> = Vec::new();
                let mut down: Vec<(f64, f64)> = Vec::new();
                for ((&x, &y), &w) in s.x.iter().zip(&s.y).zip(b) {
                    if x.is_finite() && y.is_finite() && w.is_finite() {
                        up.push((x, y + w.abs()));
                        down.push((x, y - w.abs()));
                    }
                }
                down.reverse();
                up.extend(down);
                chart
                    .draw_series(std::iter::once(Polygon::new(up, c.mix(0.2).filled())))
                    .map_err(err)?;
            }
            let stroke = c.stroke_width(2);
            let radius = if s.x.len() > 3000 { 1 } else { 2 };
            let anno = match s.marker {
                Marker::Line => chart
                    .draw_series(LineSeries::new(s.finite_points(), stroke))
                    .map_err(err)?,
                Marker::Points => chart
                    .draw_series(
                        s.finite_points()
                            .map(|p| Circle::new(p, radius, c.mix(0.7).filled())),
                    )
                    .map_err(err)?,
                Marker::LineAndPoints => {
                    chart
                        .draw_series(LineSeries::new(s.finite_points(), stroke))
                        .map_err(err)?;
                    chart
                        .draw_series(
                            s.finite_points()
                                .map(|p| Circle::new(p, radius + 1, c.filled())),
                        )
                        .map_err(err)?
                }
            };
            if !s.label.is_empty() {
                any_label = true;
                anno.label(s.label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
                });
            }
        }
        if any_label {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.5))
                .label_font((FONT, font_px(fig, 15.0)))
                .draw()
                .map_err(err)?;
        }
        Ok(())
    }
}

fn check_nonempty(what: &str, series: &[Series]) -> Result<(), ReportError> {
    if series.is_empty() || series.iter().all(|s| s.finite_points().next().is_none()) {
        return Err(ReportError::BadInput {
            what: what.into(),
            message: "nothing to plot (no finite points)".into(),
        });
    }
    Ok(())
}

/// Line plot of several series, each optionally with a ±band.
pub fn line_plot(
    stem: &Path,
    fig: &Figure,
    series: &[Series],
    header: &Header,
) -> Result<Written, ReportError> {
    check_nonempty(&fig.title, series)?;
    let infos = series.iter().map(|s| info(&s.label, &s.x, &s.y)).collect();
    render(
        stem,
        "line",
        fig,
        infos,
        &Lines {
            fig,
            series,
            diagonal: false,
            fixed: None,
        },
        header,
    )
}

/// Scatter plot (every series drawn as dots).
pub fn scatter(
    stem: &Path,
    fig: &Figure,
    series: &[Series],
    header: &Header,
) -> Result<Written, ReportError> {
    let pts: Vec<Series> = series
        .iter()
        .map(|s| Series {
            marker: Marker::Points,
            ..s.clone()
        })
        .collect();
    check_nonempty(&fig.title, &pts)?;
    let infos = pts.iter().map(|s| info(&s.label, &s.x, &s.y)).collect();
    render(
        stem,
        "scatter",
        fig,
        infos,
        &Lines {
            fig,
            series: &pts,
            diagonal: false,
            fixed: None,
        },
        header,
    )
}

/// Predicted against measured values with the line `y = x`; `two_sigma`, when given, draws
/// each point's ±2σ as a band-free vertical bar.
#[track_caller]
pub fn predicted_vs_measured(
    stem: &Path,
    fig: &Figure,
    measured: &[f64],
    predicted: &[f64],
    two_sigma: Option<&[f64]>,
    header: &Header,
) -> Result<Written, ReportError> {
    assert_eq!(
        measured.len(),
        predicted.len(),
        "one prediction per measurement"
    );
    struct Pvm<'a> {
        lines: Lines<'a>,
        bars: Option<(&'a [f64], &'a [f64], &'a [f64])>,
    }
    impl Draw for Pvm<'_> {
        fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
            if let Some((x, y, s)) = self.bars {
                // Bars first, in a chart with the same ranges as the scatter drawn over them.
                let r = range(x.iter().chain(y.iter()).copied());
                let fig = self.lines.fig;
                let mut chart = ChartBuilder::on(root)
                    .caption(" ", (FONT, font_px(fig, 26.0)))
                    .margin(16)
                    .x_label_area_size(font_px(fig, 52.0))
                    .y_label_area_size(font_px(fig, 78.0))
                    .build_cartesian_2d(r.0..r.1, r.0..r.1)
                    .map_err(err)?;
                chart
                    .draw_series(
                        x.iter()
                            .zip(y)
                            .zip(s)
                            .filter(|((a, b), c)| a.is_finite() && b.is_finite() && c.is_finite())
                            .map(|((&a, &b), &c)| {
                                PathElement::new(
                                    vec![(a, b - c), (a, b + c)],
                                    colour(0).mix(0.15).stroke_width(1),
                                )
                            }),
                    )
                    .map_err(err)?;
            }
            self.lines.draw(root)
        }
    }
    let series = vec![Series::points(
        "prediction",
        measured.to_vec(),
        predicted.to_vec(),
    )];
    check_nonempty(&fig.title, &series)?;
    let infos = vec![info("prediction", measured, predicted)];
    let fixed = {
        let r = range(measured.iter().chain(predicted).copied());
        Some((r, r))
    };
    let d = Pvm {
        lines: Lines {
            fig,
            series: &series,
            diagonal: true,
            fixed,
        },
        bars: two_sigma.map(|s| (measured, predicted, s)),
    };
    render(stem, "predicted_vs_measured", fig, infos, &d, header)
}

/// Calibration curves: for each series, observed fraction inside the central interval
/// (`y`) against the nominal level (`x`), both in [0, 1], with the ideal line.
pub fn calibration(
    stem: &Path,
    fig: &Figure,
    curves: &[Series],
    header: &Header,
) -> Result<Written, ReportError> {
    check_nonempty(&fig.title, curves)?;
    let infos = curves.iter().map(|s| info(&s.label, &s.x, &s.y)).collect();
    let curves: Vec<Series> = curves
        .iter()
        .map(|s| Series {
            marker: Marker::LineAndPoints,
            ..s.clone()
        })
        .collect();
    let d = Lines {
        fig,
        series: &curves,
        diagonal: true,
        fixed: Some(((0.0, 1.0), (0.0, 1.0))),
    };
    render(stem, "calibration", fig, infos, &d, header)
}

/// Histogram of `values` in `bins` equal bins (non-finite values skipped).
pub fn histogram(
    stem: &Path,
    fig: &Figure,
    values: &[f64],
    bins: usize,
    header: &Header,
) -> Result<Written, ReportError> {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() || bins == 0 {
        return Err(ReportError::BadInput {
            what: fig.title.clone(),
            message: "no finite values or zero bins".into(),
        });
    }
    let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if hi > lo {
        (lo, hi)
    } else {
        (lo - 0.5, hi + 0.5)
    };
    let w = (hi - lo) / bins as f64;
    let mut counts = vec![0usize; bins];
    for v in &finite {
        counts[(((v - lo) / w) as usize).min(bins - 1)] += 1;
    }
    struct Hist<'a> {
        fig: &'a Figure,
        lo: f64,
        w: f64,
        counts: Vec<usize>,
    }
    impl Draw for Hist<'_> {
        fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
            let fig = self.fig;
            let top = *self.counts.iter().max().unwrap_or(&1) as f64 * 1.08;
            let hi = self.lo + self.w * self.counts.len() as f64;
            let mut chart = ChartBuilder::on(root)
                .caption(&fig.title, (FONT, font_px(fig, 26.0)))
                .margin(16)
                .x_label_area_size(font_px(fig, 52.0))
                .y_label_area_size(font_px(fig, 78.0))
                .build_cartesian_2d(self.lo..hi, 0.0..top.max(1.0))
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc(&fig.x_label)
                .y_desc(&fig.y_label)
                .label_style((FONT, font_px(fig, 15.0)))
                .axis_desc_style((FONT, font_px(fig, 17.0)))
                .draw()
                .map_err(err)?;
            chart
                .draw_series(self.counts.iter().enumerate().map(|(i, &c)| {
                    let x = self.lo + self.w * i as f64;
                    Rectangle::new(
                        [(x, 0.0), (x + self.w, c as f64)],
                        colour(0).mix(0.75).filled(),
                    )
                }))
                .map_err(err)?;
            Ok(())
        }
    }
    let infos = vec![SeriesInfo {
        label: "values".into(),
        points: finite.len(),
        skipped_non_finite: values.len() - finite.len(),
    }];
    render(
        stem,
        "histogram",
        fig,
        infos,
        &Hist { fig, lo, w, counts },
        header,
    )
}

/// Draws a vertical colour bar for `[vmin, vmax]` in `area`.
fn colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    fig: &Figure,
    vmin: f64,
    vmax: f64,
    label: &str,
) -> Result<(), String> {
    let mut chart = ChartBuilder::on(area)
        .margin_top(60)
        .margin_bottom(60)
        .margin_right(10)
        .y_label_area_size(font_px(fig, 70.0))
        .build_cartesian_2d(0.0..1.0, vmin..vmax)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .disable_x_axis()
        .disable_y_mesh()
        .y_desc(label)
        .label_style((FONT, font_px(fig, 14.0)))
        .axis_desc_style((FONT, font_px(fig, 15.0)))
        .draw()
        .map_err(err)?;
    let steps = 100;
    chart
        .draw_series((0..steps).map(|k| {
            let a = vmin + (vmax - vmin) * k as f64 / steps as f64;
            let b = vmin + (vmax - vmin) * (k + 1) as f64 / steps as f64;
            Rectangle::new(
                [(0.0, a), (1.0, b)],
                viridis((k as f64 + 0.5) / steps as f64).filled(),
            )
        }))
        .map_err(err)?;
    Ok(())
}

fn value_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        (0.0, 1.0)
    } else if hi - lo <= 1e-12 * (1.0 + lo.abs()) {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    }
}

fn normalise(v: f64, (lo, hi): (f64, f64)) -> f64 {
    ((v - lo) / (hi - lo)).clamp(0.0, 1.0)
}

/// Heat map of `values[row][col]` with `x_labels` (columns) and `y_labels` (rows), a colour
/// bar, and, when `cell_labels` is set, each cell's value printed in it.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn heat_map(
    stem: &Path,
    fig: &Figure,
    x_labels: &[String],
    y_labels: &[String],
    values: &[Vec<f64>],
    cell_labels: bool,
    colour_label: &str,
    header: &Header,
) -> Result<Written, ReportError> {
    assert_eq!(values.len(), y_labels.len(), "one row per y label");
    assert!(
        values.iter().all(|r| r.len() == x_labels.len()),
        "one column per x label"
    );
    if values.is_empty() || x_labels.is_empty() {
        return Err(ReportError::BadInput {
            what: fig.title.clone(),
            message: "empty heat map".into(),
        });
    }
    struct Heat<'a> {
        fig: &'a Figure,
        xl: &'a [String],
        yl: &'a [String],
        v: &'a [Vec<f64>],
        labels: bool,
        colour_label: &'a str,
    }
    impl Draw for Heat<'_> {
        fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
            let fig = self.fig;
            let (w, _) = root.dim_in_pixel();
            let (main, bar) = root.split_horizontally(w.saturating_sub(font_px(fig, 130.0)));
            let vr = value_range(self.v.iter().flatten().copied());
            let (nx, ny) = (self.xl.len(), self.yl.len());
            let mut chart = ChartBuilder::on(&main)
                .caption(&fig.title, (FONT, font_px(fig, 26.0)))
                .margin(16)
                .x_label_area_size(font_px(fig, 52.0))
                .y_label_area_size(font_px(fig, 110.0))
                .build_cartesian_2d(0.0..nx as f64, 0.0..ny as f64)
                .map_err(err)?;
            let xl = self.xl;
            let yl = self.yl;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc(&fig.x_label)
                .y_desc(&fig.y_label)
                .x_labels(nx.min(40))
                .y_labels(ny.min(40))
                .x_label_formatter(&|x| {
                    let i = (x - 0.5).round();
                    if (x - 0.5 - i).abs() < 1e-6 && i >= 0.0 {
                        xl.get(i as usize).cloned().unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .y_label_formatter(&|y| {
                    let i = (y - 0.5).round();
                    if (y - 0.5 - i).abs() < 1e-6 && i >= 0.0 {
                        yl.get(i as usize).cloned().unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .label_style((FONT, font_px(fig, 14.0)))
                .axis_desc_style((FONT, font_px(fig, 17.0)))
                .draw()
                .map_err(err)?;
            for (r, row) in self.v.iter().enumerate() {
                for (c, &v) in row.iter().enumerate() {
                    let style = if v.is_finite() {
                        viridis(normalise(v, vr)).filled()
                    } else {
                        RGBColor(220, 220, 220).filled()
                    };
                    let (x, y) = (c as f64, r as f64);
                    chart
                        .draw_series(std::iter::once(Rectangle::new(
                            [(x, y), (x + 1.0, y + 1.0)],
                            style,
                        )))
                        .map_err(err)?;
                    if self.labels {
                        let text = super::table::format_sig(v, 3);
                        let dark = v.is_finite() && normalise(v, vr) > 0.6;
                        let colour = if dark { BLACK } else { WHITE };
                        let style = TextStyle::from((FONT, font_px(fig, 13.0)).into_font())
                            .color(&colour)
                            .pos(plotters::style::text_anchor::Pos::new(
                                plotters::style::text_anchor::HPos::Center,
                                plotters::style::text_anchor::VPos::Center,
                            ));
                        chart
                            .draw_series(std::iter::once(Text::new(
                                text,
                                (x + 0.5, y + 0.5),
                                style,
                            )))
                            .map_err(err)?;
                    }
                }
            }
            colour_bar(&bar, fig, vr.0, vr.1, self.colour_label)
        }
    }
    let infos = vec![SeriesInfo {
        label: colour_label.into(),
        points: values.iter().flatten().filter(|v| v.is_finite()).count(),
        skipped_non_finite: values.iter().flatten().filter(|v| !v.is_finite()).count(),
    }];
    let d = Heat {
        fig,
        xl: x_labels,
        yl: y_labels,
        v: values,
        labels: cell_labels,
        colour_label,
    };
    render(stem, "heat_map", fig, infos, &d, header)
}

/// Track map: the path `(x, y)` (m) drawn in equal scale, each segment coloured by `value`,
/// with a colour bar labelled `value_label`.
#[track_caller]
pub fn track_map(
    stem: &Path,
    fig: &Figure,
    x: &[f64],
    y: &[f64],
    value: &[f64],
    value_label: &str,
    header: &Header,
) -> Result<Written, ReportError> {
    assert!(
        x.len() == y.len() && y.len() == value.len(),
        "x, y and value of equal length"
    );
    if x.len() < 2 {
        return Err(ReportError::BadInput {
            what: fig.title.clone(),
            message: "a track map needs at least 2 points".into(),
        });
    }
    struct Map<'a> {
        fig: &'a Figure,
        x: &'a [f64],
        y: &'a [f64],
        v: &'a [f64],
        label: &'a str,
    }
    impl Draw for Map<'_> {
        fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
            let fig = self.fig;
            let (w, h) = root.dim_in_pixel();
            let bar_w = font_px(fig, 130.0);
            let (main, bar) = root.split_horizontally(w.saturating_sub(bar_w));
            let vr = value_range(self.v.iter().copied());
            let (mut xr, mut yr) = (range(self.x.iter().copied()), range(self.y.iter().copied()));
            // Equal scale: widen the shorter span to the plot area's aspect ratio.
            let aspect =
                (w.saturating_sub(bar_w + 100)) as f64 / (h.saturating_sub(120)).max(1) as f64;
            let (sx, sy) = (xr.1 - xr.0, yr.1 - yr.0);
            if sx / sy < aspect {
                let c = 0.5 * (xr.0 + xr.1);
                xr = (c - 0.5 * sy * aspect, c + 0.5 * sy * aspect);
            } else {
                let c = 0.5 * (yr.0 + yr.1);
                yr = (c - 0.5 * sx / aspect, c + 0.5 * sx / aspect);
            }
            let mut chart = ChartBuilder::on(&main)
                .caption(&fig.title, (FONT, font_px(fig, 26.0)))
                .margin(16)
                .x_label_area_size(font_px(fig, 52.0))
                .y_label_area_size(font_px(fig, 78.0))
                .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc(&fig.x_label)
                .y_desc(&fig.y_label)
                .label_style((FONT, font_px(fig, 15.0)))
                .axis_desc_style((FONT, font_px(fig, 17.0)))
                .light_line_style(WHITE.mix(0.0))
                .draw()
                .map_err(err)?;
            let segs = (1..self.x.len()).filter_map(|i| {
                let (a, b) = ((self.x[i - 1], self.y[i - 1]), (self.x[i], self.y[i]));
                let v = 0.5 * (self.v[i - 1] + self.v[i]);
                (a.0.is_finite() && a.1.is_finite() && b.0.is_finite() && b.1.is_finite()).then(
                    || {
                        let c = if v.is_finite() {
                            viridis(normalise(v, vr))
                        } else {
                            RGBColor(180, 180, 180)
                        };
                        PathElement::new(vec![a, b], c.stroke_width(4))
                    },
                )
            });
            chart.draw_series(segs).map_err(err)?;
            colour_bar(&bar, fig, vr.0, vr.1, self.label)
        }
    }
    let infos = vec![info(value_label, x, y)];
    render(
        stem,
        "track_map",
        fig,
        infos,
        &Map {
            fig,
            x,
            y,
            v: value,
            label: value_label,
        },
        header,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(w: &Written) {
        let png = std::fs::read(&w.png).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        let svg = std::fs::read_to_string(&w.svg).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        let side: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&w.json).unwrap()).unwrap();
        assert_eq!(side["header"]["schema"], "pitwall.report.figure");
        // No temporary files left behind.
        let dir = w.png.parent().unwrap();
        assert!(std::fs::read_dir(dir).unwrap().all(|e| {
            !e.unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with(".pitwall-")
        }));
    }

    #[test]
    fn every_figure_kind_writes_png_svg_and_sidecar() {
        let dir = tempfile::tempdir().unwrap();
        let h = Header::new("pitwall.report.figure", 1);
        let x: Vec<f64> = (0..50).map(|i| i as f64 * 0.1).collect();
        let y: Vec<f64> = x.iter().map(|v| v.sin()).collect();
        let fig = Figure::new("Residual along the lap", "s (m)", "dvy (m/s²)").with_size(500, 320);
        let band = Series::line("GP mean", x.clone(), y.clone()).with_band(vec![0.2; 50]);
        let mut ys = y.clone();
        ys[3] = f64::NAN;
        let w = line_plot(
            &dir.path().join("line"),
            &fig,
            &[band, Series::points("measured", x.clone(), ys)],
            &h,
        )
        .unwrap();
        check(&w);
        let side: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&w.json).unwrap()).unwrap();
        assert_eq!(side["series"][1]["skipped_non_finite"], 1);
        assert_eq!(side["kind"], "line");
        check(
            &scatter(
                &dir.path().join("scatter"),
                &fig,
                &[Series::line("a", x.clone(), y.clone())],
                &h,
            )
            .unwrap(),
        );
        check(
            &predicted_vs_measured(&dir.path().join("pvm"), &fig, &y, &x, Some(&[0.1; 50]), &h)
                .unwrap(),
        );
        check(&histogram(&dir.path().join("hist"), &fig, &y, 12, &h).unwrap());
        let levels = vec![0.1, 0.5, 0.9];
        check(
            &calibration(
                &dir.path().join("cal"),
                &fig,
                &[Series::line("y1", levels.clone(), vec![0.12, 0.48, 0.91])],
                &h,
            )
            .unwrap(),
        );
        let labels = |n: usize| (0..n).map(|i| format!("c{i}")).collect::<Vec<_>>();
        let v = vec![vec![0.1, 0.5, f64::NAN], vec![1.0, -2.0, 3.0]];
        check(
            &heat_map(
                &dir.path().join("heat"),
                &fig,
                &labels(3),
                &labels(2),
                &v,
                true,
                "value",
                &h,
            )
            .unwrap(),
        );
        let t: Vec<f64> = (0..100).map(|i| i as f64 * 0.0628).collect();
        let (tx, ty): (Vec<f64>, Vec<f64>) =
            t.iter().map(|a| (100.0 * a.cos(), 50.0 * a.sin())).unzip();
        check(
            &track_map(
                &dir.path().join("track"),
                &fig,
                &tx,
                &ty,
                &t,
                "speed (m/s)",
                &h,
            )
            .unwrap(),
        );
        let e = line_plot(
            &dir.path().join("empty"),
            &fig,
            &[Series::line("a", vec![f64::NAN], vec![1.0])],
            &h,
        )
        .unwrap_err();
        assert!(matches!(e, ReportError::BadInput { .. }), "{e}");
    }

    #[test]
    fn text_renders_with_the_embedded_font() {
        // A title must put dark pixels into the top band of an otherwise white figure; with
        // no usable font plotters would fail or draw nothing.
        let dir = tempfile::tempdir().unwrap();
        let fig = Figure::new("TITLE TEXT", "x", "y").with_size(400, 300);
        let w = line_plot(
            &dir.path().join("t"),
            &fig,
            &[Series::line("", vec![0.0, 1.0], vec![0.0, 1.0])],
            &Header::new("pitwall.report.figure", 1),
        )
        .unwrap();
        let svg = std::fs::read_to_string(&w.svg).unwrap();
        assert!(svg.contains("TITLE TEXT"));
        assert!(std::fs::metadata(&w.png).unwrap().len() > 1000);
    }

    #[test]
    fn whole_number_x_gets_whole_number_labels() {
        let dir = tempfile::tempdir().unwrap();
        let h = Header::new("pitwall.report.figure", 1);
        let fig = Figure::new("t", "iteration", "y").with_size(600, 400);
        // The SVG's text elements (the y values, 1000-1300, cannot be confused with x's).
        let labels = |x: Vec<f64>, stem: &str| -> Vec<String> {
            let y = x.iter().map(|v| 1000.0 + 100.0 * v).collect();
            let w =
                line_plot(&dir.path().join(stem), &fig, &[Series::line("a", x, y)], &h).unwrap();
            let svg = std::fs::read_to_string(&w.svg).unwrap();
            svg.split("</text>")
                .filter_map(|p| p.rsplit('>').next())
                .map(|t| t.trim().to_string())
                .collect()
        };
        let has = |l: &[String], t: &str| l.iter().any(|s| s == t);
        // Iterations 0..3: only whole ticks are labelled, without decimals (plotters' own
        // labels read "0.0", "1.0", ...: the Fig. 4 axes before this formatter).
        let l = labels(vec![0.0, 1.0, 2.0, 3.0], "whole");
        assert!(has(&l, "1") && has(&l, "2") && has(&l, "3"), "{l:?}");
        assert!(
            !has(&l, "1.0") && !has(&l, "0.5") && !has(&l, "2.5"),
            "{l:?}"
        );
        // Fractional x keeps plotters' own labels.
        let l = labels(vec![0.0, 0.5, 1.5, 3.0], "frac");
        assert!(has(&l, "0.5") || has(&l, "1.5"), "{l:?}");
    }
}
