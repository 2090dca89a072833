//! The algorithms, for a chain of exactly `N` joints: plain data built once
//! from a [`RobotModel`](crate::RobotModel), per-cycle buffers in [`Data`],
//! no allocation, no locking, no runtime sizes.
//!
//! Everything is computed in the base frame (see [`spatial`](crate::spatial)):
//! joint `i` has the motion subspace `S_i` (a column of the body Jacobians),
//! body `i` the inertia `I_i`, and the composite sums over the bodies from
//! `i` to the tool give, for `j ≤ i`,
//!
//! - `M_ij = S_iᵀ Iᶜ_i S_j` (the CRBA),
//! - `C_ij = S_iᵀ (Iᶜ_i Ṡ_j + Bᶜ_i S_j)` and `C_ji = S_jᵀ (Iᶜ_i Ṡ_i + Bᶜ_i S_i)`
//!   with `B = ½ (İ + (I v)×̄*)` summed over the same bodies,
//!
//! which is the Christoffel-consistent factorisation of Echeandia & Wensing
//! (arXiv 2010.01033): `Ṁ = C + Cᵀ`, so `Ṁ − 2C` is skew. `Bᶜ` never needs
//! a 6×6 matrix: `İ` has the compact form of an inertia and
//! `Σ (I_k v_k)×̄* = (Σ I_k v_k)×̄*`, so all sums stay 16 numbers a body.

use crate::spatial::{Force, Inertia, Motion, rotate_z};
use nalgebra::{Isometry3, Matrix3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};

/// How a joint moves its body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion1 {
    /// About the joint frame's z axis (URDF `revolute` and `continuous`).
    Revolute,
    /// Along the joint frame's z axis (URDF `prismatic`).
    Prismatic,
}

/// One joint of the chain and the body it moves, in the frame of the body
/// before it (the base frame for the first).
///
/// Each joint frame is turned so that the joint's axis is its z axis (the
/// URDF child frame times a constant rotation, [`crate::spatial::z_to`]);
/// the body's inertia and everything after it are expressed in that frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointConst {
    /// Rotation of the joint frame (at q = 0) in the previous body's frame.
    pub rot: Matrix3<f64>,
    /// Position of the joint frame's origin in the previous body's frame.
    pub trans: Vector3<f64>,
    /// Revolute or prismatic.
    pub motion: Motion1,
    /// Mass of the body (every link merged into it), kg.
    pub mass: f64,
    /// Its centre of mass in the joint frame.
    pub com: Vector3<f64>,
    /// Its rotational inertia about the centre of mass, joint frame.
    pub inertia: Matrix3<f64>,
}

impl JointConst {
    /// A massless revolute joint at the origin (a placeholder for arrays).
    pub const ZERO: JointConst = JointConst {
        rot: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        trans: Vector3::new(0.0, 0.0, 0.0),
        motion: Motion1::Revolute,
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
        inertia: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };
}

/// Where a frame sits on the chain: fixed to body `body` (0 is the base,
/// `k` the body joint `k` moves, counting from 1) at a constant offset in
/// that body's joint frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Attachment {
    /// 0 for the base, `k` for the body after joint `k` (1-based).
    pub body: usize,
    /// Rotation in the body's frame.
    pub rot: Matrix3<f64>,
    /// Position in the body's frame.
    pub trans: Vector3<f64>,
}

/// The constant model of a chain of `N` joints: plain data, `Copy`, no
/// heap, so a real-time thread can own it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedModel<const N: usize> {
    /// The joints, base to tool.
    pub joints: [JointConst; N],
    /// The tool point's frame on body `N` (offset included).
    pub tool: Attachment,
    /// Reflected rotor inertia N²·Jm per joint, added to M's diagonal and to
    /// RNEA's τ (as Pinocchio's `armature`). Zero unless set.
    pub armature: SVector<f64, N>,
    /// Gravity in the base frame, m/s². (0, 0, −9.81) unless set.
    pub gravity: Vector3<f64>,
}

