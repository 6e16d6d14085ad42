//! The user's body on the device, in the sagittal plane: segment masses and lengths, the
//! gravity moment the thigh link carries about the knee, the centre of mass (SESC, Eq. 2 of
//! the seed paper) and the inertia about the knee.
//!
//! Frame: the knee joint (device joint q2) at the origin, x forward, y up, metres.
//! Angles (shared/reference/qolo-mechanics.md section 1, **ASSUMPTION** there, as the paper
//! gives no zeros or signs):
//! - knee `q2`: 0 = thigh horizontal (seated), 90 deg = thigh vertical (standing, the stop);
//! - hip `q3`: 0 = trunk normal to the thigh, + = forward flexion;
//! - trunk pitch from vertical (+ = forward lean) = q2 + q3, so seated upright q3 = 0 and
//!   standing upright q3 = -90 deg;
//! - upper lean `q4`: the extra spine (and arm) lean the user adds on top of the trunk
//!   support, + = forward.
//!
//! Segment data: de Leva 1996 (male) mass fractions and centre-of-mass positions, Winter 2009
//! lengths as fractions of the height (qolo-mechanics.md section 5, **ASSUMPTION**: the paper
//! cites de Leva but gives no values).

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Point2, Rotation2, Vector2};

use crate::study;

/// Gravity [m/s^2].
pub const G_MPS2: f64 = 9.81;

// de Leva 1996, male: mass fractions of the body mass.
const HEAD_MASS: f64 = 0.0694;
const TRUNK_MASS: f64 = 0.4346;
/// de Leva's lower trunk (omphalion to mid-hip): the part of the trunk below the spine pivot.
const LOWER_TRUNK_MASS: f64 = 0.1117;
const UPPER_ARM_MASS: f64 = 0.0271;
const FOREARM_MASS: f64 = 0.0162;
const HAND_MASS: f64 = 0.0061;
const THIGH_MASS: f64 = 0.1416;
const SHANK_MASS: f64 = 0.0433;
const FOOT_MASS: f64 = 0.0137;

// de Leva 1996, male: centre of mass from the proximal end, fraction of the segment length.
const HEAD_COM: f64 = 0.5976;
/// Trunk (suprasternale to mid-hip), from the suprasternale.
const TRUNK_COM: f64 = 0.4486;
/// Lower trunk, from the omphalion (its upper end).
const LOWER_TRUNK_COM: f64 = 0.6115;
const UPPER_ARM_COM: f64 = 0.5772;
const FOREARM_COM: f64 = 0.4574;
const HAND_COM: f64 = 0.7900;
const THIGH_COM: f64 = 0.4095;
const SHANK_COM: f64 = 0.4395;
const FOOT_COM: f64 = 0.4415;

// Winter 2009: segment lengths as fractions of the height.
const THIGH_LEN: f64 = 0.245;
const SHANK_LEN: f64 = 0.246;
const TRUNK_LEN: f64 = 0.288;
const UPPER_ARM_LEN: f64 = 0.186;
const FOREARM_LEN: f64 = 0.146;
const HAND_LEN: f64 = 0.108;
const FOOT_LEN: f64 = 0.152;
const ANKLE_HEIGHT: f64 = 0.039;
/// Knee height above the floor (Winter: 0.285 H).
const KNEE_HEIGHT: f64 = 0.285;
/// Vertex above the shoulder (Winter: shoulder at 0.818 H).
const VERTEX_ABOVE_SHOULDER: f64 = 1.0 - 0.818;
/// **ASSUMPTION**: the gonion (lower end of de Leva's head) at the chin level of Winter's
/// figure, 0.870 H, so the head is 0.130 H long from the vertex.
const HEAD_LEN: f64 = 1.0 - 0.870;

