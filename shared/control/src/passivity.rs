//! Passivity tools: the model-selection check Mr − M ⪰ 0 (paper §IV), the
//! reach interval of a point-mass model, and the Hannaford–Ryu passivity
//! observer with aligned samples.

use crate::dynamics::{ArmDynamics, PlanarArm2};
use crate::model::{PointMassModel, ReferenceModel};
use nalgebra::{SMatrix, SVector, Vector2};

/// Smallest eigenvalue of Mr − M at (q, q̇): ≥ 0 means the model is heavy
/// enough here for the loop to be passive.
pub fn min_eig_mr_minus_m<A, R, const N: usize, const D: usize>(
    arm: &A,
    model: &R,
    q: &SVector<f64, N>,
) -> f64
where
    A: ArmDynamics<N, D>,
    R: ReferenceModel<N, D>,
{
    let (mr, _) = model.matrices(arm, q, &SVector::zeros());
    let diff: SMatrix<f64, N, N> = mr - arm.mass(q);
    // Symmetrize: Mr is symmetric in exact arithmetic.
    let sym = (diff + diff.transpose()) * 0.5;
    symmetric_min_eigenvalue(sym)
}

/// Smallest eigenvalue of a symmetric matrix by cyclic Jacobi rotations
/// (fixed size, no allocation; nalgebra's solver needs bounds a const-generic
/// N cannot name).
pub fn symmetric_min_eigenvalue<const N: usize>(mut a: SMatrix<f64, N, N>) -> f64 {
    for _sweep in 0..64 {
        let mut off = 0.0;
        for p in 0..N {
            for q in p + 1..N {
                off += a[(p, q)] * a[(p, q)];
            }
        }
        if off <= 1e-30 * (1.0 + a.norm_squared()) {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                let apq = a[(p, q)];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[(q, q)] - a[(p, p)]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // a ← Gᵀ a G with the rotation G in the (p, q) plane.
                for k in 0..N {
                    let akp = a[(k, p)];
                    let akq = a[(k, q)];
                    a[(k, p)] = c * akp - s * akq;
                    a[(k, q)] = s * akp + c * akq;
                }
                for k in 0..N {
                    let apk = a[(p, k)];
                    let aqk = a[(q, k)];
                    a[(p, k)] = c * apk - s * aqk;
                    a[(q, k)] = s * apk + c * aqk;
                }
            }
        }
    }
    (0..N).map(|i| a[(i, i)]).fold(f64::INFINITY, f64::min)
}