/// Per-cycle buffers and results of [`FixedModel::compute_all`] (and the
/// partial passes). Create once, reuse every cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct Data<const N: usize> {
    /// Orientation of each joint frame in the base frame.
    pub rot: [Matrix3<f64>; N],
    /// Origin of each joint frame in the base frame.
    pub pos: [Vector3<f64>; N],
    /// Motion subspace of each joint (base frame, about the base origin).
    pub s: [Motion; N],
    /// Its time derivative `v_i × S_i`.
    pub sd: [Motion; N],
    /// Spatial velocity of each body.
    pub v: [Motion; N],
    /// Each body's inertia in the base frame.
    pub body: [Inertia; N],
    /// Composite inertia of bodies `i..N`.
    pub composite: [Inertia; N],
    /// Tool point position (base frame).
    pub tool_pos: Vector3<f64>,
    /// Tool frame orientation (base frame).
    pub tool_rot: Matrix3<f64>,
    /// Tool point velocity.
    pub tool_vel: Vector3<f64>,
    /// M(q), with the model's armature on the diagonal.
    pub mass: SMatrix<f64, N, N>,
    /// C(q, q̇), Ṁ − 2C skew.
    pub coriolis: SMatrix<f64, N, N>,
    /// g(q) for the model's gravity.
    pub gravity: SVector<f64, N>,
    /// Tool point Jacobian, linear velocity (3 × N).
    pub jac: SMatrix<f64, 3, N>,
    /// Tool frame Jacobian, angular velocity (3 × N).
    pub jac_w: SMatrix<f64, 3, N>,
    /// d/dt of `jac` along q̇.
    pub jac_dot: SMatrix<f64, 3, N>,
    /// d/dt of `jac_w` along q̇.
    pub jac_w_dot: SMatrix<f64, 3, N>,
}

impl<const N: usize> Default for Data<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> Data<N> {
    /// Zeroed buffers (on the stack; no allocation).
    pub fn new() -> Self {
        Data {
            rot: [Matrix3::identity(); N],
            pos: [Vector3::zeros(); N],
            s: [Motion::ZERO; N],
            sd: [Motion::ZERO; N],
            v: [Motion::ZERO; N],
            body: [Inertia::ZERO; N],
            composite: [Inertia::ZERO; N],
            tool_pos: Vector3::zeros(),
            tool_rot: Matrix3::identity(),
            tool_vel: Vector3::zeros(),
            mass: SMatrix::zeros(),
            coriolis: SMatrix::zeros(),
            gravity: SVector::zeros(),
            jac: SMatrix::zeros(),
            jac_w: SMatrix::zeros(),
            jac_dot: SMatrix::zeros(),
            jac_w_dot: SMatrix::zeros(),
        }
    }

    /// C(q, q̇) q̇ (after [`FixedModel::compute_all`]).
    pub fn coriolis_times_qd(&self, qd: &SVector<f64, N>) -> SVector<f64, N> {
        self.coriolis * qd
    }

    /// The pose of a frame attached to the chain, in the base frame (after
    /// any pass that ran the kinematics).
    pub fn pose_of(&self, a: &Attachment) -> (Matrix3<f64>, Vector3<f64>) {
        match a.body {
            0 => (a.rot, a.trans),
            k if k <= N => {
                let (r, p) = (&self.rot[k - 1], &self.pos[k - 1]);
                (r * a.rot, p + r * a.trans)
            }
            // An attachment of another model: report where it says, unmoved.
            _ => (a.rot, a.trans),
        }
    }

    /// [`Data::pose_of`] as an isometry.
    pub fn isometry_of(&self, a: &Attachment) -> Isometry3<f64> {
        let (r, p) = self.pose_of(a);
        let rot = nalgebra::Rotation3::from_matrix_unchecked(r);
        Isometry3::from_parts(
            Translation3::from(p),
            UnitQuaternion::from_rotation_matrix(&rot),
        )
    }
}

impl<const N: usize> FixedModel<N> {
    /// The joint count.
    pub const DOF: usize = N;

    /// The same model with this armature (reflected rotor inertia per joint).
    pub fn with_armature(mut self, armature: SVector<f64, N>) -> Self {
        self.armature = armature;
        self
    }

    /// The same model with this gravity (base frame).
    pub fn with_gravity(mut self, gravity: Vector3<f64>) -> Self {
        self.gravity = gravity;
        self
    }

    /// Forward kinematics: every joint frame, the motion subspaces, the body
    /// inertias in the base frame, the tool pose and the Jacobians J, Jw.
    #[inline]
    pub fn kinematics(&self, d: &mut Data<N>, q: &SVector<f64, N>) {
        let mut r_prev = Matrix3::identity();
        let mut p_prev = Vector3::zeros();
        for i in 0..N {
            let jc = &self.joints[i];
            let r0 = r_prev * jc.rot;
            let mut p = p_prev + r_prev * jc.trans;
            let axis: Vector3<f64> = r0.column(2).into_owned();
            let (r, s) = match jc.motion {
                Motion1::Revolute => {
                    let (sn, cs) = q[i].sin_cos();
                    (
                        rotate_z(&r0, sn, cs),
                        Motion {
                            ang: axis,
                            lin: p.cross(&axis),
                        },
                    )
                }
                Motion1::Prismatic => {
                    p += axis * q[i];
                    (
                        r0,
                        Motion {
                            ang: Vector3::zeros(),
                            lin: axis,
                        },
                    )
                }
            };
            d.rot[i] = r;
            d.pos[i] = p;
            d.s[i] = s;
            let c = p + r * jc.com;
            d.body[i] = Inertia::from_com(jc.mass, &c, &(r * jc.inertia * r.transpose()));
            r_prev = r;
            p_prev = p;
        }
        d.tool_rot = r_prev * self.tool.rot;
        d.tool_pos = p_prev + r_prev * self.tool.trans;
        for i in 0..N {
            let s = &d.s[i];
            d.jac_w.set_column(i, &s.ang);
            d.jac.set_column(i, &s.point_velocity(&d.tool_pos));
        }
    }

