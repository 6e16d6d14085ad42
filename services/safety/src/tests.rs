//! Scripted scenarios with time passed in (PX4 style), an exhaustive table over the discrete
//! inputs in every state, and property tests of the invariants over random input sequences.

use super::*;
use proptest::prelude::*;
use qolo_config::SafetyConfig;
use qolo_msg::{
    DriveMode, DriveState, Header, Intent, Posture, SafetyState, Switches, Wheel, WheelState,
    INTENT_AMBIGUOUS, INTENT_INPUT_INVALID,
};

const PERIOD: u64 = 2_500_000;
const T0: u64 = 1_000_000_000;

/// What the world looks like in one cycle; `Feed` turns it into messages with headers.
#[derive(Debug, Clone, Copy)]
struct World {
    standing: bool,
    sitting: bool,
    lever: bool,
    emergency: bool,
    reset: bool,
    /// The brake feedback follows the command (false: it reads the opposite).
    brake_ok: bool,
    v: f64,
    w: f64,
    intent_flags: u8,
    drive_pressure: f64,
    drive_fault: bool,
    bus_state: u8,
    /// A frame with the motor's own id was seen on the bus.
    spoofing: bool,
    /// Measured wheel speed: follows the command (true) or stays at zero.
    wheels_follow: bool,
    /// What the latch store says.
    store: StoreView,
}

impl World {
    fn standing(v: f64) -> World {
        World {
            standing: true,
            sitting: false,
            lever: true,
            emergency: false,
            reset: false,
            brake_ok: true,
            v,
            w: 0.0,
            intent_flags: 0,
            drive_pressure: 200.0,
            drive_fault: false,
            bus_state: 0,
            spoofing: false,
            wheels_follow: true,
            store: StoreView::default(),
        }
    }
    fn seated() -> World {
        World {
            standing: false,
            sitting: true,
            ..World::standing(0.0)
        }
    }
}

/// Publishes the world as the three streams would: seq +1 per message, one epoch per
/// publisher start.
#[derive(Debug, Clone)]
struct Feed {
    seq: [u64; 3],
    epoch: [u64; 3],
    /// What the supervisor last commanded (the brake feedback and the wheels follow it).
    last: Option<Output>,
}

impl Feed {
    fn new() -> Feed {
        Feed {
            seq: [0; 3],
            epoch: [11, 22, 33],
            last: None,
        }
    }

    fn header(&mut self, k: usize, stamp_ns: u64) -> Header {
        let seq = self.seq.get_mut(k).map(|s| {
            *s += 1;
            *s
        });
        Header {
            seq: seq.unwrap_or(0),
            epoch: self.epoch.get(k).copied().unwrap_or(0),
            stamp_ns,
            origin_ns: stamp_ns,
        }
    }

    /// Inputs for world `w` with each stream's sample stamped `ages` before `now`.
    fn inputs(&mut self, w: &World, now: u64, ages: [u64; 3]) -> Inputs {
        let [sa, ia, wa] = ages.map(|a| now.saturating_sub(a));
        let released = self.last.is_some_and(|o| o.brake_release);
        let v = self.last.map(|o| o.v_mps).unwrap_or(0.0);
        let switches = Switches {
            header: self.header(0, sa),
            lever_locked: w.lever,
            standing: w.standing,
            sitting: w.sitting,
            reset: w.reset,
            emergency: w.emergency,
            brake_engaged: if w.brake_ok { !released } else { released },
            ..Switches::default()
        };
        let intent = Intent {
            header: self.header(1, ia),
            v_mps: w.v,
            omega_radps: w.w,
            drive_pressure: w.drive_pressure,
            flags: w.intent_flags,
            ..Intent::default()
        };
        let wheel = Wheel {
            commanded_mps: v,
            measured_mps: if w.wheels_follow { v } else { 0.0 },
            drive_state: if w.drive_fault {
                DriveState::Fault as u8
            } else {
                DriveState::Enabled as u8
            },
            fault: w.drive_fault,
            ..Wheel::default()
        };
        let wheels = WheelState {
            header: self.header(2, wa),
            wheel: [wheel; 2],
            measured_v_mps: wheel.measured_mps,
            measured_omega_radps: 0.0,
            bus_state: w.bus_state,
            spoofing: w.spoofing,
            ..WheelState::default()
        };
        Inputs {
            switches: Some(switches),
            intent: Some(intent),
            wheels: Some(wheels),
            store: w.store,
        }
    }

    fn step(&mut self, s: &mut Supervisor, w: &World, now: u64) -> Output {
        let inputs = self.inputs(w, now, [0; 3]);
        let out = s.step(&inputs, now);
        self.last = Some(out);
        out
    }
}

/// Runs `n` periods of world `w` from `t`; returns the last output and the time after.
fn run(s: &mut Supervisor, f: &mut Feed, w: &World, t: u64, n: u64) -> (Output, u64) {
    let mut out = f.step(s, w, t);
    for k in 1..n {
        out = f.step(s, w, t + k * PERIOD);
    }
    (out, t + n * PERIOD)
}

fn cfg() -> SafetyConfig {
    SafetyConfig::default()
}

fn armed() -> (Supervisor, Feed, u64) {
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let (out, t) = run(&mut s, &mut f, &World::standing(0.0), T0, 220); // 0.55 s neutral
    assert_eq!(out.state, SafetyState::Armed);
    (s, f, t)
}

/// Armed and moving at about 0.4 m/s.
fn driving() -> (Supervisor, Feed, u64) {
    let (mut s, mut f, t) = armed();
    let (out, t) = run(&mut s, &mut f, &World::standing(0.4), t, 400);
    assert!((out.v_mps - 0.4).abs() < 1e-9, "{out:?}");
    (s, f, t)
}

fn names(out: &Output) -> (Vec<&'static str>, Vec<&'static str>) {
    (
        inhibit_names(out.inhibit).collect(),
        fault_names(out.latched_faults).collect(),
    )
}

/// Steps world `w` from a moving supervisor until it stands still; returns the time it took
/// [s], asserting a stop (never drive) on every cycle and brakes engaged at the end.
fn stop_time(s: &mut Supervisor, f: &mut Feed, w: &World, mut t: u64) -> (f64, Output) {
    let t_start = t;
    let mut prev = f.last.map(|o| o.v_mps).unwrap_or(0.0);
    for _ in 0..2000 {
        let out = f.step(s, w, t);
        t += PERIOD;
        if out.v_mps == 0.0 && out.state == SafetyState::Inhibited {
            assert!(!out.brake_release);
            return ((t - t_start) as f64 * 1e-9, out);
        }
        assert!(
            matches!(out.mode, DriveMode::ControlledStop | DriveMode::QuickStop),
            "{out:?}"
        );
        assert!(
            out.v_mps < prev,
            "slows down every cycle: {} -> {}",
            prev,
            out.v_mps
        );
        prev = out.v_mps;
    }
    panic!("never stopped");
}

#[test]
fn starts_inhibited_with_brakes_engaged() {
    let mut s = Supervisor::new(cfg());
    let out = s.step(&Inputs::default(), 1_000);
    assert_eq!(out.state, SafetyState::Inhibited);
    assert!(!out.brake_release);
    assert_eq!((out.v_mps, out.mode), (0.0, DriveMode::Disabled));
    let (why, _) = names(&out);
    assert_eq!(why, ["switches_stale", "intent_stale", "wheels_stale"]);
}

#[test]
fn arms_only_after_neutral_is_held_for_the_hold_time() {
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let (out, t) = run(&mut s, &mut f, &World::standing(0.0), T0, 199); // 0.495 s
    assert_eq!(out.state, SafetyState::Arming);
    assert!(!out.brake_release);
    let out = f.step(&mut s, &World::standing(0.0), t + PERIOD);
    assert_eq!(out.state, SafetyState::Armed);
    assert!(out.brake_release);
}

#[test]
fn leaning_at_power_up_never_arms_and_says_why() {
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let (out, t) = run(&mut s, &mut f, &World::standing(0.5), T0, 2000); // 5 s leaning
    assert_eq!((out.state, out.v_mps), (SafetyState::Arming, 0.0));
    assert!(!out.brake_release);
    assert_eq!(names(&out).0, ["await_neutral"]);
    // relaxing arms after the hold, from zero
    let (out, t) = run(&mut s, &mut f, &World::standing(0.0), t, 201);
    assert_eq!(out.state, SafetyState::Armed);
    let out = f.step(&mut s, &World::standing(0.5), t);
    assert!(out.v_mps > 0.0 && out.v_mps <= cfg().a_max_mps2 * 0.0025 + 1e-12);
}

