//! One simulated drive: NMT slave, SDO server, PDOs, EMCY and heartbeat producer and
//! consumer (CiA 301), power state machine and velocity modes (CiA 402), gearbox and wheel.

use crate::load::{self, Load};
use crate::od::{self, index as idx, Entry, ObjectDictionary};
use crate::pdo::{self, Data, Mapping};
use crate::power::{transition, Command, PowerState};
use crate::wheel::WheelModel;
use qolo_wheelbus::cia402::{
    nmt_state, object, sdo, EMCY_BASE, HEARTBEAT_BASE, NMT_ID, NMT_PRE_OPERATIONAL, NMT_RESET,
    NMT_RESET_COMMUNICATION, NMT_START, NMT_STOP, SDO_RX_BASE, SDO_TX_BASE,
};
use qolo_wheelbus::CanFrame;

/// EMCY error code: error reset or no error (CiA 301).
pub const EMCY_NO_ERROR: u16 = 0x0000;
/// EMCY error code: generic error (CiA 301), an internal drive fault.
pub const EMCY_GENERIC: u16 = 0x1000;
/// EMCY error code: communication, generic (CiA 301): the drive was stopped or reset by NMT
/// while operating (the 0x6007 events "NMT stopped" and "reset communication").
pub const EMCY_COMMUNICATION: u16 = 0x8100;
/// EMCY error code: life guard or heartbeat error (CiA 301).
pub const EMCY_HEARTBEAT: u16 = 0x8130;
/// EMCY error code: PDO not processed due to length error (CiA 301).
pub const EMCY_PDO_LENGTH: u16 = 0x8210;
/// EMCY error code: PDO length exceeded (CiA 301).
pub const EMCY_PDO_LENGTH_EXCEEDED: u16 = 0x8220;
/// EMCY error code: RPDO timeout (CiA 301): deadline monitoring by the RPDO event timer.
pub const EMCY_RPDO_TIMEOUT: u16 = 0x8250;

/// Error register (0x1001) bits: generic error.
const ERR_GENERIC: u8 = 0x01;
/// Error register bits: communication error.
const ERR_COMMUNICATION: u8 = 0x10;

/// Communication errors that clear when the monitored message is back.
const COMM_HEARTBEAT: u8 = 1;
const COMM_RPDO_TIMEOUT: u8 = 2;
const COMM_PDO_LENGTH: u8 = 4;

/// Below this magnitude the motor stands still [velocity units] (0x606C reads 0).
const STANDSTILL_UNITS: f64 = 0.5;

/// The plant's side of the drive: what the object dictionary does not describe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    /// Time constant of the velocity loop's first-order response [s] (0: none).
    pub tau_s: f64,
    /// Deceleration of a wheel held by an engaged brake, at least [m/s^2].
    pub brake_decel_mps2: f64,
    /// Deceleration of an unpowered, unbraked wheel (rolling friction) [m/s^2].
    pub coast_decel_mps2: f64,
    /// Deceleration the motor reaches at its current limit [m/s^2]: the stops on the current
    /// or voltage limit (0x605A 3, 4, 7, 8; 0x605E 3, 4) and the stop ramps set to 0. Used
    /// without a load or without a torque limit in it; with both, the torque limit per mass
    /// gives it ([`Drive::current_limit_decel_mps2`]).
    pub current_limit_decel_mps2: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            tau_s: 0.02,
            brake_decel_mps2: 4.0,
            coast_decel_mps2: 0.5,
            current_limit_decel_mps2: 6.0,
        }
    }
}

fn approach_zero(x: f64, step: f64) -> f64 {
    if x > 0.0 {
        (x - step).max(0.0)
    } else {
        (x + step).min(0.0)
    }
}

/// A standard-id frame (ids are 11 bits here, data at most 8 bytes).
fn frame(id: u32, data: &[u8]) -> CanFrame {
    let mut f = CanFrame {
        id: id & 0x7FF,
        extended: false,
        len: data.len().min(8) as u8,
        data: [0; 8],
    };
    for (slot, b) in f.data.iter_mut().zip(data) {
        *slot = *b;
    }
    f
}

/// One simulated CiA 402 wheel drive with factory defaults.
///
/// Pure: time comes in as `now_ns`, frames go out into the caller's vector.
#[derive(Debug, Clone)]
pub struct Drive {
    node: u8,
    model: WheelModel,
    params: Params,
    master_hint: Option<u8>,
    refused: Vec<(u16, u8)>,
    od: ObjectDictionary,
    nmt: u8,
    state: PowerState,
    boot_pending: bool,
    next_heartbeat_ns: Option<u64>,
    speed_mps: f64,
    load: Load,
    torque_limited: bool,
    ramp_units: f64,
    fault_ramp: bool,
    last_controlword: u16,
    timed_out: bool,
    last_master_heartbeat_ns: Option<u64>,
    consumer_last_ns: Option<u64>,
    /// The latched fault: error code and error register bits, until a fault reset.
    fault: Option<(u16, u8)>,
    comm_errors: u8,
    error_code: u16,
    emcy: Vec<(u16, u8)>,
    rpdo: [pdo::Rpdo; pdo::COUNT],
    tpdo: [pdo::Tpdo; pdo::COUNT],
    now_ns: u64,
}

