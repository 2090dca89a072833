//! Latency histograms: log count axis, log value axis for wide spreads, percentile markers.

use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::common::{
    self, Area, Canvas, DrawFail, Span, Theme, color, fmt_pow10, fmt_sig, fmt_tick,
};
use crate::{Bucket, PALETTE, PlotError};

/// Log scale for values once they span more than this ratio (two decades).
const LOG_X_RATIO: f64 = 100.0;

/// The bottom of the count axis: below 1 so a bucket holding a single sample is a visible bar.
const COUNT_FLOOR: f64 = 0.5;

/// Share of the count axis kept free above the tallest bar for the marker labels.
const HEADROOM: f64 = 0.28;

/// A bucket ready to draw, with its lower edge.
struct Bar {
    lo: f64,
    hi: f64,
    count: u64,
}

struct Prepared {
    bars: Vec<Bar>,
    markers: Vec<(String, f64)>,
    x: Span,
    log_x: bool,
    max_count: u64,
}

fn prepare(
    ctx: &str,
    buckets: &[Bucket],
    markers: &[(String, f64)],
) -> Result<Prepared, PlotError> {
    if buckets.is_empty() {
        return Err(PlotError::Empty(format!("{ctx}: no histogram buckets")));
    }
    let mut sorted: Vec<Bucket> = buckets
        .iter()
        .copied()
        .filter(|b| b.upper.is_finite())
        .collect();
    sorted.sort_by(|a, b| a.upper.total_cmp(&b.upper));

    // A bucket's lower edge is the previous upper edge; the first one's width is guessed from
    // its neighbour (linear buckets) and clamped at zero (latencies are not negative).
    let mut bars = Vec::new();
    for (i, b) in sorted.iter().enumerate() {
        let lo = if i > 0 {
            sorted[i - 1].upper
        } else {
            let width = sorted.get(1).map_or(b.upper.abs(), |n| n.upper - b.upper);
            let width = if width > 0.0 { width } else { 1.0 };
            if b.upper >= 0.0 {
                (b.upper - width).max(0.0)
            } else {
                b.upper - width
            }
        };
        if b.count > 0 {
            bars.push(Bar {
                lo,
                hi: b.upper,
                count: b.count,
            });
        }
    }
    if bars.is_empty() {
        return Err(PlotError::Empty(format!(
            "{ctx}: every histogram bucket is empty"
        )));
    }
    let markers: Vec<(String, f64)> = markers
        .iter()
        .filter(|m| m.1.is_finite())
        .cloned()
        .collect();

    let values = Span::of(bars.iter().map(|b| b.hi).chain(markers.iter().map(|m| m.1)))
        .expect("at least one bar");
    let log_x = values.lo > 0.0 && values.hi / values.lo > LOG_X_RATIO;
    if log_x {
        for b in &mut bars {
            if b.lo <= 0.0 {
                b.lo = b.hi / 2.0;
            }
        }
    }
    let edges = Span::of(
        bars.iter()
            .flat_map(|b| [b.lo, b.hi])
            .chain(markers.iter().map(|m| m.1)),
    )
    .expect("at least one bar");
    let x = if log_x {
        Span {
            lo: edges.lo / 1.25,
            hi: edges.hi * 1.25,
        }
    } else {
        let p = edges.padded(0.03);
        let lo = if edges.lo >= 0.0 { p.lo.max(0.0) } else { p.lo };
        Span { lo, hi: p.hi }
    }
    .check(ctx, "value")?;
    let max_count = bars.iter().map(|b| b.count).max().unwrap_or(1);
    Ok(Prepared {
        bars,
        markers,
        x,
        log_x,
        max_count,
    })
}

/// Whether `render` would draw these buckets and markers on a log value axis (for the tests).
#[cfg(test)]
pub(crate) fn log_value_axis(
    buckets: &[Bucket],
    markers: &[(String, f64)],
) -> Result<bool, PlotError> {
    prepare("mem", buckets, markers).map(|p| p.log_x)
}