#[test]
fn follows_the_intent_within_the_acceleration_and_speed_limits() {
    let (mut s, mut f, t) = armed();
    let c = cfg();
    let out = f.step(&mut s, &World::standing(5.0), t);
    assert!((out.v_mps - c.a_max_mps2 * 0.0025).abs() < 1e-12);
    let (out, t) = run(&mut s, &mut f, &World::standing(5.0), t + PERIOD, 2000);
    assert_eq!(out.v_mps, c.v_max_mps);
    let mut back = World::standing(-5.0);
    back.w = 9.0;
    let (out, _) = run(&mut s, &mut f, &back, t, 3000);
    assert_eq!(
        (out.v_mps, out.omega_radps),
        (-c.v_back_mps, c.omega_max_radps)
    );
}

#[test]
fn each_lost_permission_stops_at_a_stop_and_never_resumes_by_itself() {
    let c = cfg();
    let cases: Vec<(&str, World, u32)> = vec![
        (
            "not standing",
            World {
                standing: false,
                ..World::standing(0.4)
            },
            inhibit::NOT_STANDING,
        ),
        (
            "sitting",
            World {
                sitting: true,
                ..World::standing(0.4)
            },
            inhibit::SITTING,
        ),
        (
            "ambiguous",
            World {
                intent_flags: INTENT_AMBIGUOUS,
                ..World::standing(0.4)
            },
            inhibit::INTENT_AMBIGUOUS,
        ),
        (
            "not finite",
            World::standing(f64::NAN),
            inhibit::INTENT_AMBIGUOUS,
        ),
        (
            "user absent",
            World {
                drive_pressure: 0.0,
                ..World::standing(0.4)
            },
            inhibit::USER_ABSENT,
        ),
    ];
    for (what, w, bit) in cases {
        let (mut s, mut f, mut t) = driving();
        if what == "user absent" {
            // noticed only after user_absent_s of no contact; driving on until then
            let n = (c.user_absent_s / 0.0025) as u64 - 1;
            let (out, t_after) = run(&mut s, &mut f, &w, t, n);
            assert_eq!(out.mode, DriveMode::Drive);
            t = t_after;
        }
        let (took, out) = stop_time(&mut s, &mut f, &w, t);
        let expect = 0.4 / c.a_stop_mps2;
        assert!(
            (took - expect).abs() < 0.01,
            "{what}: {took} s vs {expect} s"
        );
        assert_ne!(
            out.inhibit & bit,
            0,
            "{what}: the status says why: {:?}",
            names(&out)
        );
        // the permission returns while the user still leans: nothing moves
        let (out, _) = run(
            &mut s,
            &mut f,
            &World::standing(0.4),
            t + 1_000_000_000 * 3,
            1000,
        );
        assert_eq!(out.v_mps, 0.0, "{what}");
        assert_ne!(out.state, SafetyState::Armed, "{what}");
    }
}

#[test]
fn the_emergency_input_stops_at_the_quick_stop_rate() {
    let (mut s, mut f, t) = driving();
    let w = World {
        emergency: true,
        ..World::standing(0.4)
    };
    let out = f.step(&mut s, &w, t);
    assert_eq!(out.mode, DriveMode::QuickStop);
    let (took, _) = stop_time(&mut s, &mut f, &w, t + PERIOD);
    assert!(
        (took + 0.0025 - 0.4 / cfg().quick_stop_mps2).abs() < 0.01,
        "{took}"
    );
}

#[test]
fn stale_inputs_decelerate_in_the_same_cycle() {
    for k in 0..3 {
        let (mut s, mut f, t) = driving();
        let mut ages = [0; 3];
        if let Some(a) = ages.get_mut(k) {
            *a = 10_000_001;
        }
        let inputs = f.inputs(&World::standing(0.4), t, ages);
        let out = s.step(&inputs, t);
        assert_eq!(out.mode, DriveMode::ControlledStop, "stream {k}");
        assert!(out.v_mps < 0.4, "stream {k}");
    }
}

#[test]
fn a_repeated_or_older_sample_refreshes_nothing() {
    let (mut s, mut f, t) = driving();
    let inputs = f.inputs(&World::standing(0.4), t, [0; 3]);
    let out = s.step(&inputs, t);
    assert_eq!(out.state, SafetyState::Armed);
    // the same samples again every period, their stamps re-written: they go stale all the
    // same once the first copy is older than the limit
    let mut out = None;
    for k in 1..=5 {
        let now = t + k * PERIOD;
        let mut again = inputs;
        if let Some(i) = again.intent.as_mut() {
            i.header.stamp_ns = now;
        }
        out = Some(s.step(&again, now));
    }
    let out = out.unwrap_or_else(|| panic!("no step"));
    assert_ne!(out.inhibit & inhibit::INTENT_STALE, 0);
    assert_eq!(out.mode, DriveMode::ControlledStop);
}

#[test]
fn a_stamp_from_the_future_is_stale() {
    let (mut s, mut f, t) = driving();
    let mut inputs = f.inputs(&World::standing(0.4), t, [0; 3]);
    if let Some(i) = inputs.intent.as_mut() {
        i.header.stamp_ns = t + 1;
    }
    let out = s.step(&inputs, t);
    assert_ne!(out.inhibit & inhibit::INTENT_STALE, 0);
}

#[test]
fn a_restarted_publisher_stops_and_its_first_samples_do_not_re_arm() {
    for k in 0..3 {
        let (mut s, mut f, t) = driving();
        if let Some(e) = f.epoch.get_mut(k) {
            *e += 1000;
        }
        let out = f.step(&mut s, &World::standing(0.4), t);
        assert_eq!(out.mode, DriveMode::ControlledStop, "stream {k}");
        assert_ne!(out.inhibit & inhibit::INPUT_RESTARTED, 0, "stream {k}");
        let (took, out) = stop_time(&mut s, &mut f, &World::standing(0.4), t + PERIOD);
        assert!(took < 0.45, "{took}");
        assert_ne!(out.inhibit & inhibit::INPUT_RESTARTED, 0);
        let (out, t) = run(&mut s, &mut f, &World::standing(0.4), t + PERIOD * 200, 400);
        assert_eq!((out.state, out.v_mps), (SafetyState::Arming, 0.0));
        let (out, _) = run(&mut s, &mut f, &World::standing(0.0), t, 201);
        assert_eq!(out.state, SafetyState::Armed, "re-arms after neutral");
        assert_eq!(out.inhibit, 0);
    }
}

#[test]
fn after_its_own_stall_it_stops_from_the_speed_the_wheels_really_have() {
    let (mut s, mut f, t) = driving();
    // frozen for 200 ms: meanwhile the motor's watchdog slowed the wheels to 0.1 m/s
    let t = t + 200_000_000;
    let mut inputs = f.inputs(&World::standing(0.4), t, [0; 3]);
    if let Some(w) = inputs.wheels.as_mut() {
        w.measured_v_mps = 0.1;
    }
    let out = s.step(&inputs, t);
    assert_eq!(out.mode, DriveMode::ControlledStop, "{out:?}");
    assert!(out.v_mps <= 0.1 && out.v_mps > 0.09, "{out:?}");
    assert_ne!(out.inhibit & inhibit::INPUT_RESTARTED, 0);
    // and it never resumes by itself while the user leans
    let (out, _) = run(&mut s, &mut f, &World::standing(0.4), t + PERIOD, 400);
    assert_eq!((out.state, out.v_mps), (SafetyState::Arming, 0.0));
}

#[test]
fn an_invalid_torso_channel_at_rest_withholds_motion_without_latching() {
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let bad = World {
        intent_flags: INTENT_INPUT_INVALID,
        ..World::standing(0.0)
    };
    let (out, t) = run(&mut s, &mut f, &bad, T0, 400);
    assert_eq!((out.state, out.latched_faults), (SafetyState::Inhibited, 0));
    assert_eq!(out.active_faults, fault::TORSO_CHANNEL_INVALID);
    let (out, _) = run(&mut s, &mut f, &World::standing(0.0), t, 201);
    assert_eq!(out.state, SafetyState::Armed);
}

