//! The seed paper's study figures (Paez-Granados et al., IEEE/ASME TMECH 2022, section IV;
//! summarised in shared/reference/qolo-mechanics.md section 4): one place for each, read by
//! the user population, the scenario summary and the sweep.

/// A mean and a standard deviation, as the paper reports them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub sd: f64,
}

impl Spread {
    /// `x` lies within `k` standard deviations of the mean.
    pub fn within(&self, x: f64, k: f64) -> bool {
        x.is_finite() && (x - self.mean).abs() <= k * self.sd
    }

    /// How many standard deviations `x` lies from the mean.
    pub fn z(&self, x: f64) -> f64 {
        if self.sd > 0.0 {
            (x - self.mean) / self.sd
        } else {
            0.0
        }
    }
}

/// Sit-to-stand duration with the device [s].
pub const RISE_S: Spread = Spread {
    mean: 7.13,
    sd: 2.7,
};
/// Stand-to-sit duration with the device [s].
pub const SIT_S: Spread = Spread { mean: 6.7, sd: 1.9 };
/// Forward trunk lean at which rising starts (gamma) [deg].
pub const GAMMA_DEG: Spread = Spread {
    mean: 12.3,
    sd: 6.5,
};
/// Backward trunk lean at which sitting starts (beta) [deg]; the study's range was -6.0 to
/// -21.7.
pub const BETA_DEG: Spread = Spread {
    mean: -13.7,
    sd: 6.1,
};
/// Body mass of the study's users [kg] (10 men).
pub const MASS_KG: Spread = Spread {
    mean: 67.6,
    sd: 8.1,
};
/// Height of the study's users [m].
pub const HEIGHT_M: Spread = Spread {
    mean: 1.703,
    sd: 0.089,
};
/// Peak shoulder-to-hip yaw while navigating [deg] (0.34 +/- 0.24 rad).
pub const TWIST_DEG: Spread = Spread {
    mean: 19.0,
    sd: 13.0,
};
/// Users the 2-spring set serves [kg] (paper section I).
pub const TWO_SPRINGS_KG: (f64, f64) = (55.0, 72.0);
/// Users the 3-spring set serves [kg].
pub const THREE_SPRINGS_KG: (f64, f64) = (73.0, 88.0);
/// A transition within this many standard deviations of the study's mean is inside the
/// paper's range (about 95 % of its users).
pub const RANGE_SD: f64 = 2.0;
