//! The plant: exoskeleton and lever, end-switches, brakes, two wheel drives on the CAN bus and
//! the base kinematics, driven by the scripted user.

use crate::band::{Band, Contact, Load, PromptFollower};
use crate::base::twist;
use crate::drive::WheelDrive;
use crate::exo::{Exo, ExoInput};
use crate::population::UserTraits;
use crate::scenario::FaultAction;
use crate::transition::{Goal as TransitionGoal, Mover, Outcome};
use crate::user::{Anticipation, Feel, Gesture, Goal, Script};
use qolo_config::Config;
use qolo_msg::{CalibrationPosture, Posture, CHANNELS};
use qolo_wheelbus::CanFrame;

/// Electrical inputs the sensors see.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Io {
    /// Channel voltages [mV].
    pub channel_mv: [f64; CHANNELS],
    /// Lever locked.
    pub lever_locked: bool,
    /// Standing end-switch.
    pub standing: bool,
    /// Sitting end-switch.
    pub sitting: bool,
    /// Emergency input.
    pub emergency: bool,
    /// Brake feedback line: engaged.
    pub brake_engaged: bool,
    /// Reset button pressed.
    pub reset: bool,
}

/// What is broken in the plant now (scenario fault injection).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Broken {
    /// Per torso channel: the voltage it reads instead of the truth [mV].
    pub channel_mv: [Option<f64>; CHANNELS],
    /// The sitting end-switch reads closed.
    pub sitting_closed: bool,
    /// The standing end-switch reads open.
    pub standing_open: bool,
    /// The standing end-switch bounces open one step in eight.
    pub chatter: bool,
    /// The lever is pulled open.
    pub lever_open: bool,
    /// The exoskeleton does not move.
    pub jammed: bool,
    /// The brake feedback reads this (engaged) whatever the brake does.
    pub brake_feedback: Option<bool>,
    /// Per wheel: blocked.
    pub stalled: [bool; 2],
    /// The user's torso is relaxed whatever the script wants.
    pub let_go: bool,
    /// The user has left: no pressure at all.
    pub gone: bool,
    /// The emergency input is pressed.
    pub emergency: bool,
}

/// Ground truth.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Truth {
    /// Left, right wheel ground speed [m/s].
    pub wheel_mps: [f64; 2],
    /// Pose [m, m, rad].
    pub x_m: f64,
    /// Pose y [m].
    pub y_m: f64,
    /// Heading [rad], unwrapped.
    pub theta_rad: f64,
    /// Distance travelled [m].
    pub odometer_m: f64,
    /// Posture.
    pub posture: Option<Posture>,
    /// Lever locked.
    pub lever_locked: bool,
    /// Brakes engaged.
    pub brake_engaged: bool,
    /// The user is on the device.
    pub user_present: bool,
    /// Exoskeleton knee angle q2 [rad]: 0 seated, pi/2 standing.
    pub knee_rad: f64,
    /// Exoskeleton hip angle q3 [rad].
    pub hip_rad: f64,
    /// The user's trunk pitch from vertical, forward positive [rad]: the hip-shoulder line
    /// (the support's pitch plus the user's extra lean), as the study's markers measured it.
    pub trunk_pitch_rad: f64,
    /// Forward acceleration of the base [m/s^2].
    pub accel_mps2: f64,
    /// Total force of the torso on the band [N].
    pub band_force_n: f64,
}

/// The plant.
pub struct Plant {
    cfg: Config,
    script: Script,
    user: UserTraits,
    exo: Exo,
    /// The user's running sit-to-stand or stand-to-sit, while the script wants one.
    mover: Option<Mover>,
    transition_over: bool,
    rising: bool,
    lever_locked: bool,
    drives: [WheelDrive; 2],
    truth: Truth,
    rng: u64,
    /// What is broken now.
    pub broken: Broken,
    last_mv: [f64; CHANNELS],
    steps: u64,
    band: Band,
    prompt: PromptFollower,
    band_v_prev_mps: f64,
}

