//! The original Qolo torso controller (2019), reproduced exactly from
//! `reference/qolo-lasa-2019.md`: its constants, thresholds, half-cosine blends, its 0..5000
//! intermediate scale (2500 = zero) and its conversion to m/s and rad/s. Do not "improve" this
//! file: users of the old device depend on its feel. Improvements go in `smooth`.

// The region tests are written as in the reference (`pl1 <= rho <= pr1`) so that they can be
// checked against it line by line.
#![allow(clippy::manual_range_contains)]

use crate::{cop_and_drive, used, Mapped};
use qolo_msg::Region;
use std::f64::consts::PI;

/// Positions of sensors a..h.
pub const POSITIONS: [f64; 8] = [-2.5, -1.875, -1.25, -0.625, 0.625, 1.25, 1.875, 2.5];
/// Activation threshold.
pub const T: f64 = 700.0;
/// Centre release level of the backward gesture.
pub const T_BACK_RELEASE: f64 = 300.0;
/// Region bounds.
pub const PL2: f64 = -1.5;
/// Left inner bound.
pub const PL1: f64 = -0.7;
/// Right inner bound.
pub const PR1: f64 = 0.7;
/// Right outer bound.
pub const PR2: f64 = 1.5;
const KF: f64 = 1.0;
const KL: f64 = 1.0;
const KR: f64 = 1.0;
const KB: f64 = 0.5;
const ZERO: f64 = 2500.0;

const MAX_RPM: f64 = 1200.0;
const GEAR: f64 = 12.64;
const WHEEL_RADIUS_M: f64 = 0.152;
const HALF_TRACK_M: f64 = 0.274;
const ANGULAR_RATIO: f64 = 3.5;
/// Output clip [m/s].
pub const V_MIN: f64 = -0.75;
/// Output clip [m/s].
pub const V_MAX: f64 = 1.5;
/// Output clip [rad/s].
pub const OMEGA_MAX: f64 = 4.124;

/// The command on the original 0..5000 scale, and the region that produced it.
pub fn command(x: &[f64; 8]) -> (f64, f64, f64, f64, Region) {
    let [a, b, c, d, e, f, g, h] = *x;
    let (rho, p) = cop_and_drive(x, &POSITIONS);
    let wl = PI / (PL2 - PL1);
    let wr = PI / (PR2 - PR1);
    let (v, w, region) = if PL1 <= rho && rho <= PR1 && d >= T && e >= T {
        ((ZERO + KF * p).min(4800.0), ZERO, Region::Forward)
    } else if PL2 <= rho && rho <= PL1 && h <= T && (c >= T || b >= T) {
        let lf = (ZERO + KF * p / 2.0 + KF * p / 2.0 * (wl * rho + PI / 2.0 - wl * PL1).sin())
            .min(4800.0);
        let lt = (ZERO - KL * p / 2.0 - KL * p / 2.0 * (wl * rho + PI / 2.0 - wl * PL2).sin())
            .max(300.0);
        (lf, lt, Region::CurveLeft)
    } else if PR1 <= rho && rho <= PR2 && a <= T && (f >= T || g >= T) {
        let rf = (ZERO + KF * p / 2.0 + KF * p / 2.0 * (wr * rho + PI / 2.0 - wr * PR1).sin())
            .min(4800.0);
        let rt = (ZERO + KR * p / 2.0 + KR * p / 2.0 * (wr * rho + PI / 2.0 - wr * PR2).sin())
            .min(4800.0);
        (rf, rt, Region::CurveRight)
    } else if rho <= PL2 && h <= T && (a >= T || b >= T) {
        (
            (ZERO),
            (ZERO + KL * p * sign(rho)).max(300.0),
            Region::SpinLeft,
        )
    } else if rho >= PR2 && a <= T && (g >= T || h >= T) {
        (
            ZERO,
            (ZERO + KR * p * sign(rho)).min(4800.0),
            Region::SpinRight,
        )
    } else if a >= T && h >= T && d < T_BACK_RELEASE && e < T_BACK_RELEASE {
        ((ZERO - KB * p).max(800.0), ZERO, Region::Backward)
    } else {
        (ZERO, ZERO, Region::Neutral)
    };
    (v, w, rho, p, region)
}

