//! Who the device serves: a seated user tries to stand up and then to sit down again, by mass,
//! height and spring set, or over a drawn population. Pure, stepped at the plant's 2.5 ms.

use crate::exo::Exo;
use crate::population::UserTraits;
use crate::transition::{Goal, Mover, Outcome};

/// Integration step [s] (the control loop's 400 Hz).
pub const DT_S: f64 = 0.0025;
/// Simulated time allowed per transition [s]; the mover gives up well before.
const MAX_TRANSITION_S: f64 = 120.0;

/// The result of one sit-stand-sit attempt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Attempt {
    /// The user stood up.
    pub stood: bool,
    /// Sitting switch opening to standing switch closing [s].
    pub rise_s: Option<f64>,
    /// Hip-shoulder lean when the knee started rising [deg].
    pub rise_lean_deg: Option<f64>,
    /// The user sat down again (tried only after standing).
    pub sat: bool,
    /// Standing switch opening to sitting switch closing [s].
    pub sit_s: Option<f64>,
    /// Hip-shoulder lean when the knee started sitting [deg].
    pub sit_lean_deg: Option<f64>,
    /// Why the first failed transition failed.
    pub why: Option<&'static str>,
}

impl Attempt {
    /// Stood up and sat down again.
    pub fn works(&self) -> bool {
        self.stood && self.sat
    }
}

/// One transition of `traits` on `exo`: the outcome, its switch-to-switch time and start
/// lean [deg].
pub fn transition(
    exo: &mut Exo,
    goal: Goal,
    traits: &UserTraits,
) -> (Outcome, Option<f64>, Option<f64>) {
    let mut m = Mover::new(goal, traits);
    let mut t = 0.0;
    let mut outcome = Outcome::Failed("the simulation ran out of time");
    while t < MAX_TRANSITION_S {
        let act = m.step(DT_S, exo);
        exo.step(DT_S, &act.exo_input());
        if act.outcome != Outcome::Running {
            outcome = act.outcome;
            break;
        }
        t += DT_S;
    }
    (
        outcome,
        m.switch_to_switch_s(),
        m.start_lean_rad().map(f64::to_degrees),
    )
}

/// Seated, `traits` stands up, then sits down again.
pub fn attempt_user(traits: &UserTraits) -> Attempt {
    let mut exo = Exo::seated(traits.body(), traits.exo_config());
    let (up, rise_s, rise_lean_deg) = transition(&mut exo, Goal::Stand, traits);
    let stood = up == Outcome::Done;
    let mut a = Attempt {
        stood,
        rise_s: if stood { rise_s } else { None },
        rise_lean_deg,
        sat: false,
        sit_s: None,
        sit_lean_deg: None,
        why: match up {
            Outcome::Failed(why) => Some(why),
            _ => None,
        },
    };
    if stood {
        let (down, sit_s, sit_lean_deg) = transition(&mut exo, Goal::Sit, traits);
        a.sat = down == Outcome::Done;
        a.sit_s = if a.sat { sit_s } else { None };
        a.sit_lean_deg = sit_lean_deg;
        if let Outcome::Failed(why) = down {
            a.why = Some(why);
        }
    }
    a
}

/// The study's mean user (mean leans and times) on a body of `mass_kg` and `height_m` with
/// `springs` units.
pub fn attempt(mass_kg: f64, height_m: f64, springs: u8) -> Attempt {
    let traits = UserTraits {
        springs,
        ..UserTraits::with_body(mass_kg, height_m)
    };
    attempt_user(&traits)
}

/// `n` users drawn from seeds `seed0 + 1` .. `seed0 + n` (never seed 0, the mean user), each
/// with the spring set fitted to its mass.
pub fn population(n: usize, seed0: u64) -> Vec<(UserTraits, Attempt)> {
    (1..=n as u64)
        .map(|i| {
            let u = UserTraits::draw(seed0.wrapping_add(i));
            (u, attempt_user(&u))
        })
        .collect()
}

/// One point of [`grid`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridPoint {
    /// Body mass [kg].
    pub mass_kg: f64,
    /// Height [m].
    pub height_m: f64,
    /// Spring units.
    pub springs: u8,
    /// What happened.
    pub attempt: Attempt,
}

