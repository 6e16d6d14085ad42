//! The motor driver against two simulated CiA 402 drives that start at factory defaults
//! (`sim/cia402-drive`: its own object dictionary, SDO server, PDOs and power state machine,
//! written apart from the master), frame by frame in stepped time. The drives' state is read
//! from their object dictionaries, the statusword decoded by the table golden-tested in
//! `shared/wheelbus`.

use qolo_cia402_drive::{Drive, WheelModel};
use qolo_config::MotorConfig;
use qolo_motor::{CanFrame, Driver, Received};
use qolo_msg::{DriveCommand, DriveMode, DriveState, Header, WheelState};
use qolo_wheelbus::cia402::{self, cw, object, Message, State402};

const P: u64 = 2_500_000;
const P_S: f64 = 0.0025;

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

/// A driver and two drives on one bus.
struct Bench {
    d: Driver,
    drives: [Drive; 2],
    /// A silent drive neither hears nor answers (unplugged).
    silent: [bool; 2],
    t: u64,
    /// What the driver sent last cycle.
    sent: Vec<CanFrame>,
    /// Everything the drives sent, with the time.
    heard: Vec<(u64, CanFrame)>,
}

impl Bench {
    fn new(cfg: MotorConfig) -> Bench {
        Bench {
            drives: [
                Drive::new(cfg.node_left, WheelModel::QOLO),
                Drive::new(cfg.node_right, WheelModel::QOLO),
            ],
            d: Driver::new(cfg),
            silent: [false; 2],
            t: 1_000_000_000,
            sent: Vec::new(),
            heard: Vec::new(),
        }
    }

    fn deliver(&mut self, frames: &[CanFrame]) {
        let mut answers = Vec::new();
        for f in frames {
            for (d, silent) in self.drives.iter_mut().zip(self.silent) {
                if !silent {
                    d.on_frame(f, self.t, &mut answers);
                }
            }
        }
        for (d, silent) in self.drives.iter_mut().zip(self.silent) {
            let mut out = Vec::new();
            d.step(P_S, self.t, false, &mut out);
            if !silent {
                answers.extend(out);
            }
        }
        for a in answers {
            self.heard.push((self.t, a));
            self.d.receive(&Received::Frame(a), self.t);
        }
        self.t += P;
    }

    fn cycle(&mut self, c: Option<DriveCommand>) -> WheelState {
        let (frames, ws) = self.d.step(c.as_ref(), self.t);
        self.sent = frames.to_vec();
        let sent = self.sent.clone();
        self.deliver(&sent);
        ws
    }

    fn drive(&mut self, v: f64, mode: DriveMode, cycles: usize) -> WheelState {
        let mut ws = WheelState::default();
        for _ in 0..cycles {
            ws = self.cycle(Some(cmd(self.t, v, mode)));
        }
        ws
    }

    /// One cycle of leaving; true once the driver is done.
    fn leave(&mut self) -> bool {
        let (frames, done) = self.d.shutdown_step(self.t);
        self.sent = frames.to_vec();
        let sent = self.sent.clone();
        self.deliver(&sent);
        done
    }

    fn od(&self, i: usize, index: u16, sub: u8) -> Option<u32> {
        self.drives.get(i).and_then(|d| d.read(index, sub))
    }

    fn state(&self, i: usize) -> State402 {
        State402::from_statusword(self.od(i, object::STATUSWORD, 0).unwrap_or(0) as u16)
    }

    fn states(&self) -> [State402; 2] {
        [self.state(0), self.state(1)]
    }

    fn targets(&self) -> Vec<i32> {
        self.sent
            .iter()
            .filter_map(|f| match cia402::decode(f) {
                Some(Message::Rpdo1 { target, .. }) => Some(target),
                _ => None,
            })
            .collect()
    }

    fn controlwords(&self) -> Vec<u16> {
        self.sent
            .iter()
            .filter_map(|f| match cia402::decode(f) {
                Some(Message::Rpdo1 { controlword, .. }) => Some(controlword),
                _ => None,
            })
            .collect()
    }

