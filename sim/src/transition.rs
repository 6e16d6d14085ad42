//! What the user does in a transition (the scenario's stand_up and sit_down steps): after the
//! reaction time, lean the trunk to gamma (to stand) or back to beta (to sit) with the lever
//! locked, unlock it, then steer the knee with the extra upper-body lean so the transition
//! takes the user's own planned time, and lock the lever on the end-switch. A user the springs
//! will not move gives up and locks the lever.

use std::f64::consts::PI;

use crate::exo::{Coupling, Exo, ExoInput, KNEE_SEATED_RAD, KNEE_STANDING_RAD};
use crate::exo::{SITTING_SWITCH_RAD, STANDING_SWITCH_RAD};
use crate::population::UserTraits;

/// **ASSUMPTION**: the trunk leans to gamma or beta at 20 deg/s (a deliberate, unhurried
/// lean).
pub const LEAN_RATE_RADPS: f64 = 20.0 * PI / 180.0;
/// **ASSUMPTION**: the most extra forward lean the user adds on top of the trunk support
/// [rad]: 12 deg. The chest support and torso band sit in front of the trunk, so only the
/// spine's give and reaching arms lean further. Together with the back limit this sets how far
/// from the springs' balance a user can still move, so both were fitted with the spring set to
/// the paper's mass windows: with -25..+45 deg the two-unit set would serve about 57-102 kg
/// (static model), with +14 deg instead of +12 about 55-74 kg.
pub const UPPER_LEAN_MAX_RAD: f64 = 12.0 * PI / 180.0;
/// **ASSUMPTION**: the most extra backward lean [rad]: -30 deg (the rear belts let the
/// shoulders go back from the support).
pub const UPPER_LEAN_MIN_RAD: f64 = -30.0 * PI / 180.0;
/// **ASSUMPTION**: the fastest the user changes the extra lean while steering [rad/s].
const STEER_RATE_RADPS: f64 = 20.0 * PI / 180.0;
/// **ASSUMPTION**: while the knee has not yet left its end, the user adds lean at 8 deg/s.
const START_RATE_RADPS: f64 = 8.0 * PI / 180.0;
/// Steering gain on the rate error [rad of lean per s, per (travel/s)].
const GAIN_RATE: f64 = 3.0;
/// Steering gain on the position error [rad of lean per s, per travel].
const GAIN_POSITION: f64 = 2.5;
/// Progress the knee must make to count as progress (0.45 deg of travel).
const PROGRESS_STEP: f64 = 0.005;
/// The user gives up after this long at full lean without progress [s] (**ASSUMPTION**).
const GIVE_UP_AT_FULL_LEAN_S: f64 = 2.0;
/// ...or after this long without progress at all [s] (**ASSUMPTION**).
const GIVE_UP_S: f64 = 8.0;
/// ...or when the transition has lasted this long [s] (**ASSUMPTION**).
const TOO_LONG_S: f64 = 60.0;
/// After the end-switch closes the user locks the lever once the knee rests on its stop, or
/// this long after the switch at the latest [s].
const LOCK_AFTER_SWITCH_S: f64 = 0.3;
/// The knee counts as moving from this far from where it was unlocked [rad].
const MOVED_RAD: f64 = 0.2 * PI / 180.0;

/// The posture the user is going for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Goal {
    /// Sit to stand.
    Stand,
    /// Stand to sit.
    Sit,
}

/// How the attempt is going.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Still at it.
    Running,
    /// On the goal's end-switch, lever locked.
    Done,
    /// Gave up, lever locked; why.
    Failed(&'static str),
}

/// What the user does this instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UserAct {
    /// Trunk pitch wanted [rad] (the device ignores it while a wire holds the hip).
    pub trunk_pitch_rad: f64,
    /// Extra upper-body lean [rad].
    pub upper_lean_rad: f64,
    /// Lever locked.
    pub lever_locked: bool,
    /// How it is going.
    pub outcome: Outcome,
}

