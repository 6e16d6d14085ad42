//! The rule table against DESIGN.md section 6 and the wire format (`qolo_msg::bits`).

use crate::rules::{mask, Action, Bit, Clear, Rule, Trace, When, RULES};
use qolo_msg::{fault, inhibit};

/// Where an item of DESIGN.md section 6 is implemented.
#[derive(Debug, Clone, Copy)]
enum By {
    /// By these rows of [`RULES`].
    Rules(&'static [&'static str]),
    /// By the engine's mechanism, not by one row (where).
    Engine(&'static str),
    /// Outside the supervisor (where).
    Elsewhere(&'static str),
}
use By::{Elsewhere, Engine, Rules};

/// Every fault row and the latch that keeps them.
const FAULTS_AND_LATCH: &[&str] = &[
    "both_end_switches",
    "transition_too_long",
    "standing_lost_locked",
    "lever_unlocked_moving",
    "brake_mismatch",
    "wheel_divergence",
    "drive_fault",
    "wheel_feedback_stale",
    "can_bus",
    "torso_channel_invalid",
    "can_spoofed",
    "supervisor_lost_engaged",
    "latch_not_kept",
    "fault_latched",
];

/// Every item of DESIGN.md section 6, by its first words (as DESIGN.md has them, whitespace
/// aside), and what implements it.
#[rustfmt::skip]
const ITEMS: &[(&str, By)] = &[
    ("Posture comes from the end-switches and the lever", Engine("engine::posture_after; rows read Seen::posture")),
    ("The supervisor is a pure state machine", Engine("engine::step(cfg, state, inputs, now) -> (state, output)")),
    // - Motion only when ...
    ("Motion only when", Rules(&["not_standing", "sitting", "lever_unlocked", "switches_stale", "intent_stale", "wheels_stale", "fault_latched", "await_neutral"])),
    ("standing switch on", Rules(&["not_standing"])),
    ("sitting switch off", Rules(&["sitting"])),
    ("lever locked", Rules(&["lever_unlocked"])),
    ("every input fresh", Rules(&["switches_stale", "intent_stale", "wheels_stale"])),
    ("no active or latched fault", Rules(FAULTS_AND_LATCH)),
    ("the intent was neutral for at least 0.5 s since the last arming", Rules(&["await_neutral"])),
    ("Otherwise the drive command is zero and the brakes are engaged", Engine("Action::ControlledStop at rest: DriveMode::Disabled, brake_release false")),
    // - The brakes are engaged by default ...
    ("The brakes are engaged by default", Engine("brake_release only while armed or stopping")),
    ("A dead supervisor means engaged brakes", Elsewhere("brake.rs: the release line is a keep-alive into a monostable")),
    // - Losing a permission while moving ...
    ("Losing a permission while moving starts a controlled stop", Engine("Action::ControlledStop: Armed -> Stopping at a_stop_mps2, then Inhibited")),
    ("Nothing ever resumes by itself", Rules(&["input_restarted", "await_neutral", "fault_latched", "supervisor_lost_engaged", "latch_not_kept"])),
    ("re-arming needs neutral intent held 0.5 s", Rules(&["await_neutral"])),
    ("a latched fault needs the reset input as well", Rules(&["fault_latched"])),
    // - Contradictions are faults ...
    ("Contradictions are faults", Rules(&["both_end_switches", "standing_lost_locked", "wheel_divergence", "drive_fault", "intent_ambiguous"])),
    ("both end-switches on", Rules(&["both_end_switches"])),
    ("the standing switch lost while the lever is locked", Rules(&["standing_lost_locked"])),
    ("motion commanded but wheels not turning", Rules(&["wheel_divergence"])),
    ("a wheel drive in fault", Rules(&["drive_fault"])),
    ("ambiguous gestures (forward and backward at once) give zero intent", Rules(&["intent_ambiguous"])),
    ("The emergency input asks for a quick stop", Rules(&["emergency"])),
    ("The motor process does not trust anyone", Elsewhere("services/motor: command watchdog and the drives' heartbeat consumer")),
    ("All timing uses the monotonic clock", Engine("now is passed in (main.rs reads CLOCK_MONOTONIC)")),
    ("Only the supervisor commands motion", Elsewhere("qolo-auth seals; qolo-mesh creates the services once")),
    ("Limits fit the users", Rules(&["transition_too_long"])),
    // Timing budget
    ("torso or switch sample stale", Rules(&["switches_stale", "intent_stale"])),
    ("intent stale at the supervisor", Rules(&["intent_stale"])),
    ("drive command stale at the motor process", Elsewhere("services/motor: the command watchdog")),
    ("wheel feedback stale", Rules(&["wheels_stale", "wheel_feedback_stale"])),
    ("switch debounce", Elsewhere("services/sensors: the debouncers")),
    ("neutral hold before arming", Rules(&["await_neutral"])),
    ("drives stop on CAN silence", Elsewhere("services/motor: the drives' configuration")),
    ("any fault detected to first decelerating command", Engine("rows are judged before the state machine of the same cycle")),
    // Fault scenarios the tests must cover
    ("sensor open circuit", Rules(&["torso_channel_invalid"])),
    ("rail value", Rules(&["torso_channel_invalid"])),
    ("NaN or Inf", Rules(&["intent_ambiguous", "torso_channel_invalid"])),
    ("frozen ADC frames", Rules(&["torso_channel_invalid"])),
    ("stuck sensor", Rules(&["torso_channel_invalid"])),
    ("ambiguous gesture", Rules(&["intent_ambiguous"])),
    ("user lets go while driving", Elsewhere("services/intent: no pressure is zero intent; the drive ramps to zero")),
    ("user leaves the device", Rules(&["user_absent"])),
    ("non-neutral input at power-up", Rules(&["await_neutral"])),
    ("both end-switches", Rules(&["both_end_switches"])),
    ("neither for longer than a transition takes", Rules(&["transition_too_long"])),
    ("switch chatter", Elsewhere("services/sensors: the debouncers")),
    ("lever unlocked while driving", Rules(&["lever_unlocked", "lever_unlocked_moving"])),
    ("brake feedback contradicting posture", Rules(&["brake_mismatch"])),
    ("drive command stale", Elsewhere("services/motor: the command watchdog")),
    ("CAN bus-off", Rules(&["can_bus"])),
    ("error-passive", Rules(&["can_bus"])),
    ("unknown or spoofed frames", Rules(&["can_spoofed"])),
    ("a drive reporting a fault", Rules(&["drive_fault"])),
    ("commanded and measured wheel speed diverging", Rules(&["wheel_divergence"])),
    ("a drive rebooting mid-drive", Rules(&["drive_fault", "wheel_feedback_stale"])),
    ("`kill -9` and `kill -STOP` of every process", Rules(&["input_restarted", "switches_stale", "intent_stale", "wheel_feedback_stale", "supervisor_lost_engaged"])),
    ("start-order permutations", Rules(&["switches_stale", "intent_stale", "wheels_stale", "await_neutral"])),
    ("a second publisher on the drive command", Elsewhere("qolo-auth: the motor acts on sealed commands only")),
    ("message floods", Elsewhere("qolo-mesh: small buffers, the newest sample wins")),
    ("CPU overload", Rules(&["input_restarted"])),
    ("clock steps", Engine("dt capped at 10 ms, never negative; stamps from the future are stale")),
    ("logger disk full", Elsewhere("services/logger")),
    ("malformed config", Elsewhere("shared/config: validation at start")),
];

/// The rows DESIGN.md section 6 does not state yet (each gives its reason in `why`).
const CODE_ONLY: &[&str] = &[];

fn row(name: &str) -> Option<&'static Rule> {
    RULES.iter().find(|r| r.name == name)
}