impl Drive {
    /// A drive with node id `node` (1..=127; others are clamped into it) that has just been
    /// powered: it initialises (NOT READY TO SWITCH ON, deaf to the bus), and on the first
    /// [`Drive::step`] sends its boot-up message and enters pre-operational and SWITCH ON
    /// DISABLED.
    pub fn new(node: u8, model: WheelModel) -> Drive {
        let node = node.clamp(1, 127);
        Drive {
            node,
            model,
            params: Params::default(),
            master_hint: None,
            refused: Vec::new(),
            od: ObjectDictionary::factory(node),
            nmt: nmt_state::BOOT_UP,
            state: PowerState::NotReadyToSwitchOn,
            boot_pending: true,
            next_heartbeat_ns: None,
            speed_mps: 0.0,
            load: Load::NONE,
            torque_limited: false,
            ramp_units: 0.0,
            fault_ramp: false,
            last_controlword: 0,
            timed_out: false,
            last_master_heartbeat_ns: None,
            consumer_last_ns: None,
            fault: None,
            comm_errors: 0,
            error_code: 0,
            emcy: Vec::new(),
            rpdo: Default::default(),
            tpdo: Default::default(),
            now_ns: 0,
        }
    }

    /// The node whose heartbeats [`Drive::last_master_heartbeat_ns`] reports even while
    /// 0x1016:1 names none. What the drive monitors is always 0x1016:1, as written.
    pub fn with_master_node(mut self, master: u8) -> Drive {
        self.master_hint = Some(master);
        self
    }

    /// Replaces the plant parameters.
    pub fn with_params(mut self, params: Params) -> Drive {
        self.params = params;
        self
    }

    /// The plant parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Replaces the plant parameters.
    pub fn set_params(&mut self, params: Params) {
        self.params = params;
    }

    /// Replaces the wheel's load (see [`Load`]; [`Load::NONE`], the default: a massless
    /// wheel).
    pub fn with_load(mut self, load: Load) -> Drive {
        self.load = load;
        self
    }

    /// The wheel's load: the mass on it, the motor's torque limit, the slope. The plant sets
    /// it every step; it applies from the next [`Drive::step`] and survives reboots (it is
    /// the world, not the drive).
    pub fn set_load(&mut self, load: Load) {
        self.load = load;
    }

    /// The wheel's load.
    pub fn load(&self) -> &Load {
        &self.load
    }

    /// Deceleration the motor reaches at its current limit [m/s^2], on level ground: with a
    /// load that has a torque limit, torque limit / (wheel radius * mass); else
    /// [`Params::current_limit_decel_mps2`].
    pub fn current_limit_decel_mps2(&self) -> f64 {
        self.load
            .max_motor_mps2(self.model.wheel_radius_m)
            .unwrap_or(self.params.current_limit_decel_mps2)
    }

    /// The motor was at its torque limit in the last step (statusword bit 11, internal limit
    /// active, while powered): it could not give the velocity loop what it wanted.
    pub fn torque_limited(&self) -> bool {
        self.torque_limited && self.state.powered()
    }

    /// Time constant of the velocity loop [s].
    pub fn set_tau_s(&mut self, tau_s: f64) {
        self.params.tau_s = tau_s;
    }

    /// Deceleration of an engaged brake, at least [m/s^2].
    pub fn set_brake_decel_mps2(&mut self, a: f64) {
        self.params.brake_decel_mps2 = a;
    }

    /// Refuses every SDO download to `index:sub` with 0x06090030 (value range): to test how a
    /// master handles a refused configuration.
    pub fn refuse_download(&mut self, index: u16, sub: u8) {
        if !self.refused.contains(&(index, sub)) {
            self.refused.push((index, sub));
        }
    }

    /// Commissioning: stores `value` as the value `index:sub` has after power-on and every
    /// reset (as a drive's saved parameters), and sets it now. Range-checked like a
    /// download, without the access and PDO rules; the abort code when refused. Storing the
    /// value already stored changes nothing, so the plant may call this every step.
    pub fn commission(&mut self, index: u16, sub: u8, value: u32) -> Result<(), u32> {
        let e = *self.od.entry(index, sub)?;
        let value = value & e.mask();
        od::check_range(&e, value)?;
        if e.default != value {
            self.od.set_default(index, sub, value);
            self.od.set(index, sub, value);
            self.refresh();
        }
        Ok(())
    }

    /// Commissions the RPDO1 event timer (0x1400:5) [ms]: while operation is enabled, no
    /// RPDO1 for that long (after a first one) is lost communication (EMCY 0x8250 and the
    /// 0x6007 reaction). 0: off, the factory value.
    pub fn commission_rpdo_deadline_ms(&mut self, ms: u16) {
        let _ = self.commission(object::RPDO_COMM, 5, u32::from(ms));
    }

    /// The node id.
    pub fn node(&self) -> u8 {
        self.node
    }

    /// The gearbox and wheel.
    pub fn model(&self) -> WheelModel {
        self.model
    }

    /// Ground speed of the wheel [m/s].
    pub fn speed_mps(&self) -> f64 {
        self.speed_mps
    }

    /// Sets the wheel's ground speed [m/s] (a blocked wheel; the plant's brakes). Not finite:
    /// 0.
    pub fn set_speed_mps(&mut self, v: f64) {
        self.speed_mps = if v.is_finite() { v } else { 0.0 };
    }

    /// The power state.
    pub fn state(&self) -> PowerState {
        self.state
    }

    /// The NMT state (heartbeat byte): 0x7F pre-operational, 0x05 operational, 0x04
    /// stopped; 0x00 while initialising.
    pub fn nmt(&self) -> u8 {
        self.nmt
    }

    /// Modes of operation display (0x6061): 0 none, 3 pv, 9 csv.
    pub fn mode(&self) -> i8 {
        self.od.get_i64(object::MODE_DISPLAY, 0) as i8
    }

    /// The statusword (0x6041).
    pub fn statusword(&self) -> u16 {
        self.od.get(object::STATUSWORD, 0).unwrap_or(0) as u16
    }

    /// The target velocity (0x60FF) [velocity units].
    pub fn target_units(&self) -> i32 {
        self.od.get_i64(object::TARGET_VELOCITY, 0) as i32
    }