/// The interval of reach (distance of the tip from the base) over which a
/// point-mass model of mass `mass` is passive on the planar arm, found by a
/// scan and refined by bisection. `None` if it is passive nowhere.
///
/// For a planar 2R arm Mr − M depends on q2 alone, so reach is the one
/// variable that matters.
pub fn point_mass_passive_reach(arm: &PlanarArm2, mass: f64) -> Option<(f64, f64)> {
    let model = PointMassModel { mass };
    let margin = |reach: f64| -> f64 {
        match arm.elbow_angle_for_reach(reach) {
            Some(q2) => min_eig_mr_minus_m(arm, &model, &Vector2::new(0.0, q2)),
            None => f64::NEG_INFINITY,
        }
    };
    let lo_end = (arm.l1 - arm.l2).abs();
    let hi_end = arm.l1 + arm.l2;
    const SAMPLES: usize = 2000;
    let step = (hi_end - lo_end) / SAMPLES as f64;
    // The longest run of passive samples.
    let (mut best, mut run_start): (Option<(usize, usize)>, Option<usize>) = (None, None);
    for i in 1..SAMPLES {
        let passive = margin(lo_end + i as f64 * step) >= 0.0;
        match (passive, run_start) {
            (true, None) => run_start = Some(i),
            (false, Some(s)) => {
                if best.is_none_or(|(bs, be)| i - 1 - s > be - bs) {
                    best = Some((s, i - 1));
                }
                run_start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = run_start
        && best.is_none_or(|(bs, be)| SAMPLES - 1 - s > be - bs)
    {
        best = Some((s, SAMPLES - 1));
    }
    let (s, e) = best?;
    let refine = |mut inside: f64, mut outside: f64| {
        for _ in 0..50 {
            let mid = 0.5 * (inside + outside);
            if margin(mid) >= 0.0 {
                inside = mid;
            } else {
                outside = mid;
            }
        }
        inside
    };
    let lo = refine(lo_end + s as f64 * step, lo_end + (s - 1) as f64 * step);
    let hi = refine(lo_end + e as f64 * step, lo_end + (e + 1) as f64 * step);
    Some((lo, hi))
}

/// How to pair a port's force and velocity samples so that both describe the
/// same interval. The velocity is a backward difference: ẋ(k) is the mean
/// velocity over ticks k−1..k.
///
/// - A command held over tick k (zero-order hold), like Fd(k), did its work
///   over k..k+1: it pairs with ẋ(k+1), so `force_lag = velocity_lag + 1`.
/// - A sensor force sampled at an instant, `L` ticks late, describes the
///   interval k−L−1..k−L by the mean of two samples (`average_force`), which
///   pairs with ẋ(k−L): `velocity_lag = L`.
///
/// [`PortAlignment::for_latency`] gives both for a sensor latency L, so every
/// port describes the same interval and the energy agrees with a continuous
/// audit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PortAlignment {
    /// Ticks the force sample is delayed by before it pairs with a velocity.
    pub force_lag: usize,
    /// Ticks the velocity sample is delayed by.
    pub velocity_lag: usize,
    /// Use the mean of this and the previous force sample (trapezoid).
    pub average_force: bool,
}

impl PortAlignment {
    /// (command port, sensor port) alignment for a force sensor `latency` ticks late.
    pub fn for_latency(latency: usize) -> (PortAlignment, PortAlignment) {
        (
            PortAlignment {
                force_lag: latency + 1,
                velocity_lag: latency,
                average_force: false,
            },
            PortAlignment {
                force_lag: 0,
                velocity_lag: latency,
                average_force: true,
            },
        )
    }
}

/// The largest lag a port can be aligned by.
pub const MAX_LAG: usize = 8;

#[derive(Debug, Clone, Copy)]
struct DelayLine<const D: usize> {
    buf: [SVector<f64, D>; MAX_LAG + 2],
    head: usize,
}

impl<const D: usize> DelayLine<D> {
    fn new() -> Self {
        DelayLine {
            buf: [SVector::zeros(); MAX_LAG + 2],
            head: 0,
        }
    }

    /// Push `v`, return the value pushed `lag` samples ago (zero before that).
    fn push(&mut self, v: SVector<f64, D>, lag: usize) -> SVector<f64, D> {
        self.head = (self.head + 1) % (MAX_LAG + 2);
        self.buf[self.head] = v;
        self.get(lag)
    }

    fn get(&self, lag: usize) -> SVector<f64, D> {
        self.buf[(self.head + MAX_LAG + 2 - lag) % (MAX_LAG + 2)]
    }
}

#[derive(Debug, Clone, Copy)]
struct Port<const D: usize> {
    align: PortAlignment,
    force: DelayLine<D>,
    velocity: DelayLine<D>,
}

/// Hannaford–Ryu passivity observer over `P` ports of dimension `D`:
/// `E(n) = T Σ_k Σ_p f_p(k) · v_p(k)`, the energy that has flowed into the
/// observed system. A passive system started at rest keeps E ≥ 0.
///
/// Sign convention: each port's force is the force applied *to* the observed
/// system. For a robot seen as a two-port, port 1 is (Fd, ẋ) and port 2 is
/// (−Fe, ẋ), Fe being the force the robot applies to its environment.
#[derive(Debug, Clone, Copy)]
pub struct PassivityObserver<const P: usize, const D: usize> {
    dt: f64,
    energy: f64,
    min_energy: f64,
    ports: [Port<D>; P],
}

impl<const P: usize, const D: usize> PassivityObserver<P, D> {
    /// Lags above [`MAX_LAG`] are clamped to it.
    pub fn new(dt: f64, alignment: [PortAlignment; P]) -> Self {
        let ports = alignment.map(|a| Port {
            align: PortAlignment {
                force_lag: a.force_lag.min(MAX_LAG),
                velocity_lag: a.velocity_lag.min(MAX_LAG),
                average_force: a.average_force,
            },
            force: DelayLine::new(),
            velocity: DelayLine::new(),
        });
        PassivityObserver {
            dt,
            energy: 0.0,
            min_energy: 0.0,
            ports,
        }
    }

    /// Add one sample per port (force, velocity) and return the energy so far.
    pub fn observe(&mut self, samples: &[(SVector<f64, D>, SVector<f64, D>); P]) -> f64 {
        let mut power = 0.0;
        for (port, (f, v)) in self.ports.iter_mut().zip(samples.iter()) {
            let mut f = port.force.push(*f, port.align.force_lag);
            if port.align.average_force {
                f = (f + port.force.get(port.align.force_lag + 1)) * 0.5;
            }
            let v = port.velocity.push(*v, port.align.velocity_lag);
            power += f.dot(&v);
        }
        self.energy += self.dt * power;
        self.min_energy = self.min_energy.min(self.energy);
        self.energy
    }

    /// The energy that has entered the ports so far, J.
    pub fn energy(&self) -> f64 {
        self.energy
    }

    /// The lowest energy seen so far, J (negative: the system produced energy).
    pub fn min_energy(&self) -> f64 {
        self.min_energy
    }

    /// Start again from zero energy, with the same alignment.
    pub fn reset(&mut self) {
        *self = Self::new(self.dt, self.ports.map(|p| p.align));
    }
}

/// The one-port observer on scalar (force, velocity) pairs.
pub type OnePortObserver = PassivityObserver<1, 1>;
/// The robot as a two-port in the plane: (Fd, ẋ) and (−Fe, ẋ).
pub type TwoPortObserver2 = PassivityObserver<2, 2>;
