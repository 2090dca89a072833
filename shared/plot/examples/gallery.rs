//! Renders one figure of each kind from synthetic data, for eyeballing the layouts:
//! `cargo run -p mbfc-plot --example gallery -- /tmp/gallery`

use std::path::{Path, PathBuf};
use std::time::Instant;

use mbfc_plot::{
    Bucket, PALETTE, Panel, Series, latency_histogram, state_timeline, time_panels, xy_paths,
};

/// Deterministic noise without a rand dependency.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    }
}

/// What each figure's function gives.
type Drawn = Result<(), Box<dyn std::error::Error>>;

/// A controller of Fig. 6 and 7: its name, overshoot and natural frequency (rad/s).
type Controller = (&'static str, f64, f64);

fn main() -> Drawn {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "/tmp/mbfc-gallery".into()),
    );
    std::fs::create_dir_all(&dir)?;
    let mut rng = Lcg(7);
    let controllers: [Controller; 3] = [
        ("Impedance control", 0.9, 6.0),
        ("Admittance control", 0.6, 3.5),
        ("Model-based force control", 0.15, 9.0),
    ];
    // In this order: the figures share one noise sequence.
    force_tracking(&dir, &controllers, &mut rng)?;
    end_effector_paths(&dir, &controllers)?;
    servo_latency(&dir, &mut rng)?;
    supervisor_states(&dir)?;
    long_log(&dir, &mut rng)
}

/// Fig. 6: desired and measured contact force for three controllers, 8 s at 1 kHz.
fn force_tracking(dir: &Path, controllers: &[Controller], rng: &mut Lcg) -> Drawn {
    let panels: Vec<Panel> = controllers
        .iter()
        .map(|&(name, overshoot, wn)| {
            let fd = desired_force();
            let fe = measured_force(&fd, overshoot, wn, rng);
            Panel::new(
                name,
                "time [s]",
                "force [N]",
                vec![
                    Series::new("Fd", fd, PALETTE[0]).dashed(),
                    Series::new("Fe", fe, PALETTE[1]),
                ],
            )
        })
        .collect();
    let start = Instant::now();
    time_panels(
        &dir.join("fig6.png"),
        "Fig. 6 — force tracking on contact with the wall",
        &panels,
        1000,
        260,
    )?;
    println!("fig6: {:?}", start.elapsed());
    Ok(())
}

/// Fd: 0 N, 10 N from 1 s, 5 N from 5 s; 8 s at 1 kHz.
fn desired_force() -> Vec<(f64, f64)> {
    (0..8000)
        .map(|i| {
            let t = i as f64 * 1e-3;
            (
                t,
                if t < 1.0 {
                    0.0
                } else if t < 5.0 {
                    10.0
                } else {
                    5.0
                },
            )
        })
        .collect()
}

/// Fe: a second-order response to `fd`, with noise and a spike every 1.733 s.
fn measured_force(fd: &[(f64, f64)], overshoot: f64, wn: f64, rng: &mut Lcg) -> Vec<(f64, f64)> {
    let mut fe = Vec::with_capacity(8000);
    let (mut x, mut v) = (0.0, 0.0);
    for &(t, target) in fd {
        let a = wn * wn * (target - x) - 2.0 * (1.0 - overshoot).max(0.05) * wn * v;
        v += a * 1e-3;
        x += v * 1e-3;
        let spike = if (i64::from((t * 1000.0) as i32) % 1733) == 0 {
            4.0
        } else {
            0.0
        };
        fe.push((t, x + 0.15 * rng.next() + spike));
    }
    fe
}