    /// The raw value of `index:sub` (the low bytes of its size), None where it does not
    /// exist. Peeks at the dictionary without SDO access rules.
    pub fn read(&self, index: u16, sub: u8) -> Option<u32> {
        self.od.get(index, sub)
    }

    /// The object dictionary.
    pub fn object_dictionary(&self) -> &ObjectDictionary {
        &self.od
    }

    /// When the master's last heartbeat arrived: the producer 0x1016:1 names, or the one of
    /// [`Drive::with_master_node`].
    pub fn last_master_heartbeat_ns(&self) -> Option<u64> {
        self.last_master_heartbeat_ns
    }

    /// The drive stopped by itself because the master fell silent (heartbeat or RPDO
    /// deadline): latched until a fault reset, a new start (shutdown from SWITCH ON
    /// DISABLED) or a reset.
    pub fn timed_out(&self) -> bool {
        self.timed_out
    }

    /// The error register (0x1001).
    pub fn error_register(&self) -> u8 {
        let mut r = self.fault.map(|(_, bits)| bits).unwrap_or(0);
        if self.comm_errors != 0 {
            r |= ERR_GENERIC | ERR_COMMUNICATION;
        }
        r
    }

    /// An internal drive fault (overcurrent, encoder...): EMCY 0x1000, fault reaction, FAULT.
    pub fn inject_fault(&mut self) {
        self.raise_fault(EMCY_GENERIC, ERR_GENERIC, true);
    }

    /// A power glitch: dictionary and state as at power-on (the commissioned values kept),
    /// the wheel keeps rolling; the boot-up message goes out on the next step.
    pub fn reboot(&mut self) {
        self.reset_application();
        self.state = PowerState::NotReadyToSwitchOn;
        self.nmt = nmt_state::BOOT_UP;
        self.boot_pending = true;
        self.next_heartbeat_ns = None;
        self.refresh();
    }

    // ---------------------------------------------------------------- frames in

    /// Handles one frame from the bus; answers (SDO, synchronous TPDOs, EMCY, boot-up after
    /// an NMT reset) go to `out`. Extended frames, frames longer than 8 bytes, and frames of
    /// the wrong length for their service are ignored.
    pub fn on_frame(&mut self, f: &CanFrame, now_ns: u64, out: &mut Vec<CanFrame>) {
        self.now_ns = now_ns;
        if self.boot_pending || f.extended || f.len > 8 {
            return;
        }
        let data = f.payload();
        let byte = |i: usize| data.get(i).copied().unwrap_or(0);
        if f.id == NMT_ID {
            let node = byte(1);
            if f.len == 2 && (node == 0 || node == self.node) {
                self.on_nmt(byte(0), out);
            }
        }
        if f.id == SDO_RX_BASE + u32::from(self.node)
            && f.len == 8
            && self.nmt != nmt_state::STOPPED
        {
            self.on_sdo(data, out);
        }
        if (HEARTBEAT_BASE + 1..=HEARTBEAT_BASE + 127).contains(&f.id) && f.len == 1 {
            self.on_heartbeat((f.id - HEARTBEAT_BASE) as u8, byte(0), now_ns);
        }
        if self.nmt == nmt_state::OPERATIONAL {
            let sync_id = self.od.get(object::COB_ID_SYNC, 0).unwrap_or(0x80) & 0x7FF;
            if f.id == sync_id && f.len == 0 {
                self.on_sync(out);
            }
            self.on_rpdo(f.id, data);
        }
        self.flush_emcy(out);
    }

    fn on_nmt(&mut self, command: u8, out: &mut Vec<CanFrame>) {
        match command {
            NMT_START if self.nmt != nmt_state::OPERATIONAL => {
                self.nmt = nmt_state::OPERATIONAL;
                // event-driven TPDOs go out once, RPDO deadlines start over
                self.rpdo = Default::default();
                self.tpdo = Default::default();
            }
            NMT_STOP => {
                self.nmt = nmt_state::STOPPED;
                if self.state.powered() {
                    self.connection_lost(EMCY_COMMUNICATION, true, false);
                }
            }
            NMT_PRE_OPERATIONAL => self.nmt = nmt_state::PRE_OPERATIONAL,
            NMT_RESET => {
                self.reset_application();
                self.boot(out);
            }
            NMT_RESET_COMMUNICATION => {
                let was_powered = self.state.powered();
                self.reset_communication();
                self.boot(out);
                if was_powered {
                    self.connection_lost(EMCY_COMMUNICATION, true, false);
                }
            }
            _ => {}
        }
    }

    fn on_heartbeat(&mut self, node: u8, state: u8, now_ns: u64) {
        let consumer = self.consumer();
        if self.master_hint == Some(node) || consumer.is_some_and(|(n, _)| n == node) {
            self.last_master_heartbeat_ns = Some(now_ns);
        }
        if consumer.is_some_and(|(n, _)| n == node) {
            if state == nmt_state::BOOT_UP {
                // the master restarted: monitoring starts again with its first heartbeat
                self.consumer_last_ns = None;
            } else {
                self.consumer_last_ns = Some(now_ns);
                self.clear_comm(COMM_HEARTBEAT);
            }
        }
    }

    /// The consumer heartbeat entry 0x1016:1 when it is in use: producer node and time [ms].
    fn consumer(&self) -> Option<(u8, u64)> {
        let v = self.od.get(object::CONSUMER_HEARTBEAT, 1).unwrap_or(0);
        let node = ((v >> 16) & 0xFF) as u8;
        let ms = u64::from(v & 0xFFFF);
        ((1..=127).contains(&node) && ms > 0).then_some((node, ms))
    }

