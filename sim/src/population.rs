//! Simulated users drawn after the seed paper's study (10 men, 170.3 +/- 8.9 cm,
//! 67.6 +/- 8.1 kg; section IV, figures in [`crate::study`]), with a tiny deterministic RNG so
//! a seed always gives the same user.

use crate::body::Body;
use crate::exo::ExoConfig;
use crate::study::{self, Spread};

/// Users up to this mass get the two-unit spring set, heavier ones three (paper section I:
/// 2 units for 55-72 kg, 3 for 73-88 kg).
pub const TWO_SPRINGS_MAX_KG: f64 = 72.0;

/// **ASSUMPTION**: time from the scenario's cue to the first move, 0.6 +/- 0.15 s (a simple
/// decision and reaction; the paper does not measure it).
pub const REACTION_S: Spread = Spread {
    mean: 0.6,
    sd: 0.15,
};

/// **ASSUMPTION**: correlation of mass and height among adult men (about 0.5 in large
/// surveys; the paper reports none). Independent draws would give 52 kg at 1.88 m as often as
/// 52 kg at 1.52 m.
pub const MASS_HEIGHT_CORRELATION: f64 = 0.5;

/// Draws are truncated at this many standard deviations.
const TRUNCATE_SD: f64 = 2.0;
/// **ASSUMPTION**: no transition is planned shorter than 3 s (physical bound on the draw).
const MIN_TRANSITION_S: f64 = 3.0;
/// **ASSUMPTION**: a forward lean of at least 2 deg is needed to engage P1 at all.
const MIN_GAMMA_DEG: f64 = 2.0;
/// The study's range of beta [deg] (Fig. 11h).
const BETA_RANGE_DEG: (f64, f64) = (-21.7, -6.0);

/// One user's body and habits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UserTraits {
    /// Body mass [kg].
    pub mass_kg: f64,
    /// Height [m].
    pub height_m: f64,
    /// Forward trunk lean at which the user starts rising, gamma [deg]; the device's P1
    /// turnbuckle is set to it.
    pub gamma_deg: f64,
    /// Backward trunk lean at which the user starts sitting, beta [deg], negative; the P2
    /// turnbuckle is set to it.
    pub beta_deg: f64,
    /// Planned sit-to-stand time, sitting switch opening to standing switch closing [s].
    pub rise_s: f64,
    /// Planned stand-to-sit time, standing switch opening to sitting switch closing [s].
    pub sit_s: f64,
    /// Time from a cue to the first move [s].
    pub reaction_s: f64,
    /// Peak torso twist for turns [deg].
    pub twist_deg: f64,
    /// Gas spring units fitted: 2 or 3.
    pub springs: u8,
}

impl UserTraits {
    /// The study's mean user.
    pub fn mean() -> Self {
        Self {
            mass_kg: study::MASS_KG.mean,
            height_m: study::HEIGHT_M.mean,
            gamma_deg: study::GAMMA_DEG.mean,
            beta_deg: study::BETA_DEG.mean,
            rise_s: study::RISE_S.mean,
            sit_s: study::SIT_S.mean,
            reaction_s: REACTION_S.mean,
            twist_deg: study::TWIST_DEG.mean,
            springs: springs_for(study::MASS_KG.mean),
        }
    }

    /// The mean user's habits on another body, with the spring set fitted to its mass.
    pub fn with_body(mass_kg: f64, height_m: f64) -> Self {
        let body = Body::new(mass_kg, height_m);
        Self {
            mass_kg: body.mass_kg(),
            height_m: body.height_m(),
            springs: springs_for(body.mass_kg()),
            ..Self::mean()
        }
    }

    /// A user drawn from the study's spreads, each a normal truncated at +/- 2 sd and at the
    /// physical bounds, mass and height correlated; the same seed gives the same user.
    pub fn draw(seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let z_mass = rng.truncated_z(TRUNCATE_SD);
        let rho = MASS_HEIGHT_CORRELATION;
        let z_height = {
            let mut z = rho * z_mass;
            for _ in 0..64 {
                z = rho * z_mass + (1.0 - rho * rho).sqrt() * rng.normal();
                if z.abs() <= TRUNCATE_SD {
                    break;
                }
            }
            z.clamp(-TRUNCATE_SD, TRUNCATE_SD)
        };
        let mass_kg = study::MASS_KG.mean + study::MASS_KG.sd * z_mass;
        let height_m = study::HEIGHT_M.mean + study::HEIGHT_M.sd * z_height;
        let gamma_deg = rng.truncated(study::GAMMA_DEG, MIN_GAMMA_DEG, f64::INFINITY);
        let beta_deg = rng.truncated(study::BETA_DEG, BETA_RANGE_DEG.0, BETA_RANGE_DEG.1);
        let rise_s = rng.truncated(study::RISE_S, MIN_TRANSITION_S, f64::INFINITY);
        let sit_s = rng.truncated(study::SIT_S, MIN_TRANSITION_S, f64::INFINITY);
        let reaction_s = rng.truncated(REACTION_S, 0.2, f64::INFINITY);
        let twist_deg = rng.truncated(study::TWIST_DEG, 0.0, f64::INFINITY);
        Self {
            mass_kg,
            height_m,
            gamma_deg,
            beta_deg,
            rise_s,
            sit_s,
            reaction_s,
            twist_deg,
            springs: springs_for(mass_kg),
        }
    }

