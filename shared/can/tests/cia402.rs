//! Every transition of the CiA 402 state diagram, drive side and master side.

use mbfc_can::cia402::{
    Command, DriveState, DriveStateMachine, FAULT_RESET_HOLD, Goal, QuickStopOption, Sequencer,
    Transition, cw, enable_step,
};

use DriveState as S;

fn sm() -> DriveStateMachine {
    DriveStateMachine::new(QuickStopOption::ToSwitchOnDisabled)
}

/// A machine driven into `target` through the normal path.
fn at(target: DriveState, opt: QuickStopOption) -> DriveStateMachine {
    let mut m = DriveStateMachine::new(opt);
    if target == S::NotReadyToSwitchOn {
        return m;
    }
    m.init_complete();
    let path: &[u16] = match target {
        S::SwitchOnDisabled => &[],
        S::ReadyToSwitchOn => &[0x06],
        S::SwitchedOn => &[0x06, 0x07],
        S::OperationEnabled => &[0x06, 0x07, 0x0F],
        S::QuickStopActive => &[0x06, 0x07, 0x0F, 0x02],
        S::FaultReactionActive | S::Fault => {
            m.raise_fault(false);
            if target == S::Fault {
                m.step();
            }
            &[]
        }
        S::NotReadyToSwitchOn => unreachable!(),
    };
    for c in path {
        m.on_controlword(*c);
    }
    assert_eq!(m.state(), target);
    m
}

fn check(from: DriveState, cwd: u16, to: DriveState, t: u8) {
    check_opt(from, QuickStopOption::ToSwitchOnDisabled, cwd, to, t)
}

fn check_opt(from: DriveState, opt: QuickStopOption, cwd: u16, to: DriveState, t: u8) {
    let mut m = at(from, opt);
    assert_eq!(
        m.on_controlword(cwd),
        Some(Transition(t)),
        "{from} + {cwd:#06x} should take transition {t}"
    );
    assert_eq!(m.state(), to, "{from} + {cwd:#06x}");
    assert_eq!(DriveState::decode(m.statusword()), Some(to));
}

#[test]
fn transitions_0_and_1_power_on() {
    let mut m = sm();
    assert_eq!(m.state(), S::NotReadyToSwitchOn); // 0
    assert_eq!(m.on_controlword(0x06), None); // commands ignored while initialising
    assert_eq!(m.init_complete(), Some(Transition(1)));
    assert_eq!(m.state(), S::SwitchOnDisabled);
    assert_eq!(m.init_complete(), None);
}

#[test]
fn transitions_2_to_12_by_command() {
    check(S::SwitchOnDisabled, 0x06, S::ReadyToSwitchOn, 2);
    check(S::ReadyToSwitchOn, 0x07, S::SwitchedOn, 3);
    check(S::SwitchedOn, 0x0F, S::OperationEnabled, 4);
    check(S::OperationEnabled, 0x07, S::SwitchedOn, 5);
    check(S::SwitchedOn, 0x06, S::ReadyToSwitchOn, 6);
    check(S::ReadyToSwitchOn, 0x00, S::SwitchOnDisabled, 7);
    check(S::ReadyToSwitchOn, 0x02, S::SwitchOnDisabled, 7);
    check(S::OperationEnabled, 0x06, S::ReadyToSwitchOn, 8);
    check(S::OperationEnabled, 0x00, S::SwitchOnDisabled, 9);
    check(S::SwitchedOn, 0x00, S::SwitchOnDisabled, 10);
    check(S::SwitchedOn, 0x02, S::SwitchOnDisabled, 10);
    check(S::OperationEnabled, 0x02, S::QuickStopActive, 11);
    check(S::QuickStopActive, 0x00, S::SwitchOnDisabled, 12);
    // "Switch on + enable operation" from Ready: 3 and 4 at once.
    check(S::ReadyToSwitchOn, 0x0F, S::OperationEnabled, 4);
    // Don't-care bits do not change the command.
    check(S::SwitchOnDisabled, 0x0106 | 0x70, S::ReadyToSwitchOn, 2);
    check(S::OperationEnabled, 0x0005, S::SwitchOnDisabled, 9); // bit 1 low
}

