//! The CiA 402 power state machine (CiA 402-2, "drive state machine"): the states, the
//! controlword commands and the transitions a command triggers. The automatic transitions (0,
//! 1, 12 after a stop, 13, 14) are the drive's, in [`crate::Drive::step`].

/// A state of the CiA 402 power state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PowerState {
    /// NOT READY TO SWITCH ON: initialising after power-on (left by itself, transition 1).
    NotReadyToSwitchOn,
    /// SWITCH ON DISABLED.
    SwitchOnDisabled,
    /// READY TO SWITCH ON.
    ReadyToSwitchOn,
    /// SWITCHED ON: power stage ready, drive function disabled.
    SwitchedOn,
    /// OPERATION ENABLED: the drive function follows the mode of operation.
    OperationEnabled,
    /// QUICK STOP ACTIVE: stopping (and, for 0x605A 5-8, holding) on the quick stop function.
    QuickStopActive,
    /// FAULT REACTION ACTIVE: the fault reaction (0x605E) is running.
    FaultReactionActive,
    /// FAULT.
    Fault,
}

impl PowerState {
    /// Every state, in the order of the CiA 402 table.
    pub const ALL: [PowerState; 8] = [
        PowerState::NotReadyToSwitchOn,
        PowerState::SwitchOnDisabled,
        PowerState::ReadyToSwitchOn,
        PowerState::SwitchedOn,
        PowerState::OperationEnabled,
        PowerState::QuickStopActive,
        PowerState::FaultReactionActive,
        PowerState::Fault,
    ];

    /// The statusword bits that code the state (CiA 402 table: bits 0 ready to switch on, 1
    /// switched on, 2 operation enabled, 3 fault, 5 quick stop, 6 switch on disabled). Bit 5
    /// is 1 ("quick stop not active") in every state but QUICK STOP ACTIVE; the table leaves it
    /// open outside READY TO SWITCH ON, SWITCHED ON and OPERATION ENABLED.
    pub fn state_bits(self) -> u16 {
        match self {
            PowerState::NotReadyToSwitchOn => 0x0020,
            PowerState::SwitchOnDisabled => 0x0060,
            PowerState::ReadyToSwitchOn => 0x0021,
            PowerState::SwitchedOn => 0x0023,
            PowerState::OperationEnabled => 0x0027,
            PowerState::QuickStopActive => 0x0007,
            PowerState::FaultReactionActive => 0x002F,
            PowerState::Fault => 0x0028,
        }
    }

    /// The power stage drives the motor: OPERATION ENABLED, QUICK STOP ACTIVE.
    pub fn powered(self) -> bool {
        matches!(
            self,
            PowerState::OperationEnabled | PowerState::QuickStopActive
        )
    }
}

/// A device control command of the controlword (0x6040), CiA 402 table of commands: bits 7, 3,
/// 2, 1, 0 (x: don't care).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// Shutdown: `0 x 1 1 0`.
    Shutdown,
    /// Switch on, or disable operation (the same bits): `0 0 1 1 1`.
    SwitchOn,
    /// Enable operation, or switch on + enable operation (the same bits): `0 1 1 1 1`.
    EnableOperation,
    /// Disable voltage: `0 x x 0 x`.
    DisableVoltage,
    /// Quick stop: `0 x 0 1 x`.
    QuickStop,
}

impl Command {
    /// Every command.
    pub const ALL: [Command; 5] = [
        Command::Shutdown,
        Command::SwitchOn,
        Command::EnableOperation,
        Command::DisableVoltage,
        Command::QuickStop,
    ];

    /// The command a controlword gives. None while bit 7 (fault reset) is set: every command
    /// of the table has bit 7 clear, and the reset itself acts on the bit's rising edge.
    pub fn from_controlword(cw: u16) -> Option<Command> {
        if cw & 0x0080 != 0 {
            return None;
        }
        Some(match cw & 0x000F {
            c if c & 0b0010 == 0 => Command::DisableVoltage,
            c if c & 0b0100 == 0 => Command::QuickStop,
            c if c & 0b0001 == 0 => Command::Shutdown,
            c if c & 0b1000 == 0 => Command::SwitchOn,
            _ => Command::EnableOperation,
        })
    }
}

/// The state a command leads to from `state`, and the CiA 402 transition number(s) (3 + 4
/// reported as 4: switch on + enable operation from READY TO SWITCH ON). None: the command
/// does nothing in this state. `quick_stop_option` is 0x605A: only codes 5-8 stay in QUICK
/// STOP ACTIVE and let enable operation back out (transition 16).
pub fn transition(
    state: PowerState,
    command: Command,
    quick_stop_option: i16,
) -> Option<(PowerState, u8)> {
    use Command as C;
    use PowerState as S;
    Some(match (state, command) {
        (S::SwitchOnDisabled, C::Shutdown) => (S::ReadyToSwitchOn, 2),
        (S::ReadyToSwitchOn, C::SwitchOn) => (S::SwitchedOn, 3),
        (S::ReadyToSwitchOn, C::EnableOperation) => (S::OperationEnabled, 4),
        (S::ReadyToSwitchOn, C::DisableVoltage | C::QuickStop) => (S::SwitchOnDisabled, 7),
        (S::SwitchedOn, C::EnableOperation) => (S::OperationEnabled, 4),
        (S::SwitchedOn, C::Shutdown) => (S::ReadyToSwitchOn, 6),
        (S::SwitchedOn, C::DisableVoltage | C::QuickStop) => (S::SwitchOnDisabled, 10),
        (S::OperationEnabled, C::SwitchOn) => (S::SwitchedOn, 5),
        (S::OperationEnabled, C::Shutdown) => (S::ReadyToSwitchOn, 8),
        (S::OperationEnabled, C::DisableVoltage) => (S::SwitchOnDisabled, 9),
        (S::OperationEnabled, C::QuickStop) => (S::QuickStopActive, 11),
        (S::QuickStopActive, C::DisableVoltage) => (S::SwitchOnDisabled, 12),
        (S::QuickStopActive, C::EnableOperation) if (5..=8).contains(&quick_stop_option) => {
            (S::OperationEnabled, 16)
        }
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controlword_commands_per_the_cia402_table() {
        use Command as C;
        // the usual values
        for (cw, c) in [
            (0x0006, C::Shutdown),
            (0x000E, C::Shutdown),
            (0x0007, C::SwitchOn),
            (0x000F, C::EnableOperation),
            (0x0000, C::DisableVoltage),
            (0x0004, C::DisableVoltage),
            (0x000D, C::DisableVoltage),
            (0x0002, C::QuickStop),
            (0x000B, C::QuickStop),
            // bits 4-6 and 8-15 (mode specific, halt, manufacturer) do not change the command
            (0xFF7F & !0x0080, C::EnableOperation),
            (0x0106, C::Shutdown),
        ] {
            assert_eq!(Command::from_controlword(cw), Some(c), "{cw:#06x}");
        }
        // every value of bits 0-3 gives exactly one command
        for low in 0..16u16 {
            assert!(Command::from_controlword(low).is_some());
            assert_eq!(Command::from_controlword(low | 0x80), None);
        }
    }
}
