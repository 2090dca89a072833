//! PNG figures for mbfc: the paper's Fig. 6 (force against time, one panel per controller)
//! and Fig. 7 (end-effector paths), servo latency histograms and supervisor state timelines.
//!
//! Everything renders with an embedded font and the pure-Rust bitmap backend, so figures come
//! out identical on a CI machine without fontconfig or system fonts. Bad input is reported as
//! [`PlotError`], never a panic: experiments must not crash at the very end because a log
//! contained a NaN.

#![deny(missing_docs)]

use std::fmt;
use std::path::{Path, PathBuf};

mod common;
mod histogram;
mod time;
mod timeline;
mod xy;

/// An sRGB colour.
pub type Rgb = (u8, u8, u8);

/// A straight line segment from one x–y point to another (obstacles in [`xy_paths`]).
pub type Segment = ((f64, f64), (f64, f64));

/// Colours that stay distinguishable in print and for common colour-vision deficiencies:
/// blue and red first, for the paper's desired force Fd and measured force Fe.
pub const PALETTE: [Rgb; 8] = [
    (31, 119, 180),  // blue
    (214, 39, 40),   // red
    (44, 160, 44),   // green
    (255, 127, 14),  // orange
    (148, 103, 189), // purple
    (140, 86, 75),   // brown
    (23, 190, 207),  // cyan
    (60, 60, 60),    // dark grey
];

/// How a series' line is stroked; dashed separates references from measurements in greyscale print.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LineStyle {
    #[default]
    /// A continuous line.
    Solid,
    /// A dashed line.
    Dashed,
}

/// One named polyline. Non-finite points are skipped when drawing.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// The legend's label.
    pub label: String,
    /// The (x, y) points, in drawing order.
    pub points: Vec<(f64, f64)>,
    /// The line's colour.
    pub color: Rgb,
    /// Solid or dashed.
    pub style: LineStyle,
}

impl Series {
    /// A solid series.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>, color: Rgb) -> Self {
        Series {
            label: label.into(),
            points,
            color,
            style: LineStyle::Solid,
        }
    }

    /// The same series, dashed.
    pub fn dashed(mut self) -> Self {
        self.style = LineStyle::Dashed;
        self
    }
}

/// One sub-plot of [`time_panels`].
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    /// The panel's title.
    pub title: String,
    /// The x axis's label.
    pub x_label: String,
    /// The y axis's label.
    pub y_label: String,
    /// The lines drawn in it.
    pub series: Vec<Series>,
}

impl Panel {
    /// A panel of these series.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
        series: Vec<Series>,
    ) -> Self {
        Panel {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series,
        }
    }
}

/// One histogram bucket: the count of values at or below `upper` and above the previous
/// bucket's `upper`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bucket {
    /// The bucket's upper bound (inclusive).
    pub upper: f64,
    /// Values in the bucket.
    pub count: u64,
}

/// Why a figure was not written. Every message names the output file.
#[derive(Debug)]
pub enum PlotError {
    /// The PNG could not be written (missing directory, permissions, not a `.png` name).
    Io {
        /// The output file.
        path: PathBuf,
        /// The system's error.
        message: String,
    },
    /// Drawing failed or the request cannot be drawn (size out of range, bad state index).
    Draw(String),
    /// Nothing to draw: no panels, no series, or only non-finite points.
    Empty(String),
}

impl fmt::Display for PlotError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PlotError::Io { path, message } => {
                write!(f, "cannot write {}: {message}", path.display())
            }
            PlotError::Draw(m) => write!(f, "cannot draw {m}"),
            PlotError::Empty(m) => write!(f, "nothing to plot in {m}"),
        }
    }
}

impl std::error::Error for PlotError {}

/// Height of the image [`time_panels`] writes: a title band, `n_panels` × `panel_height`,
/// and one band for the shared time-axis title under the bottom panel.
pub fn time_panels_height(width: u32, n_panels: usize, panel_height: u32) -> u32 {
    time::figure_height(common::Theme::new(width), n_panels, panel_height)
}

/// Fig. 6 layout: stacked panels over one shared time range, one per controller, so the
/// controllers' force responses line up vertically for comparison. The bottom panel's
/// `x_label` titles the shared time axis. The image is `width` × [`time_panels_height`].
pub fn time_panels(
    path: &Path,
    title: &str,
    panels: &[Panel],
    width: u32,
    panel_height: u32,
) -> Result<(), PlotError> {
    let canvas = time::render(&ctx(path), title, panels, width, panel_height)?;
    common::write_png(path, &canvas)
}

/// Fig. 7 layout: end-effector paths in the x–y plane at equal aspect ratio, so a circle
/// stays a circle and distances to the `obstacles` (line segments, e.g. the wall) read true.
/// Each path's first point gets a start marker.
#[allow(clippy::too_many_arguments)]
pub fn xy_paths(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    obstacles: &[Segment],
    width: u32,
    height: u32,
) -> Result<(), PlotError> {
    let labels = xy::Labels {
        title,
        x: x_label,
        y: y_label,
    };
    let canvas = xy::render(&ctx(path), labels, series, obstacles, width, height)?;
    common::write_png(path, &canvas)
}

/// Latency histogram with a logarithmic count axis, so single outliers in the tail stay
/// visible next to buckets holding millions, and a logarithmic value axis when the values
/// span more than two decades. `markers` (e.g. `("p99", 80.0)`) become labelled vertical
/// lines; `unit` names the value unit (e.g. "µs"). Empty buckets are not drawn.
pub fn latency_histogram(
    path: &Path,
    title: &str,
    unit: &str,
    buckets: &[Bucket],
    markers: &[(String, f64)],
    width: u32,
    height: u32,
) -> Result<(), PlotError> {
    let canvas = histogram::render(&ctx(path), title, unit, buckets, markers, width, height)?;
    common::write_png(path, &canvas)
}

/// Step plot of a discrete state (e.g. the supervisor's Init/Standby/Enabled/Fault/SafeStop)
/// over time. `changes` are `(time, index into names)`; each state holds until the next change
/// or `t_end`. States are drawn as labelled rows, `names[0]` at the top.
pub fn state_timeline(
    path: &Path,
    title: &str,
    changes: &[(f64, usize)],
    t_end: f64,
    names: &[&str],
    width: u32,
    height: u32,
) -> Result<(), PlotError> {
    let canvas = timeline::render(&ctx(path), title, changes, t_end, names, width, height)?;
    common::write_png(path, &canvas)
}

fn ctx(path: &Path) -> String {
    path.display().to_string()
}

#[cfg(test)]
mod tests;