#[test]
fn a_clock_going_backwards_makes_no_speed_step() {
    let (mut s, mut f, t) = driving();
    let out = f.step(&mut s, &World::standing(1.0), t - 5 * PERIOD);
    // samples stamped at the new `now` are fresh; the step has no elapsed time
    assert!((out.v_mps - 0.4).abs() < 1e-12, "{out:?}");
}

/// Drives into fault `what`, checks it is named, latched and stops the device, and that only
/// the reset input with neutral intent and the condition gone clears it.
fn latches(what: &str, bad: World, expect: u32, after_s: f64) {
    let (mut s, mut f, t) = driving();
    let mut t = t;
    let mut first = None;
    for k in 0..2000u64 {
        let out = f.step(&mut s, &bad, t);
        t += PERIOD;
        if out.latched_faults & expect != 0 {
            first = Some(k as f64 * 0.0025);
            assert_ne!(out.mode, DriveMode::Drive, "{what}");
            assert!(
                out.v_mps < 0.4,
                "{what}: decelerates in the cycle it is found"
            );
            break;
        }
    }
    let first = first.unwrap_or(f64::NAN);
    assert!(
        (first - after_s).abs() < 0.004,
        "{what}: found after {first} s, expected {after_s} s"
    );
    // stop, then the condition goes away and the user relaxes: still latched
    let (_, out) = stop_time(&mut s, &mut f, &bad, t);
    assert_eq!(
        fault_names(out.latched_faults & expect).count(),
        1,
        "{what}"
    );
    let (out, t) = run(
        &mut s,
        &mut f,
        &World::standing(0.0),
        t + PERIOD * 1000,
        1000,
    );
    assert_eq!(out.state, SafetyState::Inhibited, "{what}");
    assert_ne!(out.inhibit & inhibit::FAULT_LATCHED, 0, "{what}");
    // reset while leaning: refused
    let leaning_reset = World {
        reset: true,
        ..World::standing(0.4)
    };
    let (out, t) = run(&mut s, &mut f, &leaning_reset, t, 10);
    assert_ne!(
        out.latched_faults & expect,
        0,
        "{what}: reset with lean must not clear"
    );
    // reset held down while relaxing: no rising edge, no clear
    let held_reset = World {
        reset: true,
        ..World::standing(0.0)
    };
    let (out, t) = run(&mut s, &mut f, &held_reset, t, 10);
    assert_ne!(
        out.latched_faults & expect,
        0,
        "{what}: a held reset is no new press"
    );
    // release, press while neutral: cleared, then arming needs the hold again
    let (_, t) = run(&mut s, &mut f, &World::standing(0.0), t, 4);
    let out = f.step(&mut s, &held_reset, t);
    assert_eq!(out.latched_faults, 0, "{what}");
    assert_eq!(out.state, SafetyState::Arming, "{what}");
    let (out, _) = run(&mut s, &mut f, &World::standing(0.0), t + PERIOD, 201);
    assert_eq!(out.state, SafetyState::Armed, "{what}");
}

#[test]
fn contradictions_are_latched_faults() {
    let c = cfg();
    latches(
        "both end-switches",
        World {
            sitting: true,
            ..World::standing(0.4)
        },
        fault::BOTH_END_SWITCHES,
        0.0,
    );
    latches(
        "standing lost with the lever locked",
        World {
            standing: false,
            ..World::standing(0.4)
        },
        fault::STANDING_LOST_LOCKED,
        0.0,
    );
    latches(
        "lever unlocked while moving",
        World {
            lever: false,
            ..World::standing(0.4)
        },
        fault::LEVER_UNLOCKED_MOVING,
        0.0,
    );
    latches(
        "brake feedback contradicts the command",
        World {
            brake_ok: false,
            ..World::standing(0.4)
        },
        fault::BRAKE_MISMATCH,
        c.brake_mismatch_ms * 1e-3,
    );
    latches(
        "wheels not following",
        World {
            wheels_follow: false,
            ..World::standing(0.4)
        },
        fault::WHEEL_DIVERGENCE,
        c.wheel_divergence_ms * 1e-3,
    );
    latches(
        "drive fault",
        World {
            drive_fault: true,
            ..World::standing(0.4)
        },
        fault::DRIVE_FAULT,
        0.0,
    );
    latches(
        "bus off",
        World {
            bus_state: 3,
            ..World::standing(0.4)
        },
        fault::CAN_BUS,
        0.0,
    );
    latches(
        "someone speaks with the motor's ids",
        World {
            spoofing: true,
            ..World::standing(0.4)
        },
        fault::CAN_SPOOFED,
        0.0,
    );
    latches(
        "torso channel invalid",
        World {
            intent_flags: INTENT_INPUT_INVALID,
            ..World::standing(0.4)
        },
        fault::TORSO_CHANNEL_INVALID,
        0.0,
    );
}

#[test]
fn neither_end_switch_for_longer_than_a_transition_is_a_fault() {
    let c = cfg();
    let mut s = Supervisor::new(c.clone());
    let mut f = Feed::new();
    let (_, t) = run(&mut s, &mut f, &World::seated(), T0, 100);
    let between = World {
        sitting: false,
        standing: false,
        lever: false,
        ..World::seated()
    };
    let n = (c.max_transition_s / 0.0025) as u64;
    let (out, t) = run(&mut s, &mut f, &between, t, n - 1);
    assert_eq!(out.latched_faults, 0);
    assert_eq!(out.posture, Posture::StandingUp);
    let out = f.step(&mut s, &between, t + PERIOD);
    assert_eq!(
        fault_names(out.latched_faults).collect::<Vec<_>>(),
        ["transition_too_long"]
    );
}

#[test]
fn wheel_feedback_going_stale_is_a_fault_but_not_before_it_was_ever_fresh() {
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let mut t = T0;
    for _ in 0..400 {
        let inputs = f.inputs(&World::standing(0.0), t, [0, 0, 50_000_000]);
        let out = s.step(&inputs, t);
        assert_eq!(out.latched_faults, 0);
        assert_ne!(out.inhibit & inhibit::WHEELS_STALE, 0);
        t += PERIOD;
    }
    let (mut s, mut f, t) = driving();
    let inputs = f.inputs(&World::standing(0.4), t, [0, 0, 10_000_001]);
    let out = s.step(&inputs, t);
    assert_eq!(out.mode, DriveMode::ControlledStop);
    assert_eq!(
        fault_names(out.latched_faults).collect::<Vec<_>>(),
        ["wheel_feedback_stale"]
    );
    // armed at rest the brakes are released and the user may lean at any moment: losing
    // the wheels then is a fault of the drive too (DESIGN.md 6: stop and fault)
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let (out, t) = run(&mut s, &mut f, &World::standing(0.0), T0, 400);
    assert_eq!((out.state, out.brake_release), (SafetyState::Armed, true));
    let inputs = f.inputs(&World::standing(0.0), t, [0, 0, 10_000_001]);
    let out = s.step(&inputs, t);
    assert_eq!(out.latched_faults, fault::WHEEL_FEEDBACK_STALE);
    assert!(!out.brake_release);
    // inhibited, with the brakes engaged (seated, a process restarting), a hiccup of the
    // wheel feedback withholds motion but latches nothing
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let (out, t) = run(&mut s, &mut f, &World::seated(), T0, 100);
    assert_eq!(out.state, SafetyState::Inhibited);
    let inputs = f.inputs(&World::seated(), t, [0, 0, 10_000_001]);
    let out = s.step(&inputs, t);
    assert_eq!(
        (out.active_faults, out.latched_faults),
        (fault::WHEEL_FEEDBACK_STALE, 0)
    );
}

#[test]
fn brake_feedback_lagging_within_the_window_is_no_fault() {
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    // seated, brakes commanded engaged, the feedback reads released
    let lagging = World {
        brake_ok: false,
        ..World::seated()
    };
    let n = (cfg().brake_mismatch_ms / 2.5) as u64;
    let (out, t) = run(&mut s, &mut f, &lagging, T0, n);
    assert_eq!(out.latched_faults, 0, "{n} cycles are within the window");
    let out = f.step(&mut s, &lagging, t);
    assert_eq!(out.latched_faults, fault::BRAKE_MISMATCH);
}

