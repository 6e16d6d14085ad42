//! What a wheel carries and pushes against: the mass on it, the motor's torque limit, the
//! slope and the rolling resistance of the ground. Pure one-step dynamics of one wheel along
//! the ground, for any drive model that has a velocity loop.
//!
//! Model (each wheel on its own, forward positive):
//! - gravity along the ground: `-g sin(slope)`, uphill ahead positive;
//! - rolling resistance: `c g cos(slope)` against the motion (Coulomb: at rest it holds up
//!   to that much, it never reverses a wheel);
//! - the motor's acceleration at most `torque / (r m)` either way (its current limit);
//! - an unpowered wheel's own friction (gearbox, motor) and an engaged brake are Coulomb
//!   friction too: they hold a wheel at rest up to their deceleration and slow a rolling
//!   one, never push it.
//!
//! Left out: yaw inertia and the moment of inertia of the rotating parts (wheels, motor
//! rotors through the gearbox), load transfer between the wheels (on a slope, in a turn,
//! while accelerating; each wheel carries a fixed share), wheel slip (the tyre's grip is
//! taken as unlimited), air drag, and the motor's torque falling with speed.
//! With no load ([`Load::NONE`], or a mass that is not positive and finite) every function
//! here gives what a massless wheel does: exactly the velocity loop's wish, exactly the
//! friction's deceleration.

/// Standard gravity [m/s^2].
pub const G_MPS2: f64 = 9.80665;

/// Rolling resistance coefficient of a powered wheelchair on a hard floor (ASSUMPTION: the
/// literature gives about 0.01 to 0.02 for pneumatic or solid tyres on concrete, linoleum or
/// asphalt; carpet is higher).
pub const ROLLING_RESISTANCE: f64 = 0.015;

/// The load on one wheel, handed to its drive every step. Values out of range are read
/// safely: a mass that is not positive and finite is no load at all; a torque limit that is
/// not positive and finite is none; a slope that is not finite is level ground (and one
/// steeper than vertical is vertical); a rolling resistance that is not finite and
/// non-negative is none.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Load {
    /// The mass this wheel carries [kg] (0: no load).
    pub mass_kg: f64,
    /// Torque the wheel's motor gives at most, at the wheel [Nm]: its current limit.
    pub torque_max_nm: f64,
    /// Slope of the ground along the wheel's forward direction, uphill ahead positive [rad].
    pub slope_rad: f64,
    /// Rolling resistance coefficient (dimensionless): force against the motion per normal
    /// force.
    pub rolling_resistance: f64,
}

impl Default for Load {
    fn default() -> Self {
        Load::NONE
    }
}

impl Load {
    /// No load: the massless wheel of a drive on a test bench.
    pub const NONE: Load = Load {
        mass_kg: 0.0,
        torque_max_nm: 0.0,
        slope_rad: 0.0,
        rolling_resistance: 0.0,
    };

    /// The load on one wheel of a two-wheeled base of `total_mass_kg` (device and user):
    /// ASSUMPTION each wheel carries half of it (casters, load transfer and yaw inertia left
    /// out, see the module), with `torque_max_nm` per motor, on `slope_rad`, with
    /// [`ROLLING_RESISTANCE`].
    pub fn half_of(total_mass_kg: f64, torque_max_nm: f64, slope_rad: f64) -> Load {
        Load {
            mass_kg: total_mass_kg / 2.0,
            torque_max_nm,
            slope_rad,
            rolling_resistance: ROLLING_RESISTANCE,
        }
    }

    /// The wheel carries a mass: the dynamics below apply.
    pub fn carries(&self) -> bool {
        self.mass_kg.is_finite() && self.mass_kg > 0.0
    }

    fn slope(&self) -> f64 {
        if self.slope_rad.is_finite() {
            self.slope_rad
                .clamp(-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2)
        } else {
            0.0
        }
    }

    /// Acceleration of gravity along the ground, forward positive [m/s^2]: `-g sin(slope)`
    /// (0 without a load).
    pub fn gravity_mps2(&self) -> f64 {
        if self.carries() {
            -G_MPS2 * self.slope().sin()
        } else {
            0.0
        }
    }

    /// Deceleration of the rolling resistance, a magnitude [m/s^2]: `c g cos(slope)` (0
    /// without a load).
    pub fn rolling_mps2(&self) -> f64 {
        let c = self.rolling_resistance;
        if self.carries() && c.is_finite() && c > 0.0 {
            c * G_MPS2 * self.slope().cos()
        } else {
            0.0
        }
    }

    /// The most acceleration the motor gives the wheel either way [m/s^2]: torque limit /
    /// (radius * mass). None without a load, without a torque limit, or for a radius that is
    /// not positive and finite.
    pub fn max_motor_mps2(&self, wheel_radius_m: f64) -> Option<f64> {
        let t = self.torque_max_nm;
        let r = wheel_radius_m;
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !(self.carries() && positive(t) && positive(r)) {
            return None;
        }
        let a = t / (r * self.mass_kg);
        (a.is_finite() && a > 0.0).then_some(a)
    }

