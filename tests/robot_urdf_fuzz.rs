//! Mutated URDFs through `mbfc robot show`: a mutant the library refuses
//! exits 2 with the same message (file, element, what is wrong), one it
//! loads exits 0, and none panics. The 200-mutant run against the library
//! itself is shared/dynamics/tests/fuzz.rs; the mutations are its
//! (shared/dynamics/tests/common/mutate.rs).

mod common;

#[path = "../shared/dynamics/tests/common/mutate.rs"]
mod mutate;

use common::{run_mbfc, scratch_dir, workspace_root};
use mbfc_dynamics::{LoadOptions, RobotModel};
use mutate::{NAMES_AN_ELEMENT, Rng, mutate};

#[test]
fn mutants_through_robot_show_exit_2_naming_what_is_wrong() {
    let dir = scratch_dir("robot-urdf-fuzz");
    let sources = [
        "config/robots/panda.urdf",
        "config/robots/ur5_robot.urdf",
        "config/robots/planar2.urdf",
    ];
    let mut rng = Rng(0xf022);
    let (mut refused, mut loaded) = (0, 0);
    let mut case = 0;
    while refused < 8 || loaded < 3 {
        case += 1;
        assert!(case < 500, "no mix of mutants after 500 tries");
        let src = sources[case % sources.len()];
        let text = std::fs::read_to_string(workspace_root().join(src)).expect("shipped URDF");
        let (text, what) = mutate(&text, &mut rng);
        let path = dir.join(format!("mutant-{case}.urdf"));
        std::fs::write(&path, &text).expect("write mutant");
        let lib = RobotModel::from_file(&path, &LoadOptions::default());
        if (lib.is_ok() && loaded >= 3) || (lib.is_err() && refused >= 8) {
            continue;
        }
        let out = run_mbfc(&["robot", "show", path.to_str().expect("utf-8 path")]);
        let err = String::from_utf8_lossy(&out.stderr);
        match lib {
            Ok(_) => {
                loaded += 1;
                assert_eq!(out.status.code(), Some(0), "{what:?}: {err}");
            }
            Err(e) => {
                refused += 1;
                assert_eq!(out.status.code(), Some(2), "{what:?}: {err}");
                let want = format!("mbfc robot: {e}");
                assert!(err.contains(&want), "{what:?}: `{want}` not in {err}");
                assert!(err.contains(path.to_str().unwrap_or("")), "{err}");
                assert!(NAMES_AN_ELEMENT.iter().any(|w| err.contains(w)), "{err}");
            }
        }
    }
}