#[test]
fn every_design_item_maps_to_a_rule_or_says_where_it_lives() {
    for (quote, by) in ITEMS {
        match by {
            Rules(names) => {
                assert!(!names.is_empty(), "{quote:?} maps to no rule");
                for n in *names {
                    assert!(row(n).is_some(), "{quote:?}: no rule {n:?}");
                }
            }
            Engine(where_) | Elsewhere(where_) => assert!(!where_.is_empty(), "{quote:?}"),
        }
    }
}

#[test]
fn every_rule_traces_to_a_design_item_that_lists_it() {
    for r in &RULES {
        match r.design {
            Trace::Design(q) => assert!(
                ITEMS
                    .iter()
                    .any(|(iq, by)| *iq == q && matches!(by, Rules(n) if n.contains(&r.name))),
                "{}: its DESIGN quote {q:?} is no item listing it",
                r.name
            ),
            Trace::CodeOnly => assert!(CODE_ONLY.contains(&r.name), "{} is code only", r.name),
        }
        assert!(!r.why.is_empty(), "{} says why", r.name);
    }
    for n in CODE_ONLY {
        assert_eq!(row(n).map(|r| r.design), Some(Trace::CodeOnly), "{n}");
    }
}

/// Section 6 of DESIGN.md, whitespace collapsed, if the shared checkout has it.
fn section_6() -> Option<String> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/DESIGN.md");
    let text = std::fs::read_to_string(&path).ok()?;
    let start = text.find("## 6.")?;
    let end = text
        .get(start..)?
        .find("## 7.")
        .map_or(text.len(), |e| start + e);
    text.get(start..end).map(str::to_string)
}