/// Masses 45..=100 kg in `mass_step_kg` by heights 1.50..=1.90 m in `height_step_m`, for one
/// spring set.
pub fn grid(springs: u8, mass_step_kg: f64, height_step_m: f64) -> Vec<GridPoint> {
    let masses = steps(45.0, 100.0, mass_step_kg);
    let heights = steps(1.50, 1.90, height_step_m);
    heights
        .iter()
        .flat_map(|&h| {
            masses.iter().map(move |&m| GridPoint {
                mass_kg: m,
                height_m: h,
                springs,
                attempt: attempt(m, h, springs),
            })
        })
        .collect()
}

/// The lightest and heaviest mass in 45..=100 kg (to `step_kg`) that stand up and sit down at
/// `height_m` with `springs` units, or None if none found. Scans in 5 kg, then bisects each
/// edge (the served masses are one interval: lighter users fail to sit, heavier to stand).
pub fn window_kg(height_m: f64, springs: u8, step_kg: f64) -> Option<(f64, f64)> {
    let works = |m: f64| attempt(m, height_m, springs).works();
    let step_kg = if step_kg.is_finite() {
        step_kg.max(0.01)
    } else {
        1.0
    };
    let inside = steps(45.0, 100.0, 5.0).into_iter().find(|&m| works(m))?;
    // Largest working mass: works at `ok`, fails at `bad` (or the range end).
    let edge = |mut ok: f64, mut bad: f64| {
        if works(bad) {
            return bad;
        }
        while (bad - ok).abs() > step_kg {
            let mid = 0.5 * (ok + bad);
            if works(mid) {
                ok = mid;
            } else {
                bad = mid;
            }
        }
        ok
    };
    Some((edge(inside, 45.0), edge(inside, 100.0)))
}

/// The values `from`, `from + step`, ... up to `to` (at most 10001 of them).
pub fn steps(from: f64, to: f64, step: f64) -> Vec<f64> {
    let step = if step.is_finite() && step > 0.0 {
        step
    } else {
        to - from
    };
    let n = ((to - from) / step + 1e-9).floor().clamp(0.0, 10_000.0) as usize;
    (0..=n).map(|i| from + step * i as f64).collect()
}

/// Sample mean and standard deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    /// Samples.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (n - 1).
    pub sd: f64,
}

/// Mean and sd of `xs` (NaN for fewer than one or two samples).
pub fn stats(xs: impl IntoIterator<Item = f64>) -> Stats {
    let xs: Vec<f64> = xs.into_iter().collect();
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n as f64;
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n as f64 - 1.0);
    Stats {
        n,
        mean,
        sd: var.sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study;

    /// Window edges within this of the paper's [kg].
    const EDGE_TOL_KG: f64 = 4.0;

    #[test]
    fn spring_sets_serve_the_papers_mass_windows_at_1_70_m() {
        let (lo2, hi2) = window_kg(1.70, 2, 0.5).unwrap_or((f64::NAN, f64::NAN));
        let (lo3, hi3) = window_kg(1.70, 3, 0.5).unwrap_or((f64::NAN, f64::NAN));
        eprintln!("2 springs {lo2}-{hi2} kg, 3 springs {lo3}-{hi3} kg");
        assert!(
            (lo2 - study::TWO_SPRINGS_KG.0).abs() <= EDGE_TOL_KG,
            "{lo2}"
        );
        assert!(
            (hi2 - study::TWO_SPRINGS_KG.1).abs() <= EDGE_TOL_KG,
            "{hi2}"
        );
        assert!(
            (lo3 - study::THREE_SPRINGS_KG.0).abs() <= EDGE_TOL_KG,
            "{lo3}"
        );
        assert!(
            (hi3 - study::THREE_SPRINGS_KG.1).abs() <= EDGE_TOL_KG,
            "{hi3}"
        );
        // Outside, the failure says which way.
        let heavy = attempt(hi2 + 3.0, 1.70, 2);
        assert!(!heavy.stood && heavy.why.is_some_and(|w| w.contains("heavy")));
        let light = attempt(lo3 - 3.0, 1.70, 3);
        assert!(light.stood && !light.sat && light.why.is_some_and(|w| w.contains("light")));
    }

    #[test]
    fn two_hundred_users_take_the_studys_times() {
        let pop = population(200, 0);
        assert_eq!(&pop[..5], &population(5, 0)[..], "deterministic for a seed");
        let rise = stats(pop.iter().filter_map(|(_, a)| a.rise_s));
        let sit = stats(pop.iter().filter_map(|(_, a)| a.sit_s));
        let works = pop.iter().filter(|(_, a)| a.works()).count();
        eprintln!("rise {rise:?} sit {sit:?} works {works}/200");
        // Tolerance: means within 0.6 s, sd within 0.8 s of the study's (the draws are
        // truncated at 2 sd and at 3 s, which narrows them).
        assert!((rise.mean - study::RISE_S.mean).abs() < 0.6, "{rise:?}");
        assert!((rise.sd - study::RISE_S.sd).abs() < 0.8, "{rise:?}");
        assert!((sit.mean - study::SIT_S.mean).abs() < 0.6, "{sit:?}");
        assert!((sit.sd - study::SIT_S.sd).abs() < 0.8, "{sit:?}");
        assert!(works >= 140, "{works}");
    }
}

