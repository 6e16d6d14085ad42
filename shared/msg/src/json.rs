//! How a message looks in a recording: JSON with a JSON Schema, both generated from the
//! message type itself (its fields, and its doc comments with their units, via `schemars`).
//!
//! The wire types keep their codes (a `u8` state, a `u32` bit set), because the seal and the
//! shared memory need fixed layouts. In the recording, the fields listed in [`Recorded::CODED`]
//! read as what they mean: enum codes as names, bit sets as the list of their set bits' names,
//! seals as hex, fixed text as text and 64-bit random numbers as decimal strings (JSON readers
//! lose integers above 2^53). [`decode`] undoes it, so a recording can be played back.

use crate::*;
use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde_json::{json, Value};

/// How one field of a message is written.
#[derive(Debug, Clone, Copy)]
pub enum Coding {
    /// An enum code: written as `names[code]` (an unknown code as its decimal digits).
    Name(&'static [&'static str]),
    /// A bit set: written as the names of its set bits, in bit order (`bitN` for unnamed).
    Bits(&'static [&'static str]),
    /// Bytes written as lower-case hex.
    Hex,
    /// NUL-padded text in a field of this many bytes.
    Text(usize),
    /// A 64-bit number written as a decimal string.
    Decimal,
}

/// A field of a message at `path` (`a.b`; arrays are entered element by element) and how it
/// is written.
pub type Field = (&'static str, Coding);

/// A message type that the logger records.
pub trait Recorded: Topic + JsonSchema + DeserializeOwned {
    /// The fields whose recorded form is not the wire form.
    const CODED: &'static [Field];
}

pub(crate) const HEADER: Field = ("header.epoch", Coding::Decimal);
pub(crate) const SEAL: Field = ("auth_tag", Coding::Hex);

/// Names of the torso channels as bits of `valid_mask`.
pub const CHANNEL_NAMES: [&str; CHANNELS] = [
    "ch0", "ch1", "ch2", "ch3", "ch4", "ch5", "ch6", "ch7", "ch8", "ch9",
];
/// Names of the [`Intent::flags`] bits, in bit order.
pub const INTENT_FLAG_NAMES: [&str; 2] = ["ambiguous", "input_invalid"];
/// Names of [`WheelState::bus_state`] codes.
pub const BUS_STATE_NAMES: [&str; 4] = BusState::NAMES;
/// Names of [`Heartbeat::state`] codes.
pub const NODE_STATE_NAMES: [&str; 4] = NodeState::NAMES;

/// Why a recorded message could not be read back.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodeError(pub String);

impl core::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for DecodeError {}

/// The recorded form of `msg`.
pub fn encode<T: Recorded>(msg: &T) -> Value {
    let mut v = serde_json::to_value(msg).unwrap_or(Value::Null);
    for (path, coding) in T::CODED {
        at_path(&mut v, path, &mut |x| *x = encode_value(x, *coding));
    }
    v
}

/// Reads a message back from its recorded form.
pub fn decode<T: Recorded>(mut v: Value) -> Result<T, DecodeError> {
    let mut err = None;
    for (path, coding) in T::CODED {
        at_path(&mut v, path, &mut |x| match decode_value(x, *coding) {
            Ok(d) => *x = d,
            Err(e) => {
                err.get_or_insert_with(|| format!("{} field {path}: {e}", T::SERVICE));
            }
        });
    }
    if let Some(e) = err {
        return Err(DecodeError(e));
    }
    serde_json::from_value(v).map_err(|e| DecodeError(format!("{}: {e}", T::SERVICE)))
}

/// The JSON Schema of the recorded form of `T`: every field with its doc comment (and so its
/// unit), the coded fields with their names.
pub fn schema<T: Recorded>() -> Value {
    let mut gen = schemars::generate::SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    let mut v = gen.root_schema_for::<T>().to_value();
    for (path, coding) in T::CODED {
        let mut at = &mut v;
        for part in path.split('.') {
            // enter array items until an object with properties
            while at.get("items").is_some() && at.get("properties").is_none() {
                at = &mut at["items"];
            }
            at = &mut at["properties"][part];
        }
        let description = at.get("description").cloned();
        let coded = |x: &mut Value| {
            let mut s = coding_schema(*coding);
            if let (Some(d), Some(obj)) = (&description, s.as_object_mut()) {
                obj.insert("description".into(), d.clone());
            }
            *x = s;
        };
        // an array of codes (channel_fault) keeps its array and codes each element
        if at.get("type") == Some(&json!("array"))
            && !matches!(coding, Coding::Hex | Coding::Text(_))
        {
            let n = at.get("minItems").cloned();
            let mut item = Value::Null;
            coded(&mut item);
            let mut arr = json!({"type": "array", "items": item});
            if let (Some(n), Some(obj)) = (n, arr.as_object_mut()) {
                obj.insert("minItems".into(), n.clone());
                obj.insert("maxItems".into(), n);
                if let Some(d) = &description {
                    obj.insert("description".into(), d.clone());
                }
            }
            *at = arr;
        } else {
            coded(at);
        }
    }
    numbers_may_be_null(&mut v);
    v
}

/// JSON has no NaN or infinity: `serde_json` writes them as `null`, and the schema says so
/// (such a message is recorded as it was, and `decode` refuses it by name).
fn numbers_may_be_null(v: &mut Value) {
    match v {
        Value::Object(o) => {
            if o.get("type") == Some(&json!("number")) {
                o.insert("type".into(), json!(["number", "null"]));
                let d = o
                    .get("description")
                    .and_then(Value::as_str)
                    .unwrap_or_default()
                    .to_string();
                o.insert(
                    "description".into(),
                    json!(format!("{d} (null: not a finite number)").trim_start()),
                );
            }
            o.values_mut().for_each(numbers_may_be_null);
        }
        Value::Array(a) => a.iter_mut().for_each(numbers_may_be_null),
        _ => {}
    }
}

fn coding_schema(c: Coding) -> Value {
    match c {
        Coding::Name(names) => json!({"anyOf": [
            {"type": "string", "enum": names},
            {"type": "string", "pattern": "^[0-9]+$", "description": "a code without a name"}
        ]}),
        Coding::Bits(names) => json!({
            "type": "array", "uniqueItems": true,
            "items": {"type": "string", "anyOf": [
                {"enum": names},
                {"pattern": "^bit[0-9]+$"}
            ]}
        }),
        Coding::Hex => json!({"type": "string", "pattern": "^([0-9a-f]{2})*$"}),
        Coding::Text(_) => json!({"type": "string"}),
        Coding::Decimal => json!({"type": "string", "pattern": "^[0-9]+$"}),
    }
}

/// Calls `f` on every value at `path`, entering arrays on the way (not at the end, where an
/// array of bytes or of codes is the value itself).
fn at_path(v: &mut Value, path: &str, f: &mut dyn FnMut(&mut Value)) {
    match path.split_once('.') {
        Some((head, rest)) => match v.get_mut(head) {
            Some(Value::Array(items)) => items.iter_mut().for_each(|i| at_path(i, rest, f)),
            Some(inner) => at_path(inner, rest, f),
            None => {}
        },
        None => {
            if let Some(x) = v.get_mut(path) {
                f(x)
            }
        }
    }
}

fn encode_value(x: &Value, c: Coding) -> Value {
    match (c, x) {
        (Coding::Name(_), Value::Array(items)) => {
            Value::Array(items.iter().map(|i| encode_value(i, c)).collect())
        }
        (Coding::Name(names), Value::Number(n)) => {
            let code = n.as_u64().unwrap_or(u64::MAX);
            match usize::try_from(code).ok().and_then(|i| names.get(i)) {
                Some(name) => json!(name),
                None => json!(code.to_string()),
            }
        }
        (Coding::Bits(names), Value::Number(n)) => {
            let bits = n.as_u64().unwrap_or(0);
            Value::Array(
                (0..64)
                    .filter(|i| bits & (1u64 << i) != 0)
                    .map(|i| match names.get(i) {
                        Some(name) => json!(name),
                        None => json!(format!("bit{i}")),
                    })
                    .collect(),
            )
        }
        (Coding::Hex, Value::Array(bytes)) => {
            let hex: String = bytes
                .iter()
                .map(|b| format!("{:02x}", b.as_u64().unwrap_or(0)))
                .collect();
            json!(hex)
        }
        (Coding::Text(_), Value::Array(bytes)) => {
            let raw: Vec<u8> = bytes
                .iter()
                .map(|b| b.as_u64().unwrap_or(0) as u8)
                .take_while(|&b| b != 0)
                .collect();
            json!(String::from_utf8_lossy(&raw))
        }
        (Coding::Decimal, Value::Number(n)) => json!(n.to_string()),
        (Coding::Decimal, Value::Array(items)) => {
            Value::Array(items.iter().map(|i| encode_value(i, c)).collect())
        }
        _ => x.clone(),
    }
}

fn decode_value(x: &Value, c: Coding) -> Result<Value, String> {
    let name_to_code = |names: &[&str], s: &str| -> Result<u64, String> {
        match names.iter().position(|n| *n == s) {
            Some(i) => Ok(i as u64),
            None => s
                .parse::<u64>()
                .map_err(|_| format!("{s:?} is none of {names:?}")),
        }
    };
    match (c, x) {
        (Coding::Name(_), Value::Array(items)) => items
            .iter()
            .map(|i| decode_value(i, c))
            .collect::<Result<Vec<_>, _>>()
            .map(Value::Array),
        (Coding::Name(names), Value::String(s)) => Ok(json!(name_to_code(names, s)?)),
        (Coding::Bits(names), Value::Array(items)) => {
            let mut bits = 0u64;
            for i in items {
                let s = i.as_str().ok_or_else(|| format!("{i} is not a bit name"))?;
                let bit = match s.strip_prefix("bit").and_then(|n| n.parse::<u64>().ok()) {
                    Some(b) => b,
                    None => name_to_code(names, s)?,
                };
                let bit = u32::try_from(bit)
                    .ok()
                    .filter(|b| *b < 64)
                    .ok_or(format!("bit {bit} out of range"))?;
                bits |= 1u64 << bit;
            }
            Ok(json!(bits))
        }
        (Coding::Hex, Value::String(s)) => {
            let bytes = (0..s.len() / 2)
                .map(|i| {
                    s.get(2 * i..2 * i + 2)
                        .and_then(|h| u8::from_str_radix(h, 16).ok())
                        .ok_or_else(|| format!("{s:?} is not hex"))
                })
                .collect::<Result<Vec<u8>, _>>()?;
            Ok(json!(bytes))
        }
        (Coding::Text(n), Value::String(s)) => {
            let mut bytes = s.as_bytes().to_vec();
            if bytes.len() > n {
                return Err(format!("{s:?} is longer than {n} bytes"));
            }
            bytes.resize(n, 0);
            Ok(json!(bytes))
        }
        (Coding::Decimal, Value::Array(items)) => items
            .iter()
            .map(|i| decode_value(i, c))
            .collect::<Result<Vec<_>, _>>()
            .map(Value::Array),
        (Coding::Decimal, Value::String(s)) => s
            .parse::<u64>()
            .map(|n| json!(n))
            .map_err(|_| format!("{s:?} is not a decimal number")),
        // the wire form itself (a code, a bit set as a number, bytes as an array): what
        // recordings made before the coded forms hold
        (Coding::Name(_) | Coding::Bits(_) | Coding::Decimal, Value::Number(_)) => Ok(x.clone()),
        (Coding::Hex | Coding::Text(_), Value::Array(_)) => Ok(x.clone()),
        _ => Err(format!("{x} is not in its recorded form")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip<T: Recorded + PartialEq>(msg: T) -> Value {
        let v = encode(&msg);
        assert_eq!(decode::<T>(v.clone()), Ok(msg), "{v}");
        v
    }

    fn header() -> Header {
        Header {
            seq: 7,
            epoch: u64::MAX - 3,
            stamp_ns: 1_000_000_123,
            origin_ns: 999,
        }
    }

    #[test]
    fn codes_read_as_names_and_come_back() {
        let v = round_trip(SafetyStatus {
            header: header(),
            state: SafetyState::Armed as u8,
            posture: Posture::Standing as u8,
            inhibit: inhibit::AWAIT_NEUTRAL | inhibit::NOT_STANDING,
            active_faults: 0,
            latched_faults: fault::CAN_BUS | 1 << 30,
            cycle_ns: 5,
            input_seq: [1, 2, 3],
            input_epoch: [u64::MAX, 0, 1],
            latch_store: LATCH_STORE_NOT_KEPT,
            auth_tag: [0xab; AUTH_TAG_LEN],
        });
        assert_eq!(v["latch_store"], json!(["not_kept"]));
        assert_eq!(v["state"], "armed");
        assert_eq!(v["posture"], "standing");
        assert_eq!(v["inhibit"], json!(["not_standing", "await_neutral"]));
        assert_eq!(v["active_faults"], json!([]));
        assert_eq!(v["latched_faults"], json!(["can_bus", "bit30"]));
        assert_eq!(v["auth_tag"], "ab".repeat(AUTH_TAG_LEN));
        // above 2^53 a JSON reader would round it
        assert_eq!(v["header"]["epoch"], (u64::MAX - 3).to_string());
        assert_eq!(v["header"]["seq"], 7);
        assert_eq!(v["input_epoch"], json!([u64::MAX.to_string(), "0", "1"]));
    }

    #[test]
    fn unknown_codes_are_kept_as_numbers() {
        let v = round_trip(Intent {
            region: 42,
            flags: INTENT_AMBIGUOUS,
            ..Default::default()
        });
        assert_eq!(
            (v["region"].clone(), v["flags"].clone()),
            (json!("42"), json!(["ambiguous"]))
        );
    }

    #[test]
    fn arrays_of_codes_and_nested_arrays() {
        let mut torso = TorsoSample {
            header: header(),
            valid_mask: 0b10_0000_0011,
            adc_status: AdcStatus::Timeout as u8,
            ..Default::default()
        };
        torso.channel_fault[3] = ChannelFault::Frozen as u8;
        torso.pressure[9] = 12.5;
        let v = round_trip(torso);
        assert_eq!(v["valid_mask"], json!(["ch0", "ch1", "ch9"]));
        assert_eq!(v["channel_fault"][3], "frozen");
        assert_eq!(v["channel_fault"][0], "none");
        assert_eq!(v["adc_status"], "timeout");
        let mut wheels = WheelState {
            bus_state: 2,
            ..Default::default()
        };
        wheels.wheel[1].drive_state = DriveState::Fault as u8;
        let v = round_trip(wheels);
        assert_eq!(v["wheel"][1]["drive_state"], "fault");
        assert_eq!(v["wheel"][0]["drive_state"], "unknown");
        assert_eq!(v["bus_state"], "error_passive");
        let hb = Heartbeat {
            node: fixed_str("safety"),
            build: fixed_str("0.1.0"),
            state: 1,
            ..Default::default()
        };
        let v = round_trip(hb);
        assert_eq!(
            (v["node"].clone(), v["build"].clone(), v["state"].clone()),
            (json!("safety"), json!("0.1.0"), json!("running"))
        );
        round_trip(Switches {
            raw_bits: 0b10_0011,
            ..Default::default()
        });
        round_trip(DriveCommand::default());
        round_trip(SimTruth::default());
        round_trip(CalibrationPrompt {
            posture: CalibrationPosture::BothEnds as u8,
            ..CalibrationPrompt::default()
        });
    }

    #[test]
    fn bad_recordings_are_named() {
        let mut v = encode(&SafetyStatus::default());
        v["state"] = json!("flying");
        let e = decode::<SafetyStatus>(v).unwrap_err().0;
        assert!(e.contains("state") && e.contains("flying"), "{e}");
        let mut v = encode(&Heartbeat::default());
        v["node"] = json!("a name far too long for it");
        assert!(decode::<Heartbeat>(v).unwrap_err().0.contains("node"));
        let mut v = encode(&DriveCommand::default());
        v["auth_tag"] = json!("zz");
        assert!(decode::<DriveCommand>(v)
            .unwrap_err()
            .0
            .contains("auth_tag"));
        let mut v = encode(&Intent::default());
        v["v_mps"] = json!("fast");
        assert!(decode::<Intent>(v).is_err());
        // a bit beyond 63 is refused, not wrapped onto bit 1
        let mut v = encode(&SafetyStatus::default());
        v["inhibit"] = json!(["bit4294967297"]);
        assert!(decode::<SafetyStatus>(v)
            .unwrap_err()
            .0
            .contains("out of range"));
        // the wire form, as recordings made before the coded forms hold it, reads as it was
        let mut v = serde_json::to_value(SafetyStatus {
            state: 2,
            inhibit: inhibit::SITTING,
            ..Default::default()
        })
        .unwrap();
        v["header"]["epoch"] = json!(7);
        let s = decode::<SafetyStatus>(v).unwrap();
        assert_eq!(
            (s.state, s.inhibit, s.header.epoch),
            (2, inhibit::SITTING, 7)
        );
    }

    /// Every leaf of every schema has a description: a viewer shows what the field is and its
    /// unit, and a coded field lists its names.
    fn leaves(v: &Value, path: String, out: &mut Vec<(String, Value)>) {
        if let Some(props) = v.get("properties").and_then(Value::as_object) {
            for (k, p) in props {
                leaves(p, format!("{path}.{k}"), out);
            }
        } else if let Some(items) = v.get("items").filter(|i| i.get("properties").is_some()) {
            leaves(items, path, out);
        } else {
            out.push((path, v.clone()));
        }
    }

    fn described<T: Recorded>() -> Vec<(String, Value)> {
        let mut out = vec![];
        leaves(&schema::<T>(), String::new(), &mut out);
        for (path, s) in &out {
            assert!(s.get("description").is_some(), "{} {path}: {s}", T::SERVICE);
        }
        out
    }

    #[test]
    fn schemas_describe_every_field() {
        let fields: std::collections::BTreeMap<_, _> =
            described::<SafetyStatus>().into_iter().collect();
        assert!(fields[".state"].to_string().contains("\"armed\""));
        assert!(fields[".latched_faults"]
            .to_string()
            .contains("\"can_bus\""));
        assert!(fields[".header.stamp_ns"]["description"]
            .as_str()
            .unwrap()
            .contains("[ns]"));
        let fields: std::collections::BTreeMap<_, _> =
            described::<WheelState>().into_iter().collect();
        assert!(fields[".wheel.drive_state"]
            .to_string()
            .contains("\"quick_stop\""));
        assert!(fields[".wheel.measured_mps"]["description"]
            .as_str()
            .unwrap()
            .contains("[m/s]"));
        let fields: std::collections::BTreeMap<_, _> =
            described::<TorsoSample>().into_iter().collect();
        assert_eq!(fields[".channel_fault"]["maxItems"], CHANNELS);
        assert!(fields[".channel_fault"]["items"]
            .to_string()
            .contains("\"open_circuit\""));
        described::<Switches>();
        described::<Intent>();
        described::<DriveCommand>();
        described::<Heartbeat>();
        described::<SimTruth>();
        described::<CalibrationPrompt>();
    }

    #[test]
    fn names_match_the_decoders() {
        for (i, n) in Region::NAMES.iter().enumerate() {
            assert_eq!(
                format!("{:?}", Region::from_u8(i as u8)).to_lowercase(),
                n.replace('_', "")
            );
        }
        for (i, n) in DriveMode::NAMES.iter().enumerate() {
            assert_eq!(
                format!("{:?}", DriveMode::from_u8(i as u8)).to_lowercase(),
                n.replace('_', "")
            );
        }
        for (i, n) in SafetyState::NAMES.iter().enumerate() {
            assert_eq!(
                format!("{:?}", SafetyState::from_u8(i as u8).unwrap()).to_lowercase(),
                n.replace('_', "")
            );
        }
        for (i, n) in DriveState::NAMES.iter().enumerate() {
            assert_eq!(
                format!("{:?}", DriveState::from_u8(i as u8)).to_lowercase(),
                n.replace('_', "")
            );
        }
        for (i, n) in CalibrationPosture::NAMES.iter().enumerate() {
            assert_eq!(
                format!("{:?}", CalibrationPosture::from_u8(i as u8)).to_lowercase(),
                n.replace('_', "")
            );
        }
        for (i, n) in Posture::NAMES.iter().enumerate() {
            assert_eq!(Posture::from_u8(i as u8).name(), *n);
        }
        for (i, n) in BusState::NAMES.iter().enumerate() {
            let s = BusState::from_u8(i as u8).unwrap();
            assert_eq!(format!("{s:?}").to_lowercase(), n.replace('_', ""));
            assert_eq!((s.name(), s.as_u8(), BusState::ALL[i]), (*n, i as u8, s));
            assert_eq!(BusState::try_from(i as u8), Ok(s));
        }
        for (i, n) in NodeState::NAMES.iter().enumerate() {
            let s = NodeState::from_u8(i as u8).unwrap();
            assert_eq!(format!("{s:?}").to_lowercase(), *n);
            assert_eq!((s.name(), s.as_u8(), NodeState::ALL[i]), (*n, i as u8, s));
            assert_eq!(NodeState::try_from(i as u8), Ok(s));
        }
        assert_eq!(BusState::from_u8(4), None);
        assert_eq!(
            NodeState::try_from(9).unwrap_err().to_string(),
            "unknown node state code 9"
        );
        assert!(BusState::ErrorPassive > BusState::ErrorWarning);
        assert_eq!(ChannelFault::NAMES[ChannelFault::Stuck as usize], "stuck");
        assert_eq!(AdcStatus::NAMES[AdcStatus::BusError as usize], "bus_error");
        assert_eq!(
            SwitchBit::NAMES[SwitchBit::BrakeEngaged as usize],
            "brake_engaged"
        );
    }
}
