//! The safety limits fit the plant's user population: no completed transition of 200 users
//! drawn from the study's distributions runs into `safety.max_transition_s`, and the mean
//! user's transitions lie inside the paper's ranges.

use qolo_config::Config;
use qolo_sim::population::UserTraits;
use qolo_sim::study;
use qolo_sim::sweep::{attempt_user, population};

#[test]
fn no_drawn_users_transition_runs_into_the_supervisors_limit() {
    let limit = Config::default().safety.max_transition_s;
    let users = population(200, 0);
    let times: Vec<f64> = users
        .iter()
        .flat_map(|(_, a)| [a.rise_s, a.sit_s])
        .flatten()
        .collect();
    assert!(
        times.len() > 300,
        "only {} completed transitions",
        times.len()
    );
    let slowest = times.iter().copied().fold(0.0, f64::max);
    assert!(
        slowest < limit,
        "a drawn user took {slowest:.1} s, safety.max_transition_s is {limit} s"
    );
    // and the old 5 s limit would have faulted most of them: the test can fail
    assert!(times.iter().filter(|t| **t > 5.0).count() * 2 > times.len());
}

#[test]
fn the_mean_user_transitions_inside_the_papers_ranges() {
    let a = attempt_user(&UserTraits::mean());
    let (Some(up), Some(down)) = (a.rise_s, a.sit_s) else {
        panic!("the mean user did not stand up and sit down: {a:?}");
    };
    assert!(study::RISE_S.within(up, study::RANGE_SD), "{up}");
    assert!(study::SIT_S.within(down, study::RANGE_SD), "{down}");
    let (Some(g), Some(b)) = (a.rise_lean_deg, a.sit_lean_deg) else {
        panic!("no lean measured: {a:?}");
    };
    assert!(study::GAMMA_DEG.within(g, study::RANGE_SD), "{g}");
    assert!(study::BETA_DEG.within(b, study::RANGE_SD), "{b}");
}
