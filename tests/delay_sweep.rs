//! `mbfc experiment delay-sweep` through the binary: every round trip with
//! TDPA off and on, as JSON, and the Fig. 6-style plot.

mod common;

use common::{run_mbfc, scratch_dir};
use serde_json::Value;

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

#[test]
fn delay_sweep_shows_the_hand_diverge_without_tdpa_and_hold_with_it() {
    let dir = scratch_dir("delay-sweep");
    let plot = dir.join("sweep.png");
    let plot_s = plot.to_string_lossy().to_string();
    let out = run_mbfc(&[
        "experiment",
        "delay-sweep",
        "--controller",
        "point-mass",
        "--json",
        "--plot",
        &plot_s,
        "--set",
        "master.hand=\"impedance\"",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<Value> = serde_json::from_slice(&out.stdout).expect("JSON array");
    assert_eq!(rows.len(), 7 * 2, "7 round trips, TDPA off and on");
    let row = |rt: f64, tdpa: bool| {
        rows.iter()
            .find(|r| f(r, "round_trip_ms") == rt && r["tdpa"] == tdpa)
            .unwrap_or_else(|| panic!("no row for {rt} ms, tdpa {tdpa}"))
    };
    for rt in [0.0, 20.0, 40.0, 100.0, 200.0, 400.0, 1000.0] {
        let on = row(rt, true);
        assert_eq!(f(on, "contact_breaks_after_2s"), 0.0, "{rt} ms: {on}");
        assert!(f(on, "peak_fe_n") <= 150.0, "{rt} ms: {on}");
        assert!(f(on, "channel_margin_min_j") >= -1e-9, "{rt} ms: {on}");
        assert_eq!(on["hand"], "impedance");
    }
    let off = row(100.0, false);
    assert!(
        f(off, "contact_breaks_after_1s") >= 10.0,
        "the hand at 100 ms without TDPA: {off}"
    );
    assert!(f(off, "channel_margin_min_j") < -1.0, "{off}");
    let png = std::fs::read(&plot).expect("plot written");
    assert_eq!(&png[1..4], b"PNG");

    // The table names the columns and the configuration held fixed.
    let table = run_mbfc(&["experiment", "delay-sweep", "--controller", "matched"]);
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(table.status.success());
    assert!(
        text.contains("round trip swept") && text.contains("W min"),
        "{text}"
    );
    assert_eq!(
        text.lines().filter(|l| l.starts_with("matched")).count(),
        14
    );
}