#[cfg(test)]
mod report {
    use super::*;

    /// The figures behind the design notes:
    /// `cargo test -p qolo-sim --release --lib sweep::report -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn print_the_sweep_and_the_population() {
        let mean = attempt_user(&UserTraits::mean());
        eprintln!("mean user: {mean:?}");
        for springs in [2u8, 3] {
            eprintln!(
                "{springs} springs at 1.70 m: {:?}",
                window_kg(1.70, springs, 0.25)
            );
            for p in grid(springs, 5.0, 0.10) {
                let a = p.attempt;
                eprintln!(
                    "{} kg {:.2} m: stood {} rise {:?} s at {:?} deg, sat {} sit {:?} s at {:?} deg {}",
                    p.mass_kg,
                    p.height_m,
                    a.stood,
                    a.rise_s.map(|x| (x * 100.0).round() / 100.0),
                    a.rise_lean_deg.map(|x| (x * 10.0).round() / 10.0),
                    a.sat,
                    a.sit_s.map(|x| (x * 100.0).round() / 100.0),
                    a.sit_lean_deg.map(|x| (x * 10.0).round() / 10.0),
                    a.why.unwrap_or("")
                );
            }
        }
        let pop = population(200, 0);
        let rise = stats(pop.iter().filter_map(|(_, a)| a.rise_s));
        let sit = stats(pop.iter().filter_map(|(_, a)| a.sit_s));
        let lean_up = stats(
            pop.iter()
                .filter_map(|(_, a)| a.rise_lean_deg.filter(|_| a.stood)),
        );
        let lean_down = stats(
            pop.iter()
                .filter_map(|(_, a)| a.sit_lean_deg.filter(|_| a.sat)),
        );
        let planned_up = stats(pop.iter().map(|(u, _)| u.rise_s));
        let planned_down = stats(pop.iter().map(|(u, _)| u.sit_s));
        eprintln!("rise {rise:?} (planned {planned_up:?}), sit {sit:?} (planned {planned_down:?})");
        eprintln!("start lean up {lean_up:?}, down {lean_down:?}");
        for (springs, heavy) in [(2, true), (2, false), (3, true), (3, false)] {
            let n = pop
                .iter()
                .filter(|(u, a)| {
                    u.springs == springs
                        && a.why
                            .is_some_and(|w| w.contains(if heavy { "heavy" } else { "light" }))
                })
                .count();
            eprintln!(
                "{springs} springs, too {}: {n}",
                if heavy { "heavy" } else { "light" }
            );
        }
        eprintln!(
            "works {}/200",
            pop.iter().filter(|(_, a)| a.works()).count()
        );
        let slowest = |f: fn(&Attempt) -> Option<f64>| {
            let mut v: Vec<f64> = pop.iter().filter_map(|(_, a)| f(a)).collect();
            v.sort_by(|a, b| b.total_cmp(a));
            v.truncate(5);
            v
        };
        eprintln!(
            "slowest rises {:?}, sits {:?}",
            slowest(|a| a.rise_s),
            slowest(|a| a.sit_s)
        );
    }
}
