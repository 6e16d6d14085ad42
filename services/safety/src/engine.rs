//! The engine that applies [`RULES`]: `(state, inputs, now) -> (state, output)`, pure.
//!
//! One cycle: accept the newest samples (seq/epoch), keep the fresh ones, derive what the
//! rules read ([`Seen`]) beside what the last cycle left ([`Previous`]), evaluate every row,
//! latch and clear by each row's [`Clear`], take the strongest [`Action`], then run the
//! state machine and the speed profile. No rule lives here.

use crate::rules::{mask, Action, Bit, Clear, When, RULES};
use crate::{Inputs, Output};
use qolo_config::SafetyConfig;
use qolo_msg::{DriveMode, Header, Intent, Posture, SafetyState, Switches, WheelState};

/// `ms` milliseconds in nanoseconds.
pub fn ms_ns(ms: f64) -> u64 {
    (ms * 1e6) as u64
}

/// What the rules see this cycle: fresh inputs only, and what follows from them.
#[derive(Debug, Clone, Copy)]
pub struct Seen<'a> {
    /// The supervisor's configuration.
    pub cfg: &'a SafetyConfig,
    /// Now [ns, monotonic].
    pub now_ns: u64,
    /// Fresh switches.
    pub switches: Option<Switches>,
    /// Fresh intent.
    pub intent: Option<Intent>,
    /// Fresh wheel feedback.
    pub wheels: Option<WheelState>,
    /// The wheel feedback had been fresh since its publisher (re)started, before this cycle.
    pub wheels_were_fresh: bool,
    /// A publisher restarted this cycle, or the supervisor itself did not run for longer than
    /// the freshness limit (the motor has been stopping on its own since).
    pub restarted: bool,
    /// Posture after this cycle's switches.
    pub posture: Posture,
    /// Fresh, finite intent within the neutral band.
    pub neutral: bool,
    /// Stamp of the newest intent with torso contact (`drive_pressure >= contact_pressure`).
    pub last_contact_ns: Option<u64>,
    /// What the latch store says.
    pub store: crate::StoreView,
}

impl Seen<'_> {
    /// Fresh switches for which `f` holds (false if the switches are stale).
    pub fn switches_say(&self, f: impl Fn(&Switches) -> bool) -> bool {
        self.switches.as_ref().is_some_and(f)
    }
    /// Fresh intent for which `f` holds (false if the intent is stale).
    pub fn intent_says(&self, f: impl Fn(&Intent) -> bool) -> bool {
        self.intent.as_ref().is_some_and(f)
    }
    /// Fresh wheel feedback for which `f` holds (false if the feedback is stale).
    pub fn wheels_say(&self, f: impl Fn(&WheelState) -> bool) -> bool {
        self.wheels.as_ref().is_some_and(f)
    }
}

/// What the last cycle left: the only memory the rules and the state machine read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Previous {
    /// Supervisor state.
    pub state: SafetyState,
    /// Posture.
    pub posture: Posture,
    /// Commanded forward speed [m/s]; after our own stall, the wheels' (never faster).
    pub v_mps: f64,
    /// Commanded yaw rate [rad/s]; after our own stall, the wheels' (never faster).
    pub omega_radps: f64,
    /// Brake release commanded.
    pub brake_release: bool,
    /// Fault bits latched.
    pub latched: u32,
    /// Inhibit bits reported until the next arming ([`Clear::ReportUntilArmed`]).
    pub reported: u32,
    /// Fault bits that held in the last cycle with fresh switches.
    pub with_switches: u32,
    /// The reset input as last seen fresh (false if not).
    pub reset: bool,
    /// The strongest action of the stop in progress ([`Action::Allow`] if none).
    pub stop: Action,
    /// Since when the intent is neutral, while arming.
    pub neutral_since_ns: Option<u64>,
    /// Stamp of the newest intent with torso contact.
    pub last_contact_ns: Option<u64>,
    /// Per row of [`RULES`]: since when its condition holds ([`When::For`] rows).
    pub since: [Option<u64>; RULES.len()],
}

impl Previous {
    /// Moving: any speed commanded. A stop runs, and the brakes stay released, until the
    /// command is exactly zero: stepping to zero from inside the neutral band would break the
    /// deceleration limit.
    pub fn moving(&self) -> bool {
        self.v_mps != 0.0 || self.omega_radps != 0.0
    }
    /// Commanded beyond the neutral band: driving, not the last of a stop that the band lets
    /// run out.
    pub fn beyond_neutral(&self, c: &SafetyConfig) -> bool {
        self.v_mps.abs() > c.neutral_v_mps || self.omega_radps.abs() > c.neutral_omega_radps
    }
    /// Engaged in a drive: armed or stopping, the brakes released.
    pub fn engaged(&self) -> bool {
        matches!(self.state, SafetyState::Armed | SafetyState::Stopping)
    }
}

