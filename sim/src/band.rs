//! The torso band: ten force-sensing resistors (FSRs) of 25 x 25 mm, contiguous over 250 mm
//! (paper Fig. 9b), on the exoskeleton's trunk link in front of the user's chest. Turns what
//! the user does with torso and hands, and how the base accelerates, into the pressure on each
//! cell [N/cm^2] and the voltage its divider gives the ADC [mV].
//!
//! The paper gives the cells and the range of a lean (about 0.16 N/cm^2, section IV-B); the
//! rest is ASSUMPTION, chosen so that the shipped calibration (the original device's zeros
//! and gains) reads the scripted gestures about as the sim did before it had a band:
//! - Preload: the band is strapped around the chest, so a user on the device presses every
//!   cell lightly and evenly ([`PRELOAD_NCM2`]) in any posture; leaning back to sit lifts the
//!   torso off; a user who left presses nothing.
//! - Torso force: leaning forward (`Gesture::forward` 0..1) presses with up to
//!   [`FULL_LEAN_N`], spread along the band as a Gaussian patch ([`PATCH_SIGMA_MM`]) that each
//!   cell integrates over its width; a full lean puts 0.16 N/cm^2 on the two centre cells.
//! - Twist: the torso's axial rotation (`Gesture::rotate` times the user's peak twist, 19 deg
//!   for the study's mean user) moves the patch to [`TWIST_LEVER_MM`] x sin(twist) from the
//!   middle, toward the high-index cells for a positive twist.
//! - Hands: pressing both ends puts up to [`HAND_FULL_N`] on each end cell the intent uses
//!   ([`END_CELLS`]).
//! - Inertia: the base's forward acceleration `a` acts on the upper body as the pseudo-force
//!   `m_upper * (-a)`; the band takes the same share of its moment as of a lean's
//!   ([`inertia_share_per_mps2`]): more pressure when the base brakes, less when it
//!   accelerates.
//! - Sensor: each cell's FSR divider gives
//!   `V = offset + (supply - offset) * p / (p + half)` (config `sim.band_*`), plus noise;
//!   the supply stays below the ADC's rail, so no pressure reaches it.

use crate::user::Gesture;
use qolo_config::SimConfig;
use qolo_msg::{CalibrationPosture, CHANNELS};

