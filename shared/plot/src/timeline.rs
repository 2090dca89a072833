//! Discrete state over time, one labelled row per state.

use plotters::prelude::*;

use crate::common::{self, Canvas, Span, Theme, color, fmt_tick, linear_ticks, tick_step};
use crate::{PALETTE, PlotError};

/// Half the height of a state bar, in rows.
const BAR_HALF: f64 = 0.3;

pub(crate) fn render(
    ctx: &str,
    title: &str,
    changes: &[(f64, usize)],
    t_end: f64,
    names: &[&str],
    width: u32,
    height: u32,
) -> Result<Canvas, PlotError> {
    if names.is_empty() {
        return Err(PlotError::Empty(format!("{ctx}: no state names")));
    }
    let mut changes: Vec<(f64, usize)> = changes
        .iter()
        .copied()
        .filter(|c| c.0.is_finite())
        .collect();
    if changes.is_empty() {
        return Err(PlotError::Empty(format!(
            "{ctx}: no state change with a finite time"
        )));
    }
    if let Some(&(t, s)) = changes.iter().find(|c| c.1 >= names.len()) {
        return Err(PlotError::Draw(format!(
            "{ctx}: state index {s} at t = {t} is out of range ({} names)",
            names.len()
        )));
    }
    // Stable, so simultaneous changes keep their order and the last one wins.
    changes.sort_by(|a, b| a.0.total_cmp(&b.0));
    let first = changes[0].0;
    let last = changes[changes.len() - 1].0;
    let end = if t_end.is_finite() {
        t_end.max(last)
    } else {
        last
    };
    let x = Span { lo: first, hi: end }
        .non_degenerate()
        .check(ctx, "time")?;
    common::check_size(ctx, width, height, (200, 120))?;
    let t = Theme::new(width);
    let n = names.len();
    // names[0] on top: rows count down the y axis.
    let row = |s: usize| (n - 1 - s) as f64;

    common::render(ctx, width, height, |root| {
        root.fill(&WHITE)?;
        let (head, body) = root.split_vertically(t.px(40.0));
        common::centred_text(&head, title, &t.title())?;

        let name_w = common::max_label_width(root, names.iter().map(|s| s.to_string()), &t.tick());
        let mut chart = ChartBuilder::on(&body)
            .margin_top(t.px(6.0))
            .margin_right(t.px(24.0))
            .margin_left(t.px(8.0))
            .margin_bottom(t.bottom_margin())
            .x_label_area_size(t.x_tick_area() + t.x_desc_area())
            .y_label_area_size(t.y_label_area(name_w, false))
            .build_cartesian_2d(x.lo..x.hi, -0.5..n as f64 - 0.5)?;

        let pw = chart.plotting_area().dim_in_pixel().0;
        let nx = (pw / t.px(90.0)).clamp(2, 12) as usize;
        let x_step = tick_step(&linear_ticks(x, nx));
        let fx = |v: &f64| fmt_tick(*v, x_step);
        // With n labels on [-0.5, n - 0.5] plotters picks exactly the integers, i.e. the rows.
        let fy = |v: &f64| {
            let r = v.round();
            if (v - r).abs() < 1e-6 && r >= 0.0 && (r as usize) < n {
                names[n - 1 - r as usize].to_string()
            } else {
                String::new()
            }
        };
        let mut mesh = chart.configure_mesh();
        mesh.x_labels(nx)
            .y_labels(n)
            .x_label_formatter(&fx)
            .y_label_formatter(&fy)
            .x_max_light_lines(1)
            .y_max_light_lines(0)
            .x_desc("time [s]");
        common::house_mesh(&mut mesh, t);
        mesh.draw()?;

        let spans: Vec<(f64, f64, usize)> = changes
            .iter()
            .enumerate()
            .map(|(i, &(t0, s))| (t0, changes.get(i + 1).map_or(end, |c| c.0), s))
            .collect();
        // Bars in pixels, at least a few wide: a 20 ms Fault in a 10-minute run must show.
        let area = chart.plotting_area();
        let min_w = t.px(6.0) as i32;
        for &(a, b, s) in &spans {
            let (x0, y0) = area.map_coordinate(&(a, row(s) + BAR_HALF));
            let (x1, y1) = area.map_coordinate(&(b, row(s) - BAR_HALF));
            let x1 = x1.max(x0 + min_w);
            let c = color(PALETTE[s % PALETTE.len()]).mix(0.8).filled();
            root.draw(&Rectangle::new([(x0, y0), (x1, y1)], c))?;
        }
        let mut step = Vec::with_capacity(spans.len() * 2);
        for &(a, b, s) in &spans {
            step.push((a, row(s)));
            step.push((b, row(s)));
        }
        let style = RGBColor(40, 40, 40).stroke_width(t.line(1.5));
        common::stroke(
            root,
            step.iter().map(|p| area.map_coordinate(p)),
            style,
            None,
        )?;
        Ok(())
    })
}
