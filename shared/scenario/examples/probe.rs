use mbfc_scenario::*;
fn main() {
    let c = mbfc_config::Loader::new()
        .overrides(std::env::args().skip(1))
        .allow_nonpassive(true)
        .load()
        .unwrap();
    let wall = WallGeometry::from_config(&c);
    for k in ControllerKind::ALL {
        let t0 = std::time::Instant::now();
        let tr = run_telerobotic(&c, k).unwrap();
        let el = t0.elapsed();
        let f = tr.figures(&wall);
        println!("{:?} ({:?})", f, el);
    }
    for k in ControllerKind::ALL {
        let tr = run_push(&c, k).unwrap();
        let f = tr.figures(&wall).with_push(&tr.samples, &wall);
        println!(
            "push {} y_dev={:?} v={:?} impact={:?} emin={:?}",
            f.controller, f.y_deviation_mm, f.impact_speed_mps, f.impact_time_s, f.energy_min_j
        );
    }
    for r in [0.5, 0.7, 0.9, 1.0, 1.01, 1.05, 1.2, 1.5] {
        println!("{:?}", run_passivity_1dof(&c, r));
    }
}
#[allow(dead_code)]
fn v() {}