/// Width of one cell along the band [mm].
pub const CELL_WIDTH_MM: f64 = 25.0;
/// Area of one cell [cm^2] (25 x 25 mm).
pub const CELL_AREA_CM2: f64 = 6.25;
/// Pressure a full lean (`forward` = 1) puts on the two centre cells [N/cm^2]: the paper's
/// range of the band (section IV-B).
pub const FULL_LEAN_PEAK_NCM2: f64 = 0.16;
/// Spread of the torso's contact patch along the band, standard deviation [mm]. ASSUMPTION:
/// narrow enough that a forward lean loads mostly the four centre cells, as the original
/// controller's regions expect (the script's old pressure pattern).
pub const PATCH_SIGMA_MM: f64 = 18.0;
/// Torso force of a full lean (`forward` = 1) [N]: what puts [`FULL_LEAN_PEAK_NCM2`] on the
/// centre cells with the patch of [`PATCH_SIGMA_MM`] (a unit test checks the pair).
pub const FULL_LEAN_N: f64 = 2.395;
/// Light, even pressure of the strapped band on the chest of a user on the device [N/cm^2].
/// ASSUMPTION: what makes the shipped calibration read about 80 relaxed, as before.
pub const PRELOAD_NCM2: f64 = 0.0042;
/// How far the contact moves along the band per sine of the torso's twist [mm]. ASSUMPTION:
/// the twisted chest comes forward on one side; at the study's mean peak twist (19 deg) the
/// contact lands over the second cell from the end (80 mm out), where the original
/// controller's spin regions begin.
pub const TWIST_LEVER_MM: f64 = 245.0;
/// Peak axial twist of the study's mean user [rad] (paper Fig. 12: 19 +/- 13 deg): what
/// `Gesture::rotate` = 1 means for that user.
pub const DEFAULT_PEAK_TWIST_RAD: f64 = 19.0 * std::f64::consts::PI / 180.0;
/// Force of each hand pressing an end at `Gesture::ends` = 1 [N]. ASSUMPTION: hands press a
/// single cell much harder than the torso leans (0.48 N/cm^2 on it).
pub const HAND_FULL_N: f64 = 3.0;
/// The end cells the hands press: the ends of the eight the intent uses.
pub const END_CELLS: [usize; 2] = [1, 8];
/// Forward trunk lean of a full drive lean (`forward` = 1) beyond upright [deg]. ASSUMPTION
/// (the paper says only "slight forward lean"): about the study's lean that starts rising.
pub const FULL_LEAN_TRUNK_DEG: f64 = 15.0;
/// Share of the base's inertial moment on the upper body that the user does not brace
/// against with the trunk [1]. ASSUMPTION: unbraced (1.0), this plant's closed loop at a full
/// lean limit-cycles between 0.29 and 0.35 m/s at about 4 Hz (measured with the
/// braking-presses-the-band scenario), which the study's users, who drove smoothly, did
/// not; a user braces against the accelerations they ask for. A quarter gets through.
pub const UNBRACED_SHARE: f64 = 0.25;
/// Band force per m/s^2 of braking, as a share of a full lean's force [1/(m/s^2)]. The band
/// takes the same share of the upper body's forward moment about the hip whether gravity
/// makes it (a lean by theta: m g h sin(theta)) or the base's deceleration (m a h): unbraced,
/// braking at `a` presses like a lean of asin(a/g), a full lean's force at
/// g sin([`FULL_LEAN_TRUNK_DEG`]) = 2.5 m/s^2; braced, [`UNBRACED_SHARE`] of that: 0.1 of a
/// full lean per m/s^2. The user's mass and the band's height cancel out.
pub fn inertia_share_per_mps2() -> f64 {
    UNBRACED_SHARE / (qolo_cia402_drive::load::G_MPS2 * FULL_LEAN_TRUNK_DEG.to_radians().sin())
}
/// Time constant with which the torso feels the base's acceleration [s]. ASSUMPTION: soft
/// tissue and the band's foam smooth a jolt (a stalled wheel, a brake) over tens of ms.
pub const INERTIA_TAU_S: f64 = 0.05;
/// Largest acceleration the torso feels [m/s^2]: a bound on what a speed step can mean.
pub const INERTIA_MAX_MPS2: f64 = 20.0;
/// Lean of a user rising (share of a full lean). ASSUMPTION: leaning forward to engage the
/// rising circuit presses the band a little, below the intent's activation threshold.
pub const RISE_LEAN: f64 = 0.15;
/// Lean a calibrating user holds for the lean postures (as the scenarios' drive lean).
pub const CALIBRATION_LEAN: f64 = 0.8;
/// Twist a calibrating user holds for "lean left/right as to curve" (share of the peak
/// twist). ASSUMPTION: for the study's mean user this centres the contact between the second
/// and third cells from the end (50 mm out), so that each used cell's strongest posture
/// presses it as hard as the forward lean presses the centre cells: what `qolo calibrate`
/// assumes when it maps each channel's strongest posture to the same pressure.
pub const CALIBRATION_CURVE_SHARE: f64 = 0.62;
/// How firmly a calibrating user presses both ends (share of [`HAND_FULL_N`]): as hard on the
/// end cells as its forward lean presses the centre cells.
pub const CALIBRATION_ENDS: f64 =
    CALIBRATION_LEAN * FULL_LEAN_PEAK_NCM2 * CELL_AREA_CM2 / HAND_FULL_N;
/// How long the user takes to follow a new calibration prompt [s]. ASSUMPTION: a reaction
/// to a cue plus moving the torso.
pub const PROMPT_REACTION_S: f64 = 0.4;

/// Centre of cell `i` along the band from its middle [mm], low index negative.
pub fn cell_centre_mm(i: usize) -> f64 {
    (i as f64 - (CHANNELS as f64 - 1.0) / 2.0) * CELL_WIDTH_MM
}

