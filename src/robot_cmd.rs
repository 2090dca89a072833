//! `mbfc robot show|eval`: a URDF description as mbfc reads it, and its
//! dynamics on JSON lines, so a user can check the model of their robot
//! against their own tools (and the tests against Pinocchio).

use crate::EXIT_BAD_INPUT;
use crate::cli::{RobotArgs, RobotCommand};
use mbfc_config::JointDrive;
use mbfc_dynamics::nalgebra::{DMatrix, SMatrix, SVector, Vector3};
use mbfc_dynamics::{Data, FixedModel, LoadOptions, RobotModel, WithJoints};
use serde_json::{Value, json};
use std::io::{BufRead, Write};
use std::process::ExitCode;

pub fn run(cmd: RobotCommand) -> ExitCode {
    let result = match cmd {
        RobotCommand::Show { robot, q } => {
            load(&robot).and_then(|(m, g, c)| show(&m, g, &c, q.as_deref()))
        }
        RobotCommand::Eval { robot } => load(&robot).and_then(|(m, g, _)| eval(&m, g)),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mbfc robot: {e}");
            ExitCode::from(EXIT_BAD_INPUT)
        }
    }
}

/// What `mbfc robot` could not do; each message names the argument or the line.
#[derive(Debug, thiserror::Error)]
enum RobotCmdError {
    #[error("{what}: '{item}' is not a finite number (in '{text}')")]
    NotANumber {
        what: &'static str,
        item: String,
        text: String,
    },
    #[error("{what}: '{text}' is not three numbers X,Y,Z")]
    NotThree { what: &'static str, text: String },
    #[error("--lock: '{0}' is not JOINT=POSITION")]
    Lock(String),
    #[error("--q: {given} values for {joints} joints")]
    QCount { given: usize, joints: usize },
    #[error(transparent)]
    Config(#[from] mbfc_config::ConfigError),
    #[error("the configuration has no robot")]
    NoRobot,
    #[error(transparent)]
    Description(#[from] mbfc_dynamics::DescriptionError),
    #[error("stdin line {line}: {source}")]
    Stdin {
        line: usize,
        #[source]
        source: std::io::Error,
    },
    #[error("stdin line {line}: not JSON: {source}")]
    NotJson {
        line: usize,
        #[source]
        source: serde_json::Error,
    },
    #[error("stdin line {line}: not a JSON object")]
    NotAnObject { line: usize },
    #[error("stdin line {line}: {problem}")]
    Field { line: usize, problem: FieldError },
    #[error("stdout: {0}")]
    Stdout(#[source] std::io::Error),
}

/// A field of an `eval` line that is not N numbers.
#[derive(Debug, thiserror::Error)]
enum FieldError {
    #[error("no \"{0}\"")]
    Missing(String),
    #[error("\"{0}\" is not an array")]
    NotAnArray(String),
    #[error("\"{key}\" has {given} values, the chain has {joints} joints")]
    Count {
        key: String,
        given: usize,
        joints: usize,
    },
    #[error("\"{key}\"[{index}] is not a finite number")]
    NotANumber { key: String, index: usize },
}

/// Comma-separated numbers.
fn numbers(what: &'static str, s: &str) -> Result<Vec<f64>, RobotCmdError> {
    s.split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| RobotCmdError::NotANumber {
                    what,
                    item: x.to_string(),
                    text: s.to_string(),
                })
        })
        .collect()
}

fn three(what: &'static str, s: &str) -> Result<[f64; 3], RobotCmdError> {
    let v = numbers(what, s)?;
    <[f64; 3]>::try_from(v.as_slice()).map_err(|_| RobotCmdError::NotThree {
        what,
        text: s.to_string(),
    })
}

/// A configuration's robot: its model, gravity and drive table, and the
/// telerobotic experiment's start pose.
struct Configured {
    drives: Vec<JointDrive>,
    start: Option<Vec<f64>>,
}

/// The configuration's robot: its model, its gravity, its drive table.
fn from_config(args: &RobotArgs) -> Result<(RobotModel, Vector3<f64>, Configured), RobotCmdError> {
    let c = args.config.loader().load()?;
    let model = c.robot_model().cloned().ok_or(RobotCmdError::NoRobot)?;
    let start = if !c.robot.start_q.is_empty() {
        Some(c.robot.start_q.clone())
    } else {
        c.arm
            .arm()
            .inverse_kinematics(
                &mbfc_control::Vector2::from(c.telerobotic.start),
                c.arm.elbow_up,
            )
            .ok()
            .map(|q| q.as_slice().to_vec())
    };
    let configured = Configured {
        drives: c.drives().to_vec(),
        start,
    };
    Ok((model, Vector3::from(c.robot.gravity), configured))
}

/// The description (a URDF, or the configuration's robot with its drive
/// table; empty for a URDF alone) and the gravity to evaluate it under.
fn load(args: &RobotArgs) -> Result<(RobotModel, Vector3<f64>, Configured), RobotCmdError> {
    let Some(file) = &args.file else {
        return from_config(args);
    };
    let gravity = Vector3::from(three("--gravity", &args.gravity)?);
    let tool_offset = match &args.tool_offset {
        Some(s) => three("--tool-offset", s)?,
        None => [0.0; 3],
    };
    let mut locked = Vec::new();
    for l in &args.lock {
        let (name, pos) = l
            .split_once('=')
            .ok_or_else(|| RobotCmdError::Lock(l.clone()))?;
        let pos = numbers("--lock", pos)?;
        let [pos] = pos[..] else {
            return Err(RobotCmdError::Lock(l.clone()));
        };
        locked.push((name.to_string(), pos));
    }
    let opts = LoadOptions {
        base_link: args.base.clone(),
        tool_link: args.tool.clone(),
        tool_offset,
        locked,
    };
    let model = RobotModel::from_file(file, &opts)?;
    let none = Configured {
        drives: Vec::new(),
        start: None,
    };
    Ok((model, gravity, none))
}

fn fmt_vec(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.6}")).collect();
    format!("[{}]", parts.join(", "))
}