#[test]
fn commands_without_transition() {
    let none = |from, cwd| {
        let mut m = at(from, QuickStopOption::ToSwitchOnDisabled);
        assert_eq!(m.on_controlword(cwd), None, "{from} + {cwd:#06x}");
        assert_eq!(m.state(), from);
    };
    none(S::SwitchOnDisabled, 0x07);
    none(S::SwitchOnDisabled, 0x0F);
    none(S::SwitchOnDisabled, 0x00);
    none(S::ReadyToSwitchOn, 0x06);
    none(S::SwitchedOn, 0x07);
    none(S::OperationEnabled, 0x0F);
    none(S::QuickStopActive, 0x02);
    none(S::QuickStopActive, 0x0F); // option 1–4: no way back
    none(S::QuickStopActive, 0x06);
    none(S::FaultReactionActive, 0x80);
    none(S::Fault, 0x0F);
}

#[test]
fn transition_12_quick_stop_completes() {
    let mut m = at(S::OperationEnabled, QuickStopOption::ToSwitchOnDisabled);
    m.set_timing(1, 3);
    assert_eq!(m.on_controlword(0x02), Some(Transition(11)));
    assert_eq!(m.step(), None);
    assert_eq!(m.step(), None);
    assert_eq!(m.step(), Some(Transition(12)));
    assert_eq!(m.state(), S::SwitchOnDisabled);
    // Option 5–8 stays in quick stop.
    let mut m = at(S::QuickStopActive, QuickStopOption::StayInQuickStop);
    for _ in 0..100 {
        assert_eq!(m.step(), None);
    }
    assert_eq!(m.state(), S::QuickStopActive);
    assert!(!m.torque_enabled());
}

#[test]
fn transition_16_back_from_quick_stop() {
    check_opt(
        S::QuickStopActive,
        QuickStopOption::StayInQuickStop,
        0x0F,
        S::OperationEnabled,
        16,
    );
}

#[test]
fn transitions_13_14_15_fault_path() {
    for from in [
        S::NotReadyToSwitchOn,
        S::SwitchOnDisabled,
        S::ReadyToSwitchOn,
        S::SwitchedOn,
        S::OperationEnabled,
        S::QuickStopActive,
    ] {
        let mut m = at(from, QuickStopOption::ToSwitchOnDisabled);
        assert_eq!(m.raise_fault(false), Some(Transition(13)), "from {from}");
        assert_eq!(m.state(), S::FaultReactionActive);
        assert_eq!(
            DriveState::decode(m.statusword()),
            Some(S::FaultReactionActive)
        );
        assert!(!m.torque_enabled());
    }
    let mut m = at(S::OperationEnabled, QuickStopOption::ToSwitchOnDisabled);
    m.set_timing(2, 1);
    m.raise_fault(false);
    assert_eq!(m.raise_fault(false), None); // already reacting
    assert_eq!(m.step(), None);
    assert_eq!(m.step(), Some(Transition(14)));
    assert_eq!(m.state(), S::Fault);
    assert_eq!(DriveState::decode(m.statusword()), Some(S::Fault));
    // Fault reset needs a rising edge of bit 7.
    let mut m = at(S::Fault, QuickStopOption::ToSwitchOnDisabled);
    assert_eq!(m.on_controlword(0x00), None);
    assert_eq!(m.on_controlword(0x80), Some(Transition(15)));
    assert_eq!(m.state(), S::SwitchOnDisabled);
    // Bit 7 held high from before the fault: no edge, no reset.
    let mut m = at(S::OperationEnabled, QuickStopOption::ToSwitchOnDisabled);
    m.on_controlword(0x8F);
    m.raise_fault(false);
    m.step();
    assert_eq!(m.on_controlword(0x80), None);
    assert_eq!(m.on_controlword(0x00), None);
    assert_eq!(m.on_controlword(0x80), Some(Transition(15)));
    // A persistent cause refuses the reset until cleared.
    let mut m = at(S::SwitchOnDisabled, QuickStopOption::ToSwitchOnDisabled);
    m.raise_fault(true);
    m.step();
    assert_eq!(m.on_controlword(0x80), None);
    m.on_controlword(0x00);
    m.clear_fault_cause();
    assert_eq!(m.on_controlword(0x80), Some(Transition(15)));
}

