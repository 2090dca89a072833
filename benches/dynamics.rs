//! What the servo computes per cycle for a 7-joint arm, ours against a peer
//! in the same run: M, C, g, J, J̇ and one Cholesky solve of M, for the
//! Franka Panda (config/robots/panda.urdf).
//!
//! - ours: `FixedModel::<7>::compute_all` (one kinematic pass for all of M,
//!   the Coriolis matrix C, g, J, Jw, J̇) and nalgebra's fixed-size Cholesky;
//! - peer: the `dynibo` crate (0.5.3, URDF-loaded, allocation-free after
//!   set-up), one call per term as its API gives them: `mass_matrix`,
//!   `velocity_product_forces` (C q̇ only: it has no Coriolis matrix),
//!   `gravity`, `jacobian`, `jacobian_derivative` (6 × N each), and the same
//!   Cholesky solve.
//!
//! Both load the same arm: the Panda without its two fingers (dynibo would
//! make them two more joints; mbfc locks them), which the bench writes to a
//! scratch file. Before timing, the two are checked to agree on M.
//!
//! Timing: rounds of one batch of each, in alternating order (the VM's noise
//! drifts), each batch 8 calls over different states; a sample is a batch's
//! time per call. Prints p50 and p99 (ns) of each and ours/peer. Targets:
//! ratio ≤ 1.0, ours < 5 µs. `MBFC_BENCH_ROUNDS` (default 20000) sets the
//! rounds; criterion's own report of both follows.

use criterion::Criterion;
use dynibo::Robot;
use mbfc_dynamics::nalgebra::{SMatrix, SVector};
use mbfc_dynamics::{Data, FixedModel, LoadOptions, RobotModel};
use std::hint::black_box;
use std::time::Instant;

const N: usize = 7;
const BATCH: usize = 8;
const STATES: usize = 64;
const TOOL: &str = "panda_hand_tcp";

/// The Panda URDF without its fingers' links and joints.
fn panda_without_fingers() -> String {
    let root = env!("CARGO_MANIFEST_DIR");
    let mut text = std::fs::read_to_string(format!("{root}/config/robots/panda.urdf"))
        .expect("config/robots/panda.urdf");
    for (open, close) in [
        ("<link name=\"panda_leftfinger\">", "</link>"),
        ("<link name=\"panda_rightfinger\">", "</link>"),
        ("<joint name=\"panda_finger_joint1\"", "</joint>"),
        ("<joint name=\"panda_finger_joint2\"", "</joint>"),
    ] {
        let s = text.find(open).expect("finger element");
        let e = s + text[s..].find(close).expect("its end") + close.len();
        text.replace_range(s..e, "");
    }
    text
}

struct Peer {
    robot: Robot,
    tool: dynibo::LinkId,
    m: Vec<f64>,
    c: Vec<f64>,
    g: Vec<f64>,
    j: Vec<f64>,
    jd: Vec<f64>,
}

impl Peer {
    /// One cycle's terms and the solve; the solution's first entry.
    #[inline(never)]
    fn cycle(&mut self, q: &[f64; N], qd: &[f64; N], rhs: &SVector<f64, N>) -> f64 {
        let r = &mut self.robot;
        let ok = r.mass_matrix(q, &mut self.m).is_ok()
            & r.velocity_product_forces(q, qd, &mut self.c).is_ok()
            & r.gravity(q, &[], &mut self.g).is_ok()
            & r.jacobian(q, self.tool, &mut self.j).is_ok()
            & r.jacobian_derivative(q, qd, self.tool, &mut self.jd)
                .is_ok();
        let m = SMatrix::<f64, N, N>::from_column_slice(&self.m);
        let x = m.cholesky().map_or(0.0, |c| c.solve(rhs)[0]);
        if ok { x } else { f64::NAN }
    }
}