fn unit(kind: mbfc_dynamics::JointKind) -> (&'static str, &'static str, &'static str) {
    if kind == mbfc_dynamics::JointKind::Prismatic {
        ("m", "N", "m/s")
    } else {
        ("rad", "N m", "rad/s")
    }
}

fn show(
    m: &RobotModel,
    gravity: Vector3<f64>,
    configured: &Configured,
    q: Option<&str>,
) -> Result<(), RobotCmdError> {
    let drives = &configured.drives;
    let (pose, which) = show_pose(m, configured, q)?;
    let mut out = String::new();
    let w = &mut out;
    use std::fmt::Write as _;
    write_chain(w, m);
    write_joints(w, m);
    write_drives(w, drives);
    write_bodies(w, m);
    write_off_chain(w, m);
    let _ = writeln!(
        w,
        "at q = {} ({which}), gravity {} m/s²:",
        fmt_vec(&pose),
        fmt_vec(gravity.as_slice())
    );
    m.dispatch(ShowPose {
        pose: &pose,
        gravity,
        armature: drives.iter().map(JointDrive::armature).collect(),
        out: w,
    });
    print!("{out}");
    Ok(())
}

/// The pose `show` evaluates at, and where it came from: `--q`, else the
/// configuration's start pose, else the model's reference pose.
fn show_pose(
    m: &RobotModel,
    configured: &Configured,
    q: Option<&str>,
) -> Result<(Vec<f64>, &'static str), RobotCmdError> {
    Ok(match (q, &configured.start) {
        (Some(s), _) => {
            let v = numbers("--q", s)?;
            if v.len() != m.dof() {
                return Err(RobotCmdError::QCount {
                    given: v.len(),
                    joints: m.dof(),
                });
            }
            (v, "as given (--q)")
        }
        (None, Some(start)) => (start.clone(), "the configuration's start pose"),
        (None, None) => (
            m.reference_pose(),
            "the midpoint of each joint's position limits (0 for a joint without limits)",
        ),
    })
}

/// `show`'s head: the robot, its chain and the tool offset.
fn write_chain(w: &mut String, m: &RobotModel) {
    use std::fmt::Write as _;
    let _ = writeln!(w, "robot '{}' from {}", m.name, m.file);
    let _ = writeln!(
        w,
        "chain: {} → {} ({}), {} moving joints",
        m.base_link,
        m.tool_link,
        if m.tool_defaulted {
            "tool by default: the end of the longest chain from the base"
        } else {
            "tool as given"
        },
        m.dof()
    );
    if m.tool_offset != [0.0; 3] {
        let _ = writeln!(
            w,
            "tool offset {} m in {}'s frame",
            fmt_vec(&m.tool_offset),
            m.tool_link
        );
    }
}

/// `show`'s joint table, as the URDF gives it.
fn write_joints(w: &mut String, m: &RobotModel) {
    use std::fmt::Write as _;
    let _ = writeln!(w, "joints:");
    for (i, j) in m.joints.iter().enumerate() {
        let (pu, eu, vu) = unit(j.kind);
        let _ = writeln!(
            w,
            "  {} {} ({}): {} → {}, axis {} in its frame, limits {}..{} {pu}, effort {} {eu}, velocity {} {vu}, damping {}, friction {}",
            i + 1,
            j.name,
            j.kind.name(),
            j.parent,
            j.child,
            fmt_vec(&j.axis),
            j.limits.lower,
            j.limits.upper,
            j.limits.effort,
            j.limits.velocity,
            j.damping,
            j.friction
        );
    }
}