fn squash(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Splits at `,` and `;` outside parentheses.
fn pieces(s: &str) -> Vec<String> {
    let (mut out, mut cur, mut depth) = (Vec::new(), String::new(), 0);
    for ch in s.chars() {
        match ch {
            '(' => depth += 1,
            ')' => depth -= 1,
            ',' | ';' if depth == 0 => {
                out.push(cur.trim().to_string());
                cur.clear();
                continue;
            }
            _ => {}
        }
        cur.push(ch);
    }
    out.push(cur.trim().trim_end_matches('.').to_string());
    out.into_iter().filter(|p| !p.is_empty()).collect()
}

#[test]
fn the_quotes_are_in_design_md_and_every_item_there_is_listed() {
    let Some(sec) = section_6() else {
        eprintln!("DESIGN.md not found beside the checkout: quotes not checked");
        return;
    };
    let flat = squash(&sec);
    for (quote, _) in ITEMS {
        assert!(
            flat.contains(&squash(quote)),
            "not in DESIGN.md 6: {quote:?}"
        );
    }
    let known = |text: &str| ITEMS.iter().any(|(q, _)| squash(text).starts_with(q));
    // every bullet
    let mut bullets = 0;
    for b in sec.split("\n- ").skip(1) {
        bullets += 1;
        assert!(known(b), "DESIGN.md 6 bullet with no item: {:?}", squash(b));
    }
    assert!(bullets >= 8, "{bullets} bullets");
    // every row of the timing budget
    let mut rows = 0;
    for line in sec.lines().filter(|l| l.starts_with('|')) {
        let cell = line
            .trim_matches('|')
            .split('|')
            .next()
            .unwrap_or("")
            .trim();
        if cell == "what" || cell.starts_with("---") {
            continue;
        }
        rows += 1;
        assert!(known(cell), "timing budget row with no item: {cell:?}");
    }
    assert!(rows >= 8, "{rows} rows");
    // every fault scenario
    let scen = sec
        .split("Fault scenarios the tests must cover")
        .nth(1)
        .and_then(|t| t.split_once(':'))
        .map(|(_, list)| squash(list))
        .unwrap_or_default();
    let list = pieces(&scen);
    assert!(list.len() >= 30, "{list:?}");
    for p in list {
        assert!(known(&p), "fault scenario with no item: {p:?}");
    }
}

#[test]
fn the_table_is_the_wire_format_of_qolo_msg_bits() {
    let inh: Vec<_> = RULES
        .iter()
        .filter(|r| matches!(r.bit, Bit::Inhibit(_)))
        .collect();
    let flt: Vec<_> = RULES
        .iter()
        .filter(|r| matches!(r.bit, Bit::Fault(_)))
        .collect();
    assert_eq!(inh.len(), inhibit::NAMES.len());
    assert_eq!(flt.len(), fault::NAMES.len());
    // in bit order, each at its position with its name
    for (k, (r, n)) in inh.iter().zip(inhibit::NAMES).enumerate() {
        assert_eq!((r.bit, r.name), (Bit::Inhibit(k as u32), n));
    }
    for (k, (r, n)) in flt.iter().zip(fault::NAMES).enumerate() {
        assert_eq!((r.bit, r.name), (Bit::Fault(k as u32), n));
    }
    // and the named constants agree
    let by_name = |n: &str| row(n).map(|r| r.bit.mask()).unwrap_or(0);
    for (bit, n) in [
        (inhibit::NOT_STANDING, "not_standing"),
        (inhibit::SITTING, "sitting"),
        (inhibit::LEVER_UNLOCKED, "lever_unlocked"),
        (inhibit::EMERGENCY, "emergency"),
        (inhibit::SWITCHES_STALE, "switches_stale"),
        (inhibit::INTENT_STALE, "intent_stale"),
        (inhibit::INTENT_AMBIGUOUS, "intent_ambiguous"),
        (inhibit::WHEELS_STALE, "wheels_stale"),
        (inhibit::USER_ABSENT, "user_absent"),
        (inhibit::FAULT_LATCHED, "fault_latched"),
        (inhibit::INPUT_RESTARTED, "input_restarted"),
        (inhibit::AWAIT_NEUTRAL, "await_neutral"),
        (fault::BOTH_END_SWITCHES, "both_end_switches"),
        (fault::TRANSITION_TOO_LONG, "transition_too_long"),
        (fault::STANDING_LOST_LOCKED, "standing_lost_locked"),
        (fault::LEVER_UNLOCKED_MOVING, "lever_unlocked_moving"),
        (fault::BRAKE_MISMATCH, "brake_mismatch"),
        (fault::WHEEL_DIVERGENCE, "wheel_divergence"),
        (fault::DRIVE_FAULT, "drive_fault"),
        (fault::WHEEL_FEEDBACK_STALE, "wheel_feedback_stale"),
        (fault::CAN_BUS, "can_bus"),
        (fault::TORSO_CHANNEL_INVALID, "torso_channel_invalid"),
        (fault::CAN_SPOOFED, "can_spoofed"),
        (fault::SUPERVISOR_LOST_ENGAGED, "supervisor_lost_engaged"),
        (fault::LATCH_NOT_KEPT, "latch_not_kept"),
    ] {
        assert_eq!(by_name(n), bit, "{n}");
    }
    assert_eq!(mask(true, None), (1 << 13) - 1);
    assert_eq!(mask(false, None), (1 << 12) - 1);
    assert_eq!(
        Bit::Fault(32).mask(),
        0,
        "a position past the word is no bit"
    );
}

#[test]
fn the_table_keeps_its_own_rules() {
    for r in &RULES {
        // faults latch; inhibits clear with their condition (or are reported until armed)
        match r.bit {
            Bit::Fault(_) => assert!(
                matches!(r.clear, Clear::ResetAtRest | Clear::ResetAtRestIfEngaged),
                "{}",
                r.name
            ),
            Bit::Inhibit(_) => assert!(
                matches!(r.clear, Clear::WithCondition | Clear::ReportUntilArmed),
                "{}",
                r.name
            ),
        }
        // no row merely allows
        assert!(r.action > Action::Allow, "{}", r.name);
    }
    // exactly one row is the latch itself
    let latch: Vec<_> = RULES
        .iter()
        .filter(|r| matches!(r.when, When::AnyLatched))
        .map(|r| r.name)
        .collect();
    assert_eq!(latch, ["fault_latched"]);
    assert!(Action::Allow < Action::Inhibit);
    assert!(Action::Inhibit < Action::ControlledStop);
    assert!(Action::ControlledStop < Action::QuickStop);
}

// ---- Every row's condition against an independent formula, over random cycles.

mod conditions {
    use crate::engine::{Previous, Seen};
    use crate::rules::{When, RULES};
    use proptest::prelude::*;
    use proptest::test_runner::{Config, TestRunner};
    use qolo_config::SafetyConfig;
    use qolo_msg::{Intent, Posture, SafetyState, Switches, Wheel, WheelState};

    /// The rows' conditions written out again from DESIGN.md section 6 and the rows' `why`
    /// (not from the table): `None` for the rows the engine decides (`AnyLatched`).
    fn expected(name: &str, s: &Seen, p: &Previous) -> Option<bool> {
        let c = s.cfg;
        let sw = s.switches;
        let int = s.intent;
        let wh = s.wheels;
        let wheels = wh.map(|w| w.wheel).unwrap_or_default();
        let heard = |x: &Wheel| (1..=4).contains(&x.drive_state); // a code it knows, not unknown (0)
        Some(match name {
            "not_standing" => sw.is_some_and(|w| !w.standing),
            "sitting" => sw.is_some_and(|w| w.sitting),
            "lever_unlocked" => sw.is_some_and(|w| !w.lever_locked),
            "emergency" => sw.is_some_and(|w| w.emergency),
            "switches_stale" => sw.is_none(),
            "intent_stale" => int.is_none(),
            "intent_ambiguous" => int.is_some_and(|i| {
                i.flags & 1 != 0
                    || i.v_mps.is_nan()
                    || i.v_mps.is_infinite()
                    || i.omega_radps.is_nan()
                    || i.omega_radps.is_infinite()
            }),
            "wheels_stale" => wh.is_none() || wheels.iter().any(|x| x.stale),
            "user_absent" => {
                c.contact_pressure > 0.0
                    && int.is_some()
                    && s.posture == Posture::Standing
                    && match s.last_contact_ns {
                        None => true,
                        Some(t) => {
                            s.now_ns >= t && (s.now_ns - t) as f64 >= c.user_absent_s * 1e9
                                || s.now_ns < t && 0.0 >= c.user_absent_s * 1e9
                        }
                    }
            }
            "input_restarted" => s.restarted,
            "await_neutral" => {
                matches!(p.state, SafetyState::Inhibited | SafetyState::Arming) && !s.neutral
            }
            "both_end_switches" => sw.is_some_and(|w| w.standing && w.sitting),
            "transition_too_long" => sw.is_some_and(|w| !w.standing && !w.sitting),
            "standing_lost_locked" => {
                sw.is_some_and(|w| !w.standing && w.lever_locked)
                    && (p.posture == Posture::Standing || p.with_switches & (1 << 2) != 0)
            }
            "lever_unlocked_moving" => {
                sw.is_some_and(|w| !w.lever_locked)
                    && (p.v_mps.abs() > c.neutral_v_mps
                        || p.omega_radps.abs() > c.neutral_omega_radps)
            }
            // the feedback reads engaged while we released, or released while we engaged
            "brake_mismatch" => sw.is_some_and(|w| w.brake_engaged == p.brake_release),
            "wheel_divergence" => {
                wh.is_some()
                    && wheels.iter().any(|x| {
                        let off = x.commanded_mps - x.measured_mps;
                        off.is_nan()
                            || off > c.wheel_divergence_mps
                            || -off > c.wheel_divergence_mps
                    })
            }
            "drive_fault" => wh.is_some() && wheels.iter().any(|x| x.fault || x.drive_state == 4),
            "wheel_feedback_stale" => match wh {
                None => s.wheels_were_fresh,
                Some(_) => wheels.iter().any(|x| x.stale && heard(x)),
            },
            "can_bus" => {
                wh.is_some_and(|w| w.bus_state == 2 || w.bus_state == 3 || w.bus_state > 3)
            }
            "torso_channel_invalid" => int.is_some_and(|i| i.flags & 2 != 0),
            "can_spoofed" => wh.is_some_and(|w| w.spoofing),
            "supervisor_lost_engaged" => s.store.predecessor_engaged,
            "latch_not_kept" => s.store.not_kept,
            _ => return None,
        })
    }

    fn f64_any() -> impl Strategy<Value = f64> {
        prop_oneof![
            4 => -2.0f64..2.0,
            2 => prop_oneof![Just(0.0), Just(0.02), Just(-0.02), Just(0.05), Just(-0.05), Just(0.2), Just(-0.2)],
            1 => prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)],
        ]
    }

    fn wheel() -> impl Strategy<Value = Wheel> {
        (f64_any(), f64_any(), 0u8..6, any::<bool>(), any::<bool>()).prop_map(
            |(commanded_mps, measured_mps, drive_state, fault, stale)| Wheel {
                commanded_mps,
                measured_mps,
                drive_state,
                fault,
                stale,
                ..Wheel::default()
            },
        )
    }

    fn posture() -> impl Strategy<Value = Posture> {
        (0u8..5).prop_map(Posture::from_u8)
    }

    fn state() -> impl Strategy<Value = SafetyState> {
        (0u8..4).prop_map(|k| SafetyState::from_u8(k).unwrap_or(SafetyState::Inhibited))
    }

    type Cycle = (
        Option<Switches>,
        Option<Intent>,
        Option<WheelState>,
        (bool, bool, Posture, bool, Option<u64>, u64),
        (bool, bool),
    );

    fn cycle() -> impl Strategy<Value = Cycle> {
        let switches =
            prop::option::of(prop::array::uniform6(any::<bool>()).prop_map(|b| Switches {
                standing: b[0],
                sitting: b[1],
                lever_locked: b[2],
                emergency: b[3],
                reset: b[4],
                brake_engaged: b[5],
                ..Switches::default()
            }));
        let intent =
            prop::option::of(
                (f64_any(), f64_any(), 0u8..4).prop_map(|(v, w, flags)| Intent {
                    v_mps: v,
                    omega_radps: w,
                    flags,
                    ..Intent::default()
                }),
            );
        let wheels = prop::option::of((wheel(), wheel(), 0u8..5, any::<bool>()).prop_map(
            |(a, b, bus, spoofing)| WheelState {
                wheel: [a, b],
                bus_state: bus,
                spoofing,
                ..WheelState::default()
            },
        ));
        let rest = (
            any::<bool>(),
            any::<bool>(),
            posture(),
            any::<bool>(),
            prop::option::of(0u64..20_000_000_000),
            0u64..20_000_000_000,
        );
        (
            switches,
            intent,
            wheels,
            rest,
            (any::<bool>(), any::<bool>()),
        )
    }

    fn previous() -> impl Strategy<Value = Previous> {
        (
            state(),
            posture(),
            f64_any(),
            f64_any(),
            any::<bool>(),
            any::<u32>(),
        )
            .prop_map(
                |(state, posture, v_mps, omega_radps, brake_release, with_switches)| Previous {
                    state,
                    posture,
                    v_mps,
                    omega_radps,
                    brake_release,
                    with_switches,
                    ..Previous::default()
                },
            )
    }

    /// Run by a runner of its own: 4000 cases whatever `PROPTEST_CASES` says (cargo mutants
    /// sets it low for the long sequence test; this one takes a second).
    #[test]
    fn every_row_holds_exactly_when_its_independent_formula_does() {
        let mut runner = TestRunner::new(Config {
            cases: 4000,
            failure_persistence: None,
            ..Config::default()
        });
        let all = (cycle(), previous(), prop_oneof![Just(0.0), Just(50.0)]);
        let result = runner.run(&all, |(cycle, p, pressure)| {
            let (
                switches,
                intent,
                wheels,
                (restarted, were_fresh, posture, neutral, contact, now),
                (predecessor_engaged, not_kept),
            ) = cycle;
            let cfg = SafetyConfig {
                contact_pressure: pressure,
                ..SafetyConfig::default()
            };
            let s = Seen {
                cfg: &cfg,
                now_ns: now,
                switches,
                intent,
                wheels,
                wheels_were_fresh: were_fresh,
                restarted,
                posture,
                neutral,
                last_contact_ns: contact,
                store: crate::StoreView {
                    predecessor_engaged,
                    not_kept,
                },
            };
            for r in &RULES {
                let cond = match r.when {
                    When::Now(c) | When::For(c, _) => c,
                    When::AnyLatched => {
                        prop_assert_eq!(expected(r.name, &s, &p), None);
                        continue;
                    }
                };
                prop_assert_eq!(
                    Some(cond(&s, &p)),
                    expected(r.name, &s, &p),
                    "{}: {:?} {:?}",
                    r.name,
                    s,
                    p
                );
            }
            Ok(())
        });
        if let Err(e) = result {
            panic!("{e}");
        }
    }

    #[test]
    fn the_hold_times_are_the_configured_ones() {
        let c = SafetyConfig::default();
        let hold = |name: &str| {
            RULES
                .iter()
                .find(|r| r.name == name)
                .and_then(|r| match r.when {
                    When::For(_, h) => Some(h(&c)),
                    _ => None,
                })
        };
        assert_eq!(
            hold("transition_too_long"),
            Some((c.max_transition_s * 1e9) as u64)
        );
        assert_eq!(
            hold("brake_mismatch"),
            Some((c.brake_mismatch_ms * 1e6) as u64)
        );
        assert_eq!(
            hold("wheel_divergence"),
            Some((c.wheel_divergence_ms * 1e6) as u64)
        );
        let timed = RULES
            .iter()
            .filter(|r| matches!(r.when, When::For(..)))
            .count();
        assert_eq!(timed, 3);
    }
}