#[test]
fn restored_latched_faults_hold_until_reset() {
    let mut s = Supervisor::new(cfg());
    s.restore_latched(fault::DRIVE_FAULT | 1 << 31);
    assert_eq!(
        s.latched_faults(),
        fault::DRIVE_FAULT,
        "unknown bits dropped"
    );
    let mut f = Feed::new();
    let (out, t) = run(&mut s, &mut f, &World::standing(0.0), T0, 400);
    assert_eq!(
        (out.state, out.latched_faults),
        (SafetyState::Inhibited, fault::DRIVE_FAULT)
    );
    let out = f.step(
        &mut s,
        &World {
            reset: true,
            ..World::standing(0.0)
        },
        t,
    );
    assert_eq!((out.state, out.latched_faults), (SafetyState::Arming, 0));
}

/// What the loop does with the store between cycles, as main.rs does it (the file stands in
/// as `store_works`): write what the keeper plans, withhold an engaging output it could not
/// record, and let the keeper say what the next cycle sees (`Keeper::update_view`).
fn step_with_store(
    s: &mut Supervisor,
    f: &mut Feed,
    w: &mut World,
    k: &mut store::Keeper,
    store_works: bool,
    t: u64,
) -> Output {
    let mut out = f.step(s, w, t);
    let plan = k.plan(out.record(), t);
    match plan {
        store::Plan::Before(r) => {
            k.written(r, store_works, t);
            if !store_works {
                out = out.withheld();
                k.withheld();
                f.last = Some(out);
            }
        }
        store::Plan::After(r) => {
            k.written(r, store_works, t);
        }
        store::Plan::Nothing => {}
    }
    k.update_view(&mut w.store);
    out
}

#[test]
fn a_predecessor_that_ended_engaged_is_held_until_reset_whatever_else_holds() {
    // the store said: engaged, nothing latched (the motor died with it: no fault was seen)
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let mut w = World::standing(0.0);
    w.store.predecessor_engaged = true;
    let mut k = store::Keeper::new(Some(store::Record {
        latched: 0,
        engaged: true,
    }));
    let mut t = T0;
    // neutral for far longer than the hold, then a lean: nothing moves, brakes engaged
    for n in 0..800 {
        if n == 400 {
            w.v = 0.4;
        }
        let out = step_with_store(&mut s, &mut f, &mut w, &mut k, true, t);
        assert_eq!(
            (out.v_mps, out.brake_release, out.mode),
            (0.0, false, DriveMode::Disabled),
            "cycle {n}"
        );
        assert_ne!(out.latched_faults & fault::SUPERVISOR_LOST_ENGAGED, 0);
        t += PERIOD;
    }
    assert!(
        !w.store.predecessor_engaged,
        "kept as a latch, so the loop dropped the flag"
    );
    // reset with neutral intent clears it; then the usual hold re-arms
    w.v = 0.0;
    w.reset = true;
    let out = step_with_store(&mut s, &mut f, &mut w, &mut k, true, t);
    assert_eq!(out.latched_faults, 0, "{:?}", names(&out));
    w.reset = false;
    let (out, _) = run(&mut s, &mut f, &w, t + PERIOD, 220);
    assert_eq!(out.state, SafetyState::Armed);
}

#[test]
fn a_latch_the_store_cannot_keep_withholds_motion_until_it_works_and_reset() {
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let mut w = World::standing(0.0);
    let mut k = store::Keeper::new(None);
    let mut t = T0;
    // the store fails: the arming cycle is withheld, and nothing ever arms
    for n in 0..400 {
        let out = step_with_store(&mut s, &mut f, &mut w, &mut k, false, t);
        assert!(!out.brake_release && out.v_mps == 0.0, "cycle {n}: {out:?}");
        t += PERIOD;
    }
    let out = step_with_store(&mut s, &mut f, &mut w, &mut k, false, t);
    assert_ne!(
        out.latched_faults & fault::LATCH_NOT_KEPT,
        0,
        "{:?}",
        names(&out)
    );
    // reset while it still fails clears nothing
    w.reset = true;
    let out = step_with_store(&mut s, &mut f, &mut w, &mut k, false, t + PERIOD);
    assert_ne!(out.latched_faults & fault::LATCH_NOT_KEPT, 0);
    w.reset = false;
    // the store works again (after the retry time): still latched until reset
    t += 2 * PERIOD + store::RETRY_NS;
    for _ in 0..10 {
        let out = step_with_store(&mut s, &mut f, &mut w, &mut k, true, t);
        assert_ne!(out.latched_faults & fault::LATCH_NOT_KEPT, 0);
        assert!(!out.brake_release);
        t += PERIOD;
    }
    assert!(!w.store.not_kept);
    w.reset = true;
    let out = step_with_store(&mut s, &mut f, &mut w, &mut k, true, t);
    assert_eq!(out.latched_faults, 0, "{:?}", names(&out));
    w.reset = false;
    let mut out = out;
    for _ in 0..220 {
        t += PERIOD;
        out = step_with_store(&mut s, &mut f, &mut w, &mut k, true, t);
    }
    assert_eq!(out.state, SafetyState::Armed);
}

#[test]
fn a_store_failing_mid_drive_stops_under_control_never_abruptly() {
    let (mut s, mut f, t) = driving();
    let mut w = World::standing(0.4);
    let mut k = store::Keeper::new(Some(store::Record {
        latched: 0,
        engaged: true,
    }));
    // the engagement was recorded when it began
    let _ = k.plan(
        store::Record {
            latched: 0,
            engaged: true,
        },
        t,
    );
    // a drive fault latches while the store fails: the stop runs at a_stop, not cut to zero
    w.drive_fault = true;
    let mut t = t;
    let mut prev = 0.4;
    let mut stopped = false;
    for _ in 0..400 {
        let out = step_with_store(&mut s, &mut f, &mut w, &mut k, false, t);
        let dv = prev - out.v_mps;
        assert!(
            dv <= cfg().a_stop_mps2 * 0.0025 + 1e-9,
            "a step of {dv} m/s"
        );
        prev = out.v_mps;
        stopped |= out.v_mps == 0.0;
        t += PERIOD;
    }
    assert!(stopped && k.failing());
}

#[test]
fn the_lever_unlocked_while_turning_on_the_spot_is_a_fault_but_not_in_the_neutral_band() {
    let c = cfg();
    let (mut s, mut f, t) = armed();
    let spin = World {
        w: 0.8,
        ..World::standing(0.0)
    };
    let (out, t) = run(&mut s, &mut f, &spin, t, 400);
    assert!((out.omega_radps - 0.8).abs() < 1e-9 && out.v_mps == 0.0);
    let out = f.step(
        &mut s,
        &World {
            lever: false,
            ..spin
        },
        t,
    );
    assert_ne!(out.latched_faults & fault::LEVER_UNLOCKED_MOVING, 0);
    // creeping inside the neutral band (the last of a stop) is not driving
    let (mut s, mut f, t) = armed();
    let creep = World {
        v: c.neutral_v_mps * 1.5,
        ..World::standing(0.0)
    };
    let (_, t) = run(&mut s, &mut f, &creep, t, 9); // 0.018 m/s
    let out = f.step(
        &mut s,
        &World {
            lever: false,
            ..creep
        },
        t,
    );
    assert!(out.v_mps <= c.neutral_v_mps + 1e-12, "{out:?}");
    assert_eq!(
        out.latched_faults & fault::LEVER_UNLOCKED_MOVING,
        0,
        "{out:?}"
    );
}

