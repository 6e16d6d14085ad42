//! Simulated wheel drives, one per profile, behind one interface ([`WheelDrive`]).
//! - CiA 402: [`qolo_cia402_drive::Drive`], a drive with factory defaults written from CiA
//!   301 and CiA 402 apart from the master (its own object dictionary, SDO server, NMT, PDOs
//!   from its mapping objects, power state machine, heartbeat consumer, EMCY, gearbox and
//!   wheel: [`WheelModel::QOLO`]). Qolo's drives come commissioned with two stored
//!   parameters, kept over every boot and reset: the RPDO1 event timer (0x1400:5, deadline
//!   monitoring) from `sim.drive_timeout_ms`, and the quick stop deceleration (0x6085) from
//!   `sim.drive_quick_stop_mps2` until the master writes its own. `sim.drive_tau_s` and
//!   `sim.brake_decel_mps2` are the plant's side of the drive.
//! - [`JwDrive`] (the original Qolo wheel bus): follows the command frame, answers each with
//!   its feedback, and stops when the master falls silent for `sim.drive_timeout_ms`.
//!
//! Both have a first-order speed response and brakes, and carry the load the plant hands
//! them ([`WheelDrive::set_load`]: half the total mass on each wheel, the motors' torque
//! limit, the slope; [`qolo_cia402_drive::load`] has the model and what it leaves out).
//! Without a load (the default) the wheels are massless and follow their drives exactly.

use qolo_cia402_drive::load::{self, Load};
use qolo_cia402_drive::{Drive, PowerState, WheelModel};
use qolo_config::{CanProfile, MotorConfig, SimConfig};
use qolo_wheelbus::cia402::object;
use qolo_wheelbus::yamaha_jw::{self, Side};
use qolo_wheelbus::CanFrame;

pub use qolo_cia402_drive::{EMCY_GENERIC, EMCY_HEARTBEAT};

/// A rebooting JW drive is silent this long [ns].
const JW_BOOT_NS: u64 = 200_000_000;

/// Deceleration of a drive's own stop at `own_mps2`: engaged brakes stop at least as hard.
fn stop_decel(own_mps2: f64, brake_engaged: bool, sim: &SimConfig) -> f64 {
    if brake_engaged {
        sim.brake_decel_mps2.max(own_mps2)
    } else {
        own_mps2
    }
}

fn approach_zero(x: f64, step: f64) -> f64 {
    if x > 0.0 {
        (x - step).max(0.0)
    } else {
        (x + step).min(0.0)
    }
}

/// The RPDO deadline a drive is commissioned with for `timeout_ms` [ms] (0: none).
pub fn rpdo_deadline_ms(timeout_ms: f64) -> u16 {
    if timeout_ms.is_finite() && timeout_ms > 0.0 {
        timeout_ms.round().clamp(1.0, f64::from(u16::MAX)) as u16
    } else {
        0
    }
}

/// Qolo's commissioning of a CiA 402 drive, and the plant's parameters of it, from `sim`.
/// Idempotent: the plant applies it every step, and it survives the drive's reboots.
pub fn commission(d: &mut Drive, sim: &SimConfig) {
    d.set_tau_s(sim.drive_tau_s);
    d.set_brake_decel_mps2(sim.brake_decel_mps2);
    // A drive that faults or loses its master stops as hard as it can (0x605E 3: on its
    // current limit), not on the master's gentler quick stop ramp: without a load at the
    // plant's `drive_quick_stop_mps2`; with one (`WheelDrive::set_load`) at what the torque
    // limit gives the mass, against the slope.
    d.set_params(qolo_cia402_drive::Params {
        current_limit_decel_mps2: sim.drive_quick_stop_mps2,
        ..*d.params()
    });
    let _ = d.commission(qolo_cia402_drive::od::index::FAULT_REACTION_OPTION, 0, 3);
    d.commission_rpdo_deadline_ms(rpdo_deadline_ms(sim.drive_timeout_ms));
    let units = d.model().mps_to_units(sim.drive_quick_stop_mps2).round();
    if units >= 1.0 && units <= f64::from(u32::MAX) {
        let _ = d.commission(object::QUICK_STOP_DECELERATION, 0, units as u32);
    }
}