impl Default for Previous {
    fn default() -> Previous {
        Previous {
            state: SafetyState::Inhibited,
            posture: Posture::Unknown,
            v_mps: 0.0,
            omega_radps: 0.0,
            brake_release: false,
            latched: 0,
            reported: 0,
            with_switches: 0,
            reset: false,
            stop: Action::Allow,
            neutral_since_ns: None,
            last_contact_ns: None,
            since: [None; RULES.len()],
        }
    }
}

/// What the core remembers of one input stream.
#[derive(Debug, Clone, Copy, Default)]
struct Stream<T> {
    /// The newest accepted sample.
    last: Option<T>,
    /// The stream was fresh at some point since its publisher (re)started.
    was_fresh: bool,
}

/// Outcome of offering a sample to a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Accept {
    /// Nothing new.
    Same,
    /// A newer sample from the same publisher.
    Newer,
    /// A sample from a new publisher (epoch changed) after an earlier one.
    Restarted,
}

fn header_of<T: qolo_msg::Topic>(m: &T) -> &Header {
    m.header()
}

impl<T: qolo_msg::Topic + Copy> Stream<T> {
    fn offer(&mut self, sample: Option<&T>) -> Accept {
        let Some(new) = sample else {
            return Accept::Same;
        };
        let n = *header_of(new);
        let verdict = match self.last.as_ref().map(header_of) {
            None => Accept::Newer,
            Some(old) if old.epoch != n.epoch => Accept::Restarted,
            Some(old) if n.seq > old.seq => Accept::Newer,
            // The same sample again, or an older one: it proves nothing about now.
            Some(_) => return Accept::Same,
        };
        if verdict == Accept::Restarted {
            self.was_fresh = false;
        }
        self.last = Some(*new);
        verdict
    }

    /// The newest sample if it is fresh at `now_ns`.
    fn fresh(&mut self, now_ns: u64, stale_ns: u64) -> Option<T> {
        let s = self.last?;
        let stamp = header_of(&s).stamp_ns;
        // A stamp from the future (clock mismatch) is as bad as a stale one.
        let fresh = stamp <= now_ns && now_ns - stamp <= stale_ns;
        self.was_fresh |= fresh;
        fresh.then_some(s)
    }
}

/// The supervisor's whole state between cycles.
#[derive(Debug, Clone, Default)]
pub struct State {
    last_ns: Option<u64>,
    switches: Stream<Switches>,
    intent: Stream<Intent>,
    wheels: Stream<WheelState>,
    /// What the rules read of the last cycle.
    pub prev: Previous,
}

/// Moves `x` toward `target` by at most `step` (step >= 0).
fn approach(x: f64, target: f64, step: f64) -> f64 {
    if x < target {
        (x + step).min(target)
    } else {
        (x - step).max(target)
    }
}

/// `since` held for at least `for_ns` at `now_ns`.
fn held(since: Option<u64>, now_ns: u64, for_ns: u64) -> bool {
    since.is_some_and(|s| now_ns.saturating_sub(s) >= for_ns)
}

/// Keeps the start of a condition while it holds; forgets it when it ends.
fn track(since: Option<u64>, holds: bool, now_ns: u64) -> Option<u64> {
    if holds {
        since.or(Some(now_ns))
    } else {
        None
    }
}

/// Posture after switches `s`, coming from `was` (paper stages 1 to 5).
fn posture_after(was: Posture, s: &Switches) -> Posture {
    match (s.standing, s.sitting, was) {
        (true, false, _) => Posture::Standing,
        (false, true, _) => Posture::Seated,
        (false, false, Posture::Standing | Posture::SittingDown) => Posture::SittingDown,
        (false, false, Posture::Seated | Posture::StandingUp) => Posture::StandingUp,
        (_, _, _) => Posture::Unknown,
    }
}

/// What the rows decided this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Verdict {
    /// Inhibit bits reported.
    inhibit: u32,
    /// Fault bits whose condition holds.
    active: u32,
    /// Fault bits latched after this cycle.
    latched: u32,
    /// The strongest action of the rows that hold.
    strongest: Action,
}