/// sign() as in the original: 0 contributes nothing.
fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The original conversion from the 0..5000 scale to SI units, with its clipping.
pub fn to_si(v_cmd: f64, w_cmd: f64) -> (f64, f64) {
    let motor_v = 2.0 * MAX_RPM * v_cmd / 5000.0 - MAX_RPM;
    let v = motor_v / GEAR * WHEEL_RADIUS_M * PI / 30.0;
    let motor_w =
        (2.0 * MAX_RPM / HALF_TRACK_M * w_cmd / 5000.0 - MAX_RPM / HALF_TRACK_M) / ANGULAR_RATIO;
    let omega = motor_w / GEAR * WHEEL_RADIUS_M * PI / 30.0;
    (v.clamp(V_MIN, V_MAX), omega.clamp(-OMEGA_MAX, OMEGA_MAX))
}

/// Maps ten calibrated channels (the outer two are ignored) to the original's output.
pub fn map(pressure: &[f64; qolo_config::CHANNELS]) -> Mapped {
    let x = used(pressure);
    let (v_cmd, w_cmd, cop, drive, region) = command(&x);
    let (v_mps, omega_radps) = to_si(v_cmd, w_cmd);
    Mapped {
        v_mps,
        omega_radps,
        cop,
        drive_pressure: drive,
        region,
        flags: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: [f64; 8]) -> (f64, f64, Region) {
        let (v, w, _, _, r) = command(&x);
        (v, w, r)
    }

    #[test]
    fn nothing_pressed_is_neutral_at_2500() {
        assert_eq!(at([0.0; 8]), (2500.0, 2500.0, Region::Neutral));
        assert_eq!(to_si(2500.0, 2500.0), (0.0, 0.0));
    }

    #[test]
    fn centre_pressure_drives_forward_by_the_drive_pressure() {
        let (v, w, r) = at([0.0, 0.0, 0.0, 1000.0, 1000.0, 0.0, 0.0, 0.0]);
        assert_eq!((v, w, r), (3500.0, 2500.0, Region::Forward));
        // motor_v = 2*1200*3500/5000 - 1200 = 480 rpm
        let (vs, ws) = to_si(v, w);
        assert!((vs - 480.0 / 12.64 * 0.152 * PI / 30.0).abs() < 1e-12);
        assert_eq!(ws, 0.0);
    }

    #[test]
    fn forward_command_saturates_at_4800() {
        let (v, _, _) = at([0.0, 0.0, 0.0, 9000.0, 9000.0, 0.0, 0.0, 0.0]);
        assert_eq!(v, 4800.0);
    }

    #[test]
    fn both_ends_with_centre_released_drives_backward() {
        let (v, w, r) = at([1000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1000.0]);
        assert_eq!((v, w, r), (2000.0, 2500.0, Region::Backward));
        let (v, _, _) = at([9000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 9000.0]);
        assert_eq!(v, 800.0);
    }

    #[test]
    fn spin_left_turns_negative_and_spin_right_positive() {
        let (v, w, r) = at([1000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!((v, w, r), (2500.0, 1500.0, Region::SpinLeft));
        let (v, w, r) = at([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1000.0]);
        assert_eq!((v, w, r), (2500.0, 3500.0, Region::SpinRight));
        assert!(to_si(2500.0, 1500.0).1 < 0.0);
        assert!(to_si(2500.0, 3500.0).1 > 0.0);
    }

    #[test]
    fn the_curve_band_hands_over_from_forward_to_turning() {
        // rho at the inner bound: pure forward; at the outer bound: pure turning.
        let p = 1000.0;
        let wl = PI / (PL2 - PL1);
        let lf = |rho: f64| 2500.0 + p / 2.0 + p / 2.0 * (wl * rho + PI / 2.0 - wl * PL1).sin();
        let lt = |rho: f64| 2500.0 - p / 2.0 - p / 2.0 * (wl * rho + PI / 2.0 - wl * PL2).sin();
        assert!((lf(PL1) - 3500.0).abs() < 1e-9 && (lt(PL1) - 2500.0).abs() < 1e-9);
        assert!((lf(PL2) - 2500.0).abs() < 1e-9 && (lt(PL2) - 1500.0).abs() < 1e-9);
        // A real sample in the left band: c pressed alone (rho = -1.25).
        let (_, w, r) = at([0.0, 0.0, 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(r, Region::CurveLeft);
        assert!(w < 2500.0);
    }

    #[test]
    fn si_outputs_are_clipped_as_the_original() {
        // 1200 rpm is 1.511 m/s, above the clip.
        assert_eq!(to_si(5000.0, 2500.0).0, V_MAX);
        assert_eq!(to_si(0.0, 2500.0).0, V_MIN);
        // The yaw clip never binds on the 0..5000 scale: W = 0 is only -1.576 rad/s.
        let w0 = (-1200.0 / 0.274) / 3.5 / 12.64 * 0.152 * PI / 30.0;
        assert_eq!(to_si(2500.0, 0.0).1, w0);
        assert!(w0 > -OMEGA_MAX);
    }
}
