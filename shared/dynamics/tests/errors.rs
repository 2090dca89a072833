//! Every way a description can be refused: each error names the file, the
//! element (link or joint) and what is wrong.

use mbfc_dynamics::{DescriptionError, LoadOptions, MAX_JOINTS, RobotModel};

const FILE: &str = "arm.urdf";

/// A valid two-joint arm; each test breaks one thing in it.
const ARM: &str = r#"<robot name="arm">
  <link name="base"/>
  <link name="upper"><inertial><origin xyz="0.1 0 0"/><mass value="1.0"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="fore"><inertial><origin xyz="0.1 0 0"/><mass value="0.5"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/></inertial></link>
  <link name="tool"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="10" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="10" velocity="1"/></joint>
  <joint name="tip" type="fixed"><parent link="fore"/><child link="tool"/><origin xyz="0.25 0 0"/></joint>
</robot>"#;

fn load_with(text: &str, opts: &LoadOptions) -> Result<RobotModel, DescriptionError> {
    RobotModel::from_urdf_str(text, FILE, opts)
}

fn load(text: &str) -> Result<RobotModel, DescriptionError> {
    load_with(text, &LoadOptions::default())
}

/// With the tool named (the default tool avoids chains it cannot use).
fn load_to_tool(text: &str) -> Result<RobotModel, DescriptionError> {
    load_with(
        text,
        &LoadOptions {
            tool_link: Some("tool".into()),
            ..LoadOptions::default()
        },
    )
}

/// `ARM` with `from` replaced by `to` (which must be there).
fn arm_with(from: &str, to: &str) -> String {
    assert!(ARM.contains(from), "{from}");
    ARM.replacen(from, to, 1)
}

/// The error's message contains the file and every one of `words`.
fn refused(r: Result<RobotModel, DescriptionError>, words: &[&str]) -> DescriptionError {
    let e = match r {
        Ok(m) => panic!(
            "loaded, expected an error naming {words:?} (chain {:?})",
            m.joints
        ),
        Err(e) => e,
    };
    let msg = e.to_string();
    assert!(msg.starts_with(FILE), "{msg}");
    for w in words {
        assert!(msg.contains(w), "`{w}` not in: {msg}");
    }
    e
}

#[test]
fn the_arm_itself_loads() {
    let m = load(ARM).unwrap();
    assert_eq!(m.dof(), 2);
    assert_eq!(m.tool_link, "tool");
    assert!(m.tool_defaulted);
}

#[test]
fn unreadable_file() {
    let e = RobotModel::from_file(
        std::path::Path::new("/nonexistent/robot.urdf"),
        &LoadOptions::default(),
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("/nonexistent/robot.urdf: cannot read it"),
        "{msg}"
    );
}

