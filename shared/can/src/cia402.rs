//! CiA 402 (IEC 61800-7-201) drive state machine: statusword decoding,
//! controlword commands, a master-side [`Sequencer`] and the drive-side
//! [`DriveStateMachine`] used by virtual drives.
//!
//! ```text
//!  Start ─0→ Not ready to switch on ─1→ Switch on disabled ◀─────────┐
//!                                        │2 ▲7            ▲ 15       │9,10,12
//!                                        ▼  │             │          │
//!                                   Ready to switch on   Fault ◀14─ Fault reaction active ◀13─ (any)
//!                                        │3 ▲6 ▲8
//!                                        ▼  │  │
//!                                     Switched on
//!                                        │4 ▲5
//!                                        ▼  │
//!                                 Operation enabled ─11→ Quick stop active (─16→ back)
//! ```

use std::fmt;

/// Statusword bits (object 0x6041).
pub mod sw {
    /// Ready to switch on.
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    /// Switched on.
    pub const SWITCHED_ON: u16 = 1 << 1;
    /// Operation enabled.
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    /// Fault.
    pub const FAULT: u16 = 1 << 3;
    /// Voltage enabled.
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Active low: 0 = quick stop active.
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    /// Warning.
    pub const WARNING: u16 = 1 << 7;
    /// Remote: the drive obeys the controlword.
    pub const REMOTE: u16 = 1 << 9;
    /// Target reached.
    pub const TARGET_REACHED: u16 = 1 << 10;
    /// Internal limit active.
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
    /// Cyclic synchronous modes: the drive follows the command value.
    pub const FOLLOWING_COMMAND: u16 = 1 << 12;
}

/// Controlword values and bits (object 0x6040).
pub mod cw {
    /// Switch on.
    pub const SWITCH_ON: u16 = 1 << 0;
    /// Enable voltage.
    pub const ENABLE_VOLTAGE: u16 = 1 << 1;
    /// Active low: 0 = quick stop.
    pub const QUICK_STOP: u16 = 1 << 2;
    /// Enable operation.
    pub const ENABLE_OPERATION: u16 = 1 << 3;
    /// Fault reset on the rising edge.
    pub const FAULT_RESET: u16 = 1 << 7;
    /// Halt.
    pub const HALT: u16 = 1 << 8;

    /// Shutdown (transitions 2, 6, 8).
    pub const CMD_SHUTDOWN: u16 = 0x0006;
    /// Switch on (3) / disable operation (5).
    pub const CMD_SWITCH_ON: u16 = 0x0007;
    /// Enable operation (4, 16).
    pub const CMD_ENABLE_OPERATION: u16 = 0x000F;
    /// Disable voltage (7, 9, 10, 12).
    pub const CMD_DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop (7, 10, 11).
    pub const CMD_QUICK_STOP: u16 = 0x0002;
    /// Fault reset (15), on the 0 → 1 edge of bit 7.
    pub const CMD_FAULT_RESET: u16 = 0x0080;
}

/// The states of the CiA 402 power drive system state machine.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DriveState {
    /// Not ready to switch on: initialising.
    NotReadyToSwitchOn,
    /// Switch on disabled: where the drive starts after initialisation.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on: power stage ready, no torque.
    SwitchedOn,
    /// Operation enabled: the drive follows its commands.
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active: a fault detected, the drive reacting to it.
    FaultReactionActive,
    /// Fault: power stage off until a fault reset.
    Fault,
}

impl DriveState {
    /// Decodes a statusword with the standard masks (`xxxx xxxx x0xx 0000`
    /// style); `None` for bit patterns that match no state.
    pub const fn decode(statusword: u16) -> Option<DriveState> {
        match statusword & 0x004F {
            0x0000 => return Some(DriveState::NotReadyToSwitchOn),
            0x0040 => return Some(DriveState::SwitchOnDisabled),
            0x000F => return Some(DriveState::FaultReactionActive),
            0x0008 => return Some(DriveState::Fault),
            _ => {}
        }
        match statusword & 0x006F {
            0x0021 => Some(DriveState::ReadyToSwitchOn),
            0x0023 => Some(DriveState::SwitchedOn),
            0x0027 => Some(DriveState::OperationEnabled),
            0x0007 => Some(DriveState::QuickStopActive),
            _ => None,
        }
    }

