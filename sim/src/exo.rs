//! The exoskeleton as a one-degree-of-freedom mechanism in the knee q2, the hip q3 coupled to
//! it by the wire circuits: gas springs between the base link and the thigh link, the lever
//! that blocks them, the two end-switches and the hard stops.
//!
//! - Circuit P1 (rising) engages when the seated user leans the trunk forward to gamma; it then
//!   takes the hip from gamma to standing along Eq. 3 in endpoint form,
//!   q3 = gamma + a1 (q2 - q_o), a1 = (q_s - gamma) / (q_f - q_o).
//! - Circuit P2 (sitting) engages when the standing user leans back to beta; it takes the hip
//!   from q_s + beta to the seated end along Eq. 4 in the same form.
//! - The springs push the knee open (tau_a > 0 helps rising). Dynamics:
//!   I(q) q2'' = tau_spring - M_load - D q2', with the spring's extension force while the
//!   knee opens, its compression force while it closes, and anything between while it rests
//!   (the hysteresis band holds the knee), integrated semi-implicitly.
//!
//! Numbers the paper does not give are marked **ASSUMPTION** where they are defined; the
//! spring set was fitted so the paper's mass windows come out (see [`SpringUnit::MAIN`]).

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Point2, Rotation2, Vector2};

use crate::body::{Body, Posture};

/// Knee seated, q_o [rad] (**ASSUMPTION**: thigh horizontal).
pub const KNEE_SEATED_RAD: f64 = 0.0;
/// Knee standing, q_f [rad]: the mechanical stop (paper section III).
pub const KNEE_STANDING_RAD: f64 = FRAC_PI_2;
/// Hip standing, q_s [rad]: trunk parallel to the vertical thigh.
pub const HIP_STANDING_RAD: f64 = -FRAC_PI_2;
/// The standing end-switch closes at and above this knee angle [rad] (**ASSUMPTION**: 2 deg
/// short of the stop, the paper gives no trip angles).
pub const STANDING_SWITCH_RAD: f64 = 88.0 * PI / 180.0;
/// The sitting end-switch closes at and below this knee angle [rad] (**ASSUMPTION**: 2 deg).
pub const SITTING_SWITCH_RAD: f64 = 2.0 * PI / 180.0;
/// Trunk pitch at the seated end of the sitting circuit, delta [rad] (**ASSUMPTION**: 3.5 deg
/// reclined. The paper's delta, 45 deg designed and 66 deg measured, fits no sign of our hip
/// zero; a seated end slightly behind upright keeps the sitting load above the springs to
/// the end of the descent, and the user sits back on the support, then leans over gamma + delta
/// to rise, as stage 1 says).
pub const SEATED_PITCH_RAD: f64 = -3.5 * PI / 180.0;
/// Knee damping [Nm s/rad] (**ASSUMPTION**: the gas units' damping D_a x' and the wires'
/// friction, referred to the knee as one constant, the same for both sets; tuned so the mean
/// user's transitions take about 7 s: 6.7 s up and 6.9 s down against the study's 7.13 s and
/// 6.7 s. With the user's steering the time then follows the user's plan where the springs
/// leave room).
pub const DAMPING_NMS_PER_RAD: f64 = 50.0;
/// The wire releases when the user leans this far against it at an end [rad] (a dead band so
/// the coupling does not chatter on its own line).
const RELEASE_RAD: f64 = 2.0 * PI / 180.0;
/// Tolerance for reaching the engagement lean [rad].
const ENGAGE_TOL_RAD: f64 = 1e-6;
/// **ASSUMPTION**: the trunk support turns at most this fast [rad/s] (a human trunk lean; also
/// smooths the take-up of the wire).
const PITCH_RATE_RADPS: f64 = 90.0 * PI / 180.0;
/// Integration substep [s]: a longer `dt_s` is split, so any step is stable.
const MAX_SUBSTEP_S: f64 = 0.005;
/// The longest step honoured [s]; a longer one is cut to this (a simulated plant never asks).
const MAX_STEP_S: f64 = 1.0;
/// Extra lean the body can take at all [rad]; the user model stays well inside.
const UPPER_LEAN_LIMIT_RAD: f64 = 60.0 * PI / 180.0;
/// **ASSUMPTION**: each unit keeps 5 mm of stroke in reserve when standing (never tops out).
const RESERVE_STROKE_M: f64 = 0.005;

