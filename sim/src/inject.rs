//! Plays a scenario's plant faults: each is injected at its time (and speed), and cleared
//! after its `for_s`. Process and mesh faults belong to `qolo up` and are skipped here.

use crate::plant::Plant;
use crate::scenario::Fault;

/// The sim's fault player.
#[derive(Debug, Clone)]
pub struct Injector {
    faults: Vec<(usize, Fault)>,
    /// Scenario time each fault was injected [s].
    on_at: Vec<Option<f64>>,
    cleared: Vec<bool>,
    injected: u32,
}

impl Injector {
    /// A player of the plant faults among `faults` (indices stay those of the scenario).
    pub fn new(faults: &[Fault]) -> Injector {
        let faults: Vec<(usize, Fault)> = faults
            .iter()
            .enumerate()
            .filter(|(_, f)| f.action.by_sim())
            .map(|(i, f)| (i, f.clone()))
            .collect();
        let n = faults.len();
        Injector {
            faults,
            on_at: vec![None; n],
            cleared: vec![false; n],
            injected: 0,
        }
    }

    /// Injects and clears what is due at scenario time `t_s` with the base at `speed_mps`.
    /// Returns the labels of what it did, for the log.
    pub fn tick(&mut self, t_s: f64, speed_mps: f64, plant: &mut Plant) -> Vec<String> {
        let mut did = Vec::new();
        for (k, (i, f)) in self.faults.iter().enumerate() {
            let (Some(on_at), Some(cleared)) = (self.on_at.get_mut(k), self.cleared.get_mut(k))
            else {
                continue;
            };
            let channel = f.channel.unwrap_or(0);
            let wheel = f.wheel.index();
            match *on_at {
                None if t_s >= f.at_s && speed_mps >= f.when_speed_above_mps => {
                    plant.set_fault(f.action, true, channel, wheel);
                    *on_at = Some(t_s);
                    self.injected |= 1 << i;
                    did.push(format!(
                        "fault {i}: {} at t = {t_s:.3} s (base at {speed_mps:.2} m/s)",
                        f.label()
                    ));
                }
                Some(t0) if !*cleared && f.for_s.is_some_and(|d| t_s >= t0 + d) => {
                    plant.set_fault(f.action, false, channel, wheel);
                    *cleared = true;
                    did.push(format!(
                        "fault {i}: {} cleared at t = {t_s:.3} s",
                        f.label()
                    ));
                }
                _ => {}
            }
        }
        did
    }

    /// Bit i set: scenario fault i has been injected.
    pub fn injected(&self) -> u32 {
        self.injected
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use crate::user::Script;
    use qolo_config::Config;

    #[test]
    fn injects_at_time_and_speed_then_clears_after_its_duration() {
        let s = Scenario::from_toml_str(
            "name='x'\nduration_s=10\n\
             [[fault]]\nat_s=1\naction='kill'\nprocess='intent'\n\
             [[fault]]\nat_s=2\naction='sensor_open'\nchannel=4\nfor_s=0.5\n\
             [[fault]]\nat_s=0\nwhen_speed_above_mps=0.3\naction='lever_unlock'\n",
        )
        .unwrap();
        let cfg = Config::default();
        let mut plant = Plant::new(cfg.clone(), Script::new(vec![], Plant::anticipation(&cfg)));
        let mut inj = Injector::new(&s.faults);
        assert!(
            inj.tick(1.5, 0.0, &mut plant).is_empty(),
            "kill is qolo up's"
        );
        assert_eq!(inj.tick(2.0, 0.0, &mut plant).len(), 1);
        assert_eq!(inj.injected(), 0b010);
        assert_eq!(plant.broken.channel_mv[4], Some(0.0));
        inj.tick(2.4, 0.0, &mut plant);
        assert_eq!(plant.broken.channel_mv[4], Some(0.0));
        inj.tick(2.5, 0.0, &mut plant);
        assert_eq!(plant.broken.channel_mv[4], None, "cleared after for_s");
        assert!(!plant.broken.lever_open);
        inj.tick(3.0, 0.31, &mut plant);
        assert!(plant.broken.lever_open);
        assert_eq!(inj.injected(), 0b110);
    }
}
