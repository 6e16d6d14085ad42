//! The scripted user: runs the scenario's steps one after the other and decides, each plant
//! step, how the torso presses on the band and what the hands do with the lever.

use crate::scenario::Step;

/// What the user does at this instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Gesture {
    /// Lean forward 0..1.
    pub forward: f64,
    /// Torso rotation -1 (left) .. 1 (right).
    pub rotate: f64,
    /// Pressing both ends 0..1.
    pub ends: f64,
}

/// The posture the user is working toward.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Goal {
    /// Stay as is.
    Hold,
    /// Rise.
    Stand,
    /// Lower.
    Sit,
}

/// What the plant tells the user about itself.
#[derive(Debug, Clone, Copy, Default)]
pub struct Feel {
    /// The running sit-to-stand or stand-to-sit is over (done, or given up): the lever is
    /// locked again.
    pub transition_over: bool,
    /// Lever locked.
    pub lever_locked: bool,
    /// Distance travelled so far [m].
    pub odometer_m: f64,
    /// Heading [rad], unwrapped.
    pub heading_rad: f64,
    /// Forward speed [m/s].
    pub v_mps: f64,
    /// Yaw rate [rad/s].
    pub omega_radps: f64,
}

/// The user's wish for this instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wish {
    /// How the torso presses.
    pub gesture: Gesture,
    /// Posture goal.
    pub goal: Goal,
    /// Lever wanted locked.
    pub lever_locked: bool,
    /// The reset button is pressed.
    pub reset: bool,
}

/// Deceleration the user expects after letting go [m/s^2] and its yaw twin [rad/s^2], and the
/// lag of the chain [s]: an experienced user lets go early by the stopping distance.
#[derive(Debug, Clone, Copy)]
pub struct Anticipation {
    /// Linear deceleration [m/s^2].
    pub a_mps2: f64,
    /// Yaw deceleration [rad/s^2].
    pub alpha_radps2: f64,
    /// Lag [s].
    pub lag_s: f64,
}

#[derive(Debug, Clone, Copy)]
enum Phase {
    Start,
    Running { since_s: f64, origin: f64 },
    Relaxing { since_s: f64 },
}

/// Runs the steps.
#[derive(Debug, Clone)]
pub struct Script {
    steps: Vec<Step>,
    index: usize,
    phase: Phase,
    lever_locked: bool,
    antic: Anticipation,
}

impl Script {
    /// A script over `steps`; the user starts seated with the lever locked.
    pub fn new(steps: Vec<Step>, antic: Anticipation) -> Script {
        Script {
            steps,
            index: 0,
            phase: Phase::Start,
            lever_locked: true,
            antic,
        }
    }

    /// True once every step ended.
    pub fn done(&self) -> bool {
        self.index >= self.steps.len()
    }

    /// Index of the running step.
    pub fn index(&self) -> usize {
        self.index
    }

    fn next(&mut self) {
        self.index += 1;
        self.phase = Phase::Start;
    }

    /// The wish at scenario time `t_s` given what the user feels.
    pub fn wish(&mut self, t_s: f64, feel: &Feel) -> Wish {
        let idle = Wish {
            gesture: Gesture::default(),
            goal: Goal::Hold,
            lever_locked: self.lever_locked,
            reset: false,
        };
        let Some(step) = self.steps.get(self.index).cloned() else {
            return idle;
        };
        if let Phase::Start = self.phase {
            let origin = match step {
                Step::Drive { .. } => feel.odometer_m,
                Step::Turn { .. } => feel.heading_rad,
                _ => 0.0,
            };
            self.phase = Phase::Running {
                since_s: t_s,
                origin,
            };
        }
        let (since, origin) = match self.phase {
            Phase::Running { since_s, origin } => (since_s, origin),
            Phase::Relaxing { since_s } => (since_s, 0.0),
            Phase::Start => (t_s, 0.0),
        };
        let elapsed = t_s - since;
        let antic = self.antic;
        let mut wish = idle;
        match step {
            Step::Wait { hold_s } => {
                if elapsed >= hold_s {
                    self.next();
                }
            }
            Step::LockLever {} => {
                self.lever_locked = true;
                wish.lever_locked = true;
                self.next();
            }
            Step::UnlockLever {} => {
                self.lever_locked = false;
                wish.lever_locked = false;
                self.next();
            }
            Step::StandUp {} | Step::SitDown {} => {
                // The plant's user moves the exoskeleton (transition.rs) while the goal
                // stands; once it is over the lever is locked and the script goes on.
                if feel.transition_over {
                    self.lever_locked = true;
                    self.next();
                } else {
                    self.lever_locked = false;
                    wish.goal = if matches!(step, Step::StandUp {}) {
                        Goal::Stand
                    } else {
                        Goal::Sit
                    };
                }
                wish.lever_locked = self.lever_locked;
            }
            Step::Lean {
                forward,
                rotate,
                hold_s,
            } => {
                wish.gesture = Gesture {
                    forward,
                    rotate,
                    ends: 0.0,
                };
                if elapsed >= hold_s {
                    self.next();
                }
            }
            Step::PressReset { hold_s } => {
                wish.reset = elapsed < hold_s;
                if elapsed >= hold_s {
                    self.next();
                }
            }
            Step::PressEnds { amount, hold_s } => {
                wish.gesture.ends = amount;
                if elapsed >= hold_s {
                    self.next();
                }
            }
            Step::Drive { distance_m, lean } => match self.phase {
                Phase::Running { .. } => {
                    let v = feel.v_mps.max(0.0);
                    let stopping = v * antic.lag_s + v * v / (2.0 * antic.a_mps2);
                    if feel.odometer_m - origin + stopping >= distance_m {
                        self.phase = Phase::Relaxing { since_s: t_s };
                    } else {
                        wish.gesture.forward = lean;
                    }
                }
                _ => self.settle(t_s, feel),
            },
            Step::Turn { angle_deg, lean } => match self.phase {
                Phase::Running { .. } => {
                    let w = feel.omega_radps.abs();
                    let stopping = w * antic.lag_s + w * w / (2.0 * antic.alpha_radps2);
                    let turned = (feel.heading_rad - origin).abs();
                    if turned + stopping >= angle_deg.to_radians().abs() {
                        self.phase = Phase::Relaxing { since_s: t_s };
                    } else {
                        // positive angle (counter-clockwise) is the right-hand side of the bar
                        wish.gesture.forward = lean;
                        wish.gesture.rotate = angle_deg.signum();
                    }
                }
                _ => self.settle(t_s, feel),
            },
        }
        wish
    }

