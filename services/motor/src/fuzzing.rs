//! Properties of the receive path over arbitrary bytes, shared by the cargo-fuzz targets
//! (`fuzz/`) and the property tests, so that CI checks the same properties the fuzzer does.
//! Each returns the first property that failed, never panics by itself.

use crate::Driver;
use qolo_config::{CanProfile, MotorConfig};
use qolo_msg::{DriveCommand, DriveMode, Header};
use qolo_wheelbus::{cia402, errframe, yamaha_jw, CanFrame, Received};

/// `bus_state` from passive up ([`qolo_msg::BusState::ErrorPassive`]).
const PASSIVE: u8 = qolo_msg::BusState::ErrorPassive.as_u8();

fn take<const N: usize>(data: &mut &[u8]) -> Option<[u8; N]> {
    let (head, rest) = data.split_first_chunk::<N>()?;
    *data = rest;
    Some(*head)
}

/// Every decoder takes any frame, including lengths over 8 and ids over 29 bits: only
/// standard ids decode as CiA 402, only extended ones as yamaha-jw.
pub fn decode_frames(data: &[u8]) -> Result<(), String> {
    let mut data = data;
    let Some([i0, i1, i2, i3, flags, len]) = take::<6>(&mut data) else {
        return Ok(());
    };
    let mut payload = [0u8; 8];
    for (p, b) in payload.iter_mut().zip(data) {
        *p = *b;
    }
    let frame = CanFrame {
        id: u32::from_le_bytes([i0, i1, i2, i3]),
        extended: flags & 1 != 0,
        len,
        data: payload,
    };
    if frame.payload().len() > 8 {
        return Err(format!("payload over 8 bytes from {frame:?}"));
    }
    if let Some(m) = cia402::decode(&frame) {
        if frame.extended || frame.id > 0x7FF {
            return Err(format!("{m:?} decoded from {frame:?}"));
        }
    }
    if let Some(m) = yamaha_jw::decode(&frame) {
        if !frame.extended {
            return Err(format!("{m:?} decoded from {frame:?}"));
        }
    }
    let _ = errframe::decode(frame.id, &payload);
    Ok(())
}

/// The driver against arbitrary traffic and commands, for both profiles: every frame it sends
/// is a valid CAN frame, the commanded wheel speeds stay finite and within what was asked, and
/// once the bus is reported passive or off the wheels only slow down.
pub fn driver_receive(input: &[u8]) -> Result<(), String> {
    let mut data = input;
    let Some([profile]) = take::<1>(&mut data) else {
        return Ok(());
    };
    let cfg = MotorConfig {
        profile: if profile & 1 == 0 {
            CanProfile::Cia402
        } else {
            CanProfile::YamahaJw
        },
        ..MotorConfig::default()
    };
    let half_track_m = cfg.half_track_m;
    let mut driver = Driver::new(cfg);
    let mut now_ns = 1_000_000_000u64;
    let mut max_asked = 0.0f64;
    let mut previous: Option<(u8, f64)> = None;
    while let Some([op]) = take::<1>(&mut data) {
        match op % 4 {
            0 => {
                let (Some([i0, i1, i2, i3, len]), Some(payload)) =
                    (take::<5>(&mut data), take::<8>(&mut data))
                else {
                    return Ok(());
                };
                let frame = CanFrame {
                    id: u32::from_le_bytes([i0, i1, i2, i3]) & 0x1FFF_FFFF,
                    extended: op & 0x80 != 0,
                    len: len % 9,
                    data: payload,
                };
                driver.receive(&Received::Frame(frame), now_ns);
            }
            1 => {
                let (Some(class), Some(payload)) = (take::<4>(&mut data), take::<8>(&mut data))
                else {
                    return Ok(());
                };
                let class = u32::from_le_bytes(class);
                driver.receive(
                    &Received::Error {
                        class,
                        data: payload,
                    },
                    now_ns,
                );
            }
            _ => {
                let Some([v, w, mode, dt]) = take::<4>(&mut data) else {
                    return Ok(());
                };
                now_ns += 500_000 + u64::from(dt) * 20_000;
                let cmd = DriveCommand {
                    header: Header {
                        stamp_ns: now_ns,
                        ..Header::default()
                    },
                    v_mps: f64::from(v as i8) / 64.0,
                    omega_radps: f64::from(w as i8) / 32.0,
                    mode: mode % 5,
                    brake_release: true,
                    ..DriveCommand::default()
                };
                let present = op & 0x40 == 0;
                if present
                    && matches!(
                        DriveMode::from_u8(cmd.mode),
                        DriveMode::Drive | DriveMode::ControlledStop
                    )
                {
                    max_asked =
                        max_asked.max(cmd.v_mps.abs() + cmd.omega_radps.abs() * half_track_m);
                }
                let (frames, ws) = driver.step(present.then_some(&cmd), now_ns);
                for f in frames {
                    let id_ok = if f.extended {
                        f.id <= 0x1FFF_FFFF
                    } else {
                        f.id <= 0x7FF
                    };
                    if f.len > 8 || !id_ok {
                        return Err(format!("sent an invalid frame {f:?}"));
                    }
                }
                let speed: f64 = ws.wheel.iter().map(|w| w.commanded_mps.abs()).sum();
                if !speed.is_finite() || speed > 2.0 * max_asked + 1e-9 {
                    return Err(format!("wheels at {speed} m/s in all, asked {max_asked}"));
                }
                if let Some((state, before)) = previous {
                    if state >= PASSIVE && ws.bus_state >= PASSIVE && speed > before + 1e-9 {
                        return Err(format!("sped up on a faulty bus: {before} -> {speed}"));
                    }
                }
                previous = Some((ws.bus_state, speed));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn decoders_take_any_frame(data in proptest::collection::vec(any::<u8>(), 0..16)) {
            prop_assert_eq!(decode_frames(&data), Ok(()));
        }

        #[test]
        fn the_driver_takes_any_traffic(data in proptest::collection::vec(any::<u8>(), 0..600)) {
            prop_assert_eq!(driver_receive(&data), Ok(()));
        }
    }

    /// A directed input random bytes rarely build: moving, then bus-off, then a faster command.
    #[test]
    fn a_bus_off_mid_drive_never_speeds_up_the_wheels() {
        let mut input = vec![0u8];
        // Drive at 0.5 m/s for 100 cycles to get moving.
        for _ in 0..100 {
            input.extend([2, 32, 0, 1, 100]);
        }
        // Bus-off (CAN_ERR_BUSOFF = 0x40), then ask for more.
        input.extend([1, 0x40, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        for _ in 0..50 {
            input.extend([2, 64, 0, 1, 100]);
        }
        assert_eq!(driver_receive(&input), Ok(()));
    }
}
