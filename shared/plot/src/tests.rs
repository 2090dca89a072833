use std::path::PathBuf;

use crate::common::{Canvas, Span, decimate, fmt_pow10, fmt_sig, fmt_tick};
use crate::*;

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

fn temp_png(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("mbfc-plot-test-{}-{name}.png", std::process::id()))
}

/// Reads the PNG back: signature, IHDR size, and the file size (rendered data compresses worse
/// than a blank image, so it is a cheap sign that something was drawn).
fn png_info(path: &Path) -> (u32, u32, usize) {
    let bytes = std::fs::read(path).expect("png written");
    assert_eq!(bytes[..8], PNG_SIGNATURE, "{} is not a PNG", path.display());
    assert_eq!(&bytes[12..16], b"IHDR");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    let _ = std::fs::remove_file(path);
    (w, h, bytes.len())
}

fn count(
    canvas: &Canvas,
    x: std::ops::Range<u32>,
    y: std::ops::Range<u32>,
    pred: impl Fn(Rgb) -> bool,
) -> usize {
    let mut n = 0;
    for yy in y {
        for xx in x.clone() {
            n += usize::from(pred(canvas.pixel(xx, yy)));
        }
    }
    n
}

fn all(canvas: &Canvas, pred: impl Fn(Rgb) -> bool) -> usize {
    count(canvas, 0..canvas.width, 0..canvas.height, pred)
}

fn is(c: Rgb) -> impl Fn(Rgb) -> bool {
    move |p| p == c
}

fn dark(p: Rgb) -> bool {
    p.0 < 90 && p.1 < 90 && p.2 < 90
}

fn step_panels(n: usize, points: usize) -> Vec<Panel> {
    (0..n)
        .map(|k| {
            let fd = (0..points)
                .map(|i| (i as f64 * 1e-3, if i > points / 4 { 10.0 } else { 0.0 }))
                .collect();
            let fe = (0..points)
                .map(|i| {
                    let t = i as f64 * 1e-3;
                    (
                        t,
                        10.0 * (1.0 - (-t * (k + 1) as f64).exp()) + (t * 40.0).sin() * 0.3,
                    )
                })
                .collect();
            Panel::new(
                format!("controller {k}"),
                "time [s]",
                "force [N]",
                vec![
                    Series::new("Fd", fd, PALETTE[0]).dashed(),
                    Series::new("Fe", fe, PALETTE[1]),
                ],
            )
        })
        .collect()
}

#[test]
fn time_panels_writes_png_of_the_announced_size() {
    let path = temp_png("fig6");
    let panels = step_panels(3, 8000);
    time_panels(&path, "Fig. 6", &panels, 900, 240).unwrap();
    let (w, h, size) = png_info(&path);
    assert_eq!((w, h), (900, time_panels_height(900, 3, 240)));

    // A blank figure of the same size, for scale.
    let blank = temp_png("fig6-blank");
    let flat = vec![
        Panel::new(
            "",
            "",
            "",
            vec![Series::new("", vec![(0.0, 0.0)], PALETTE[0])]
        );
        3
    ];
    time_panels(&blank, "", &flat, 900, 240).unwrap();
    let (_, _, blank_size) = png_info(&blank);
    assert!(
        size > blank_size * 2,
        "drawn {size} B vs nearly blank {blank_size} B"
    );
}

#[test]
fn time_panels_draw_series_colours_and_text() {
    let panels = step_panels(2, 8000);
    let c = time::render("mem", "Force tracking", &panels, 900, 240).unwrap();
    let red = all(&c, is(PALETTE[1]));
    let blue = all(&c, is(PALETTE[0]));
    // Two panels, each with a line across roughly 800 px, 2 px wide.
    assert!(red > 2 * 1200, "Fe pixels: {red}");
    assert!(blue > 2 * 500, "Fd (dashed) pixels: {blue}");
    let title_text = count(&c, 0..c.width, 0..36, dark);
    assert!(title_text > 100, "title pixels: {title_text}");
    // The y axis title is rotated text at the far left.
    let y_desc = count(&c, 0..30, 40..c.height, dark);
    assert!(y_desc > 50, "y label pixels: {y_desc}");
}