    /// The state bits a drive reports in this state (bits 0–6, with
    /// "voltage enabled" where the power stage is energised).
    pub const fn statusword_bits(self) -> u16 {
        match self {
            DriveState::NotReadyToSwitchOn => 0x0000,
            DriveState::SwitchOnDisabled => 0x0040,
            DriveState::ReadyToSwitchOn => 0x0031,
            DriveState::SwitchedOn => 0x0033,
            DriveState::OperationEnabled => 0x0037,
            DriveState::QuickStopActive => 0x0017,
            DriveState::FaultReactionActive => 0x001F,
            DriveState::Fault => 0x0008,
        }
    }

    /// Fault or fault reaction active.
    pub const fn is_fault(self) -> bool {
        matches!(self, DriveState::Fault | DriveState::FaultReactionActive)
    }
}

impl fmt::Display for DriveState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DriveState::NotReadyToSwitchOn => "Not ready to switch on",
            DriveState::SwitchOnDisabled => "Switch on disabled",
            DriveState::ReadyToSwitchOn => "Ready to switch on",
            DriveState::SwitchedOn => "Switched on",
            DriveState::OperationEnabled => "Operation enabled",
            DriveState::QuickStopActive => "Quick stop active",
            DriveState::FaultReactionActive => "Fault reaction active",
            DriveState::Fault => "Fault",
        })
    }
}

/// Device-control commands encoded in controlword bits 0–3 (bit 7, fault
/// reset, is edge-triggered and handled separately).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Command {
    /// Shutdown: to ready to switch on.
    Shutdown,
    /// Also "disable operation" from Operation enabled.
    SwitchOn,
    /// Enable operation.
    EnableOperation,
    /// Disable voltage: to switch on disabled.
    DisableVoltage,
    /// Quick stop.
    QuickStop,
}

impl Command {
    /// The controlword for the command.
    pub const fn controlword(self) -> u16 {
        match self {
            Command::Shutdown => cw::CMD_SHUTDOWN,
            Command::SwitchOn => cw::CMD_SWITCH_ON,
            Command::EnableOperation => cw::CMD_ENABLE_OPERATION,
            Command::DisableVoltage => cw::CMD_DISABLE_VOLTAGE,
            Command::QuickStop => cw::CMD_QUICK_STOP,
        }
    }

    /// Decodes bits 0–3 by the standard's priority: disable voltage
    /// (`xx0x`) over quick stop (`x01x`) over shutdown (`x110`) over
    /// switch on (`0111`) / enable operation (`1111`).
    pub const fn decode(controlword: u16) -> Command {
        if controlword & cw::ENABLE_VOLTAGE == 0 {
            Command::DisableVoltage
        } else if controlword & cw::QUICK_STOP == 0 {
            Command::QuickStop
        } else if controlword & cw::SWITCH_ON == 0 {
            Command::Shutdown
        } else if controlword & cw::ENABLE_OPERATION == 0 {
            Command::SwitchOn
        } else {
            Command::EnableOperation
        }
    }
}

/// A numbered transition of the state diagram.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Transition(pub u8);

/// What the drive does on a quick stop (object 0x605A, reduced to the two
/// behaviours that matter for the state machine).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum QuickStopOption {
    /// Codes 1–4: stop, then Switch on disabled (transition 12).
    #[default]
    ToSwitchOnDisabled,
    /// Codes 5–8: stop and stay in Quick stop active; Enable operation
    /// returns to Operation enabled (transition 16).
    StayInQuickStop,
}

/// The drive side of the state machine: what a drive does on each
/// controlword and on internal events. Time advances with [`step`]
/// (the virtual drive steps on every SYNC).
///
/// [`step`]: DriveStateMachine::step
#[derive(Clone, Copy, Debug)]
pub struct DriveStateMachine {
    state: DriveState,
    last_cw: u16,
    quick_stop: QuickStopOption,
    fault_cause: bool,
    fault_reaction_steps: u16,
    quick_stop_steps: u16,
    countdown: u16,
}

impl DriveStateMachine {
    /// Transition 0 done: Not ready to switch on.
    pub const fn new(quick_stop: QuickStopOption) -> DriveStateMachine {
        DriveStateMachine {
            state: DriveState::NotReadyToSwitchOn,
            last_cw: 0,
            quick_stop,
            fault_cause: false,
            fault_reaction_steps: 1,
            quick_stop_steps: 1,
            countdown: 0,
        }
    }

    /// How many [`step`](Self::step)s the fault reaction and the quick-stop
    /// deceleration last (at least 1).
    pub fn set_timing(&mut self, fault_reaction_steps: u16, quick_stop_steps: u16) {
        self.fault_reaction_steps = fault_reaction_steps.max(1);
        self.quick_stop_steps = quick_stop_steps.max(1);
    }

