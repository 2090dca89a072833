//! The paper's figures from traces: Fig. 6 (Fd and Fe against time, one panel
//! per controller) and Fig. 7 (end-effector paths of the unit-force push).

use mbfc_config::Config;
use mbfc_plot::{LineStyle, PALETTE, Panel, PlotError, Series};
use mbfc_scenario::{Trace, TraceSample, WallGeometry};
use std::path::Path;

const FD_COLOR: mbfc_plot::Rgb = PALETTE[0];
const FE_COLOR: mbfc_plot::Rgb = PALETTE[1];

/// The wall surface as a segment, drawn across the region the paths use
/// (none when the wall is off).
pub fn wall_obstacles(config: &Config) -> Vec<mbfc_plot::Segment> {
    let mut obstacles = Vec::new();
    if config.wall.enabled {
        let p = config.wall.point;
        let along = [-config.wall.normal[1], config.wall.normal[0]];
        let half = 0.12;
        obstacles.push((
            (p[0] - along[0] * half, p[1] - along[1] * half),
            (p[0] + along[0] * half, p[1] + along[1] * half),
        ));
    }
    obstacles
}

/// Fd and Fe along the push direction (the paper's "negative x-direction").
pub fn force_panel(title: &str, samples: &[TraceSample], wall: &WallGeometry) -> Panel {
    let along = |f: &[f64; 3]| wall.along_push(f);
    Panel {
        title: title.to_string(),
        x_label: "time (s)".to_string(),
        y_label: "force (N)".to_string(),
        series: vec![
            Series {
                label: "Fd".to_string(),
                points: samples.iter().map(|s| (s.t, along(&s.fd))).collect(),
                color: FD_COLOR,
                style: LineStyle::Solid,
            },
            Series {
                label: "Fe".to_string(),
                points: samples.iter().map(|s| (s.t, along(&s.fe))).collect(),
                color: FE_COLOR,
                style: LineStyle::Solid,
            },
        ],
    }
}

pub fn fig6(
    path: &Path,
    title: &str,
    traces: &[Trace],
    wall: &WallGeometry,
) -> Result<(), PlotError> {
    let panels: Vec<Panel> = traces
        .iter()
        .map(|t| force_panel(&controller_title(t.controller.name()), &t.samples, wall))
        .collect();
    mbfc_plot::time_panels(path, title, &panels, 1000, 260)
}

/// Fig. 6 for runs across a network: Fd and Fe against time, one panel per
/// run (titled by the caller), each clipped to ±`clip_n` so that a diverging
/// run does not flatten the others (the title says when it was clipped).
pub fn fig6_network(
    path: &Path,
    title: &str,
    runs: &[(String, &Trace)],
    wall: &WallGeometry,
    clip_n: f64,
) -> Result<(), PlotError> {
    let panels: Vec<Panel> = runs
        .iter()
        .map(|(name, t)| {
            let mut panel = force_panel(name, &t.samples, wall);
            let mut clipped = false;
            for series in &mut panel.series {
                for p in &mut series.points {
                    if p.1.abs() > clip_n {
                        p.1 = p.1.clamp(-clip_n, clip_n);
                        clipped = true;
                    }
                }
            }
            if clipped {
                panel.title = format!("{} (clipped at ±{clip_n:.0} N)", panel.title);
            }
            panel
        })
        .collect();
    mbfc_plot::time_panels(path, title, &panels, 1000, 260)
}

pub fn controller_title(name: &str) -> String {
    match name {
        "matched" => "Model-based, matched model (Mr = 1.01 M)".to_string(),
        "point-mass" => "Model-based, point-mass model".to_string(),
        "p1" => "Proportional, Kp = 1".to_string(),
        "p2" => "Proportional, Kp = 2".to_string(),
        other => other.to_string(),
    }
}

pub fn fig7(path: &Path, traces: &[Trace], config: &Config) -> Result<(), PlotError> {
    let wall = WallGeometry::from_config(config);
    let series: Vec<Series> = traces
        .iter()
        .enumerate()
        .map(|(i, t)| {
            // Like the paper's Fig. 7: the approach and the impact, not what follows.
            let impact = t.figures(&wall).impact_time_s;
            Series {
                label: controller_title(t.controller.name()),
                points: t
                    .samples
                    .iter()
                    .take_while(|s| impact.is_none_or(|t| s.t <= t + 0.05))
                    .map(|s| (s.x[0], s.x[1]))
                    .collect(),
                color: PALETTE[i % PALETTE.len()],
                style: LineStyle::Solid,
            }
        })
        .collect();
    let obstacles = wall_obstacles(config);
    mbfc_plot::xy_paths(
        path,
        "Unit-force push: end-effector paths",
        "x (m)",
        "y (m)",
        &series,
        &obstacles,
        900,
        700,
    )
}
