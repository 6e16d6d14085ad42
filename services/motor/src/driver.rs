//! The driver: motion, the gate and the profile's master composed into one pure step.
//! Frames received and `now` in, frames to send and wheel state out.

use crate::gate::{Gate, Heard, Refused};
use crate::master::cia402::AT_REST_MPS;
use crate::master::{self, Master};
use crate::motion::{self, Motion, Setpoint};
use qolo_config::MotorConfig;
use qolo_msg::{BusState, DriveCommand, WheelState};
use qolo_wheelbus::errframe::{self, BusLevel};
use qolo_wheelbus::{BusError, CanFrame, FrameBuf, Received};

/// The wheel bus's controller level as the message contract names it. Matched exhaustively:
/// a level added to the bus layer must be given a state here.
pub fn bus_state(level: BusLevel) -> BusState {
    match level {
        BusLevel::Active => BusState::ErrorActive,
        BusLevel::Warning => BusState::ErrorWarning,
        BusLevel::Passive => BusState::ErrorPassive,
        BusLevel::Off => BusState::BusOff,
    }
}

/// A frame carrying one of our own ids keeps `spoofing` set this long [ns].
const SPOOF_HOLD_NS: u64 = 1_000_000_000;

/// The motor driver.
pub struct Driver {
    cfg: MotorConfig,
    motion: Motion,
    gate: Gate,
    master: Box<dyn Master>,
    rx_rejected: u32,
    tx_errors: u32,
    /// Frames the master made that the gate did not let out (none, unless the master errs).
    tx_refused: u32,
    last_refusal: Option<Refused>,
    spoofed: u32,
    last_spoof_ns: Option<u64>,
    bus_errors: u32,
    /// The controller state from the newest error frame that reported one.
    controller: BusLevel,
    /// The interface refused to send (down, or bus-off without restart).
    interface_down: bool,
    /// The worst bus state since motion was last off: kept until then, so that a bus that
    /// recovers by itself never resumes motion.
    bus_held: BusLevel,
    made: FrameBuf,
    frames: FrameBuf,
    /// Leaving: a wheel was still measured turning last cycle.
    rolling: bool,
    /// Leaving: a zero target has been sent with the drives still enabled.
    zero_sent: bool,
}

impl Driver {
    /// A driver with both drives unknown and the wheels commanded at zero.
    pub fn new(cfg: MotorConfig) -> Driver {
        let profile = master::profile(cfg.profile);
        Driver {
            gate: profile.gate(&cfg),
            master: profile.master(&cfg),
            cfg,
            motion: Motion::default(),
            rx_rejected: 0,
            tx_errors: 0,
            tx_refused: 0,
            last_refusal: None,
            spoofed: 0,
            last_spoof_ns: None,
            bus_errors: 0,
            controller: BusLevel::Active,
            interface_down: false,
            bus_held: BusLevel::Active,
            made: FrameBuf::default(),
            frames: FrameBuf::default(),
            rolling: false,
            zero_sent: false,
        }
    }

    /// Handles one received frame or error frame. Frames the gate does not name are counted
    /// and ignored; frames carrying our own transmit ids (someone else speaking as us) are
    /// counted as spoofed and reported.
    pub fn receive(&mut self, rx: &Received, now_ns: u64) {
        match rx {
            Received::Frame(f) => match self.gate.rx(f) {
                Heard::Drive => {
                    if !self.master.receive(f, now_ns) {
                        self.rx_rejected = self.rx_rejected.saturating_add(1);
                    }
                }
                Heard::Spoofed => {
                    self.spoofed = self.spoofed.saturating_add(1);
                    self.last_spoof_ns = Some(now_ns);
                }
                Heard::Rejected => self.rx_rejected = self.rx_rejected.saturating_add(1),
            },
            Received::Error { class, data } => {
                self.bus_errors = self.bus_errors.saturating_add(1);
                if let Some(level) = errframe::decode(*class, data).level {
                    self.controller = level;
                }
            }
        }
    }