/// Evaluates every row of [`RULES`]; updates `next.since`.
fn judge(s: &Seen, p: &Previous, next: &mut Previous, reset_rose: bool) -> Verdict {
    let mut holds = [false; RULES.len()];
    for ((rule, h), since) in RULES
        .iter()
        .zip(holds.iter_mut())
        .zip(next.since.iter_mut())
    {
        *h = match rule.when {
            When::Now(cond) => cond(s, p),
            When::For(cond, hold) => {
                *since = track(*since, cond(s, p), s.now_ns);
                held(*since, s.now_ns, hold(s.cfg))
            }
            When::AnyLatched => false,
        };
    }
    let bits = |fault: bool| {
        RULES
            .iter()
            .zip(holds)
            .filter(|(r, h)| *h && matches!(r.bit, Bit::Fault(_)) == fault)
            .fold(0, |m, (r, _)| m | r.bit.mask())
    };
    let active = bits(true);
    let latching = mask(true, Some(Clear::ResetAtRest))
        | if p.engaged() {
            mask(true, Some(Clear::ResetAtRestIfEngaged))
        } else {
            0
        };
    let mut latched = p.latched | (active & latching);
    if reset_rose && s.neutral && active == 0 {
        latched = 0;
    }
    for (rule, h) in RULES.iter().zip(holds.iter_mut()) {
        if matches!(rule.when, When::AnyLatched) {
            *h = latched != 0;
        }
    }
    let strongest = RULES
        .iter()
        .zip(holds)
        .filter(|(_, h)| *h)
        .map(|(r, _)| r.action)
        .max()
        .unwrap_or(Action::Allow);
    // A waiting row is reported only while it is the one reason: nothing stronger holds.
    let shown = RULES
        .iter()
        .zip(holds)
        .filter(|(r, h)| *h && matches!(r.bit, Bit::Inhibit(_)))
        .filter(|(r, _)| r.action != Action::Inhibit || strongest <= Action::Inhibit)
        .fold(0, |m, (r, _)| m | r.bit.mask());
    Verdict {
        inhibit: shown | p.reported,
        active,
        latched,
        strongest,
    }
}

/// One cycle at `now_ns`: the next state and what to command.
pub fn step(cfg: &SafetyConfig, state: &State, inputs: &Inputs, now_ns: u64) -> (State, Output) {
    let mut next = state.clone();
    let dt_s = match state.last_ns {
        // A long gap (or a clock going backwards) must not turn into a large speed step.
        Some(last) => (now_ns.saturating_sub(last) as f64 * 1e-9).min(0.01),
        None => 0.0,
    };
    let stale_ns = ms_ns(cfg.stale_ms);
    // We ourselves did not run for longer than the freshness limit (SIGSTOP, a stall): the
    // motor has been stopping on its own since. Our old speed is void.
    let stalled = state
        .last_ns
        .is_some_and(|last| now_ns.saturating_sub(last) > stale_ns);
    next.last_ns = Some(now_ns);
    let restarted = [
        next.switches.offer(inputs.switches.as_ref()),
        next.intent.offer(inputs.intent.as_ref()),
        next.wheels.offer(inputs.wheels.as_ref()),
    ]
    .contains(&Accept::Restarted)
        || stalled;

    let wheels_were_fresh = next.wheels.was_fresh;
    let switches = next.switches.fresh(now_ns, stale_ns);
    let intent = next.intent.fresh(now_ns, stale_ns);
    let wheels = next.wheels.fresh(now_ns, stale_ns);
    let mut p = state.prev;
    if stalled {
        // Take the speed the wheels really have (never more than we last commanded): the
        // stop continues from there, not from a speed the wheels no longer have.
        let measured = wheels
            .map(|w| (w.measured_v_mps, w.measured_omega_radps))
            .filter(|(v, w)| v.is_finite() && w.is_finite())
            .unwrap_or((0.0, 0.0));
        let toward_zero = |old: f64, real: f64| real.clamp(old.min(0.0), old.max(0.0));
        p.v_mps = toward_zero(p.v_mps, measured.0);
        p.omega_radps = toward_zero(p.omega_radps, measured.1);
    }
    let neutral = intent.is_some_and(|i| {
        i.v_mps.abs() <= cfg.neutral_v_mps && i.omega_radps.abs() <= cfg.neutral_omega_radps
    });
    let seen = Seen {
        cfg,
        now_ns,
        switches,
        intent,
        wheels,
        wheels_were_fresh,
        restarted,
        posture: switches.map_or(p.posture, |s| posture_after(p.posture, &s)),
        neutral,
        last_contact_ns: intent
            .filter(|i| i.drive_pressure >= cfg.contact_pressure)
            // the sample's own time: absence is counted from the last touch itself
            .map(|i| i.header.stamp_ns)
            .or(p.last_contact_ns),
        store: inputs.store,
    };
    let reset_rose = seen.switches_say(|sw| sw.reset) && !p.reset;
    let mut n = p;
    let v = judge(&seen, &p, &mut n, reset_rose);
    let permitted = v.strongest < Action::ControlledStop;

    let (st, neutral_since) = transition(cfg, &p, permitted, neutral, v.strongest, now_ns);
    let reported = mask(false, Some(Clear::ReportUntilArmed)) & v.inhibit;
    n.reported = if st == SafetyState::Armed {
        0
    } else {
        reported
    };
    let inhibit_bits = if st == SafetyState::Armed {
        v.inhibit & !mask(false, Some(Clear::ReportUntilArmed))
    } else {
        v.inhibit
    };
    n.stop = if st == SafetyState::Stopping {
        p.stop.max(v.strongest)
    } else {
        Action::Allow
    };

    let target = next.intent.last.filter(|_| !neutral);
    let (v_mps, omega_radps, mode) = command(cfg, st, &p, n.stop, target.as_ref(), dt_s);
    let brake_release = matches!(st, SafetyState::Armed | SafetyState::Stopping);

    n.state = st;
    n.posture = seen.posture;
    n.v_mps = v_mps;
    n.omega_radps = omega_radps;
    n.brake_release = brake_release;
    n.latched = v.latched;
    if switches.is_some() {
        n.with_switches = v.active;
    }
    n.reset = seen.switches_say(|sw| sw.reset);
    n.neutral_since_ns = neutral_since;
    n.last_contact_ns = seen.last_contact_ns;
    next.prev = n;

    let out = Output {
        v_mps,
        omega_radps,
        mode,
        brake_release,
        state: st,
        posture: seen.posture,
        inhibit: inhibit_bits,
        active_faults: v.active,
        latched_faults: v.latched,
        origin_ns: next.intent.last.map(|i| i.header.origin_ns).unwrap_or(0),
    };
    (next, out)
}