/// One simulated drive of the original Qolo wheel bus.
#[derive(Debug, Clone)]
pub struct JwDrive {
    side: Side,
    target_raw: i16,
    last_command_raw: i16,
    last_master_ns: Option<u64>,
    /// Ground speed of the wheel [m/s].
    pub speed_mps: f64,
    /// Stopped because the master fell silent; motion resumes only after a zero command.
    pub timed_out: bool,
    /// Faulted: stopped and silent until rebooted.
    pub faulted: bool,
    /// Rebooting until then: silent.
    boot_until_ns: Option<u64>,
    reboot_requested: bool,
    load: Load,
    torque_limited: bool,
}

impl JwDrive {
    /// A powered drive on `side`.
    pub fn new(side: Side) -> JwDrive {
        JwDrive {
            side,
            target_raw: 0,
            last_command_raw: 0,
            last_master_ns: None,
            speed_mps: 0.0,
            timed_out: false,
            faulted: false,
            boot_until_ns: None,
            reboot_requested: false,
            load: Load::NONE,
            torque_limited: false,
        }
    }

    /// The wheel's load from the next step on (default [`Load::NONE`]: a massless wheel).
    pub fn set_load(&mut self, load: Load) {
        self.load = load;
    }

    /// The wheel's load.
    pub fn load(&self) -> &Load {
        &self.load
    }

    /// The motor was at its torque limit in the last step.
    pub fn torque_limited(&self) -> bool {
        self.torque_limited
    }

    fn silent(&self, now_ns: u64) -> bool {
        self.faulted || self.boot_until_ns.is_some_and(|t| now_ns < t)
    }

    /// Handles one frame from the master: a command is followed and answered at once.
    pub fn on_frame(
        &mut self,
        f: &CanFrame,
        now_ns: u64,
        motor: &MotorConfig,
        out: &mut Vec<CanFrame>,
    ) {
        if self.silent(now_ns) {
            return;
        }
        if let Some(yamaha_jw::Message::Command { left, right }) = yamaha_jw::decode(f) {
            let raw = match self.side {
                Side::Left => left,
                Side::Right => right,
            };
            self.last_master_ns = Some(now_ns);
            self.last_command_raw = raw;
            if self.timed_out && raw == 0 {
                self.timed_out = false;
            }
            self.target_raw = if self.timed_out { 0 } else { raw };
            out.push(yamaha_jw::feedback(
                self.side,
                raw,
                yamaha_jw::to_raw(self.speed_mps, motor.wheel_radius_m),
            ));
        }
    }

    /// Advances by `dt_s` at `now_ns`: the drive's own stop at `sim.drive_quick_stop_mps2`
    /// (faulted, timed out, rebooting; an engaged brake stops at least as hard), the brake
    /// alone, or the first-order response to the command; with a load, the motor's torque
    /// limits what it gets (wheel radius: `motor.wheel_radius_m`) and the brake holds
    /// against the slope.
    pub fn step(
        &mut self,
        dt_s: f64,
        now_ns: u64,
        brake_engaged: bool,
        sim: &SimConfig,
        motor: &MotorConfig,
    ) {
        if std::mem::take(&mut self.reboot_requested) {
            self.boot_until_ns = Some(now_ns + JW_BOOT_NS);
            self.target_raw = 0;
            self.faulted = false;
            // a rebooted drive waits for a zero command like after a timeout
            self.timed_out = true;
            self.last_master_ns = None;
        }
        if self
            .last_master_ns
            .is_some_and(|t| now_ns.saturating_sub(t) as f64 > sim.drive_timeout_ms * 1e6)
            && !self.timed_out
        {
            self.timed_out = true;
            self.target_raw = 0;
        }
        let v = self.speed_mps;
        let r = motor.wheel_radius_m;
        let (v1, limited) = if self.faulted || self.timed_out || self.silent(now_ns) {
            if self.load.carries() {
                let own = approach_zero(v, sim.drive_quick_stop_mps2.max(0.0) * dt_s);
                let (own, limited) = self.load.powered(v, own, dt_s, r);
                if brake_engaged {
                    let held = self.load.unpowered(v, sim.brake_decel_mps2, dt_s);
                    (load::braked(own, held), limited)
                } else {
                    (own, limited)
                }
            } else {
                let a = stop_decel(sim.drive_quick_stop_mps2, brake_engaged, sim);
                (approach_zero(v, a * dt_s), false)
            }
        } else if brake_engaged {
            (self.load.unpowered(v, sim.brake_decel_mps2, dt_s), false)
        } else {
            let target = yamaha_jw::from_raw(self.target_raw, r);
            let k = (dt_s / sim.drive_tau_s).min(1.0);
            self.load.powered(v, v + k * (target - v), dt_s, r)
        };
        self.torque_limited = limited;
        self.speed_mps = if v1.is_finite() { v1 } else { 0.0 };
    }
}