pub(crate) fn render(
    ctx: &str,
    title: &str,
    unit: &str,
    buckets: &[Bucket],
    markers: &[(String, f64)],
    width: u32,
    height: u32,
) -> Result<Canvas, PlotError> {
    let p = prepare(ctx, buckets, markers)?;
    common::check_size(ctx, width, height, (200, 160))?;
    let t = Theme::new(width);
    // In log space the tallest bar ends HEADROOM below the top of the axis.
    let top = COUNT_FLOOR * (p.max_count as f64 / COUNT_FLOOR).powf(1.0 / (1.0 - HEADROOM));
    let count = (COUNT_FLOOR..top.max(2.0)).log_scale();
    let x_desc = if unit.is_empty() {
        "latency".to_string()
    } else {
        format!("latency [{unit}]")
    };

    common::render(ctx, width, height, |root| {
        root.fill(&WHITE)?;
        let (head, body) = root.split_vertically(t.px(40.0));
        common::centred_text(&head, title, &t.title())?;
        let count_labels = ["10⁰", "10¹", "10⁶"];
        let w =
            common::max_label_width(root, count_labels.iter().map(|s| s.to_string()), &t.tick());
        let mut b = ChartBuilder::on(&body);
        b.margin_top(t.px(6.0))
            .margin_right(t.px(24.0))
            .margin_left(t.px(8.0))
            .margin_bottom(t.bottom_margin())
            .x_label_area_size(t.x_tick_area() + t.x_desc_area())
            .y_label_area_size(t.y_label_area(w, true));
        if p.log_x {
            let chart = b.build_cartesian_2d((p.x.lo..p.x.hi).log_scale(), count.clone())?;
            let fx = |v: &f64| fmt_sig(*v);
            finish(root, chart, &p, &fx, &x_desc, unit, t)
        } else {
            let chart = b.build_cartesian_2d(p.x.lo..p.x.hi, count.clone())?;
            let pw = chart.plotting_area().dim_in_pixel().0;
            let nx = (pw / t.px(90.0)).clamp(2, 12) as usize;
            let step = common::tick_step(&RangedCoordf64::from(p.x.lo..p.x.hi).key_points(nx));
            let fx = move |v: &f64| fmt_tick(*v, step);
            finish(root, chart, &p, &fx, &x_desc, unit, t)
        }
    })
}

type LogCount = plotters::coord::combinators::LogCoord<f64>;

fn finish<'a, X>(
    root: &Area,
    mut chart: ChartContext<'a, BitMapBackend<'a>, Cartesian2d<X, LogCount>>,
    p: &Prepared,
    fx: &dyn Fn(&f64) -> String,
    x_desc: &str,
    unit: &str,
    t: Theme,
) -> Result<(), DrawFail>
where
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let pw = chart.plotting_area().dim_in_pixel().0;
    let fy = |v: &f64| fmt_pow10(*v);
    let mut mesh = chart.configure_mesh();
    mesh.x_labels((pw / t.px(90.0)).clamp(2, 12) as usize)
        .y_labels(10)
        .x_label_formatter(fx)
        .y_label_formatter(&fy)
        .x_desc(x_desc)
        .y_desc("count");
    common::house_mesh(&mut mesh, t);
    mesh.draw()?;

    let y_lo = COUNT_FLOOR;
    let y_hi = chart.y_range().end;
    let fill = color(PALETTE[0]).mix(0.85).filled();
    let edge = color(PALETTE[0]).stroke_width(1);
    chart.draw_series(
        p.bars
            .iter()
            .map(|b| Rectangle::new([(b.lo, y_lo), (b.hi, b.count as f64)], fill)),
    )?;
    // The outline keeps one-pixel-wide buckets visible where the fill alone would blur out.
    chart.draw_series(
        p.bars
            .iter()
            .map(|b| Rectangle::new([(b.lo, y_lo), (b.hi, b.count as f64)], edge)),
    )?;

    // Markers sorted by value; adjacent ones get labels on different rows so they never overlap.
    let mut order: Vec<usize> = (0..p.markers.len()).collect();
    order.sort_by(|&a, &b| p.markers[a].1.total_cmp(&p.markers[b].1));
    let font = t.legend();
    let line_h = (t.legend().font.get_size() * 1.45) as i32;
    let area = chart.plotting_area();
    let (x_px, y_px) = area.get_pixel_range();
    for (rank, &i) in order.iter().enumerate() {
        let (name, v) = &p.markers[i];
        let c = color(PALETTE[1 + i % (PALETTE.len() - 1)]);
        let stroke = c.stroke_width(t.line(2.0));
        chart.draw_series(std::iter::once(DashedPathElement::new(
            vec![(*v, y_lo), (*v, y_hi)],
            t.px(7.0),
            t.px(4.0),
            stroke,
        )))?;

        let text = if unit.is_empty() {
            format!("{name} = {}", fmt_sig(*v))
        } else {
            format!("{name} = {} {unit}", fmt_sig(*v))
        };
        let (tw, th) = root.estimate_text_size(&text, &font)?;
        let (lx, _) = chart.backend_coord(&(*v, y_lo));
        let row = (rank % 4) as i32;
        let ty = y_px.start + t.px(6.0) as i32 + row * line_h;
        let pad = t.px(4.0) as i32;
        // Label right of the line unless that runs off the plot.
        let right = lx + pad + tw as i32 <= x_px.end;
        let tx = if right {
            lx + pad
        } else {
            lx - pad - tw as i32
        };
        root.draw(&Rectangle::new(
            [(tx - 2, ty - 1), (tx + tw as i32 + 2, ty + th as i32 + 3)],
            WHITE.mix(0.85).filled(),
        ))?;
        let style = font.color(&c).pos(Pos::new(HPos::Left, VPos::Top));
        root.draw_text(&text, &style, (tx, ty))?;
    }
    Ok(())
}
