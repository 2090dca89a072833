//! The four controllers of the paper behind one type, chosen at run time
//! without allocation (the servo switches between them on command), for
//! any arm: the planar closed form or a description's chain.

use mbfc_config::{Config, ControllerKind, PostureSiteConfig};
use mbfc_control::{
    ArmDynamics, ArmTerms, ForceController, ForceInput, ForceOutput, MatchedModel,
    ModelBasedController, NullSpacePosture, PlanarArm2, PointMassModel, PostureSite,
    ProportionalController, SVector,
};

#[derive(Debug, Clone, Copy)]
/// One of the paper's four controllers, for an arm with N joints and a task space of D coordinates.
pub enum ArmController<A, const N: usize, const D: usize> {
    /// Model-based with the matched model.
    Matched(ModelBasedController<A, MatchedModel, N, D>),
    /// Model-based with the point-mass model.
    PointMass(ModelBasedController<A, PointMassModel, N, D>),
    /// Proportional force control (p1 or p2).
    Proportional(ProportionalController<A>),
}

/// The paper's planar arm's controllers.
pub type PlanarController = ArmController<PlanarArm2, 2, 2>;

impl ArmController<PlanarArm2, 2, 2> {
    /// For the configuration's planar arm (its closed form).
    pub fn from_config(c: &Config, kind: ControllerKind) -> Self {
        Self::new(c, kind, c.arm.arm())
    }
}

impl<A: ArmDynamics<N, D> + Copy, const N: usize, const D: usize> ArmController<A, N, D> {
    /// The configuration's controller `kind` on `arm`.
    pub fn new(c: &Config, kind: ControllerKind, arm: A) -> Self {
        let kv = SVector::<f64, N>::repeat(c.control.kv);
        let k = &c.control;
        let posture =
            (N > D && (k.null_space_stiffness > 0.0 || k.null_space_damping > 0.0)).then(|| {
                NullSpacePosture {
                    rest: crate::robot::start_q_at::<N>(c, c.telerobotic.start),
                    stiffness: k.null_space_stiffness,
                    damping: k.null_space_damping,
                    site: match k.null_space_posture {
                        PostureSiteConfig::Robot => PostureSite::Robot,
                        PostureSiteConfig::Model => PostureSite::Model,
                    },
                }
            });
        match kind {
            ControllerKind::Matched => ArmController::Matched(
                ModelBasedController::new(
                    arm,
                    MatchedModel {
                        eps: c.control.matched_eps,
                    },
                    kv,
                )
                .with_posture(posture),
            ),
            ControllerKind::PointMass => ArmController::PointMass(
                ModelBasedController::new(
                    arm,
                    PointMassModel {
                        mass: c.control.point_mass_kg,
                    },
                    kv,
                )
                .with_posture(posture),
            ),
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

impl<A: ArmDynamics<N, D>, const N: usize, const D: usize> ForceController<N, D>
    for ArmController<A, N, D>
{
    fn step(&mut self, input: &ForceInput<N, D>) -> ForceOutput<N> {
        match self {
            ArmController::Matched(c) => c.step(input),
            ArmController::PointMass(c) => c.step(input),
            ArmController::Proportional(c) => c.step(input),
        }
    }

    fn step_with(&mut self, input: &ForceInput<N, D>, terms: &ArmTerms<N, D>) -> ForceOutput<N> {
        match self {
            ArmController::Matched(c) => c.step_with(input, terms),
            ArmController::PointMass(c) => c.step_with(input, terms),
            ArmController::Proportional(c) => c.step_with(input, terms),
        }
    }

    fn reset(&mut self) {
        match self {
            ArmController::Matched(c) => ForceController::reset(c),
            ArmController::PointMass(c) => ForceController::reset(c),
            ArmController::Proportional(c) => ForceController::<N, D>::reset(c),
        }
    }
}