    /// SDO aborts the drives sent.
    fn aborts(&self) -> Vec<(u8, u16, u8, u32)> {
        self.heard
            .iter()
            .filter_map(|(_, f)| match cia402::decode(f) {
                Some(Message::SdoResponse {
                    node,
                    command: 0x80,
                    index,
                    sub,
                    data,
                }) => Some((node, index, sub, data)),
                _ => None,
            })
            .collect()
    }

    fn emcy_codes(&self) -> Vec<(u8, u16)> {
        self.heard
            .iter()
            .filter_map(|(_, f)| match cia402::decode(f) {
                Some(Message::Emcy { node, code, .. }) => Some((node, code)),
                _ => None,
            })
            .collect()
    }
}

#[test]
fn factory_default_drives_are_mapped_configured_and_enabled() {
    let cfg = MotorConfig::default();
    let mut b = Bench::new(cfg.clone());
    // at power-on TPDO1 carries the statusword only: the predefined connection set
    assert_eq!(b.od(0, object::TPDO_MAP, 0), Some(1));
    assert_eq!(b.od(0, object::TPDO_MAP, 1), Some(0x6041_0010));
    assert_eq!(b.od(0, object::RPDO_MAP, 0), Some(1));
    let ws = b.drive(0.5, DriveMode::Drive, 800);
    assert_eq!(b.states(), [State402::OperationEnabled; 2]);
    assert!(b.aborts().is_empty(), "aborts: {:x?}", b.aborts());
    for i in 0..2 {
        assert_eq!(b.od(i, object::RPDO_MAP, 0), Some(2));
        assert_eq!(b.od(i, object::RPDO_MAP, 1), Some(0x6040_0010));
        assert_eq!(b.od(i, object::RPDO_MAP, 2), Some(0x60FF_0020));
        assert_eq!(b.od(i, object::TPDO_MAP, 0), Some(2));
        assert_eq!(b.od(i, object::TPDO_MAP, 2), Some(0x606C_0020));
        assert_eq!(b.od(i, object::TPDO_COMM + 1, 1).map(|v| v >> 31), Some(1));
        assert_eq!(b.od(i, object::MODE_OF_OPERATION, 0), Some(9));
        assert_eq!(
            b.od(i, object::CONSUMER_HEARTBEAT, 1),
            Some((0x7E << 16) | 50)
        );
        assert_eq!(b.od(i, object::PRODUCER_HEARTBEAT, 0), Some(100));
        // 1.5 m/s^2 at the wheel is 1191 motor rpm/s; 1.5 m/s is 1191 rpm
        assert_eq!(b.od(i, object::QUICK_STOP_DECELERATION, 0), Some(1191));
        assert_eq!(b.od(i, object::MAX_MOTOR_SPEED, 0), Some(1191));
    }
    // the speed the drives report through the mapped TPDO1 is the speed commanded
    assert!((ws.wheel[0].commanded_mps - 0.5).abs() < 1e-9);
    assert!((ws.wheel[0].measured_mps - 0.5).abs() < 0.01, "{ws:?}");
    assert!((b.drives[1].speed_mps() - 0.5).abs() < 0.01);
    assert_eq!(ws.wheel[0].drive_state, DriveState::Enabled as u8);
    assert!(!ws.wheel[0].fault && !ws.wheel[1].fault);
    assert!(!ws.watchdog_active);
    assert_eq!(ws.rx_rejected, 0, "every frame of the drives understood");
}

#[test]
fn profile_velocity_mode_is_configured_when_chosen() {
    let cfg = MotorConfig {
        velocity_mode: qolo_config::VelocityMode::ProfileVelocity,
        ..MotorConfig::default()
    };
    let mut b = Bench::new(cfg);
    b.drive(0.0, DriveMode::Drive, 400);
    assert_eq!(b.od(1, object::MODE_OF_OPERATION, 0), Some(3));
    assert_eq!(b.od(1, object::MODE_DISPLAY, 0), Some(3));
    assert_eq!(b.state(1), State402::OperationEnabled);
}

#[test]
fn a_silent_drive_during_configuration_is_a_drive_fault() {
    let mut b = Bench::new(MotorConfig::default());
    // boots, then never answers an SDO
    b.cycle(None);
    b.silent[1] = true;
    let ws = b.drive(0.0, DriveMode::Drive, 100);
    assert!(ws.wheel[1].fault);
    assert_eq!(ws.wheel[1].drive_state, DriveState::Unknown as u8);
    assert_eq!(b.state(0), State402::OperationEnabled);
}

