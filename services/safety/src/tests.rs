//! Scripted scenarios with time passed in (PX4 style) and property tests of the invariants.

use super::*;
use proptest::prelude::*;
use qolo_msg::Header;

const PERIOD: u64 = 2_500_000;

fn hdr(stamp_ns: u64) -> Header {
    Header {
        stamp_ns,
        ..Header::default()
    }
}

fn switches(now: u64, standing: bool, sitting: bool, lever: bool) -> Switches {
    Switches {
        header: hdr(now),
        lever_locked: lever,
        standing,
        sitting,
        ..Switches::default()
    }
}

fn intent(now: u64, v: f64, w: f64) -> Intent {
    Intent {
        header: Header {
            stamp_ns: now,
            origin_ns: now,
            ..Header::default()
        },
        v_mps: v,
        omega_radps: w,
        ..Intent::default()
    }
}

fn wheels(now: u64) -> WheelState {
    WheelState {
        header: hdr(now),
        ..WheelState::default()
    }
}

/// A standing user, lever locked, every input fresh at `now`.
fn standing(now: u64, v: f64) -> Inputs {
    Inputs {
        switches: Some(switches(now, true, false, true)),
        intent: Some(intent(now, v, 0.0)),
        wheels: Some(wheels(now)),
    }
}

/// Steps `n` periods of fresh standing inputs with intent `v` starting at `t`; returns the
/// last output and the time after.
fn run(s: &mut Supervisor, t: u64, n: u64, v: f64) -> (Output, u64) {
    let mut out = s.step(&standing(t, v), t);
    for k in 1..n {
        out = s.step(&standing(t + k * PERIOD, v), t + k * PERIOD);
    }
    (out, t + n * PERIOD)
}

fn armed() -> (Supervisor, u64) {
    let mut s = Supervisor::new(SafetyConfig::default());
    let (out, t) = run(&mut s, 1_000_000_000, 220, 0.0); // 0.55 s of neutral
    assert_eq!(out.state, SafetyState::Armed);
    (s, t)
}

#[test]
fn starts_inhibited_with_brakes_engaged() {
    let mut s = Supervisor::new(SafetyConfig::default());
    let out = s.step(&Inputs::default(), 1_000);
    assert_eq!(out.state, SafetyState::Inhibited);
    assert!(!out.brake_release);
    assert_eq!((out.v_mps, out.mode), (0.0, DriveMode::Disabled));
    assert_ne!(out.inhibit & inhibit::SWITCHES_STALE, 0);
}

#[test]
fn arms_only_after_neutral_held_half_a_second() {
    let mut s = Supervisor::new(SafetyConfig::default());
    // 0.49 s of neutral: still arming, brakes on.
    let (out, t) = run(&mut s, 1_000_000_000, 197, 0.0);
    assert_eq!(out.state, SafetyState::Arming);
    assert!(!out.brake_release);
    // a few more periods: armed, brakes released.
    let (out, _) = run(&mut s, t, 5, 0.0);
    assert_eq!(out.state, SafetyState::Armed);
    assert!(out.brake_release);
}

#[test]
fn non_neutral_input_at_power_up_never_arms() {
    let mut s = Supervisor::new(SafetyConfig::default());
    let (out, _) = run(&mut s, 1_000_000_000, 2000, 0.5);
    assert_eq!(out.state, SafetyState::Arming);
    assert_eq!(out.v_mps, 0.0);
    assert!(!out.brake_release);
}

#[test]
fn a_non_neutral_moment_restarts_the_neutral_hold() {
    let mut s = Supervisor::new(SafetyConfig::default());
    let (_, t) = run(&mut s, 1_000_000_000, 150, 0.0);
    let (_, t) = run(&mut s, t, 1, 0.3);
    let (out, _) = run(&mut s, t, 150, 0.0);
    assert_eq!(out.state, SafetyState::Arming);
}

#[test]
fn armed_follows_intent_within_the_acceleration_limit() {
    let (mut s, t) = armed();
    let cfg = SafetyConfig::default();
    let (out, _) = run(&mut s, t, 1, 0.5);
    assert!((out.v_mps - cfg.a_max_mps2 * 0.0025).abs() < 1e-9);
    let (out, _) = run(&mut s, t + PERIOD, 2000, 0.5);
    assert!((out.v_mps - 0.5).abs() < 1e-9);
    assert_eq!(out.mode, DriveMode::Drive);
}