impl UserAct {
    /// The device input of this act.
    pub fn exo_input(&self) -> ExoInput {
        ExoInput {
            trunk_pitch_rad: self.trunk_pitch_rad,
            upper_lean_rad: self.upper_lean_rad,
            lever_locked: self.lever_locked,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    React,
    Lean,
    Steer,
    Finish,
    Over,
}

/// One user's transition toward a goal.
#[derive(Debug, Clone)]
pub struct Mover {
    goal: Goal,
    target_pitch_rad: f64,
    plan_s: f64,
    reaction_s: f64,
    phase: Phase,
    t_s: f64,
    pitch_rad: Option<f64>,
    /// Extra lean in the helpful direction (forward standing up, backward sitting down) [rad].
    help_rad: f64,
    locked: bool,
    outcome: Outcome,
    unlocked_at_s: f64,
    unlocked_knee_rad: f64,
    open_at_s: Option<f64>,
    open_travel: f64,
    close_at_s: Option<f64>,
    start_lean_rad: Option<f64>,
    best_travel: f64,
    best_at_s: f64,
    unsaturated_at_s: f64,
}

impl Mover {
    /// A user with `traits` going for `goal`.
    pub fn new(goal: Goal, traits: &UserTraits) -> Self {
        let cfg = traits.exo_config();
        let finite = |x: f64, d: f64| if x.is_finite() { x } else { d };
        let plan_s = match goal {
            Goal::Stand => traits.rise_s,
            Goal::Sit => traits.sit_s,
        };
        Self {
            goal,
            target_pitch_rad: match goal {
                Goal::Stand => cfg.gamma_rad,
                Goal::Sit => cfg.beta_rad,
            },
            plan_s: finite(plan_s, 7.0).clamp(1.0, 60.0),
            reaction_s: finite(traits.reaction_s, 0.6).clamp(0.0, 10.0),
            phase: Phase::React,
            t_s: 0.0,
            pitch_rad: None,
            help_rad: 0.0,
            locked: true,
            outcome: Outcome::Running,
            unlocked_at_s: 0.0,
            unlocked_knee_rad: 0.0,
            open_at_s: None,
            open_travel: 0.0,
            close_at_s: None,
            start_lean_rad: None,
            best_travel: 0.0,
            best_at_s: 0.0,
            unsaturated_at_s: 0.0,
        }
    }

    /// The goal.
    pub fn goal(&self) -> Goal {
        self.goal
    }

    /// How it is going.
    pub fn outcome(&self) -> Outcome {
        self.outcome
    }

    /// Hip-shoulder line pitch when the knee started moving toward the goal [rad] (what the
    /// study's gamma and beta measure).
    pub fn start_lean_rad(&self) -> Option<f64> {
        self.start_lean_rad
    }

    /// From the start end-switch opening to the goal end-switch closing [s] (neither switch
    /// closed: what the safety's `max_transition_s` counts).
    pub fn switch_to_switch_s(&self) -> Option<f64> {
        match (self.open_at_s, self.close_at_s) {
            (Some(o), Some(c)) => Some(c - o),
            _ => None,
        }
    }

    /// Time since the mover was made [s].
    pub fn elapsed_s(&self) -> f64 {
        self.t_s
    }

    /// The user's act for the next `dt_s` [s], given the device as it is now.
    pub fn step(&mut self, dt_s: f64, exo: &Exo) -> UserAct {
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, 1.0)
        } else {
            0.0
        };
        self.t_s += dt;
        let pitch = *self.pitch_rad.get_or_insert(exo.trunk_pitch_rad());
        let travel = self.travel(exo);
        match self.phase {
            Phase::React => {
                if self.at_goal(exo) {
                    self.finish(Outcome::Done);
                } else if self.t_s >= self.reaction_s {
                    self.phase = Phase::Lean;
                }
            }
            Phase::Lean => {
                let already = matches!(
                    (self.goal, exo.coupling()),
                    (Goal::Stand, Coupling::Rising) | (Goal::Sit, Coupling::Sitting)
                );
                let step = LEAN_RATE_RADPS * dt;
                let next = pitch + (self.target_pitch_rad - pitch).clamp(-step, step);
                self.pitch_rad = Some(next);
                let reached = match self.goal {
                    Goal::Stand => next >= self.target_pitch_rad,
                    Goal::Sit => next <= self.target_pitch_rad,
                };
                // Mid-way (a posture frozen by the lever) there is nothing to lean to.
                let between = !exo.standing_switch() && !exo.sitting_switch();
                if reached || already || between {
                    self.phase = Phase::Steer;
                    self.locked = false;
                    self.unlocked_at_s = self.t_s;
                    self.unlocked_knee_rad = exo.knee_rad();
                    self.best_travel = travel;
                    self.best_at_s = self.t_s;
                    self.unsaturated_at_s = self.t_s;
                }
            }
            Phase::Steer => self.steer(dt, exo, travel),
            Phase::Finish => {
                let at_rest = exo.knee_rate_radps() == 0.0;
                let late = self
                    .close_at_s
                    .is_some_and(|c| self.t_s - c >= LOCK_AFTER_SWITCH_S);
                if at_rest || late {
                    self.finish(Outcome::Done);
                }
            }
            Phase::Over => {
                // Relax the extra lean; the locked lever holds the posture.
                let step = STEER_RATE_RADPS * dt;
                self.help_rad -= self.help_rad.clamp(-step, step);
            }
        }
        if exo.coupling() != Coupling::None {
            // The wire holds the trunk: the user goes with it.
            self.pitch_rad = Some(exo.trunk_pitch_rad());
        }
        UserAct {
            trunk_pitch_rad: self.pitch_rad.unwrap_or(pitch),
            upper_lean_rad: self.upper_lean_rad(),
            lever_locked: self.locked,
            outcome: self.outcome,
        }
    }