    fn on_sdo(&mut self, d: &[u8], out: &mut Vec<CanFrame>) {
        let b = |i: usize| d.get(i).copied().unwrap_or(0);
        let command = b(0);
        let index = u16::from_le_bytes([b(1), b(2)]);
        let sub = b(3);
        let data = u32::from_le_bytes([b(4), b(5), b(6), b(7)]);
        let reply = match command >> 5 {
            // initiate download
            1 => self
                .sdo_download(command, index, sub, data)
                .map(|()| (0x60, 0)),
            // initiate upload
            2 => self.sdo_upload(index, sub),
            // abort from the client: an unconfirmed service, never answered
            4 => return,
            // segments (no transfer is in progress: expedited only) and block transfers
            _ => Err(sdo::ABORT_COMMAND),
        };
        let (c, v) = reply.unwrap_or_else(|code| (sdo::ABORT, code));
        let i = index.to_le_bytes();
        let v = v.to_le_bytes();
        out.push(frame(
            SDO_TX_BASE + u32::from(self.node),
            &[c, i[0], i[1], sub, v[0], v[1], v[2], v[3]],
        ));
    }

    fn sdo_download(&mut self, command: u8, index: u16, sub: u8, data: u32) -> Result<(), u32> {
        if command & 0x02 == 0 {
            // a segmented transfer: not supported
            return Err(sdo::ABORT_COMMAND);
        }
        let e = *self.od.entry(index, sub)?;
        if !e.access.writable() {
            return Err(sdo::ABORT_READ_ONLY);
        }
        if command & 0x01 != 0 && 4 - ((command >> 2) & 0x3) != e.size {
            return Err(sdo::ABORT_LENGTH);
        }
        if self.refused.contains(&(index, sub)) {
            return Err(sdo::ABORT_RANGE);
        }
        self.write(&e, data & e.mask())
    }

    fn sdo_upload(&self, index: u16, sub: u8) -> Result<(u8, u32), u32> {
        let e = self.od.entry(index, sub)?;
        if !e.access.readable() {
            return Err(sdo::ABORT_WRITE_ONLY);
        }
        Ok((0x43 | ((4 - e.size.clamp(1, 4)) << 2), e.value))
    }

    fn on_sync(&mut self, out: &mut Vec<CanFrame>) {
        // synchronous RPDOs received since the last SYNC are actuated now
        for n in 0..pdo::COUNT {
            let pending = self.rpdo.get_mut(n).and_then(|r| r.pending.take());
            if let Some(d) = pending {
                let m = Mapping::read(&self.od, object::RPDO_MAP + n as u16);
                if usize::from(d.len) == m.bytes() {
                    self.apply_rpdo(&m, d.as_slice());
                }
            }
        }
        self.refresh();
        for n in 0..pdo::COUNT {
            let comm = object::TPDO_COMM + n as u16;
            let cob = self.od.get(comm, 1).unwrap_or(pdo::COB_INVALID);
            let kind = self.od.get(comm, 2).unwrap_or(0xFF);
            if !pdo::valid(cob) || kind > 240 {
                continue;
            }
            let d = pdo::pack(
                &self.od,
                &Mapping::read(&self.od, object::TPDO_MAP + n as u16),
            );
            let now = self.now_ns;
            let Some(rt) = self.tpdo.get_mut(n) else {
                continue;
            };
            let send = if kind == 0 {
                // acyclic synchronous: on the SYNC after a change
                rt.last.map(|(l, _)| l) != Some(d)
            } else {
                rt.syncs = rt.syncs.saturating_add(1);
                if u32::from(rt.syncs) >= kind {
                    rt.syncs = 0;
                    true
                } else {
                    false
                }
            };
            if send {
                rt.last = Some((d, now));
                out.push(frame(cob, d.as_slice()));
            }
        }
    }

    fn on_rpdo(&mut self, id: u32, data: &[u8]) {
        for n in 0..pdo::COUNT {
            let comm = object::RPDO_COMM + n as u16;
            let cob = self.od.get(comm, 1).unwrap_or(pdo::COB_INVALID);
            if !pdo::valid(cob) || cob & 0x7FF != id {
                continue;
            }
            let m = Mapping::read(&self.od, object::RPDO_MAP + n as u16);
            if data.len() != m.bytes() {
                let code = if data.len() < m.bytes() {
                    EMCY_PDO_LENGTH
                } else {
                    EMCY_PDO_LENGTH_EXCEEDED
                };
                self.raise_comm(COMM_PDO_LENGTH, code);
                continue;
            }
            self.clear_comm(COMM_PDO_LENGTH | COMM_RPDO_TIMEOUT);
            let synchronous = self.od.get(comm, 2).unwrap_or(0xFF) <= 240;
            let now = self.now_ns;
            if let Some(rt) = self.rpdo.get_mut(n) {
                rt.last_rx_ns = Some(now);
                if synchronous {
                    rt.pending = Some(Data::from_slice(data));
                }
            }
            if !synchronous {
                self.apply_rpdo(&m, data);
            }
        }
    }

    fn apply_rpdo(&mut self, m: &Mapping, data: &[u8]) {
        for (index, sub, value) in pdo::unpack(m, data) {
            if let Ok(e) = self.od.entry(index, sub).copied() {
                // a value out of range is not taken
                let _ = self.write(&e, value & e.mask());
            }
        }
    }

    // ---------------------------------------------------------------- writes

    /// A write through SDO or an RPDO: value range, the PDO rules, then the value and what
    /// it sets off.
    fn write(&mut self, e: &Entry, value: u32) -> Result<(), u32> {
        od::check_range(e, value)?;
        self.check_state_rules(e, value)?;
        self.od.set(e.index, e.sub, value);
        self.after_write(e.index, e.sub, value);
        Ok(())
    }