/// How the user's torso touches the band.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Contact {
    /// The user has left: nothing touches the band.
    Away,
    /// On the device, seated or standing: the strap's preload plus what the user does.
    #[default]
    Resting,
    /// Rising: the forward lean that engages the rising circuit presses the band.
    Rising,
    /// Sitting down: the lean-back lifts the torso off; the hands may still press.
    LeaningBack,
}

/// What acts on the band this instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Load {
    /// How the torso touches the band.
    pub contact: Contact,
    /// Lean forward 0..1 (`Gesture::forward`).
    pub lean: f64,
    /// Axial twist of the torso [rad], positive toward the high-index cells.
    pub twist_rad: f64,
    /// Hands pressing both ends 0..1 (`Gesture::ends`).
    pub ends: f64,
    /// Forward acceleration of the base the torso feels [m/s^2].
    pub accel_mps2: f64,
}

impl Load {
    /// The load of a gesture, the rotation scaled by the user's peak twist.
    pub fn from_gesture(
        contact: Contact,
        g: &Gesture,
        peak_twist_rad: f64,
        accel_mps2: f64,
    ) -> Load {
        Load {
            contact,
            lean: g.forward,
            twist_rad: g.rotate.clamp(-1.0, 1.0) * peak_twist_rad,
            ends: g.ends,
            accel_mps2,
        }
    }
}

/// What the band gives in one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reading {
    /// Pressure on each cell [N/cm^2], bar order.
    pub pressure_ncm2: [f64; CHANNELS],
    /// Each cell's divider voltage, noise included [mV].
    pub channel_mv: [f64; CHANNELS],
    /// Force of the torso on the cells (preload, lean, inertia) [N].
    pub torso_n: f64,
    /// Force of the hands on the cells [N].
    pub hands_n: f64,
}

/// The gesture a calibrating user holds when `qolo calibrate` asks for `posture` (None: no
/// prompt, the script goes on).
pub fn calibration_gesture(posture: CalibrationPosture) -> Option<Gesture> {
    let lean = |rotate: f64| Gesture {
        forward: CALIBRATION_LEAN,
        rotate,
        ends: 0.0,
    };
    match posture {
        CalibrationPosture::None => None,
        CalibrationPosture::Relaxed => Some(Gesture::default()),
        CalibrationPosture::Forward => Some(lean(0.0)),
        CalibrationPosture::Left => Some(lean(-CALIBRATION_CURVE_SHARE)),
        CalibrationPosture::Right => Some(lean(CALIBRATION_CURVE_SHARE)),
        CalibrationPosture::BothEnds => Some(Gesture {
            ends: CALIBRATION_ENDS,
            ..Gesture::default()
        }),
    }
}

/// The user following `qolo calibrate`'s prompts: takes each prompted posture after its
/// reaction time and holds it until the next prompt.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PromptFollower {
    asked: Option<CalibrationPosture>,
    held: Option<CalibrationPosture>,
    since_s: f64,
}

impl PromptFollower {
    /// The posture asked for now (None: no prompt).
    pub fn ask(&mut self, posture: Option<CalibrationPosture>) {
        let posture = posture.filter(|p| *p != CalibrationPosture::None);
        if posture != self.asked {
            self.asked = posture;
            self.since_s = 0.0;
        }
    }

    /// Advances by `dt_s`; the gesture the user holds for a prompt, if it follows one.
    pub fn step(&mut self, dt_s: f64) -> Option<Gesture> {
        if dt_s.is_finite() && dt_s > 0.0 {
            self.since_s += dt_s;
        }
        if self.since_s >= PROMPT_REACTION_S {
            self.held = self.asked;
        }
        self.held.and_then(calibration_gesture)
    }
}

/// The band: its cells' dividers, and the acceleration the torso feels.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    offset_mv: [f64; CHANNELS],
    half_ncm2: [f64; CHANNELS],
    supply_mv: f64,
    noise_mv: f64,
    felt_accel_mps2: f64,
}

/// 0 for NaN and infinities: a broken input presses nothing.
fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() {
        x
    } else {
        0.0
    }
}