/// `show`'s drive table, the configuration's (none for a URDF alone).
fn write_drives(w: &mut String, drives: &[JointDrive]) {
    use std::fmt::Write as _;
    if drives.is_empty() {
        let _ = writeln!(
            w,
            "drives: none (a URDF alone; --config gives a robot's drive table)"
        );
        return;
    }
    let _ = writeln!(w, "drives (the configuration's table over the URDF):");
    for d in drives {
        let _ = writeln!(
            w,
            "  {}: gear ratio {}, rotor inertia {} kg m² (reflected {:.6}), viscous {}, \
             coulomb {} + {} |τ|, torque limit {}, position {}..{}, velocity limit {}",
            d.name,
            d.gear_ratio,
            d.rotor_inertia,
            d.armature(),
            d.viscous,
            d.coulomb,
            d.load_coefficient,
            d.torque_limit,
            d.position_min,
            d.position_max,
            d.velocity_limit
        );
    }
}

/// `show`'s bodies and masses.
fn write_bodies(w: &mut String, m: &RobotModel) {
    use std::fmt::Write as _;
    let _ = writeln!(
        w,
        "bodies (links merged; centre of mass in the joint's frame, axis along z):"
    );
    for (k, b) in m.bodies.iter().enumerate() {
        let _ = writeln!(
            w,
            "  {k} {}: {:.6} kg, com {} m; links {}",
            b.joint.as_deref().unwrap_or("base (fixed)"),
            b.mass,
            fmt_vec(&b.com),
            b.links.join(", ")
        );
    }
    let _ = writeln!(
        w,
        "mass: {:.6} kg moving, {:.6} kg in all (the base's body included)",
        m.moving_mass(),
        m.total_mass()
    );
}

/// `show`'s joints and links off the chain: locked, fixed and merged, not
/// below the base.
fn write_off_chain(w: &mut String, m: &RobotModel) {
    use std::fmt::Write as _;
    if m.locked.is_empty() {
        let _ = writeln!(w, "locked joints: none");
    } else {
        let _ = writeln!(
            w,
            "locked joints (off the chain, merged into the body they hang from):"
        );
        for l in &m.locked {
            let (pu, _, _) = unit(l.kind);
            let _ = writeln!(
                w,
                "  {} ({}{}) at {} {pu}, into body {}",
                l.name,
                l.kind.name(),
                l.mimics
                    .as_ref()
                    .map(|o| format!(", mimics {o}: not followed"))
                    .unwrap_or_default(),
                l.position,
                l.body
            );
        }
    }
    if !m.merged_fixed.is_empty() {
        let _ = writeln!(w, "fixed joints merged: {}", m.merged_fixed.join(", "));
    }
    if !m.outside.is_empty() {
        let _ = writeln!(
            w,
            "links not below the base (ignored): {}",
            m.outside.join(", ")
        );
    }
}

struct ShowPose<'a> {
    pose: &'a [f64],
    gravity: Vector3<f64>,
    /// Reflected rotor inertia per joint (empty: none).
    armature: Vec<f64>,
    out: &'a mut String,
}

impl WithJoints for ShowPose<'_> {
    type Output = ();
    fn run<const N: usize>(self, model: FixedModel<N>) {
        use std::fmt::Write as _;
        let armature =
            SVector::<f64, N>::from_fn(|i, _| self.armature.get(i).copied().unwrap_or(0.0));
        let model = model.with_gravity(self.gravity).with_armature(armature);
        let q = SVector::<f64, N>::from_fn(|i, _| self.pose.get(i).copied().unwrap_or(0.0));
        let mut d = Data::new();
        model.compute_all(&mut d, &q, &SVector::zeros());
        let w = self.out;
        let _ = writeln!(w, "  tool at {} m", fmt_vec(d.tool_pos.as_slice()));
        let _ = writeln!(
            w,
            "  g(q) = {} (joint units)",
            fmt_vec(d.gravity.as_slice())
        );
        // Λ in the directions the tool can move here: a planar arm's J has a
        // zero z row, and its Λ is the x–y block.
        let Some(m_inv) = d.mass.try_inverse() else {
            let _ = writeln!(w, "  M(q) is singular here");
            return;
        };
        let scale = d.jac.amax();
        let rows: Vec<usize> = (0..3)
            .filter(|&r| d.jac.row(r).amax() > 1e-12 * scale.max(1e-300))
            .collect();
        let names = ["x", "y", "z"];
        let sel: Vec<&str> = rows.iter().map(|&r| names[r]).collect();
        let j = DMatrix::from_fn(rows.len(), N, |r, c| d.jac[(rows[r], c)]);
        let mi = DMatrix::from_fn(N, N, |r, c| m_inv[(r, c)]);
        let a = &j * mi * j.transpose();
        match a.clone().try_inverse() {
            Some(lambda) if !rows.is_empty() => {
                let label = if rows.len() == 3 {
                    "translation".to_string()
                } else {
                    let off: Vec<&str> = (0..3)
                        .filter(|r| !rows.contains(r))
                        .map(|r| names[r])
                        .collect();
                    format!(
                        "{}; the tool cannot move along {} here",
                        sel.join("–"),
                        off.join(", ")
                    )
                };
                let _ = writeln!(w, "  Λ = (J M⁻¹ Jᵀ)⁻¹, kg ({label}):");
                for r in 0..lambda.nrows() {
                    let row: Vec<f64> = lambda.row(r).iter().copied().collect();
                    let _ = writeln!(w, "    {}", fmt_vec(&row));
                }
                let eig = lambda.symmetric_eigenvalues();
                let mut e: Vec<f64> = eig.iter().copied().collect();
                e.sort_by(f64::total_cmp);
                let _ = writeln!(w, "  its eigenvalues {} kg", fmt_vec(&e));
            }
            _ => {
                let _ = writeln!(
                    w,
                    "  Λ: J M⁻¹ Jᵀ is singular here (a kinematic singularity); try --q"
                );
            }
        }
    }
}