    fn check_state_rules(&self, e: &Entry, value: u32) -> Result<(), u32> {
        match (e.index, e.sub) {
            (0x1400..=0x1403 | 0x1800..=0x1803, 1) | (idx::COB_ID_EMCY, 0) => {
                check_cob_id(e.value, value)
            }
            // the inhibit time shall not change while the PDO exists
            (0x1800..=0x1803, 3) if value != e.value && self.pdo_valid(e.index) => {
                Err(sdo::ABORT_DEVICE_STATE)
            }
            (0x1600..=0x1603 | 0x1A00..=0x1A03, 0) => self.check_mapping_count(e.index, value),
            (0x1600..=0x1603 | 0x1A00..=0x1A03, 1..=8) => self.check_mapping_entry(e.index, value),
            _ => Ok(()),
        }
    }

    /// The PDO whose communication (0x14xx/0x18xx) or mapping (0x16xx/0x1Axx) object this
    /// is exists.
    fn pdo_valid(&self, index: u16) -> bool {
        let comm = if matches!(index, 0x1600..=0x17FF | 0x1A00..=0x1BFF) {
            index - 0x200
        } else {
            index
        };
        pdo::valid(self.od.get(comm, 1).unwrap_or(pdo::COB_INVALID))
    }

    /// CiA 301 step 4 of a mapping change: sub 0 = the number of entries, each of them
    /// valid, together at most 64 bits; only while the PDO does not exist.
    fn check_mapping_count(&self, map: u16, count: u32) -> Result<(), u32> {
        if self.pdo_valid(map) {
            return Err(sdo::ABORT_DEVICE_STATE);
        }
        let rpdo = map < object::TPDO_MAP;
        let mut bits = 0u32;
        for sub in 1..=count.min(8) as u8 {
            let v = self.od.get(map, sub).unwrap_or(0);
            if v == 0 {
                return Err(sdo::ABORT_NOT_MAPPABLE);
            }
            self.check_mappable(v, rpdo)?;
            bits += v & 0xFF;
        }
        if bits > 64 {
            return Err(sdo::ABORT_PDO_LENGTH);
        }
        Ok(())
    }

    /// CiA 301 step 3: an entry may be written only while the PDO does not exist and its
    /// mapping is disabled (sub 0 = 0), and must name a mappable object with its length.
    fn check_mapping_entry(&self, map: u16, v: u32) -> Result<(), u32> {
        if self.pdo_valid(map) || self.od.get(map, 0).unwrap_or(0) != 0 {
            return Err(sdo::ABORT_DEVICE_STATE);
        }
        if v == 0 {
            return Ok(());
        }
        self.check_mappable(v, map < object::TPDO_MAP)
    }

    fn check_mappable(&self, v: u32, rpdo: bool) -> Result<(), u32> {
        let (index, sub, bits) = ((v >> 16) as u16, (v >> 8) as u8, v as u8);
        let e = self
            .od
            .entry(index, sub)
            .map_err(|_| sdo::ABORT_NO_OBJECT)?;
        let direction = if rpdo {
            e.access.writable()
        } else {
            e.access.readable()
        };
        if !e.mappable || !direction || u32::from(bits) != u32::from(e.size) * 8 {
            return Err(sdo::ABORT_NOT_MAPPABLE);
        }
        Ok(())
    }

    fn after_write(&mut self, index: u16, sub: u8, value: u32) {
        match (index, sub) {
            (object::CONTROLWORD, 0) => self.run_controlword(value as u16),
            (object::MODE_OF_OPERATION, 0) => self.od.set(object::MODE_DISPLAY, 0, value),
            (object::PRODUCER_HEARTBEAT, 0) => {
                self.next_heartbeat_ns =
                    (value > 0).then(|| self.now_ns + u64::from(value) * 1_000_000);
            }
            (object::CONSUMER_HEARTBEAT, 1) => self.consumer_last_ns = None,
            (0x1400..=0x1403 | 0x1600..=0x1603, _) => {
                if let Some(r) = self.rpdo.get_mut(usize::from(index & 0x3)) {
                    *r = pdo::Rpdo::default();
                }
            }
            (0x1800..=0x1803 | 0x1A00..=0x1A03, _) => {
                if let Some(t) = self.tpdo.get_mut(usize::from(index & 0x3)) {
                    *t = pdo::Tpdo::default();
                }
            }
            _ => {}
        }
        self.refresh();
    }

    // ---------------------------------------------------------------- power state machine

    fn run_controlword(&mut self, cw: u16) {
        let rising_reset = cw & 0x0080 != 0 && self.last_controlword & 0x0080 == 0;
        self.last_controlword = cw;
        if self.state == PowerState::Fault {
            if rising_reset {
                self.fault_reset();
            }
            return;
        }
        let Some(command) = Command::from_controlword(cw) else {
            return;
        };
        let option = self.od.get_i64(object::QUICK_STOP_OPTION, 0) as i16;
        if let Some((next, number)) = transition(self.state, command, option) {
            if next == PowerState::OperationEnabled {
                // bumpless: the ramp starts where the motor is
                self.ramp_units = self.model.mps_to_units(self.speed_mps);
            }
            if number == 2 {
                self.timed_out = false;
            }
            self.state = next;
        }
    }

    /// Transition 15.
    fn fault_reset(&mut self) {
        self.state = PowerState::SwitchOnDisabled;
        self.fault = None;
        self.timed_out = false;
        if self.error_register() == 0 {
            self.error_code = 0;
        }
        self.queue_emcy(EMCY_NO_ERROR);
    }

    /// Transition 13: a fault, from any state but the fault states.
    fn raise_fault(&mut self, code: u16, bits: u8, emit: bool) {
        if matches!(
            self.state,
            PowerState::Fault | PowerState::FaultReactionActive
        ) {
            return;
        }
        self.fault = Some((code, bits | ERR_GENERIC));
        self.error_code = code;
        self.fault_ramp = self.state.powered();
        self.state = PowerState::FaultReactionActive;
        if emit {
            self.queue_emcy(code);
        }
        self.refresh();
    }