#[test]
fn time_panels_keep_spikes_of_long_logs() {
    // 10 minutes at 1 kHz with one single-sample spike: decimation must not lose it.
    let mut points: Vec<(f64, f64)> = (0..600_000).map(|i| (i as f64 * 1e-3, 0.0)).collect();
    points[300_123].1 = 5.0;
    points[0].1 = -1.0;
    let panel = Panel::new(
        "long",
        "time [s]",
        "v",
        vec![Series::new("v", points, PALETTE[2])],
    );
    let c = time::render("mem", "long", std::slice::from_ref(&panel), 1200, 300).unwrap();
    // The spike is a vertical line several tens of pixels tall.
    let green_rows = (0..c.height)
        .filter(|&y| count(&c, 0..c.width, y..y + 1, is(PALETTE[2])) > 0)
        .count();
    assert!(green_rows > 150, "rows touched by the series: {green_rows}");

    let path = temp_png("long");
    time_panels(&path, "long", &[panel], 1200, 300).unwrap();
    png_info(&path);
}

#[test]
fn time_panels_reject_empty_input() {
    let path = temp_png("empty");
    assert!(matches!(
        time_panels(&path, "t", &[], 800, 240),
        Err(PlotError::Empty(_))
    ));
    let no_series = Panel::new("p", "t", "y", vec![]);
    match time_panels(&path, "t", &[no_series], 800, 240) {
        Err(PlotError::Empty(m)) => assert!(m.contains("no series") && m.contains("empty"), "{m}"),
        other => panic!("expected Empty, got {other:?}"),
    }
    let nan = Series::new(
        "nan",
        vec![(f64::NAN, 1.0), (0.0, f64::INFINITY), (1.0, f64::NAN)],
        PALETTE[0],
    );
    let r = time_panels(
        &path,
        "t",
        &[Panel::new("p", "t", "y", vec![nan])],
        800,
        240,
    );
    assert!(matches!(r, Err(PlotError::Empty(_))), "{r:?}");
    assert!(!path.exists(), "no file for rejected input");
}

#[test]
fn nan_points_are_skipped_and_constant_series_still_plot() {
    let mut pts: Vec<(f64, f64)> = (0..100).map(|i| (f64::from(i), 3.0)).collect();
    pts[10] = (10.0, f64::NAN);
    pts[20] = (f64::NEG_INFINITY, 3.0);
    let panel = Panel::new("const", "t", "y", vec![Series::new("c", pts, PALETTE[3])]);
    let c = time::render("mem", "", &[panel], 800, 240).unwrap();
    assert!(all(&c, is(PALETTE[3])) > 800, "a constant line is drawn");

    let single = Panel::new(
        "one point",
        "t",
        "y",
        vec![Series::new("c", vec![(2.0, 2.0)], PALETTE[3])],
    );
    assert!(time::render("mem", "", &[single], 800, 240).is_ok());
}