/// **ASSUMPTION**: the spine pivot of the extra upper lean q4 sits a quarter of the
/// hip-shoulder length above the hip (about the omphalion, the top of de Leva's lower
/// trunk): the lumbar spine bends, the pelvis stays in the seat shell.
const SPINE_PIVOT: f64 = 0.25;
/// **ASSUMPTION**: the heel 25 % of the foot length behind the ankle.
const HEEL_BEHIND_ANKLE: f64 = 0.25;

/// Links 2 (thigh holder) and 3 (trunk support) together, 6.5 kg (paper section III).
pub const LINKS_2_3_KG: f64 = 6.5;
/// **ASSUMPTION**: link 2 takes 3.5 kg of the 6.5 kg, centred half way along the thigh.
const LINK2_KG: f64 = 3.5;
/// **ASSUMPTION**: link 3 (trunk support) the other 3.0 kg, centred half way up the trunk,
/// pitching with the trunk support (not with the extra lean).
const LINK3_KG: f64 = LINKS_2_3_KG - LINK2_KG;
/// The base link with the three spring seats, 10 kg (paper section III).
const BASE_LINK_KG: f64 = 10.0;
/// The rest of the 36 kg device (wheels, motors, battery), 19.5 kg.
const BASE_REST_KG: f64 = 36.0 - LINKS_2_3_KG - BASE_LINK_KG;
/// **ASSUMPTION**: the rest of the base sits 0.15 m above the floor under the knee (wheel hubs
/// and battery low in the base).
const BASE_REST_HEIGHT_M: f64 = 0.15;
/// **ASSUMPTION**: sagittal radius of gyration about each segment's own centre, as a fraction
/// of its length (de Leva's values are 0.26-0.33 for the long segments; one value for all).
const GYRATION: f64 = 0.3;

/// Bounds that keep a body physical whatever the caller passes [kg], [m].
const MASS_RANGE_KG: (f64, f64) = (20.0, 200.0);
const HEIGHT_RANGE_M: (f64, f64) = (1.0, 2.3);

/// The posture of the carried chain: knee q2, hip q3, extra upper lean q4.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Posture {
    /// Knee q2 [rad]: 0 seated (thigh horizontal), pi/2 standing.
    pub knee_rad: f64,
    /// Hip q3 [rad]: 0 trunk normal to the thigh, + forward flexion.
    pub hip_rad: f64,
    /// Extra upper-body lean q4 on top of the trunk support [rad], + forward.
    pub upper_lean_rad: f64,
}

impl Posture {
    /// Seated upright: thigh horizontal, trunk vertical.
    pub fn seated_upright() -> Self {
        Self::from_pitch(0.0, 0.0, 0.0)
    }

    /// Standing upright on the stop.
    pub fn standing_upright() -> Self {
        Self::from_pitch(FRAC_PI_2, 0.0, 0.0)
    }

    /// The posture from the knee and the trunk (support) pitch from vertical.
    pub fn from_pitch(knee_rad: f64, trunk_pitch_rad: f64, upper_lean_rad: f64) -> Self {
        Self {
            knee_rad,
            hip_rad: trunk_pitch_rad - knee_rad,
            upper_lean_rad,
        }
    }

    /// Trunk (support) pitch from vertical [rad], + forward: q2 + q3.
    pub fn trunk_pitch_rad(&self) -> f64 {
        self.knee_rad + self.hip_rad
    }

    /// Non-finite angles read as zero, the knee held to its range, the rest to a half turn,
    /// so no input turns the body's numbers into NaN.
    fn sane(self) -> Self {
        let f = |x: f64, lo: f64, hi: f64| if x.is_finite() { x.clamp(lo, hi) } else { 0.0 };
        Self {
            knee_rad: f(self.knee_rad, 0.0, FRAC_PI_2),
            hip_rad: f(self.hip_rad, -PI, PI),
            upper_lean_rad: f(self.upper_lean_rad, -FRAC_PI_2, FRAC_PI_2),
        }
    }
}

/// A point mass of the chain.
#[derive(Debug, Clone, Copy)]
struct Mass {
    kg: f64,
    at: Point2<f64>,
    /// Radius of gyration about its own centre [m].
    gyration_m: f64,
}