impl Plant {
    /// A plant with the user seated, lever locked, brakes engaged, drives just powered.
    pub fn new(cfg: Config, script: Script) -> Plant {
        let drives = [
            WheelDrive::new(&cfg.motor, 0),
            WheelDrive::new(&cfg.motor, 1),
        ];
        let rng = cfg.sim.seed.max(1);
        let band = Band::new(&cfg.sim);
        let user = UserTraits::from_seed(cfg.sim.user_seed);
        let exo = Exo::seated(user.body(), user.exo_config());
        Plant {
            cfg,
            script,
            user,
            exo,
            mover: None,
            transition_over: false,
            rising: false,
            lever_locked: true,
            drives,
            truth: Truth {
                posture: Some(Posture::Seated),
                lever_locked: true,
                brake_engaged: true,
                user_present: true,
                ..Truth::default()
            },
            rng,
            broken: Broken::default(),
            last_mv: [0.0; CHANNELS],
            steps: 0,
            band,
            prompt: PromptFollower::default(),
            band_v_prev_mps: 0.0,
        }
    }

    /// Puts the user in the standing posture, lever locked (a device powered up standing).
    pub fn start_standing(&mut self) {
        self.exo = Exo::standing(self.user.body(), self.user.exo_config());
        self.rising = true;
        self.truth.posture = Some(Posture::Standing);
    }

    /// The posture `qolo calibrate` asks for now (None: no prompt). The user takes it on the
    /// band after its reaction time, seated or standing (the band is in front of the torso in
    /// any posture; ASSUMPTION), whatever the script's step.
    pub fn set_prompt(&mut self, posture: Option<CalibrationPosture>) {
        self.prompt.ask(posture);
    }

    /// Injects (`on`) or clears a plant fault. Returns false for actions the plant does not
    /// know (process and mesh faults).
    pub fn set_fault(
        &mut self,
        action: FaultAction,
        on: bool,
        channel: usize,
        wheel: usize,
    ) -> bool {
        use FaultAction as A;
        let b = &mut self.broken;
        let held = self.last_mv.get(channel).copied().unwrap_or(0.0);
        let ch = |v: f64| on.then_some(v);
        match action {
            A::SensorOpen => set(&mut b.channel_mv, channel, ch(0.0)),
            A::SensorRail => set(&mut b.channel_mv, channel, ch(5000.0)),
            A::SensorNan => set(&mut b.channel_mv, channel, ch(f64::NAN)),
            A::SensorInf => set(&mut b.channel_mv, channel, ch(f64::INFINITY)),
            A::SensorStuck => set(&mut b.channel_mv, channel, ch(held)),
            A::AdcFrozen => {
                for (slot, mv) in b.channel_mv.iter_mut().zip(self.last_mv) {
                    *slot = on.then_some(mv);
                }
            }
            A::BothEndSwitches => b.sitting_closed = on,
            A::StandingSwitchOpen => b.standing_open = on,
            A::SwitchChatter => b.chatter = on,
            A::LeverUnlock => b.lever_open = on,
            A::ExoJam => b.jammed = on,
            A::BrakeFeedbackEngaged => b.brake_feedback = on.then_some(true),
            A::BrakeFeedbackReleased => b.brake_feedback = on.then_some(false),
            A::WheelStall => set(&mut b.stalled, wheel, on),
            A::UserLetsGo => b.let_go = on,
            A::UserLeaves => b.gone = on,
            A::Emergency => b.emergency = on,
            A::DriveFault => {
                if let (true, Some(d)) = (on, self.drives.get_mut(wheel)) {
                    d.inject_fault();
                }
            }
            A::DriveReboot => {
                if let (true, Some(d)) = (on, self.drives.get_mut(wheel)) {
                    d.reboot();
                }
            }
            A::Kill
            | A::Stop
            | A::Cont
            | A::RogueDrivePublisher
            | A::CanFlood
            | A::ClockStep
            | A::CpuLoad
            | A::PlantAtLatchStore => return false,
        }
        true
    }

    /// The anticipation an experienced user has of this configuration.
    pub fn anticipation(cfg: &Config) -> Anticipation {
        Anticipation {
            a_mps2: cfg.safety.a_max_mps2,
            alpha_radps2: cfg.safety.alpha_max_radps2,
            lag_s: 1.0 / (2.0 * std::f64::consts::PI * cfg.intent.cutoff_hz),
        }
    }

    /// Ground truth now.
    pub fn truth(&self) -> &Truth {
        &self.truth
    }

    /// The user's body mass [kg].
    pub fn user_mass_kg(&self) -> f64 {
        self.user.mass_kg
    }

    /// The user the plant carries.
    pub fn user(&self) -> &UserTraits {
        &self.user
    }

    /// The exoskeleton.
    pub fn exo(&self) -> &Exo {
        &self.exo
    }