/// Fig. 7: end-effector paths towards a wall at x = 0.5 m.
fn end_effector_paths(dir: &Path, controllers: &[Controller]) -> Drawn {
    let paths: Vec<Series> = controllers
        .iter()
        .enumerate()
        .map(|(k, &(name, overshoot, _))| {
            let pts = (0..6000)
                .map(|i| {
                    let s = i as f64 / 6000.0;
                    let x = 0.2
                        + 0.3 * (1.0 - (-6.0 * s).exp())
                        + 0.01 * overshoot * (20.0 * s).sin() * (-3.0 * s).exp();
                    let y = 0.1 + 0.25 * s + 0.02 * k as f64;
                    (x.min(0.5 + 0.004 * overshoot), y)
                })
                .collect();
            Series::new(name, pts, PALETTE[k + 2])
        })
        .collect();
    let start = Instant::now();
    xy_paths(
        &dir.join("fig7.png"),
        "Fig. 7 — end-effector paths",
        "x [m]",
        "y [m]",
        &paths,
        &[((0.5, 0.0), (0.5, 0.45))],
        900,
        700,
    )?;
    println!("fig7: {:?}", start.elapsed());
    Ok(())
}

/// Servo latency, whole and its body only.
fn servo_latency(dir: &Path, rng: &mut Lcg) -> Drawn {
    let buckets = latency_buckets(rng);
    let markers = vec![
        ("p50".to_string(), 21.0),
        ("p99".to_string(), 80.0),
        ("p99.9".to_string(), 900.0),
        ("max".to_string(), 2100.0),
    ];
    let start = Instant::now();
    latency_histogram(
        &dir.join("latency.png"),
        "Servo cycle latency (600 000 cycles)",
        "µs",
        &buckets,
        &markers,
        1000,
        550,
    )?;
    println!("latency: {:?}", start.elapsed());
    let narrow: Vec<Bucket> = buckets
        .iter()
        .copied()
        .filter(|b| b.upper <= 40.0)
        .collect();
    latency_histogram(
        &dir.join("latency_linear.png"),
        "Latency body only (linear x)",
        "µs",
        &narrow,
        &markers[..1],
        1000,
        550,
    )?;
    Ok(())
}

/// 600 000 cycles with a body around 20 µs and a long tail, in 1 µs buckets
/// to 100, then log buckets.
fn latency_buckets(rng: &mut Lcg) -> Vec<Bucket> {
    let mut buckets: Vec<Bucket> = (1..=100)
        .map(|u| Bucket {
            upper: u as f64,
            count: 0,
        })
        .collect();
    let mut edge = 100.0;
    while edge < 3000.0 {
        edge *= 1.1;
        buckets.push(Bucket {
            upper: edge,
            count: 0,
        });
    }
    for _ in 0..600_000 {
        let r = rng.next() + 0.5;
        let v = 18.0
            + 6.0 * (rng.next() + rng.next() + rng.next())
            + if r > 0.99 {
                60.0 * (rng.next() + 0.5)
            } else {
                0.0
            }
            + if r > 0.9995 {
                1500.0 * (rng.next() + 0.5)
            } else {
                0.0
            };
        if let Some(b) = buckets.iter_mut().find(|b| v <= b.upper) {
            b.count += 1;
        }
    }
    buckets
}

/// Supervisor states.
fn supervisor_states(dir: &Path) -> Drawn {
    let names = ["Init", "Standby", "Enabled", "Fault", "SafeStop"];
    let changes = [
        (0.0, 0),
        (0.4, 1),
        (1.2, 2),
        (6.5, 3),
        (6.52, 4),
        (8.0, 1),
        (9.0, 2),
    ];
    let start = Instant::now();
    state_timeline(
        &dir.join("states.png"),
        "Supervisor state",
        &changes,
        12.0,
        &names,
        1000,
        320,
    )?;
    println!("states: {:?}", start.elapsed());
    Ok(())
}

/// A 10-minute 1 kHz log in one panel.
fn long_log(dir: &Path, rng: &mut Lcg) -> Drawn {
    let long: Vec<(f64, f64)> = (0..600_000)
        .map(|i| (i as f64 * 1e-3, (i as f64 * 1e-3).sin() + 0.05 * rng.next()))
        .collect();
    let start = Instant::now();
    time_panels(
        &dir.join("long.png"),
        "10 minutes at 1 kHz",
        &[Panel::new(
            "600 000 points",
            "time [s]",
            "signal",
            vec![Series::new("signal", long, PALETTE[0])],
        )],
        1200,
        300,
    )?;
    println!("long: {:?}", start.elapsed());
    Ok(())
}
