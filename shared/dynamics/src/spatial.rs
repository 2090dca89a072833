//! Featherstone's spatial algebra, in the base frame, angular part first.
//!
//! Everything is expressed in the base frame about its origin O (not in each
//! body's frame): the motion subspaces are then the columns of the body
//! Jacobians as they are, and the composite quantities of the CRBA and of
//! the Coriolis matrix are plain sums.

use nalgebra::{Matrix3, Vector3};

/// A spatial motion vector (twist) at the base origin: angular velocity
/// `ang` and the velocity `lin` of the body point that is at O.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    /// Angular part ω.
    pub ang: Vector3<f64>,
    /// Linear part: velocity of the point at the base origin.
    pub lin: Vector3<f64>,
}

/// A spatial force vector (wrench) at the base origin: moment `ang` about O
/// and force `lin`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Force {
    /// Moment about the base origin.
    pub ang: Vector3<f64>,
    /// Force.
    pub lin: Vector3<f64>,
}

impl Motion {
    /// The zero motion.
    pub const ZERO: Motion = Motion {
        ang: Vector3::new(0.0, 0.0, 0.0),
        lin: Vector3::new(0.0, 0.0, 0.0),
    };

    /// Motion cross product `self × m` (the derivative of a motion vector
    /// fixed in a body moving with `self`).
    #[inline(always)]
    pub fn cross(&self, m: &Motion) -> Motion {
        Motion {
            ang: self.ang.cross(&m.ang),
            lin: self.ang.cross(&m.lin) + self.lin.cross(&m.ang),
        }
    }

    /// Force cross product `self ×* f`.
    #[inline(always)]
    pub fn cross_force(&self, f: &Force) -> Force {
        Force {
            ang: self.ang.cross(&f.ang) + self.lin.cross(&f.lin),
            lin: self.ang.cross(&f.lin),
        }
    }

    /// `self * s`.
    #[inline(always)]
    pub fn scale(&self, s: f64) -> Motion {
        Motion {
            ang: self.ang * s,
            lin: self.lin * s,
        }
    }

    /// `self + other`.
    #[inline(always)]
    pub fn add(&self, o: &Motion) -> Motion {
        Motion {
            ang: self.ang + o.ang,
            lin: self.lin + o.lin,
        }
    }

    /// The velocity of the body point at `p` (base frame).
    #[inline(always)]
    pub fn point_velocity(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.lin + self.ang.cross(p)
    }
}

impl Force {
    /// The zero force.
    pub const ZERO: Force = Force {
        ang: Vector3::new(0.0, 0.0, 0.0),
        lin: Vector3::new(0.0, 0.0, 0.0),
    };

    /// The power pairing `f · m`.
    #[inline(always)]
    pub fn dot(&self, m: &Motion) -> f64 {
        self.ang.dot(&m.ang) + self.lin.dot(&m.lin)
    }

    /// `self + other`.
    #[inline(always)]
    pub fn add(&self, o: &Force) -> Force {
        Force {
            ang: self.ang + o.ang,
            lin: self.lin + o.lin,
        }
    }

    /// `(self − other) / 2` and `(self + other) / 2`, the halves the Coriolis
    /// matrix needs.
    #[inline(always)]
    pub fn half_diff(&self, o: &Force) -> Force {
        Force {
            ang: (self.ang - o.ang) * 0.5,
            lin: (self.lin - o.lin) * 0.5,
        }
    }
}

/// A spatial inertia about the base origin in compact form: mass `m`,
/// first moment `h = m c` and rotational inertia `i` about O.
///
/// As a 6×6 matrix it is `[[i, ĥ], [ĥᵀ, m 1]]`. The same form holds its
/// time derivative (with `m = 0`), and both are linear in (m, h, i), so the
/// composite sums of the algorithms stay 10 numbers each.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertia {
    /// Mass, kg.
    pub m: f64,
    /// First moment m·c about O, kg m.
    pub h: Vector3<f64>,
    /// Rotational inertia about O, kg m² (symmetric).
    pub i: Matrix3<f64>,
}

impl Default for Inertia {
    fn default() -> Self {
        Inertia::ZERO
    }
}