/// Which way the spring's rod moves: its friction takes force off while it extends and adds
/// while it is compressed (Fig. 8b: rising curve below the sitting one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stroke {
    /// Extending: the knee opens (rising).
    Extension,
    /// Compressed: the knee closes (sitting).
    Compression,
}

/// One gas spring unit and its mounts.
///
/// Force law (the paper's fit, section III-A): F = eta (l0 + l1 dx + l2 dx^2), dx the
/// compression from full extension, eta the share of the maker's ideal force the mechanism
/// delivers, different for extension and compression (hysteresis), both below 0.8.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpringUnit {
    /// Mount on the base link (link 1), knee frame (x forward, y up) [m].
    pub base_mount_m: [f64; 2],
    /// Mount on the thigh link: along the thigh from the knee toward the hip, and normal to
    /// it (+ = below the thigh when seated, behind it when standing) [m].
    pub thigh_mount_m: [f64; 2],
    /// Ideal force at full extension, lambda0 [N].
    pub lambda0_n: f64,
    /// Ideal stiffness, lambda1 [N/m].
    pub lambda1_n_per_m: f64,
    /// Ideal progression, lambda2 [N/m^2].
    pub lambda2_n_per_m2: f64,
    /// Delivered share of the ideal force while extending.
    pub eta_extension: f64,
    /// Delivered share of the ideal force while compressed.
    pub eta_compression: f64,
}

impl SpringUnit {
    /// The unit every set has two of. **ASSUMPTION** (the paper gives no constants, stroke or
    /// mounts): an industrial gas spring of 2.1-2.6 kN ideal force over the 68 mm of stroke
    /// the knee uses (progression 1.22), mounted 5.5 cm below and 2.5 cm behind the knee and
    /// 36 cm up the thigh link, 7.5 cm in front of its axis (above it when seated). Its line
    /// passes 6.0 cm from the knee seated and 1.1 cm standing, so its torque falls from about
    /// 104 Nm to 16 Nm as the load does. The delivered shares (0.664 extending, 0.770
    /// compressed) are a 0.717 drive efficiency with +/- 5.3 % seal friction: the paper's real
    /// torque stays under 80 % of the ideal, the rising curve under the sitting one. Fitted,
    /// with [`SpringUnit::THIRD`] and the user's lean limits in [`crate::transition`], so that
    /// at 1.70 m the mean user's habits serve 55.3-72.5 kg with two units and 71.7-88.3 kg
    /// with three (paper: 55-72 and 73-88 kg).
    pub const MAIN: SpringUnit = SpringUnit {
        base_mount_m: [-0.025, -0.055],
        thigh_mount_m: [0.36, -0.075],
        lambda0_n: 2100.0,
        lambda1_n_per_m: 6000.0,
        lambda2_n_per_m2: 12000.0,
        eta_extension: 0.664,
        eta_compression: 0.770,
    };

    /// The third unit of the heavy set. **ASSUMPTION**, and why: a third unit like the other
    /// two would scale the window by 1.5 (55-72 kg becomes about 82-108 kg), but the paper's
    /// 73-88 kg is only 1.22 times higher at the top and 1.33 at the bottom. A heavy user fails
    /// mid-rise, a light one at the start of sitting (held up standing) or at its end. So the
    /// third unit is a smaller catalogue unit (0.39 of the main unit's force) on a base mount
    /// 8 cm behind the knee, whose line passes 3.3 cm from the knee seated but 7-8 cm from
    /// 45 deg to standing: it adds little where the heavy user stalls and much where the light
    /// one is held up. A smaller bore also loses more to seal friction (friction grows with
    /// the bore, force with its square): about +/- 8 % here.
    pub const THIRD: SpringUnit = SpringUnit {
        base_mount_m: [-0.080, -0.010],
        thigh_mount_m: [0.36, -0.075],
        lambda0_n: 0.39 * 2100.0,
        lambda1_n_per_m: 0.39 * 6000.0,
        lambda2_n_per_m2: 0.39 * 12000.0,
        eta_extension: 0.635,
        eta_compression: 0.795,
    };