/// Where the carried segments are in one posture.
#[derive(Debug, Clone, Copy)]
struct Frame {
    hip: Point2<f64>,
    /// Unit vector from the hip along the trunk support.
    trunk: Vector2<f64>,
    /// Unit vector from the spine pivot along the upper body (trunk support pitch + q4).
    upper: Vector2<f64>,
    pivot: Point2<f64>,
    shoulder: Point2<f64>,
}

/// One user's segments, scaled from mass and height, plus the device links the thigh link
/// carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    mass_kg: f64,
    height_m: f64,
    thigh_m: f64,
    trunk_m: f64,
}

impl Body {
    /// A body of `mass_kg` and `height_m`. Non-finite values give the study's mean user, the
    /// rest is held to 20-200 kg and 1.0-2.3 m.
    pub fn new(mass_kg: f64, height_m: f64) -> Self {
        let mass_kg = if mass_kg.is_finite() {
            mass_kg.clamp(MASS_RANGE_KG.0, MASS_RANGE_KG.1)
        } else {
            study::MASS_KG.mean
        };
        let height_m = if height_m.is_finite() {
            height_m.clamp(HEIGHT_RANGE_M.0, HEIGHT_RANGE_M.1)
        } else {
            study::HEIGHT_M.mean
        };
        Self {
            mass_kg,
            height_m,
            thigh_m: THIGH_LEN * height_m,
            trunk_m: TRUNK_LEN * height_m,
        }
    }

    /// Body mass [kg].
    pub fn mass_kg(&self) -> f64 {
        self.mass_kg
    }

    /// Height [m].
    pub fn height_m(&self) -> f64 {
        self.height_m
    }

    /// Thigh length, knee to hip [m] (also the device's knee-hip distance).
    pub fn thigh_m(&self) -> f64 {
        self.thigh_m
    }

    /// Hip to shoulder [m].
    pub fn trunk_m(&self) -> f64 {
        self.trunk_m
    }

    /// Trunk, head and arms [kg]: what leans on the torso band.
    pub fn upper_body_mass_kg(&self) -> f64 {
        self.mass_kg * (TRUNK_MASS + HEAD_MASS + 2.0 * (UPPER_ARM_MASS + FOREARM_MASS + HAND_MASS))
    }

    /// Height of the trunk-head-arms centre of mass above the hip, upright [m] (the band's
    /// inertia pressure scales with it).
    pub fn upper_body_com_height_m(&self) -> f64 {
        let p = Posture::standing_upright();
        let f = self.frame(p);
        self.upper_body_com(p).y - f.hip.y
    }

    /// Everything the thigh link carries [kg]: thighs, trunk, head, arms, links 2 and 3.
    pub fn carried_mass_kg(&self) -> f64 {
        self.carried(Posture::default()).iter().map(|m| m.kg).sum()
    }

    /// Hip joint position [m].
    pub fn hip(&self, knee_rad: f64) -> Point2<f64> {
        self.frame(Posture {
            knee_rad,
            ..Posture::default()
        })
        .hip
    }

    /// Shoulder (acromion) position [m].
    pub fn shoulder(&self, p: Posture) -> Point2<f64> {
        self.frame(p).shoulder
    }

    /// Pitch of the hip-shoulder line from vertical [rad], + forward: the trunk lean that
    /// markers on the greater trochanter and the acromion measure (the study's gamma and
    /// beta), including the extra upper lean.
    pub fn trunk_line_pitch_rad(&self, p: Posture) -> f64 {
        let f = self.frame(p);
        let d = f.shoulder - f.hip;
        d.x.atan2(d.y)
    }

    /// Gravity moment about the knee of everything the thigh link carries [Nm], + = tends to
    /// flex the knee (sit down). About the knee the masses behind it (x < 0) flex it.
    pub fn knee_load_nm(&self, p: Posture) -> f64 {
        self.carried(p)
            .iter()
            .map(|m| -G_MPS2 * m.kg * m.at.x)
            .sum()
    }

