//! The motor driver's core against the simulated drives, frame by frame, in stepped time:
//! both profiles reach motion, follow the command, and stop by themselves when the master
//! falls silent. (The same exchange over real SocketCAN runs in tests/uml/.)

use qolo_config::{CanProfile, MotorConfig, SimConfig};
use qolo_motor::{Driver, Received};
use qolo_msg::{DriveCommand, DriveMode, Header};
use qolo_sim::drive::WheelDrive;

const P: u64 = 2_500_000;

struct Bus {
    driver: Driver,
    drives: [WheelDrive; 2],
    motor: MotorConfig,
    sim: SimConfig,
    t: u64,
}

impl Bus {
    fn new(profile: CanProfile) -> Bus {
        let motor = MotorConfig {
            profile,
            ..MotorConfig::default()
        };
        Bus {
            driver: Driver::new(motor.clone()),
            drives: [WheelDrive::new(&motor, 0), WheelDrive::new(&motor, 1)],
            motor,
            sim: SimConfig::default(),
            t: 1_000_000_000,
        }
    }

    /// One period; `master` false: the master is dead and sends nothing.
    fn cycle(&mut self, mode: DriveMode, v: f64, master: bool) {
        let mut answers = Vec::new();
        if master {
            let cmd = DriveCommand {
                header: Header {
                    stamp_ns: self.t,
                    ..Header::default()
                },
                v_mps: v,
                omega_radps: 0.0,
                mode: mode as u8,
                brake_release: true,
                ..DriveCommand::default()
            };
            let (frames, _) = self.driver.step(Some(&cmd), self.t);
            for f in frames {
                for d in self.drives.iter_mut() {
                    d.on_frame(f, self.t, &self.motor, &mut answers);
                }
            }
        }
        for d in self.drives.iter_mut() {
            d.step(0.0025, self.t, false, &self.sim, &self.motor, &mut answers);
        }
        if master {
            for a in answers {
                self.driver.receive(&Received::Frame(a), self.t);
            }
        }
        self.t += P;
    }

    fn run(&mut self, mode: DriveMode, v: f64, seconds: f64) {
        for _ in 0..(seconds / 0.0025) as usize {
            self.cycle(mode, v, true);
            assert!(
                !self.drives.iter().any(|d| d.timed_out()),
                "a drive timed out with the master alive at {} ms",
                self.t / 1_000_000
            );
        }
    }
}

fn drives_then_stops_when_the_master_dies(profile: CanProfile) {
    let mut b = Bus::new(profile);
    b.run(DriveMode::Drive, 0.0, 1.5);
    b.run(DriveMode::Drive, 0.5, 1.0);
    for d in &b.drives {
        assert!((d.speed_mps() - 0.5).abs() < 0.01, "{}", d.speed_mps());
    }
    if profile == CanProfile::Cia402 {
        b.run(DriveMode::QuickStop, 0.0, 0.5);
        for d in &b.drives {
            assert_eq!(d.speed_mps(), 0.0, "quick stop within 0.5 s from 0.5 m/s");
        }
        b.run(DriveMode::Disabled, 0.0, 0.5);
        b.run(DriveMode::Drive, 0.3, 1.0);
        for d in &b.drives {
            assert!((d.speed_mps() - 0.3).abs() < 0.01);
        }
    }
    // the master dies
    let mut n = 0;
    while !b.drives.iter().all(|d| d.timed_out()) {
        b.cycle(DriveMode::Drive, 0.3, false);
        n += 1;
        assert!(n < 100);
    }
    // 50 ms after the last RPDO, or after the last heartbeat (sent every 20 ms), if sooner
    let silent_ms = n as f64 * 2.5;
    assert!((30.0..=52.5).contains(&silent_ms), "{silent_ms} ms");
}

#[test]
fn cia402_drives_then_stops_when_the_master_dies() {
    drives_then_stops_when_the_master_dies(CanProfile::Cia402);
}

#[test]
fn yamaha_jw_drives_then_stops_when_the_master_dies() {
    drives_then_stops_when_the_master_dies(CanProfile::YamahaJw);
}