    /// The user's script.
    pub fn script(&self) -> &Script {
        &self.script
    }

    /// Hands a frame from the master to both drives; answers go to `out`.
    pub fn can_in(&mut self, f: &CanFrame, now_ns: u64, out: &mut Vec<CanFrame>) {
        for d in self.drives.iter_mut() {
            d.on_frame(f, now_ns, &self.cfg.motor, out);
        }
    }

    /// The base's track width [m]: twice the configured half track (`motor.half_track_m`,
    /// whose default 0.274 m is the original Qolo's, see `base`).
    fn track_m(&self) -> f64 {
        2.0 * self.cfg.motor.half_track_m
    }

    fn noise(&mut self) -> f64 {
        // xorshift64*: deterministic per seed
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        let r = self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D);
        (r >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }

    /// Advances by `dt_s` to `now_ns` (scenario time `t_s`, None before the scenario started).
    /// `brake_release` is the state of the release line. Returns what the sensors see.
    pub fn step(
        &mut self,
        dt_s: f64,
        now_ns: u64,
        t_s: Option<f64>,
        brake_release: bool,
        out: &mut Vec<CanFrame>,
    ) -> Io {
        let feel = {
            let (v, w) = twist(
                self.truth.wheel_mps[0],
                self.truth.wheel_mps[1],
                self.track_m(),
            );
            Feel {
                transition_over: self.transition_over,
                lever_locked: self.lever_locked,
                odometer_m: self.truth.odometer_m,
                heading_rad: self.truth.theta_rad,
                v_mps: v,
                omega_radps: w,
            }
        };
        let wish = match t_s {
            Some(t) => self.script.wish(t, &feel),
            None => crate::user::Wish {
                gesture: Default::default(),
                goal: Goal::Hold,
                lever_locked: true,
                reset: false,
            },
        };
        self.steps += 1;
        let (standing, sitting) = self.user_moves(dt_s, &wish);
        // Brakes: engaged unless released this instant (the supervisor refreshes the line).
        let brake_engaged = !brake_release;
        self.base_moves(dt_s, now_ns, brake_engaged, standing, sitting, out);
        self.band_reads(dt_s, &wish, brake_engaged, standing, sitting)
    }

    /// The user's transition runs while the script wants one (transition.rs); the
    /// exoskeleton moves. Returns the end-switches (standing, sitting).
    fn user_moves(&mut self, dt_s: f64, wish: &crate::user::Wish) -> (bool, bool) {
        // The user's transition runs while the script wants one (transition.rs): lean, unlock
        // the lever, ride the springs, lock at the end-switch. Otherwise the lever is where
        // the script left it and the trunk rests.
        let goal = match wish.goal {
            Goal::Stand => Some(TransitionGoal::Stand),
            Goal::Sit => Some(TransitionGoal::Sit),
            Goal::Hold => None,
        };
        match (goal, &self.mover) {
            (None, _) => {
                self.mover = None;
                self.transition_over = false;
            }
            (Some(g), None) if !self.transition_over => {
                self.mover = Some(Mover::new(g, &self.user));
                self.rising = g == TransitionGoal::Stand;
            }
            _ => {}
        }
        let act = self.mover.as_mut().map(|m| m.step(dt_s, &self.exo));
        if let Some(a) = act {
            if a.outcome != Outcome::Running {
                self.transition_over = true;
            }
        }
        let mut input = act.map(|a| a.exo_input()).unwrap_or(ExoInput {
            trunk_pitch_rad: self.exo.trunk_pitch_rad(),
            upper_lean_rad: 0.0,
            lever_locked: wish.lever_locked,
        });
        // The lever blocks the gas springs; pulled open by a fault it frees them; a jammed
        // exoskeleton does not move whatever the lever.
        self.lever_locked = input.lever_locked && !self.broken.lever_open;
        input.lever_locked = self.lever_locked || self.broken.jammed;
        self.exo.step(dt_s, &input);
        (self.exo.standing_switch(), self.exo.sitting_switch())
    }