fn eval(m: &RobotModel, gravity: Vector3<f64>) -> Result<(), RobotCmdError> {
    m.dispatch(Eval { gravity })
}

struct Eval {
    gravity: Vector3<f64>,
}

fn rows<const R: usize, const C: usize>(a: &SMatrix<f64, R, C>) -> Value {
    Value::Array(
        (0..R)
            .map(|r| json!((0..C).map(|c| a[(r, c)]).collect::<Vec<f64>>()))
            .collect(),
    )
}

fn list<const N: usize>(v: &SVector<f64, N>) -> Value {
    json!(v.iter().copied().collect::<Vec<f64>>())
}

/// `key` of a line: N numbers, or zeros if absent and `optional`.
fn field<const N: usize>(
    obj: &serde_json::Map<String, Value>,
    key: &str,
    optional: bool,
) -> Result<SVector<f64, N>, FieldError> {
    let Some(v) = obj.get(key) else {
        return if optional {
            Ok(SVector::zeros())
        } else {
            Err(FieldError::Missing(key.to_string()))
        };
    };
    let arr = v
        .as_array()
        .ok_or_else(|| FieldError::NotAnArray(key.to_string()))?;
    if arr.len() != N {
        return Err(FieldError::Count {
            key: key.to_string(),
            given: arr.len(),
            joints: N,
        });
    }
    let mut out = SVector::zeros();
    for (i, x) in arr.iter().enumerate() {
        out[i] = x
            .as_f64()
            .filter(|f| f.is_finite())
            .ok_or_else(|| FieldError::NotANumber {
                key: key.to_string(),
                index: i,
            })?;
    }
    Ok(out)
}

impl WithJoints for Eval {
    type Output = Result<(), RobotCmdError>;
    fn run<const N: usize>(self, model: FixedModel<N>) -> Self::Output {
        let model = model.with_gravity(self.gravity);
        let mut d = Data::new();
        let mut r = Data::new();
        let stdin = std::io::stdin();
        let stdout = std::io::stdout();
        let mut out = std::io::BufWriter::new(stdout.lock());
        for (k, line) in stdin.lock().lines().enumerate() {
            let n = k + 1;
            let line = line.map_err(|source| RobotCmdError::Stdin { line: n, source })?;
            if line.trim().is_empty() {
                continue;
            }
            let v: Value = serde_json::from_str(&line)
                .map_err(|source| RobotCmdError::NotJson { line: n, source })?;
            let obj = v
                .as_object()
                .ok_or(RobotCmdError::NotAnObject { line: n })?;
            let at = |problem| RobotCmdError::Field { line: n, problem };
            let q = field::<N>(obj, "q", false).map_err(at)?;
            let qd = field::<N>(obj, "qd", true).map_err(at)?;
            let qdd = field::<N>(obj, "qdd", true).map_err(at)?;
            model.compute_all(&mut d, &q, &qd);
            let tau = model.rnea(&mut r, &q, &qd, &qdd);
            let answer = json!({
                "M": rows(&d.mass),
                "c": list(&(d.coriolis * qd)),
                "C": rows(&d.coriolis),
                "g": list(&d.gravity),
                "J": rows(&d.jac),
                "Jw": rows(&d.jac_w),
                "Jdot": rows(&d.jac_dot),
                "tau": list(&tau),
                "x": list(&d.tool_pos),
            });
            writeln!(out, "{answer}")
                .and_then(|()| out.flush())
                .map_err(RobotCmdError::Stdout)?;
        }
        Ok(())
    }
}