    /// Takes the result of one send: a refused send counts, and an interface that is down
    /// (or bus-off) is a bus fault until a send succeeds again.
    pub fn sent(&mut self, result: &Result<(), BusError>) {
        match result {
            Ok(()) => self.interface_down = false,
            Err(BusError::Down(_)) => {
                self.tx_errors = self.tx_errors.saturating_add(1);
                self.interface_down = true;
            }
            Err(_) => self.tx_errors = self.tx_errors.saturating_add(1),
        }
    }

    /// True if the command is younger than the watchdog limit at `now_ns`.
    pub fn command_fresh(&self, cmd: Option<&DriveCommand>, now_ns: u64) -> bool {
        motion::command_fresh(&self.cfg, cmd, now_ns)
    }

    /// The first moment [ns] at which `cmd` is stale (see [`motion::command_stale_at_ns`]).
    pub fn command_stale_at_ns(&self, cmd: Option<&DriveCommand>) -> Option<u64> {
        motion::command_stale_at_ns(&self.cfg, cmd)
    }

    /// A line for the operator, once per new event: a drive that refused its configuration,
    /// or a frame the gate held back.
    pub fn take_report(&mut self) -> Option<String> {
        if let Some(r) = self.master.take_report() {
            return Some(r);
        }
        self.last_refusal.take().map(|r| {
            format!(
                "the gate held back {} frame(s) of the master ({r:?}): a defect of qolo-motor; the wheels got none of them",
                self.tx_refused
            )
        })
    }

    /// The bus state as reported: the live one, or worse if it was worse since motion was
    /// last off.
    fn bus_level(&self) -> BusLevel {
        let live = if self.interface_down {
            BusLevel::Off
        } else {
            self.controller
        };
        live.max(self.bus_held)
    }

    /// One cycle at `now_ns` with the newest drive command. Returns the frames to send (in
    /// order) and the wheel state to publish.
    pub fn step(&mut self, cmd: Option<&DriveCommand>, now_ns: u64) -> (&[CanFrame], WheelState) {
        // After the bus was passive or off, we stop on the quick stop ramp and stay stopped
        // until motion is off, whatever the command says: no resumption by itself.
        let bus_fault = self.bus_level() >= BusLevel::Passive;
        let sp = self.motion.step(&self.cfg, cmd, now_ns, bus_fault);
        let origin_ns = cmd.map(|c| c.header.origin_ns).unwrap_or(0);
        let state = self.cycle(&sp, false, origin_ns, now_ns);
        (self.frames.as_slice(), state)
    }

    /// One cycle of leaving, at `now_ns` (call it each period until it says done): the
    /// wheels ramp to zero with the drives enabled, then the drives are disabled and let go
    /// of. True once nothing more needs sending.
    pub fn shutdown_step(&mut self, now_ns: u64) -> (&[CanFrame], bool) {
        let mut sp = self.motion.shutdown_step(&self.cfg, now_ns);
        let ramp_done = !sp.enable;
        // Disabled only once the wheels are seen at rest (a drive disabled while its wheel
        // still turns lets it coast), and only after a zero target went out while enabled: a
        // wheel that reads at rest below the last small step of the ramp is not left on it.
        sp.enable |= self.rolling || !self.zero_sent;
        let ws = self.cycle(&sp, true, 0, now_ns);
        self.zero_sent |= ramp_done;
        self.rolling = ws
            .wheel
            .iter()
            .any(|w| !w.stale && w.measured_mps.abs() > AT_REST_MPS);
        (self.frames.as_slice(), self.master.released())
    }