    /// Velocities (after [`FixedModel::kinematics`]): body twists, Ṡ, the
    /// tool point's velocity and J̇, J̇w.
    #[inline]
    pub fn velocities(&self, d: &mut Data<N>, qd: &SVector<f64, N>) {
        let mut v = Motion::ZERO;
        for i in 0..N {
            // S_i is fixed in body i, which moves with v_{i−1} + S_i q̇_i;
            // S_i × S_i = 0, so v_{i−1} gives the same Ṡ_i.
            d.sd[i] = v.cross(&d.s[i]);
            v = v.add(&d.s[i].scale(qd[i]));
            d.v[i] = v;
        }
        d.tool_vel = v.point_velocity(&d.tool_pos);
        for i in 0..N {
            let (s, sd) = (&d.s[i], &d.sd[i]);
            d.jac_w_dot.set_column(i, &sd.ang);
            let col = sd.lin + sd.ang.cross(&d.tool_pos) + s.ang.cross(&d.tool_vel);
            d.jac_dot.set_column(i, &col);
        }
    }

    /// Composite inertias and M(q) (after [`FixedModel::kinematics`]).
    #[inline]
    pub fn crba(&self, d: &mut Data<N>) {
        let mut acc = Inertia::ZERO;
        for i in (0..N).rev() {
            acc = acc.add(&d.body[i]);
            d.composite[i] = acc;
            let f = acc.mul(&d.s[i]);
            for j in 0..=i {
                let m = f.dot(&d.s[j]);
                d.mass[(i, j)] = m;
                d.mass[(j, i)] = m;
            }
            d.mass[(i, i)] += self.armature[i];
        }
    }

    /// g(q) (after [`FixedModel::crba`], which leaves the composite inertias).
    #[inline]
    pub fn gravity_torque(&self, d: &mut Data<N>) {
        for i in 0..N {
            d.gravity[i] = self.gravity_at(&d.composite[i], &d.s[i]);
        }
    }

    /// `S · Iᶜ (0, −gravity)`: the torque that holds the bodies after the joint.
    #[inline(always)]
    fn gravity_at(&self, ic: &Inertia, s: &Motion) -> f64 {
        let a = -self.gravity;
        let f = Force {
            ang: ic.h.cross(&a),
            lin: a * ic.m,
        };
        f.dot(s)
    }

    /// Everything a cycle needs, from one pass of kinematics: the poses,
    /// J, Jw, J̇, J̇w, M (with armature), C, g and the tool's position and
    /// velocity, into `d`.
    #[inline]
    pub fn compute_all(&self, d: &mut Data<N>, q: &SVector<f64, N>, qd: &SVector<f64, N>) {
        self.kinematics(d, q);
        self.velocities(d, qd);
        // Backward: the composite I, İ and momentum of bodies i..N, and from
        // them the row and column pieces of M and C (module docs).
        let mut ic = Inertia::ZERO;
        let mut icd = Inertia::ZERO;
        let mut hc = Force::ZERO;
        // f1[i] = Iᶜ S_i, f2[i] = ½ (İᶜ S_i − S_i ×* hᶜ), g[i] = Iᶜ Ṡ_i + ½ (İᶜ S_i + S_i ×* hᶜ).
        let mut f1 = [Force::ZERO; N];
        let mut f2 = [Force::ZERO; N];
        let mut gcol = [Force::ZERO; N];
        for i in (0..N).rev() {
            let body = &d.body[i];
            let v = &d.v[i];
            ic = ic.add(body);
            icd = icd.add(&body.derivative(v));
            hc = hc.add(&body.mul(v));
            d.composite[i] = ic;
            let s = &d.s[i];
            let a = ic.mul(s);
            let fd = icd.mul(s);
            let x = s.cross_force(&hc);
            f2[i] = fd.half_diff(&x);
            let b = ic.mul(&d.sd[i]);
            gcol[i] = Force {
                ang: b.ang + (fd.ang + x.ang) * 0.5,
                lin: b.lin + (fd.lin + x.lin) * 0.5,
            };
            f1[i] = a;
            d.gravity[i] = self.gravity_at(&ic, s);
        }
        for i in 0..N {
            for j in 0..=i {
                let m = f1[i].dot(&d.s[j]);
                d.mass[(i, j)] = m;
                d.mass[(j, i)] = m;
                d.coriolis[(i, j)] = f1[i].dot(&d.sd[j]) + f2[i].dot(&d.s[j]);
                if j < i {
                    d.coriolis[(j, i)] = gcol[i].dot(&d.s[j]);
                }
            }
            d.mass[(i, i)] += self.armature[i];
        }
    }

