//! 200 mutated copies of the shipped descriptions (seeded): loading never
//! panics, and each either loads (and its dynamics run without panicking)
//! or is refused with a message that starts with the file and names the
//! element that is wrong.

mod common;

use common::mutate::{NAMES_AN_ELEMENT, mutate};
use common::{Rng, robot_path};
use mbfc_dynamics::{Data, FixedModel, LoadOptions, RobotModel, WithJoints};
use nalgebra::SVector;

struct Exercise(u64);

impl WithJoints for Exercise {
    type Output = ();
    fn run<const N: usize>(self, model: FixedModel<N>) {
        let mut rng = Rng(self.0);
        let mut d = Data::<N>::new();
        for _ in 0..5 {
            let q = SVector::<f64, N>::from_fn(|_, _| rng.range(-3.0, 3.0));
            let qd = SVector::<f64, N>::from_fn(|_, _| rng.range(-2.0, 2.0));
            model.compute_all(&mut d, &q, &qd);
            std::hint::black_box(model.rnea(&mut d, &q, &qd, &qd));
        }
    }
}

#[test]
fn mutated_descriptions_load_or_name_what_is_wrong() {
    let sources = [
        ("panda.urdf", "panda_hand_tcp"),
        ("ur5_robot.urdf", "tool0"),
        ("planar2.urdf", "tool"),
    ];
    let texts: Vec<String> = sources
        .iter()
        .map(|(f, _)| std::fs::read_to_string(robot_path(f)).expect("shipped URDF"))
        .collect();
    let mut rng = Rng(0x5eed_0022);
    let (mut loaded, mut refused) = (0, 0);
    let mut kinds = std::collections::BTreeMap::<String, usize>::new();
    for case in 0..200 {
        let k = case % sources.len();
        let (text, what) = mutate(&texts[k], &mut rng);
        let file = format!("mutant-{case}-{}", sources[k].0);
        // Half of them with the tool named, half with the defaults.
        let opts = LoadOptions {
            tool_link: (case % 2 == 0).then(|| sources[k].1.to_string()),
            ..LoadOptions::default()
        };
        let result = std::panic::catch_unwind(|| RobotModel::from_urdf_str(&text, &file, &opts));
        let result = result.unwrap_or_else(|_| panic!("{file} ({what:?}) panicked"));
        match result {
            Ok(model) => {
                loaded += 1;
                let ran = std::panic::catch_unwind(|| model.dispatch(Exercise(case as u64)));
                assert!(ran.is_ok(), "{file} ({what:?}): the dynamics panicked");
            }
            Err(e) => {
                refused += 1;
                let msg = e.to_string();
                assert!(msg.starts_with(&file), "{file} ({what:?}): {msg}");
                assert!(
                    NAMES_AN_ELEMENT.iter().any(|w| msg.contains(w)),
                    "{file} ({what:?}) names no element: {msg}"
                );
                if std::env::var_os("FUZZ_SHOW").is_some() {
                    println!("{what:?} → {msg}");
                }
                let kind = format!("{e:?}");
                let kind = kind.split([' ', '{', '(']).next().unwrap_or("").to_string();
                *kinds.entry(kind).or_default() += 1;
            }
        }
    }
    println!("200 mutants: {loaded} loaded, {refused} refused: {kinds:?}");
    assert!(
        refused > 50 && loaded > 20,
        "{loaded} loaded, {refused} refused"
    );
}