#[test]
fn a_stale_command_ramps_to_zero_then_disables() {
    let mut b = Bench::new(MotorConfig::default());
    b.drive(0.5, DriveMode::Drive, 800);
    let c = cmd(b.t - P, 0.5, DriveMode::Drive);
    let mut speeds = Vec::new();
    let start = b.t;
    while b.t < start + 1_000_000_000 {
        let t = b.t;
        let ws = b.cycle(Some(c));
        speeds.push((t - start, ws.wheel[0].commanded_mps));
    }
    // within the watchdog limit (10 ms since the last command) nothing changes
    assert!(speeds
        .iter()
        .filter(|(dt, _)| *dt + 2 * P < 10_000_000)
        .all(|s| s.1 == 0.5));
    // then it ramps at watchdog_decel: 0.5 m/s at 1 m/s^2 is 0.5 s
    let zero_at = speeds
        .iter()
        .find(|s| s.1 == 0.0)
        .map(|s| s.0)
        .unwrap_or(u64::MAX);
    assert!((490_000_000..530_000_000).contains(&zero_at), "{zero_at}");
    assert!(speeds.windows(2).all(|w| w[1].1 <= w[0].1));
    // and the drives end disabled, the wheels at rest
    assert_eq!(b.states(), [State402::ReadyToSwitchOn; 2]);
    assert!(b.drives[0].speed_mps().abs() < 0.01);
}

#[test]
fn disabled_mode_commands_zero_target() {
    let mut b = Bench::new(MotorConfig::default());
    for _ in 0..400 {
        b.drive(0.7, DriveMode::Disabled, 1);
        assert!(b.targets().iter().all(|&t| t == 0));
    }
    assert_eq!(b.states(), [State402::ReadyToSwitchOn; 2]);
    assert_eq!(b.drives[0].speed_mps(), 0.0);
}

#[test]
fn quick_stop_uses_the_drives_own_ramp_and_leaves_it_by_disable_voltage() {
    let mut b = Bench::new(MotorConfig::default());
    b.drive(0.6, DriveMode::Drive, 800);
    let ws = b.drive(0.6, DriveMode::QuickStop, 1);
    assert_eq!(b.controlwords(), [cw::QUICK_STOP; 2]);
    assert_eq!(b.targets(), [0, 0]);
    b.drive(0.6, DriveMode::QuickStop, 1);
    assert_eq!(b.states(), [State402::QuickStopActive; 2]);
    assert!(ws.wheel[0].commanded_mps < 0.6);
    // our own view follows the quick stop ramp: 0.6 m/s at 1.5 m/s^2 is 0.4 s
    let mut n = 2;
    while b.drive(0.6, DriveMode::QuickStop, 1).wheel[0].commanded_mps > 0.0 {
        n += 1;
        assert!(n < 1000);
    }
    let t_s = n as f64 * P_S;
    assert!((t_s - 0.4).abs() < 0.01, "{t_s}");
    // and so does the drive, on the 0x6085 the master wrote
    b.drive(0.0, DriveMode::QuickStop, 20);
    assert!(b.drives[0].speed_mps().abs() < 0.01);
    assert_eq!(b.states(), [State402::QuickStopActive; 2]);
    // motion off: out of QUICK STOP ACTIVE only by disable voltage (transition 12), at once,
    // then shutdown (transition 2) to READY TO SWITCH ON
    let mut seen = Vec::new();
    for _ in 0..5 {
        let before = b.state(0);
        b.drive(0.0, DriveMode::Disabled, 1);
        let sent = b.controlwords().first().copied();
        if before == State402::QuickStopActive {
            assert_eq!(
                sent,
                Some(cw::DISABLE_VOLTAGE),
                "no other way out of quick stop"
            );
        }
        seen.push(b.state(0));
    }
    assert_eq!(seen.first(), Some(&State402::SwitchOnDisabled), "{seen:?}");
    assert_eq!(seen.last(), Some(&State402::ReadyToSwitchOn), "{seen:?}");
    // motion allowed again: the whole way round to enabled
    b.drive(0.0, DriveMode::Drive, 20);
    assert_eq!(b.states(), [State402::OperationEnabled; 2]);
}