    fn steer(&mut self, dt: f64, exo: &Exo, travel: f64) {
        let elapsed = self.t_s - self.unlocked_at_s;
        let knee_moved = (exo.knee_rad() - self.unlocked_knee_rad).abs() >= MOVED_RAD;
        if self.start_lean_rad.is_none() && knee_moved {
            self.start_lean_rad = Some(exo.body().trunk_line_pitch_rad(exo.posture()));
        }
        let open = match self.goal {
            Goal::Stand => !exo.sitting_switch(),
            Goal::Sit => !exo.standing_switch(),
        };
        if open && self.open_at_s.is_none() {
            self.open_at_s = Some(self.t_s);
            self.open_travel = travel;
        }
        // The plan: switch to switch in plan_s, at an even pace.
        let switch_travel =
            (STANDING_SWITCH_RAD - SITTING_SWITCH_RAD) / (KNEE_STANDING_RAD - KNEE_SEATED_RAD);
        let rate_ref = switch_travel / self.plan_s;
        let rate = self.travel_rate(exo);
        let d_help = match self.open_at_s {
            None if rate < rate_ref => START_RATE_RADPS,
            None => 0.0,
            Some(o) => {
                let travel_ref = self.open_travel + rate_ref * (self.t_s - o);
                (GAIN_RATE * (rate_ref - rate) + GAIN_POSITION * (travel_ref - travel))
                    .clamp(-STEER_RATE_RADPS, STEER_RATE_RADPS)
            }
        };
        let (lo, hi) = self.help_range();
        self.help_rad = (self.help_rad + d_help * dt).clamp(lo, hi);

        if self.at_goal(exo) {
            self.close_at_s = Some(self.t_s);
            self.phase = Phase::Finish;
            return;
        }
        if travel >= self.best_travel + PROGRESS_STEP {
            self.best_travel = travel;
            self.best_at_s = self.t_s;
        }
        if self.help_rad < hi {
            self.unsaturated_at_s = self.t_s;
        }
        let stuck_s = self.t_s - self.best_at_s;
        if stuck_s >= GIVE_UP_AT_FULL_LEAN_S
            && self.t_s - self.unsaturated_at_s >= GIVE_UP_AT_FULL_LEAN_S
        {
            self.finish(Outcome::Failed(match self.goal {
                Goal::Stand => "too heavy for the springs: no rise even at full forward lean",
                Goal::Sit => "too light for the springs: no descent even at full back lean",
            }));
        } else if stuck_s >= GIVE_UP_S {
            self.finish(Outcome::Failed("the knee made no progress"));
        } else if elapsed >= TOO_LONG_S {
            self.finish(Outcome::Failed("the transition took too long"));
        }
    }

    fn finish(&mut self, outcome: Outcome) {
        self.locked = true;
        self.outcome = outcome;
        self.phase = Phase::Over;
    }

    fn at_goal(&self, exo: &Exo) -> bool {
        match self.goal {
            Goal::Stand => exo.standing_switch(),
            Goal::Sit => exo.sitting_switch(),
        }
    }

    /// Progress toward the goal, 0 at the start end, 1 at the goal.
    fn travel(&self, exo: &Exo) -> f64 {
        match self.goal {
            Goal::Stand => exo.progress(),
            Goal::Sit => 1.0 - exo.progress(),
        }
    }

    fn travel_rate(&self, exo: &Exo) -> f64 {
        let r = exo.knee_rate_radps() / (KNEE_STANDING_RAD - KNEE_SEATED_RAD);
        match self.goal {
            Goal::Stand => r,
            Goal::Sit => -r,
        }
    }