/// A simulated wheel drive of either profile.
#[derive(Debug, Clone)]
pub enum WheelDrive {
    /// CiA 402 (boxed: a drive with its object dictionary is much larger than a JW drive).
    Cia402(Box<Drive>),
    /// The original Qolo wheel bus.
    YamahaJw(JwDrive),
}

impl WheelDrive {
    /// The drive of wheel `index` (0 left, 1 right) in the configured profile.
    pub fn new(motor: &MotorConfig, index: usize) -> WheelDrive {
        match motor.profile {
            CanProfile::Cia402 => WheelDrive::Cia402(Box::new(
                Drive::new(
                    if index == 0 {
                        motor.node_left
                    } else {
                        motor.node_right
                    },
                    WheelModel::QOLO,
                )
                .with_master_node(motor.master_node),
            )),
            CanProfile::YamahaJw => WheelDrive::YamahaJw(JwDrive::new(if index == 0 {
                Side::Left
            } else {
                Side::Right
            })),
        }
    }

    /// Ground speed of the wheel [m/s].
    pub fn speed_mps(&self) -> f64 {
        match self {
            WheelDrive::Cia402(d) => d.speed_mps(),
            WheelDrive::YamahaJw(d) => d.speed_mps,
        }
    }

    /// The load from the next step on: `total_mass_kg` of device and user on the base, each
    /// wheel carrying half of it ([`Load::half_of`]), each motor giving at most
    /// `torque_max_nm` at its wheel, on `slope_rad` along the wheels' forward direction
    /// (uphill ahead positive). Cheap: the plant may call it every step. A mass that is not
    /// positive and finite is no load (massless wheels, as by default).
    pub fn set_load(&mut self, total_mass_kg: f64, torque_max_nm: f64, slope_rad: f64) {
        let l = Load::half_of(total_mass_kg, torque_max_nm, slope_rad);
        match self {
            WheelDrive::Cia402(d) => d.set_load(l),
            WheelDrive::YamahaJw(d) => d.set_load(l),
        }
    }

    /// The wheel's load.
    pub fn load(&self) -> Load {
        match self {
            WheelDrive::Cia402(d) => *d.load(),
            WheelDrive::YamahaJw(d) => *d.load(),
        }
    }

    /// The wheel's motor was at its torque limit in the last step (a heavy user uphill).
    pub fn torque_limited(&self) -> bool {
        match self {
            WheelDrive::Cia402(d) => d.torque_limited(),
            WheelDrive::YamahaJw(d) => d.torque_limited(),
        }
    }

    /// Sets the wheel's ground speed (a stalled wheel) [m/s].
    pub fn set_speed_mps(&mut self, v: f64) {
        match self {
            WheelDrive::Cia402(d) => d.set_speed_mps(v),
            WheelDrive::YamahaJw(d) => d.speed_mps = v,
        }
    }

    /// An internal drive fault.
    pub fn inject_fault(&mut self) {
        match self {
            WheelDrive::Cia402(d) => d.inject_fault(),
            WheelDrive::YamahaJw(d) => d.faulted = true,
        }
    }

    /// A reboot (power glitch): configuration lost, the wheel keeps rolling.
    pub fn reboot(&mut self) {
        match self {
            WheelDrive::Cia402(d) => d.reboot(),
            WheelDrive::YamahaJw(d) => d.reboot_requested = true,
        }
    }

    /// Since the master's last heartbeat [ms], where the master configured a consumer time.
    pub fn heartbeat_age_ms(&self, now_ns: u64) -> Option<f64> {
        match self {
            WheelDrive::Cia402(d) => d
                .last_master_heartbeat_ns()
                .map(|t| now_ns.saturating_sub(t) as f64 * 1e-6),
            WheelDrive::YamahaJw(_) => None,
        }
    }