    /// A communication error that clears by itself when the message is back: error register
    /// and EMCY once.
    fn raise_comm(&mut self, flag: u8, code: u16) {
        if self.comm_errors & flag == 0 {
            self.comm_errors |= flag;
            self.error_code = code;
            self.queue_emcy(code);
        }
    }

    fn clear_comm(&mut self, flags: u8) {
        if self.comm_errors & flags != 0 {
            self.comm_errors &= !flags;
            if self.error_register() == 0 {
                self.error_code = 0;
                self.queue_emcy(EMCY_NO_ERROR);
            }
        }
    }

    /// The 0x6007 reaction to a lost connection (heartbeat, RPDO deadline, NMT stop or reset
    /// communication) while the motor is powered.
    fn connection_lost(&mut self, code: u16, emit: bool, master_silent: bool) {
        if !self.state.powered() {
            return;
        }
        match self.od.get_i64(object::ABORT_CONNECTION_OPTION, 0) {
            1 => self.raise_fault(code, ERR_GENERIC | ERR_COMMUNICATION, emit),
            // disable voltage command (transitions 9, 12): the motor coasts
            2 => self.state = PowerState::SwitchOnDisabled,
            // quick stop command (transition 11)
            3 => {
                if self.state == PowerState::OperationEnabled {
                    self.state = PowerState::QuickStopActive;
                }
            }
            _ => return,
        }
        if master_silent {
            self.timed_out = true;
        }
    }

    // ---------------------------------------------------------------- resets

    fn reset_communication(&mut self) {
        self.od.restore(0x1000, 0x1FFF);
        self.rpdo = Default::default();
        self.tpdo = Default::default();
        self.consumer_last_ns = None;
        self.nmt = nmt_state::PRE_OPERATIONAL;
        self.refresh();
    }

    /// Reset node: the whole dictionary, the power state (transitions 0 and 1) and the
    /// errors; then reset communication.
    fn reset_application(&mut self) {
        self.od.restore(0x0000, 0xFFFF);
        self.state = PowerState::SwitchOnDisabled;
        self.last_controlword = 0;
        self.ramp_units = 0.0;
        self.fault_ramp = false;
        self.timed_out = false;
        self.fault = None;
        self.comm_errors = 0;
        self.error_code = 0;
        self.emcy.clear();
        self.reset_communication();
    }

    /// Boot-up message, pre-operational, heartbeat from now.
    fn boot(&mut self, out: &mut Vec<CanFrame>) {
        self.nmt = nmt_state::PRE_OPERATIONAL;
        let ms = u64::from(self.od.get(object::PRODUCER_HEARTBEAT, 0).unwrap_or(0));
        self.next_heartbeat_ns = (ms > 0).then(|| self.now_ns + ms * 1_000_000);
        out.push(frame(
            HEARTBEAT_BASE + u32::from(self.node),
            &[nmt_state::BOOT_UP],
        ));
    }

    // ---------------------------------------------------------------- time

    /// Advances the drive by `dt_s` to `now_ns`: boot-up after power-on, the consumer
    /// heartbeat and RPDO deadlines, the motor and wheel, the automatic transitions, then
    /// EMCY, heartbeat and event-driven TPDOs as due. `brake_engaged`: the wheel's brake
    /// decelerates it at least at [`Params::brake_decel_mps2`] (with a load: holds it up to
    /// that against the slope). The wheel moves under its [`Load`].
    pub fn step(&mut self, dt_s: f64, now_ns: u64, brake_engaged: bool, out: &mut Vec<CanFrame>) {
        self.now_ns = now_ns;
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        if self.boot_pending {
            self.boot_pending = false;
            // transition 1: initialised
            self.state = PowerState::SwitchOnDisabled;
            self.boot(out);
        }
        self.monitor(now_ns);
        self.move_wheel(dt, brake_engaged);
        self.automatic_transitions();
        self.refresh();
        self.flush_emcy(out);
        self.produce_heartbeat(now_ns, out);
        self.event_tpdos(now_ns, out);
    }

    fn monitor(&mut self, now_ns: u64) {
        if let (Some((_, ms)), Some(t)) = (self.consumer(), self.consumer_last_ns) {
            if now_ns.saturating_sub(t) > ms * 1_000_000 {
                // once; monitoring starts again with the next heartbeat
                self.consumer_last_ns = None;
                self.raise_comm(COMM_HEARTBEAT, EMCY_HEARTBEAT);
                self.connection_lost(EMCY_HEARTBEAT, false, true);
            }
        }
        if self.nmt != nmt_state::OPERATIONAL || !self.state.powered() {
            return;
        }
        for n in 0..pdo::COUNT {
            let comm = object::RPDO_COMM + n as u16;
            let timer_ms = u64::from(self.od.get(comm, 5).unwrap_or(0));
            let cob = self.od.get(comm, 1).unwrap_or(pdo::COB_INVALID);
            let Some(rt) = self.rpdo.get_mut(n) else {
                continue;
            };
            let expired = rt
                .last_rx_ns
                .is_some_and(|t| now_ns.saturating_sub(t) > timer_ms * 1_000_000);
            if timer_ms > 0 && pdo::valid(cob) && expired {
                rt.last_rx_ns = None;
                self.raise_comm(COMM_RPDO_TIMEOUT, EMCY_RPDO_TIMEOUT);
                self.connection_lost(EMCY_RPDO_TIMEOUT, false, true);
            }
        }
    }