    /// The drives turn the wheels under the brakes and the load; the base moves, and the truth
    /// says where it is and what the user's posture is.
    fn base_moves(
        &mut self,
        dt_s: f64,
        now_ns: u64,
        brake_engaged: bool,
        standing: bool,
        sitting: bool,
        out: &mut Vec<CanFrame>,
    ) {
        // The base carries the device and its user; the slope lies along the start heading,
        // so the base feels it by the cosine of its heading.
        let total_kg = self.cfg.sim.device_mass_kg + self.user_mass_kg();
        let slope = self.cfg.sim.slope_deg.to_radians();
        let along = (slope.tan() * self.truth.theta_rad.cos()).atan();
        for d in self.drives.iter_mut() {
            d.set_load(total_kg, self.cfg.sim.wheel_torque_max_nm, along);
            d.step(
                dt_s,
                now_ns,
                brake_engaged,
                &self.cfg.sim,
                &self.cfg.motor,
                out,
            );
        }
        for (d, stalled) in self.drives.iter_mut().zip(self.broken.stalled) {
            if stalled {
                d.set_speed_mps(0.0);
            }
        }
        let wheel = [self.drives[0].speed_mps(), self.drives[1].speed_mps()];
        let (v, w) = twist(wheel[0], wheel[1], self.track_m());
        let t = &mut self.truth;
        t.x_m += v * t.theta_rad.cos() * dt_s;
        t.y_m += v * t.theta_rad.sin() * dt_s;
        t.theta_rad += w * dt_s;
        t.odometer_m += v.abs() * dt_s;
        t.wheel_mps = wheel;
        t.lever_locked = self.lever_locked;
        t.brake_engaged = brake_engaged;
        t.user_present = !self.broken.gone;
        t.knee_rad = self.exo.knee_rad();
        t.hip_rad = self.exo.hip_rad();
        // the hip-shoulder line, as the study's markers measured the lean
        t.trunk_pitch_rad = self.exo.body().trunk_line_pitch_rad(self.exo.posture());
        t.posture = Some(if standing {
            Posture::Standing
        } else if sitting {
            Posture::Seated
        } else if self.rising {
            Posture::StandingUp
        } else {
            Posture::SittingDown
        });
    }

    /// What the sensors see: the torso band under the user's load, the switches and lines
    /// (with the faults injected into them).
    fn band_reads(
        &mut self,
        dt_s: f64,
        wish: &crate::user::Wish,
        brake_engaged: bool,
        standing: bool,
        sitting: bool,
    ) -> Io {
        // Torso band (band.rs): the strap's preload while the user is on the device, the
        // script's gesture while standing, a calibration prompt's posture in any posture, the
        // forward lean of rising, the lift-off of sitting down, the base's acceleration felt
        // by the upper body; nothing once the user has left.
        let v_base = (self.truth.wheel_mps[0] + self.truth.wheel_mps[1]) / 2.0;
        let accel = (v_base - self.band_v_prev_mps) / dt_s;
        self.band_v_prev_mps = v_base;
        self.truth.accel_mps2 = if accel.is_finite() { accel } else { 0.0 };
        let prompted = self.prompt.step(dt_s);
        let b = &self.broken;
        let posture = self.truth.posture;
        let moving = self.mover.as_ref().map(|m| m.goal());
        let contact = match posture {
            _ if b.gone => Contact::Away,
            _ if prompted.is_some() => Contact::Resting,
            // leaning back to sit down lifts the torso off the band before the knee moves
            _ if moving == Some(TransitionGoal::Sit) => Contact::LeaningBack,
            _ if moving == Some(TransitionGoal::Stand) => Contact::Rising,
            Some(Posture::StandingUp) => Contact::Rising,
            Some(Posture::SittingDown) => Contact::LeaningBack,
            _ => Contact::Resting,
        };
        let gesture = match prompted {
            _ if b.let_go || b.gone => Gesture::default(),
            Some(g) => g,
            None if posture == Some(Posture::Standing) => wish.gesture,
            None => Gesture::default(),
        };
        let load = Load::from_gesture(
            contact,
            &gesture,
            // The shipped region bounds are the study's mean user's; a scripted turn (rotate
            // 1) twists as far as they need. A user with another twist calibrates to it.
            crate::band::DEFAULT_PEAK_TWIST_RAD,
            self.truth.accel_mps2,
        );
        let draws: [f64; CHANNELS] = std::array::from_fn(|_| self.noise());
        let mut draws = draws.into_iter();
        let band = self
            .band
            .step(dt_s, &load, &mut || draws.next().unwrap_or(0.0));
        self.truth.band_force_n = band.torso_n;
        let b = &self.broken;
        let bounce = b.chatter && self.steps.is_multiple_of(8);
        let mut io = Io {
            lever_locked: self.lever_locked,
            standing: standing && !b.standing_open && !bounce,
            sitting: sitting || b.sitting_closed,
            emergency: b.emergency,
            reset: wish.reset,
            brake_engaged: b.brake_feedback.unwrap_or(brake_engaged),
            ..Io::default()
        };
        for (i, slot) in io.channel_mv.iter_mut().enumerate() {
            let mv = band.channel_mv.get(i).copied().unwrap_or(0.0);
            *slot = b.channel_mv.get(i).copied().flatten().unwrap_or(mv);
        }
        self.last_mv = io.channel_mv;
        io
    }
}