    /// Current state.
    pub const fn state(&self) -> DriveState {
        self.state
    }

    /// Last controlword applied.
    pub const fn controlword(&self) -> u16 {
        self.last_cw
    }

    /// The statusword to report (state bits, remote, and "following the
    /// command value" while operation is enabled).
    pub const fn statusword(&self) -> u16 {
        let mut s = self.state.statusword_bits() | sw::REMOTE;
        if matches!(self.state, DriveState::OperationEnabled) {
            s |= sw::FOLLOWING_COMMAND;
        }
        s
    }

    /// True when the power stage applies the commanded torque.
    pub const fn torque_enabled(&self) -> bool {
        matches!(self.state, DriveState::OperationEnabled)
    }

    /// Transition 1: initialisation finished.
    pub fn init_complete(&mut self) -> Option<Transition> {
        if self.state == DriveState::NotReadyToSwitchOn {
            self.state = DriveState::SwitchOnDisabled;
            return Some(Transition(1));
        }
        None
    }

    /// Applies a controlword.
    pub fn on_controlword(&mut self, controlword: u16) -> Option<Transition> {
        let rising_reset =
            controlword & cw::FAULT_RESET != 0 && self.last_cw & cw::FAULT_RESET == 0;
        self.last_cw = controlword;
        use DriveState as S;
        match self.state {
            S::NotReadyToSwitchOn | S::FaultReactionActive => None,
            S::Fault => {
                if rising_reset && !self.fault_cause {
                    self.state = S::SwitchOnDisabled;
                    Some(Transition(15))
                } else {
                    None
                }
            }
            state => {
                let (next, t) = match (state, Command::decode(controlword)) {
                    (S::SwitchOnDisabled, Command::Shutdown) => (S::ReadyToSwitchOn, 2),
                    (S::ReadyToSwitchOn, Command::SwitchOn) => (S::SwitchedOn, 3),
                    // "Switch on + enable operation": 3 then 4 at once.
                    (S::ReadyToSwitchOn, Command::EnableOperation) => (S::OperationEnabled, 4),
                    (S::SwitchedOn, Command::EnableOperation) => (S::OperationEnabled, 4),
                    (S::OperationEnabled, Command::SwitchOn) => (S::SwitchedOn, 5),
                    (S::SwitchedOn, Command::Shutdown) => (S::ReadyToSwitchOn, 6),
                    (S::ReadyToSwitchOn, Command::DisableVoltage | Command::QuickStop) => {
                        (S::SwitchOnDisabled, 7)
                    }
                    (S::OperationEnabled, Command::Shutdown) => (S::ReadyToSwitchOn, 8),
                    (S::OperationEnabled, Command::DisableVoltage) => (S::SwitchOnDisabled, 9),
                    (S::SwitchedOn, Command::DisableVoltage | Command::QuickStop) => {
                        (S::SwitchOnDisabled, 10)
                    }
                    (S::OperationEnabled, Command::QuickStop) => {
                        self.countdown = self.quick_stop_steps;
                        (S::QuickStopActive, 11)
                    }
                    (S::QuickStopActive, Command::DisableVoltage) => (S::SwitchOnDisabled, 12),
                    (S::QuickStopActive, Command::EnableOperation)
                        if self.quick_stop == QuickStopOption::StayInQuickStop =>
                    {
                        (S::OperationEnabled, 16)
                    }
                    _ => return None,
                };
                self.state = next;
                Some(Transition(t))
            }
        }
    }

    /// Transition 13: a fault was detected. `persistent` keeps the cause
    /// present (fault reset refused) until [`clear_fault_cause`].
    ///
    /// [`clear_fault_cause`]: Self::clear_fault_cause
    pub fn raise_fault(&mut self, persistent: bool) -> Option<Transition> {
        self.fault_cause = persistent;
        if self.state.is_fault() {
            return None;
        }
        self.state = DriveState::FaultReactionActive;
        self.countdown = self.fault_reaction_steps;
        Some(Transition(13))
    }

    /// The fault cause went away; a fault reset may now succeed.
    pub fn clear_fault_cause(&mut self) {
        self.fault_cause = false;
    }