    /// A stop ramp's deceleration [m/s^2] from a ramp object (0: the current limit).
    fn ramp_decel(&self, index: u16) -> f64 {
        let units = f64::from(self.od.get(index, 0).unwrap_or(0));
        if units > 0.0 {
            self.model.units_to_mps(units)
        } else {
            self.current_limit_decel_mps2()
        }
    }

    /// The quick stop's deceleration per 0x605A; None: the drive function is disabled, the
    /// motor coasts.
    fn quick_stop_decel(&self) -> Option<f64> {
        match self.od.get_i64(object::QUICK_STOP_OPTION, 0) {
            0 => None,
            1 | 5 => Some(self.ramp_decel(object::PROFILE_DECELERATION)),
            2 | 6 => Some(self.ramp_decel(object::QUICK_STOP_DECELERATION)),
            _ => Some(self.current_limit_decel_mps2()),
        }
    }

    /// The fault reaction's deceleration per 0x605E; None: coast.
    fn fault_decel(&self) -> Option<f64> {
        match self.od.get_i64(idx::FAULT_REACTION_OPTION, 0) {
            0 => None,
            1 => Some(self.ramp_decel(object::PROFILE_DECELERATION)),
            2 => Some(self.ramp_decel(object::QUICK_STOP_DECELERATION)),
            _ => Some(self.current_limit_decel_mps2()),
        }
    }

    /// The velocity limit [units]: 0x607F, and 0x6080 (rpm) in units.
    fn limit_units(&self) -> f64 {
        let profile = f64::from(self.od.get(object::MAX_PROFILE_VELOCITY, 0).unwrap_or(0));
        let motor_rpm = f64::from(self.od.get(object::MAX_MOTOR_SPEED, 0).unwrap_or(0));
        let motor = if self.model.rpm_per_unit > 0.0 {
            motor_rpm / self.model.rpm_per_unit
        } else {
            profile
        };
        profile.min(motor).max(0.0)
    }

    /// What the velocity loop is asked for [units]: the limited target in OPERATION ENABLED
    /// with a velocity mode, zero otherwise.
    fn demand_units(&self) -> f64 {
        if self.state != PowerState::OperationEnabled || !matches!(self.mode(), 3 | 9) {
            return 0.0;
        }
        let limit = self.limit_units();
        (self.od.get_i64(object::TARGET_VELOCITY, 0) as f64).clamp(-limit, limit)
    }

    /// The wheel over `dt`: the velocity loop (OPERATION ENABLED) or the stop ramp (QUICK
    /// STOP ACTIVE, the fault reaction) says what speed the motor wants, the load limits
    /// what it gets (torque against mass and slope); unpowered, the wheel coasts on its
    /// friction and rolls under the slope; an engaged brake holds it back.
    fn move_wheel(&mut self, dt: f64, brake_engaged: bool) {
        let v = self.speed_mps;
        let stop = |a: Option<f64>| a.map(|a| approach_zero(v, a.max(0.0) * dt));
        let wanted = match self.state {
            PowerState::OperationEnabled => Some(self.follow(dt)),
            PowerState::QuickStopActive => stop(self.quick_stop_decel()),
            PowerState::FaultReactionActive if self.fault_ramp => stop(self.fault_decel()),
            _ => None,
        };
        let (driven, limited) = match wanted {
            Some(w) => self.load.powered(v, w, dt, self.model.wheel_radius_m),
            None => (
                self.load.unpowered(v, self.params.coast_decel_mps2, dt),
                false,
            ),
        };
        self.torque_limited = limited;
        let v1 = if brake_engaged {
            load::braked(
                driven,
                self.load.unpowered(v, self.params.brake_decel_mps2, dt),
            )
        } else {
            driven
        };
        self.speed_mps = if v1.is_finite() { v1 } else { 0.0 };
        if self.state != PowerState::OperationEnabled {
            self.ramp_units = self.model.mps_to_units(self.speed_mps);
        }
    }

    /// OPERATION ENABLED: the ramp (0x6083 speeding up, 0x6084 slowing down, 0 = no limit)
    /// moves towards the demand, the motor follows the ramp with the first-order response.
    fn follow(&mut self, dt: f64) -> f64 {
        let target = self.demand_units();
        let r = self.ramp_units;
        let speeding_up = r * target >= 0.0 && target.abs() > r.abs();
        let rate = f64::from(
            self.od
                .get(
                    if speeding_up {
                        object::PROFILE_ACCELERATION
                    } else {
                        object::PROFILE_DECELERATION
                    },
                    0,
                )
                .unwrap_or(0),
        );
        self.ramp_units = if rate > 0.0 {
            let step = rate * dt;
            r + (target - r).clamp(-step, step)
        } else {
            target
        };
        let demand = self.model.units_to_mps(self.ramp_units);
        let k = if self.params.tau_s > 0.0 {
            (dt / self.params.tau_s).min(1.0)
        } else {
            1.0
        };
        self.speed_mps + k * (demand - self.speed_mps)
    }

    fn standstill(&self) -> bool {
        self.model.mps_to_units(self.speed_mps).abs() < STANDSTILL_UNITS
    }

    fn automatic_transitions(&mut self) {
        match self.state {
            PowerState::NotReadyToSwitchOn => self.state = PowerState::SwitchOnDisabled,
            // transition 12 after the stop, for the options that do not stay
            PowerState::QuickStopActive => {
                let option = self.od.get_i64(object::QUICK_STOP_OPTION, 0);
                if option == 0 || ((1..=4).contains(&option) && self.standstill()) {
                    self.state = PowerState::SwitchOnDisabled;
                }
            }
            // transition 14: the reaction is over
            PowerState::FaultReactionActive
                if !self.fault_ramp || self.fault_decel().is_none() || self.standstill() =>
            {
                self.state = PowerState::Fault;
            }
            _ => {}
        }
    }