#[test]
fn missing_mass_names_the_link() {
    let e = refused(
        load(&arm_with(r#"<mass value="0.5"/>"#, "")),
        &["link 'fore'", "mass"],
    );
    assert!(matches!(e, DescriptionError::Parse { .. }), "{e:?}");
}

#[test]
fn non_positive_mass_names_the_link() {
    for mass in ["-0.5", "0"] {
        let e = refused(
            load(&arm_with(
                r#"<mass value="0.5"/>"#,
                &format!(r#"<mass value="{mass}"/>"#),
            )),
            &["link 'fore'", "mass", "not positive"],
        );
        assert!(
            matches!(e, DescriptionError::NonPositiveMass { .. }),
            "{e:?}"
        );
    }
}

#[test]
fn inertia_not_positive_definite_names_the_link() {
    let e = refused(
        load(&arm_with(
            r#"ixx="0.001" ixy="0" ixz="0" iyy="0.005""#,
            r#"ixx="0" ixy="0" ixz="0" iyy="0.005""#,
        )),
        &["link 'fore'", "not positive definite"],
    );
    assert!(matches!(
        e,
        DescriptionError::InertiaNotPositiveDefinite { .. }
    ));
    // A point mass (zero tensor, positive mass) is not a valid inertial either.
    refused(
        load(&arm_with(
            r#"ixx="0.001" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005""#,
            r#"ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0""#,
        )),
        &["link 'fore'", "not positive definite"],
    );
}

#[test]
fn inertia_breaking_the_triangle_inequality_names_the_link() {
    let e = refused(
        load(&arm_with(
            r#"ixx="0.001" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005""#,
            r#"ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.005""#,
        )),
        &["link 'fore'", "triangle inequality"],
    );
    assert!(matches!(e, DescriptionError::InertiaTriangle { .. }));
}

#[test]
fn nan_and_infinity_name_the_element_and_the_number() {
    refused(
        load(&arm_with(
            r#"<origin xyz="0.3 0 0"/>"#,
            r#"<origin xyz="0.3 NaN 0"/>"#,
        )),
        &["joint 'elbow'", "origin xyz", "NaN"],
    );
    refused(
        load(&arm_with(
            r#"<mass value="0.5"/>"#,
            r#"<mass value="inf"/>"#,
        )),
        &["link 'fore'", "inertial mass", "inf"],
    );
    refused(
        load(&arm_with(r#"iyy="0.005" iyz="0""#, r#"iyy="nan" iyz="0""#)),
        &["link 'fore'", "inertia", "NaN"],
    );
    refused(
        load(&arm_with(
            r#"<axis xyz="0 0 1"/>"#,
            r#"<axis xyz="0 0 NaN"/>"#,
        )),
        &["joint 'shoulder'", "axis"],
    );
    refused(
        load(&arm_with(r#"lower="-2""#, r#"lower="NaN""#)),
        &["joint 'shoulder'", "limit"],
    );
    let e = refused(
        load_with(
            ARM,
            &LoadOptions {
                tool_offset: [0.0, f64::NAN, 0.0],
                ..LoadOptions::default()
            },
        ),
        &["tool offset"],
    );
    assert!(matches!(e, DescriptionError::NotFinite { .. }));
}

#[test]
fn unknown_joint_type_names_the_joint() {
    let e = refused(
        load(&arm_with(
            r#"name="elbow" type="revolute""#,
            r#"name="elbow" type="hinge""#,
        )),
        &["joint 'elbow'", "unknown joint type", "hinge"],
    );
    assert!(matches!(e, DescriptionError::UnknownJointType { .. }));
}

#[test]
fn floating_and_planar_joints_on_the_chain_name_the_joint() {
    for kind in ["floating", "planar"] {
        let e = refused(
            load_to_tool(&arm_with(
                r#"name="elbow" type="revolute""#,
                &format!(r#"name="elbow" type="{kind}""#),
            )),
            &["joint 'elbow'", kind, "not supported on the chain"],
        );
        assert!(matches!(e, DescriptionError::UnsupportedJoint { .. }));
    }
    // Off the chain a floating joint is locked at its origin, like any other.
    let m = load_with(
        &arm_with(
            r#"name="elbow" type="revolute""#,
            r#"name="elbow" type="floating""#,
        ),
        &LoadOptions {
            tool_link: Some("upper".into()),
            ..LoadOptions::default()
        },
    )
    .unwrap();
    assert_eq!(m.locked[0].name, "elbow");
}

#[test]
fn mimic_on_the_chain_names_the_joint() {
    let e = refused(
        load_to_tool(&arm_with(
            r#"<origin xyz="0.3 0 0"/>"#,
            r#"<origin xyz="0.3 0 0"/><mimic joint="shoulder"/>"#,
        )),
        &["joint 'elbow'", "mimics 'shoulder'"],
    );
    assert!(matches!(e, DescriptionError::MimicOnChain { .. }));
}

#[test]
fn duplicate_names() {
    refused(
        load(&arm_with(
            r#"<link name="tool"/>"#,
            r#"<link name="fore"/>"#,
        )),
        &["two links are named 'fore'"],
    );
    refused(
        load(&arm_with(r#"name="tip""#, r#"name="elbow""#)),
        &["two joints are named 'elbow'"],
    );
}

#[test]
fn a_joint_naming_a_missing_link() {
    let e = refused(
        load(&arm_with(
            r#"<child link="tool"/>"#,
            r#"<child link="gripper"/>"#,
        )),
        &["joint 'tip'", "child link 'gripper'"],
    );
    assert!(matches!(e, DescriptionError::MissingLink { .. }));
}

#[test]
fn two_chains_to_a_link() {
    // A second joint into "fore": two parents, so two chains from the base.
    let text = arm_with(
        "</robot>",
        r#"<joint name="strut" type="revolute"><parent link="base"/><child link="fore"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#,
    );
    let e = refused(
        load(&text),
        &["link 'fore'", "'elbow'", "'strut'", "two chains"],
    );
    assert!(matches!(e, DescriptionError::TwoParents { .. }));
}

#[test]
fn a_loop_of_joints() {
    let text = r#"<robot name="loop"><link name="a"/><link name="b"/>
      <joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint>
      <joint name="ba" type="fixed"><parent link="b"/><child link="a"/></joint></robot>"#;
    let e = refused(load(text), &["loop"]);
    assert!(matches!(e, DescriptionError::Cycle { .. }));
}

#[test]
fn several_roots_need_a_base() {
    let text = arm_with("</robot>", r#"<link name="stray"/></robot>"#);
    refused(
        load(&text),
        &["several links have no parent", "base", "stray"],
    );
    // Naming the base resolves it.
    assert!(
        load_with(
            &text,
            &LoadOptions {
                base_link: Some("base".into()),
                ..LoadOptions::default()
            }
        )
        .is_ok()
    );
}

#[test]
fn unknown_base_or_tool_link() {
    refused(
        load_with(
            ARM,
            &LoadOptions {
                base_link: Some("floor".into()),
                ..LoadOptions::default()
            },
        ),
        &["base link 'floor'", "not in the URDF"],
    );
    let e = refused(
        load_with(
            ARM,
            &LoadOptions {
                tool_link: Some("gripper".into()),
                ..LoadOptions::default()
            },
        ),
        &["tool link 'gripper'", "not in the URDF"],
    );
    assert!(matches!(e, DescriptionError::UnknownLink { .. }));
}

#[test]
fn tool_not_reachable_from_the_base() {
    let e = refused(
        load_with(
            ARM,
            &LoadOptions {
                base_link: Some("fore".into()),
                tool_link: Some("upper".into()),
                ..LoadOptions::default()
            },
        ),
        &["tool link 'upper'", "not reachable from base link 'fore'"],
    );
    assert!(matches!(e, DescriptionError::ToolUnreachable { .. }));
}

#[test]
fn no_moving_joint_between_base_and_tool() {
    let e = refused(
        load_with(
            ARM,
            &LoadOptions {
                base_link: Some("fore".into()),
                tool_link: Some("tool".into()),
                ..LoadOptions::default()
            },
        ),
        &["no moving joint", "'fore'", "'tool'"],
    );
    assert!(matches!(e, DescriptionError::NoMovingJoints { .. }));
    // Nor any chain to default to.
    let e = refused(
        load_with(
            ARM,
            &LoadOptions {
                base_link: Some("fore".into()),
                ..LoadOptions::default()
            },
        ),
        &["no tool link given", "'fore'"],
    );
    assert!(matches!(e, DescriptionError::NoDefaultTool { .. }));
}

#[test]
fn more_than_seven_moving_joints_name_the_limit() {
    let mut s = String::from(r#"<robot name="long"><link name="l0"/>"#);
    for k in 1..=8 {
        s += &format!(
            r#"<link name="l{k}"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
            <joint name="j{k}" type="continuous"><parent link="l{}"/><child link="l{k}"/><origin xyz="0 0 0.1"/><axis xyz="0 1 0"/></joint>"#,
            k - 1
        );
    }
    s += "</robot>";
    let e = refused(
        load_with(
            &s,
            &LoadOptions {
                tool_link: Some("l8".into()),
                ..LoadOptions::default()
            },
        ),
        &["8 moving joints", "j1", "j8", "MAX_JOINTS = 7"],
    );
    assert!(matches!(
        e,
        DescriptionError::TooManyJoints { count: 8, .. }
    ));
    assert_eq!(MAX_JOINTS, 7);
    // By default the tool is the end of the longest chain that fits.
    let m = load(&s).unwrap();
    assert_eq!((m.dof(), m.tool_link.as_str()), (7, "l7"));
}

#[test]
fn per_joint_tables_name_joints_the_urdf_has_not() {
    let m = load(ARM).unwrap();
    assert!(
        m.check_joint_names(["shoulder", "elbow"], "the drive table")
            .is_ok()
    );
    let e = m
        .check_joint_names(["shoulder", "wrist"], "the drive table")
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        "arm.urdf: joint 'wrist' (in the drive table) is not in the URDF"
    );
    let e = m.check_joint_names(["tip"], "the drive table").unwrap_err();
    assert_eq!(
        e.to_string(),
        "arm.urdf: joint 'tip' (in the drive table) is not on the chain from base to tool"
    );
    // The locked positions are such a table too.
    let e = refused(
        load_with(
            ARM,
            &LoadOptions {
                locked: vec![("wrist".into(), 0.1)],
                ..LoadOptions::default()
            },
        ),
        &["joint 'wrist'", "locked joints", "not in the URDF"],
    );
    assert!(matches!(e, DescriptionError::UnknownJoint { .. }));
    let e = refused(
        load_with(
            ARM,
            &LoadOptions {
                locked: vec![("elbow".into(), 0.1)],
                ..LoadOptions::default()
            },
        ),
        &["joint 'elbow'", "on the chain", "cannot be locked"],
    );
    assert!(matches!(e, DescriptionError::LockedOnChain { .. }));
}

#[test]
fn a_zero_axis_names_the_joint() {
    let e = refused(
        load(&arm_with(
            r#"<axis xyz="0 0 1"/>"#,
            r#"<axis xyz="0 0 0"/>"#,
        )),
        &["joint 'shoulder'", "axis is the zero vector"],
    );
    assert!(matches!(e, DescriptionError::ZeroAxis { .. }));
}

#[test]
fn limits_the_wrong_way_round_name_the_joint() {
    let e = refused(
        load(&arm_with(
            r#"lower="-2" upper="2""#,
            r#"lower="2" upper="-2""#,
        )),
        &["joint 'shoulder'", "lower limit 2", "upper limit -2"],
    );
    assert!(matches!(e, DescriptionError::BadLimits { .. }));
    // URDF 1.2 checks it in the parser; the joint is still named.
    let v12 = arm_with(
        r#"<robot name="arm">"#,
        r#"<robot name="arm" version="1.2">"#,
    );
    let text = v12.replacen(r#"lower="-2" upper="2""#, r#"lower="2" upper="-2""#, 1);
    refused(load(&text), &["joint [shoulder]", "upper position limit"]);
}

#[test]
fn a_joint_that_moves_no_mass() {
    // Everything after the elbow massless: M is singular.
    let text = arm_with(
        r#"<link name="fore"><inertial><origin xyz="0.1 0 0"/><mass value="0.5"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/></inertial></link>"#,
        r#"<link name="fore"/>"#,
    );
    let e = refused(load(&text), &["joint 'elbow'", "moves no mass"]);
    assert!(matches!(e, DescriptionError::Massless { .. }));
    // A massless link between two moving joints is fine.
    let mid = arm_with(
        r#"<link name="upper"><inertial><origin xyz="0.1 0 0"/><mass value="1.0"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>"#,
        r#"<link name="upper"/>"#,
    );
    assert_eq!(load(&mid).unwrap().dof(), 2);
}

#[test]
fn a_code_path_for_another_joint_count() {
    let m = load(ARM).unwrap();
    assert!(m.fixed::<2>().is_ok());
    let e = m.fixed::<3>().unwrap_err();
    assert_eq!(
        e.to_string(),
        "arm.urdf: the chain has 2 moving joints, this code path is built for 3"
    );
}

#[test]
fn not_xml_at_all() {
    let e = refused(load("<robot><link name="), &["the document"]);
    assert!(matches!(e, DescriptionError::Parse { .. }));
}

#[test]
fn numbers_too_large_for_the_dynamics() {
    let e = refused(
        load(
            &arm_with(r#"<mass value="0.5"/>"#, r#"<mass value="1e308"/>"#)
                .replace(
                    r#"<origin xyz="0.25 0 0"/>"#,
                    r#"<origin xyz="1e308 0 0"/>"#,
                )
                .replace(r#"<origin xyz="0.3 0 0"/>"#, r#"<origin xyz="1e200 0 0"/>"#),
        ),
        &["joint '", "not finite at the reference pose"],
    );
    assert!(matches!(e, DescriptionError::MassNotFinite { .. }), "{e:?}");
}