#[test]
fn xy_paths_are_drawn_at_equal_aspect() {
    // A 2 m × 1 m rectangle must come out twice as wide as tall, whatever the image shape.
    let rect = vec![(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (0.0, 1.0), (0.0, 0.0)];
    for (w, h) in [(900, 700), (600, 800)] {
        // No label: a legend sample in the series colour would stretch the measured box.
        let s = [Series::new("", rect.clone(), PALETTE[4])];
        let labels = xy::Labels {
            title: "aspect",
            x: "x [m]",
            y: "y [m]",
        };
        let c = xy::render("mem", labels, &s, &[], w, h).unwrap();
        let (mut x0, mut x1, mut y0, mut y1) = (u32::MAX, 0, u32::MAX, 0);
        for y in 0..c.height {
            for x in 0..c.width {
                // The start marker on (0, 0) adds a few pixels; the tolerance covers it.
                if c.pixel(x, y) == PALETTE[4] {
                    x0 = x0.min(x);
                    x1 = x1.max(x);
                    y0 = y0.min(y);
                    y1 = y1.max(y);
                }
            }
        }
        let ratio = f64::from(x1 - x0) / f64::from(y1 - y0);
        assert!(
            (ratio - 2.0).abs() < 0.06,
            "{w}x{h}: box drawn {}x{} px",
            x1 - x0,
            y1 - y0
        );
    }
}

#[test]
fn xy_paths_draw_obstacles_markers_and_write_png() {
    let path = temp_png("fig7");
    let s: Vec<Series> = (0..3)
        .map(|k| {
            let pts = (0..50_000)
                .map(|i| (0.2 + 0.3 * f64::from(i) / 50_000.0, 0.1 * f64::from(k)))
                .collect();
            Series::new(format!("path {k}"), pts, PALETTE[k as usize + 2])
        })
        .collect();
    let wall = [((0.5, -0.1), (0.5, 0.4))];
    xy_paths(&path, "Fig. 7", "x [m]", "y [m]", &s, &wall, 800, 600).unwrap();
    let (w, h, _) = png_info(&path);
    assert_eq!((w, h), (800, 600));

    let labels = xy::Labels {
        title: "Fig. 7",
        x: "x [m]",
        y: "y [m]",
    };
    let c = xy::render("mem", labels, &s, &wall, 800, 600).unwrap();
    assert!(all(&c, is((70, 70, 70))) > 300, "wall drawn");
    for k in 0..3 {
        assert!(all(&c, is(PALETTE[k + 2])) > 500, "path {k} drawn");
    }
}

#[test]
fn xy_paths_reject_empty_input() {
    let path = temp_png("xy-empty");
    let r = xy_paths(&path, "t", "x", "y", &[], &[], 800, 600);
    assert!(matches!(r, Err(PlotError::Empty(_))), "{r:?}");
    let nan = [Series::new("nan", vec![(f64::NAN, f64::NAN)], PALETTE[0])];
    let r = xy_paths(
        &path,
        "t",
        "x",
        "y",
        &nan,
        &[((0.0, 0.0), (1.0, 1.0))],
        800,
        600,
    );
    assert!(matches!(r, Err(PlotError::Empty(_))), "{r:?}");
    // Non-finite obstacles are ignored rather than poisoning the ranges.
    let ok = [Series::new("p", vec![(0.0, 0.0), (1.0, 1.0)], PALETTE[0])];
    assert!(
        xy::render(
            "mem",
            xy::Labels {
                title: "",
                x: "",
                y: ""
            },
            &ok,
            &[((f64::NAN, 0.0), (1.0, 1.0))],
            800,
            600
        )
        .is_ok()
    );
}

fn latency_buckets() -> Vec<Bucket> {
    let mut b: Vec<Bucket> = (1..=100)
        .map(|u| Bucket {
            upper: f64::from(u),
            count: 0,
        })
        .collect();
    for (i, bucket) in b.iter_mut().enumerate() {
        bucket.count = match i {
            15..=25 => 50_000,
            26..=60 => 40,
            _ => 0,
        };
    }
    b.push(Bucket {
        upper: 1000.0,
        count: 3,
    });
    b.push(Bucket {
        upper: 2500.0,
        count: 1,
    });
    b
}

#[test]
fn latency_histogram_writes_png() {
    let path = temp_png("latency");
    let markers = vec![
        ("p50".to_string(), 21.0),
        ("p99".to_string(), 80.0),
        ("p99.9".to_string(), 900.0),
        ("max".to_string(), 2100.0),
    ];
    latency_histogram(
        &path,
        "latency",
        "µs",
        &latency_buckets(),
        &markers,
        1000,
        500,
    )
    .unwrap();
    let (w, h, _) = png_info(&path);
    assert_eq!((w, h), (1000, 500));
}

#[test]
fn latency_histogram_shows_single_counts_and_markers() {
    let markers = vec![("p50".to_string(), 21.0), ("max".to_string(), 2100.0)];
    let c = histogram::render(
        "mem",
        "latency",
        "µs",
        &latency_buckets(),
        &markers,
        1000,
        500,
    )
    .unwrap();
    // The tail buckets (count 3 and 1) lie right of the middle on the log value axis.
    let right_bars = count(&c, c.width / 2..c.width, 0..c.height, is(PALETTE[0]));
    assert!(right_bars > 100, "tail bars drawn: {right_bars}");
    assert!(all(&c, is(PALETTE[1])) > 200, "p50 marker line and label");
    assert!(all(&c, is(PALETTE[2])) > 200, "max marker line and label");

    let one = [Bucket {
        upper: 10.0,
        count: 1,
    }];
    let c = histogram::render("mem", "one", "µs", &one, &[], 800, 400).unwrap();
    assert!(
        all(&c, is(PALETTE[0])) > 100,
        "a single count is a visible bar"
    );
}

#[test]
fn latency_histogram_axis_choice() {
    let b = |upper: f64, count: u64| Bucket { upper, count };
    let log = |buckets: &[Bucket], markers: &[(String, f64)]| {
        histogram::log_value_axis(buckets, markers).unwrap()
    };
    let narrow = [b(10.0, 5), b(20.0, 7)];
    // Two buckets a factor 2 apart: a linear value axis.
    assert!(!log(&narrow, &[]), "linear expected");
    // A tail three decades out (more than LOG_X_RATIO = 100): a log value axis.
    let wide = [b(10.0, 5), b(20.0, 7), b(5000.0, 1)];
    assert!(log(&wide, &[]), "log expected");
    // Just inside two decades stays linear, just past them is log.
    assert!(!log(&[b(1.0, 1), b(99.0, 1)], &[]), "linear expected");
    assert!(log(&[b(1.0, 1), b(101.0, 1)], &[]), "log expected");
    // A marker counts towards the spread: a far max widens the axis to log.
    let far = [("max".to_string(), 3000.0)];
    assert!(log(&narrow, &far), "log expected");
    // A span reaching zero has no log axis, however wide.
    assert!(!log(&[b(0.0, 3), b(5000.0, 1)], &[]), "linear expected");
    // Non-finite markers are ignored: the narrow buckets keep their linear axis.
    let nan = [
        ("max".to_string(), f64::NAN),
        ("inf".to_string(), f64::INFINITY),
    ];
    assert!(!log(&narrow, &nan), "linear expected");
    assert!(histogram::render("mem", "", "µs", &narrow, &nan, 800, 400).is_ok());
    assert!(histogram::render("mem", "", "", &wide, &[], 800, 400).is_ok());
}

#[test]
fn latency_histogram_rejects_empty_input() {
    let path = temp_png("hist-empty");
    assert!(matches!(
        latency_histogram(&path, "t", "µs", &[], &[], 800, 400),
        Err(PlotError::Empty(_))
    ));
    let zero = [
        Bucket {
            upper: 1.0,
            count: 0,
        },
        Bucket {
            upper: f64::NAN,
            count: 9,
        },
    ];
    assert!(matches!(
        latency_histogram(&path, "t", "µs", &zero, &[], 800, 400),
        Err(PlotError::Empty(_))
    ));
}

const STATES: [&str; 5] = ["Init", "Standby", "Enabled", "Fault", "SafeStop"];

#[test]
fn state_timeline_writes_png_with_rows_and_labels() {
    let changes = [(0.0, 0), (0.5, 1), (1.0, 2), (6.5, 3), (6.51, 4)];
    let path = temp_png("states");
    state_timeline(&path, "Supervisor", &changes, 10.0, &STATES, 1000, 320).unwrap();
    let (w, h, _) = png_info(&path);
    assert_eq!((w, h), (1000, 320));

    let c = timeline::render("mem", "Supervisor", &changes, 10.0, &STATES, 1000, 320).unwrap();
    // Bars are blended, so look for their hue rather than the exact palette colour.
    let greenish = all(&c, |p| p.1 > 150 && p.0 < 120 && p.2 < 120);
    assert!(greenish > 2000, "Enabled bar: {greenish}");
    // The 10 ms Fault is still visible (orange-ish).
    let orange = all(&c, |p| p.0 > 200 && p.1 > 100 && p.1 < 180 && p.2 < 100);
    assert!(orange > 20, "short Fault bar: {orange}");
    // State names are drawn as y tick labels left of the axis.
    assert!(count(&c, 0..70, 40..c.height - 60, dark) > 100);
}

#[test]
fn state_timeline_rejects_bad_input() {
    let path = temp_png("states-bad");
    assert!(matches!(
        state_timeline(&path, "", &[], 1.0, &STATES, 800, 300),
        Err(PlotError::Empty(_))
    ));
    assert!(matches!(
        state_timeline(&path, "", &[(0.0, 0)], 1.0, &[], 800, 300),
        Err(PlotError::Empty(_))
    ));
    assert!(matches!(
        state_timeline(&path, "", &[(f64::NAN, 0)], 1.0, &STATES, 800, 300),
        Err(PlotError::Empty(_))
    ));
    match state_timeline(&path, "", &[(0.0, 7)], 1.0, &STATES, 800, 300) {
        Err(PlotError::Draw(m)) => assert!(m.contains("state index 7"), "{m}"),
        other => panic!("expected Draw, got {other:?}"),
    }
    // A single change with no time after it, and a NaN end, still plot.
    assert!(timeline::render("mem", "", &[(3.0, 2)], f64::NAN, &STATES, 800, 300).is_ok());
}

#[test]
fn io_errors_name_the_file() {
    let panels = step_panels(1, 100);
    let missing = std::env::temp_dir()
        .join("mbfc-plot-no-such-dir")
        .join("x.png");
    match time_panels(&missing, "t", &panels, 800, 240) {
        Err(e @ PlotError::Io { .. }) => {
            assert!(e.to_string().contains("mbfc-plot-no-such-dir"), "{e}")
        }
        other => panic!("expected Io, got {other:?}"),
    }
    let not_png = temp_png("x").with_extension("jpg");
    assert!(matches!(
        time_panels(&not_png, "t", &panels, 800, 240),
        Err(PlotError::Io { .. })
    ));
    let e = time_panels(&temp_png("tiny"), "t", &panels, 10, 10).unwrap_err();
    assert!(
        matches!(e, PlotError::Draw(_)) && e.to_string().contains("tiny"),
        "{e}"
    );
    let e = time_panels(&temp_png("empty-name"), "t", &[], 800, 240).unwrap_err();
    assert!(e.to_string().contains("empty-name"), "{e}");
}

#[test]
fn decimation_keeps_extremes_and_order() {
    let mut pts: Vec<(f64, f64)> = (0..100_000)
        .map(|i| (f64::from(i), (f64::from(i) * 0.01).sin()))
        .collect();
    pts[54_321].1 = 9.0;
    pts[77_777].1 = -9.0;
    pts[100].1 = f64::NAN;
    let x = Span {
        lo: 0.0,
        hi: 99_999.0,
    };
    let d = decimate(&pts, x, 500);
    assert!(d.len() <= 4 * 502, "{}", d.len());
    assert!(d.contains(&(54_321.0, 9.0)) && d.contains(&(77_777.0, -9.0)));
    assert!(d.windows(2).all(|w| w[0].0 <= w[1].0), "order kept");
    assert!(d.iter().all(|p| p.1.is_finite()));
    // Short series are passed through untouched.
    assert_eq!(decimate(&pts[..50], x, 500).len(), 50);
}

#[test]
fn tick_and_value_formatting() {
    assert_eq!(fmt_tick(0.30000000000000004, 0.1), "0.3");
    assert_eq!(fmt_tick(-1e-17, 0.5), "0.0");
    assert_eq!(fmt_tick(15.0, 5.0), "15");
    assert_eq!(fmt_tick(0.25, 0.05), "0.25");
    assert_eq!(fmt_tick(-2.5e-6, 5e-7), "-2.5e-6");
    assert_eq!(fmt_tick(1.5e7, 5e6), "1.5e7");
    assert_eq!(fmt_tick(2e7, 5e6), "2.0e7");
    assert_eq!(fmt_sig(21.0), "21");
    assert_eq!(fmt_sig(0.125), "0.125");
    assert_eq!(fmt_sig(2100.0), "2100");
    assert_eq!(fmt_sig(1.5e7), "1.5e7");
    assert_eq!(fmt_pow10(1000.0), "10³");
    assert_eq!(fmt_pow10(1.0), "10⁰");
    assert_eq!(fmt_pow10(0.01), "10⁻²");
    assert_eq!(fmt_pow10(20.0), "20");
}

#[test]
fn spans_pad_degenerate_ranges() {
    let s = Span { lo: 3.0, hi: 3.0 }.padded(0.05);
    assert!(s.lo < 3.0 && s.hi > 3.0);
    let z = Span { lo: 0.0, hi: 0.0 }.non_degenerate();
    assert_eq!((z.lo, z.hi), (-1.0, 1.0));
    assert!(
        Span {
            lo: -f64::MAX,
            hi: f64::MAX
        }
        .check("x.png", "y")
        .is_err()
    );
}