#[test]
fn statusword_decoding_masks() {
    let cases: &[(u16, Option<DriveState>)] = &[
        (0x0000, Some(S::NotReadyToSwitchOn)),
        (0x0010, Some(S::NotReadyToSwitchOn)),
        (0x0240, Some(S::SwitchOnDisabled)),
        (0x0250, Some(S::SwitchOnDisabled)),
        (0x0060, Some(S::SwitchOnDisabled)),
        (0x0221, Some(S::ReadyToSwitchOn)),
        (0x0231, Some(S::ReadyToSwitchOn)),
        (0x0233, Some(S::SwitchedOn)),
        (0x1637, Some(S::OperationEnabled)),
        (0x00A7, Some(S::OperationEnabled)), // warning bit set
        (0x0217, Some(S::QuickStopActive)),
        (0x021F, Some(S::FaultReactionActive)),
        (0x003F, Some(S::FaultReactionActive)),
        (0x0218, Some(S::Fault)),
        (0x0238, Some(S::Fault)),
        (0x0001, None),
        (0x0003, None),
        (0x0041, None),
    ];
    for (sw, st) in cases {
        assert_eq!(DriveState::decode(*sw), *st, "statusword {sw:#06x}");
    }
    for s in [
        S::NotReadyToSwitchOn,
        S::SwitchOnDisabled,
        S::ReadyToSwitchOn,
        S::SwitchedOn,
        S::OperationEnabled,
        S::QuickStopActive,
        S::FaultReactionActive,
        S::Fault,
    ] {
        assert_eq!(DriveState::decode(s.statusword_bits()), Some(s));
    }
}

#[test]
fn controlword_commands() {
    assert_eq!(Command::Shutdown.controlword(), 0x06);
    assert_eq!(Command::SwitchOn.controlword(), 0x07);
    assert_eq!(Command::EnableOperation.controlword(), 0x0F);
    assert_eq!(Command::DisableVoltage.controlword(), 0x00);
    assert_eq!(Command::QuickStop.controlword(), 0x02);
    assert_eq!(cw::CMD_FAULT_RESET, 0x80);
    for c in [
        Command::Shutdown,
        Command::SwitchOn,
        Command::EnableOperation,
        Command::DisableVoltage,
        Command::QuickStop,
    ] {
        assert_eq!(Command::decode(c.controlword()), c);
        assert_eq!(Command::decode(c.controlword() | 0x80), c);
    }
    assert_eq!(Command::decode(0x0004), Command::DisableVoltage);
    assert_eq!(Command::decode(0x000B), Command::QuickStop);
    assert_eq!(Command::decode(0x000E), Command::Shutdown);
}

#[test]
fn master_enable_step_per_state() {
    assert_eq!(enable_step(Some(S::SwitchOnDisabled)), 0x06);
    assert_eq!(enable_step(Some(S::ReadyToSwitchOn)), 0x07);
    assert_eq!(enable_step(Some(S::SwitchedOn)), 0x0F);
    assert_eq!(enable_step(Some(S::OperationEnabled)), 0x0F);
    assert_eq!(enable_step(Some(S::QuickStopActive)), 0x00);
    assert_eq!(enable_step(Some(S::NotReadyToSwitchOn)), 0x00);
    assert_eq!(enable_step(Some(S::FaultReactionActive)), 0x00);
    assert_eq!(enable_step(Some(S::Fault)), 0x00);
    assert_eq!(enable_step(None), 0x00);
}

/// Runs master sequencer against drive machine with `latency` cycles of
/// statusword delay; returns the controlwords sent until `done`.
fn run(
    seq: &mut Sequencer,
    m: &mut DriveStateMachine,
    latency: usize,
    max: usize,
    done: impl Fn(&DriveStateMachine) -> bool,
) -> Vec<u16> {
    let mut sent = Vec::new();
    let mut sws = std::collections::VecDeque::from(vec![m.statusword(); latency + 1]);
    for _ in 0..max {
        let sw = sws.pop_front().unwrap();
        let c = seq.next_controlword(sw);
        sent.push(c);
        m.on_controlword(c);
        m.step();
        sws.push_back(m.statusword());
        if done(m) {
            return sent;
        }
    }
    panic!(
        "not done after {max} cycles: {:?}, sent {sent:02X?}",
        m.state()
    );
}

