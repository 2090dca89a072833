use mbfc_scenario::*;
fn main() {
    let mut args = std::env::args().skip(1);
    let kind = ControllerKind::from_name(&args.next().unwrap()).unwrap();
    let every: usize = args.next().unwrap().parse().unwrap();
    let c = mbfc_config::Loader::new()
        .overrides(args)
        .allow_nonpassive(true)
        .load()
        .unwrap();
    let tr = run_telerobotic(&c, kind).unwrap();
    for s in tr.samples.iter().step_by(every) {
        println!(
            "{:.3} x=({:.4},{:.4}) xd=({:.3},{:.3}) fd=({:.3},{:.3}) fe=({:.3},{:.3}) E={:.5}",
            s.t, s.x[0], s.x[1], s.xd[0], s.xd[1], s.fd[0], s.fd[1], s.fe[0], s.fe[1], s.energy_j
        );
    }
}