    /// The helpful-lean range: forward lean helps rising, backward lean helps sitting.
    fn help_range(&self) -> (f64, f64) {
        match self.goal {
            Goal::Stand => (UPPER_LEAN_MIN_RAD, UPPER_LEAN_MAX_RAD),
            Goal::Sit => (-UPPER_LEAN_MAX_RAD, -UPPER_LEAN_MIN_RAD),
        }
    }

    fn upper_lean_rad(&self) -> f64 {
        match self.goal {
            Goal::Stand => self.help_rad,
            Goal::Sit => -self.help_rad,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study;

    const DT: f64 = 0.0025;

    fn run(exo: &mut Exo, goal: Goal, traits: &UserTraits) -> Mover {
        let mut m = Mover::new(goal, traits);
        let mut t = 0.0;
        while t < 120.0 {
            let act = m.step(DT, exo);
            exo.step(DT, &act.exo_input());
            if act.outcome != Outcome::Running {
                break;
            }
            t += DT;
        }
        m
    }

    #[test]
    fn the_mean_user_stands_up_and_sits_down_like_the_study() {
        let u = UserTraits::mean();
        let mut exo = Exo::seated(u.body(), u.exo_config());
        let up = run(&mut exo, Goal::Stand, &u);
        assert_eq!(up.outcome(), Outcome::Done);
        assert!(exo.standing_switch() && exo.lever_locked());
        let rise = up.switch_to_switch_s().unwrap_or(f64::NAN);
        assert!(study::RISE_S.within(rise, 1.0), "rise {rise}");
        let lean = up.start_lean_rad().unwrap_or(f64::NAN).to_degrees();
        assert!(study::GAMMA_DEG.within(lean, 1.0), "gamma {lean}");

        let down = run(&mut exo, Goal::Sit, &u);
        assert_eq!(down.outcome(), Outcome::Done);
        assert!(exo.sitting_switch() && exo.lever_locked());
        let sit = down.switch_to_switch_s().unwrap_or(f64::NAN);
        assert!(study::SIT_S.within(sit, 1.0), "sit {sit}");
        let lean = down.start_lean_rad().unwrap_or(f64::NAN).to_degrees();
        assert!(study::BETA_DEG.within(lean, 1.0), "beta {lean}");
    }

    #[test]
    fn a_heavy_user_on_two_springs_fails_to_stand() {
        let u = UserTraits {
            springs: 2,
            ..UserTraits::with_body(100.0, 1.70)
        };
        let mut exo = Exo::seated(u.body(), u.exo_config());
        let m = run(&mut exo, Goal::Stand, &u);
        assert!(
            matches!(m.outcome(), Outcome::Failed(why) if why.contains("heavy")),
            "{:?}",
            m.outcome()
        );
        assert!(exo.lever_locked() && !exo.standing_switch());
    }

    #[test]
    fn a_light_user_on_three_springs_fails_to_sit() {
        let u = UserTraits {
            springs: 3,
            ..UserTraits::with_body(50.0, 1.70)
        };
        let mut exo = Exo::standing(u.body(), u.exo_config());
        let m = run(&mut exo, Goal::Sit, &u);
        assert!(
            matches!(m.outcome(), Outcome::Failed(why) if why.contains("light")),
            "{:?}",
            m.outcome()
        );
        assert!(exo.lever_locked() && exo.standing_switch());
    }

    #[test]
    fn a_user_already_there_is_done_at_once() {
        let u = UserTraits::mean();
        let mut exo = Exo::standing(u.body(), u.exo_config());
        let m = run(&mut exo, Goal::Stand, &u);
        assert_eq!(m.outcome(), Outcome::Done);
        assert_eq!(m.switch_to_switch_s(), None);
    }

    #[test]
    fn the_planned_time_is_followed() {
        for plan in [4.0, 10.0] {
            let u = UserTraits {
                rise_s: plan,
                sit_s: plan,
                ..UserTraits::mean()
            };
            let mut exo = Exo::seated(u.body(), u.exo_config());
            let up = run(&mut exo, Goal::Stand, &u);
            let down = run(&mut exo, Goal::Sit, &u);
            for t in [up.switch_to_switch_s(), down.switch_to_switch_s()] {
                let t = t.unwrap_or(f64::NAN);
                assert!((t - plan).abs() < 0.25 * plan, "plan {plan}: {t}");
            }
        }
    }
}