    /// The mean user for seed 0, else the user drawn from `seed`.
    pub fn from_seed(seed: u64) -> Self {
        if seed == 0 {
            Self::mean()
        } else {
            Self::draw(seed)
        }
    }

    /// The user's body.
    pub fn body(&self) -> Body {
        Body::new(self.mass_kg, self.height_m)
    }

    /// The device as fitted to this user: spring set and turnbuckles at the user's leans.
    pub fn exo_config(&self) -> ExoConfig {
        ExoConfig::new(
            self.springs,
            self.gamma_deg.to_radians(),
            self.beta_deg.to_radians(),
        )
    }
}

/// The spring set fitted to a user of `mass_kg`.
pub fn springs_for(mass_kg: f64) -> u8 {
    if mass_kg <= TWO_SPRINGS_MAX_KG {
        2
    } else {
        3
    }
}

/// SplitMix64 (Steele, Lea, Flood 2014): tiny, fast, and every seed, 0 included, starts a
/// good stream.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// A stream for `seed`.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1), never 0 or 1.
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A standard normal truncated at +/- `k`.
    fn truncated_z(&mut self, k: f64) -> f64 {
        for _ in 0..64 {
            let z = self.normal();
            if z.abs() <= k {
                return z;
            }
        }
        0.0
    }

    /// `s.mean + s.sd z`, z truncated at +/- 2, and the value within `lo..=hi` (by drawing
    /// again; after 64 misses the mean held to the bounds).
    pub fn truncated(&mut self, s: Spread, lo: f64, hi: f64) -> f64 {
        for _ in 0..64 {
            let v = s.mean + s.sd * self.truncated_z(TRUNCATE_SD);
            if (lo..=hi).contains(&v) {
                return v;
            }
        }
        s.mean.clamp(lo, hi.max(lo))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_zero_is_the_mean_user() {
        let m = UserTraits::from_seed(0);
        assert_eq!(m, UserTraits::mean());
        assert_eq!(m.springs, 2);
        assert_eq!(m.mass_kg, 67.6);
        assert_eq!(m.rise_s, 7.13);
    }

    #[test]
    fn draws_are_deterministic_bounded_and_spread() {
        assert_eq!(UserTraits::draw(7), UserTraits::draw(7));
        assert_ne!(UserTraits::draw(7), UserTraits::draw(8));
        let users: Vec<UserTraits> = (1..=500).map(UserTraits::from_seed).collect();
        for u in &users {
            assert!((study::MASS_KG.mean - 2.0 * study::MASS_KG.sd
                ..=study::MASS_KG.mean + 2.0 * study::MASS_KG.sd)
                .contains(&u.mass_kg));
            assert!(u.rise_s >= 3.0 && u.sit_s >= 3.0);
            assert!((-21.7..=-6.0).contains(&u.beta_deg));
            assert!(u.gamma_deg >= 2.0 && u.twist_deg >= 0.0);
            assert_eq!(u.springs, if u.mass_kg <= 72.0 { 2 } else { 3 });
        }
        let mean = |f: fn(&UserTraits) -> f64| users.iter().map(f).sum::<f64>() / 500.0;
        assert!((mean(|u| u.mass_kg) - 67.6).abs() < 1.0);
        assert!((mean(|u| u.height_m) - 1.703).abs() < 0.015);
        assert!((mean(|u| u.gamma_deg) - 12.3).abs() < 1.0);
        // Mass and height go together.
        let (mm, mh) = (mean(|u| u.mass_kg), mean(|u| u.height_m));
        let cov = users
            .iter()
            .map(|u| (u.mass_kg - mm) * (u.height_m - mh))
            .sum::<f64>();
        assert!(cov > 0.0);
    }

    #[test]
    fn uniform_stays_open() {
        let mut r = Rng::new(0);
        for _ in 0..10_000 {
            let u = r.uniform();
            assert!(u > 0.0 && u < 1.0);
        }
    }
}
