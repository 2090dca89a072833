//! Master motion profiles: where the operator's hand is at master time t.

use mbfc_config::MasterConfig;
use mbfc_scenario::PaperProfile;
use std::path::Path;

/// The master works in the base frame's x, y, z (a planar task's z stays 0).
type V3 = mbfc_control::Vector3<f64>;

#[derive(Debug, Clone)]
pub enum Profile {
    /// The paper's: cosine ramp up, cruise, ramp down (PLANT.md).
    Paper(PaperProfile<3>),
    /// Stay where the slave was at enable.
    Hold(V3),
    /// Oscillate along a direction.
    Sine {
        start: V3,
        direction: V3,
        amplitude: f64,
        hz: f64,
    },
    /// Recorded samples (t, x, y), linearly interpolated; velocity from the slopes.
    Csv(Vec<(f64, V3)>),
}

/// A profile that cannot be read or evaluated; the message names the profile (and its file).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct ProfileError(pub String);

impl Profile {
    /// `name` is paper | hold | sine | csv:FILE; `start` is the slave's position at enable.
    pub fn parse(name: &str, m: &MasterConfig, start: V3) -> Result<Profile, ProfileError> {
        Ok(match name {
            "paper" => Profile::Paper(PaperProfile::from_master(m, start)),
            "hold" => Profile::Hold(start),
            "sine" => Profile::Sine {
                start,
                direction: V3::new(m.direction[0], m.direction[1], m.direction[2]),
                amplitude: m.sine_amplitude_m,
                hz: m.sine_hz,
            },
            other => match other.strip_prefix("csv:") {
                Some(file) => Profile::Csv(read_csv(Path::new(file))?),
                None => {
                    return Err(ProfileError(format!(
                        "unknown profile {other:?}: use paper, hold, sine or csv:FILE"
                    )));
                }
            },
        })
    }

    /// Position and velocity at master time t.
    pub fn at(&self, t: f64) -> (V3, V3) {
        match self {
            Profile::Paper(p) => p.at(t),
            Profile::Hold(x) => (*x, V3::zeros()),
            Profile::Sine {
                start,
                direction,
                amplitude,
                hz,
            } => {
                let w = std::f64::consts::TAU * hz;
                (
                    start + direction * (amplitude * (w * t).sin()),
                    direction * (amplitude * w * (w * t).cos()),
                )
            }
            Profile::Csv(samples) => {
                let i = samples.partition_point(|(ts, _)| *ts <= t);
                if i == 0 {
                    return (samples[0].1, V3::zeros());
                }
                if i == samples.len() {
                    return (samples[i - 1].1, V3::zeros());
                }
                let (t0, x0) = samples[i - 1];
                let (t1, x1) = samples[i];
                let v = (x1 - x0) / (t1 - t0);
                (x0 + v * (t - t0), v)
            }
        }
    }
}

fn read_csv(path: &Path) -> Result<Vec<(f64, V3)>, ProfileError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        ProfileError(format!(
            "cannot read master profile {}: {e}",
            path.display()
        ))
    })?;
    let mut out: Vec<(f64, V3)> = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty()
            || line.starts_with('#')
            || (n == 0 && line.chars().any(|c| c.is_alphabetic()))
        {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let num = |i: usize| -> Result<f64, ProfileError> {
            fields
                .get(i)
                .and_then(|f| f.parse::<f64>().ok())
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    ProfileError(format!(
                        "{}:{}: expected t,x,y numbers, got {line:?}",
                        path.display(),
                        n + 1
                    ))
                })
        };
        let (t, x, y) = (num(0)?, num(1)?, num(2)?);
        if out.last().is_some_and(|(tl, _)| t <= *tl) {
            return Err(ProfileError(format!(
                "{}:{}: times must increase",
                path.display(),
                n + 1
            )));
        }
        out.push((t, V3::new(x, y, 0.0)));
    }
    if out.len() < 2 {
        return Err(ProfileError(format!(
            "{}: needs at least two samples",
            path.display()
        )));
    }
    Ok(out)
}
