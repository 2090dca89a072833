//! Fig. 6: stacked time panels.

use plotters::prelude::*;

use crate::common::{
    self, Canvas, DrawFail, Span, Theme, color, decimate, fmt_tick, legend_corner, legend_size,
    linear_ticks, max_label_width, point_spans, tick_step,
};
use crate::{LineStyle, Panel, PlotError};

/// Plot areas thinner than this show no usable curve.
const MIN_PLOT_HEIGHT: u32 = 40;

fn title_band(t: Theme) -> u32 {
    t.px(40.0)
}

fn caption_band(t: Theme) -> u32 {
    t.px(26.0)
}

fn top_margin(t: Theme) -> u32 {
    t.px(6.0)
}

pub(crate) fn figure_height(t: Theme, n_panels: usize, panel_height: u32) -> u32 {
    let panels = u64::from(panel_height) * n_panels as u64;
    let total = u64::from(title_band(t)) + panels + u64::from(t.x_desc_area() + t.bottom_margin());
    total.min(u64::from(u32::MAX)) as u32
}

/// Per-panel data ranges, validated before anything is drawn.
struct Prepared {
    x: Span,
    ys: Vec<Span>,
}

fn prepare(ctx: &str, panels: &[Panel]) -> Result<Prepared, PlotError> {
    if panels.is_empty() {
        return Err(PlotError::Empty(format!("{ctx}: no panels")));
    }
    let mut x: Option<Span> = None;
    let mut ys = Vec::with_capacity(panels.len());
    for (i, p) in panels.iter().enumerate() {
        if p.series.is_empty() {
            return Err(PlotError::Empty(format!(
                "{ctx}: panel {i} ({:?}) has no series",
                p.title
            )));
        }
        let mut y: Option<Span> = None;
        for s in &p.series {
            let (sx, sy) = point_spans(&s.points);
            x = Span::union(x, sx);
            y = Span::union(y, sy);
        }
        let y = y.ok_or_else(|| {
            PlotError::Empty(format!(
                "{ctx}: panel {i} ({:?}) has no finite points",
                p.title
            ))
        })?;
        ys.push(y.padded(0.06).check(ctx, "y")?);
    }
    let x = x
        .expect("every panel has a finite point")
        .non_degenerate()
        .check(ctx, "time")?;
    Ok(Prepared { x, ys })
}

pub(crate) fn render(
    ctx: &str,
    title: &str,
    panels: &[Panel],
    width: u32,
    panel_height: u32,
) -> Result<Canvas, PlotError> {
    let prepared = prepare(ctx, panels)?;
    let t = Theme::new(width);
    let min_panel = caption_band(t) + top_margin(t) + t.x_tick_area() + MIN_PLOT_HEIGHT;
    common::check_size(ctx, width, panel_height, (200, min_panel))?;
    let height = figure_height(t, panels.len(), panel_height);
    common::check_size(ctx, width, height, (200, min_panel))?;

    common::render(ctx, width, height, |root| {
        root.fill(&WHITE)?;
        let (top, body) = root.split_vertically(title_band(t));
        let body = body.margin(0, t.bottom_margin(), 0, 0);
        common::centred_text(&top, title, &t.title())?;

        let breaks: Vec<u32> = (1..panels.len() as u32).map(|k| k * panel_height).collect();
        let areas = body.split_by_breakpoints::<u32, u32, _, _>([], breaks);

        // Every plot area must have the same left edge and height so the time axes line up:
        // one y label width for all panels, and the bottom panel alone gets the extra band
        // for the shared axis title.
        let plot_h = panel_height - caption_band(t) - top_margin(t) - t.x_tick_area();
        let ny = (plot_h / t.px(38.0)).clamp(2, 10) as usize;
        let tick_font = t.tick();
        let y_area = panels
            .iter()
            .zip(&prepared.ys)
            .map(|(p, &y)| {
                let ticks = linear_ticks(y, ny);
                let step = tick_step(&ticks);
                let w = max_label_width(root, ticks.iter().map(|&v| fmt_tick(v, step)), &tick_font);
                t.y_label_area(w, !p.y_label.is_empty())
            })
            .max()
            .unwrap_or(0);

        let last = panels.len() - 1;
        for (i, ((panel, area), &y)) in panels.iter().zip(&areas).zip(&prepared.ys).enumerate() {
            draw_panel(root, panel, area, prepared.x, y, ny, y_area, t, i == last)?;
        }
        Ok(())
    })
}