    /// Inverse dynamics by RNEA: τ = M(q) q̈ + C(q, q̇) q̇ + g(q) (with the
    /// armature's share of M). Runs its own kinematics into `d`.
    ///
    /// ```
    /// use mbfc_dynamics::nalgebra::SVector;
    /// use mbfc_dynamics::{Data, LoadOptions, RobotModel};
    ///
    /// const PENDULUM: &str = r#"
    /// <robot name="pendulum">
    ///   <link name="base"/>
    ///   <link name="arm">
    ///     <inertial>
    ///       <origin xyz="0.5 0 0"/>
    ///       <mass value="2.0"/>
    ///       <inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/>
    ///     </inertial>
    ///   </link>
    ///   <joint name="shoulder" type="revolute">
    ///     <parent link="base"/>
    ///     <child link="arm"/>
    ///     <axis xyz="0 1 0"/>
    ///     <limit effort="50" lower="-3" upper="3" velocity="5"/>
    ///   </joint>
    /// </robot>"#;
    /// let robot = RobotModel::from_urdf_str(PENDULUM, "pendulum.urdf", &LoadOptions::default())
    ///     .unwrap();
    /// let model = robot.fixed::<1>().unwrap();
    /// let mut d = Data::<1>::new();
    /// let (q, qd) = (SVector::from([0.0]), SVector::from([0.0]));
    /// model.compute_all(&mut d, &q, &qd);
    /// // A point-like 2 kg at 0.5 m: M = I + m r² = 0.001 + 0.5 kg m².
    /// assert!((d.mass[(0, 0)] - 0.501).abs() < 1e-12);
    /// // Held horizontal against gravity: |g| = m g r = 2 · 9.81 · 0.5 N m.
    /// assert!((d.gravity[0].abs() - 9.81).abs() < 1e-9);
    /// // RNEA agrees with M q̈ + g.
    /// let qdd = SVector::from([3.0]);
    /// let tau = model.rnea(&mut d, &q, &qd, &qdd);
    /// model.compute_all(&mut d, &q, &qd);
    /// assert!((tau - (d.mass * qdd + d.gravity)).norm() < 1e-9);
    /// ```
    #[inline]
    pub fn rnea(
        &self,
        d: &mut Data<N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        qdd: &SVector<f64, N>,
    ) -> SVector<f64, N> {
        self.kinematics(d, q);
        // Gravity as an upward acceleration of the base.
        let mut v = Motion::ZERO;
        let mut a = Motion {
            ang: Vector3::zeros(),
            lin: -self.gravity,
        };
        let mut f = [Force::ZERO; N];
        for i in 0..N {
            let s = d.s[i];
            let sd = v.cross(&s);
            v = v.add(&s.scale(qd[i]));
            a = a.add(&sd.scale(qd[i])).add(&s.scale(qdd[i]));
            let body = &d.body[i];
            f[i] = body.mul(&a).add(&v.cross_force(&body.mul(&v)));
            d.v[i] = v;
            d.sd[i] = sd;
        }
        let mut tau = SVector::zeros();
        let mut acc = Force::ZERO;
        for i in (0..N).rev() {
            acc = acc.add(&f[i]);
            tau[i] = acc.dot(&d.s[i]) + self.armature[i] * qdd[i];
        }
        tau
    }

    /// Kinetic energy ½ q̇ᵀ M q̇ (after [`FixedModel::compute_all`] or
    /// [`FixedModel::crba`]; the armature's share included).
    pub fn kinetic_energy(&self, d: &Data<N>, qd: &SVector<f64, N>) -> f64 {
        0.5 * qd.dot(&(d.mass * qd))
    }

    /// Potential energy in the model's gravity, zero with every centre of
    /// mass at the base origin (after a pass that filled the composites).
    pub fn potential_energy(&self, d: &Data<N>) -> f64 {
        if N == 0 {
            return 0.0;
        }
        -self.gravity.dot(&d.composite[0].h)
    }
}
