//! The drive's own gearbox and wheel: from motor velocity units to ground speed.
//!
//! Written here on purpose, not taken from the motor master's kinematics, so that a wrong
//! conversion in the master shows up as a wrong speed instead of being mirrored.

use std::f64::consts::PI;

/// The mechanics between the motor shaft and the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelModel {
    /// Motor revolutions per wheel revolution.
    pub gear_ratio: f64,
    /// Wheel radius [m].
    pub wheel_radius_m: f64,
    /// Motor rpm per velocity unit of the drive (0x606C, 0x60FF, 0x607F).
    pub rpm_per_unit: f64,
}

impl WheelModel {
    /// Qolo's wheels (docs: /work/shared/reference/qolo-lasa-2019.md, "Conversion to SI
    /// units"): gear ratio 12.64, wheel radius 0.152 m, one velocity unit = one motor rpm. The
    /// original platform limits the motor to 1200 rpm ([`QOLO_MAX_MOTOR_RPM`]), about
    /// 1.51 m/s at the ground.
    pub const QOLO: WheelModel = WheelModel {
        gear_ratio: 12.64,
        wheel_radius_m: 0.152,
        rpm_per_unit: 1.0,
    };

    /// Ground speed of one velocity unit [m/s]: motor rpm / gear ratio = wheel rpm, times
    /// 2 pi r / 60. Zero for a model that is not positive and finite.
    pub fn mps_per_unit(&self) -> f64 {
        let k = self.rpm_per_unit / self.gear_ratio * 2.0 * PI * self.wheel_radius_m / 60.0;
        if k.is_finite() && k > 0.0 {
            k
        } else {
            0.0
        }
    }

    /// Ground speed [m/s] of a motor velocity in velocity units.
    pub fn units_to_mps(&self, units: f64) -> f64 {
        units * self.mps_per_unit()
    }

    /// Motor velocity in velocity units of a ground speed [m/s] (0 for a degenerate model).
    pub fn mps_to_units(&self, mps: f64) -> f64 {
        let k = self.mps_per_unit();
        if k > 0.0 {
            mps / k
        } else {
            0.0
        }
    }
}

/// The motor speed limit of Qolo's original platform [rpm] (qolo-lasa-2019.md). A factory
/// drive does not know it: its 0x6080 holds the drive's own default until the master writes
/// this.
pub const QOLO_MAX_MOTOR_RPM: u32 = 1200;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qolo_speeds_in_motor_rpm() {
        let m = WheelModel::QOLO;
        // 1 m/s = 1 / (2 pi 0.152 / 60) wheel rpm = 62.82 wheel rpm = 794.1 motor rpm
        assert!(
            (m.mps_to_units(1.0) - 794.10).abs() < 0.01,
            "{}",
            m.mps_to_units(1.0)
        );
        assert!((m.units_to_mps(397.0) - 0.4999).abs() < 1e-3);
        // the original's top speed: 1200 motor rpm
        assert!((m.units_to_mps(f64::from(QOLO_MAX_MOTOR_RPM)) - 1.511).abs() < 1e-3);
        assert!((m.units_to_mps(m.mps_to_units(-0.37)) + 0.37).abs() < 1e-12);
    }

    #[test]
    fn a_degenerate_model_converts_to_zero() {
        let m = WheelModel {
            gear_ratio: 0.0,
            ..WheelModel::QOLO
        };
        assert_eq!(m.units_to_mps(100.0), 0.0);
        assert_eq!(m.mps_to_units(1.0), 0.0);
    }
}