fn set<T>(slots: &mut [T], i: usize, v: T) {
    if let Some(slot) = slots.get_mut(i) {
        *slot = v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Step;

    /// Runs the steps for `until_s`; returns when the sitting switch opened and the
    /// standing switch closed (the first time each), and whether the lever was ever open.
    fn run(seed: u64, steps: Vec<Step>, until_s: f64) -> (Plant, Option<f64>, Option<f64>, bool) {
        let mut cfg = Config::default();
        cfg.sim.user_seed = seed;
        let antic = Plant::anticipation(&cfg);
        let mut p = Plant::new(cfg, Script::new(steps, antic));
        let mut out = Vec::new();
        let (mut opened, mut closed, mut unlocked) = (None, None, false);
        let mut k = 0u64;
        while (k as f64) * 0.0025 < until_s {
            let t = k as f64 * 0.0025;
            let io = p.step(0.0025, k * 2_500_000, Some(t), false, &mut out);
            if !io.sitting && opened.is_none() {
                opened = Some(t);
            }
            if io.standing && closed.is_none() {
                closed = Some(t);
                assert!(!io.sitting);
            }
            unlocked |= !io.lever_locked;
            k += 1;
        }
        (p, opened, closed, unlocked)
    }

    #[test]
    fn the_mean_user_stands_up_in_the_studys_time_with_the_lever_unlocked() {
        let (p, opened, closed, unlocked) = run(0, vec![Step::StandUp {}], 20.0);
        let (Some(o), Some(c)) = (opened, closed) else {
            panic!("did not stand up: {opened:?} {closed:?}");
        };
        assert!(
            crate::study::RISE_S.within(c - o, 1.0),
            "rise took {:.2} s",
            c - o
        );
        assert!(unlocked, "rose without unlocking the lever");
        assert!(p.script().done());
        assert!(p.truth().lever_locked);
        assert_eq!(p.truth().posture, Some(Posture::Standing));
    }

    #[test]
    fn the_ci_user_stands_up_and_sits_down_again() {
        let (p, _, closed, _) = run(
            1,
            vec![
                Step::StandUp {},
                Step::Wait { hold_s: 1.0 },
                Step::SitDown {},
            ],
            40.0,
        );
        assert!(closed.is_some());
        assert!(p.script().done());
        assert_eq!(p.truth().posture, Some(Posture::Seated));
        assert!(p.truth().lever_locked);
    }

    #[test]
    fn a_jammed_exoskeleton_does_not_move_and_the_user_gives_up() {
        let mut cfg = Config::default();
        cfg.sim.user_seed = 0;
        let antic = Plant::anticipation(&cfg);
        let mut p = Plant::new(cfg, Script::new(vec![Step::StandUp {}], antic));
        p.broken.jammed = true;
        let mut out = Vec::new();
        for k in 0..(30 * 400u64) {
            let io = p.step(
                0.0025,
                k * 2_500_000,
                Some(k as f64 * 0.0025),
                false,
                &mut out,
            );
            assert!(io.sitting && !io.standing);
        }
        assert!(p.script().done(), "the user never gave up");
        assert!(p.truth().lever_locked);
    }

    #[test]
    fn braked_wheels_do_not_turn() {
        let cfg = Config::default();
        let antic = Plant::anticipation(&cfg);
        let mut p = Plant::new(cfg, Script::new(vec![], antic));
        let mut out = Vec::new();
        for k in 0..400u64 {
            p.step(
                0.0025,
                k * 2_500_000,
                Some(k as f64 * 0.0025),
                false,
                &mut out,
            );
        }
        assert_eq!(p.truth().wheel_mps, [0.0, 0.0]);
        assert!(p.truth().brake_engaged);
    }
}
