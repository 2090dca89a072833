//! One joint's feedback state: its angle and velocity from its drive's
//! TPDOs, and whether its drive is enabled as wanted.

use mbfc_can::cia402::DriveState;
use mbfc_can::master::AxisFeedback;

/// Cycles a joint velocity is held at most before positions are
/// differenced across an unclean cycle anyway.
pub(super) const MAX_HELD_VELOCITY: u32 = 5;

/// The cycle a feedback arrived in, for the velocity's time base.
#[derive(Debug, Clone, Copy)]
pub(super) struct Clock {
    /// The servo's time in whole periods (ns).
    pub servo_ns: u64,
    /// The SYNC count.
    pub cycle: u64,
    pub period_ns: u64,
    /// See [`CanIoSettings::sync_ticked_drives`](super::CanIoSettings::sync_ticked_drives).
    pub sync_ticked: bool,
    pub velocity_feedback: bool,
}

/// What absorbing one axis' feedback counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Absorbed {
    /// No fresh TPDO this cycle: the last values stay.
    Stale,
    /// Fresh position; the velocity held (the cycle was not clean).
    Held,
    Fresh,
}

#[derive(Debug, Clone, Copy, Default)]
pub(super) struct JointState {
    pub q: f64,
    pub qd: f64,
    /// `servo_ns` of the last fresh position…
    fresh_ns: u64,
    /// …and its SYNC.
    fresh_cycle: u64,
    prev_fresh: bool,
    held: u32,
    pub state: Option<DriveState>,
    /// Since when (`servo_ns`) a drive wanted enabled is not.
    pub not_enabled_since: Option<u64>,
    pub enable_reported: bool,
}

impl JointState {
    /// Takes the axis' feedback of this cycle.
    pub fn absorb(&mut self, a: &AxisFeedback, clock: &Clock) -> Absorbed {
        self.state = a.state;
        let prev_fresh = std::mem::replace(&mut self.prev_fresh, a.fresh);
        if !a.fresh {
            return Absorbed::Stale;
        }
        let q = a.position_rad;
        // Difference positions only between two clean cycles: after a
        // missed or late TPDO the sample that counts as fresh may answer
        // an earlier SYNC, and a difference across it is off by a factor
        // (½, then 2): hold the velocity instead, for a cycle or two.
        let clean = prev_fresh && a.late_tpdos == 0;
        let mut out = Absorbed::Fresh;
        match a.velocity_rad_s {
            Some(v) if clock.velocity_feedback => self.qd = v,
            _ if clean || self.held >= MAX_HELD_VELOCITY => {
                let dt_ns = if clock.sync_ticked {
                    clock.cycle.saturating_sub(self.fresh_cycle).max(1) * clock.period_ns
                } else {
                    clock.servo_ns.saturating_sub(self.fresh_ns).max(1)
                };
                self.qd = (q - self.q) / (dt_ns as f64 * 1e-9);
                self.held = 0;
            }
            _ => {
                self.held += 1;
                out = Absorbed::Held;
            }
        }
        self.q = q;
        self.fresh_ns = clock.servo_ns;
        self.fresh_cycle = clock.cycle;
        out
    }

    /// Forget the enable watch (after a reset, every drive afresh).
    pub fn rearm(&mut self) {
        self.not_enabled_since = None;
        self.enable_reported = false;
    }
}