#[test]
fn a_faulted_drive_is_reset_only_on_a_rising_edge_while_motion_is_not_requested() {
    let mut b = Bench::new(MotorConfig::default());
    b.drive(0.0, DriveMode::Drive, 400);
    b.drives[0].inject_fault();
    b.drives[1].inject_fault();
    let ws = b.drive(0.5, DriveMode::Drive, 20);
    assert!(ws.wheel[0].fault);
    assert_eq!(ws.wheel[0].emcy_code, 0x1000, "the drive's EMCY, per wheel");
    assert_eq!(b.states(), [State402::Fault; 2]);
    assert!(b.controlwords().iter().all(|&c| c & cw::FAULT_RESET == 0));
    // motion off: no reset while the wheels still roll down the ramp
    let mut n = 0;
    loop {
        let ws = b.drive(0.0, DriveMode::Disabled, 1);
        if b.controlwords().contains(&cw::FAULT_RESET) {
            assert_eq!(ws.wheel[0].commanded_mps, 0.0, "reset only at standstill");
            break;
        }
        n += 1;
        assert!(n < 400, "no fault reset");
    }
    assert_eq!(b.controlwords(), [cw::FAULT_RESET; 2], "the rising edge");
    let ws = b.drive(0.0, DriveMode::Disabled, 10);
    assert_eq!(b.states(), [State402::ReadyToSwitchOn; 2]);
    assert!(!ws.wheel[0].fault);
    assert_eq!(ws.wheel[0].emcy_code, 0, "EMCY 0000: error reset");
}

#[test]
fn a_drive_rebooting_mid_drive_is_reported_as_a_fault_until_motion_is_off() {
    let mut b = Bench::new(MotorConfig::default());
    b.drive(0.5, DriveMode::Drive, 800);
    b.drives[0].reboot();
    // its boot-up message reaches the driver after this cycle's step
    b.drive(0.5, DriveMode::Drive, 1);
    for _ in 0..40 {
        let ws = b.drive(0.5, DriveMode::Drive, 1);
        assert!(
            ws.wheel[0].fault,
            "still reported while motion is requested"
        );
        assert!(!ws.wheel[1].fault);
    }
    // it was configured again
    b.drive(0.5, DriveMode::Drive, 400);
    assert_eq!(b.od(0, object::MODE_OF_OPERATION, 0), Some(9));
    assert_eq!(b.od(0, object::TPDO_MAP, 0), Some(2));
    // motion off: the ramp to zero runs out (0.5 m/s at 1.5 m/s^2: 134 cycles)
    let ws = b.drive(0.0, DriveMode::Disabled, 1);
    assert!(ws.wheel[0].fault, "still reported while the wheels roll");
    let ws = b.drive(0.0, DriveMode::Disabled, 200);
    assert!(!ws.wheel[0].fault, "cleared once motion is off");
}

#[test]
fn a_drive_whose_heartbeat_stops_is_lost_and_started_over() {
    let cfg = MotorConfig::default();
    let mut b = Bench::new(cfg.clone());
    b.drive(0.3, DriveMode::Drive, 800);
    b.silent[1] = true;
    let lost_after = (cfg.drive_heartbeat_timeout_ms * 1e6) as u64 / P + 2;
    let ws = b.drive(0.3, DriveMode::Drive, lost_after as usize);
    assert!(ws.wheel[1].fault);
    assert!(ws.wheel[1].stale);
    // and it is reset again: an NMT reset to node 2 within the boot timeout
    let mut reset_seen = false;
    for _ in 0..(1_000_000_000 / P + 1) {
        b.drive(0.0, DriveMode::Disabled, 1);
        reset_seen |= b.sent.iter().any(|f| f.id == 0 && f.payload() == [0x81, 2]);
    }
    assert!(reset_seen);
    // plugged in again, it comes back
    b.silent[1] = false;
    b.drive(0.0, DriveMode::Drive, 1200);
    assert_eq!(b.state(1), State402::OperationEnabled);
}

