//! The base's own differential-drive kinematics: how the two wheels' ground speeds move the
//! device, written from the rigid-body motion of the base, not taken from the motor driver
//! (the plant checks the motor, so it must not share the motor's sign conventions by
//! construction).
//!
//! Frame (REP-103, as `qolo-msg` states it for the yaw rate and the heading): x forward,
//! y to the left, z up; the yaw rate is positive counter-clockwise seen from above. Wheel 0
//! is the left wheel, wheel 1 the right one (`Truth::wheel_mps`, `WheelDrive::new`).
//!
//! Geometry: the plant is handed the track width, the distance between the two wheels'
//! contact points. The seed paper (Paez-Granados et al., TMECH 2022) gives no base geometry
//! (reference/qolo-mechanics.md, section 5: "Base: wheel size, track, ... qolo-lasa-2019.md has
//! values from the original code"); the original Qolo code has a half track of 0.274 m
//! (reference/qolo-lasa-2019.md, "Conversion to SI units"), so a track of 0.548 m, which is
//! the `[motor] half_track_m` default of `qolo-config` the plant is run with.

/// Forward speed `v` [m/s] and yaw rate `omega` [rad/s] of the base from the ground speeds
/// of its left and right wheel [m/s], on a track `track_m` [m] wide.
///
/// The base is a rigid body moving in the plane with velocity `v` along x at the axle's
/// midpoint and yaw rate `omega`. A point at `y` on the axle moves along x at `v - omega * y`
/// (the x part of `omega z x y`). The left wheel sits at `y = +track/2`, the right one at
/// `y = -track/2`, and each wheel rolls without slip, so
/// `left = v - omega * track / 2` and `right = v + omega * track / 2`. Their sum gives `v`,
/// their difference `omega`: the right wheel faster turns the base to the left (`omega > 0`).
pub fn twist(left_mps: f64, right_mps: f64, track_m: f64) -> (f64, f64) {
    let v_mps = (left_mps + right_mps) / 2.0;
    let omega_radps = (right_mps - left_mps) / track_m;
    (v_mps, omega_radps)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The original Qolo's half track (reference/qolo-lasa-2019.md, "Conversion to SI
    /// units": "half track 0.274 m"); the seed paper gives none.
    const HALF_TRACK_M: f64 = 0.274;
    /// The track width: twice the half track.
    const TRACK_M: f64 = 2.0 * HALF_TRACK_M;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn equal_wheel_speeds_drive_straight_at_that_speed() {
        for u in [-0.75, 0.0, 0.3, 1.5] {
            let (v, w) = twist(u, u, TRACK_M);
            assert!(close(v, u) && close(w, 0.0), "u {u}: v {v} omega {w}");
        }
    }

    #[test]
    fn opposite_wheel_speeds_turn_on_the_spot_at_twice_the_speed_over_the_track() {
        let u = 0.5;
        // right forward, left backward: counter-clockwise, 2 * 0.5 / 0.548 = 1.8248 rad/s
        let (v, w) = twist(-u, u, TRACK_M);
        assert!(close(v, 0.0), "v {v}");
        assert!(close(w, 2.0 * u / TRACK_M), "omega {w}");
        assert!((w - 1.8248).abs() < 1e-4, "omega {w}");
        let (v, w) = twist(u, -u, TRACK_M);
        assert!(
            close(v, 0.0) && close(w, -2.0 * u / TRACK_M),
            "v {v} omega {w}"
        );
    }

    #[test]
    fn one_wheel_still_turns_the_base_about_that_wheel() {
        let u = 0.4;
        // left still: the base pivots about the left wheel, its midpoint at half the speed,
        // on a circle of radius half the track, counter-clockwise
        let (v, w) = twist(0.0, u, TRACK_M);
        assert!(
            close(v, u / 2.0) && close(w, u / TRACK_M),
            "v {v} omega {w}"
        );
        assert!(close(v / w, HALF_TRACK_M), "turn radius {}", v / w);
        // right still: about the right wheel, clockwise
        let (v, w) = twist(u, 0.0, TRACK_M);
        assert!(
            close(v, u / 2.0) && close(w, -u / TRACK_M),
            "v {v} omega {w}"
        );
        assert!(close(v / w, -HALF_TRACK_M), "turn radius {}", v / w);
    }

    #[test]
    fn the_right_wheel_faster_turns_left() {
        let (_, w) = twist(0.3, 0.5, TRACK_M);
        assert!(w > 0.0, "omega {w}");
        let (_, w) = twist(0.5, 0.3, TRACK_M);
        assert!(w < 0.0, "omega {w}");
    }

    #[test]
    fn the_plant_runs_on_the_original_qolos_track() {
        // The plant takes its track from the configuration; its default is the original's.
        let cfg = qolo_config::Config::default();
        assert!(close(2.0 * cfg.motor.half_track_m, TRACK_M));
    }
}