#[test]
fn a_wheel_reported_stale_or_faulted_by_the_motor_is_judged_per_wheel() {
    // stale flag from a drive that was heard: a fault; from one never heard: inhibit only
    for (state, expect_fault) in [(DriveState::Disabled, true), (DriveState::Unknown, false)] {
        let (mut s, mut f, t) = driving();
        let mut inputs = f.inputs(&World::standing(0.4), t, [0; 3]);
        if let Some(w) = inputs.wheels.as_mut() {
            w.wheel[1].stale = true;
            w.wheel[1].drive_state = state as u8;
        }
        let out = s.step(&inputs, t);
        assert_ne!(out.inhibit & inhibit::WHEELS_STALE, 0, "{state:?}");
        assert_eq!(out.mode, DriveMode::ControlledStop, "{state:?}");
        assert_eq!(
            out.active_faults & fault::WHEEL_FEEDBACK_STALE != 0,
            expect_fault,
            "{state:?}"
        );
    }
    // the fault flag alone (a rebooted drive reads disabled, not fault) is a drive fault
    let (mut s, mut f, t) = driving();
    let mut inputs = f.inputs(&World::standing(0.4), t, [0; 3]);
    if let Some(w) = inputs.wheels.as_mut() {
        w.wheel[0].fault = true;
        w.wheel[0].drive_state = DriveState::Disabled as u8;
    }
    let out = s.step(&inputs, t);
    assert_eq!(out.active_faults, fault::DRIVE_FAULT);
}

#[test]
fn after_a_stall_non_finite_wheel_speeds_count_as_standstill() {
    let (mut s, mut f, t) = driving();
    let t = t + 200_000_000;
    let mut inputs = f.inputs(&World::standing(0.4), t, [0; 3]);
    if let Some(w) = inputs.wheels.as_mut() {
        w.measured_v_mps = 0.2;
        w.measured_omega_radps = f64::NAN;
    }
    let out = s.step(&inputs, t);
    assert_eq!((out.v_mps, out.omega_radps), (0.0, 0.0), "{out:?}");
}

#[test]
fn a_quick_stop_while_turning_slows_the_yaw_in_proportion() {
    let c = SafetyConfig {
        a_stop_mps2: 0.5,
        ..cfg()
    };
    let mut s = Supervisor::new(c.clone());
    let mut f = Feed::new();
    let (_, t) = run(&mut s, &mut f, &World::standing(0.0), T0, 220);
    let turn = World {
        w: 0.8,
        ..World::standing(0.3)
    };
    let (before, t) = run(&mut s, &mut f, &turn, t, 400);
    let out = f.step(
        &mut s,
        &World {
            emergency: true,
            ..turn
        },
        t,
    );
    assert_eq!(out.mode, DriveMode::QuickStop);
    let dw = before.omega_radps - out.omega_radps;
    let want = c.alpha_stop_radps2 * c.quick_stop_mps2 / c.a_stop_mps2 * 0.0025;
    assert!((dw - want).abs() < 1e-9, "{dw} vs {want}");
}

#[test]
fn limits_are_strict_at_their_edges() {
    // a gap of exactly the freshness limit is no stall of our own
    let (mut s, mut f, t) = driving();
    let t = t - PERIOD + 10_000_000;
    let out = f.step(&mut s, &World::standing(0.4), t);
    assert_eq!((out.state, out.inhibit), (SafetyState::Armed, 0), "{out:?}");
    // a wheel off by exactly the divergence tolerance does not diverge
    let (mut s, mut f, mut t) = driving();
    let c = cfg();
    for _ in 0..200 {
        let mut inputs = f.inputs(&World::standing(0.4), t, [0; 3]);
        if let Some(w) = inputs.wheels.as_mut() {
            w.wheel[0].commanded_mps = 0.4;
            w.wheel[0].measured_mps = 0.4 - c.wheel_divergence_mps;
        }
        let out = s.step(&inputs, t);
        f.last = Some(out);
        assert_eq!(out.latched_faults, 0, "{out:?}");
        t += PERIOD;
    }
}

#[test]
fn status_names_every_bit() {
    assert_eq!(inhibit::NAMES.len(), 12);
    assert_eq!(fault::NAMES.len(), 13);
    let all: Vec<_> = fault_names(u32::MAX).collect();
    assert_eq!(all.len(), fault::NAMES.len());
    assert!(all.contains(&"wheel_divergence"));
}

// ---- Edges of the engine (each pins one comparison or one memory of the last cycle).

#[test]
fn a_sample_exactly_at_the_freshness_limit_is_fresh() {
    let (mut s, mut f, t) = driving();
    let inputs = f.inputs(&World::standing(0.4), t, [10_000_000; 3]);
    let out = s.step(&inputs, t);
    assert_eq!((out.state, out.inhibit), (SafetyState::Armed, 0), "{out:?}");
}

#[test]
fn intent_exactly_at_the_neutral_band_is_neutral() {
    let c = cfg();
    let mut s = Supervisor::new(c.clone());
    let mut f = Feed::new();
    let edge = World {
        w: c.neutral_omega_radps,
        ..World::standing(c.neutral_v_mps)
    };
    let (out, _) = run(&mut s, &mut f, &edge, T0, 201);
    assert_eq!(out.state, SafetyState::Armed, "{out:?}");
    // and armed it commands nothing (neutral means stop)
    assert_eq!((out.v_mps, out.omega_radps), (0.0, 0.0));
}

#[test]
fn contact_exactly_at_the_contact_pressure_is_contact() {
    let c = cfg();
    let (mut s, mut f, t) = driving();
    let light = World {
        drive_pressure: c.contact_pressure,
        ..World::standing(0.4)
    };
    let (out, _) = run(&mut s, &mut f, &light, t, 800); // 2 s, twice user_absent_s
    assert_eq!((out.state, out.inhibit), (SafetyState::Armed, 0), "{out:?}");
}

#[test]
fn the_command_carries_the_origin_of_the_intent_it_follows() {
    let (mut s, mut f, t) = driving();
    let out = f.step(&mut s, &World::standing(0.4), t);
    assert_eq!(out.origin_ns, t);
    assert_eq!(
        Supervisor::new(cfg()).step(&Inputs::default(), t).origin_ns,
        0
    );
}

#[test]
fn posture_follows_the_switches_through_the_paper_stages() {
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let neither = World {
        standing: false,
        sitting: false,
        lever: false,
        ..World::seated()
    };
    let both = World {
        standing: true,
        ..World::seated()
    };
    let standing = World {
        lever: false,
        ..World::standing(0.0)
    };
    let mut t = T0;
    for (w, want) in [
        (both, Posture::Unknown),
        (neither, Posture::Unknown),
        (World::seated(), Posture::Seated),
        (neither, Posture::StandingUp),
        (standing, Posture::Standing),
        (neither, Posture::SittingDown),
        (neither, Posture::SittingDown),
        (World::seated(), Posture::Seated),
        (both, Posture::Unknown),
    ] {
        let out = f.step(&mut s, &w, t);
        assert_eq!(out.posture, want, "{w:?}");
        t += PERIOD;
    }
}

#[test]
fn the_standing_switch_lost_locked_persists_across_stale_switches() {
    let (mut s, mut f, t) = armed();
    let lost = World {
        standing: false,
        ..World::standing(0.0)
    };
    let out = f.step(&mut s, &lost, t);
    assert_eq!(out.active_faults, fault::STANDING_LOST_LOCKED);
    // the switches go stale for a while: nothing about them is judged
    let inputs = f.inputs(&lost, t + PERIOD, [20_000_000, 0, 0]);
    let out = s.step(&inputs, t + PERIOD);
    assert_eq!(out.active_faults & fault::STANDING_LOST_LOCKED, 0);
    // back, still open with the lever locked: the contradiction still holds, so a reset
    // does not clear it
    let out = f.step(
        &mut s,
        &World {
            reset: true,
            ..lost
        },
        t + 2 * PERIOD,
    );
    assert_eq!(out.active_faults, fault::STANDING_LOST_LOCKED, "{out:?}");
    assert_ne!(out.latched_faults & fault::STANDING_LOST_LOCKED, 0);
}

#[test]
fn a_restarted_motor_whose_feedback_is_not_yet_fresh_is_no_fault() {
    let (mut s, mut f, t) = armed();
    if let Some(e) = f.epoch.get_mut(2) {
        *e += 1;
    }
    let inputs = f.inputs(&World::standing(0.0), t, [0, 0, 20_000_000]);
    let out = s.step(&inputs, t);
    assert_ne!(out.inhibit & inhibit::WHEELS_STALE, 0);
    assert_eq!(out.active_faults, 0, "{out:?}");
}