    /// Advances time by one step: completes the fault reaction
    /// (transition 14) and the quick stop (transition 12 with
    /// [`QuickStopOption::ToSwitchOnDisabled`]).
    pub fn step(&mut self) -> Option<Transition> {
        match self.state {
            DriveState::FaultReactionActive => {
                self.countdown = self.countdown.saturating_sub(1);
                if self.countdown == 0 {
                    self.state = DriveState::Fault;
                    return Some(Transition(14));
                }
                None
            }
            DriveState::QuickStopActive
                if self.quick_stop == QuickStopOption::ToSwitchOnDisabled =>
            {
                self.countdown = self.countdown.saturating_sub(1);
                if self.countdown == 0 {
                    self.state = DriveState::SwitchOnDisabled;
                    return Some(Transition(12));
                }
                None
            }
            _ => None,
        }
    }
}

/// What the master wants an axis to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Goal {
    /// Power stage off (Switch on disabled).
    #[default]
    Disabled,
    /// Operation enabled (torque follows the command).
    Enabled,
    /// Quick stop, then stay stopped.
    QuickStop,
    /// Reset a fault, then [`Goal::Disabled`].
    FaultReset,
}

/// Controlword that moves a drive in `state` one step towards Operation
/// enabled (the enable sequence 0x06 → 0x07 → 0x0F). Faults are not reset
/// here: that is an explicit request ([`Goal::FaultReset`]).
pub const fn enable_step(state: Option<DriveState>) -> u16 {
    match state {
        Some(DriveState::SwitchOnDisabled) => cw::CMD_SHUTDOWN,
        Some(DriveState::ReadyToSwitchOn) => cw::CMD_SWITCH_ON,
        Some(DriveState::SwitchedOn) | Some(DriveState::OperationEnabled) => {
            cw::CMD_ENABLE_OPERATION
        }
        // Leave quick stop through Switch on disabled, then re-enable.
        Some(DriveState::QuickStopActive) => cw::CMD_DISABLE_VOLTAGE,
        _ => cw::CMD_DISABLE_VOLTAGE,
    }
}

/// Cycles the fault-reset bit is held before it is dropped and pulsed
/// again (a drive whose fault persists needs a new rising edge).
pub const FAULT_RESET_HOLD: u16 = 20;

/// Master-side sequencer for one axis: given the latest statusword, yields
/// the controlword to send this cycle. Idempotent per state, so the one- to
/// two-cycle PDO latency between command and statusword is harmless.
#[derive(Clone, Copy, Debug, Default)]
pub struct Sequencer {
    goal: Goal,
    last_cw: u16,
    held: u16,
}

impl Sequencer {
    /// Goal [`Goal::Disabled`].
    pub const fn new() -> Sequencer {
        Sequencer {
            goal: Goal::Disabled,
            last_cw: 0,
            held: 0,
        }
    }

    /// Current goal.
    pub const fn goal(&self) -> Goal {
        self.goal
    }

    /// Sets the goal.
    pub fn set_goal(&mut self, goal: Goal) {
        if goal != self.goal {
            self.held = 0;
        }
        self.goal = goal;
    }

    /// The last controlword returned.
    pub const fn last_controlword(&self) -> u16 {
        self.last_cw
    }

    /// The controlword for this cycle.
    pub fn next_controlword(&mut self, statusword: u16) -> u16 {
        let state = DriveState::decode(statusword);
        let cwd = match self.goal {
            Goal::Disabled => cw::CMD_DISABLE_VOLTAGE,
            Goal::Enabled => enable_step(state),
            Goal::QuickStop => cw::CMD_QUICK_STOP,
            Goal::FaultReset => match state {
                Some(DriveState::Fault) => {
                    if self.last_cw & cw::FAULT_RESET == 0 {
                        self.held = 0;
                        cw::CMD_FAULT_RESET
                    } else if self.held < FAULT_RESET_HOLD {
                        self.held += 1;
                        cw::CMD_FAULT_RESET
                    } else {
                        cw::CMD_DISABLE_VOLTAGE
                    }
                }
                Some(DriveState::FaultReactionActive) => cw::CMD_DISABLE_VOLTAGE,
                _ => {
                    self.goal = Goal::Disabled;
                    cw::CMD_DISABLE_VOLTAGE
                }
            },
        };
        self.last_cw = cwd;
        cwd
    }

    /// Whether a non-zero torque may be commanded: goal Enabled and the
    /// drive reports Operation enabled.
    pub const fn torque_allowed(&self, statusword: u16) -> bool {
        matches!(self.goal, Goal::Enabled)
            && matches!(
                DriveState::decode(statusword),
                Some(DriveState::OperationEnabled)
            )
    }
}