/// The supervisor's next state, and since when the intent has been neutral (for arming).
fn transition(
    cfg: &SafetyConfig,
    p: &Previous,
    permitted: bool,
    neutral: bool,
    strongest: Action,
    now_ns: u64,
) -> (SafetyState, Option<u64>) {
    let moving = p.moving();
    match p.state {
        // A stop, once begun, runs to standstill: permissions regained mid-stop do not resume
        // motion (re-arming needs neutral intent held again).
        SafetyState::Stopping if moving => (SafetyState::Stopping, p.neutral_since_ns),
        SafetyState::Armed if !permitted && moving => (SafetyState::Stopping, p.neutral_since_ns),
        SafetyState::Armed if permitted => (SafetyState::Armed, p.neutral_since_ns),
        SafetyState::Armed | SafetyState::Stopping => (SafetyState::Inhibited, None),
        SafetyState::Inhibited | SafetyState::Arming if !permitted => {
            (SafetyState::Inhibited, None)
        }
        SafetyState::Inhibited | SafetyState::Arming => {
            let since = track(p.neutral_since_ns, neutral, now_ns);
            let hold_ns = (cfg.neutral_hold_s * 1e9) as u64;
            if held(since, now_ns, hold_ns) && strongest == Action::Allow {
                (SafetyState::Armed, since)
            } else {
                (SafetyState::Arming, since)
            }
        }
    }
}

/// What state `st` commands: armed, the intent (`target`, none when neutral) within the
/// limits and the acceleration; stopping, a ramp to zero at the stop's deceleration; else
/// nothing.
fn command(
    c: &SafetyConfig,
    st: SafetyState,
    p: &Previous,
    stop: Action,
    target: Option<&Intent>,
    dt_s: f64,
) -> (f64, f64, DriveMode) {
    match st {
        SafetyState::Armed => {
            // Neutral intent means stop: the band must not leave a creeping residue.
            let (tv, tw) = target
                .map(|i| {
                    (
                        i.v_mps.clamp(-c.v_back_mps, c.v_max_mps),
                        i.omega_radps.clamp(-c.omega_max_radps, c.omega_max_radps),
                    )
                })
                .unwrap_or((0.0, 0.0));
            (
                approach(p.v_mps, tv, c.a_max_mps2 * dt_s),
                approach(p.omega_radps, tw, c.alpha_max_radps2 * dt_s),
                DriveMode::Drive,
            )
        }
        SafetyState::Stopping => {
            // Every stopping cycle slows down, even one that comes without elapsed time.
            let dt = dt_s.max(1e-4);
            let quick = stop == Action::QuickStop;
            let (a, alpha) = if quick {
                let k = c.quick_stop_mps2 / c.a_stop_mps2;
                (c.quick_stop_mps2, c.alpha_stop_radps2 * k)
            } else {
                (c.a_stop_mps2, c.alpha_stop_radps2)
            };
            (
                approach(p.v_mps, 0.0, a * dt),
                approach(p.omega_radps, 0.0, alpha * dt),
                if quick {
                    DriveMode::QuickStop
                } else {
                    DriveMode::ControlledStop
                },
            )
        }
        SafetyState::Inhibited | SafetyState::Arming => (0.0, 0.0, DriveMode::Disabled),
    }
}