#[test]
fn wheel_feedback_fresh_once_then_stale_is_a_fault_after_any_number_of_fresh_cycles() {
    for n in [1, 2, 3] {
        let (mut s, mut f, t) = armed();
        let (_, t) = run(&mut s, &mut f, &World::standing(0.0), t, n);
        let inputs = f.inputs(&World::standing(0.0), t, [0, 0, 20_000_000]);
        let out = s.step(&inputs, t);
        assert_eq!(out.active_faults, fault::WHEEL_FEEDBACK_STALE, "{n}");
    }
}

#[test]
fn a_stop_slows_down_even_in_a_cycle_without_elapsed_time() {
    let (mut s, mut f, t) = driving();
    let w = World {
        sitting: true,
        standing: false,
        ..World::standing(0.4)
    };
    let first = f.step(&mut s, &w, t);
    let again = f.step(&mut s, &w, t);
    assert_eq!(again.mode, DriveMode::ControlledStop);
    let want = cfg().a_stop_mps2 * 1e-4;
    assert!(
        (first.v_mps - again.v_mps - want).abs() < 1e-12,
        "{first:?} {again:?}"
    );
}

#[test]
fn a_quick_stop_stays_quick_when_the_emergency_input_is_released_mid_stop() {
    let (mut s, mut f, t) = driving();
    let e = World {
        emergency: true,
        ..World::standing(0.4)
    };
    let out = f.step(&mut s, &e, t);
    assert_eq!(out.mode, DriveMode::QuickStop);
    let out = f.step(&mut s, &World::standing(0.4), t + PERIOD);
    assert_eq!(out.mode, DriveMode::QuickStop, "{out:?}");
    // and a stop that began controlled becomes quick when the emergency comes
    let (mut s, mut f, t) = driving();
    let lever = World {
        lever: false,
        ..World::standing(0.4)
    };
    let out = f.step(&mut s, &lever, t);
    assert_eq!(out.mode, DriveMode::ControlledStop);
    let out = f.step(
        &mut s,
        &World {
            emergency: true,
            ..lever
        },
        t + PERIOD,
    );
    assert_eq!(out.mode, DriveMode::QuickStop, "{out:?}");
}

#[test]
fn waiting_for_neutral_is_reported_only_when_nothing_stronger_holds() {
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let lean_seated = World {
        v: 0.5,
        ..World::seated()
    };
    let (out, _) = run(&mut s, &mut f, &lean_seated, T0, 10);
    assert_eq!(names(&out).0, ["not_standing", "sitting"], "{out:?}");
}

#[test]
fn a_second_restart_while_the_first_is_still_reported_keeps_the_report() {
    let (mut s, mut f, t) = driving();
    for (k, stream) in [0usize, 1, 2].into_iter().enumerate() {
        if let Some(e) = f.epoch.get_mut(stream) {
            *e += 1;
        }
        let out = f.step(&mut s, &World::standing(0.4), t + k as u64 * PERIOD);
        assert_ne!(
            out.inhibit & inhibit::INPUT_RESTARTED,
            0,
            "restart {k}: {out:?}"
        );
    }
}

// ---- Exhaustive table: every combination of the discrete inputs, in every state.

/// The discrete inputs of one cycle, as bits.
#[derive(Debug, Clone, Copy)]
struct Discrete(u32);

impl Discrete {
    const COUNT: u32 = 10;
    fn bit(self, i: u32) -> bool {
        self.0 & (1 << i) != 0
    }
    fn world(self, v: f64) -> World {
        World {
            standing: self.bit(0),
            sitting: self.bit(1),
            lever: self.bit(2),
            emergency: self.bit(3),
            reset: self.bit(4),
            brake_ok: !self.bit(5),
            drive_fault: self.bit(6),
            bus_state: if self.bit(7) { 3 } else { 0 },
            intent_flags: if self.bit(8) { INTENT_INVALID_FLAG } else { 0 }
                | if self.bit(9) { INTENT_AMBIGUOUS } else { 0 },
            ..World::standing(v)
        }
    }
}

const INTENT_INVALID_FLAG: u8 = INTENT_INPUT_INVALID;

/// The states the table starts from, with the intent the user holds in them.
fn prestates() -> Vec<(&'static str, Supervisor, Feed, u64, f64)> {
    let mut v = Vec::new();
    // inhibited, seated
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let (_, t) = run(&mut s, &mut f, &World::seated(), T0, 100);
    v.push(("inhibited seated", s, f, t, 0.0));
    // inhibited standing with a latched drive fault, at rest
    let (mut s, mut f, t) = armed();
    let (_, t) = run(
        &mut s,
        &mut f,
        &World {
            drive_fault: true,
            ..World::standing(0.0)
        },
        t,
        4,
    );
    let (out, t) = run(&mut s, &mut f, &World::standing(0.0), t, 100);
    assert_eq!(out.latched_faults, fault::DRIVE_FAULT);
    v.push(("inhibited latched", s, f, t, 0.0));
    // arming, standing, neutral held 0.25 s
    let mut s = Supervisor::new(cfg());
    let mut f = Feed::new();
    let (out, t) = run(&mut s, &mut f, &World::standing(0.0), T0, 100);
    assert_eq!(out.state, SafetyState::Arming);
    v.push(("arming", s, f, t, 0.0));
    // armed, moving
    let (s, f, t) = driving();
    v.push(("armed moving", s, f, t, 0.4));
    // stopping, after an ambiguous gesture
    let (mut s, mut f, t) = driving();
    let out = f.step(
        &mut s,
        &World {
            intent_flags: INTENT_AMBIGUOUS,
            ..World::standing(0.4)
        },
        t,
    );
    assert_eq!(out.state, SafetyState::Stopping);
    v.push(("stopping", s, f, t + PERIOD, 0.4));
    v
}

/// The word of an expected bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Word {
    Inhibit,
    Fault,
}

/// How an expected fault latches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Latch {
    /// Clears with its condition.
    Never,
    /// Until reset at rest.
    Always,
    /// Until reset at rest if found armed or stopping; otherwise clears with its condition.
    WhileEngaged,
}

/// The stop an expected bit asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stop {
    Controlled,
    Quick,
}

/// One expected row: its word, bit position and name (the wire format), latch, stop, and when
/// it holds for the world of one cycle after the output `pre` of the cycle before.
type Expect = (
    Word,
    u32,
    &'static str,
    Latch,
    Stop,
    fn(&World, &Output) -> bool,
);

/// What the discrete inputs of the exhaustive table must set, written out as data from
/// DESIGN.md section 6 and the status contract (independent of the code's tables).
#[rustfmt::skip]
const EXPECT: [Expect; 11] = [
    (Word::Inhibit, 0, "not_standing",          Latch::Never,        Stop::Controlled, |w, _| !w.standing),
    (Word::Inhibit, 1, "sitting",               Latch::Never,        Stop::Controlled, |w, _| w.sitting),
    (Word::Inhibit, 2, "lever_unlocked",        Latch::Never,        Stop::Controlled, |w, _| !w.lever),
    (Word::Inhibit, 3, "emergency",             Latch::Never,        Stop::Quick,      |w, _| w.emergency),
    (Word::Inhibit, 6, "intent_ambiguous",      Latch::Never,        Stop::Controlled, |w, _| w.intent_flags & 1 != 0),
    (Word::Fault,   0, "both_end_switches",     Latch::Always,       Stop::Controlled, |w, _| w.standing && w.sitting),
    (Word::Fault,   2, "standing_lost_locked",  Latch::Always,       Stop::Controlled, |w, p| p.posture == Posture::Standing && !w.standing && w.lever),
    (Word::Fault,   3, "lever_unlocked_moving", Latch::Always,       Stop::Controlled, |w, p| !w.lever && p.v_mps != 0.0),
    (Word::Fault,   6, "drive_fault",           Latch::Always,       Stop::Controlled, |w, _| w.drive_fault),
    (Word::Fault,   8, "can_bus",               Latch::Always,       Stop::Controlled, |w, _| w.bus_state >= 2),
    (Word::Fault,   9, "torso_channel_invalid", Latch::WhileEngaged, Stop::Controlled, |w, _| w.intent_flags & 2 != 0),
];