    /// Moment of inertia about the knee of everything the thigh link carries [kg m^2], as one
    /// rigid body in this posture.
    pub fn knee_inertia_kgm2(&self, p: Posture) -> f64 {
        self.carried(p)
            .iter()
            .map(|m| m.kg * (m.at.coords.norm_squared() + m.gyration_m * m.gyration_m))
            .sum()
    }

    /// The knee load [Nm] and the inertia about the knee [kg m^2] in one go (the plant needs
    /// both every step).
    pub fn knee_load_and_inertia(&self, p: Posture) -> (f64, f64) {
        self.carried(p).iter().fold((0.0, 0.0), |(l, i), m| {
            (
                l - G_MPS2 * m.kg * m.at.x,
                i + m.kg * (m.at.coords.norm_squared() + m.gyration_m * m.gyration_m),
            )
        })
    }

    /// Centre of mass of what the thigh link carries, relative to the knee [m].
    pub fn carried_com(&self, p: Posture) -> Point2<f64> {
        com(&self.carried(p))
    }

    /// Centre of mass of trunk, head and arms, relative to the knee [m].
    pub fn upper_body_com(&self, p: Posture) -> Point2<f64> {
        let c = self.carried(p);
        // carried(): [thighs, link 2, link 3, lower trunk, upper trunk, head, arms x3]
        let upper: Vec<Mass> = c.iter().skip(3).copied().collect();
        com(&upper)
    }

    /// Centre of mass of user and the whole 36 kg device, relative to the knee [m] (SESC,
    /// Eq. 2): what bounds the base's stability and its accelerations.
    pub fn com(&self, p: Posture) -> Point2<f64> {
        let mut all: Vec<Mass> = self.carried(p).to_vec();
        all.extend_from_slice(&self.below_knee());
        com(&all)
    }

    /// Horizontal shift of the whole user+device centre of mass from posture `from` to `to`
    /// [m], + forward.
    pub fn com_shift_m(&self, from: Posture, to: Posture) -> f64 {
        self.com(to).x - self.com(from).x
    }

    /// Horizontal shift of the trunk-head-arms centre of mass from `from` to `to` [m].
    pub fn upper_body_com_shift_m(&self, from: Posture, to: Posture) -> f64 {
        self.upper_body_com(to).x - self.upper_body_com(from).x
    }

    fn frame(&self, p: Posture) -> Frame {
        let p = p.sane();
        // The thigh points from the knee to the hip: backwards when seated, up when standing.
        let hip = Point2::origin() + Rotation2::new(PI - p.knee_rad) * Vector2::x() * self.thigh_m;
        let pitch = p.trunk_pitch_rad();
        let trunk = Rotation2::new(-pitch) * Vector2::y();
        let upper = Rotation2::new(-(pitch + p.upper_lean_rad)) * Vector2::y();
        let pivot = hip + trunk * (SPINE_PIVOT * self.trunk_m);
        let shoulder = pivot + upper * ((1.0 - SPINE_PIVOT) * self.trunk_m);
        Frame {
            hip,
            trunk,
            upper,
            pivot,
            shoulder,
        }
    }