#[test]
fn intent_is_clipped_to_the_speed_limits() {
    let (mut s, t) = armed();
    let cfg = SafetyConfig::default();
    let (out, _) = run(&mut s, t, 4000, 9.0);
    assert_eq!(out.v_mps, cfg.v_max_mps);
}

#[test]
fn stale_intent_starts_a_controlled_stop_at_once() {
    let (mut s, t) = armed();
    let (out, t) = run(&mut s, t, 1000, 0.5);
    let v0 = out.v_mps;
    // The intent stops arriving at t; it is stale after 10 ms.
    let last = t - PERIOD;
    let mut now = t;
    let mut first_stop = None;
    while now < t + 100_000_000 {
        let inputs = Inputs {
            switches: Some(switches(now, true, false, true)),
            intent: Some(intent(last, 0.5, 0.0)),
            wheels: Some(wheels(now)),
        };
        let out = s.step(&inputs, now);
        if out.mode == DriveMode::ControlledStop && first_stop.is_none() {
            first_stop = Some((now, out.v_mps));
        }
        now += PERIOD;
    }
    let (when, v) = first_stop.expect("a controlled stop");
    let stale_at = last + 10_000_000;
    assert!(
        when > stale_at && when <= stale_at + PERIOD,
        "{when} vs {stale_at}"
    );
    assert!(v < v0, "the first stop command already decelerates");
}

#[test]
fn controlled_stop_decelerates_at_a_stop_then_engages_brakes() {
    let (mut s, t) = armed();
    let (out, t) = run(&mut s, t, 1000, 0.5);
    assert!((out.v_mps - 0.5).abs() < 1e-9);
    let cfg = SafetyConfig::default();
    let mut now = t;
    let mut v = out.v_mps;
    let mut steps = 0;
    loop {
        // lever unlocked: a lost permission
        let inputs = Inputs {
            switches: Some(switches(now, true, false, false)),
            intent: Some(intent(now, 0.5, 0.0)),
            wheels: Some(wheels(now)),
        };
        let out = s.step(&inputs, now);
        now += PERIOD;
        steps += 1;
        if out.state != SafetyState::Stopping {
            assert_eq!(out.state, SafetyState::Inhibited);
            assert!(!out.brake_release);
            assert_eq!(out.v_mps, 0.0);
            break;
        }
        assert!(v - out.v_mps <= cfg.a_stop_mps2 * 0.0025 + 1e-12);
        assert!(
            out.brake_release,
            "brakes stay released while the wheels decelerate"
        );
        v = out.v_mps;
        assert!(steps < 1000);
    }
    // 0.5 m/s at 1 m/s^2: 0.5 s = 200 periods (+1 for the transition to inhibited).
    assert!((200..=202).contains(&steps), "{steps}");
}

#[test]
fn nothing_resumes_by_itself_after_a_stop() {
    let (mut s, t) = armed();
    let (_, t) = run(&mut s, t, 400, 0.5);
    // sit switch chatter: one sample with the sitting switch on
    let inputs = Inputs {
        switches: Some(switches(t, true, true, true)),
        ..standing(t, 0.5)
    };
    s.step(&inputs, t);
    // permissions back, user still leaning: no motion, ever
    let (out, t) = run(&mut s, t + PERIOD, 4000, 0.5);
    assert_eq!(out.v_mps, 0.0);
    assert_eq!(out.state, SafetyState::Arming);
    // user goes neutral for 0.5 s: re-armed
    let (out, _) = run(&mut s, t, 210, 0.0);
    assert_eq!(out.state, SafetyState::Armed);
}

#[test]
fn ambiguous_intent_is_a_lost_permission() {
    let (mut s, t) = armed();
    let mut inputs = standing(t, 0.0);
    if let Some(i) = inputs.intent.as_mut() {
        i.flags = INTENT_AMBIGUOUS;
    }
    let out = s.step(&inputs, t);
    assert_ne!(out.inhibit & inhibit::INTENT_INVALID, 0);
    assert_ne!(out.state, SafetyState::Armed);
}

#[test]
fn a_stamp_from_the_future_is_not_fresh() {
    let (mut s, t) = armed();
    let mut inputs = standing(t, 0.0);
    if let Some(w) = inputs.wheels.as_mut() {
        w.header.stamp_ns = t + 1_000_000_000;
    }
    let out = s.step(&inputs, t);
    assert_ne!(out.inhibit & inhibit::WHEELS_STALE, 0);
}