#[test]
fn master_enable_sequence_from_switch_on_disabled() {
    let mut m = at(S::SwitchOnDisabled, QuickStopOption::ToSwitchOnDisabled);
    let mut seq = Sequencer::new();
    assert_eq!(seq.next_controlword(m.statusword()), 0x00); // goal Disabled
    seq.set_goal(Goal::Enabled);
    let sent = run(&mut seq, &mut m, 0, 10, |m| {
        m.state() == S::OperationEnabled
    });
    assert_eq!(sent, vec![0x06, 0x07, 0x0F]);
    assert!(seq.torque_allowed(m.statusword()));
    // With PDO latency (statusword two cycles late) it still converges and
    // never leaves the enable path.
    let mut m = at(S::SwitchOnDisabled, QuickStopOption::ToSwitchOnDisabled);
    let mut seq = Sequencer::new();
    seq.set_goal(Goal::Enabled);
    let sent = run(&mut seq, &mut m, 2, 30, |m| {
        m.state() == S::OperationEnabled
    });
    assert!(
        sent.iter().all(|c| [0x06, 0x07, 0x0F].contains(c)),
        "{sent:02X?}"
    );
    // From quick stop: out through Switch on disabled, then enable.
    let mut m = at(S::QuickStopActive, QuickStopOption::StayInQuickStop);
    let mut seq = Sequencer::new();
    seq.set_goal(Goal::Enabled);
    let sent = run(&mut seq, &mut m, 0, 10, |m| {
        m.state() == S::OperationEnabled
    });
    assert_eq!(sent, vec![0x00, 0x06, 0x07, 0x0F]);
}

#[test]
fn master_quick_stop_and_disable() {
    let mut m = at(S::OperationEnabled, QuickStopOption::ToSwitchOnDisabled);
    m.set_timing(1, 3);
    let mut seq = Sequencer::new();
    seq.set_goal(Goal::QuickStop);
    assert!(!seq.torque_allowed(m.statusword()));
    let sent = run(&mut seq, &mut m, 0, 10, |m| {
        m.state() == S::SwitchOnDisabled
    });
    assert!(sent.iter().all(|c| *c == 0x02));
    let mut m = at(S::OperationEnabled, QuickStopOption::ToSwitchOnDisabled);
    let mut seq = Sequencer::new();
    seq.set_goal(Goal::Disabled);
    let sent = run(&mut seq, &mut m, 0, 3, |m| m.state() == S::SwitchOnDisabled);
    assert_eq!(sent, vec![0x00]);
}

#[test]
fn master_fault_then_reset_then_switch_on_disabled() {
    let mut m = at(S::OperationEnabled, QuickStopOption::ToSwitchOnDisabled);
    let mut seq = Sequencer::new();
    seq.set_goal(Goal::Enabled);
    m.raise_fault(false);
    m.step();
    assert_eq!(m.state(), S::Fault);
    // Goal Enabled never resets a fault by itself.
    for _ in 0..5 {
        let c = seq.next_controlword(m.statusword());
        assert_eq!(c, 0x00);
        m.on_controlword(c);
    }
    assert_eq!(m.state(), S::Fault);
    assert!(!seq.torque_allowed(m.statusword()));
    seq.set_goal(Goal::FaultReset);
    let sent = run(&mut seq, &mut m, 1, 10, |m| {
        m.state() == S::SwitchOnDisabled
    });
    assert_eq!(sent, vec![0x80]);
    let c = seq.next_controlword(m.statusword());
    assert_eq!(c, 0x00);
    assert_eq!(seq.goal(), Goal::Disabled);
}

#[test]
fn master_fault_reset_repulses_when_the_fault_persists() {
    let mut m = at(S::SwitchOnDisabled, QuickStopOption::ToSwitchOnDisabled);
    m.raise_fault(true);
    m.step();
    let mut seq = Sequencer::new();
    seq.set_goal(Goal::FaultReset);
    let mut sent = Vec::new();
    for _ in 0..(FAULT_RESET_HOLD as usize + 3) {
        let c = seq.next_controlword(m.statusword());
        sent.push(c);
        m.on_controlword(c);
    }
    assert_eq!(sent[0], 0x80);
    assert!(
        sent[1..=FAULT_RESET_HOLD as usize]
            .iter()
            .all(|c| *c == 0x80)
    );
    assert_eq!(sent[FAULT_RESET_HOLD as usize + 1], 0x00);
    assert_eq!(sent[FAULT_RESET_HOLD as usize + 2], 0x80);
    m.clear_fault_cause();
    let sent = run(&mut seq, &mut m, 0, 50, |m| {
        m.state() == S::SwitchOnDisabled
    });
    assert!(sent.contains(&0x80));
}
