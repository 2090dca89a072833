//! Fig. 7: end-effector paths at equal aspect ratio.

use plotters::prelude::*;

use crate::common::{
    self, Area, Canvas, DrawFail, Span, Theme, color, decimate, fmt_tick, legend_corner,
    legend_size, linear_ticks, max_label_width, point_spans, tick_step,
};
use crate::time::draw_line;
use crate::{PlotError, Segment, Series};

pub(crate) struct Labels<'a> {
    pub(crate) title: &'a str,
    pub(crate) x: &'a str,
    pub(crate) y: &'a str,
}

const OBSTACLE: RGBColor = RGBColor(70, 70, 70);

fn finite_segment(s: &&Segment) -> bool {
    let ((a, b), (c, d)) = **s;
    a.is_finite() && b.is_finite() && c.is_finite() && d.is_finite()
}

pub(crate) fn render(
    ctx: &str,
    labels: Labels,
    series: &[Series],
    obstacles: &[Segment],
    width: u32,
    height: u32,
) -> Result<Canvas, PlotError> {
    let (data_x, data_y, obstacles) = data_spans(ctx, series, obstacles)?;
    common::check_size(ctx, width, height, (200, 160))?;
    let t = Theme::new(width);

    common::render(ctx, width, height, |root| {
        root.fill(&WHITE)?;
        let (top, body) = root.split_vertically(t.px(40.0));
        common::centred_text(&top, labels.title, &t.title())?;

        let x_area = t.x_tick_area()
            + if labels.x.is_empty() {
                0
            } else {
                t.x_desc_area()
            };
        let y_area = settle_y_area(root, &body, t, &labels, x_area, (data_x, data_y))?;
        let l = layout(&body, t, x_area, y_area, (data_x, data_y))?;
        let mut chart = chart_builder(&body, t, x_area, y_area)
            .build_cartesian_2d(l.x.lo..l.x.hi, l.y.lo..l.y.hi)?;
        draw_mesh(&mut chart, &labels, &l, t)?;

        let mut legend_labels: Vec<&str> = Vec::new();
        let mut occupied: Vec<(f64, f64)> = Vec::new();
        draw_obstacles(&mut chart, &obstacles, t, &mut legend_labels, &mut occupied)?;
        let starts = draw_paths(
            root,
            &mut chart,
            series,
            &l,
            t,
            &mut legend_labels,
            &mut occupied,
        )?;
        draw_start_markers(&mut chart, &starts, t, &mut legend_labels)?;

        draw_legend(
            &mut chart,
            &body,
            &legend_labels,
            &occupied,
            (l.x, l.y),
            (l.pw, l.ph),
            t,
        )
    })
}

/// The chart the paths are drawn on: f64 on both axes.
type XyChart<'a> = ChartContext<
    'a,
    BitMapBackend<'a>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The data ranges, padded, over the paths' finite points and the finite
/// obstacles; with those obstacles.
fn data_spans(
    ctx: &str,
    series: &[Series],
    obstacles: &[Segment],
) -> Result<(Span, Span, Vec<Segment>), PlotError> {
    if series.is_empty() {
        return Err(PlotError::Empty(format!("{ctx}: no paths")));
    }
    let (mut xs, mut ys) = (None, None);
    for s in series {
        let (sx, sy) = point_spans(&s.points);
        xs = Span::union(xs, sx);
        ys = Span::union(ys, sy);
    }
    if xs.is_none() {
        return Err(PlotError::Empty(format!(
            "{ctx}: no path has a finite point"
        )));
    }
    let obstacles: Vec<Segment> = obstacles.iter().filter(finite_segment).copied().collect();
    for &((x0, y0), (x1, y1)) in &obstacles {
        xs = Span::union(xs, Span::of([x0, x1]));
        ys = Span::union(ys, Span::of([y0, y1]));
    }
    let (Some(xs), Some(ys)) = (xs, ys) else {
        return Err(PlotError::Empty(format!(
            "{ctx}: no path has a finite point"
        )));
    };
    let data_x = xs.padded(0.05).check(ctx, "x")?;
    let data_y = ys.padded(0.05).check(ctx, "y")?;
    Ok((data_x, data_y, obstacles))
}