    fn cycle(&mut self, sp: &Setpoint, leaving: bool, origin_ns: u64, now_ns: u64) -> WheelState {
        self.made.clear();
        let wheels = self.master.cycle(sp, leaving, now_ns, &mut self.made);
        self.frames.clear();
        for f in self.made.iter() {
            match self.gate.tx(f) {
                Ok(out) => {
                    self.frames.push(out);
                }
                Err(r) => {
                    self.tx_refused = self.tx_refused.saturating_add(1);
                    self.last_refusal = Some(r);
                }
            }
        }
        let live = self.bus_level();
        self.bus_held = if sp.enable {
            self.bus_held.max(live)
        } else {
            BusLevel::Active
        };
        let [left, right] = wheels;
        let (measured_v_mps, measured_omega_radps) = crate::kinematics::base_motion(
            left.measured_mps,
            right.measured_mps,
            self.cfg.half_track_m,
        );
        WheelState {
            header: qolo_msg::Header {
                origin_ns,
                ..qolo_msg::Header::default()
            },
            wheel: wheels,
            measured_v_mps,
            measured_omega_radps,
            bus_state: bus_state(self.bus_level()).as_u8(),
            watchdog_active: !sp.fresh,
            tx_errors: self.tx_errors,
            rx_rejected: self.rx_rejected,
            bus_errors: self.bus_errors,
            spoofed: self.spoofed,
            spoofing: self
                .last_spoof_ns
                .is_some_and(|t| now_ns.saturating_sub(t) < SPOOF_HOLD_NS),
            // counted by the command gate in front of the driver
            refused_commands: 0,
            // sealed by the publisher
            auth_tag: [0; qolo_msg::AUTH_TAG_LEN],
        }
    }
}

#[cfg(test)]
mod tests {
    //! The driver without drives: what it sends on its own, what it makes of foreign frames,
    //! and the JW profile (whose drives only echo). Against a simulated CiA 402 drive:
    //! `tests/with_sim_drive.rs`.
    use super::*;
    use qolo_config::CanProfile;
    use qolo_msg::{DriveMode, DriveState, Header};
    use qolo_wheelbus::cia402::{self, cw, Message};
    use qolo_wheelbus::yamaha_jw::{self, Side};

    const P: u64 = 2_500_000;

    fn cmd(now: u64, v: f64, mode: DriveMode) -> DriveCommand {
        DriveCommand {
            header: Header {
                stamp_ns: now,
                ..Header::default()
            },
            v_mps: v,
            omega_radps: 0.0,
            mode: mode as u8,
            brake_release: true,
            ..DriveCommand::default()
        }
    }

    fn rx(f: CanFrame) -> Received {
        Received::Frame(f)
    }

    #[test]
    fn the_first_cycle_resets_both_drives_then_syncs_and_beats() {
        let cfg = MotorConfig {
            heartbeat_ms: 20.0,
            ..MotorConfig::default()
        };
        let mut d = Driver::new(cfg);
        let (frames, _) = d.step(None, 1_000);
        let f: Vec<(u32, Vec<u8>)> = frames
            .iter()
            .map(|f| (f.id, f.payload().to_vec()))
            .collect();
        assert_eq!(
            f,
            [
                (0x000, vec![0x81, 1]),
                (0x000, vec![0x81, 2]),
                (0x080, vec![]),
                (0x77E, vec![0x05])
            ]
        );
        // nothing answers: SYNC every cycle, our heartbeat every heartbeat_ms (20 ms)
        let (frames, _) = d.step(None, 1_000 + P);
        assert_eq!(frames.iter().map(|f| f.id).collect::<Vec<_>>(), [0x080]);
        let (frames, _) = d.step(None, 1_000 + 20_000_000);
        assert_eq!(
            frames.iter().map(|f| f.id).collect::<Vec<_>>(),
            [0x080, 0x77E]
        );
        // and the reset is repeated after the boot timeout (1 s)
        let (frames, _) = d.step(None, 1_000 + 1_000_000_000);
        assert_eq!(frames.iter().filter(|f| f.id == 0).count(), 2);
    }

