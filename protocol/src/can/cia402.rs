//! The CiA 402 drive profile: controlword commands, statusword states and
//! the state machine as a table, so that the gateway's bring-up and the
//! emulated drives follow exactly the same transitions.
//!
//! Values from ros2_canopen (`canopen_402_driver` command.cpp, state.hpp)
//! and python canopen (`canopen/profiles/p402.py`: `SW_MASK`,
//! `CW_*`), as collected in ../shared/notes/canopen.md section 3.2.

/// The states of the CiA 402 power state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    /// Initialising; not yet able to switch on.
    NotReadyToSwitchOn,
    /// Power stage off, waiting for Shutdown.
    SwitchOnDisabled,
    /// After Shutdown.
    ReadyToSwitchOn,
    /// After Switch on: power stage on, not enabled.
    SwitchedOn,
    /// Enabled: the drive follows its setpoint.
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Reacting to a fault.
    FaultReactionActive,
    /// Faulted; a fault reset (rising edge of bit 7) is needed.
    Fault,
}

/// A controlword command (the bits 0-3 and 7 pattern).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// 0x0006.
    Shutdown,
    /// 0x0007.
    SwitchOn,
    /// 0x000F.
    EnableOperation,
    /// 0x0000.
    DisableVoltage,
    /// 0x0002.
    QuickStop,
    /// 0x0007 from Operation enabled (disable operation).
    DisableOperation,
    /// 0x0080 (rising edge of bit 7).
    FaultReset,
}

impl Command {
    /// The controlword value.
    pub fn controlword(self) -> u16 {
        match self {
            Command::Shutdown => 0x0006,
            Command::SwitchOn | Command::DisableOperation => 0x0007,
            Command::EnableOperation => 0x000f,
            Command::DisableVoltage => 0x0000,
            Command::QuickStop => 0x0002,
            Command::FaultReset => 0x0080,
        }
    }

    /// The command a controlword encodes (bits 0-3 and 7; the others are
    /// mode specific), after the standard's command coding table.
    pub fn from_controlword(cw: u16) -> Option<Command> {
        if cw & 0x0080 != 0 {
            return Some(Command::FaultReset);
        }
        match cw & 0x000f {
            0x0006 | 0x000e => Some(Command::Shutdown),
            0x0007 => Some(Command::SwitchOn),
            0x000f => Some(Command::EnableOperation),
            0x0002 | 0x000a => Some(Command::QuickStop),
            v if v & 0x0002 == 0 => Some(Command::DisableVoltage),
            _ => None,
        }
    }
}

/// (mask, value) of each state in the statusword (p402.py `SW_MASK`).
const STATUS: [(State, u16, u16); 8] = [
    (State::NotReadyToSwitchOn, 0x4f, 0x00),
    (State::SwitchOnDisabled, 0x4f, 0x40),
    (State::ReadyToSwitchOn, 0x6f, 0x21),
    (State::SwitchedOn, 0x6f, 0x23),
    (State::OperationEnabled, 0x6f, 0x27),
    (State::QuickStopActive, 0x6f, 0x07),
    (State::FaultReactionActive, 0x4f, 0x0f),
    (State::Fault, 0x4f, 0x08),
];

impl State {
    /// The state a statusword reports, if any.
    pub fn from_statusword(sw: u16) -> Option<State> {
        STATUS
            .iter()
            .find(|(_, mask, value)| sw & mask == *value)
            .map(|(s, _, _)| *s)
    }

    /// The state's statusword bits (other bits clear, but for bit 4
    /// "voltage enabled" set where the power stage is on).
    pub fn statusword(self) -> u16 {
        let (_, _, value) = STATUS
            .iter()
            .find(|(s, _, _)| *s == self)
            .expect("every state is in the table");
        let voltage = matches!(
            self,
            State::SwitchedOn | State::OperationEnabled | State::QuickStopActive
        );
        value | if voltage { 0x0010 } else { 0 }
    }

    /// Whether the drive follows its setpoint in this state.
    pub fn is_enabled(self) -> bool {
        self == State::OperationEnabled
    }
}

