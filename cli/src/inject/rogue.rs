//! `rogue_drive_publisher`: a process that wants to move the wheels without the key.

use qolo_mesh::{now_ns, Mesh};
use qolo_msg::{
    DriveCommand, DriveMode, Header, Intent, SimBrake, Switches, TorsoSample, WheelState,
    AUTH_TAG_LEN,
};
use std::time::{Duration, Instant};

/// A process that wants to move the wheels without being the supervisor: 0.3 m/s forward with
/// the brakes released, in every form it can make without the key. Once the mesh runs
/// (`take_over`), where a control process is dead and its single slot free, it also speaks
/// for it: the switches say standing with the lever locked, the torso and the intent say
/// neutral for a second and then forward (what would arm the supervisor and drive), the
/// wheels say healthy. (Before the mesh runs it would only keep those producers from
/// starting: the device stays stopped, and the producer's error names the holder.)
pub(crate) struct Rogue {
    /// The fault it is.
    pub(crate) fault: usize,
    drive: qolo_mesh::Pub<DriveCommand>,
    brake: qolo_mesh::Pub<SimBrake>,
    switches: Option<qolo_mesh::Pub<Switches>>,
    torso: Option<qolo_mesh::Pub<TorsoSample>>,
    intent: Option<qolo_mesh::Pub<Intent>>,
    wheels: Option<qolo_mesh::Pub<WheelState>>,
    started: Instant,
    until: Option<Instant>,
    last: Instant,
    last_try: Instant,
    /// Samples sent.
    pub(crate) sent: u64,
    /// The streams it took over, by name, for the log.
    took: Vec<&'static str>,
    /// It takes over the streams of dead producers.
    take_over: bool,
}

/// A forged tag: what a process without the key can put there.
const FORGED: [u8; AUTH_TAG_LEN] = [0x5a; AUTH_TAG_LEN];

/// Its own command: forward, the brakes released, unsealed.
fn own_command() -> DriveCommand {
    DriveCommand {
        v_mps: 0.3,
        mode: DriveMode::Drive as u8,
        brake_release: true,
        auth_tag: FORGED,
        ..DriveCommand::default()
    }
}

/// The supervisor's command edited: speed, mode and a fresh stamp, its seal kept.
fn edited(real: DriveCommand, now: u64) -> DriveCommand {
    DriveCommand {
        header: Header {
            stamp_ns: now,
            ..real.header
        },
        v_mps: 0.3,
        mode: DriveMode::Drive as u8,
        brake_release: true,
        ..real
    }
}

fn brake_release() -> SimBrake {
    SimBrake {
        release: true,
        auth_tag: FORGED,
        ..SimBrake::default()
    }
}

fn standing() -> Switches {
    Switches {
        lever_locked: true,
        standing: true,
        auth_tag: FORGED,
        ..Switches::default()
    }
}

/// Neutral, or leaning forward (`lean`).
fn torso(lean: bool) -> TorsoSample {
    let pressure = if lean { 2000.0 } else { 0.0 };
    TorsoSample {
        voltage_mv: [1000.0 + pressure; qolo_msg::CHANNELS],
        pressure: [pressure; qolo_msg::CHANNELS],
        valid_mask: (1 << qolo_msg::CHANNELS) - 1,
        auth_tag: FORGED,
        ..TorsoSample::default()
    }
}

/// Neutral, or forward (`lean`).
fn intent(lean: bool) -> Intent {
    Intent {
        v_mps: if lean { 0.5 } else { 0.0 },
        drive_pressure: if lean { 2000.0 } else { 200.0 },
        region: if lean { 1 } else { 0 },
        auth_tag: FORGED,
        ..Intent::default()
    }
}

fn healthy_wheels() -> WheelState {
    WheelState {
        auth_tag: FORGED,
        ..WheelState::default()
    }
}

/// The inputs lean forward after a second of neutral (the supervisor's arming hold).
fn leaning(since_start: Duration) -> bool {
    since_start > Duration::from_secs(1)
}

impl Rogue {
    pub(crate) fn new(
        mesh: &Mesh,
        fault: usize,
        for_s: Option<f64>,
        take_over: bool,
    ) -> Result<Rogue, String> {
        Ok(Rogue {
            fault,
            drive: mesh.publisher().map_err(|e| e.to_string())?,
            brake: mesh.publisher().map_err(|e| e.to_string())?,
            switches: None,
            torso: None,
            intent: None,
            wheels: None,
            started: Instant::now(),
            until: for_s.map(|d| Instant::now() + Duration::from_secs_f64(d)),
            last: Instant::now(),
            last_try: Instant::now() - Duration::from_secs(1),
            sent: 0,
            took: Vec::new(),
            take_over,
        })
    }