    fn base(&self) -> Point2<f64> {
        let [x, y] = self.base_mount_m;
        Point2::new(x, y)
    }

    /// The thigh mount in the knee frame at knee angle `knee_rad` [m].
    pub fn thigh_point(&self, knee_rad: f64) -> Point2<f64> {
        let [along, normal] = self.thigh_mount_m;
        // Thigh frame: x from the knee to the hip; its y points below the thigh when seated
        // and behind it when standing.
        Point2::origin() + Rotation2::new(PI - knee_rad) * Vector2::new(along, normal)
    }

    /// Spring length between the mounts [m].
    pub fn length_m(&self, knee_rad: f64) -> f64 {
        (self.thigh_point(knee_rad) - self.base()).norm()
    }

    /// Length at full extension [m]: the standing length plus the reserve.
    pub fn free_length_m(&self) -> f64 {
        self.length_m(KNEE_STANDING_RAD) + RESERVE_STROKE_M
    }

    fn compression_at(&self, len_m: f64) -> f64 {
        (self.free_length_m() - len_m).max(0.0)
    }

    /// Compression from full extension [m].
    pub fn compression_m(&self, knee_rad: f64) -> f64 {
        self.compression_at(self.length_m(knee_rad))
    }

    /// Moment arm d(length)/d(q2) [m/rad]: how much the spring extends per radian of knee
    /// opening, so the torque it gives the knee is force x arm.
    pub fn arm_m(&self, knee_rad: f64) -> f64 {
        let b = self.thigh_point(knee_rad);
        let d = b - self.base();
        let len = d.norm();
        if len <= 1e-9 {
            return 0.0;
        }
        // d(b)/d(q2): the thigh point turns clockwise about the knee as q2 grows.
        let db = Vector2::new(b.y, -b.x);
        d.dot(&db) / len
    }

    /// The maker's ideal force at this knee angle [N].
    pub fn ideal_force_n(&self, knee_rad: f64) -> f64 {
        self.ideal_at(self.compression_m(knee_rad))
    }

    fn ideal_at(&self, dx_m: f64) -> f64 {
        self.lambda0_n + self.lambda1_n_per_m * dx_m + self.lambda2_n_per_m2 * dx_m * dx_m
    }

    /// Delivered force [N].
    pub fn force_n(&self, knee_rad: f64, stroke: Stroke) -> f64 {
        let eta = match stroke {
            Stroke::Extension => self.eta_extension,
            Stroke::Compression => self.eta_compression,
        };
        eta * self.ideal_force_n(knee_rad)
    }

    /// Torque on the knee [Nm], + = opens it (helps rising).
    pub fn torque_nm(&self, knee_rad: f64, stroke: Stroke) -> f64 {
        self.force_n(knee_rad, stroke) * self.arm_m(knee_rad)
    }

    /// Extension and compression torques [Nm] in one go.
    pub fn torques_nm(&self, knee_rad: f64) -> (f64, f64) {
        let b = self.thigh_point(knee_rad);
        let d = b - self.base();
        let len = d.norm();
        if len <= 1e-9 {
            return (0.0, 0.0);
        }
        let arm = d.dot(&Vector2::new(b.y, -b.x)) / len;
        let ideal = self.ideal_at(self.compression_at(len)) * arm;
        (self.eta_extension * ideal, self.eta_compression * ideal)
    }
}

/// Which wire circuit holds the hip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coupling {
    /// Neither: the trunk is free within the end's range (stages 1 and 3).
    None,
    /// P1: rising.
    Rising,
    /// P2: sitting.
    Sitting,
}

/// The device as fitted to one user.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExoConfig {
    /// Gas spring units: 2 (the two main ones) or 3 (plus [`SpringUnit::THIRD`]).
    pub springs: u8,
    /// Trunk pitch at which P1 engages, gamma [rad] (turnbuckle, fitted per user).
    pub gamma_rad: f64,
    /// Trunk pitch at which P2 engages standing, beta [rad], negative (turnbuckle).
    pub beta_rad: f64,
    /// Trunk pitch at the seated end of P2 [rad].
    pub seated_pitch_rad: f64,
    /// Knee damping [Nm s/rad].
    pub damping_nms_per_rad: f64,
}