/// One cycle of ours; the solution's first entry.
#[inline(never)]
fn ours(
    model: &FixedModel<N>,
    d: &mut Data<N>,
    q: &SVector<f64, N>,
    qd: &SVector<f64, N>,
    rhs: &SVector<f64, N>,
) -> f64 {
    model.compute_all(d, q, qd);
    d.mass.cholesky().map_or(0.0, |c| c.solve(rhs)[0])
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let k = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

fn main() {
    let text = panda_without_fingers();
    let dir = std::env::temp_dir().join(format!("mbfc-bench-dynamics-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    let path = dir.join("panda_arm.urdf");
    std::fs::write(&path, &text).expect("write the arm");

    let opts = LoadOptions {
        tool_link: Some(TOOL.into()),
        ..LoadOptions::default()
    };
    let model = RobotModel::from_file(&path, &opts)
        .and_then(|m| m.fixed::<N>())
        .unwrap_or_else(|e| panic!("{e}"));
    let robot = Robot::from_urdf(&path).expect("dynibo loads the arm");
    assert_eq!(robot.generalized_count(), N, "dynibo sees 7 joints");
    let tool = robot.link_id(TOOL).expect("dynibo has the tool link");
    let mut peer = Peer {
        robot,
        tool,
        m: vec![0.0; N * N],
        c: vec![0.0; N],
        g: vec![0.0; N],
        j: vec![0.0; 6 * N],
        jd: vec![0.0; 6 * N],
    };
    let _ = std::fs::remove_dir_all(&dir);

    // States within the limits.
    let lo = [
        -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
    ];
    let hi = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
    let mut seed = 0x0bad_5eed_u64;
    let mut unit = move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let qs: Vec<[f64; N]> = (0..STATES)
        .map(|_| std::array::from_fn(|i| lo[i] + (hi[i] - lo[i]) * unit()))
        .collect();
    let qds: Vec<[f64; N]> = (0..STATES)
        .map(|_| std::array::from_fn(|_| 2.0 * unit() - 1.0))
        .collect();
    let rhs = SVector::<f64, N>::from_fn(|i, _| 1.0 + i as f64);

    // The same arm: M agrees (dynibo's own tests hold it to Pinocchio).
    let mut d = Data::<N>::new();
    let mut worst = 0.0f64;
    for (q, qd) in qs.iter().zip(&qds) {
        ours(
            &model,
            &mut d,
            &SVector::from(*q),
            &SVector::from(*qd),
            &rhs,
        );
        peer.cycle(q, qd, &rhs);
        let pm = SMatrix::<f64, N, N>::from_column_slice(&peer.m);
        worst = worst.max((pm - d.mass).amax() / d.mass.amax());
    }
    println!(
        "same arm: M differs from dynibo's by at most {worst:.1e} (relative to its largest entry)"
    );
    assert!(worst < 1e-9, "the two models differ: {worst:e}");

    let rounds: usize = std::env::var("MBFC_BENCH_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000);
    let sq: Vec<SVector<f64, N>> = qs.iter().map(|q| SVector::from(*q)).collect();
    let sqd: Vec<SVector<f64, N>> = qds.iter().map(|q| SVector::from(*q)).collect();
    let (mut a, mut b) = (Vec::with_capacity(rounds), Vec::with_capacity(rounds));
    let mut k = 0usize;
    let mut sink = 0.0;
    for r in 0..rounds {
        for side in [r % 2, 1 - r % 2] {
            let t = Instant::now();
            for i in 0..BATCH {
                let s = (k + i) % STATES;
                sink += if side == 0 {
                    ours(&model, &mut d, black_box(&sq[s]), black_box(&sqd[s]), &rhs)
                } else {
                    peer.cycle(black_box(&qs[s]), black_box(&qds[s]), &rhs)
                };
            }
            let ns = t.elapsed().as_nanos() as f64 / BATCH as f64;
            if side == 0 { a.push(ns) } else { b.push(ns) }
        }
        k += BATCH;
    }
    black_box(sink);
    a.sort_by(f64::total_cmp);
    b.sort_by(f64::total_cmp);
    let (a50, a99) = (percentile(&a, 0.5), percentile(&a, 0.99));
    let (b50, b99) = (percentile(&b, 0.5), percentile(&b, 0.99));
    println!(
        "per cycle (M, C, g, J, J̇, one Cholesky solve), Panda, {rounds} rounds of {BATCH}, ns per cycle:"
    );
    println!("  mbfc-dynamics  p50 {a50:7.0}  p99 {a99:7.0}   (C as a matrix)");
    println!("  dynibo 0.5.3   p50 {b50:7.0}  p99 {b99:7.0}   (C q̇ only)");
    println!(
        "  ratio ours/peer  p50 {:.2}  p99 {:.2}   (target ≤ 1.0: {}); ours under 5 µs: {}",
        a50 / b50,
        a99 / b99,
        if a50 <= b50 && a99 <= b99 {
            "met"
        } else {
            "MISSED"
        },
        if a99 < 5000.0 { "yes" } else { "NO" }
    );

    let mut c = Criterion::default().configure_from_args();
    let mut group = c.benchmark_group("panda cycle");
    group.bench_function("mbfc-dynamics compute_all + cholesky", |bch| {
        let mut i = 0;
        bch.iter(|| {
            i = (i + 1) % STATES;
            ours(&model, &mut d, black_box(&sq[i]), black_box(&sqd[i]), &rhs)
        })
    });
    group.bench_function("dynibo M, Cq̇, g, J, J̇ + cholesky", |bch| {
        let mut i = 0;
        bch.iter(|| {
            i = (i + 1) % STATES;
            peer.cycle(black_box(&qs[i]), black_box(&qds[i]), &rhs)
        })
    });
    group.bench_function("mbfc-dynamics rnea", |bch| {
        let mut i = 0;
        bch.iter(|| {
            i = (i + 1) % STATES;
            model.rnea(&mut d, black_box(&sq[i]), black_box(&sqd[i]), &rhs)
        })
    });
    group.finish();
    c.final_summary();
}
