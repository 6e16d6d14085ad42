//! `wire_enum!`: a contract enum's variants, wire codes and names from one declaration.
//!
//! A message carries its enums as `u8` (a `repr(C)` struct crosses processes and recordings
//! as bytes), so each enum needs its codes, its names in code order (recordings, status
//! lines, scenario files) and a decoder. Written by hand for eleven enums they could drift
//! apart; here the declaration is the only place, and a compile-time check refuses codes that
//! are not 0, 1, 2... in order (the names are indexed by code).
//!
//! ```ignore
//! wire_enum! {
//!     /// Mode of the gated drive command.
//!     #[derive(Serialize)]
//!     pub enum DriveMode ("drive mode") unknown reads as Disabled {
//!         /// No motion allowed.
//!         Disabled = 0 => "disabled",
//!         Drive = 1 => "drive",
//!     }
//! }
//! ```
//!
//! Generates the enum (`Debug, Clone, Copy, PartialEq, Eq`, `repr(u8)`, plus the derives
//! given), `ALL`, `NAMES`, `as_u8`, `name`, `code` (`Option`: a code no variant has is
//! `None`), `From<E> for u8` and `TryFrom<u8>` (error [`crate::UnknownCode`] naming the
//! enum). `from_u8` is the decoder the consumers use: with `unknown reads as V` it returns
//! `V` for a code no variant has (the safe reading, chosen where the enum is declared);
//! without, it returns `Option`.

macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident ($what:literal) unknown reads as $fallback:ident {
            $( $(#[$vmeta:meta])* $variant:ident = $code:literal => $vname:literal, )+
        }
    ) => {
        wire_enum!(@enum $(#[$meta])* $name ($what) { $( $(#[$vmeta])* $variant = $code => $vname, )+ });
        impl $name {
            /// Decodes a wire value; a code no variant has reads as the declared safe one.
            pub const fn from_u8(v: u8) -> $name {
                match $name::code(v) {
                    Some(x) => x,
                    None => $name::$fallback,
                }
            }
        }
    };
    (
        $(#[$meta:meta])*
        pub enum $name:ident ($what:literal) {
            $( $(#[$vmeta:meta])* $variant:ident = $code:literal => $vname:literal, )+
        }
    ) => {
        wire_enum!(@enum $(#[$meta])* $name ($what) { $( $(#[$vmeta])* $variant = $code => $vname, )+ });
        impl $name {
            /// Decodes a wire value; `None` for a code no variant has.
            pub const fn from_u8(v: u8) -> Option<$name> {
                $name::code(v)
            }
        }
    };
    (@enum
        $(#[$meta:meta])*
        $name:ident ($what:literal) {
            $( $(#[$vmeta:meta])* $variant:ident = $code:literal => $vname:literal, )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        #[repr(u8)]
        pub enum $name {
            $( $(#[$vmeta])* $variant = $code, )+
        }

        // the names are indexed by code: the codes must be 0, 1, 2... in declaration order
        const _: () = {
            let mut next: u8 = 0;
            $(
                assert!($code == next, concat!(stringify!($name), "::", stringify!($variant),
                    ": wire codes must count up from 0 in declaration order"));
                next += 1;
            )+
            let _ = next;
        };

        impl $name {
            /// Every variant, in code order.
            pub const ALL: [$name; { [$( $code ),+].len() }] = [$( $name::$variant ),+];
            /// Names of the codes, in code order (what recordings and status lines say).
            pub const NAMES: [&'static str; { [$( $code ),+].len() }] = [$( $vname ),+];

            /// The wire value.
            pub const fn as_u8(self) -> u8 {
                self as u8
            }

            /// The variant's name, as in `NAMES`.
            pub const fn name(self) -> &'static str {
                match self {
                    $( $name::$variant => $vname, )+
                }
            }

            /// The variant a wire value names, if any.
            pub const fn code(v: u8) -> Option<$name> {
                match v {
                    $( $code => Some($name::$variant), )+
                    _ => None,
                }
            }
        }

        impl From<$name> for u8 {
            fn from(x: $name) -> u8 {
                x.as_u8()
            }
        }

        impl TryFrom<u8> for $name {
            type Error = $crate::UnknownCode;
            fn try_from(code: u8) -> Result<$name, $crate::UnknownCode> {
                $name::code(code).ok_or($crate::UnknownCode { what: $what, code })
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use crate::*;

    /// Every code 0..=255 of one enum: the declared ones decode to the variant that encodes
    /// to them and carries that code's name; every other one is refused, naming the enum.
    fn every_code<E>(all: &[E], names: &[&str], what: &str)
    where
        E: Copy + PartialEq + core::fmt::Debug + TryFrom<u8, Error = UnknownCode> + Into<u8>,
    {
        assert_eq!(all.len(), names.len());
        for code in 0..=u8::MAX {
            match E::try_from(code) {
                Ok(x) => {
                    let i = usize::from(code);
                    assert!(i < all.len(), "{what} {code}");
                    assert_eq!(all.get(i), Some(&x));
                    assert_eq!(x.into(), code);
                }
                Err(e) => {
                    assert!(usize::from(code) >= all.len(), "{what} {code}");
                    assert_eq!(e, UnknownCode { what: e.what, code });
                    assert_eq!(e.what, what);
                }
            }
        }
    }

    #[test]
    fn every_code_of_every_enum_decodes_to_itself_or_is_refused() {
        every_code(&ChannelFault::ALL, &ChannelFault::NAMES, "channel fault");
        every_code(&AdcStatus::ALL, &AdcStatus::NAMES, "ADC status");
        every_code(&SwitchBit::ALL, &SwitchBit::NAMES, "switch bit");
        every_code(&Region::ALL, &Region::NAMES, "region");
        every_code(&DriveMode::ALL, &DriveMode::NAMES, "drive mode");
        every_code(&SafetyState::ALL, &SafetyState::NAMES, "safety state");
        every_code(&Posture::ALL, &Posture::NAMES, "posture");
        every_code(&DriveState::ALL, &DriveState::NAMES, "drive state");
        every_code(&BusState::ALL, &BusState::NAMES, "bus state");
        every_code(&NodeState::ALL, &NodeState::NAMES, "node state");
        every_code(
            &CalibrationPosture::ALL,
            &CalibrationPosture::NAMES,
            "calibration posture",
        );
    }

    /// The safe readings of a code no variant has, as the consumers rely on them: a mangled
    /// mode never drives, a mangled posture or drive state is not known.
    #[test]
    fn unknown_codes_read_as_the_safe_variant() {
        for code in [7u8, 8, 99, 128, 255] {
            assert_eq!(DriveMode::from_u8(code), DriveMode::Disabled);
            assert_eq!(Posture::from_u8(code), Posture::Unknown);
            assert_eq!(DriveState::from_u8(code), DriveState::Unknown);
            assert_eq!(Region::from_u8(code), Region::Neutral);
            assert_eq!(CalibrationPosture::from_u8(code), CalibrationPosture::None);
            assert_eq!(SafetyState::from_u8(code), None);
            assert_eq!(BusState::from_u8(code), None);
            assert_eq!(NodeState::from_u8(code), None);
        }
        assert_eq!(DriveMode::from_u8(1), DriveMode::Drive);
        assert_eq!(Posture::from_u8(3), Posture::Standing);
    }

    /// The names recordings already carry: a renamed variant must not rename its wire name.
    #[test]
    fn names_are_the_recorded_ones() {
        assert_eq!(DriveMode::QuickStop.name(), "quick_stop");
        assert_eq!(SafetyState::Stopping.name(), "stopping");
        assert_eq!(Posture::SittingDown.name(), "sitting_down");
        assert_eq!(BusState::ErrorPassive.name(), "error_passive");
        assert_eq!(NodeState::Degraded.name(), "degraded");
        assert_eq!(ChannelFault::NonFinite.name(), "non_finite");
        assert_eq!(CalibrationPosture::BothEnds.name(), "both_ends");
        assert_eq!(Region::SpinRight.name(), "spin_right");
    }
}