    /// The masses the thigh link carries, in a fixed order (see `upper_body_com`).
    fn carried(&self, p: Posture) -> [Mass; 9] {
        let f = self.frame(p);
        let m = self.mass_kg;
        let h = self.height_m;
        let t = self.trunk_m;
        let knee = Point2::origin();
        let thigh_dir = knee - f.hip;
        let along_thigh = |frac: f64| f.hip + thigh_dir * frac;
        // Lower trunk: hip to the spine pivot; its centre from the pivot (de Leva's omphalion).
        let lower_len = SPINE_PIVOT * t;
        let lower_com = f.pivot - f.trunk * (LOWER_TRUNK_COM * lower_len);
        // Upper trunk: placed so the whole trunk's centre is de Leva's 44.86 % below the
        // suprasternale when straight.
        let lower_h = lower_len * (1.0 - LOWER_TRUNK_COM);
        let whole_h = t * (1.0 - TRUNK_COM);
        let upper_mass = TRUNK_MASS - LOWER_TRUNK_MASS;
        let upper_h = (TRUNK_MASS * whole_h - LOWER_TRUNK_MASS * lower_h) / upper_mass;
        let upper_com = f.pivot + f.upper * (upper_h - lower_len);
        let head_com = f.shoulder + f.upper * (VERTEX_ABOVE_SHOULDER * h - HEAD_COM * HEAD_LEN * h);
        // **ASSUMPTION**: the arms hang from the shoulders (relaxed, hands free), so their
        // weight acts at the shoulder's x whatever the lean.
        let down = |d: f64| f.shoulder - Vector2::y() * d;
        let ua = UPPER_ARM_LEN * h;
        let fa = FOREARM_LEN * h;
        [
            Mass {
                kg: 2.0 * THIGH_MASS * m,
                at: along_thigh(THIGH_COM),
                gyration_m: GYRATION * self.thigh_m,
            },
            Mass {
                kg: LINK2_KG,
                at: along_thigh(0.5),
                gyration_m: self.thigh_m / 12f64.sqrt(),
            },
            Mass {
                kg: LINK3_KG,
                at: f.hip + f.trunk * (0.5 * t),
                gyration_m: t / 12f64.sqrt(),
            },
            Mass {
                kg: LOWER_TRUNK_MASS * m,
                at: lower_com,
                gyration_m: GYRATION * lower_len,
            },
            Mass {
                kg: upper_mass * m,
                at: upper_com,
                gyration_m: GYRATION * (t - lower_len),
            },
            Mass {
                kg: HEAD_MASS * m,
                at: head_com,
                gyration_m: GYRATION * HEAD_LEN * h,
            },
            Mass {
                kg: 2.0 * UPPER_ARM_MASS * m,
                at: down(UPPER_ARM_COM * ua),
                gyration_m: GYRATION * ua,
            },
            Mass {
                kg: 2.0 * FOREARM_MASS * m,
                at: down(ua + FOREARM_COM * fa),
                gyration_m: GYRATION * fa,
            },
            Mass {
                kg: 2.0 * HAND_MASS * m,
                at: down(ua + fa + HAND_COM * HAND_LEN * h),
                gyration_m: GYRATION * HAND_LEN * h,
            },
        ]
    }

    /// Shanks, feet and the base: fixed to link 1, they do not load the knee.
    fn below_knee(&self) -> [Mass; 4] {
        let m = self.mass_kg;
        let h = self.height_m;
        let shank = SHANK_LEN * h;
        let foot_x = (FOOT_COM - HEEL_BEHIND_ANKLE) * FOOT_LEN * h;
        let knee_height = KNEE_HEIGHT * h;
        [
            Mass {
                kg: 2.0 * SHANK_MASS * m,
                at: Point2::new(0.0, -SHANK_COM * shank),
                gyration_m: 0.0,
            },
            Mass {
                kg: 2.0 * FOOT_MASS * m,
                at: Point2::new(foot_x, -(knee_height - 0.5 * ANKLE_HEIGHT * h)),
                gyration_m: 0.0,
            },
            Mass {
                kg: BASE_LINK_KG,
                at: Point2::new(0.0, -0.5 * shank),
                gyration_m: 0.0,
            },
            Mass {
                kg: BASE_REST_KG,
                at: Point2::new(0.0, -(knee_height - BASE_REST_HEIGHT_M)),
                gyration_m: 0.0,
            },
        ]
    }
}