#[test]
fn posture_follows_the_end_switches() {
    let mut s = Supervisor::new(SafetyConfig::default());
    let mut t = 1_000_000_000;
    let mut post = |st: bool, si: bool, t: u64| {
        let i = Inputs {
            switches: Some(switches(t, st, si, false)),
            ..Inputs::default()
        };
        s.step(&i, t).posture
    };
    assert_eq!(post(false, true, t), Posture::Seated);
    t += PERIOD;
    assert_eq!(post(false, false, t), Posture::StandingUp);
    t += PERIOD;
    assert_eq!(post(true, false, t), Posture::Standing);
    t += PERIOD;
    assert_eq!(post(false, false, t), Posture::SittingDown);
    t += PERIOD;
    assert_eq!(post(false, true, t), Posture::Seated);
}

#[test]
fn inhibit_names_name_every_set_bit() {
    let names: Vec<_> = inhibit_names(inhibit::NOT_STANDING | inhibit::WHEELS_STALE).collect();
    assert_eq!(names, ["not_standing", "wheels_stale"]);
}

/// One random cycle: which inputs are present and fresh, and what they say.
#[derive(Debug, Clone)]
struct Cycle {
    gap_ns: u64,
    standing: bool,
    sitting: bool,
    lever: bool,
    switches_age_ns: u64,
    intent_age_ns: u64,
    wheels_age_ns: u64,
    v: f64,
    w: f64,
}

fn cycle() -> impl Strategy<Value = Cycle> {
    (
        prop_oneof![Just(PERIOD), 0u64..20_000_000],
        prop::bool::weighted(0.9),
        prop::bool::weighted(0.05),
        prop::bool::weighted(0.9),
        prop_oneof![9 => Just(0u64), 1 => 0u64..30_000_000],
        prop_oneof![9 => Just(0u64), 1 => 0u64..30_000_000],
        prop_oneof![9 => Just(0u64), 1 => 0u64..30_000_000],
        prop_oneof![3 => Just(0.0), 1 => -2.0f64..2.0, 1 => Just(f64::NAN)],
        prop_oneof![3 => Just(0.0), 1 => -3.0f64..3.0],
    )
        .prop_map(
            |(gap_ns, standing, sitting, lever, sa, ia, wa, v, w)| Cycle {
                gap_ns,
                standing,
                sitting,
                lever,
                switches_age_ns: sa,
                intent_age_ns: ia,
                wheels_age_ns: wa,
                v,
                w,
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn invariants_hold_over_random_input_sequences(cycles in prop::collection::vec(cycle(), 1..600)) {
        let cfg = SafetyConfig::default();
        let mut s = Supervisor::new(cfg.clone());
        let mut now = 1_000_000_000u64;
        let mut prev_v = 0.0f64;
        for c in &cycles {
            now += c.gap_ns;
            let inputs = Inputs {
                switches: Some(switches(now - c.switches_age_ns.min(now), c.standing, c.sitting, c.lever)),
                intent: Some(intent(now - c.intent_age_ns.min(now), c.v, c.w)),
                wheels: Some(wheels(now - c.wheels_age_ns.min(now))),
            };
            let out = s.step(&inputs, now);
            // never above the limits
            prop_assert!(out.v_mps <= cfg.v_max_mps && out.v_mps >= -cfg.v_back_mps);
            prop_assert!(out.omega_radps.abs() <= cfg.omega_max_radps);
            // change per step bounded by the acceleration limits (dt is capped at 10 ms)
            let dv = (out.v_mps - prev_v).abs();
            if out.mode == DriveMode::ControlledStop {
                prop_assert!(dv <= cfg.a_stop_mps2 * 0.01 + 1e-12);
            } else if out.mode == DriveMode::Drive {
                prop_assert!(dv <= cfg.a_max_mps2 * 0.01 + 1e-12);
            }
            // motion only when every permission holds or a stop is in progress
            if out.inhibit != 0 {
                prop_assert!(out.mode != DriveMode::Drive);
            }
            // brakes released only while armed or decelerating
            if out.brake_release {
                prop_assert!(matches!(out.state, SafetyState::Armed | SafetyState::Stopping));
            } else {
                prop_assert_eq!(out.v_mps, 0.0);
            }
            prop_assert!(out.v_mps.is_finite() && out.omega_radps.is_finite());
            prev_v = out.v_mps;
        }
    }
}