    #[test]
    fn frames_with_our_own_ids_are_spoofing_and_unknown_frames_are_rejected() {
        let mut d = Driver::new(MotorConfig::default());
        for f in [
            cia402::sync(),
            cia402::nmt(cia402::NMT_START, 1),
            cia402::rpdo1(1, cw::ENABLE_OPERATION, 1000),
            cia402::sdo_download(2, 0x6060, 0, 3, 1),
            cia402::heartbeat(0x7E, 5),
        ] {
            d.receive(&rx(f), 0);
        }
        for f in [
            cia402::tpdo1(9, 0x27, 0),
            cia402::rpdo1(9, 0, 0),
            CanFrame::new(0x123, &[1]).unwrap_or_default(),
            yamaha_jw::command(1, 1),
            // a drive's TPDO2 of the predefined connection set
            CanFrame::new(0x281, &[0x27, 0, 9]).unwrap_or_default(),
        ] {
            d.receive(&rx(f), 0);
        }
        let (_, ws) = d.step(None, 1);
        assert_eq!(ws.spoofed, 5);
        assert!(ws.spoofing);
        assert_eq!(ws.rx_rejected, 5);
        assert_eq!(ws.wheel[0].drive_state, DriveState::Unknown as u8);
        let (_, ws) = d.step(None, SPOOF_HOLD_NS + 1);
        assert!(!ws.spoofing, "reported for a second, then it is the count");
        assert_eq!(ws.spoofed, 5);
    }

    #[test]
    fn an_interface_that_refuses_to_send_is_bus_off_until_a_send_succeeds() {
        let mut d = Driver::new(MotorConfig::default());
        d.sent(&Err(BusError::Down("vcan0: Network is down".into())));
        let (_, ws) = d.step(None, 1);
        assert_eq!((ws.bus_state, ws.tx_errors), (3, 1));
        d.sent(&Err(BusError::WouldBlock));
        d.sent(&Ok(()));
        let (_, ws) = d.step(None, 2);
        assert_eq!((ws.bus_state, ws.tx_errors), (0, 2));
    }

    #[test]
    fn bus_levels_keep_their_codes_and_order_as_bus_states() {
        let levels = [
            BusLevel::Active,
            BusLevel::Warning,
            BusLevel::Passive,
            BusLevel::Off,
        ];
        for (l, s) in levels.into_iter().zip(BusState::ALL) {
            assert_eq!((bus_state(l), bus_state(l).as_u8()), (s, l as u8));
        }
        assert_eq!(
            bus_state(BusLevel::Off).name(),
            qolo_msg::json::BUS_STATE_NAMES[3]
        );
    }

    fn jw_cfg() -> MotorConfig {
        MotorConfig {
            profile: CanProfile::YamahaJw,
            ..MotorConfig::default()
        }
    }

    fn jw_command(frames: &[CanFrame]) -> Option<(i16, i16)> {
        match frames {
            [f] => match yamaha_jw::decode(f) {
                Some(yamaha_jw::Message::Command { left, right }) => Some((left, right)),
                _ => None,
            },
            _ => None,
        }
    }

    #[test]
    fn yamaha_jw_sends_one_command_frame_per_cycle_and_reads_feedback() {
        let cfg = jw_cfg();
        let mut d = Driver::new(cfg.clone());
        let mut t = 1_000_000_000;
        let mut last = (0, 0);
        for _ in 0..400 {
            let c = DriveCommand {
                omega_radps: 0.2,
                ..cmd(t, 0.5, DriveMode::Drive)
            };
            let (frames, _) = d.step(Some(&c), t);
            let Some((left, right)) = jw_command(frames) else {
                panic!("one command frame per cycle, got {frames:?}");
            };
            last = (left, right);
            d.receive(&rx(yamaha_jw::feedback(Side::Left, left, left)), t);
            d.receive(&rx(yamaha_jw::feedback(Side::Right, right, right)), t);
            t += P;
        }
        // 0.5 -/+ 0.2 * 0.274 m/s on 0.152 m wheels
        assert_eq!(
            last,
            (
                yamaha_jw::to_raw(0.4452, 0.152),
                yamaha_jw::to_raw(0.5548, 0.152)
            )
        );
        let (_, ws) = d.step(Some(&cmd(t, 0.5, DriveMode::Drive)), t);
        assert!((ws.wheel[1].measured_mps - 0.5548).abs() < 1e-3);
        assert_eq!(ws.wheel[0].drive_state, DriveState::Enabled as u8);
        assert!(!ws.wheel[0].fault && !ws.wheel[0].stale);
    }

