//! Controller step, plant tick and whole-experiment speed.
//!
//! Targets on the 2-core lab VM: a controller step ≤ 200 ns; the 8 s
//! telerobotic experiment ≥ 1000× real time (≤ 8 ms).

use criterion::{Criterion, criterion_group, criterion_main};
use mbfc_config::{Config, ControllerKind};
use mbfc_control::{ForceController, ForceInput, Vector2};
use mbfc_scenario::{ArmController, plant::plant_at, run_telerobotic};
use std::hint::black_box;

fn controller_steps(c: &mut Criterion) {
    let config = Config::default();
    let arm = config.arm.arm();
    let q = arm
        .inverse_kinematics(&Vector2::new(0.2, 0.4), true)
        .unwrap();
    let input = ForceInput {
        t: 0.0,
        dt: config.control.period_s,
        q,
        qd: Vector2::new(0.3, -0.2),
        fd: Vector2::new(-1.0, 0.2),
        fe: Vector2::new(-0.5, 0.0),
    };
    let mut group = c.benchmark_group("controller step");
    for kind in ControllerKind::ALL {
        let mut ctrl = ArmController::from_config(&config, kind);
        group.bench_function(kind.name(), |b| b.iter(|| ctrl.step(black_box(&input))));
    }
    group.finish();
}

fn plant_tick(c: &mut Criterion) {
    let config = Config::default();
    let mut plant = plant_at(&config, config.telerobotic.start);
    let tau = Vector2::new(0.5, -0.3);
    let fd = Vector2::new(-1.0, 0.0);
    c.bench_function("plant tick (10 substeps)", |b| {
        b.iter(|| {
            plant.step(black_box(&tau), &fd);
            black_box(plant.sense())
        })
    });
}

fn whole_experiment(c: &mut Criterion) {
    let config = Config::default();
    let mut group = c.benchmark_group("telerobotic experiment, 8 s");
    group.sample_size(20);
    for kind in [ControllerKind::Matched, ControllerKind::P2] {
        group.bench_function(kind.name(), |b| {
            b.iter(|| run_telerobotic(black_box(&config), kind).expect("runs"))
        });
    }
    group.finish();
}

criterion_group!(benches, controller_steps, plant_tick, whole_experiment);
criterion_main!(benches);
