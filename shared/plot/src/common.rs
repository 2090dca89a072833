//! Plumbing shared by all figure kinds: font, canvas, PNG output, ranges, ticks, decimation.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

use plotters::coord::Shift;
use plotters::coord::ranged1d::Ranged;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::{PlotError, Rgb};

/// Embedded so text renders on machines without system fonts (the CI box has none).
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Family name the embedded font is registered under; every text style uses it.
pub(crate) const FAMILY: &str = "sans-serif";

/// Largest accepted image, in pixels: far above any figure, far below the point where the
/// RGB buffer or plotters' `u32` size arithmetic would overflow.
const MAX_PIXELS: u64 = 64 * 1024 * 1024;
const MAX_SIDE: u32 = 16_384;

pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Registers the embedded font once per process; plotters' `ab_glyph` backend draws no text
/// (it errors) until a font is registered.
pub(crate) fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(PlotError::Draw("embedded font could not be parsed".into()))
    }
}

/// Failure inside a drawing closure; gets the file name attached by [`render`].
pub(crate) struct DrawFail(pub(crate) String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for DrawFail {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        DrawFail(e.to_string())
    }
}

/// A rendered RGB image, kept in memory so that a failed drawing never leaves a file behind
/// and tests can inspect pixels.
pub(crate) struct Canvas {
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) rgb: Vec<u8>,
}

impl Canvas {
    #[cfg(test)]
    pub(crate) fn pixel(&self, x: u32, y: u32) -> Rgb {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        (self.rgb[i], self.rgb[i + 1], self.rgb[i + 2])
    }
}

pub(crate) fn check_size(
    ctx: &str,
    width: u32,
    height: u32,
    min: (u32, u32),
) -> Result<(), PlotError> {
    let pixels = u64::from(width) * u64::from(height);
    if width < min.0 || height < min.1 {
        return Err(PlotError::Draw(format!(
            "{ctx}: image size {width}x{height} is too small (at least {}x{} needed)",
            min.0, min.1
        )));
    }
    if width > MAX_SIDE || height > MAX_SIDE || pixels > MAX_PIXELS {
        return Err(PlotError::Draw(format!(
            "{ctx}: image size {width}x{height} is too large"
        )));
    }
    Ok(())
}

/// Draws onto a white in-memory canvas. `ctx` (the output path) names the figure in errors.
pub(crate) fn render(
    ctx: &str,
    width: u32,
    height: u32,
    draw: impl FnOnce(&Area) -> Result<(), DrawFail>,
) -> Result<Canvas, PlotError> {
    check_size(ctx, width, height, (1, 1))?;
    ensure_font()?;
    let mut rgb = vec![255u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        draw(&root).map_err(|e| PlotError::Draw(format!("{ctx}: {}", e.0)))?;
        root.present()
            .map_err(|e| PlotError::Draw(format!("{ctx}: {e}")))?;
    }
    Ok(Canvas { width, height, rgb })
}

/// Writes the canvas as PNG via a temporary sibling file and a rename, so a reader never sees
/// a half-written figure and a failed write leaves any previous figure intact.
pub(crate) fn write_png(path: &Path, canvas: &Canvas) -> Result<(), PlotError> {
    let io = |message: String| PlotError::Io {
        path: path.to_path_buf(),
        message,
    };
    let is_png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        return Err(io(
            "only .png output is supported (the file name must end in .png)".into(),
        ));
    }
    let tmp = temp_sibling(path);
    let written = (|| {
        let mut backend = BitMapBackend::new(&tmp, (canvas.width, canvas.height));
        backend
            .blit_bitmap((0, 0), (canvas.width, canvas.height), &canvas.rgb)
            .map_err(|e| e.to_string())?;
        backend.present().map_err(|e| e.to_string())
    })();
    let result = written.and_then(|()| std::fs::rename(&tmp, path).map_err(|e| e.to_string()));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

fn temp_sibling(path: &Path) -> PathBuf {
    static SEQ: AtomicU64 = AtomicU64::new(0);
    let seq = SEQ.fetch_add(1, Ordering::Relaxed);
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    // The `.png` suffix matters: the encoder picks the format from the extension.
    let name = format!(".{stem}.{}.{seq}.tmp.png", std::process::id());
    path.with_file_name(name)
}

/// Sizes scale with the image width so a 2400 px figure does not get 13 px labels.
#[derive(Clone, Copy)]
pub(crate) struct Theme {
    pub(crate) s: f64,
}

impl Theme {
    pub(crate) fn new(width: u32) -> Self {
        Theme {
            s: (f64::from(width) / 1000.0).clamp(0.75, 2.5),
        }
    }

    pub(crate) fn px(&self, base: f64) -> u32 {
        (base * self.s).round().max(1.0) as u32
    }