#[test]
fn the_expected_rows_name_their_bits_as_the_status_does() {
    for (word, bit, name, ..) in EXPECT {
        let names: Vec<_> = match word {
            Word::Inhibit => inhibit_names(1 << bit).collect(),
            Word::Fault => fault_names(1 << bit).collect(),
        };
        assert_eq!(names, [name]);
    }
    assert_eq!(inhibit_names(1 << 9).collect::<Vec<_>>(), ["fault_latched"]);
}

#[test]
fn exhaustive_table_of_discrete_inputs_in_every_state() {
    let c = cfg();
    let dt = PERIOD as f64 * 1e-9;
    let mut checked = 0;
    for (name, sup, feed, t, v_user) in prestates() {
        let pre = feed.last.unwrap_or_else(|| panic!("{name}"));
        for bits in 0..(1u32 << Discrete::COUNT) {
            let d = Discrete(bits);
            let w = d.world(v_user);
            let mut s = sup.clone();
            let mut f = feed.clone();
            let out = f.step(&mut s, &w, t);
            let ctx = format!("{name}, inputs {d:?} = {w:?}");
            let neutral = v_user == 0.0;

            // the independent expectation, row by row from EXPECT (literal data)
            let engaged = matches!(pre.state, SafetyState::Armed | SafetyState::Stopping);
            let mut active = 0;
            let mut inhibit_bits = 0;
            let mut latching = 0;
            let mut quick = false;
            for &(word, bit, _, latch, stop, holds) in &EXPECT {
                if !holds(&w, &pre) {
                    continue;
                }
                quick |= stop == Stop::Quick;
                match word {
                    Word::Inhibit => inhibit_bits |= 1 << bit,
                    Word::Fault => active |= 1 << bit,
                }
                if latch == Latch::Always || (latch == Latch::WhileEngaged && engaged) {
                    latching |= 1 << bit;
                }
            }
            let mut latched = pre.latched_faults | latching;
            // in the prestates the reset input was released: any press now is a rising edge
            if w.reset && neutral && active == 0 {
                latched = 0;
            }
            if latched != 0 {
                inhibit_bits |= 1 << 9; // fault_latched
            }
            let permitted = inhibit_bits == 0 && active == 0;
            let (state, mode) = match pre.state {
                SafetyState::Armed if permitted => (SafetyState::Armed, DriveMode::Drive),
                SafetyState::Armed | SafetyState::Stopping => (
                    SafetyState::Stopping,
                    if quick {
                        DriveMode::QuickStop
                    } else {
                        DriveMode::ControlledStop
                    },
                ),
                _ if permitted => (SafetyState::Arming, DriveMode::Disabled),
                _ => (SafetyState::Inhibited, DriveMode::Disabled),
            };
            let v = match mode {
                DriveMode::Drive => pre.v_mps, // intent unchanged at 0.4, already reached
                DriveMode::ControlledStop => pre.v_mps - c.a_stop_mps2 * dt,
                DriveMode::QuickStop => pre.v_mps - c.quick_stop_mps2 * dt,
                DriveMode::Disabled => 0.0,
            };
            assert_eq!(out.active_faults, active, "active faults: {ctx}");
            assert_eq!(out.latched_faults, latched, "latched faults: {ctx}");
            assert_eq!(out.inhibit, inhibit_bits, "inhibit: {ctx}");
            assert_eq!((out.state, out.mode), (state, mode), "state: {ctx}");
            assert!(
                (out.v_mps - v).abs() < 1e-12,
                "speed {} vs {v}: {ctx}",
                out.v_mps
            );
            assert_eq!(
                out.brake_release,
                matches!(state, SafetyState::Armed | SafetyState::Stopping),
                "brake: {ctx}"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 5 * 1024);
}

// ---- Property tests: invariants over random input sequences.

/// A stretch of cycles with the same discrete world (so that arming and stops happen).
#[derive(Debug, Clone)]
struct Segment {
    cycles: u32,
    world: World,
    /// Per stream: probability that a cycle's sample is stale.
    stale_p: [f64; 3],
    /// Gap between cycles [ns]: the period, or random.
    gap_ns: Option<(u64, u64)>,
    /// Restart this stream's publisher at the segment start.
    restart: Option<usize>,
}

fn segment() -> impl Strategy<Value = Segment> {
    let world = (
        (
            prop::bool::weighted(0.93),
            prop::bool::weighted(0.02),
            prop::bool::weighted(0.96),
            prop::bool::weighted(0.01),
            prop::bool::weighted(0.2),
            prop::bool::weighted(0.98),
        ),
        (
            prop_oneof![6 => Just(0.0), 6 => -1.0f64..1.5, 1 => Just(f64::NAN), 1 => Just(f64::INFINITY)],
            prop_oneof![3 => Just(0.0), 1 => -2.0f64..2.0],
            prop_oneof![80 => Just(0u8), 1 => Just(INTENT_AMBIGUOUS), 1 => Just(INTENT_INPUT_INVALID)],
            prop_oneof![40 => Just(200.0), 1 => Just(0.0)],
            prop::bool::weighted(0.01),
            prop_oneof![100 => Just(0u8), 1 => 1u8..4],
            prop::bool::weighted(0.98),
        ),
    )
        .prop_map(
            |((standing, sitting, lever, emergency, reset, brake_ok), (v, w, flags, p, df, bus, follow))| World {
                standing,
                sitting,
                lever,
                emergency,
                reset,
                brake_ok,
                v,
                w,
                intent_flags: flags,
                drive_pressure: p,
                drive_fault: df,
                bus_state: bus,
                spoofing: false,
                wheels_follow: follow,
                store: StoreView::default(),
            },
        );
    let stale = prop_oneof![40 => Just(0.0), 1 => Just(0.3), 1 => Just(1.0)];
    (
        1u32..400,
        world,
        prop::array::uniform3(stale),
        prop_oneof![9 => Just(None), 1 => (0u64..20_000_000).prop_map(|g| Some((0, g)))],
        prop_oneof![30 => Just(None), 1 => (0usize..3).prop_map(Some)],
    )
        .prop_map(|(cycles, world, stale_p, gap_ns, restart)| Segment {
            cycles,
            world,
            stale_p,
            gap_ns,
            restart,
        })
}

/// Cases for the sequence property test; `PROPTEST_CASES` overrides (cargo mutants uses few).
fn cases() -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases()))]

    /// About 4 million cycles in all: 1000 cases of on average 20 segments of 200 cycles.
    #[test]
    fn invariants_hold_over_random_input_sequences(
        segments in prop::collection::vec(segment(), 1..40),
        seed in any::<u64>(),
    ) {
        let c = cfg();
        let stale_ns = (c.stale_ms * 1e6) as u64;
        let mut s = Supervisor::new(c.clone());
        let mut f = Feed::new();
        let mut now = T0;
        let mut rng = seed | 1;
        let mut rand01 = move || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut prev = s.step(&Inputs::default(), now);
        // since when motion has been denied by what this test itself can see, and the speed then
        let mut denied_since: Option<(f64, f64, f64)> = None;
        // since when the intent has been neutral and fresh
        let mut neutral_since: Option<u64> = None;
        let mut reset_prev = false;
        for seg in &segments {
            if let Some(k) = seg.restart {
                if let Some(e) = f.epoch.get_mut(k) {
                    *e += 1;
                }
            }
            for _ in 0..seg.cycles {
                let gap = match seg.gap_ns {
                    None => PERIOD,
                    Some((lo, hi)) => lo + ((hi - lo) as f64 * rand01()) as u64,
                };
                now += gap;
                let ages = seg.stale_p.map(|p| if rand01() < p { stale_ns + 1 + (rand01() * 3e7) as u64 } else { 0 });
                let w = seg.world;
                let inputs = f.inputs(&w, now, ages);
                let out = s.step(&inputs, now);
                f.last = Some(out);
                let dt = (gap.min(10_000_000) as f64 * 1e-9).max(1e-4);
                let fresh = ages.iter().all(|&a| a == 0);
                let intent_ok = ages.get(1) == Some(&0);
                let switches_ok = ages.first() == Some(&0);

                // limits
                prop_assert!(out.v_mps.is_finite() && out.omega_radps.is_finite());
                prop_assert!(out.v_mps <= c.v_max_mps && out.v_mps >= -c.v_back_mps, "{out:?}");
                prop_assert!(out.omega_radps.abs() <= c.omega_max_radps, "{out:?}");
                // change per cycle
                let dv = (out.v_mps - prev.v_mps).abs();
                let dw = (out.omega_radps - prev.omega_radps).abs();
                let (a, alpha) = match out.mode {
                    DriveMode::Drive => (c.a_max_mps2, c.alpha_max_radps2),
                    DriveMode::ControlledStop => (c.a_stop_mps2, c.alpha_stop_radps2),
                    DriveMode::QuickStop => (c.quick_stop_mps2, c.alpha_stop_radps2 * c.quick_stop_mps2 / c.a_stop_mps2),
                    // disabled from a standstill only
                    DriveMode::Disabled => (0.0, 0.0),
                };
                // after a gap longer than the freshness limit the core takes the wheels' own
                // speed (checked below: never faster than before)
                if gap <= stale_ns {
                    prop_assert!(dv <= a * dt + 1e-12, "dv {dv} in {:?} (dt {dt}): {prev:?} -> {out:?}", out.mode);
                    prop_assert!(dw <= alpha * dt + 1e-12, "dw {dw} in {:?}: {prev:?} -> {out:?}", out.mode);
                } else {
                    prop_assert!(out.mode != DriveMode::Drive);
                }
                // a stop never speeds up
                if out.mode != DriveMode::Drive {
                    prop_assert!(out.v_mps.abs() <= prev.v_mps.abs() && out.omega_radps.abs() <= prev.omega_radps.abs());
                }
                // brakes released only while armed or stopping; at rest otherwise
                if out.brake_release {
                    prop_assert!(matches!(out.state, SafetyState::Armed | SafetyState::Stopping));
                } else {
                    prop_assert_eq!((out.v_mps, out.omega_radps), (0.0, 0.0));
                }
                // what this test can see for itself that denies motion
                let denied = !fresh
                    || !w.standing
                    || w.sitting
                    || !w.lever
                    || w.emergency
                    || w.drive_fault
                    || w.bus_state >= 2
                    || w.intent_flags != 0
                    || !w.v.is_finite()
                    || out.latched_faults != 0
                    || out.active_faults != 0;
                if denied {
                    prop_assert!(out.mode != DriveMode::Drive, "drive while denied: {w:?} {out:?}");
                    // stale input: slower this very cycle (or already at rest)
                    if !fresh && prev.v_mps != 0.0 {
                        prop_assert!(out.v_mps.abs() < prev.v_mps.abs());
                    }
                    // stop time as the core sees it: gaps are capped at 10 ms per cycle
                    let (acc, v0, w0) = denied_since.get_or_insert((0.0, prev.v_mps.abs(), prev.omega_radps.abs()));
                    *acc += dt;
                    let worst = (*v0 / c.a_stop_mps2).max(*w0 / c.alpha_stop_radps2);
                    if *acc > worst + 0.0101 {
                        prop_assert_eq!((out.v_mps, out.omega_radps, out.brake_release), (0.0, 0.0, false));
                    }
                } else {
                    denied_since = None;
                }
                // a latched fault clears only on a press of reset with neutral intent
                if prev.latched_faults & !out.latched_faults != 0 {
                    prop_assert!(switches_ok && intent_ok && w.reset && !reset_prev, "cleared without reset: {w:?}");
                    prop_assert!(w.v.abs() <= c.neutral_v_mps && w.w.abs() <= c.neutral_omega_radps);
                }
                // arming only after the neutral hold
                let neutral_now = intent_ok && w.v.abs() <= c.neutral_v_mps && w.w.abs() <= c.neutral_omega_radps;
                if neutral_now { neutral_since.get_or_insert(now); } else { neutral_since = None; }
                if out.state == SafetyState::Armed && prev.state != SafetyState::Armed {
                    let held = neutral_since.map(|t| now - t).unwrap_or(0);
                    prop_assert!(held as f64 >= c.neutral_hold_s * 1e9, "armed after {held} ns of neutral");
                }
                reset_prev = if switches_ok { w.reset } else { false };
                prev = out;
            }
        }
    }
}