fn com(masses: &[Mass]) -> Point2<f64> {
    let total: f64 = masses.iter().map(|m| m.kg).sum();
    if total <= 0.0 {
        return Point2::origin();
    }
    let sum = masses
        .iter()
        .fold(Vector2::zeros(), |acc, m| acc + m.at.coords * m.kg);
    Point2::from(sum / total)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deg(d: f64) -> f64 {
        d.to_radians()
    }

    #[test]
    fn seated_knee_load_exceeds_200_nm_for_70_kg() {
        let b = Body::new(70.0, 1.70);
        let load = b.knee_load_nm(Posture::seated_upright());
        assert!(load > 200.0, "{load}");
        // Standing upright everything sits over the knee.
        let stand = b.knee_load_nm(Posture::standing_upright());
        assert!(stand.abs() < 1.0, "{stand}");
    }

    #[test]
    fn gamma_lean_shifts_the_upper_body_com_by_5_to_8_cm() {
        let b = Body::new(study::MASS_KG.mean, study::HEIGHT_M.mean);
        let lean = Posture::from_pitch(0.0, deg(study::GAMMA_DEG.mean), 0.0);
        let shift = b.upper_body_com_shift_m(Posture::seated_upright(), lean);
        assert!((0.05..=0.08).contains(&shift), "{shift}");
        // The whole user+device centre moves less (legs and base stay), but forward.
        let whole = b.com_shift_m(Posture::seated_upright(), lean);
        assert!(whole > 0.01 && whole < shift, "{whole}");
        // And the knee load drops.
        assert!(b.knee_load_nm(lean) < b.knee_load_nm(Posture::seated_upright()) - 20.0);
    }

    #[test]
    fn masses_and_lengths_follow_the_tables() {
        let b = Body::new(70.0, 1.70);
        let upper = b.upper_body_mass_kg();
        assert!((upper - 70.0 * 0.6028).abs() < 1e-9, "{upper}");
        let carried = b.carried_mass_kg();
        assert!(
            (carried - (upper + 70.0 * 0.2832 + 6.5)).abs() < 1e-9,
            "{carried}"
        );
        let h = b.upper_body_com_height_m();
        assert!((0.25..0.35).contains(&h), "{h}");
        let hip = b.hip(0.0);
        assert!((hip.x + 0.245 * 1.70).abs() < 1e-12 && hip.y.abs() < 1e-12);
        let hip = b.hip(FRAC_PI_2);
        assert!(hip.x.abs() < 1e-12 && (hip.y - 0.245 * 1.70).abs() < 1e-12);
        // The hip-shoulder line reads the support's pitch when there is no extra lean.
        let p = Posture::from_pitch(deg(30.0), deg(10.0), 0.0);
        assert!((b.trunk_line_pitch_rad(p) - deg(10.0)).abs() < 1e-9);
    }

    #[test]
    fn forward_upper_lean_lowers_the_knee_load() {
        let b = Body::new(70.0, 1.70);
        for k in [0.0, 30.0, 60.0, 90.0] {
            let p = |q4: f64| Posture::from_pitch(deg(k), 0.0, deg(q4));
            assert!(b.knee_load_nm(p(10.0)) < b.knee_load_nm(p(0.0)));
            assert!(b.knee_load_nm(p(-10.0)) > b.knee_load_nm(p(0.0)));
        }
    }

    #[test]
    fn bad_inputs_give_finite_numbers() {
        let b = Body::new(f64::NAN, f64::INFINITY);
        assert_eq!(b.mass_kg(), study::MASS_KG.mean);
        assert_eq!(b.height_m(), study::HEIGHT_M.mean);
        let p = Posture {
            knee_rad: f64::NAN,
            hip_rad: f64::INFINITY,
            upper_lean_rad: -1e300,
        };
        assert!(b.knee_load_nm(p).is_finite());
        assert!(b.knee_inertia_kgm2(p).is_finite());
        assert!(b.com(p).x.is_finite() && b.com(p).y.is_finite());
        let b = Body::new(-5.0, 0.0);
        assert_eq!(b.mass_kg(), 20.0);
        assert_eq!(b.height_m(), 1.0);
    }
}