    /// The drive stopped by itself because the master fell silent.
    pub fn timed_out(&self) -> bool {
        match self {
            WheelDrive::Cia402(d) => d.timed_out(),
            WheelDrive::YamahaJw(d) => d.timed_out,
        }
    }

    /// The drive follows a nonzero speed now (enabled and commanded).
    pub fn engaged(&self) -> bool {
        match self {
            WheelDrive::Cia402(d) => d.state() == PowerState::OperationEnabled,
            WheelDrive::YamahaJw(d) => !d.timed_out && !d.faulted,
        }
    }

    /// Handles one frame from the master (`motor`: the JW drive's wheel radius).
    pub fn on_frame(
        &mut self,
        f: &CanFrame,
        now_ns: u64,
        motor: &MotorConfig,
        out: &mut Vec<CanFrame>,
    ) {
        match self {
            WheelDrive::Cia402(d) => d.on_frame(f, now_ns, out),
            WheelDrive::YamahaJw(d) => d.on_frame(f, now_ns, motor, out),
        }
    }

    /// Advances by `dt_s` at `now_ns`.
    pub fn step(
        &mut self,
        dt_s: f64,
        now_ns: u64,
        brake_engaged: bool,
        sim: &SimConfig,
        motor: &MotorConfig,
        out: &mut Vec<CanFrame>,
    ) {
        match self {
            WheelDrive::Cia402(d) => {
                commission(d, sim);
                d.step(dt_s, now_ns, brake_engaged, out)
            }
            WheelDrive::YamahaJw(d) => d.step(dt_s, now_ns, brake_engaged, sim, motor),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use qolo_wheelbus::yamaha_jw;

    fn booted(d: &mut WheelDrive, s: &SimConfig, m: &MotorConfig) -> Vec<CanFrame> {
        let mut out = Vec::new();
        d.step(0.0025, 1_000_000_000, false, s, m, &mut out);
        out
    }

    #[test]
    fn the_plants_cia402_drives_are_qolo_drives_commissioned_from_the_sim_config() {
        let m = MotorConfig::default();
        let s = SimConfig {
            drive_timeout_ms: 75.0,
            ..SimConfig::default()
        };
        let mut d = WheelDrive::new(&m, 1);
        assert_eq!(
            booted(&mut d, &s, &m),
            [CanFrame::new(0x702, &[0]).unwrap()]
        );
        let WheelDrive::Cia402(drive) = &mut d else {
            panic!("cia402 is the default profile")
        };
        assert_eq!(drive.model(), WheelModel::QOLO);
        assert_eq!(drive.read(0x1400, 5), Some(75));
        // 3 m/s^2 at the ground in motor rpm per s
        assert_eq!(drive.read(0x6085, 0), Some(2382));
        // the rest is factory: predefined connection set, no heartbeat, mode 0
        assert_eq!(drive.read(0x1600, 1), Some(0x6040_0010));
        assert_eq!(drive.read(0x1017, 0), Some(0));
        assert_eq!(drive.read(0x6060, 0), Some(0));
        // the commissioning survives a reboot
        d.reboot();
        let mut out = Vec::new();
        d.step(0.0025, 1_002_500_000, false, &s, &m, &mut out);
        let WheelDrive::Cia402(drive) = &d else {
            unreachable!()
        };
        assert_eq!(drive.read(0x1400, 5), Some(75));
        assert_eq!(rpdo_deadline_ms(0.0), 0);
        assert_eq!(rpdo_deadline_ms(f64::NAN), 0);
        assert_eq!(rpdo_deadline_ms(0.4), 1);
        assert_eq!(rpdo_deadline_ms(1e9), u16::MAX);
    }

    #[test]
    fn a_cia402_drive_stops_by_itself_when_the_master_falls_silent() {
        // the master's configuration as CiA 301 lays it out, then enable and drive at 1 m/s
        let m = MotorConfig::default();
        let s = SimConfig::default();
        let mut d = WheelDrive::new(&m, 0);
        booted(&mut d, &s, &m);
        let mut t = 1_000_000_000u64;
        let mut out = Vec::new();
        for (i, sub, v, c) in [
            (0x6060u16, 0u8, 9u32, 0x2Fu8),
            (0x60FF, 0, 794, 0x23),
            (0x1400, 1, 0x8000_0201, 0x23),
            (0x1600, 0, 0, 0x2F),
            (0x1600, 1, 0x6040_0010, 0x23),
            (0x1600, 2, 0x60FF_0020, 0x23),
            (0x1600, 0, 2, 0x2F),
            (0x1400, 1, 0x201, 0x23),
        ] {
            let i = i.to_le_bytes();
            let v = v.to_le_bytes();
            let req = [c, i[0], i[1], sub, v[0], v[1], v[2], v[3]];
            d.on_frame(&CanFrame::new(0x601, &req).unwrap(), t, &m, &mut out);
        }
        assert!(
            out.iter().all(|f| f.id == 0x581 && f.data[0] == 0x60),
            "{out:02X?}"
        );
        d.on_frame(
            &CanFrame::new(0x000, &[0x01, 0x01]).unwrap(),
            t,
            &m,
            &mut out,
        );
        let rpdo = |cw: u8| CanFrame::new(0x201, &[cw, 0, 0x1A, 0x03, 0, 0]).unwrap();
        for c in [0x06, 0x07, 0x0F] {
            d.on_frame(&rpdo(c), t, &m, &mut out);
        }
        assert!(d.engaged());
        for _ in 0..400 {
            t += 2_500_000;
            d.on_frame(&rpdo(0x0F), t, &m, &mut out);
            d.step(0.0025, t, false, &s, &m, &mut out);
        }
        assert!((d.speed_mps() - 1.0).abs() < 0.01, "{}", d.speed_mps());
        let silent_from = t;
        while !d.timed_out() {
            t += 2_500_000;
            d.step(0.0025, t, false, &s, &m, &mut out);
            assert!(t - silent_from < 100_000_000);
        }
        let detected = t - silent_from;
        assert!(
            detected > 50_000_000 && detected <= 52_500_000,
            "{detected}"
        );
        assert!(!d.engaged());
        for _ in 0..400 {
            t += 2_500_000;
            d.step(0.0025, t, false, &s, &m, &mut out);
        }
        assert_eq!(d.speed_mps(), 0.0);
    }

    #[test]
    fn braked_cia402_wheels_do_not_turn_and_stalled_ones_stay_stalled() {
        let m = MotorConfig::default();
        let s = SimConfig::default();
        let mut d = WheelDrive::new(&m, 0);
        booted(&mut d, &s, &m);
        d.set_speed_mps(0.8);
        assert_eq!(d.speed_mps(), 0.8);
        let mut out = Vec::new();
        for k in 1..=100u64 {
            d.step(
                0.0025,
                1_000_000_000 + k * 2_500_000,
                true,
                &s,
                &m,
                &mut out,
            );
        }
        // 0.25 s at 4 m/s^2
        assert_eq!(d.speed_mps(), 0.0);
        d.inject_fault();
        d.step(0.0025, 1_300_000_000, false, &s, &m, &mut out);
        assert_eq!(
            out.last().map(|f| (f.id, f.data[0], f.data[1])),
            Some((0x081, 0x00, 0x10))
        );
    }

    /// Device 36 kg and the paper's mean user 68 kg, 40 Nm per motor.
    const TOTAL_KG: f64 = 104.0;

    #[test]
    fn both_profiles_carry_half_the_mass_against_the_torque_limit() {
        let s = SimConfig::default();
        let mut out = Vec::new();
        for profile in [CanProfile::Cia402, CanProfile::YamahaJw] {
            let m = MotorConfig {
                profile,
                ..MotorConfig::default()
            };
            let mut d = WheelDrive::new(&m, 0);
            booted(&mut d, &s, &m);
            d.set_load(TOTAL_KG, 40.0, 0.0);
            assert_eq!(d.load().mass_kg, 52.0);
            let cap = 40.0 / (m.wheel_radius_m * 52.0);
            let l = d.load();
            let roll = l.rolling_mps2();
            // a wheel spinning at 1 m/s that its drive stops (the JW drive with its master
            // silent, the CiA 402 one disabled and coasting): no faster than the physics
            d.set_speed_mps(1.0);
            let mut v0 = d.speed_mps();
            let mut peak = 0.0f64;
            for k in 1..=400u64 {
                d.step(
                    0.0025,
                    1_000_000_000 + k * 2_500_000,
                    false,
                    &s,
                    &m,
                    &mut out,
                );
                peak = peak.max((v0 - d.speed_mps()) / 0.0025);
                v0 = d.speed_mps();
            }
            assert!(peak <= cap + roll + 1e-9, "{profile:?} {peak}");
            // braked on 6 deg: held
            d.set_load(TOTAL_KG, 40.0, 6f64.to_radians());
            d.set_speed_mps(0.0);
            for k in 1..=400u64 {
                d.step(
                    0.0025,
                    2_000_000_000 + k * 2_500_000,
                    true,
                    &s,
                    &m,
                    &mut out,
                );
            }
            assert_eq!(d.speed_mps(), 0.0, "{profile:?}");
            // a load out of range is none
            d.set_load(f64::NAN, 40.0, 0.1);
            assert!(!d.load().carries());
            assert!(!d.torque_limited());
        }
    }

    #[test]
    fn a_jw_drive_accelerates_no_faster_than_its_torque_limit_gives() {
        let m = MotorConfig {
            profile: CanProfile::YamahaJw,
            ..MotorConfig::default()
        };
        let s = SimConfig::default();
        let raw = yamaha_jw::to_raw(1.0, m.wheel_radius_m);
        let run = |load: Option<(f64, f64, f64)>| {
            let mut d = WheelDrive::new(&m, 1);
            if let Some((kg, nm, slope)) = load {
                d.set_load(kg, nm, slope);
            }
            let mut out = Vec::new();
            let mut v = Vec::new();
            let mut limited = false;
            for k in 1..=400u64 {
                let t = k * 2_500_000;
                d.on_frame(&yamaha_jw::command(0, raw), t, &m, &mut out);
                d.step(0.0025, t, false, &s, &m, &mut out);
                v.push(d.speed_mps());
                limited |= d.torque_limited();
            }
            (v, limited)
        };
        let (free, free_limited) = run(None);
        let (loaded, limited) = run(Some((TOTAL_KG, 40.0, 0.0)));
        let cap = 40.0 / (m.wheel_radius_m * 52.0);
        let peak = |v: &[f64]| {
            v.windows(2)
                .map(|w| (w[1] - w[0]) / 0.0025)
                .fold(v[0] / 0.0025, f64::max)
        };
        assert!(peak(&loaded) <= cap + 1e-9, "{}", peak(&loaded));
        assert!(peak(&free) > 2.0 * cap, "{}", peak(&free));
        assert!(limited && !free_limited);
        assert!(
            (loaded[399] - free[399]).abs() < 1e-3,
            "the same speed in the end"
        );
        // 6 deg uphill with 5 Nm: it does not get there
        let (weak, _) = run(Some((TOTAL_KG, 5.0, 6f64.to_radians())));
        assert!(weak[399] < 0.0, "{}", weak[399]);
    }

    #[test]
    fn jw_drive_follows_answers_and_stops_when_the_master_falls_silent() {
        let m = MotorConfig::default();
        let s = SimConfig::default();
        let mut d = JwDrive::new(Side::Right);
        let mut out = Vec::new();
        let raw = yamaha_jw::to_raw(1.0, m.wheel_radius_m);
        let mut t = 0;
        for _ in 0..400 {
            t += 2_500_000;
            d.on_frame(&yamaha_jw::command(0, raw), t, &m, &mut out);
            d.step(0.0025, t, false, &s, &m);
        }
        assert!((d.speed_mps - 1.0).abs() < 0.01);
        assert_eq!(out.len(), 400, "one feedback per command");
        assert_eq!(
            yamaha_jw::decode(&out[399]),
            Some(yamaha_jw::Message::Feedback {
                side: Side::Right,
                echo: raw,
                actual: yamaha_jw::to_raw(d.speed_mps, m.wheel_radius_m)
            })
        );
        let silent_from = t;
        while !d.timed_out {
            t += 2_500_000;
            d.step(0.0025, t, false, &s, &m);
        }
        assert!(t - silent_from > 50_000_000 && t - silent_from <= 52_500_000);
        // the master is back with the old speed: no motion until it commands zero once
        for _ in 0..200 {
            let before = d.speed_mps;
            t += 2_500_000;
            d.on_frame(&yamaha_jw::command(0, raw), t, &m, &mut out);
            d.step(0.0025, t, false, &s, &m);
            assert!(d.speed_mps <= before);
        }
        assert_eq!(d.speed_mps, 0.0);
        d.on_frame(&yamaha_jw::command(0, 0), t, &m, &mut out);
        assert!(!d.timed_out);
    }
}