#[test]
fn error_frames_stop_the_wheels_and_a_recovery_never_resumes_motion_by_itself() {
    use qolo_wheelbus::errframe::{class, controller};
    let mut b = Bench::new(MotorConfig::default());
    b.drive(0.5, DriveMode::Drive, 800);
    let err = |class: u32, ctrl: u8| Received::Error {
        class,
        data: [0, ctrl, 0, 0, 0, 0, 0, 0],
    };
    b.d.receive(&err(class::CONTROLLER, controller::TX_WARNING), b.t);
    assert_eq!(b.drive(0.5, DriveMode::Drive, 1).bus_state, 1);
    b.d.receive(&err(class::CONTROLLER, controller::TX_PASSIVE), b.t);
    assert_eq!(b.drive(0.5, DriveMode::Drive, 1).bus_state, 2);
    b.d.receive(&err(class::BUS_OFF, 0), b.t);
    let ws = b.drive(0.5, DriveMode::Drive, 1);
    assert_eq!((ws.bus_state, ws.bus_errors), (3, 3));
    // the controller restarts by itself: still reported while motion is requested, and the
    // wheels are stopped on the quick stop ramp meanwhile
    b.d.receive(&err(class::RESTARTED, 0), b.t);
    let ws = b.drive(0.5, DriveMode::Drive, 200);
    assert_eq!(ws.bus_state, 3);
    assert_eq!(ws.wheel[0].commanded_mps, 0.0);
    assert!(
        b.targets().iter().all(|&t| t == 0),
        "no resumption by itself"
    );
    assert!(b.drives[0].speed_mps().abs() < 0.01);
    // motion off and the wheels at rest: the live state shows again
    b.drive(0.0, DriveMode::Disabled, 200);
    assert_eq!(b.drive(0.0, DriveMode::Disabled, 1).bus_state, 0);
}

#[test]
fn nan_command_is_treated_as_zero() {
    let mut b = Bench::new(MotorConfig::default());
    for _ in 0..800 {
        let ws = b.drive(f64::NAN, DriveMode::Drive, 1);
        assert_eq!(ws.wheel[0].commanded_mps, 0.0);
        assert!(b.targets().iter().all(|&t| t == 0));
    }
    assert_eq!(b.states(), [State402::OperationEnabled; 2]);
    assert_eq!(b.drives[0].speed_mps(), 0.0);
}

#[test]
fn leaving_ramps_the_wheels_to_zero_in_real_time_disables_and_releases_the_drives() {
    let mut b = Bench::new(MotorConfig::default());
    b.drive(0.5, DriveMode::Drive, 800);
    let mut targets = Vec::new();
    let mut cycles = 0;
    while !b.leave() {
        targets.extend(b.targets().first().copied());
        cycles += 1;
        assert!(cycles < 1000, "never done");
    }
    // 0.5 m/s at the quick stop's 1.5 m/s^2: 0.33 s of frames, each a little slower
    assert!(targets.len() >= 130, "{} frames", targets.len());
    assert!(targets.windows(2).all(|w| w[1] <= w[0]), "{targets:?}");
    assert_eq!(targets.last(), Some(&0));
    assert!(b.drives[0].speed_mps().abs() < 0.01);
    for (i, s) in b.states().into_iter().enumerate() {
        assert!(
            matches!(s, State402::ReadyToSwitchOn | State402::SwitchOnDisabled),
            "drive {i} left {s:?}"
        );
    }
    // their consumer heartbeat is off: our silence from now on is no fault
    assert_eq!(b.od(0, object::CONSUMER_HEARTBEAT, 1), Some(0));
    assert_eq!(b.od(1, object::CONSUMER_HEARTBEAT, 1), Some(0));
    // nothing more is sent; the drives stay as they are, without an EMCY
    let (frames, done) = b.d.shutdown_step(b.t);
    assert!(done && frames.is_empty(), "{frames:?}");
    for _ in 0..400 {
        b.deliver(&[]);
    }
    assert!(b.emcy_codes().is_empty(), "{:x?}", b.emcy_codes());
    assert_ne!(b.state(0), State402::Fault);
}