    pub(crate) fn font(&self, base: f64) -> TextStyle<'static> {
        (FAMILY, base * self.s).into_font().color(&BLACK)
    }

    pub(crate) fn title(&self) -> TextStyle<'static> {
        self.font(21.0)
    }
    pub(crate) fn caption(&self) -> TextStyle<'static> {
        self.font(16.5)
    }
    pub(crate) fn desc(&self) -> TextStyle<'static> {
        self.font(15.5)
    }
    pub(crate) fn tick(&self) -> TextStyle<'static> {
        self.font(14.0)
    }
    pub(crate) fn legend(&self) -> TextStyle<'static> {
        self.font(14.0)
    }

    pub(crate) fn line(&self, base: f64) -> u32 {
        self.px(base)
    }

    /// Tick mark length; plotters places tick labels twice this far from the axis.
    pub(crate) fn tick_len(&self) -> u32 {
        self.px(5.0)
    }

    /// Room for the tick labels below the x axis.
    pub(crate) fn x_tick_area(&self) -> u32 {
        2 * self.tick_len() + self.px(14.0 * 1.25) + 2
    }
    /// Blank strip under the x axis title, so descenders are not cut at the image edge.
    pub(crate) fn bottom_margin(&self) -> u32 {
        self.px(8.0)
    }

    /// Extra room below the tick labels for the x axis title.
    pub(crate) fn x_desc_area(&self) -> u32 {
        self.px(15.5 * 1.3 + 4.0)
    }

    /// Width of the y label area: tick labels right-aligned against the axis, the rotated
    /// axis title at the far left.
    pub(crate) fn y_label_area(&self, max_tick_width: u32, with_desc: bool) -> u32 {
        let desc = if with_desc {
            self.px(15.5 * 1.3) + 4
        } else {
            0
        };
        max_tick_width + 2 * self.tick_len() + self.px(6.0) + desc
    }
}

/// Light grey grid so data dominates, as in a printed figure.
/// The mesh every figure draws: the theme's tick and axis fonts and tick
/// marks, the grid's two greys, a thin black axis. Each figure sets its own
/// label counts, formatters and light lines.
pub(crate) fn house_mesh<X: Ranged, Y: Ranged, DB: DrawingBackend>(
    mesh: &mut plotters::chart::MeshStyle<'_, '_, X, Y, DB>,
    t: Theme,
) {
    mesh.label_style(t.tick())
        .axis_desc_style(t.desc())
        .bold_line_style(GRID_BOLD)
        .light_line_style(GRID_LIGHT)
        .set_all_tick_mark_size(t.tick_len())
        .axis_style(BLACK.stroke_width(1));
}

pub(crate) const GRID_BOLD: RGBColor = RGBColor(218, 218, 218);
pub(crate) const GRID_LIGHT: RGBColor = RGBColor(240, 240, 240);

pub(crate) fn color(c: Rgb) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

/// Min/max over the finite values; `None` when there are none.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Span {
    pub(crate) lo: f64,
    pub(crate) hi: f64,
}

impl Span {
    pub(crate) fn of(values: impl IntoIterator<Item = f64>) -> Option<Span> {
        let mut span: Option<Span> = None;
        for v in values.into_iter().filter(|v| v.is_finite()) {
            span = Some(match span {
                None => Span { lo: v, hi: v },
                Some(s) => Span {
                    lo: s.lo.min(v),
                    hi: s.hi.max(v),
                },
            });
        }
        span
    }

    pub(crate) fn union(a: Option<Span>, b: Option<Span>) -> Option<Span> {
        match (a, b) {
            (Some(a), Some(b)) => Some(Span {
                lo: a.lo.min(b.lo),
                hi: a.hi.max(b.hi),
            }),
            (a, None) => a,
            (None, b) => b,
        }
    }

    pub(crate) fn width(&self) -> f64 {
        self.hi - self.lo
    }

    /// Gives a degenerate (constant) span some width so plotters gets a usable axis.
    pub(crate) fn non_degenerate(self) -> Span {
        let mid = self.lo / 2.0 + self.hi / 2.0;
        if self.width() > mid.abs() * 1e-9 && self.width() > f64::MIN_POSITIVE {
            return self;
        }
        let pad = if mid == 0.0 { 1.0 } else { mid.abs() * 0.1 };
        Span {
            lo: mid - pad,
            hi: mid + pad,
        }
    }

    /// Widens by `frac` of the width on both sides so lines do not sit on the frame.
    pub(crate) fn padded(self, frac: f64) -> Span {
        let s = self.non_degenerate();
        let pad = s.width() * frac;
        Span {
            lo: s.lo - pad,
            hi: s.hi + pad,
        }
    }