/// No change the supervisor acts on waits for pacing: the loop runs a cycle at once when
/// `Inputs::take` says a state changed. From armed at rest, driving and seated, each discrete
/// field of the world flipped alone is taken as urgent (the supervisor acts on several of them
/// in the very next cycle: checked, so the flips are ones that matter); a change of speed, of
/// pressure or of stamps alone is not (the loop keeps its pace).
#[test]
fn every_change_of_state_is_urgent_and_a_change_of_speed_is_not() {
    type Flip = (&'static str, fn(&mut World));
    let flips: [Flip; 11] = [
        ("standing", |w| w.standing = !w.standing),
        ("sitting", |w| w.sitting = !w.sitting),
        ("lever", |w| w.lever = !w.lever),
        ("emergency", |w| w.emergency = !w.emergency),
        ("reset", |w| w.reset = !w.reset),
        ("brake feedback", |w| w.brake_ok = !w.brake_ok),
        ("intent invalid", |w| w.intent_flags ^= INTENT_INPUT_INVALID),
        ("intent ambiguous", |w| w.intent_flags ^= INTENT_AMBIGUOUS),
        ("drive fault", |w| w.drive_fault = !w.drive_fault),
        ("bus error passive", |w| w.bus_state = 2),
        ("spoofing", |w| w.spoofing = !w.spoofing),
    ];
    let seated = {
        let mut s = Supervisor::new(cfg());
        let mut f = Feed::new();
        let (_, t) = run(&mut s, &mut f, &World::seated(), T0, 40);
        (s, f, t)
    };
    let starts = [
        ("armed", armed(), World::standing(0.0)),
        ("driving", driving(), World::standing(0.4)),
        ("seated", seated, World::seated()),
    ];
    let judged = |o: &Output| {
        (
            o.state,
            o.inhibit,
            o.active_faults,
            o.latched_faults,
            o.brake_release,
        )
    };
    let mut acted_on = 0;
    for (start, (sup, feed, t), world) in starts {
        let mut hand_feed = feed.clone();
        let in_hand = hand_feed.inputs(&world, t - PERIOD, [0; 3]);
        for (name, flip) in flips {
            let mut flipped = world;
            flip(&mut flipped);
            let (mut same_s, mut same_f) = (sup.clone(), feed.clone());
            let (mut new_s, mut new_f) = (sup.clone(), feed.clone());
            let new = new_f.clone().inputs(&flipped, t, [0; 3]);
            let mut hand = in_hand;
            assert!(
                hand.take(new.intent, new.switches, new.wheels),
                "{start}: {name} flipped was not urgent"
            );
            if judged(&same_f.step(&mut same_s, &world, t))
                != judged(&new_f.step(&mut new_s, &flipped, t))
            {
                acted_on += 1;
            }
        }
        // speed, pressure and stamps alone
        let mut moved = world;
        moved.v += 0.05;
        moved.w -= 0.1;
        moved.drive_pressure += 1.0;
        let new = feed.clone().inputs(&moved, t + PERIOD, [0; 3]);
        let mut hand = in_hand;
        assert!(
            !hand.take(new.intent, new.switches, new.wheels),
            "{start}: a change of speed alone was urgent"
        );
        assert_eq!(
            hand.intent.map(|i| i.v_mps),
            Some(moved.v),
            "{start}: not taken in"
        );
    }
    assert!(
        acted_on >= 10,
        "only {acted_on} flips changed the next cycle's judgement"
    );
}

#[test]
fn a_wheel_going_stale_or_the_watchdog_is_urgent_and_nothing_new_is_not() {
    let (_, mut f, t) = armed();
    let in_hand = f.inputs(&World::standing(0.0), t, [0; 3]);
    let mut hand = in_hand;
    assert!(!hand.take(None, None, None), "nothing new");
    assert!(!hand.take(in_hand.intent, in_hand.switches, in_hand.wheels));
    let wheels = in_hand.wheels.map(|mut w| {
        if let Some(d) = w.wheel.get_mut(1) {
            d.stale = true;
        }
        w
    });
    assert!(hand.take(None, None, wheels));
    let wheels = in_hand.wheels.map(|w| WheelState {
        watchdog_active: true,
        ..w
    });
    assert!(hand.take(None, None, wheels));
    let mut empty = Inputs::default();
    assert!(empty.take(in_hand.intent, None, None), "a first intent");
}
