//! Range checks: each names the field, the value and the allowed range, so
//! a bad value is refused at load with a message a user can act on.
//!
//! The bounds are what a lab would accept for this kind of robot (a bench
//! arm of a few kilograms and links under a metre, driven at 0.1–10 kHz),
//! with room on both sides; their job is to catch typos and values that
//! overflow or exhaust the machine, not to second-guess an experiment.

use crate::ConfigError;

/// The longest an experiment (`mbfc experiment`, the default `mbfc run`
/// duration) may last, s: it keeps every tick in memory (a telerobotic
/// trace is 104 B a tick, four controllers at once), so 5 minutes at 1 kHz
/// is about 125 MB. `mbfc run --duration` is not bounded by this.
pub const MAX_EXPERIMENT_S: f64 = 300.0;
/// …and the most ticks it may have at a shorter control period.
pub const MAX_EXPERIMENT_TICKS: f64 = 300_000.0;
/// The longest a process may be asked to run (`--duration`) and the latest
/// a fault may be scheduled, s: a week, longer than any lab session, and
/// far inside what `std::time::Duration` and the nanosecond clocks hold.
pub const MAX_RUN_S: f64 = 7.0 * 86_400.0;
/// Timeouts and liveness deadlines, ms: a minute. Anything longer is not a
/// deadline any more, and a robot must not wait that long to stop.
pub const MAX_TIMEOUT_MS: f64 = 60_000.0;
/// Positions (starts, the wall, the workspace box), m: the arm reaches at
/// most 10 m (two links of at most 5 m).
pub const MAX_POSITION_M: f64 = 10.0;
/// Forces (desired, limits, spikes), N: beyond what a bench arm can push.
pub const MAX_FORCE_N: f64 = 10_000.0;
/// File names and directories in the configuration, bytes (PATH_MAX).
pub const MAX_PATH_BYTES: usize = 4096;
/// CPU numbers: Linux's CPU_SETSIZE.
pub const MAX_CPU: i64 = 1023;

/// A number for a message: integers without a fraction, others as Rust
/// prints them (1e-320 stays short).
pub(crate) fn num(x: f64) -> String {
    if x.is_finite() && x.fract() == 0.0 && x.abs() < 1e15 {
        format!("{}", x as i64)
    } else {
        format!("{x:?}")
    }
}

fn list(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| num(*x)).collect();
    format!("[{}]", items.join(", "))
}

fn bounds(lo: f64, hi: f64, unit: &str) -> String {
    let unit = if unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    };
    format!("must be in [{}, {}]{unit}", num(lo), num(hi))
}

/// `lo <= v <= hi` (a NaN is never in range).
pub(crate) fn range(field: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), ConfigError> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::invalid(field, num(v), &bounds(lo, hi, unit)))
    }
}

/// `range` with a reason appended (why the bound is what it is).
pub(crate) fn range_why(
    field: &str,
    v: f64,
    lo: f64,
    hi: f64,
    unit: &str,
    why: &str,
) -> Result<(), ConfigError> {
    range(field, v, lo, hi, unit).map_err(|_| {
        ConfigError::invalid(field, num(v), &format!("{} ({why})", bounds(lo, hi, unit)))
    })
}

/// Every component of a vector in `lo..=hi`.
pub(crate) fn each(
    field: &str,
    v: &[f64],
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<(), ConfigError> {
    if v.iter().all(|x| *x >= lo && *x <= hi) {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            list(v),
            &format!("each component {}", bounds(lo, hi, unit)),
        ))
    }
}

/// An integer in `lo..=hi`.
pub(crate) fn int<T>(field: &str, v: T, lo: i64, hi: i64, unit: &str) -> Result<(), ConfigError>
where
    T: Copy + std::fmt::Display + TryInto<i64>,
{
    let ok = v.try_into().is_ok_and(|x: i64| x >= lo && x <= hi);
    if ok {
        Ok(())
    } else {
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        Err(ConfigError::invalid(
            field,
            v,
            &format!("must be in [{lo}, {hi}]{unit}"),
        ))
    }
}

/// A unit vector (length 1 within 1e-6).
pub(crate) fn unit_vector(field: &str, v: [f64; 3]) -> Result<(), ConfigError> {
    let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if (norm - 1.0).abs() <= 1e-6 {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            list(&v),
            &format!("must be a unit vector (its length is {})", num(norm)),
        ))
    }
}

/// A path or name: not empty, at most `MAX_PATH_BYTES`, no NUL byte (the
/// kernel cannot take one).
pub(crate) fn path_text(field: &str, s: &str) -> Result<(), ConfigError> {
    if s.is_empty() || s.len() > MAX_PATH_BYTES || s.contains('\0') {
        let shown: String = s.chars().take(40).collect();
        let shown = if shown.len() < s.len() {
            format!("{shown:?}… ({} bytes)", s.len())
        } else {
            format!("{s:?}")
        };
        return Err(ConfigError::invalid(
            field,
            shown,
            &format!("must be 1 to {MAX_PATH_BYTES} bytes without NUL"),
        ));
    }
    Ok(())
}

/// A CPU number, or -1 for "any".
pub(crate) fn cpu(field: &str, v: i32) -> Result<(), ConfigError> {
    int(field, v, -1, MAX_CPU, "(a CPU number, or -1 for any)")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_field_the_value_and_the_range() {
        let e = range("arm.m2", 1e-320, 0.001, 1000.0, "kg")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "invalid config: `arm.m2` = 1e-320: must be in [0.001, 1000] kg"
        );
        let e = each("wall.point", &[1e308, 0.4], -10.0, 10.0, "m")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`wall.point` = [1e308, 0.4]"), "{e}");
        assert!(e.contains("[-10, 10] m"), "{e}");
        assert!(range("x", f64::NAN, 0.0, 1.0, "").is_err());
        assert!(range("x", 1.0, 0.0, 1.0, "").is_ok());
        let e = int(
            "rt.prefault_heap_kib",
            1_000_000_000_000usize,
            0,
            262_144,
            "KiB",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("1000000000000") && e.contains("[0, 262144] KiB"),
            "{e}"
        );
        assert!(int("big", u64::MAX, 0, 10, "").is_err(), "does not wrap");
        assert!(path_text("p", &"x".repeat(5000)).is_err());
        assert!(path_text("p", "a\0b").is_err());
        assert!(path_text("p", "runs").is_ok());
    }
}
