//! The default profile: the original's regions, plus what it lacked — hysteresis on the
//! activation threshold, speed ramping from zero at the threshold, a first-order low-pass with a
//! configurable cut-off, and finite-only maths.

use crate::{cop_and_drive, used, Mapped};
use qolo_config::{IntentConfig, CHANNELS};
use qolo_msg::{Region, INTENT_AMBIGUOUS};
use std::f64::consts::PI;

/// Filter and hysteresis state of the smooth profile.
#[derive(Debug, Clone)]
pub struct Smooth {
    cfg: IntentConfig,
    positions: [f64; 8],
    active: bool,
    v_mps: f64,
    omega_radps: f64,
    last_ns: Option<u64>,
    /// The supervisor's acceleration limit the base follows our output with [m/s^2] (0: no
    /// base, nothing taken out).
    ramp_mps2: f64,
    /// Where the base is by now, following our output through the ramp [m/s].
    base_mps: f64,
    /// How hard the base slows down now [m/s^2], and as the torso feels it (a short lag).
    braking_mps2: f64,
    felt_braking_mps2: f64,
}

/// The torso feels a change of the base's acceleration within tens of ms: the braking
/// pressure is taken out that much longer [s].
const FELT_TAU_S: f64 = 0.05;

impl Smooth {
    /// A mapper at rest; the base follows its output through `ramp_mps2` (0: no base).
    pub fn new(cfg: IntentConfig, ramp_mps2: f64) -> Smooth {
        let positions = used(&cfg.positions);
        Smooth {
            cfg,
            positions,
            active: false,
            v_mps: 0.0,
            omega_radps: 0.0,
            last_ns: None,
            ramp_mps2: if ramp_mps2.is_finite() {
                ramp_mps2.max(0.0)
            } else {
                0.0
            },
            base_mps: 0.0,
            braking_mps2: 0.0,
            felt_braking_mps2: 0.0,
        }
    }

    /// Forgets filter state (after invalid input the output restarts from zero). The base
    /// is still where it was: it slows down at the ramp, and its braking still presses.
    pub fn reset(&mut self) {
        self.active = false;
        self.v_mps = 0.0;
        self.omega_radps = 0.0;
        self.last_ns = None;
    }

    /// Calibrated pressure that braking presses into each cell now.
    fn braking_pressure(&self) -> f64 {
        let p = self.cfg.brake_pressure_per_mps2 * self.braking_mps2.max(self.felt_braking_mps2);
        if p.is_finite() {
            p.max(0.0)
        } else {
            0.0
        }
    }

    /// Follows the base through the ramp for `dt_s` towards our output.
    fn follow_base(&mut self, dt_s: f64) {
        if self.ramp_mps2 <= 0.0 || dt_s <= 0.0 {
            return;
        }
        let before = self.base_mps;
        let step = self.ramp_mps2 * dt_s;
        self.base_mps += (self.v_mps - self.base_mps).clamp(-step, step);
        // Slowing down forward (or speeding up backward): the upper body is pushed into the
        // band. The other way it is pulled off it, which takes nothing away.
        let a = (self.base_mps - before) / dt_s;
        self.braking_mps2 = (-a).max(0.0);
        self.felt_braking_mps2 +=
            (self.braking_mps2 - self.felt_braking_mps2) * dt_s / (FELT_TAU_S + dt_s);
    }

    /// The unfiltered target for one sample; updates the hysteresis state.
    fn target(&mut self, x: &[f64; 8]) -> (f64, f64, f64, f64, Region, u8) {
        let c = &self.cfg;
        let [a, b, cc, d, e, f, g, h] = *x;
        let (rho, p) = cop_and_drive(x, &self.positions);
        self.active = if self.active {
            p >= c.threshold_off
        } else {
            p >= c.threshold_on
        };
        if !self.active {
            return (0.0, 0.0, rho, p, Region::Neutral, 0);
        }
        // While active the gesture holds down to threshold_off: no chatter at the threshold.
        let t = c.threshold_off;
        let [pl2, pl1, pr1, pr2] = c.bounds;
        let m = ((p - c.threshold_on) / (c.pressure_full - c.threshold_on)).clamp(0.0, 1.0);
        let back = a >= t && h >= t && d < c.backward_release && e < c.backward_release;
        let centre = d >= t || e >= t;
        if a >= t && h >= t && centre {
            // Both ends and the centre at once: forward and backward together. Zero.
            return (0.0, 0.0, rho, p, Region::Neutral, INTENT_AMBIGUOUS);
        }
        let blend = |s: f64| {
            let s = s.clamp(0.0, 1.0);
            ((1.0 + (PI * s).cos()) / 2.0, (1.0 - (PI * s).cos()) / 2.0)
        };
        let (v, w, region) = if pl1 <= rho && rho <= pr1 && d >= t && e >= t {
            (m * c.v_max_mps, 0.0, Region::Forward)
        } else if pl2 <= rho && rho <= pl1 && h <= t && (cc >= t || b >= t) {
            let (fw, tw) = blend((pl1 - rho) / (pl1 - pl2));
            (
                m * c.v_max_mps * fw,
                -m * c.omega_max_radps * tw,
                Region::CurveLeft,
            )
        } else if pr1 <= rho && rho <= pr2 && a <= t && (f >= t || g >= t) {
            let (fw, tw) = blend((rho - pr1) / (pr2 - pr1));
            (
                m * c.v_max_mps * fw,
                m * c.omega_max_radps * tw,
                Region::CurveRight,
            )
        } else if rho <= pl2 && h <= t && (a >= t || b >= t) {
            (0.0, -m * c.omega_max_radps, Region::SpinLeft)
        } else if rho >= pr2 && a <= t && (g >= t || h >= t) {
            (0.0, m * c.omega_max_radps, Region::SpinRight)
        } else if back {
            (-m * c.v_back_mps, 0.0, Region::Backward)
        } else {
            (0.0, 0.0, Region::Neutral)
        };
        (v, w, rho, p, region, 0)
    }

