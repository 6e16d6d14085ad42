//! Differential-drive kinematics and unit conversion, pure and tabular-testable.

use qolo_config::MotorConfig;
use std::f64::consts::PI;

/// Ground speeds [m/s] of the left and right wheel for a base motion.
pub fn wheel_speeds(v_mps: f64, omega_radps: f64, half_track_m: f64) -> [f64; 2] {
    [
        v_mps - omega_radps * half_track_m,
        v_mps + omega_radps * half_track_m,
    ]
}

/// Base motion `(v, omega)` from the wheels' ground speeds.
pub fn base_motion(left_mps: f64, right_mps: f64, half_track_m: f64) -> (f64, f64) {
    (
        (left_mps + right_mps) / 2.0,
        (right_mps - left_mps) / (2.0 * half_track_m),
    )
}

/// Wheel ground speed [m/s] to the drive's velocity units (0x60FF), rounded and saturated.
pub fn to_drive_units(speed_mps: f64, cfg: &MotorConfig) -> i32 {
    let motor_rpm = speed_mps / (2.0 * PI * cfg.wheel_radius_m) * 60.0 * cfg.gear_ratio;
    let units = (motor_rpm / cfg.rpm_per_unit).round();
    if units.is_nan() {
        0
    } else {
        units.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    }
}

/// The drive's velocity units (0x606C) to wheel ground speed [m/s].
pub fn from_drive_units(units: i32, cfg: &MotorConfig) -> f64 {
    let motor_rpm = f64::from(units) * cfg.rpm_per_unit;
    motor_rpm / cfg.gear_ratio / 60.0 * 2.0 * PI * cfg.wheel_radius_m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_and_spin_motions_map_to_the_wheels() {
        assert_eq!(wheel_speeds(1.0, 0.0, 0.274), [1.0, 1.0]);
        let [l, r] = wheel_speeds(0.0, 1.0, 0.274);
        assert!((l + 0.274).abs() < 1e-12 && (r - 0.274).abs() < 1e-12);
        let (v, w) = base_motion(l, r, 0.274);
        assert!(v.abs() < 1e-12 && (w - 1.0).abs() < 1e-12);
    }

    #[test]
    fn one_metre_per_second_is_794_motor_rpm_on_the_original_wheels() {
        let cfg = MotorConfig::default();
        // 1 / (2 pi 0.152) * 60 * 12.64 = 794.1 rpm
        assert_eq!(to_drive_units(1.0, &cfg), 794);
        assert!((from_drive_units(794, &cfg) - 1.0).abs() < 1e-3);
        assert_eq!(to_drive_units(f64::NAN, &cfg), 0);
        assert_eq!(to_drive_units(1e300, &cfg), i32::MAX);
    }
}