    /// One step of `dt_s` of a powered wheel at `v_mps` whose velocity loop wants `wanted_mps`
    /// at the end of it: the motor gives what that takes against gravity and rolling
    /// resistance, up to its torque limit. Returns the speed [m/s] and whether the motor was
    /// at its limit. Without a load, or within the limit: exactly `wanted_mps`.
    pub fn powered(
        &self,
        v_mps: f64,
        wanted_mps: f64,
        dt_s: f64,
        wheel_radius_m: f64,
    ) -> (f64, bool) {
        if !self.carries() {
            return (wanted_mps, false);
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            // no time passes: a wheel with mass keeps its speed
            return (v_mps, false);
        }
        let Some(a_max) = self.max_motor_mps2(wheel_radius_m) else {
            return (wanted_mps, false);
        };
        let wanted_a = (wanted_mps - v_mps) / dt_s;
        let external = self.gravity_mps2() - sign(v_mps) * self.rolling_mps2();
        let motor = wanted_a - external;
        if !motor.is_finite() {
            return (v_mps, false);
        }
        if motor.abs() <= a_max {
            return (wanted_mps, false);
        }
        let v1 = v_mps + (external + motor.signum() * a_max) * dt_s;
        // passing zero at the limit: the wheel stops for this step (the rolling resistance
        // never turns it back)
        let v1 = if v1 * v_mps < 0.0 { 0.0 } else { v1 };
        (v1, true)
    }

    /// One step of `dt_s` of a wheel at `v_mps` that no motor drives, held back by Coulomb
    /// friction of `friction_mps2` (its own: gearbox and motor; or a brake's), and at least
    /// the rolling resistance: it slows, stops, stays at rest while gravity is within the
    /// friction and rolls downhill beyond it. Without a load: `v_mps` brought towards zero by
    /// `friction_mps2 * dt_s`.
    pub fn unpowered(&self, v_mps: f64, friction_mps2: f64, dt_s: f64) -> f64 {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        let friction = friction_mps2.max(0.0).max(self.rolling_mps2());
        let a = self.gravity_mps2();
        let v1 = if v_mps != 0.0 {
            let v1 = v_mps + (a - sign(v_mps) * friction) * dt;
            if v1 * v_mps < 0.0 {
                0.0
            } else {
                v1
            }
        } else if a.abs() <= friction {
            0.0
        } else {
            (a - a.signum() * friction) * dt
        };
        if v1.is_finite() {
            v1
        } else {
            0.0
        }
    }
}

/// The speed of a braked wheel from what the drive alone would make of it (`driven_mps`)
/// and what the brake alone would (`held_mps`): the brake never lets the motor push the
/// wheel faster than it holds it, and the two against each other hold it still.
pub fn braked(driven_mps: f64, held_mps: f64) -> f64 {
    if driven_mps * held_mps < 0.0 {
        0.0
    } else if driven_mps.abs() <= held_mps.abs() {
        driven_mps
    } else {
        held_mps
    }
}

/// -1, 0 or 1 (0 for 0 and NaN).
fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const R: f64 = 0.152;

    #[test]
    fn no_load_is_the_massless_wheel() {
        for l in [
            Load::NONE,
            Load::half_of(f64::NAN, 40.0, 0.1),
            Load::half_of(-10.0, 40.0, 0.1),
            Load::half_of(f64::INFINITY, 40.0, 0.1),
        ] {
            assert!(!l.carries());
            assert_eq!(l.powered(0.3, 1.7, 0.0025, R), (1.7, false));
            assert_eq!(l.unpowered(0.75, 4.0, 0.0625), 0.5);
            assert_eq!(l.unpowered(0.0, 4.0, 0.0625), 0.0);
            assert_eq!(l.unpowered(-0.05, 4.0, 0.0625), 0.0);
            assert_eq!(l.gravity_mps2(), 0.0);
            assert_eq!(l.max_motor_mps2(R), None);
        }
    }

    #[test]
    fn the_torque_limit_per_half_mass() {
        let l = Load::half_of(104.0, 40.0, 0.0);
        let a = l.max_motor_mps2(R).unwrap();
        assert!((a - 40.0 / (0.152 * 52.0)).abs() < 1e-12, "{a}");
        assert_eq!(
            Load {
                torque_max_nm: f64::NAN,
                ..l
            }
            .max_motor_mps2(R),
            None
        );
        assert_eq!(
            Load {
                torque_max_nm: -1.0,
                ..l
            }
            .max_motor_mps2(R),
            None
        );
        assert_eq!(l.max_motor_mps2(0.0), None);
        assert_eq!(l.max_motor_mps2(f64::NAN), None);
        // a NaN slope is level ground, a slope beyond vertical is vertical
        assert_eq!(
            Load {
                slope_rad: f64::NAN,
                ..l
            }
            .gravity_mps2(),
            0.0
        );
        assert_eq!(
            Load {
                slope_rad: 9.0,
                ..l
            }
            .gravity_mps2(),
            -G_MPS2
        );
        assert_eq!(
            Load {
                rolling_resistance: f64::NAN,
                ..l
            }
            .rolling_mps2(),
            0.0
        );
    }

    #[test]
    fn friction_never_pushes_and_gravity_beyond_it_rolls_the_wheel() {
        let l = Load::half_of(104.0, 40.0, 6f64.to_radians());
        // 1.025 m/s^2 downhill against 0.5 of friction
        let v = l.unpowered(0.0, 0.5, 1.0);
        assert!(
            (v + (G_MPS2 * 6f64.to_radians().sin() - 0.5)).abs() < 1e-12,
            "{v}"
        );
        assert_eq!(l.unpowered(0.0, 4.0, 1.0), 0.0);
        // rolling uphill it stops and does not come back within the step
        assert_eq!(l.unpowered(0.001, 0.5, 0.01), 0.0);
        assert_eq!(braked(0.5, -0.1), 0.0);
        assert_eq!(braked(0.5, 0.2), 0.2);
        assert_eq!(braked(-0.1, -0.2), -0.1);
    }
}