fn chart_builder<'a, 'b, 'c>(
    body: &'a Area<'b>,
    t: Theme,
    x_area: u32,
    y_area: u32,
) -> ChartBuilder<'a, 'c, BitMapBackend<'b>> {
    let mut b = ChartBuilder::on(body);
    b.margin_top(t.px(6.0))
        .margin_right(t.px(24.0))
        .margin_left(t.px(8.0))
        .margin_bottom(t.bottom_margin())
        .x_label_area_size(x_area)
        .y_label_area_size(y_area);
    b
}

/// The axis ranges at equal aspect for a y label area, the tick counts and
/// the plotting area's size in pixels.
struct Layout {
    x: Span,
    y: Span,
    nx: usize,
    ny: usize,
    pw: u32,
    ph: u32,
}

fn layout(
    body: &Area,
    t: Theme,
    x_area: u32,
    y_area: u32,
    (data_x, data_y): (Span, Span),
) -> Result<Layout, DrawFail> {
    let probe = chart_builder(body, t, x_area, y_area).build_cartesian_2d(0.0..1.0, 0.0..1.0)?;
    let (pw, ph) = probe.plotting_area().dim_in_pixel();
    let (x, y) = equal_aspect(data_x, data_y, pw, ph);
    let nx = (pw / t.px(90.0)).clamp(2, 12) as usize;
    let ny = (ph / t.px(50.0)).clamp(2, 10) as usize;
    Ok(Layout {
        x,
        y,
        nx,
        ny,
        pw,
        ph,
    })
}

/// The plotting area depends on the y label width, which depends on the y
/// range, which the aspect ratio widens: a couple of rounds settle it. The
/// ranges are then computed for the final width so the aspect ratio is exact.
fn settle_y_area(
    root: &Area,
    body: &Area,
    t: Theme,
    labels: &Labels,
    x_area: u32,
    data: (Span, Span),
) -> Result<u32, DrawFail> {
    let tick_font = t.tick();
    let mut y_area = 0;
    for _ in 0..3 {
        let l = layout(body, t, x_area, y_area, data)?;
        let ticks = linear_ticks(l.y, l.ny);
        let step = tick_step(&ticks);
        let w = max_label_width(root, ticks.iter().map(|&v| fmt_tick(v, step)), &tick_font);
        let needed = t.y_label_area(w, !labels.y.is_empty());
        if needed <= y_area {
            break;
        }
        y_area = needed;
    }
    Ok(y_area)
}

fn draw_mesh(chart: &mut XyChart, labels: &Labels, l: &Layout, t: Theme) -> Result<(), DrawFail> {
    let x_step = tick_step(&linear_ticks(l.x, l.nx));
    let y_step = tick_step(&linear_ticks(l.y, l.ny));
    let fx = |v: &f64| fmt_tick(*v, x_step);
    let fy = |v: &f64| fmt_tick(*v, y_step);
    let mut mesh = chart.configure_mesh();
    mesh.x_labels(l.nx)
        .y_labels(l.ny)
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .max_light_lines(1);
    common::house_mesh(&mut mesh, t);
    if !labels.x.is_empty() {
        mesh.x_desc(labels.x);
    }
    if !labels.y.is_empty() {
        mesh.y_desc(labels.y);
    }
    mesh.draw()?;
    Ok(())
}