    /// The statusword: the state's bits, 4 voltage enabled, 9 remote, 10 target reached, 11
    /// internal limit active (the target beyond the velocity limit, or the motor at its
    /// torque limit), 12 (pv: speed zero; csv: target velocity followed).
    fn compute_statusword(&self) -> u16 {
        let mut sw = self.state.state_bits();
        let voltage = match self.state {
            PowerState::SwitchedOn | PowerState::OperationEnabled | PowerState::QuickStopActive => {
                true
            }
            PowerState::FaultReactionActive => self.fault_ramp,
            _ => false,
        };
        if voltage {
            sw |= 1 << 4;
        }
        sw |= 1 << 9;
        let actual = self.model.mps_to_units(self.speed_mps);
        let window = f64::from(self.od.get(idx::VELOCITY_WINDOW, 0).unwrap_or(0));
        let enabled = self.state == PowerState::OperationEnabled;
        let target = if enabled { self.demand_units() } else { 0.0 };
        if (actual - target).abs() <= window {
            sw |= 1 << 10;
        }
        let raw_target = self.od.get_i64(object::TARGET_VELOCITY, 0) as f64;
        if enabled && matches!(self.mode(), 3 | 9) && raw_target.abs() > self.limit_units() {
            sw |= 1 << 11;
        }
        if self.torque_limited() {
            sw |= 1 << 11;
        }
        match self.mode() {
            3 if actual.abs() <= window => sw |= 1 << 12,
            9 if enabled => sw |= 1 << 12,
            _ => {}
        }
        sw
    }

    /// The values the drive produces, into the dictionary.
    fn refresh(&mut self) {
        let sw = self.compute_statusword();
        self.od.set(object::STATUSWORD, 0, u32::from(sw));
        let units = self
            .model
            .mps_to_units(self.speed_mps)
            .round()
            .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32;
        self.od.set(object::VELOCITY_ACTUAL, 0, units as u32);
        self.od
            .set(object::ERROR_CODE, 0, u32::from(self.error_code));
        self.od
            .set(object::ERROR_REGISTER, 0, u32::from(self.error_register()));
    }

    // ---------------------------------------------------------------- frames out

    fn queue_emcy(&mut self, code: u16) {
        let register = self.error_register();
        self.emcy.push((code, register));
    }

    /// EMCY is not sent while stopped or while its COB-ID is invalid.
    fn flush_emcy(&mut self, out: &mut Vec<CanFrame>) {
        let cob = self
            .od
            .get(idx::COB_ID_EMCY, 0)
            .unwrap_or(EMCY_BASE + u32::from(self.node));
        if self.nmt == nmt_state::STOPPED || self.boot_pending || !pdo::valid(cob) {
            self.emcy.clear();
            return;
        }
        for (code, register) in self.emcy.drain(..) {
            let c = code.to_le_bytes();
            out.push(frame(cob, &[c[0], c[1], register, 0, 0, 0, 0, 0]));
        }
    }

    fn produce_heartbeat(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) {
        let period = u64::from(self.od.get(object::PRODUCER_HEARTBEAT, 0).unwrap_or(0)) * 1_000_000;
        if period == 0 {
            self.next_heartbeat_ns = None;
            return;
        }
        match self.next_heartbeat_ns {
            None => self.next_heartbeat_ns = Some(now_ns + period),
            Some(due) if now_ns >= due => {
                out.push(frame(HEARTBEAT_BASE + u32::from(self.node), &[self.nmt]));
                self.next_heartbeat_ns = Some(if now_ns - due >= period {
                    now_ns + period
                } else {
                    due + period
                });
            }
            Some(_) => {}
        }
    }

    /// Event-driven TPDOs (0xFE, 0xFF): when a mapped value changed, and on the event timer;
    /// never closer together than the inhibit time.
    fn event_tpdos(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) {
        if self.nmt != nmt_state::OPERATIONAL {
            return;
        }
        for n in 0..pdo::COUNT {
            let comm = object::TPDO_COMM + n as u16;
            let cob = self.od.get(comm, 1).unwrap_or(pdo::COB_INVALID);
            if !pdo::valid(cob) || self.od.get(comm, 2).unwrap_or(0) < 0xFE {
                continue;
            }
            let inhibit_ns = u64::from(self.od.get(comm, 3).unwrap_or(0)) * 100_000;
            let timer_ns = u64::from(self.od.get(comm, 5).unwrap_or(0)) * 1_000_000;
            let d = pdo::pack(
                &self.od,
                &Mapping::read(&self.od, object::TPDO_MAP + n as u16),
            );
            let Some(rt) = self.tpdo.get_mut(n) else {
                continue;
            };
            let (due, inhibited) = match rt.last {
                None => (true, false),
                Some((last, at)) => {
                    let since = now_ns.saturating_sub(at);
                    (
                        last != d || (timer_ns > 0 && since >= timer_ns),
                        since < inhibit_ns,
                    )
                }
            };
            if due && !inhibited {
                rt.last = Some((d, now_ns));
                out.push(frame(cob, d.as_slice()));
            }
        }
    }
}

/// CiA 301 COB-ID rules for PDOs and EMCY: bits 0-29 do not change while the object exists
/// (bit 31 clear; 0x08000022 here), 11-bit ids only, and no restricted id for a valid one.
fn check_cob_id(old: u32, new: u32) -> Result<(), u32> {
    if pdo::valid(old) && pdo::valid(new) && old & 0x3FFF_FFFF != new & 0x3FFF_FFFF {
        return Err(sdo::ABORT_DEVICE_STATE);
    }
    if new & 0x3FFF_F800 != 0 {
        return Err(sdo::ABORT_RANGE);
    }
    if pdo::valid(new) && od::restricted_can_id(new & 0x7FF) {
        return Err(sdo::ABORT_RANGE);
    }
    Ok(())
}
