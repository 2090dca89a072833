//! The operator's hand as an impedance: a mass–damper–spring whose spring and
//! damper are attached to the motion the operator intends, pushed by the
//! force the teleoperator feeds back. A human arm holding a haptic device is
//! about 1–2 kg, 5–20 N s/m, 100–500 N/m.

use nalgebra::SVector;

#[derive(Debug, Clone, Copy, PartialEq)]
/// The simulated operator's hand: a mass held by a spring–damper to where the operator intends it to be.
pub struct HandParams {
    /// kg
    pub mass: f64,
    /// N s/m, relative to the intended velocity.
    pub damping: f64,
    /// N/m, relative to the intended position.
    pub stiffness: f64,
}

impl HandParams {
    /// 1.5 kg, 10 N s/m, 300 N/m.
    pub const DEFAULT: HandParams = HandParams {
        mass: 1.5,
        damping: 10.0,
        stiffness: 300.0,
    };
}

/// `m ẍ = k (x_ref − x) + b (ẋ_ref − ẋ) + f`, integrated by semi-implicit
/// Euler with the force held over the step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorHand<const D: usize> {
    /// Its mass, damping and stiffness.
    pub params: HandParams,
    x: SVector<f64, D>,
    v: SVector<f64, D>,
}

impl<const D: usize> OperatorHand<D> {
    /// At rest at `x0`.
    pub fn new(params: HandParams, x0: SVector<f64, D>) -> Self {
        OperatorHand {
            params,
            x: x0,
            v: SVector::zeros(),
        }
    }

    /// Position now, m.
    pub fn position(&self) -> SVector<f64, D> {
        self.x
    }

    /// Velocity now, m/s.
    pub fn velocity(&self) -> SVector<f64, D> {
        self.v
    }

    /// Advance by `dt` toward the intended position/velocity under the
    /// external force `force` (the force the teleoperator applies to the hand).
    pub fn step(
        &mut self,
        x_ref: &SVector<f64, D>,
        v_ref: &SVector<f64, D>,
        force: &SVector<f64, D>,
        dt: f64,
    ) {
        let p = &self.params;
        let pull = (x_ref - self.x) * p.stiffness + (v_ref - self.v) * p.damping;
        self.v += (pull + force) * (dt / p.mass);
        self.x += self.v * dt;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn hand_follows_its_intent_and_yields_to_a_force_by_its_stiffness() {
        let mut hand = OperatorHand::new(HandParams::DEFAULT, Vector2::zeros());
        let target = Vector2::new(0.1, 0.0);
        let push = Vector2::new(-6.0, 0.0);
        for _ in 0..20_000 {
            hand.step(&target, &Vector2::zeros(), &push, 1e-3);
        }
        // Static balance k (x_ref − x) = −f: it yields 6/300 = 20 mm.
        assert!(
            (hand.position().x - 0.08).abs() < 1e-6,
            "{}",
            hand.position().x
        );
        assert!(hand.velocity().norm() < 1e-9);
    }

    #[test]
    fn hand_tracks_a_moving_intent() {
        let mut hand = OperatorHand::new(HandParams::DEFAULT, Vector2::zeros());
        let v = Vector2::new(0.2, 0.0);
        for k in 0..5000 {
            let t = k as f64 * 1e-3;
            hand.step(&(v * t), &v, &Vector2::zeros(), 1e-3);
        }
        // The damper acts on the velocity error, so a steady motion has no lag.
        assert!((hand.position().x - 0.2 * 5.0).abs() < 2e-3);
        assert!((hand.velocity().x - 0.2).abs() < 1e-3);
    }
}