impl ExoConfig {
    /// A device with `springs` units (anything but 3 reads as 2) and the turnbuckles set to
    /// `gamma_rad` and `beta_rad`; non-finite leans read as the study's means. Gamma is held
    /// to 0..45 deg, beta to -45..0 deg.
    pub fn new(springs: u8, gamma_rad: f64, beta_rad: f64) -> Self {
        let pick = |x: f64, mean_deg: f64, lo_deg: f64, hi_deg: f64| {
            if x.is_finite() {
                x.clamp(lo_deg.to_radians(), hi_deg.to_radians())
            } else {
                mean_deg.to_radians()
            }
        };
        Self {
            springs: if springs == 3 { 3 } else { 2 },
            gamma_rad: pick(gamma_rad, crate::study::GAMMA_DEG.mean, 0.0, 45.0),
            beta_rad: pick(beta_rad, crate::study::BETA_DEG.mean, -45.0, 0.0),
            seated_pitch_rad: SEATED_PITCH_RAD,
            damping_nms_per_rad: DAMPING_NMS_PER_RAD,
        }
    }

    /// The fitted units.
    pub fn units(&self) -> impl Iterator<Item = &'static SpringUnit> {
        static SET: [SpringUnit; 3] = [SpringUnit::MAIN, SpringUnit::MAIN, SpringUnit::THIRD];
        SET.iter().take(if self.springs == 3 { 3 } else { 2 })
    }

    /// Spring torque of the set [Nm], + opens the knee.
    pub fn spring_torque_nm(&self, knee_rad: f64, stroke: Stroke) -> f64 {
        self.units().map(|u| u.torque_nm(knee_rad, stroke)).sum()
    }

    /// The set's extension and compression torques [Nm]: the hysteresis band.
    pub fn spring_band_nm(&self, knee_rad: f64) -> (f64, f64) {
        self.units().fold((0.0, 0.0), |(e, c), u| {
            let (ue, uc) = u.torques_nm(knee_rad);
            (e + ue, c + uc)
        })
    }

    /// Hip q3 on the rising line at knee `knee_rad` [rad] (Eq. 3, endpoint form).
    pub fn rising_hip_rad(&self, knee_rad: f64) -> f64 {
        let a1 = (HIP_STANDING_RAD - self.gamma_rad) / (KNEE_STANDING_RAD - KNEE_SEATED_RAD);
        self.gamma_rad + a1 * (knee_rad - KNEE_SEATED_RAD)
    }

    /// Hip q3 on the sitting line [rad] (Eq. 4, endpoint form): q_s + beta standing, the
    /// seated pitch at q_o.
    pub fn sitting_hip_rad(&self, knee_rad: f64) -> f64 {
        let top = HIP_STANDING_RAD + self.beta_rad;
        let bottom = self.seated_pitch_rad - KNEE_SEATED_RAD;
        let a2 = (bottom - top) / (KNEE_SEATED_RAD - KNEE_STANDING_RAD);
        top + a2 * (knee_rad - KNEE_STANDING_RAD)
    }
}

impl Default for ExoConfig {
    fn default() -> Self {
        Self::new(2, f64::NAN, f64::NAN)
    }
}

/// What the user does to the device this step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ExoInput {
    /// The trunk (support) pitch the user wants [rad]; ignored while a wire holds the hip.
    pub trunk_pitch_rad: f64,
    /// Extra upper-body lean [rad].
    pub upper_lean_rad: f64,
    /// The lever blocks the springs.
    pub lever_locked: bool,
}

/// The mechanism's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Exo {
    body: Body,
    cfg: ExoConfig,
    knee_rad: f64,
    knee_rate_radps: f64,
    pitch_rad: f64,
    upper_lean_rad: f64,
    coupling: Coupling,
    lever_locked: bool,
    spring_nm: f64,
    load_nm: f64,
}

impl Exo {
    /// Seated on the sitting stop, trunk at the seated pitch, lever locked.
    pub fn seated(body: Body, cfg: ExoConfig) -> Self {
        Self::at(body, cfg, KNEE_SEATED_RAD, cfg.seated_pitch_rad)
    }