/// The obstacles, with one legend entry; their points count as occupied
/// for the legend's placement.
fn draw_obstacles(
    chart: &mut XyChart,
    obstacles: &[Segment],
    t: Theme,
    legend_labels: &mut Vec<&str>,
    occupied: &mut Vec<(f64, f64)>,
) -> Result<(), DrawFail> {
    if obstacles.is_empty() {
        return Ok(());
    }
    let stroke = OBSTACLE.stroke_width(t.line(4.0));
    let sample = t.px(24.0) as i32;
    chart
        .draw_series(
            obstacles
                .iter()
                .map(|&(a, b)| PathElement::new(vec![a, b], stroke)),
        )?
        .label("obstacle")
        .legend(move |(lx, ly)| PathElement::new(vec![(lx, ly), (lx + sample, ly)], stroke));
    legend_labels.push("obstacle");
    for &((x0, y0), (x1, y1)) in obstacles {
        occupied.extend((0..=32).map(|k| {
            let f = f64::from(k) / 32.0;
            (x0 + (x1 - x0) * f, y0 + (y1 - y0) * f)
        }));
    }
    Ok(())
}

/// The paths, decimated to the plotting width; gives each one's first point
/// and colour, for the start markers.
fn draw_paths<'s>(
    root: &Area,
    chart: &mut XyChart,
    series: &'s [Series],
    l: &Layout,
    t: Theme,
    legend_labels: &mut Vec<&'s str>,
    occupied: &mut Vec<(f64, f64)>,
) -> Result<Vec<Start>, DrawFail> {
    let line_w = t.line(2.0);
    let mut starts = Vec::new();
    for s in series {
        let pts = decimate(&s.points, l.x, l.pw);
        draw_line(
            root,
            chart,
            &s.label,
            &pts,
            color(s.color),
            s.style,
            line_w,
            t,
        )?;
        if !s.label.is_empty() {
            legend_labels.push(&s.label);
        }
        if let Some(&p) = pts.first() {
            starts.push((p, color(s.color)));
        }
        occupied.extend(pts);
    }
    Ok(starts)
}

/// A path's first point and its colour.
type Start = ((f64, f64), RGBColor);

/// Start markers go on top of every line so they are never hidden by a later path.
fn draw_start_markers(
    chart: &mut XyChart,
    starts: &[Start],
    t: Theme,
    legend_labels: &mut Vec<&str>,
) -> Result<(), DrawFail> {
    let r = t.px(5.0) as i32;
    for &(p, c) in starts {
        chart.draw_series([
            Circle::new(p, r, c.filled()),
            Circle::new(p, r, BLACK.stroke_width(1)),
        ])?;
    }
    if !starts.is_empty() {
        chart
            .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
            .label("start")
            .legend(move |c| {
                EmptyElement::at(c)
                    + Circle::new((r, 0), r, RGBColor(255, 255, 255).filled())
                    + Circle::new((r, 0), r, BLACK.stroke_width(1))
            });
        legend_labels.push("start");
    }
    Ok(())
}

fn draw_legend<'a>(
    chart: &mut ChartContext<
        'a,
        BitMapBackend<'a>,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    area: &Area,
    labels: &[&str],
    occupied: &[(f64, f64)],
    (x, y): (Span, Span),
    (pw, ph): (u32, u32),
    t: Theme,
) -> Result<(), common::DrawFail> {
    if labels.is_empty() {
        return Ok(());
    }
    let font = t.legend();
    let (lw, lh) = legend_size(area, labels, &font);
    let frac = (
        f64::from(lw) / f64::from(pw.max(1)),
        f64::from(lh) / f64::from(ph.max(1)),
    );
    let corner = legend_corner(occupied.iter(), x, y, frac);
    chart
        .configure_series_labels()
        .position(corner)
        .label_font(font)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .draw()?;
    Ok(())
}

/// Widens one of the ranges so one data unit spans the same number of pixels on both axes.
pub(crate) fn equal_aspect(x: Span, y: Span, pw: u32, ph: u32) -> (Span, Span) {
    let (pw, ph) = (f64::from(pw.max(1)), f64::from(ph.max(1)));
    let per_px = (x.width() / pw).max(y.width() / ph);
    let widen = |s: Span, px: f64| {
        let mid = s.lo / 2.0 + s.hi / 2.0;
        let half = per_px * px / 2.0;
        Span {
            lo: mid - half,
            hi: mid + half,
        }
    };
    (widen(x, pw), widen(y, ph))
}