/// erf(x) (Abramowitz and Stegun 7.1.26, |error| < 1.5e-7).
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let y = 1.0 - poly * (-x * x).exp();
    if x < 0.0 {
        -y
    } else {
        y
    }
}

/// Share of a Gaussian patch centred at `centre_mm` that falls on cell `i`.
fn patch_share(i: usize, centre_mm: f64) -> f64 {
    let s = PATCH_SIGMA_MM * std::f64::consts::SQRT_2;
    let lo = cell_centre_mm(i) - CELL_WIDTH_MM / 2.0 - centre_mm;
    let hi = lo + CELL_WIDTH_MM;
    ((erf(hi / s) - erf(lo / s)) / 2.0).max(0.0)
}

impl Band {
    /// The band the config describes (`sim.band_*`).
    pub fn new(sim: &SimConfig) -> Band {
        let supply_mv = if sim.band_supply_mv.is_finite() && sim.band_supply_mv > 0.0 {
            sim.band_supply_mv
        } else {
            0.0
        };
        Band {
            offset_mv: sim
                .band_offset_mv
                .map(|o| finite_or_zero(o).clamp(0.0, supply_mv)),
            half_ncm2: sim
                .band_half_ncm2
                .map(|h| if h.is_finite() && h > 0.0 { h } else { 1.0 }),
            supply_mv,
            noise_mv: finite_or_zero(sim.band_noise_mv).abs(),
            felt_accel_mps2: 0.0,
        }
    }

    /// Pressure on each cell under `load` [N/cm^2], with the acceleration as given.
    pub fn pressures_ncm2(&self, load: &Load) -> [f64; CHANNELS] {
        self.split(load).0
    }

    /// Pressures, torso force and hands' force [N/cm^2, N, N].
    fn split(&self, load: &Load) -> ([f64; CHANNELS], f64, f64) {
        let mut p = [0.0; CHANNELS];
        let (preload, lean) = match load.contact {
            Contact::Away => return (p, 0.0, 0.0),
            Contact::Resting => (PRELOAD_NCM2, finite_or_zero(load.lean).clamp(0.0, 1.0)),
            Contact::Rising => (
                PRELOAD_NCM2,
                (finite_or_zero(load.lean) + RISE_LEAN).clamp(0.0, 1.0),
            ),
            Contact::LeaningBack => (0.0, 0.0),
        };
        let accel = finite_or_zero(load.accel_mps2).clamp(-INERTIA_MAX_MPS2, INERTIA_MAX_MPS2);
        let inertia = if load.contact == Contact::LeaningBack {
            0.0
        } else {
            FULL_LEAN_N * inertia_share_per_mps2() * -accel
        };
        let mut push_n = lean * FULL_LEAN_N + inertia;
        let band_area = CELL_AREA_CM2 * CHANNELS as f64;
        // Pulled back harder than it leans: the torso lifts off the preload first.
        let even = if push_n < 0.0 {
            let left = (preload + push_n / band_area).max(0.0);
            push_n = 0.0;
            left
        } else {
            preload
        };
        let twist = finite_or_zero(load.twist_rad)
            .clamp(-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2);
        let centre = TWIST_LEVER_MM * twist.sin();
        for (i, slot) in p.iter_mut().enumerate() {
            *slot = even + push_n * patch_share(i, centre) / CELL_AREA_CM2;
        }
        let torso_n = p.iter().sum::<f64>() * CELL_AREA_CM2;
        let hand_n = finite_or_zero(load.ends).clamp(0.0, 1.0) * HAND_FULL_N;
        for i in END_CELLS {
            if let Some(slot) = p.get_mut(i) {
                *slot += hand_n / CELL_AREA_CM2;
            }
        }
        (p, torso_n, hand_n * END_CELLS.len() as f64)
    }