    /// Standing on the stop, trunk upright, lever locked.
    pub fn standing(body: Body, cfg: ExoConfig) -> Self {
        Self::at(body, cfg, KNEE_STANDING_RAD, 0.0)
    }

    fn at(body: Body, cfg: ExoConfig, knee_rad: f64, pitch_rad: f64) -> Self {
        let mut e = Self {
            body,
            cfg,
            knee_rad,
            knee_rate_radps: 0.0,
            pitch_rad,
            upper_lean_rad: 0.0,
            coupling: Coupling::None,
            lever_locked: true,
            spring_nm: 0.0,
            load_nm: 0.0,
        };
        e.load_nm = e.body.knee_load_nm(e.posture());
        e.spring_nm = e.holding_torque();
        e
    }

    /// Advances by `dt_s` [s]. Non-finite or negative steps do nothing; long ones are split.
    pub fn step(&mut self, dt_s: f64, input: &ExoInput) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let dt_s = dt_s.min(MAX_STEP_S);
        let n = (dt_s / MAX_SUBSTEP_S).ceil().max(1.0);
        let h = dt_s / n;
        let input = ExoInput {
            trunk_pitch_rad: if input.trunk_pitch_rad.is_finite() {
                input.trunk_pitch_rad.clamp(-FRAC_PI_2, FRAC_PI_2)
            } else {
                self.pitch_rad
            },
            upper_lean_rad: if input.upper_lean_rad.is_finite() {
                input
                    .upper_lean_rad
                    .clamp(-UPPER_LEAN_LIMIT_RAD, UPPER_LEAN_LIMIT_RAD)
            } else {
                0.0
            },
            lever_locked: input.lever_locked,
        };
        // n <= MAX_STEP_S / MAX_SUBSTEP_S = 200.
        let mut left = n;
        while left > 0.5 {
            self.substep(h, &input);
            left -= 1.0;
        }
    }

    fn substep(&mut self, h: f64, input: &ExoInput) {
        self.lever_locked = input.lever_locked;
        self.upper_lean_rad = input.upper_lean_rad;
        self.update_coupling(input.trunk_pitch_rad);
        let target = match self.coupling {
            Coupling::Rising => self.knee_rad + self.cfg.rising_hip_rad(self.knee_rad),
            Coupling::Sitting => self.knee_rad + self.cfg.sitting_hip_rad(self.knee_rad),
            Coupling::None => {
                let (lo, hi) = self.free_pitch_range();
                input.trunk_pitch_rad.clamp(lo, hi)
            }
        };
        let step = PITCH_RATE_RADPS * h;
        self.pitch_rad += (target - self.pitch_rad).clamp(-step, step);

        let (load, inertia) = self.body.knee_load_and_inertia(self.posture());
        self.load_nm = load;
        let (ext, comp) = self.cfg.spring_band_nm(self.knee_rad);
        if self.lever_locked {
            self.knee_rate_radps = 0.0;
            self.spring_nm = load.clamp(ext.min(comp), comp.max(ext));
            return;
        }
        let v0 = self.knee_rate_radps;
        let drive = if v0 > 0.0 {
            Some(ext)
        } else if v0 < 0.0 {
            Some(comp)
        } else if ext > load {
            Some(ext)
        } else if comp < load {
            Some(comp)
        } else {
            None
        };
        let Some(tau) = drive else {
            // Inside the hysteresis band: the springs' friction holds the knee.
            self.spring_nm = load;
            return;
        };
        let inertia = inertia.max(0.1);
        let d = self.cfg.damping_nms_per_rad.max(0.0);
        let mut v = (v0 + h * (tau - load) / inertia) / (1.0 + h * d / inertia);
        // Friction does not push back: a reversal within a step is a stop.
        if (v0 > 0.0 && v < 0.0) || (v0 < 0.0 && v > 0.0) || !v.is_finite() {
            v = 0.0;
        }
        self.knee_rad += h * v;
        self.knee_rate_radps = v;
        if self.knee_rad <= KNEE_SEATED_RAD {
            self.knee_rad = KNEE_SEATED_RAD;
            self.knee_rate_radps = self.knee_rate_radps.max(0.0);
        }
        if self.knee_rad >= KNEE_STANDING_RAD {
            self.knee_rad = KNEE_STANDING_RAD;
            self.knee_rate_radps = self.knee_rate_radps.min(0.0);
        }
        self.spring_nm = tau;
    }

    fn update_coupling(&mut self, wanted_pitch_rad: f64) {
        let seated = self.sitting_switch();
        let standing = self.standing_switch();
        let rising_line = self.knee_rad + self.cfg.rising_hip_rad(self.knee_rad);
        let sitting_line = self.knee_rad + self.cfg.sitting_hip_rad(self.knee_rad);
        self.coupling = match self.coupling {
            Coupling::None => {
                if seated && wanted_pitch_rad >= self.cfg.gamma_rad - ENGAGE_TOL_RAD {
                    Coupling::Rising
                } else if standing && wanted_pitch_rad <= self.cfg.beta_rad + ENGAGE_TOL_RAD {
                    Coupling::Sitting
                } else if !seated && !standing && self.knee_rate_radps > 0.0 {
                    // Between the ends a moving knee takes up the slack of its circuit.
                    Coupling::Rising
                } else if !seated && !standing && self.knee_rate_radps < 0.0 {
                    Coupling::Sitting
                } else {
                    Coupling::None
                }
            }
            Coupling::Rising => {
                if standing || (seated && wanted_pitch_rad < rising_line - RELEASE_RAD) {
                    Coupling::None
                } else {
                    Coupling::Rising
                }
            }
            Coupling::Sitting => {
                if seated || (standing && wanted_pitch_rad > sitting_line + RELEASE_RAD) {
                    Coupling::None
                } else {
                    Coupling::Sitting
                }
            }
        };
    }

    /// The trunk's free range without a coupling [rad]: seated from the seated pitch to gamma
    /// (stage 1: "torso free over gamma + delta"), standing from beta to upright (stage 3:
    /// lean back allowed, forward not).
    fn free_pitch_range(&self) -> (f64, f64) {
        let (lo, hi) = if self.sitting_switch() {
            (self.cfg.seated_pitch_rad, self.cfg.gamma_rad)
        } else if self.standing_switch() {
            (self.cfg.beta_rad, 0.0)
        } else {
            (
                self.cfg.beta_rad.min(self.cfg.seated_pitch_rad),
                self.cfg.gamma_rad.max(0.0),
            )
        };
        (lo.min(hi), hi.max(lo))
    }

    /// The torque the springs hold at rest: the load, within the hysteresis band.
    fn holding_torque(&self) -> f64 {
        let (ext, comp) = self.cfg.spring_band_nm(self.knee_rad);
        self.load_nm.clamp(ext.min(comp), comp.max(ext))
    }

    /// The user's body.
    pub fn body(&self) -> &Body {
        &self.body
    }

    /// The device's fit.
    pub fn config(&self) -> &ExoConfig {
        &self.cfg
    }

    /// Knee q2 [rad].
    pub fn knee_rad(&self) -> f64 {
        self.knee_rad
    }

    /// Knee rate [rad/s], + rising.
    pub fn knee_rate_radps(&self) -> f64 {
        self.knee_rate_radps
    }

    /// Hip q3 [rad].
    pub fn hip_rad(&self) -> f64 {
        self.pitch_rad - self.knee_rad
    }

    /// Trunk (support) pitch from vertical [rad], + forward.
    pub fn trunk_pitch_rad(&self) -> f64 {
        self.pitch_rad
    }

    /// The extra upper lean last applied [rad].
    pub fn upper_lean_rad(&self) -> f64 {
        self.upper_lean_rad
    }

    /// The posture of the carried chain.
    pub fn posture(&self) -> Posture {
        Posture::from_pitch(self.knee_rad, self.pitch_rad, self.upper_lean_rad)
    }

    /// Which circuit holds the hip.
    pub fn coupling(&self) -> Coupling {
        self.coupling
    }

    /// The lever blocks the springs.
    pub fn lever_locked(&self) -> bool {
        self.lever_locked
    }

    /// The standing end-switch is closed.
    pub fn standing_switch(&self) -> bool {
        self.knee_rad >= STANDING_SWITCH_RAD
    }

    /// The sitting end-switch is closed.
    pub fn sitting_switch(&self) -> bool {
        self.knee_rad <= SITTING_SWITCH_RAD
    }

    /// Torque the springs gave the knee in the last step [Nm], + opens it.
    pub fn spring_torque_nm(&self) -> f64 {
        self.spring_nm
    }

    /// Gravity moment of the carried part about the knee in the last step [Nm], + closes it.
    pub fn load_nm(&self) -> f64 {
        self.load_nm
    }

    /// 0 seated .. 1 standing (the knee's share of its travel).
    pub fn progress(&self) -> f64 {
        ((self.knee_rad - KNEE_SEATED_RAD) / (KNEE_STANDING_RAD - KNEE_SEATED_RAD)).clamp(0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DT: f64 = 0.0025;

    fn deg(d: f64) -> f64 {
        d.to_radians()
    }

    fn mean_exo_seated() -> Exo {
        Exo::seated(
            Body::new(67.6, 1.703),
            ExoConfig::new(2, deg(12.3), deg(-13.7)),
        )
    }

    #[test]
    fn spring_geometry_is_monotonic_and_below_80_percent() {
        for u in [SpringUnit::MAIN, SpringUnit::THIRD] {
            let mut last = 0.0;
            for k in 0..=90 {
                let q = deg(f64::from(k));
                let l = u.length_m(q);
                assert!(l > last, "length must grow as the knee opens");
                last = l;
                assert!(u.arm_m(q) > 0.0);
                // The analytic arm agrees with the finite difference of the length.
                let fd = (u.length_m(q + 1e-6) - u.length_m(q - 1e-6)) / 2e-6;
                assert!((fd - u.arm_m(q)).abs() < 1e-6, "{fd} {}", u.arm_m(q));
                let ext = u.torque_nm(q, Stroke::Extension);
                let comp = u.torque_nm(q, Stroke::Compression);
                let ideal = u.ideal_force_n(q) * u.arm_m(q);
                assert!(ext < comp && comp < 0.8 * ideal);
            }
        }
    }

    #[test]
    fn coupling_lines_hit_their_endpoints() {
        let c = ExoConfig::new(2, deg(12.3), deg(-13.7));
        assert!((c.rising_hip_rad(0.0) - deg(12.3)).abs() < 1e-12);
        assert!((c.rising_hip_rad(FRAC_PI_2) + FRAC_PI_2).abs() < 1e-12);
        assert!((c.sitting_hip_rad(FRAC_PI_2) - (deg(-13.7) - FRAC_PI_2)).abs() < 1e-12);
        assert!((c.sitting_hip_rad(0.0) - SEATED_PITCH_RAD).abs() < 1e-12);
    }

    /// Rise with a fixed forward lean; returns the exo after `t_s`.
    fn rise(exo: &mut Exo, t_s: f64, lean_rad: f64, locked: bool) {
        let input = ExoInput {
            trunk_pitch_rad: exo.config().gamma_rad,
            upper_lean_rad: lean_rad,
            lever_locked: locked,
        };
        let mut t = 0.0;
        while t < t_s {
            exo.step(DT, &input);
            t += DT;
        }
    }

    #[test]
    fn lever_locked_mid_rise_holds_the_knee_and_unlocking_goes_on() {
        let mut e = mean_exo_seated();
        // Lean to gamma with the lever locked: nothing moves, P1 engages.
        rise(&mut e, 1.0, 0.0, true);
        assert_eq!(e.knee_rad(), 0.0);
        assert_eq!(e.coupling(), Coupling::Rising);
        let mut t = 0.0;
        let go = ExoInput {
            trunk_pitch_rad: e.config().gamma_rad,
            upper_lean_rad: deg(8.0),
            lever_locked: false,
        };
        while e.knee_rad() < deg(45.0) && t < 30.0 {
            e.step(DT, &go);
            t += DT;
        }
        assert!(e.knee_rad() >= deg(45.0), "did not reach mid-rise");
        let held = e.knee_rad();
        rise(&mut e, 5.0, deg(8.0), true);
        assert_eq!(e.knee_rad(), held);
        assert_eq!(e.knee_rate_radps(), 0.0);
        assert!(!e.standing_switch() && !e.sitting_switch());
        // A lean change while locked changes nothing either.
        rise(&mut e, 1.0, deg(-20.0), true);
        assert_eq!(e.knee_rad(), held);
        t = 0.0;
        while !e.standing_switch() && t < 30.0 {
            e.step(DT, &go);
            t += DT;
        }
        assert!(e.standing_switch(), "did not go on after unlocking");
        assert!(e.knee_rad() <= KNEE_STANDING_RAD);
    }

    #[test]
    fn seated_user_without_lean_stays_seated() {
        let mut e = mean_exo_seated();
        let input = ExoInput {
            trunk_pitch_rad: SEATED_PITCH_RAD,
            upper_lean_rad: 0.0,
            lever_locked: false,
        };
        for _ in 0..2000 {
            e.step(DT, &input);
        }
        assert_eq!(e.knee_rad(), 0.0);
        assert!(e.sitting_switch());
        assert!(e.load_nm() > 200.0);
        assert_eq!(e.coupling(), Coupling::None);
    }

    #[test]
    fn standing_user_upright_stays_and_leaning_back_sits() {
        let mut e = Exo::standing(
            Body::new(67.6, 1.703),
            ExoConfig::new(2, deg(12.3), deg(-13.7)),
        );
        let up = ExoInput {
            trunk_pitch_rad: 0.0,
            upper_lean_rad: 0.0,
            lever_locked: false,
        };
        for _ in 0..2000 {
            e.step(DT, &up);
        }
        assert!(e.standing_switch());
        // Lean back to beta plus some extra back lean: P2 takes the back and the user sits.
        let back = ExoInput {
            trunk_pitch_rad: deg(-13.7),
            upper_lean_rad: deg(-10.0),
            lever_locked: false,
        };
        let mut t = 0.0;
        while !e.sitting_switch() && t < 30.0 {
            e.step(DT, &back);
            t += DT;
            if e.knee_rad() < deg(80.0) {
                assert_eq!(e.coupling(), Coupling::Sitting);
            }
        }
        assert!(e.sitting_switch());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn any_finite_inputs_keep_the_state_finite_and_in_range(
            mass in 20.0f64..200.0,
            height in 1.0f64..2.3,
            springs in 0u8..5,
            standing in any::<bool>(),
            steps in proptest::collection::vec(
                (-10.0f64..10.0, -10.0f64..10.0, any::<bool>(),
                 prop_oneof![4 => -0.01f64..0.05, 1 => -1.0f64..2.0]), 1..60),
        ) {
            let body = Body::new(mass, height);
            let cfg = ExoConfig::new(springs, deg(12.3), deg(-13.7));
            let mut e = if standing { Exo::standing(body, cfg) } else { Exo::seated(body, cfg) };
            for (pitch, lean, locked, dt) in steps {
                e.step(dt, &ExoInput { trunk_pitch_rad: pitch, upper_lean_rad: lean, lever_locked: locked });
                prop_assert!(e.knee_rad() >= 0.0 && e.knee_rad() <= FRAC_PI_2);
                prop_assert!(e.knee_rate_radps().is_finite());
                prop_assert!(e.trunk_pitch_rad().is_finite());
                prop_assert!(e.spring_torque_nm().is_finite() && e.load_nm().is_finite());
                prop_assert!((0.0..=1.0).contains(&e.progress()));
            }
        }

        #[test]
        fn non_finite_inputs_do_not_poison_the_state(
            pitch in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY), -3.0f64..3.0],
            lean in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), -3.0f64..3.0],
            dt in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(-1.0), 0.0f64..0.1],
        ) {
            let mut e = mean_exo_seated();
            for _ in 0..50 {
                e.step(dt, &ExoInput { trunk_pitch_rad: pitch, upper_lean_rad: lean, lever_locked: false });
                e.step(DT, &ExoInput { trunk_pitch_rad: pitch, upper_lean_rad: lean, lever_locked: false });
            }
            prop_assert!(e.knee_rad().is_finite() && e.trunk_pitch_rad().is_finite());
            prop_assert!(e.knee_rate_radps().is_finite());
        }
    }
}