    #[test]
    fn yamaha_jw_disabled_commands_zero_and_a_wrong_echo_is_a_fault() {
        let mut d = Driver::new(jw_cfg());
        let (frames, ws) = d.step(Some(&cmd(0, 0.8, DriveMode::Disabled)), 0);
        assert_eq!(jw_command(frames), Some((0, 0)));
        assert_eq!(ws.wheel[0].drive_state, DriveState::Unknown as u8);
        for i in 1..=3u64 {
            d.receive(&rx(yamaha_jw::feedback(Side::Right, 999, 0)), i * P);
            let (_, ws) = d.step(Some(&cmd(i * P, 0.0, DriveMode::Disabled)), i * P);
            assert_eq!(ws.wheel[1].fault, i >= 3, "after {i} wrong echoes");
        }
        d.receive(&rx(yamaha_jw::command(5, 5)), 4 * P);
        let (_, ws) = d.step(None, 4 * P);
        assert!(ws.spoofing);
    }

    #[test]
    fn yamaha_jw_leaving_ramps_to_zero_then_sends_nothing() {
        let mut d = Driver::new(jw_cfg());
        let mut t = 1_000_000_000;
        for _ in 0..400 {
            d.step(Some(&cmd(t, 0.5, DriveMode::Drive)), t);
            t += P;
        }
        let mut lefts = Vec::new();
        loop {
            let (frames, done) = d.shutdown_step(t);
            if let Some((left, _)) = jw_command(frames) {
                lefts.push(left);
            }
            if done {
                break;
            }
            t += P;
            assert!(lefts.len() < 1000);
        }
        assert!(
            lefts.len() > 120,
            "a ramp, not a jump: {} frames",
            lefts.len()
        );
        assert!(lefts.windows(2).all(|w| w[1] <= w[0]));
        assert_eq!(lefts.last(), Some(&0));
        let (frames, done) = d.shutdown_step(t + P);
        assert!(done && frames.is_empty());
    }

    proptest::proptest! {
        /// Whatever arrives on the bus, without a fresh drive command no nonzero speed is sent.
        #[test]
        fn no_frame_sequence_moves_a_wheel_without_a_command(
            frames in proptest::collection::vec(
                (0u32..0x800, 0u8..=8, proptest::array::uniform8(0u8..), proptest::bool::ANY),
                0..200,
            ),
            jw in proptest::bool::ANY,
        ) {
            let cfg = if jw { jw_cfg() } else { MotorConfig::default() };
            let mut d = Driver::new(cfg);
            let mut t = 0;
            for (id, len, data, ext) in frames {
                let id = if ext { 0x1FF1_2000 | (id & 0x3F) } else { id };
                d.receive(&rx(CanFrame { id, extended: ext, len, data }), t);
                let (out, _) = d.step(None, t);
                for f in out {
                    if let Some(Message::Rpdo1 { target, .. }) = cia402::decode(f) {
                        proptest::prop_assert_eq!(target, 0);
                    }
                    if let Some(yamaha_jw::Message::Command { left, right }) = yamaha_jw::decode(f) {
                        proptest::prop_assert_eq!((left, right), (0, 0));
                    }
                }
                t += P;
            }
        }
    }
}