    /// Relaxed until the base has been still for a moment, then on to the next step.
    fn settle(&mut self, t_s: f64, feel: &Feel) {
        if let Phase::Relaxing { since_s } = self.phase {
            let still = feel.v_mps.abs() < 0.005 && feel.omega_radps.abs() < 0.01;
            if still && t_s - since_s > 0.3 {
                self.next();
            }
        }
    }
}

/// Calibrated pressure on each channel for a gesture (before noise). Positions in bar order.
pub fn pressures(g: &Gesture, positions: &[f64; 10]) -> [f64; 10] {
    const BASELINE: f64 = 80.0;
    const FULL: f64 = 3000.0;
    const WIDTH: f64 = 0.9;
    let mut x = [BASELINE; 10];
    if g.ends > 0.0 {
        // the two end sensors of the used eight: channels 1 and 8
        for i in [1, 8] {
            if let Some(v) = x.get_mut(i) {
                *v += g.ends * FULL;
            }
        }
    } else if g.forward > 0.0 {
        let centre = g.rotate * 2.3;
        for (v, p) in x.iter_mut().zip(positions.iter()) {
            let d = (p - centre) / WIDTH;
            *v += g.forward * FULL * (-d * d).exp();
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    const POS: [f64; 10] = [
        -3.125, -2.5, -1.875, -1.25, -0.625, 0.625, 1.25, 1.875, 2.5, 3.125,
    ];

    #[test]
    fn leaning_forward_presses_the_centre_evenly() {
        let x = pressures(
            &Gesture {
                forward: 0.8,
                ..Gesture::default()
            },
            &POS,
        );
        assert!((x[4] - x[5]).abs() < 1e-9);
        assert!(x[4] > 700.0 && x[1] < 200.0);
    }

    #[test]
    fn rotating_right_moves_the_pressure_to_the_high_channels() {
        let x = pressures(
            &Gesture {
                forward: 0.8,
                rotate: 1.0,
                ends: 0.0,
            },
            &POS,
        );
        assert!(x[8] > 700.0 && x[1] < 100.0);
    }

    #[test]
    fn a_drive_step_lets_go_before_the_distance_by_the_stopping_distance() {
        let mut s = Script::new(
            vec![Step::Drive {
                distance_m: 2.0,
                lean: 0.8,
            }],
            Anticipation {
                a_mps2: 1.0,
                alpha_radps2: 2.0,
                lag_s: 0.0,
            },
        );
        let mut feel = Feel {
            v_mps: 0.5,
            ..Feel::default()
        };
        assert_eq!(s.wish(0.0, &feel).gesture.forward, 0.8);
        feel.odometer_m = 1.8; // + 0.125 stopping < 2.0
        assert_eq!(s.wish(1.0, &feel).gesture.forward, 0.8);
        feel.odometer_m = 1.9;
        assert_eq!(s.wish(2.0, &feel).gesture.forward, 0.0);
        feel.v_mps = 0.0;
        s.wish(2.1, &feel);
        assert!(!s.done());
        s.wish(2.5, &feel);
        assert!(s.done());
    }
}