    /// Cell `i`'s divider voltage at pressure `p_ncm2`, without noise [mV]: the offset for no
    /// (or a NaN) pressure, approaching the supply as the pressure grows.
    pub fn cell_mv(&self, i: usize, p_ncm2: f64) -> f64 {
        let (Some(off), Some(half)) = (self.offset_mv.get(i), self.half_ncm2.get(i)) else {
            return 0.0;
        };
        let span = self.supply_mv - off;
        if p_ncm2.is_nan() || p_ncm2 <= 0.0 {
            *off
        } else if p_ncm2.is_infinite() {
            self.supply_mv
        } else {
            off + span * p_ncm2 / (p_ncm2 + half)
        }
    }

    /// Small-signal sensitivity of cell `i` at pressure `p_ncm2` [mV per N/cm^2].
    pub fn sensitivity_mv_per_ncm2(&self, i: usize, p_ncm2: f64) -> f64 {
        let (Some(off), Some(half)) = (self.offset_mv.get(i), self.half_ncm2.get(i)) else {
            return 0.0;
        };
        let p = finite_or_zero(p_ncm2).max(0.0);
        (self.supply_mv - off) * half / ((p + half) * (p + half))
    }

    /// Secant sensitivity of cell `i` between two pressures [mV per N/cm^2] (the small-signal
    /// one when they coincide).
    pub fn secant_mv_per_ncm2(&self, i: usize, from_ncm2: f64, to_ncm2: f64) -> f64 {
        let dp = to_ncm2 - from_ncm2;
        if dp.is_finite() && dp.abs() > 1e-12 {
            (self.cell_mv(i, to_ncm2) - self.cell_mv(i, from_ncm2)) / dp
        } else {
            self.sensitivity_mv_per_ncm2(i, from_ncm2)
        }
    }

    /// Pressure on each cell of a user on the device standing (or seated) still and relaxed
    /// [N/cm^2].
    pub fn relaxed_ncm2(&self) -> [f64; CHANNELS] {
        self.pressures_ncm2(&Load::default())
    }

    /// Each cell's true relaxed voltage, without noise [mV]: what a calibration's zero should
    /// find.
    pub fn relaxed_mv(&self) -> [f64; CHANNELS] {
        let p = self.relaxed_ncm2();
        std::array::from_fn(|i| self.cell_mv(i, p.get(i).copied().unwrap_or(0.0)))
    }

    /// Each cell's small-signal sensitivity relaxed [mV per N/cm^2].
    pub fn relaxed_sensitivity_mv_per_ncm2(&self) -> [f64; CHANNELS] {
        let p = self.relaxed_ncm2();
        std::array::from_fn(|i| self.sensitivity_mv_per_ncm2(i, p.get(i).copied().unwrap_or(0.0)))
    }

    /// The voltages of pressures `p`, each with one draw of `noise` (-1..1) times the noise
    /// amplitude, kept within 0..supply [mV].
    pub fn voltages_mv(
        &self,
        p: &[f64; CHANNELS],
        noise: &mut impl FnMut() -> f64,
    ) -> [f64; CHANNELS] {
        std::array::from_fn(|i| {
            let n = finite_or_zero(noise()).clamp(-1.0, 1.0);
            let v = self.cell_mv(i, p.get(i).copied().unwrap_or(0.0)) + self.noise_mv * n;
            finite_or_zero(v).clamp(0.0, self.supply_mv)
        })
    }