    /// Plotters' tick computation misbehaves (loops or panics) on infinite widths.
    pub(crate) fn check(self, ctx: &str, what: &str) -> Result<Span, PlotError> {
        if self.lo.is_finite() && self.hi.is_finite() && self.width().is_finite() {
            Ok(self)
        } else {
            Err(PlotError::Draw(format!(
                "{ctx}: {what} range is too large to draw"
            )))
        }
    }
}

/// Spans of the finite points only: a NaN in either coordinate drops the point.
pub(crate) fn finite_points(points: &[(f64, f64)]) -> impl Iterator<Item = (f64, f64)> + '_ {
    points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
}

pub(crate) fn point_spans(points: &[(f64, f64)]) -> (Option<Span>, Option<Span>) {
    let mut xs: Option<Span> = None;
    let mut ys: Option<Span> = None;
    for (x, y) in finite_points(points) {
        xs = Span::union(xs, Some(Span { lo: x, hi: x }));
        ys = Span::union(ys, Some(Span { lo: y, hi: y }));
    }
    (xs, ys)
}

/// Reduces a polyline to at most four points per run of consecutive points in one pixel
/// column (first, min, max, last, in original order). Drawing 600 000 points costs seconds;
/// this keeps spikes (min/max) and the line's continuity, so the picture is unchanged.
pub(crate) fn decimate(points: &[(f64, f64)], x: Span, columns: u32) -> Vec<(f64, f64)> {
    let columns = columns.max(1);
    let finite: Vec<(f64, f64)> = finite_points(points).collect();
    if finite.len() <= 4 * columns as usize || x.width() <= 0.0 {
        return finite;
    }
    let scale = f64::from(columns) / x.width();
    let column = |px: f64| {
        ((px - x.lo) * scale)
            .floor()
            .clamp(-1.0, f64::from(columns)) as i64
    };

    let mut out = Vec::with_capacity(4 * columns as usize + 8);
    let mut run_start = 0;
    while run_start < finite.len() {
        let col = column(finite[run_start].0);
        let mut end = run_start + 1;
        let (mut imin, mut imax) = (run_start, run_start);
        while end < finite.len() && column(finite[end].0) == col {
            if finite[end].1 < finite[imin].1 {
                imin = end;
            }
            if finite[end].1 > finite[imax].1 {
                imax = end;
            }
            end += 1;
        }
        let mut keep = [run_start, imin, imax, end - 1];
        keep.sort_unstable();
        let mut last = usize::MAX;
        for i in keep {
            if i != last {
                out.push(finite[i]);
                last = i;
            }
        }
        run_start = end;
    }
    out
}

/// Tick positions exactly as plotters' mesh will choose them for `n` labels.
pub(crate) fn linear_ticks(span: Span, n: usize) -> Vec<f64> {
    RangedCoordf64::from(span.lo..span.hi).key_points(n)
}

/// Formats a tick with just enough decimals for the tick step, so labels read "0.25" and
/// not "0.25000000000000006", and a zero never shows as "-0".
pub(crate) fn fmt_tick(v: f64, step: f64) -> String {
    let step = step.abs();
    let v = if v.abs() < step * 1e-6 { 0.0 } else { v };
    if step >= 1e6 || (step > 0.0 && step < 1e-5) {
        // Mantissa decimals down to the step's leading digit: 2.5e-6 with step 5e-7 needs one.
        let digits = if v == 0.0 {
            0
        } else {
            (v.abs().log10().floor() - step.log10().floor()).clamp(0.0, 6.0) as usize
        };
        return format!("{v:.digits$e}");
    }
    let decimals = if step > 0.0 {
        (-step.log10() - 1e-9).ceil().clamp(0.0, 8.0) as usize
    } else {
        3
    };
    format!("{:.*}", decimals, v + 0.0)
}

pub(crate) fn tick_step(ticks: &[f64]) -> f64 {
    match ticks {
        [a, b, ..] => b - a,
        [a] => a.abs().max(1.0),
        [] => 1.0,
    }
}

