use super::*;
use proptest::prelude::*;
use qolo_msg::DriveMode;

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
