//! The shipped descriptions load as documented.

mod common;
use common::*;

#[test]
fn shipped_descriptions_load() {
    for m in [panda(), ur5(), planar2()] {
        println!(
            "{}: {} joints, base {}, tool {}, moving mass {:.4}, total {:.4}",
            m.name,
            m.dof(),
            m.base_link,
            m.tool_link,
            m.moving_mass(),
            m.total_mass()
        );
        for l in &m.locked {
            println!("  locked {} at {} into body {}", l.name, l.position, l.body);
        }
    }
}
