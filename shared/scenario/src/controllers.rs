//! The four controllers of the paper behind one type, chosen at run time
//! without allocation (the servo switches between them on command).

use mbfc_config::{Config, ControllerKind};
use mbfc_control::{
    ForceController, ForceInput, ForceOutput, MatchedModel, ModelBasedController, PlanarArm2,
    PointMassModel, ProportionalController, Vector2,
};

#[derive(Debug, Clone, Copy)]
pub enum ArmController {
    Matched(ModelBasedController<PlanarArm2, MatchedModel, 2, 2>),
    PointMass(ModelBasedController<PlanarArm2, PointMassModel, 2, 2>),
    Proportional(ProportionalController<PlanarArm2>),
}

impl ArmController {
    pub fn from_config(c: &Config, kind: ControllerKind) -> Self {
        let arm = c.arm.arm();
        let kv = Vector2::repeat(c.control.kv);
        match kind {
            ControllerKind::Matched => ArmController::Matched(ModelBasedController::new(
                arm,
                MatchedModel {
                    eps: c.control.matched_eps,
                },
                kv,
            )),
            ControllerKind::PointMass => ArmController::PointMass(ModelBasedController::new(
                arm,
                PointMassModel {
                    mass: c.control.point_mass_kg,
                },
                kv,
            )),
            ControllerKind::P1 => ArmController::Proportional(ProportionalController {
                arm,
                kp: c.control.p1_kp,
            }),
            ControllerKind::P2 => ArmController::Proportional(ProportionalController {
                arm,
                kp: c.control.p2_kp,
            }),
        }
    }
}

impl ForceController<2, 2> for ArmController {
    fn step(&mut self, input: &ForceInput<2, 2>) -> ForceOutput<2> {
        match self {
            ArmController::Matched(c) => c.step(input),
            ArmController::PointMass(c) => c.step(input),
            ArmController::Proportional(c) => c.step(input),
        }
    }

    fn reset(&mut self) {
        match self {
            ArmController::Matched(c) => ForceController::reset(c),
            ArmController::PointMass(c) => ForceController::reset(c),
            ArmController::Proportional(c) => ForceController::<2, 2>::reset(c),
        }
    }
}