#[allow(clippy::too_many_arguments)]
fn draw_panel(
    root: &common::Area,
    panel: &Panel,
    area: &common::Area,
    x: Span,
    y: Span,
    ny: usize,
    y_area: u32,
    t: Theme,
    bottom: bool,
) -> Result<(), DrawFail> {
    let (caption, plot) = area.split_vertically(caption_band(t));
    common::centred_text(&caption, &panel.title, &t.caption())?;

    let x_area = t.x_tick_area() + if bottom { t.x_desc_area() } else { 0 };
    let mut chart = ChartBuilder::on(&plot)
        .margin_top(top_margin(t))
        .margin_right(t.px(24.0))
        .margin_left(t.px(8.0))
        .x_label_area_size(x_area)
        .y_label_area_size(y_area)
        .build_cartesian_2d(x.lo..x.hi, y.lo..y.hi)?;

    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let nx = (pw / t.px(90.0)).clamp(2, 12) as usize;
    let x_step = tick_step(&linear_ticks(x, nx));
    let y_step = tick_step(&linear_ticks(y, ny));
    let fx = |v: &f64| fmt_tick(*v, x_step);
    let fy = |v: &f64| fmt_tick(*v, y_step);

    let mut mesh = chart.configure_mesh();
    mesh.x_labels(nx)
        .y_labels(ny)
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .max_light_lines(1);
    common::house_mesh(&mut mesh, t);
    if !panel.y_label.is_empty() {
        mesh.y_desc(panel.y_label.as_str());
    }
    if bottom && !panel.x_label.is_empty() {
        mesh.x_desc(panel.x_label.as_str());
    }
    mesh.draw()?;

    let lines: Vec<Vec<(f64, f64)>> = panel
        .series
        .iter()
        .map(|s| decimate(&s.points, x, pw))
        .collect();
    let width = t.line(2.0);
    for (s, pts) in panel.series.iter().zip(&lines) {
        draw_line(
            root,
            &mut chart,
            &s.label,
            pts,
            color(s.color),
            s.style,
            width,
            t,
        )?;
    }

    let labels: Vec<&str> = panel
        .series
        .iter()
        .map(|s| s.label.as_str())
        .filter(|l| !l.is_empty())
        .collect();
    if !labels.is_empty() {
        let font = t.legend();
        let (lw, lh) = legend_size(area, &labels, &font);
        let frac = (
            f64::from(lw) / f64::from(pw.max(1)),
            f64::from(lh) / f64::from(ph.max(1)),
        );
        let corner = legend_corner(lines.iter().flatten(), x, y, frac);
        chart
            .configure_series_labels()
            .position(corner)
            .label_font(font)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .draw()?;
    }
    Ok(())
}

/// Draws one series and registers its legend entry; dashed lines need their own legend
/// sample or the legend would not tell them apart.
#[allow(clippy::too_many_arguments)]
pub(crate) fn draw_line<'a, CT>(
    root: &common::Area,
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    label: &str,
    pts: &[(f64, f64)],
    c: RGBColor,
    style: LineStyle,
    width: u32,
    t: Theme,
) -> Result<(), DrawFail>
where
    CT: plotters::coord::CoordTranslate<From = (f64, f64)>,
{
    let stroke = c.stroke_width(width);
    let area = chart.plotting_area();
    let dash = match style {
        LineStyle::Solid => None,
        LineStyle::Dashed => Some((t.px(8.0), t.px(5.0))),
    };
    common::stroke(
        root,
        pts.iter().map(|p| area.map_coordinate(p)),
        stroke,
        dash,
    )?;
    if label.is_empty() {
        return Ok(());
    }
    let sample = t.px(24.0) as i32;
    // An empty series only to carry the legend entry: the line itself is already drawn.
    let anno = chart.draw_series(std::iter::empty::<PathElement<(f64, f64)>>())?;
    anno.label(label);
    match dash {
        None => {
            anno.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + sample, y)], stroke));
        }
        Some((on, off)) => {
            let (on, off) = (on as i32, off as i32);
            anno.legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (on, 0)], stroke)
                    + PathElement::new(vec![(on + off, 0), (sample.max(2 * on + off), 0)], stroke)
            });
        }
    }
    Ok(())
}