    /// Advances by `dt_s` under `load`: the torso feels the base's acceleration through
    /// [`INERTIA_TAU_S`]; returns the pressures and what the ADC sees.
    pub fn step(&mut self, dt_s: f64, load: &Load, noise: &mut impl FnMut() -> f64) -> Reading {
        let a = finite_or_zero(load.accel_mps2).clamp(-INERTIA_MAX_MPS2, INERTIA_MAX_MPS2);
        let dt = finite_or_zero(dt_s).max(0.0);
        self.felt_accel_mps2 += (a - self.felt_accel_mps2) * dt / (INERTIA_TAU_S + dt);
        let felt = Load {
            accel_mps2: self.felt_accel_mps2,
            ..*load
        };
        let (pressure_ncm2, torso_n, hands_n) = self.split(&felt);
        Reading {
            pressure_ncm2,
            channel_mv: self.voltages_mv(&pressure_ncm2, noise),
            torso_n,
            hands_n,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use qolo_config::Config;

    fn band() -> Band {
        Band::new(&Config::default().sim)
    }

    fn load(lean: f64, rotate: f64, ends: f64, accel: f64) -> Load {
        Load::from_gesture(
            Contact::Resting,
            &Gesture {
                forward: lean,
                rotate,
                ends,
            },
            DEFAULT_PEAK_TWIST_RAD,
            accel,
        )
    }

    /// What the intent sees with the shipped calibration.
    fn calibrated(l: &Load) -> [f64; CHANNELS] {
        let b = band();
        let cal = Config::default().calibration;
        let p = b.pressures_ncm2(l);
        std::array::from_fn(|i| cal.pressure(i, b.cell_mv(i, p[i])))
    }

    fn cop(x: &[f64; CHANNELS]) -> f64 {
        let pos = Config::default().intent.positions;
        let s: f64 = x.iter().sum();
        x.iter().zip(pos).map(|(x, r)| x * r).sum::<f64>() / s
    }

    fn pressure_cop(p: &[f64; CHANNELS]) -> f64 {
        let s: f64 = p.iter().sum();
        (0..CHANNELS).map(|i| p[i] * cell_centre_mm(i)).sum::<f64>() / s
    }

    #[test]
    fn relaxed_is_the_light_preload_everywhere_and_reads_as_before() {
        let b = band();
        let p = b.relaxed_ncm2();
        assert!(p.iter().all(|p| (p - PRELOAD_NCM2).abs() < 1e-12), "{p:?}");
        let x = calibrated(&load(0.0, 0.0, 0.0, 0.0));
        for (i, x) in x.iter().enumerate().take(9).skip(1) {
            assert!((50.0..150.0).contains(x), "channel {i}: {x}");
        }
        assert_eq!((x[0], x[9]), (0.0, 0.0));
        let cal = Config::default().calibration;
        for (i, (mv, zero)) in b.relaxed_mv().iter().zip(cal.zero_mv).enumerate() {
            assert!(*mv > zero && *mv < zero + 100.0, "{i}");
        }
        assert!(b
            .relaxed_sensitivity_mv_per_ncm2()
            .iter()
            .all(|s| *s > 1000.0));
    }

    #[test]
    fn a_full_lean_puts_the_papers_range_on_the_centre_cells() {
        let b = band();
        let p = b.pressures_ncm2(&load(1.0, 0.0, 0.0, 0.0));
        assert!(
            (p[4] - PRELOAD_NCM2 - FULL_LEAN_PEAK_NCM2).abs() < 1e-3,
            "{p:?}"
        );
        assert!((p[4] - p[5]).abs() < 1e-6);
        assert!(p[3] < 0.4 * p[4] && p[1] < 0.01, "{p:?}");
        // The drive lean of the scenarios: as the script's old pattern, about 1560 centre.
        let x = calibrated(&load(0.8, 0.0, 0.0, 0.0));
        assert!(
            (1450.0..1650.0).contains(&x[4]) && (1450.0..1650.0).contains(&x[5]),
            "{x:?}"
        );
        assert!(x[3] < 700.0 && x[6] < 700.0 && x[1] < 150.0, "{x:?}");
        let full = calibrated(&load(1.0, 0.0, 0.0, 0.0));
        assert!(full[4] > x[4] && full[4] < 2000.0, "{full:?}");
    }

    #[test]
    fn twisting_moves_the_centre_of_pressure_monotonically_into_the_old_regions() {
        let b = band();
        let mut last = f64::NEG_INFINITY;
        for k in -20..=20 {
            let p = b.pressures_ncm2(&load(0.8, k as f64 / 20.0, 0.0, 0.0));
            let c = pressure_cop(&p);
            assert!(c > last, "rotate {}: {c} after {last}", k as f64 / 20.0);
            last = c;
        }
        // Full twist: spin region (|rho| > 1.5); half twist: curve (0.7..1.5).
        let spin = cop(&calibrated(&load(0.8, 1.0, 0.0, 0.0)));
        let curve = cop(&calibrated(&load(0.8, 0.5, 0.0, 0.0)));
        let spin_left = cop(&calibrated(&load(0.8, -1.0, 0.0, 0.0)));
        assert!(spin > 1.6 && spin_left < -1.6, "{spin} {spin_left}");
        assert!(curve > 0.8 && curve < 1.4, "{curve}");
    }

    #[test]
    fn pressing_the_ends_loads_channels_1_and_8_and_not_the_centre() {
        let b = band();
        let p = b.pressures_ncm2(&load(0.0, 0.0, 1.0, 0.0));
        let hand = HAND_FULL_N / CELL_AREA_CM2;
        assert!((p[1] - PRELOAD_NCM2 - hand).abs() < 1e-12);
        assert!((p[8] - PRELOAD_NCM2 - hand).abs() < 1e-12);
        assert!(p[4] < 0.01 && p[0] < 0.01);
        let x = calibrated(&load(0.0, 0.0, 1.0, 0.0));
        assert!(x[1] > 2500.0 && x[8] > 2500.0 && x[4] < 300.0, "{x:?}");
        // The calibrating user presses the end cells as hard as its lean presses the centre.
        let pe = b.pressures_ncm2(&load(0.0, 0.0, CALIBRATION_ENDS, 0.0));
        let pf = b.pressures_ncm2(&load(CALIBRATION_LEAN, 0.0, 0.0, 0.0));
        assert!((pe[1] - pf[4]).abs() < 2e-3, "{} {}", pe[1], pf[4]);
    }

    #[test]
    fn braking_presses_the_centre_and_accelerating_lifts_it() {
        let b = band();
        let still = b.pressures_ncm2(&load(0.0, 0.0, 0.0, 0.0));
        let braking = b.pressures_ncm2(&load(0.0, 0.0, 0.0, -1.0));
        let rise = braking[4] - still[4];
        // 0.1 of a full lean's force per m/s^2 on a patch whose centre cells take 42 % each.
        let expected = FULL_LEAN_N * inertia_share_per_mps2() * patch_share(4, 0.0) / CELL_AREA_CM2;
        assert!(
            (rise - expected).abs() < 1e-9 && (rise - 0.0158).abs() < 0.001,
            "{rise}"
        );
        let accelerating = b.pressures_ncm2(&load(0.0, 0.0, 0.0, 1.0));
        assert!(accelerating[4] < still[4] && accelerating[4] >= 0.0);
        let leaning = b.pressures_ncm2(&load(0.8, 0.0, 0.0, 0.0));
        let leaning_acc = b.pressures_ncm2(&load(0.8, 0.0, 0.0, 0.8));
        // accelerating at 0.8 m/s^2 takes 0.08 of a full lean off a 0.8 lean
        assert!(leaning_acc[4] < 0.95 * leaning[4] && leaning_acc[4] > 0.85 * leaning[4]);
        // A relaxed user under a quick stop presses like 0.15 of a full lean: below the
        // intent's release threshold.
        let x = calibrated(&load(0.0, 0.0, 0.0, -1.5));
        assert!(x[4] > 200.0 && x[4] < 550.0, "{x:?}");
    }

    #[test]
    fn the_torso_feels_the_acceleration_after_its_time_constant() {
        let mut b = band();
        let mut zero = || 0.0;
        let l = load(0.0, 0.0, 0.0, -1.0);
        let first = b.step(0.0025, &l, &mut zero);
        let mut r = first;
        for _ in 0..400 {
            r = b.step(0.0025, &l, &mut zero);
        }
        let settled = b.pressures_ncm2(&l);
        assert!(first.pressure_ncm2[4] < 0.2 * settled[4] + 0.8 * PRELOAD_NCM2);
        assert!((r.pressure_ncm2[4] - settled[4]).abs() < 1e-6);
        assert!(r.torso_n > 0.0 && r.hands_n == 0.0);
    }

    #[test]
    fn a_user_who_left_gives_the_offsets_only() {
        let mut b = band();
        let l = Load {
            contact: Contact::Away,
            ..load(1.0, 1.0, 1.0, -3.0)
        };
        let r = b.step(0.0025, &l, &mut || 0.0);
        assert_eq!(r.pressure_ncm2, [0.0; CHANNELS]);
        assert_eq!(r.channel_mv, Config::default().sim.band_offset_mv);
        assert_eq!((r.torso_n, r.hands_n), (0.0, 0.0));
        let back = Load {
            contact: Contact::LeaningBack,
            ..load(0.0, 0.0, 0.0, 0.0)
        };
        assert_eq!(b.pressures_ncm2(&back), [0.0; CHANNELS]);
    }

    #[test]
    fn the_calibration_postures_press_each_used_cell_equally_in_its_strongest() {
        let b = band();
        let relaxed = b.relaxed_ncm2();
        let postures = [
            CalibrationPosture::Forward,
            CalibrationPosture::Left,
            CalibrationPosture::Right,
            CalibrationPosture::BothEnds,
        ];
        let strongest: Vec<f64> = (1..9)
            .map(|i| {
                postures
                    .iter()
                    .filter_map(|p| calibration_gesture(*p))
                    .map(|g| {
                        let l =
                            Load::from_gesture(Contact::Resting, &g, DEFAULT_PEAK_TWIST_RAD, 0.0);
                        b.pressures_ncm2(&l)[i] - relaxed[i]
                    })
                    .fold(0.0, f64::max)
            })
            .collect();
        let (lo, hi) = strongest
            .iter()
            .fold((f64::MAX, 0.0f64), |(l, h), x| (l.min(*x), h.max(*x)));
        assert!(hi / lo < 1.01, "{strongest:?}");
        assert!(calibration_gesture(CalibrationPosture::None).is_none());
    }

    #[test]
    fn a_prompt_is_followed_after_the_reaction_time() {
        let mut f = PromptFollower::default();
        assert_eq!(f.step(0.1), None);
        f.ask(Some(CalibrationPosture::Forward));
        assert_eq!(f.step(0.2), None);
        let g = f.step(0.25).unwrap();
        assert_eq!(g.forward, CALIBRATION_LEAN);
        f.ask(Some(CalibrationPosture::Left));
        assert_eq!(f.step(0.1).unwrap().rotate, 0.0, "still forward");
        assert!(f.step(0.4).unwrap().rotate < 0.0);
        f.ask(Some(CalibrationPosture::None));
        f.step(0.5);
        assert_eq!(f.step(0.0), None);
    }

    #[test]
    fn no_pressure_reaches_the_rail() {
        let b = band();
        let rail = Config::default().sensors.rail_above_mv;
        for i in 0..CHANNELS {
            assert!(b.cell_mv(i, 1e9) < rail - 10.0);
        }
        let v = b.voltages_mv(&[f64::INFINITY; CHANNELS], &mut || 1.0);
        assert!(v.iter().all(|v| *v < rail), "{v:?}");
    }

    proptest! {
        #[test]
        fn any_input_gives_finite_voltages_below_the_rail(
            lean in prop::num::f64::ANY,
            twist in prop::num::f64::ANY,
            ends in prop::num::f64::ANY,
            accel in prop::num::f64::ANY,
            dt in prop::num::f64::ANY,
            n in prop::num::f64::ANY,
            contact in 0u8..4,
        ) {
            let mut b = band();
            let contact = [Contact::Away, Contact::Resting, Contact::Rising, Contact::LeaningBack]
                [contact as usize];
            let l = Load { contact, lean, twist_rad: twist, ends, accel_mps2: accel };
            let rail = Config::default().sensors.rail_above_mv;
            for _ in 0..3 {
                let r = b.step(dt, &l, &mut || n);
                for v in r.channel_mv {
                    prop_assert!(v.is_finite() && (0.0..rail).contains(&v), "{v}");
                }
                for p in r.pressure_ncm2 {
                    prop_assert!(p.is_finite() && p >= 0.0);
                }
                prop_assert!(r.torso_n.is_finite() && r.hands_n.is_finite());
            }
        }
    }
}