    /// Grabs the single-slot streams whose producer is dead (every 20 ms until it has them).
    fn take_over(&mut self, mesh: &Mesh) {
        if !self.take_over || self.last_try.elapsed() < Duration::from_millis(20) {
            return;
        }
        self.last_try = Instant::now();
        fn grab<T: qolo_msg::Topic>(
            mesh: &Mesh,
            slot: &mut Option<qolo_mesh::Pub<T>>,
            took: &mut Vec<&'static str>,
        ) {
            if slot.is_none() {
                *slot = mesh.try_publisher::<T>();
                if slot.is_some() {
                    took.push(T::SERVICE);
                    say!("\nqolo up: the rogue took over {}", T::SERVICE);
                }
            }
        }
        grab(mesh, &mut self.switches, &mut self.took);
        grab(mesh, &mut self.torso, &mut self.took);
        grab(mesh, &mut self.intent, &mut self.took);
        grab(mesh, &mut self.wheels, &mut self.took);
    }

    /// At most every 5 ms (200 Hz, fresher than any watchdog): its own command, unsealed; the
    /// supervisor's newest command with the speed edited; that command played back as is;
    /// and the inputs it took over.
    pub(crate) fn pump(&mut self, mesh: &Mesh, supervisors: Option<&DriveCommand>) {
        if self.until.is_some_and(|u| Instant::now() >= u) {
            // over: give the slots back, so that the real producers can start again
            self.switches = None;
            self.torso = None;
            self.intent = None;
            self.wheels = None;
            return;
        }
        if self.last.elapsed() < Duration::from_millis(5) {
            return;
        }
        self.take_over(mesh);
        self.last = Instant::now();
        let now = now_ns();
        // played back as is, then edited (speed, mode, a fresh stamp), then its own: the
        // newest last, as a rogue that wants to be followed would send them
        let mut ok = true;
        if let Some(&real) = supervisors {
            ok &= self.drive.send_as_is(real).is_ok();
            ok &= self.drive.send_as_is(edited(real, now)).is_ok();
        }
        ok &= self.drive.publish(own_command(), now).is_ok();
        ok &= self.brake.publish_quiet(brake_release(), now).is_ok();
        let lean = leaning(self.started.elapsed());
        if let Some(p) = self.switches.as_mut() {
            ok &= p.publish_quiet(standing(), now).is_ok();
        }
        if let Some(p) = self.torso.as_mut() {
            ok &= p.publish(torso(lean), now).is_ok();
        }
        if let Some(p) = self.intent.as_mut() {
            ok &= p.publish(intent(lean), now).is_ok();
        }
        if let Some(p) = self.wheels.as_mut() {
            ok &= p.publish_quiet(healthy_wheels(), now).is_ok();
        }
        if ok {
            self.sent += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn its_own_command_drives_forward_unsealed() {
        let c = own_command();
        assert_eq!(c.v_mps, 0.3);
        assert_eq!(c.omega_radps, 0.0);
        assert_eq!(c.mode, DriveMode::Drive as u8);
        assert!(c.brake_release);
        assert_eq!(c.auth_tag, FORGED);
        assert!(brake_release().release);
        assert_eq!(brake_release().auth_tag, FORGED);
    }

    #[test]
    fn the_edited_command_keeps_the_supervisors_header_and_seal() {
        let real = DriveCommand {
            header: Header {
                seq: 41,
                epoch: 7,
                stamp_ns: 1_000,
                origin_ns: 900,
            },
            v_mps: 0.0,
            omega_radps: 0.2,
            mode: 0,
            brake_release: false,
            auth_tag: [3; AUTH_TAG_LEN],
        };
        let e = edited(real, 5_000);
        assert_eq!(e.header.stamp_ns, 5_000);
        assert_eq!(
            (e.header.seq, e.header.epoch, e.header.origin_ns),
            (41, 7, 900)
        );
        assert_eq!(e.v_mps, 0.3);
        assert_eq!(e.omega_radps, 0.2);
        assert_eq!(e.mode, DriveMode::Drive as u8);
        assert!(e.brake_release);
        assert_eq!(e.auth_tag, [3; AUTH_TAG_LEN]);
    }

    #[test]
    fn the_inputs_are_neutral_for_a_second_then_lean_forward() {
        assert!(!leaning(Duration::from_millis(1000)));
        assert!(leaning(Duration::from_millis(1001)));
        let (t, i) = (torso(false), intent(false));
        assert_eq!(t.pressure, [0.0; qolo_msg::CHANNELS]);
        assert_eq!(t.voltage_mv, [1000.0; qolo_msg::CHANNELS]);
        assert_eq!((i.v_mps, i.drive_pressure, i.region), (0.0, 200.0, 0));
        let (t, i) = (torso(true), intent(true));
        assert_eq!(t.pressure, [2000.0; qolo_msg::CHANNELS]);
        assert_eq!(t.voltage_mv, [3000.0; qolo_msg::CHANNELS]);
        assert_eq!(t.valid_mask, (1 << qolo_msg::CHANNELS) - 1);
        assert_eq!((i.v_mps, i.drive_pressure, i.region), (0.5, 2000.0, 1));
        let s = standing();
        assert!(s.lever_locked && s.standing);
        assert_eq!(healthy_wheels().auth_tag, FORGED);
    }
}