    /// Maps one sample of ten calibrated channels at time `now_ns`. Inputs must be finite
    /// (the [`crate::Mapper`] checks).
    pub fn step(&mut self, pressure: &[f64; CHANNELS], now_ns: u64) -> Mapped {
        let braking = self.braking_pressure();
        let x = used(pressure).map(|x| (x - braking).max(0.0));
        let (v, w, cop, drive, region, flags) = self.target(&x);
        let dt_s = match self.last_ns {
            Some(last) => (now_ns.saturating_sub(last) as f64 * 1e-9).min(0.1),
            None => 0.0,
        };
        self.last_ns = Some(now_ns);
        if flags != 0 {
            // Ambiguity is not filtered: the output is zero at once.
            self.v_mps = 0.0;
            self.omega_radps = 0.0;
        } else {
            let alpha = 1.0 - (-2.0 * PI * self.cfg.cutoff_hz * dt_s).exp();
            self.v_mps += alpha * (v - self.v_mps);
            self.omega_radps += alpha * (w - self.omega_radps);
        }
        let c = &self.cfg;
        self.v_mps = self.v_mps.clamp(-c.v_back_mps, c.v_max_mps);
        self.omega_radps = self
            .omega_radps
            .clamp(-c.omega_max_radps, c.omega_max_radps);
        self.follow_base(dt_s);
        Mapped {
            v_mps: self.v_mps,
            omega_radps: self.omega_radps,
            cop,
            drive_pressure: drive,
            region,
            flags,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DT: u64 = 2_500_000;

    fn centre(p: f64) -> [f64; CHANNELS] {
        let mut x = [0.0; CHANNELS];
        x[4] = p;
        x[5] = p;
        x
    }

    /// Runs `n` steps of the same input and returns the last output.
    fn settle(s: &mut Smooth, x: &[f64; CHANNELS], n: u64, t0: u64) -> Mapped {
        let mut out = Mapped::zero(0);
        for k in 0..n {
            out = s.step(x, t0 + k * DT);
        }
        out
    }

    /// A closed loop: the base follows the intent through a 0.8 m/s^2 ramp; the user leans
    /// (centre cells at 2000) for 3 s, then relaxes (70), and the upper body presses
    /// `plant_per_mps2` calibrated units into the centre cells per m/s^2 the base slows
    /// down. Returns the intent's speeds after the release.
    fn release(brake_pressure_per_mps2: f64, plant_per_mps2: f64) -> Vec<f64> {
        let cfg = IntentConfig {
            brake_pressure_per_mps2,
            ..IntentConfig::default()
        };
        let ramp = 0.8;
        let mut s = Smooth::new(cfg, ramp);
        let (mut base, mut braking) = (0.0f64, 0.0f64);
        let mut after = Vec::new();
        for k in 0..2400u64 {
            let lean = if k < 1200 { 2000.0 } else { 70.0 };
            let out = s.step(&centre(lean + plant_per_mps2 * braking), k * DT);
            let before = base;
            base += (out.v_mps - base).clamp(-ramp * 0.0025, ramp * 0.0025);
            braking = ((before - base) / 0.0025).max(0.0);
            if k >= 1200 {
                after.push(out.v_mps);
            }
        }
        after
    }

    #[test]
    fn braking_pressure_does_not_drive_the_base_on() {
        // a user whose upper body presses 1500 per m/s^2 (a drive lean of about 7 deg):
        // relaxed at 0.8 m/s^2 the band reads 70 + 1200, far above threshold_on
        let v = release(1500.0, 1500.0);
        let rises = v.windows(2).filter(|w| w[1] > w[0] + 1e-12).count();
        assert_eq!(rises, 0, "the speed rose again after the release");
        assert!(v.last().is_some_and(|v| *v < 1e-3), "{:?}", v.last());
        // Without taking it out the same braking pressure re-activates the gesture.
        let v = release(0.0, 1500.0);
        let rises = v.windows(2).filter(|w| w[1] > w[0] + 1e-6).count();
        assert!(
            rises > 0,
            "the braking pressure never re-activated: the test shows nothing"
        );
    }

    #[test]
    fn on_a_bench_nothing_is_taken_out() {
        // no base follows (ramp 0): the same pressure gives the same speed as without
        let cfg = IntentConfig::default();
        let a = settle(&mut Smooth::new(cfg.clone(), 0.0), &centre(1500.0), 400, 0);
        let b = settle(
            &mut Smooth::new(
                IntentConfig {
                    brake_pressure_per_mps2: 0.0,
                    ..cfg
                },
                0.0,
            ),
            &centre(1500.0),
            400,
            0,
        );
        assert_eq!(a, b);
    }

    #[test]
    fn speed_ramps_from_zero_at_the_threshold() {
        let cfg = IntentConfig::default();
        let mut s = Smooth::new(cfg.clone(), 0.0);
        let out = settle(&mut s, &centre(cfg.threshold_on), 2000, 0);
        assert_eq!(out.region, Region::Forward);
        assert!(out.v_mps.abs() < 1e-9, "{out:?}");
        let mut s = Smooth::new(cfg.clone(), 0.0);
        let out = settle(&mut s, &centre(cfg.pressure_full), 2000, 0);
        assert!((out.v_mps - cfg.v_max_mps).abs() < 1e-6, "{out:?}");
    }

    #[test]
    fn hysteresis_holds_the_gesture_between_the_thresholds() {
        let cfg = IntentConfig::default();
        let mut s = Smooth::new(cfg.clone(), 0.0);
        let between = (cfg.threshold_on + cfg.threshold_off) / 2.0;
        assert_eq!(
            settle(&mut s, &centre(between), 10, 0).region,
            Region::Neutral
        );
        settle(&mut s, &centre(1500.0), 10, 1_000_000_000);
        assert_eq!(
            settle(&mut s, &centre(between), 10, 2_000_000_000).region,
            Region::Forward
        );
        assert_eq!(
            settle(&mut s, &centre(cfg.threshold_off - 1.0), 1, 3_000_000_000).region,
            Region::Neutral
        );
    }

    #[test]
    fn low_pass_reaches_63_percent_after_one_time_constant() {
        let cfg = IntentConfig::default();
        let mut s = Smooth::new(cfg.clone(), 0.0);
        let tau_s = 1.0 / (2.0 * PI * cfg.cutoff_hz);
        let n = (tau_s / 2.5e-3).round() as u64 + 1;
        let out = settle(&mut s, &centre(cfg.pressure_full), n, 0);
        let frac = out.v_mps / cfg.v_max_mps;
        assert!((frac - 0.632).abs() < 0.03, "{frac}");
    }

    #[test]
    fn forward_and_backward_at_once_is_ambiguous_and_zero() {
        let mut s = Smooth::new(IntentConfig::default(), 0.0);
        settle(&mut s, &centre(2000.0), 200, 0);
        let mut x = centre(2000.0);
        x[1] = 2000.0;
        x[8] = 2000.0;
        let out = s.step(&x, 1_000_000_000);
        assert_eq!(out.flags, INTENT_AMBIGUOUS);
        assert_eq!((out.v_mps, out.omega_radps), (0.0, 0.0));
    }

    #[test]
    fn both_ends_alone_drive_backward() {
        let cfg = IntentConfig::default();
        let mut s = Smooth::new(cfg.clone(), 0.0);
        let mut x = [0.0; CHANNELS];
        x[1] = cfg.pressure_full;
        x[8] = cfg.pressure_full;
        let out = settle(&mut s, &x, 2000, 0);
        assert_eq!(out.region, Region::Backward);
        assert!((out.v_mps + cfg.v_back_mps).abs() < 1e-6);
    }

    #[test]
    fn turning_follows_the_sign_of_the_centre_of_pressure() {
        let cfg = IntentConfig::default();
        let mut left = [0.0; CHANNELS];
        left[1] = 2000.0;
        let mut right = [0.0; CHANNELS];
        right[8] = 2000.0;
        let l = settle(&mut Smooth::new(cfg.clone(), 0.0), &left, 400, 0);
        let r = settle(&mut Smooth::new(cfg.clone(), 0.0), &right, 400, 0);
        assert_eq!((l.region, r.region), (Region::SpinLeft, Region::SpinRight));
        assert!(l.omega_radps < 0.0 && r.omega_radps > 0.0);
    }

    proptest! {
        #[test]
        fn output_stays_within_limits_and_finite(
            seq in proptest::collection::vec(proptest::array::uniform10(0.0f64..1e6), 1..60),
            gaps in proptest::collection::vec(0u64..200_000_000, 60),
        ) {
            let cfg = IntentConfig::default();
            let mut s = Smooth::new(cfg.clone(), 0.0);
            let mut t = 0;
            for (x, gap) in seq.iter().zip(gaps.iter()) {
                t += gap;
                let out = s.step(x, t);
                prop_assert!(out.v_mps.is_finite() && out.omega_radps.is_finite());
                prop_assert!(out.v_mps <= cfg.v_max_mps && out.v_mps >= -cfg.v_back_mps);
                prop_assert!(out.omega_radps.abs() <= cfg.omega_max_radps);
            }
        }
    }
}