/// Drives that follow their target at once read "at rest" while the ramp's last small steps
/// are still on the bus (what the vcan conformance run caught once: target 1, then disabled):
/// the last frame sent with the drive enabled carries target 0.
#[test]
fn leaving_sends_a_zero_target_while_enabled_even_when_the_wheels_already_read_at_rest() {
    let mut b = Bench::new(MotorConfig::default());
    for d in b.drives.iter_mut() {
        d.set_tau_s(1e-6);
    }
    b.drive(0.5, DriveMode::Drive, 800);
    let mut enabled_targets = Vec::new();
    let mut cycles = 0;
    while !b.leave() {
        for (cw, t) in b.controlwords().into_iter().zip(b.targets()) {
            if cw & 0x000F == 0x000F {
                enabled_targets.push(t);
            }
        }
        cycles += 1;
        assert!(cycles < 1000, "never done");
    }
    assert!(enabled_targets.len() > 100, "{enabled_targets:?}");
    assert_eq!(enabled_targets.last(), Some(&0), "{enabled_targets:?}");
    for (i, s) in b.states().into_iter().enumerate() {
        assert!(
            matches!(s, State402::ReadyToSwitchOn | State402::SwitchOnDisabled),
            "drive {i} left {s:?}"
        );
    }
}

#[test]
fn a_refused_configuration_is_named_and_the_drive_is_neither_enabled_nor_reset_in_a_loop() {
    let mut b = Bench::new(MotorConfig::default());
    b.drives[1].refuse_download(object::QUICK_STOP_DECELERATION, 0);
    let mut resets = 0;
    let mut reports = Vec::new();
    for _ in 0..2000 {
        let ws = b.drive(0.5, DriveMode::Drive, 1);
        resets += b
            .sent
            .iter()
            .filter(|f| f.id == 0 && f.payload() == [0x81, 2])
            .count();
        reports.extend(std::iter::from_fn(|| b.d.take_report()));
        assert!(
            ws.wheel[1].fault || b.t < 1_100_000_000,
            "a drive that cannot stop by itself is no drive"
        );
    }
    // 5 s: the one reset at start, none after the refusal
    assert_eq!(resets, 1);
    assert_ne!(b.state(1), State402::OperationEnabled);
    assert_eq!(b.drives[1].speed_mps(), 0.0);
    assert_eq!(
        b.state(0),
        State402::OperationEnabled,
        "the other drive is not held back"
    );
    assert_eq!(reports.len(), 1, "said once: {reports:?}");
    let r = &reports[0];
    assert!(
        r.contains("drive 2") && r.contains("0x6085:00") && r.contains("0x06090030"),
        "{r}"
    );
    // after a reboot (its configuration fixed) it gets another try, and the fault clears
    b.drives[1] = Drive::new(2, WheelModel::QOLO);
    let ws = b.drive(0.0, DriveMode::Drive, 800);
    assert_eq!(b.state(1), State402::OperationEnabled);
    assert!(!ws.wheel[1].fault);
}

#[test]
fn a_quick_stop_is_held_until_the_wheels_are_at_rest_whatever_comes_next() {
    let mut b = Bench::new(MotorConfig::default());
    b.drive(1.2, DriveMode::Drive, 1200);
    b.drive(0.0, DriveMode::QuickStop, 3);
    assert_eq!(b.states(), [State402::QuickStopActive; 2]);
    // motion off at once, the wheels still at speed: no disable voltage (power off, coasting)
    // before they are at rest
    let mut cycles = 0;
    while b.state(0) == State402::QuickStopActive {
        let rolling = b.drives[0].speed_mps().abs() > 0.02;
        b.drive(0.0, DriveMode::Disabled, 1);
        if rolling {
            assert_eq!(
                b.controlwords(),
                [cw::QUICK_STOP; 2],
                "at {:.3} m/s",
                b.drives[0].speed_mps()
            );
        }
        cycles += 1;
        assert!(cycles < 1000, "never left quick stop");
    }
    // 1.2 m/s at 1.5 m/s^2 is 0.8 s
    assert!(cycles > 250, "{cycles} cycles");
    assert!(b.drives[0].speed_mps().abs() <= 0.011);
    // RPDO2 of the factory set (controlword and mode) is off: no second way in
    assert_eq!(b.od(0, object::RPDO_COMM + 1, 1).map(|v| v >> 31), Some(1));
}
