//! The frame layout of the original Qolo's wheel bus (Yamaha JW drives): 29-bit ids, one
//! command frame for both wheels, one feedback frame per wheel, 400 Hz. Shared by the driver
//! and the simulated drives. Speeds are big-endian int16 in units of 1/152.4 wheel rpm.

use crate::bus::CanFrame;
use std::f64::consts::PI;

/// Command to both drives: right speed then left speed.
pub const COMMAND_ID: u32 = 0x1FF1_1011;
/// Feedback of the right drive: echoed command then actual speed.
pub const FEEDBACK_RIGHT_ID: u32 = 0x1FF1_2021;
/// Feedback of the left drive.
pub const FEEDBACK_LEFT_ID: u32 = 0x1FF1_2022;
/// Raw units per wheel rpm.
pub const RAW_PER_WHEEL_RPM: f64 = 152.4;

/// Which wheel a feedback frame is from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// Left wheel (index 0 in `WheelState`).
    Left,
    /// Right wheel (index 1).
    Right,
}

impl Side {
    /// Index in left-then-right arrays.
    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }
}

/// What a frame of this profile means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// Speeds to both drives [raw].
    Command {
        /// Left wheel.
        left: i16,
        /// Right wheel.
        right: i16,
    },
    /// One drive's feedback [raw].
    Feedback {
        /// From which wheel.
        side: Side,
        /// The command the drive received last.
        echo: i16,
        /// The wheel's actual speed.
        actual: i16,
    },
}

/// Ground speed [m/s] to raw units, rounded and saturated at the int16 range.
pub fn to_raw(speed_mps: f64, wheel_radius_m: f64) -> i16 {
    let wheel_rpm = speed_mps / (2.0 * PI * wheel_radius_m) * 60.0;
    let raw = (wheel_rpm * RAW_PER_WHEEL_RPM).round();
    if raw.is_nan() {
        0
    } else {
        raw.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }
}

/// Raw units to ground speed [m/s].
pub fn from_raw(raw: i16, wheel_radius_m: f64) -> f64 {
    f64::from(raw) / RAW_PER_WHEEL_RPM / 60.0 * 2.0 * PI * wheel_radius_m
}

fn two_words(id: u32, a: i16, b: i16) -> CanFrame {
    let a = a.to_be_bytes();
    let b = b.to_be_bytes();
    CanFrame {
        id,
        extended: true,
        len: 4,
        data: [a[0], a[1], b[0], b[1], 0, 0, 0, 0],
    }
}

/// The command frame: right then left.
pub fn command(left: i16, right: i16) -> CanFrame {
    two_words(COMMAND_ID, right, left)
}

/// A drive's feedback frame.
pub fn feedback(side: Side, echo: i16, actual: i16) -> CanFrame {
    let id = match side {
        Side::Left => FEEDBACK_LEFT_ID,
        Side::Right => FEEDBACK_RIGHT_ID,
    };
    two_words(id, echo, actual)
}

/// Decodes a frame; anything else (standard ids, other ids, other lengths) is `None`.
pub fn decode(f: &CanFrame) -> Option<Message> {
    if !f.extended || f.len != 4 {
        return None;
    }
    let [a0, a1, b0, b1, _, _, _, _] = f.data;
    let (a, b) = (i16::from_be_bytes([a0, a1]), i16::from_be_bytes([b0, b1]));
    match f.id {
        COMMAND_ID => Some(Message::Command { right: a, left: b }),
        FEEDBACK_RIGHT_ID => Some(Message::Feedback {
            side: Side::Right,
            echo: a,
            actual: b,
        }),
        FEEDBACK_LEFT_ID => Some(Message::Feedback {
            side: Side::Left,
            echo: a,
            actual: b,
        }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_is_right_then_left_big_endian_on_a_29_bit_id() {
        let f = command(-2, 0x1234);
        assert!(f.extended);
        assert_eq!(f.id, 0x1FF1_1011);
        assert_eq!(f.payload(), &[0x12, 0x34, 0xFF, 0xFE]);
        assert_eq!(
            decode(&f),
            Some(Message::Command {
                left: -2,
                right: 0x1234
            })
        );
    }

    #[test]
    fn feedback_is_echo_then_actual_per_side() {
        let f = feedback(Side::Left, 100, -300);
        assert_eq!(f.id, 0x1FF1_2022);
        assert_eq!(f.payload(), &[0x00, 0x64, 0xFE, 0xD4]);
        assert_eq!(
            decode(&f),
            Some(Message::Feedback {
                side: Side::Left,
                echo: 100,
                actual: -300
            })
        );
        assert_eq!(feedback(Side::Right, 0, 0).id, 0x1FF1_2021);
    }

    #[test]
    fn one_wheel_rpm_is_152_raw_units() {
        let r = 0.152;
        let one_rpm_mps = 2.0 * PI * r / 60.0;
        assert_eq!(to_raw(one_rpm_mps, r), 152);
        assert_eq!(to_raw(-one_rpm_mps, r), -152);
        assert!((from_raw(1524, r) - 10.0 * one_rpm_mps).abs() < 1e-12);
        assert_eq!(to_raw(f64::NAN, r), 0);
        assert_eq!(to_raw(1e9, r), i16::MAX);
        // the device's top speed fits with room: 1.5 m/s is 14362 raw
        assert_eq!(to_raw(1.5, r), 14362);
    }

    #[test]
    fn standard_ids_wrong_lengths_and_other_ids_decode_to_nothing() {
        let mut f = command(1, 1);
        f.extended = false;
        assert_eq!(decode(&f), None);
        let mut f = command(1, 1);
        f.len = 8;
        assert_eq!(decode(&f), None);
        let mut f = command(1, 1);
        f.id = 0x1FF1_1012;
        assert_eq!(decode(&f), None);
    }
}