/// Up to three significant digits without trailing zeros: log-axis ticks and marker values.
pub(crate) fn fmt_sig(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if !(1e-3..1e6).contains(&a) {
        let s = format!("{v:.2e}");
        // "1.00e5" -> "1e5"
        return match s.split_once('e') {
            Some((m, e)) => format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.')),
            None => s,
        };
    }
    let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Decades as 10ⁿ, the way log axes are labelled in print; other values as [`fmt_sig`].
pub(crate) fn fmt_pow10(v: f64) -> String {
    if v > 0.0 && v.is_finite() {
        let e = v.log10().round();
        if (v / 10f64.powf(e) - 1.0).abs() < 1e-9 {
            const SUP: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
            let mut out = String::from("10");
            if e < 0.0 {
                out.push('⁻');
            }
            let digits = (e.abs() as u32).to_string();
            out.extend(digits.bytes().map(|d| SUP[usize::from(d - b'0')]));
            return out;
        }
    }
    fmt_sig(v)
}

/// Picks the legend corner covering the fewest data points, so the legend hides as little
/// of the curves as possible. `points` are in data coordinates, `box_frac` is the legend
/// size as a fraction of the plotting area.
pub(crate) fn legend_corner<'p>(
    points: impl Iterator<Item = &'p (f64, f64)>,
    x: Span,
    y: Span,
    box_frac: (f64, f64),
) -> SeriesLabelPosition {
    let mut counts = [0usize; 4];
    let (bw, bh) = box_frac;
    for &(px, py) in points {
        let fx = (px - x.lo) / x.width();
        let fy = (py - y.lo) / y.width();
        let right = fx >= 1.0 - bw;
        let left = fx <= bw;
        let top = fy >= 1.0 - bh;
        let bottom = fy <= bh;
        counts[0] += usize::from(right && top);
        counts[1] += usize::from(left && top);
        counts[2] += usize::from(right && bottom);
        counts[3] += usize::from(left && bottom);
    }
    let best = (0..4).min_by_key(|&i| counts[i]).unwrap_or(0);
    // In order of preference: ties go to the first.
    match best {
        0 => SeriesLabelPosition::UpperRight,
        1 => SeriesLabelPosition::UpperLeft,
        2 => SeriesLabelPosition::LowerRight,
        _ => SeriesLabelPosition::LowerLeft,
    }
}

/// Legend box size in pixels as plotters lays it out (30 px sample, 10 px margins, 1.25 line height).
pub(crate) fn legend_size(area: &Area, labels: &[&str], font: &TextStyle) -> (u32, u32) {
    let mut w = 0;
    let mut h = 0;
    for l in labels {
        let (lw, lh) = area.estimate_text_size(l, font).unwrap_or((0, 0));
        w = w.max(lw);
        h = h.max(lh);
    }
    let line = (f64::from(h).max(font.font.get_size()) * 1.25).ceil() as u32;
    (w + 30 + 20 + 5, line * labels.len() as u32 + 20 + 5)
}

/// Draws one line of text centred in `area` (figure titles, panel captions).
pub(crate) fn centred_text(area: &Area, text: &str, font: &TextStyle) -> Result<(), DrawFail> {
    if text.is_empty() {
        return Ok(());
    }
    let (w, h) = area.dim_in_pixel();
    let style = font.pos(plotters::style::text_anchor::Pos::new(
        plotters::style::text_anchor::HPos::Center,
        plotters::style::text_anchor::VPos::Center,
    ));
    area.draw_text(text, &style, (w as i32 / 2, h as i32 / 2))?;
    Ok(())
}

/// Max pixel width of the formatted tick labels, to size the label area before building.
pub(crate) fn max_label_width(
    area: &Area,
    labels: impl Iterator<Item = String>,
    font: &TextStyle,
) -> u32 {
    labels
        .map(|l| {
            area.estimate_text_size(&l, font)
                .map(|(w, _)| w)
                .unwrap_or(0)
        })
        .max()
        .unwrap_or(0)
}

/// Strokes a polyline given in backend pixels, segment by segment, on `root` (the whole
/// image). Plotters fills a wide path as one polygon with miter joins, which on noisy or
/// spiky data throws long spurious spikes and leaves holes where the outline crosses itself;
/// separate segments have neither problem.
pub(crate) fn stroke(
    root: &Area,
    points: impl IntoIterator<Item = (i32, i32)>,
    style: ShapeStyle,
    dash: Option<(u32, u32)>,
) -> Result<(), DrawFail> {
    let mut points = points.into_iter();
    let Some(mut prev) = points.next() else {
        return Ok(());
    };
    let Some((on, off)) = dash.filter(|d| d.0 > 0) else {
        for p in points {
            if p != prev {
                root.draw(&PathElement::new(vec![prev, p], style))?;
                prev = p;
            }
        }
        return Ok(());
    };
    // The dash phase carries over segment boundaries so dense data still looks dashed.
    let (on, off) = (f64::from(on), f64::from(off.max(1)));
    let mut solid = true;
    let mut left = on;
    for p in points {
        let (ax, ay) = (f64::from(prev.0), f64::from(prev.1));
        let (dx, dy) = (f64::from(p.0) - ax, f64::from(p.1) - ay);
        let len = dx.hypot(dy);
        let at = |d: f64| {
            (
                (ax + dx * d / len).round() as i32,
                (ay + dy * d / len).round() as i32,
            )
        };
        let mut pos = 0.0;
        while pos < len {
            let step = left.min(len - pos);
            let (a, b) = (at(pos), at(pos + step));
            if solid && a != b {
                root.draw(&PathElement::new(vec![a, b], style))?;
            }
            pos += step;
            left -= step;
            if left <= 1e-9 {
                solid = !solid;
                left = if solid { on } else { off };
            }
        }
        prev = p;
    }
    Ok(())
}