/// The state machine's transitions triggered by a command (CiA 402
/// transitions 2-12 and 15-16; the automatic ones, 0-1, 13-14, are the
/// drive's own business). `None`: the command is not valid in that state,
/// and a strict drive stays where it is.
pub fn transition(from: State, command: Command) -> Option<State> {
    use Command as C;
    use State as S;
    Some(match (from, command) {
        (S::SwitchOnDisabled, C::Shutdown) => S::ReadyToSwitchOn, // 2
        (S::ReadyToSwitchOn, C::SwitchOn) => S::SwitchedOn,       // 3
        (S::SwitchedOn, C::EnableOperation) => S::OperationEnabled, // 4
        (S::OperationEnabled, C::DisableOperation | C::SwitchOn) => S::SwitchedOn, // 5
        (S::SwitchedOn, C::Shutdown) => S::ReadyToSwitchOn,       // 6
        (S::ReadyToSwitchOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled, // 7
        (S::OperationEnabled, C::Shutdown) => S::ReadyToSwitchOn, // 8
        (S::OperationEnabled, C::DisableVoltage) => S::SwitchOnDisabled, // 9
        (S::SwitchedOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled, // 10
        (S::OperationEnabled, C::QuickStop) => S::QuickStopActive, // 11
        (S::QuickStopActive, C::DisableVoltage) => S::SwitchOnDisabled, // 12
        (S::Fault, C::FaultReset) => S::SwitchOnDisabled,         // 15
        (S::QuickStopActive, C::EnableOperation) => S::OperationEnabled, // 16
        _ => return None,
    })
}

/// The commands that bring a drive from `from` to Operation enabled, in
/// order (the gateway's bring-up); empty when already there.
pub fn path_to_operation_enabled(from: State) -> Vec<Command> {
    use Command as C;
    match from {
        State::Fault => vec![C::FaultReset, C::Shutdown, C::SwitchOn, C::EnableOperation],
        State::SwitchOnDisabled | State::NotReadyToSwitchOn => {
            vec![C::Shutdown, C::SwitchOn, C::EnableOperation]
        }
        State::ReadyToSwitchOn => vec![C::SwitchOn, C::EnableOperation],
        State::SwitchedOn | State::QuickStopActive => vec![C::EnableOperation],
        State::OperationEnabled => vec![],
        State::FaultReactionActive => vec![],
    }
}

/// Modes of operation, object 0x6060 (p402.py `OperationMode`).
pub const MODE_CYCLIC_SYNCHRONOUS_POSITION: i8 = 8;
/// Profile position mode.
pub const MODE_PROFILE_POSITION: i8 = 1;

#[cfg(test)]
mod tests {
    use super::*;

    /// The statusword values of python canopen's p402.py / the notes'
    /// table decode to their states, and every state's own statusword
    /// decodes back to it.
    #[test]
    fn statusword_table() {
        for (sw, state) in [
            (0x0000, State::NotReadyToSwitchOn),
            (0x0040, State::SwitchOnDisabled),
            (0x0250, State::SwitchOnDisabled),
            (0x0021, State::ReadyToSwitchOn),
            (0x0231, State::ReadyToSwitchOn),
            (0x0233, State::SwitchedOn),
            (0x0237, State::OperationEnabled),
            (0x1637, State::OperationEnabled),
            (0x0217, State::QuickStopActive),
            (0x000f, State::FaultReactionActive),
            (0x0008, State::Fault),
            (0x0218, State::Fault),
        ] {
            assert_eq!(State::from_statusword(sw), Some(state), "{sw:#06x}");
        }
        for (s, _, _) in STATUS {
            assert_eq!(State::from_statusword(s.statusword()), Some(s));
        }
    }

    /// ros2_canopen command.cpp's controlwords: shutdown 0x06, switch on
    /// 0x07, enable operation 0x0F, disable voltage 0x00, quick stop 0x02,
    /// fault reset 0x80.
    #[test]
    fn controlword_commands() {
        for c in [
            Command::Shutdown,
            Command::SwitchOn,
            Command::EnableOperation,
            Command::DisableVoltage,
            Command::QuickStop,
            Command::FaultReset,
        ] {
            assert_eq!(Command::from_controlword(c.controlword()), Some(c));
        }
        assert_eq!(
            Command::from_controlword(0x001f),
            Some(Command::EnableOperation)
        );
        assert_eq!(Command::from_controlword(0x0003), None);
    }

    /// The bring-up path is legal at every step, and skipping a step (0x0F
    /// straight from Switch on disabled) is refused, as a strict drive does.
    #[test]
    fn bring_up_follows_the_table_and_shortcuts_are_refused() {
        for start in [
            State::Fault,
            State::SwitchOnDisabled,
            State::ReadyToSwitchOn,
            State::SwitchedOn,
            State::QuickStopActive,
        ] {
            let mut s = start;
            for c in path_to_operation_enabled(start) {
                s = transition(s, c).unwrap_or_else(|| panic!("{c:?} from {s:?}"));
            }
            assert_eq!(s, State::OperationEnabled, "from {start:?}");
        }
        assert_eq!(
            transition(State::SwitchOnDisabled, Command::EnableOperation),
            None
        );
        assert_eq!(
            transition(State::ReadyToSwitchOn, Command::EnableOperation),
            None
        );
        assert_eq!(transition(State::Fault, Command::Shutdown), None);
    }
}