impl Inertia {
    /// No mass.
    pub const ZERO: Inertia = Inertia {
        m: 0.0,
        h: Vector3::new(0.0, 0.0, 0.0),
        i: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// A body of mass `m` with its centre of mass at `c` and rotational
    /// inertia `ic` about the centre of mass (both in the base frame).
    #[inline(always)]
    pub fn from_com(m: f64, c: &Vector3<f64>, ic: &Matrix3<f64>) -> Inertia {
        let h = c * m;
        // Parallel axes: i_O = i_c + m (|c|² 1 − c cᵀ).
        let mut i = *ic - h * c.transpose();
        let d = h.dot(c);
        i[(0, 0)] += d;
        i[(1, 1)] += d;
        i[(2, 2)] += d;
        Inertia { m, h, i }
    }

    /// `self · v`.
    #[inline(always)]
    pub fn mul(&self, v: &Motion) -> Force {
        Force {
            ang: self.i * v.ang + self.h.cross(&v.lin),
            lin: v.lin * self.m - self.h.cross(&v.ang),
        }
    }

    /// `self + other`.
    #[inline(always)]
    pub fn add(&self, o: &Inertia) -> Inertia {
        Inertia {
            m: self.m + o.m,
            h: self.h + o.h,
            i: self.i + o.i,
        }
    }

    /// The time derivative of this inertia for a body moving with `v`:
    /// `v×* I − I v×`, in the same compact form (its mass part is zero).
    #[inline(always)]
    pub fn derivative(&self, v: &Motion) -> Inertia {
        let w = &v.ang;
        // ω̂ i, column by column; ω̂ i − i ω̂ = A + Aᵀ since i is symmetric.
        let a = Matrix3::from_columns(&[
            w.cross(&self.i.column(0).into_owned()),
            w.cross(&self.i.column(1).into_owned()),
            w.cross(&self.i.column(2).into_owned()),
        ]);
        // − (v̂ ĥ + ĥ v̂) = 2 (v·h) 1 − h vᵀ − v hᵀ.
        let hv = self.h * v.lin.transpose();
        let mut i = a + a.transpose() - hv - hv.transpose();
        let d = 2.0 * v.lin.dot(&self.h);
        i[(0, 0)] += d;
        i[(1, 1)] += d;
        i[(2, 2)] += d;
        Inertia {
            m: 0.0,
            h: v.lin * self.m + w.cross(&self.h),
            i,
        }
    }
}

/// The rotation about z by the angle whose sine and cosine are given,
/// applied on the right: `r · Rz`.
#[inline(always)]
pub fn rotate_z(r: &Matrix3<f64>, s: f64, c: f64) -> Matrix3<f64> {
    let c0 = r.column(0);
    let c1 = r.column(1);
    Matrix3::from_columns(&[c0 * c + c1 * s, c1 * c - c0 * s, r.column(2).into_owned()])
}

/// The rotation matrix of URDF roll-pitch-yaw angles: Rz(yaw) Ry(pitch) Rx(roll).
pub fn rpy_matrix(rpy: &[f64; 3]) -> Matrix3<f64> {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    Matrix3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

/// A rotation that takes the z axis to the unit vector `a`.
///
/// Exact (a signed permutation) for the coordinate axes, which is what
/// nearly every URDF uses, so a joint about z keeps the identity and the
/// model of an arm written about z is exactly its closed form.
pub fn z_to(a: &Vector3<f64>) -> Matrix3<f64> {
    let exact = |x: f64| x == 0.0 || x == 1.0 || x == -1.0;
    if a.iter().all(|&x| exact(x)) && a.iter().filter(|&&x| x != 0.0).count() == 1 {
        // Columns: some x', some y', and a; a right-handed signed permutation.
        let z = *a;
        let x = if z.x != 0.0 {
            Vector3::new(0.0, 1.0, 0.0)
        } else if z.y != 0.0 {
            Vector3::new(0.0, 0.0, 1.0)
        } else {
            Vector3::new(1.0, 0.0, 0.0)
        };
        let y = z.cross(&x);
        return Matrix3::from_columns(&[x, y, z]);
    }
    // Any vector not parallel to a, then Gram–Schmidt.
    let helper = if a.x.abs() < 0.9 {
        Vector3::new(1.0, 0.0, 0.0)
    } else {
        Vector3::new(0.0, 1.0, 0.0)
    };
    let x = (helper - a * a.dot(&helper)).normalize();
    let y = a.cross(&x);
    Matrix3::from_columns(&[x, y, *a])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
        v.cross_matrix()
    }

    fn full(i: &Inertia) -> nalgebra::Matrix6<f64> {
        let mut m = nalgebra::Matrix6::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&i.i);
        m.fixed_view_mut::<3, 3>(0, 3).copy_from(&skew(&i.h));
        m.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&skew(&i.h).transpose());
        m.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(Matrix3::identity() * i.m));
        m
    }

    fn crm(v: &Motion) -> nalgebra::Matrix6<f64> {
        let mut m = nalgebra::Matrix6::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&skew(&v.ang));
        m.fixed_view_mut::<3, 3>(3, 0).copy_from(&skew(&v.lin));
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&skew(&v.ang));
        m
    }

    #[test]
    fn inertia_derivative_is_v_crf_i_minus_i_v_crm() {
        let i = Inertia::from_com(
            1.7,
            &Vector3::new(0.3, -0.2, 0.5),
            &Matrix3::new(0.1, 0.01, 0.02, 0.01, 0.2, 0.03, 0.02, 0.03, 0.25),
        );
        let v = Motion {
            ang: Vector3::new(0.4, -1.1, 0.7),
            lin: Vector3::new(-0.3, 0.9, 0.2),
        };
        let x = crm(&v);
        let want = -x.transpose() * full(&i) - full(&i) * x;
        let got = full(&i.derivative(&v));
        assert!((want - got).norm() < 1e-14, "{want} {got}");
    }

    #[test]
    fn rpy_and_axis_frames_are_rotations() {
        let r = rpy_matrix(&[0.3, -1.2, 2.5]);
        assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-15);
        for a in [
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(0.0, -1.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::new(0.6, 0.0, 0.8),
            Vector3::new(0.96, 0.28, 0.0),
        ] {
            let r = z_to(&a);
            assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-15);
            assert!((r.determinant() - 1.0).abs() < 1e-15);
            assert!((r * Vector3::z() - a).norm() < 1e-15);
        }
        assert_eq!(z_to(&Vector3::z()), Matrix3::identity());
    }
}
