//! The master of the original Qolo wheel bus (Yamaha JW drives): one command frame for both
//! wheels each cycle, one feedback frame per wheel echoing the command it received.

use super::{Master, Profile};
use crate::gate::{Gate, Limits, Refused, Row, Table};
use crate::motion::Setpoint;
use qolo_config::MotorConfig;
use qolo_msg::{DriveState, Wheel};
use qolo_wheelbus::yamaha_jw::{self, Side};
use qolo_wheelbus::{CanFrame, FrameBuf};

/// Consecutive feedback frames whose echo matches none of our last two commands before the
/// drive counts as faulty.
const ECHO_MISMATCH_LIMIT: u8 = 3;

/// What the master knows of one JW drive.
#[derive(Debug, Clone, Copy, Default)]
struct JwLink {
    actual_raw: i16,
    last_feedback_ns: Option<u64>,
    echo_mismatches: u8,
    heard: bool,
}

/// The JW profile: [`JwMaster`] and the gate for it.
#[derive(Debug, Clone, Copy)]
pub struct JwProfile;

impl Profile for JwProfile {
    fn master(&self, cfg: &MotorConfig) -> Box<dyn Master> {
        Box::new(JwMaster::new(cfg))
    }

    fn gate(&self, cfg: &MotorConfig) -> Gate {
        let ext = |id| Some(Row::ext(id, Some(4)));
        let rx: Table = [
            ext(yamaha_jw::FEEDBACK_LEFT_ID),
            ext(yamaha_jw::FEEDBACK_RIGHT_ID),
            None,
            None,
            None,
            None,
            None,
            None,
        ];
        let tx: Table = [
            ext(yamaha_jw::COMMAND_ID),
            None,
            None,
            None,
            None,
            None,
            None,
            None,
        ];
        let limits = Limits {
            nodes: [cfg.node_left, cfg.node_right],
            max_target: i32::from(yamaha_jw::to_raw(cfg.v_max_mps, cfg.wheel_radius_m)).abs(),
        };
        Gate::with_tables(rx, tx, limits, clamp)
    }
}

/// The gate's clamp of a command frame: both wheels' targets within the limit.
fn clamp(limits: &Limits, f: &CanFrame) -> Result<CanFrame, Refused> {
    let mut out = *f;
    let [a0, a1, b0, b1, ..] = f.data;
    let lim = limits.max_target.clamp(0, i32::from(i16::MAX)) as i16;
    let a = i16::from_be_bytes([a0, a1]).clamp(-lim, lim).to_be_bytes();
    let b = i16::from_be_bytes([b0, b1]).clamp(-lim, lim).to_be_bytes();
    out.data = [a[0], a[1], b[0], b[1], 0, 0, 0, 0];
    Ok(out)
}

/// The JW master of both wheels.
#[derive(Debug, Clone)]
pub struct JwMaster {
    wheel_radius_m: f64,
    feedback_stale_ns: u64,
    links: [JwLink; 2],
    /// Our last two commands, newest first (left, right) [raw]: a drive echoes one of them.
    sent: [(i16, i16); 2],
    released: bool,
}

impl JwMaster {
    /// Both drives unheard.
    pub fn new(cfg: &MotorConfig) -> JwMaster {
        JwMaster {
            wheel_radius_m: cfg.wheel_radius_m,
            feedback_stale_ns: (cfg.feedback_stale_ms * 1e6) as u64,
            links: [JwLink::default(); 2],
            sent: [(0, 0); 2],
            released: false,
        }
    }
}

impl Master for JwMaster {
    fn receive(&mut self, f: &CanFrame, now_ns: u64) -> bool {
        let Some(yamaha_jw::Message::Feedback { side, echo, actual }) = yamaha_jw::decode(f) else {
            return false;
        };
        let expected = |s: &(i16, i16)| match side {
            Side::Left => s.0,
            Side::Right => s.1,
        };
        let matches = self.sent.iter().any(|s| expected(s) == echo);
        if let Some(l) = self.links.get_mut(side.index()) {
            l.actual_raw = actual;
            l.last_feedback_ns = Some(now_ns);
            l.heard = true;
            l.echo_mismatches = if matches {
                0
            } else {
                l.echo_mismatches.saturating_add(1)
            };
        }
        true
    }

    fn cycle(
        &mut self,
        sp: &Setpoint,
        leaving: bool,
        now_ns: u64,
        frames: &mut FrameBuf,
    ) -> [Wheel; 2] {
        let [left, right] = sp.wheel_mps;
        let raw = |s: f64| {
            if sp.enable {
                yamaha_jw::to_raw(s, self.wheel_radius_m)
            } else {
                0
            }
        };
        let command = (raw(left), raw(right));
        let [newest, _] = self.sent;
        self.sent = [command, newest];
        if !self.released {
            frames.push(yamaha_jw::command(command.0, command.1));
        }
        // These drives have no state to leave: zero sent once with the wheels stopped is all.
        if leaving && !sp.enable {
            self.released = true;
        }
        let mut wheels = [Wheel::default(); 2];
        for ((link, speed), wheel) in self.links.iter().zip(sp.wheel_mps).zip(wheels.iter_mut()) {
            let stale = link
                .last_feedback_ns
                .is_none_or(|t| now_ns.saturating_sub(t) > self.feedback_stale_ns);
            let state = match (link.heard, stale) {
                (false, _) => DriveState::Unknown,
                (true, true) => DriveState::Disabled,
                (true, false) => DriveState::Enabled,
            };
            *wheel = Wheel {
                commanded_mps: speed,
                measured_mps: yamaha_jw::from_raw(link.actual_raw, self.wheel_radius_m),
                current_a: 0.0,
                drive_state: state as u8,
                fault: link.echo_mismatches >= ECHO_MISMATCH_LIMIT,
                stale,
                emcy_code: 0,
                error_register: 0,
            };
        }
        wheels
    }

    fn released(&self) -> bool {
        self.released
    }

    fn take_report(&mut self) -> Option<String> {
        None
    }
}
