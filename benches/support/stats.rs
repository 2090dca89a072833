//! Summaries the benchmarks print: a figure's median and range over rounds.

/// (median, min, max) of the finite values.
pub fn median_range(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    };
    (median, v[0], v[n - 1])
}

/// "median [min, max]", two decimals below 10 and one above; "-" for none.
pub fn cell((median, lo, hi): (f64, f64, f64)) -> String {
    if median.is_nan() {
        return "-".to_string();
    }
    let digits = if median.abs() < 10.0 { 2 } else { 1 };
    format!("{median:.digits$} [{lo:.digits$}, {hi:.digits$}]")
}
