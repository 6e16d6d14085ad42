use super::*;
use proptest::prelude::*;
use qolo_msg::{DriveMode, Header};

fn key(b: u8) -> CommandKey {
    CommandKey::from_bytes([b; KEY_LEN]).unwrap()
}

fn cmd(epoch: u64, seq: u64, stamp_ns: u64, v_mps: f64) -> DriveCommand {
    DriveCommand {
        header: Header {
            seq,
            epoch,
            stamp_ns,
            origin_ns: stamp_ns.saturating_sub(300_000),
        },
        v_mps,
        omega_radps: -0.25,
        mode: DriveMode::Drive as u8,
        brake_release: true,
        auth_tag: [0; AUTH_TAG_LEN],
    }
}

fn sealed(k: &CommandKey, mut c: DriveCommand) -> DriveCommand {
    k.seal(&mut c);
    c
}

#[test]
fn a_sealed_command_is_authentic_under_its_key_only() {
    let c = sealed(&key(7), cmd(1, 1, 1_000, 0.3));
    assert!(key(7).authentic(&c));
    assert!(!key(8).authentic(&c));
    let unsealed = cmd(1, 1, 1_000, 0.3);
    assert!(!key(7).authentic(&unsealed));
}

/// The tag is HMAC-SHA256 (RFC 2104) over the service name, a zero byte and the fields in
/// little-endian order, truncated to 16 bytes: Python's own `hmac` module, which shares no
/// code with this crate, must compute the same tag from that description.
#[test]
fn the_tag_is_what_pythons_hmac_computes_from_the_documented_layout() {
    let k =
        CommandKey::from_hex("000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f")
            .unwrap();
    let c = sealed(&k, cmd(0x1122_3344_5566_7788, 42, 123_456_789, 0.75));
    let script = format!(
        "import hmac, hashlib, struct\n\
         key = bytes(range(32))\n\
         msg = b'qolo/safety/drive' + b'\\0' + struct.pack('<QQQQddBB', {seq}, {epoch}, {stamp}, {origin}, {v:?}, {w:?}, {mode}, 1)\n\
         print(hmac.new(key, msg, hashlib.sha256).hexdigest()[:32])\n",
        seq = c.header.seq,
        epoch = c.header.epoch,
        stamp = c.header.stamp_ns,
        origin = c.header.origin_ns,
        v = c.v_mps,
        w = c.omega_radps,
        mode = c.mode,
    );
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(&script)
        .output()
        .expect("python3 (CI installs it)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let got: String = c.auth_tag.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(got, want);
}

#[test]
fn a_brake_tag_is_no_drive_tag() {
    let k = key(3);
    let mut b = SimBrake {
        header: Header {
            seq: 5,
            epoch: 9,
            stamp_ns: 77,
            origin_ns: 0,
        },
        release: true,
        auth_tag: [0; AUTH_TAG_LEN],
    };
    k.seal(&mut b);
    assert!(k.authentic(&b));
    b.release = false;
    assert!(!k.authentic(&b), "the release bit is covered");
    // the same header bytes sealed as a drive command give another tag
    let mut c = cmd(9, 5, 77, 0.0);
    k.seal(&mut c);
    assert_ne!(&c.auth_tag, &{
        let mut b2 = b;
        b2.release = true;
        k.seal(&mut b2);
        b2.auth_tag
    });
}

proptest! {
    /// Changing any one field of a sealed command (by any amount) makes it inauthentic.
    #[test]
    fn every_field_is_covered(
        field in 0usize..9,
        seq in any::<u64>(), epoch in any::<u64>(), stamp in any::<u64>(),
        v in -2.0f64..2.0, bump in 1u64..u64::MAX,
    ) {
        let k = key(1);
        let c = sealed(&k, cmd(epoch, seq, stamp, v));
        prop_assert!(k.authentic(&c));
        let mut e = c;
        match field {
            0 => e.header.seq = seq.wrapping_add(bump),
            1 => e.header.epoch = epoch.wrapping_add(bump),
            2 => e.header.stamp_ns = stamp.wrapping_add(bump),
            3 => e.header.origin_ns = e.header.origin_ns.wrapping_add(bump),
            4 => e.v_mps = f64::from_bits(v.to_bits() ^ (bump | 1)),
            5 => e.omega_radps = f64::from_bits(e.omega_radps.to_bits() ^ (bump | 1)),
            6 => e.mode = e.mode.wrapping_add((bump % 255) as u8 + 1),
            7 => e.brake_release = !e.brake_release,
            _ => e.auth_tag[(bump % AUTH_TAG_LEN as u64) as usize] ^= 1 << (bump % 8),
        }
        prop_assert!(!k.authentic(&e), "field {} not covered", field);
    }
}

#[test]
fn the_gate_admits_the_supervisor_and_refuses_forgeries_edits_and_replays() {
    let k = key(9);
    let mut gate = Gate::new(k.clone());
    let a1 = sealed(&k, cmd(100, 1, 1_000, 0.2));
    let a2 = sealed(&k, cmd(100, 2, 3_500, 0.2));
    assert_eq!(gate.admit(&a1), Ok(()));
    // a rogue's command, unsealed or sealed with another key
    assert_eq!(gate.admit(&cmd(100, 3, 4_000, 0.3)), Err(Refusal::Forged));
    assert_eq!(
        gate.admit(&sealed(&key(10), cmd(100, 3, 4_000, 0.3))),
        Err(Refusal::Forged)
    );
    // the supervisor's own command with its speed edited
    let mut edited = a2;
    edited.v_mps = 1.0;
    assert_eq!(gate.admit(&edited), Err(Refusal::Forged));
    assert_eq!(gate.admit(&a2), Ok(()));
    // played back: the same, and an older one
    assert_eq!(gate.admit(&a2), Err(Refusal::Replayed));
    assert_eq!(gate.admit(&a1), Err(Refusal::Replayed));
    assert_eq!(gate.refused(), (3, 2));
}

#[test]
fn a_restarted_supervisor_is_admitted_and_its_predecessor_is_not_played_back() {
    let k = key(4);
    let mut gate = Gate::new(k.clone());
    let old = sealed(&k, cmd(1, 500, 10_000, 0.0));
    assert_eq!(gate.admit(&old), Ok(()));
    // a new run starts counting again, later on the monotonic clock
    let new = sealed(&k, cmd(2, 1, 20_000, 0.0));
    assert_eq!(gate.admit(&new), Ok(()));
    // the old run's commands, even one with a higher seq, are history
    let old_later_seq = sealed(&k, cmd(1, 501, 12_000, 0.0));
    assert_eq!(gate.admit(&old_later_seq), Err(Refusal::Replayed));
    // and within the new run, a sample must not go back in time
    let back = sealed(&k, cmd(2, 2, 19_000, 0.0));
    assert_eq!(gate.admit(&back), Err(Refusal::Replayed));
}

#[test]
fn key_files_are_checked() {
    let hex = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff";
    assert!(CommandKey::from_hex(hex).is_ok());
    assert!(CommandKey::from_hex(&format!("  {hex}\n")).is_ok());
    assert_eq!(
        CommandKey::from_hex(&hex.to_uppercase()).map(|k| k.to_hex()),
        CommandKey::from_hex(hex).map(|k| k.to_hex())
    );
    assert_eq!(CommandKey::from_hex(&hex[1..]), Err(KeyError::Format));
    assert_eq!(
        CommandKey::from_hex(&format!("{}zz", &hex[2..])),
        Err(KeyError::Format)
    );
    assert_eq!(CommandKey::from_hex(""), Err(KeyError::Format));
    assert_eq!(CommandKey::from_hex(&"0".repeat(64)), Err(KeyError::Zero));
    // a multi-byte character of the right byte length is no digit
    assert_eq!(
        CommandKey::from_hex(&format!("é{}", &hex[2..])),
        Err(KeyError::Format)
    );
    let k = key(0xab);
    assert_eq!(CommandKey::from_hex(&k.to_hex()), Ok(k.clone()));
    assert_eq!(
        format!("{k:?}"),
        "CommandKey(..)",
        "the key never reaches a log"
    );
}

/// Seals `base`, then applies each change in turn to a copy: every one must break the seal.
/// The lists below name every field of every sealed message, written out here on purpose
/// (the tag's coverage comes from the Serialize derive; this is the independent account).
/// A field's name and a change to it.
type Change<T> = (&'static str, fn(&mut T));

fn each_change_breaks<T: Sealed + Copy>(base: T, changes: &[Change<T>]) {
    let k = key(0x33);
    let mut sealed = base;
    k.seal(&mut sealed);
    assert!(k.authentic(&sealed));
    for (name, change) in changes {
        let mut m = sealed;
        change(&mut m);
        assert!(
            !k.authentic(&m),
            "{}: field {name} is not covered",
            T::SERVICE
        );
    }
}

fn header_changes<T: Topic>() -> Vec<Change<T>> {
    vec![
        ("seq", |m| m.header_mut().seq += 1),
        ("epoch", |m| m.header_mut().epoch ^= 1),
        ("stamp_ns", |m| m.header_mut().stamp_ns += 1),
        ("origin_ns", |m| m.header_mut().origin_ns += 1),
    ]
}

#[test]
fn every_field_of_every_sealed_message_is_covered() {
    let mut c = header_changes::<TorsoSample>();
    c.extend::<[Change<TorsoSample>; 6]>([
        ("raw_code", |m| m.raw_code[9] += 1),
        ("voltage_mv", |m| m.voltage_mv[0] += 0.001),
        ("pressure", |m| m.pressure[5] = -0.0),
        ("valid_mask", |m| m.valid_mask ^= 1 << 9),
        ("channel_fault", |m| m.channel_fault[3] = 1),
        ("adc_status", |m| m.adc_status = 1),
    ]);
    each_change_breaks(TorsoSample::default(), &c);

    let mut c = header_changes::<Switches>();
    c.extend::<[Change<Switches>; 7]>([
        ("lever_locked", |m| m.lever_locked ^= true),
        ("standing", |m| m.standing ^= true),
        ("sitting", |m| m.sitting ^= true),
        ("reset", |m| m.reset ^= true),
        ("emergency", |m| m.emergency ^= true),
        ("brake_engaged", |m| m.brake_engaged ^= true),
        ("raw_bits", |m| m.raw_bits ^= 0x80),
    ]);
    each_change_breaks(Switches::default(), &c);

    let mut c = header_changes::<Intent>();
    c.extend::<[Change<Intent>; 6]>([
        ("v_mps", |m| m.v_mps = 0.5),
        ("omega_radps", |m| m.omega_radps = -0.5),
        ("cop", |m| m.cop = 1.0),
        ("drive_pressure", |m| m.drive_pressure = 700.0),
        ("region", |m| m.region = 1),
        ("flags", |m| m.flags = 1),
    ]);
    each_change_breaks(Intent::default(), &c);

    let mut c = header_changes::<DriveCommand>();
    c.extend::<[Change<DriveCommand>; 4]>([
        ("v_mps", |m| m.v_mps = 0.3),
        ("omega_radps", |m| m.omega_radps = 0.3),
        ("mode", |m| m.mode = DriveMode::Drive as u8),
        ("brake_release", |m| m.brake_release ^= true),
    ]);
    each_change_breaks(DriveCommand::default(), &c);

    let mut c = header_changes::<SafetyStatus>();
    c.extend::<[Change<SafetyStatus>; 9]>([
        ("state", |m| m.state = 2),
        ("posture", |m| m.posture = 3),
        ("inhibit", |m| m.inhibit ^= 1 << 31),
        ("active_faults", |m| m.active_faults ^= 1),
        ("latched_faults", |m| m.latched_faults ^= 1 << 20),
        ("cycle_ns", |m| m.cycle_ns ^= 1),
        ("input_seq[0]", |m| m.input_seq[0] ^= 1),
        ("input_seq[2]", |m| m.input_seq[2] ^= 1 << 63),
        ("input_epoch[1]", |m| m.input_epoch[1] ^= 1 << 40),
    ]);
    each_change_breaks(SafetyStatus::default(), &c);

    let mut c = header_changes::<WheelState>();
    c.extend::<[Change<WheelState>; 18]>([
        ("wheel[1].commanded_mps", |m| m.wheel[1].commanded_mps = 0.1),
        ("wheel[0].measured_mps", |m| m.wheel[0].measured_mps = 0.1),
        ("wheel[0].current_a", |m| m.wheel[0].current_a = 1.0),
        ("wheel[1].drive_state", |m| m.wheel[1].drive_state = 2),
        ("wheel[0].fault", |m| m.wheel[0].fault ^= true),
        ("wheel[1].stale", |m| m.wheel[1].stale ^= true),
        ("wheel[0].emcy_code", |m| m.wheel[0].emcy_code = 0x8130),
        ("wheel[1].error_register", |m| m.wheel[1].error_register = 1),
        ("measured_v_mps", |m| m.measured_v_mps = 0.1),
        ("measured_omega_radps", |m| m.measured_omega_radps = 0.1),
        ("bus_state", |m| m.bus_state = 3),
        ("watchdog_active", |m| m.watchdog_active ^= true),
        ("tx_errors", |m| m.tx_errors += 1),
        ("rx_rejected", |m| m.rx_rejected += 1),
        ("bus_errors", |m| m.bus_errors += 1),
        ("spoofed", |m| m.spoofed += 1),
        ("spoofing", |m| m.spoofing ^= true),
        ("refused_commands", |m| m.refused_commands += 1),
    ]);
    each_change_breaks(WheelState::default(), &c);

    let mut c = header_changes::<SimBrake>();
    c.push(("release", |m| m.release ^= true));
    each_change_breaks(SimBrake::default(), &c);
}

#[test]
fn a_tag_from_one_stream_is_refused_on_another() {
    // the same header and no other content: a switches tag is no brake tag
    let k = key(5);
    let h = Header {
        seq: 1,
        epoch: 2,
        stamp_ns: 3,
        origin_ns: 0,
    };
    let mut sw = Switches {
        header: h,
        ..Switches::default()
    };
    k.seal(&mut sw);
    let brake = SimBrake {
        header: h,
        auth_tag: sw.auth_tag,
        ..SimBrake::default()
    };
    assert!(!k.authentic(&brake));
}
