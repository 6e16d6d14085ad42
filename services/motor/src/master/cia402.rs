//! The CiA 402 master: brings each drive from power-on (or from whatever state it is in) to a
//! known configuration, then drives the CiA 402 power state machine with RPDO1 and SYNC.
//!
//! Start-up, per drive: NMT reset node, wait for the boot-up message, then one SDO at a time
//! the plan of [`plan`]: the PDOs it uses mapped in the order CiA 301 asks (make the PDO
//! invalid, mapping count 0, entries, count, transmission type, valid again), the unused TPDOs
//! off, mode, heartbeats, ramps and speed limit; then the mapping and mode read back. A drive
//! that refuses a step stays refused, not started, until it boots again: no reset loop.

use super::{Master, Profile};
use crate::gate::{Gate, Limits, Refused, Row, Table};
use crate::kinematics::{from_drive_units, to_drive_units};
use crate::motion::Setpoint;
use qolo_config::MotorConfig;
use qolo_msg::{DriveState, Wheel};
use qolo_wheelbus::cia402::{self, cw, nmt_state, object, pdo, sdo, State402};
use qolo_wheelbus::{CanFrame, FrameBuf};

/// A drive that does not answer an NMT reset with its boot-up message within this is reset
/// again [ns].
const BOOT_TIMEOUT_NS: u64 = 1_000_000_000;
/// An SDO request unanswered this long is sent again [ns].
const SDO_TIMEOUT_NS: u64 = 50_000_000;
/// Tries of one SDO request before the drive counts as not answering (and is reset again).
const SDO_TRIES: u8 = 3;
/// NMT start is repeated this often while a drive is not operational [ns].
const NMT_RETRY_NS: u64 = 500_000_000;
/// A drive unheard this long while we leave is gone already (its bus or the sim stopped)
/// [ns].
const SILENT_ON_LEAVING_NS: u64 = 100_000_000;
/// A wheel measured slower than this is at rest [m/s].
pub const AT_REST_MPS: f64 = 0.01;
/// Bytes of the TPDO1 the plan maps: statusword (16 bits) and velocity actual (32 bits).
const TPDO1_LEN: u8 = 6;

/// One step of the start-up configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// SDO download of `size` bytes.
    Write {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Value.
        value: u32,
        /// Bytes (1, 2 or 4).
        size: u8,
        /// Which aborts are no refusal.
        tolerate: Tolerate,
    },
    /// SDO upload whose value, of the bits in `mask`, must be `value`.
    Verify {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The value expected.
        value: u32,
        /// The bits compared.
        mask: u32,
    },
}

/// Which aborts of a write are no refusal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tolerate {
    /// None: the drive must take the value.
    Nothing,
    /// The object or sub-index does not exist: a drive with fewer PDOs has none to switch off.
    Missing,
    /// Missing, or the value refused: a TPDO we cannot switch off only costs bus load (its
    /// frames are rejected), where an RPDO left on would be a way in.
    MissingOrRefused,
}

impl Step {
    fn object(&self) -> (u16, u8) {
        match *self {
            Step::Write { index, sub, .. } | Step::Verify { index, sub, .. } => (index, sub),
        }
    }
}

/// Steps of the start-up configuration.
pub const PLAN_LEN: usize = 38;

/// COB-ID bit 30: no RTR allowed on this PDO; many drives keep it fixed at 1, so read-backs
/// of a COB-ID ignore it.
const COB_ID_NO_RTR: u32 = 0x4000_0000;

/// The start-up configuration of drive `node`, from the config.
pub fn plan(c: &MotorConfig, node: u8) -> [Step; PLAN_LEN] {
    let n = u32::from(node);
    let w = |index, sub, value, size| Step::Write {
        index,
        sub,
        value,
        size,
        tolerate: Tolerate::Nothing,
    };
    let off = |index, value, tolerate| Step::Write {
        index,
        sub: 1,
        value,
        size: 4,
        tolerate,
    };
    let v = |index, sub, value| Step::Verify {
        index,
        sub,
        value,
        mask: u32::MAX,
    };
    let v_cob_id = |index, value| Step::Verify {
        index,
        sub: 1,
        value,
        mask: !COB_ID_NO_RTR,
    };
    let (missing, refused) = (Tolerate::Missing, Tolerate::MissingOrRefused);
    let per_s = |a_mps2: f64| to_drive_units(a_mps2, c).unsigned_abs();
    let max_rpm = (f64::from(to_drive_units(c.v_max_mps, c)) * c.rpm_per_unit)
        .abs()
        .ceil() as u32;
    let rpdo1_id = cia402::RPDO1_BASE + n;
    let tpdo1_id = cia402::TPDO1_BASE + n;
    let control = pdo::map_entry(object::CONTROLWORD, 0, 16);
    let target = pdo::map_entry(object::TARGET_VELOCITY, 0, 32);
    let status = pdo::map_entry(object::STATUSWORD, 0, 16);
    let actual = pdo::map_entry(object::VELOCITY_ACTUAL, 0, 32);
    let (rc, rm, tc, tm) = (
        object::RPDO_COMM,
        object::RPDO_MAP,
        object::TPDO_COMM,
        object::TPDO_MAP,
    );
    let invalid = pdo::COB_ID_INVALID;
    [
        // RPDO1: controlword and target velocity, taken on the SYNC after it
        w(rc, 1, invalid | rpdo1_id, 4),
        w(rm, 0, 0, 1),
        w(rm, 1, control, 4),
        w(rm, 2, target, 4),
        w(rm, 0, 2, 1),
        w(rc, 2, u32::from(pdo::SYNC_EVERY), 1),
        w(rc, 1, rpdo1_id, 4),
        // TPDO1: statusword and velocity actual, sent on every SYNC
        w(tc, 1, invalid | tpdo1_id, 4),
        w(tm, 0, 0, 1),
        w(tm, 1, status, 4),
        w(tm, 2, actual, 4),
        w(tm, 0, 2, 1),
        w(tc, 2, u32::from(pdo::SYNC_EVERY), 1),
        w(tc, 1, tpdo1_id, 4),
        // RPDO2-4 of the predefined connection set off: no other way into the drive (RPDO2
        // carries controlword and mode)
        off(rc + 1, invalid | (0x300 + n), missing),
        off(rc + 2, invalid | (0x400 + n), missing),
        off(rc + 3, invalid | (0x500 + n), missing),
        // TPDO2-4 off: the bus carries only what we read
        off(tc + 1, invalid | (0x280 + n), refused),
        off(tc + 2, invalid | (0x380 + n), refused),
        off(tc + 3, invalid | (0x480 + n), refused),
        w(
            object::MODE_OF_OPERATION,
            0,
            u32::from(c.velocity_mode.code()),
            1,
        ),
        // the drive stops by itself when our heartbeat is missing this long
        w(
            object::CONSUMER_HEARTBEAT,
            1,
            (u32::from(c.master_node) << 16) | (c.drive_consumer_ms.round() as u32 & 0xFFFF),
            4,
        ),
        w(
            object::PRODUCER_HEARTBEAT,
            0,
            c.drive_heartbeat_ms.round() as u32 & 0xFFFF,
            2,
        ),
        w(object::PROFILE_ACCELERATION, 0, per_s(c.a_max_mps2), 4),
        w(object::PROFILE_DECELERATION, 0, per_s(c.a_max_mps2), 4),
        w(
            object::QUICK_STOP_DECELERATION,
            0,
            per_s(c.quick_stop_decel_mps2),
            4,
        ),
        // 6: stop on the quick stop ramp and stay in QUICK STOP ACTIVE
        w(object::QUICK_STOP_OPTION, 0, 6, 2),
        // 1: a lost master (our heartbeat gone) is a fault, and the drive stops on its fault
        // reaction; CiA 402 allows "no action" here, which no Qolo drive may have
        w(object::ABORT_CONNECTION_OPTION, 0, 1, 2),
        w(object::MAX_MOTOR_SPEED, 0, max_rpm, 4),
        v_cob_id(rc, rpdo1_id),
        v(rm, 0, 2),
        v(rm, 1, control),
        v(rm, 2, target),
        v_cob_id(tc, tpdo1_id),
        v(tm, 0, 2),
        v(tm, 1, status),
        v(tm, 2, actual),
        v(object::MODE_DISPLAY, 0, u32::from(c.velocity_mode.code())),
    ]
}

/// Why a drive is not started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Refusal {
    /// The object of the step.
    pub index: u16,
    /// Its sub-index.
    pub sub: u8,
    /// What we wrote (a write) or expected (a read-back).
    pub value: u32,
    /// What the drive read back, if it answered a read-back with another value.
    pub read: Option<u32>,
    /// The SDO abort code, if it aborted (0x0504_0000: it did not answer).
    pub code: Option<u32>,
}

impl Refusal {
    fn describe(&self, node: u8) -> String {
        let what = format!(
            "drive {node} refused {:#06x}:{:02x} = {:#010x}",
            self.index, self.sub, self.value
        );
        match (self.code, self.read) {
            (Some(sdo::ABORT_TIMEOUT), _) => format!(
                "drive {node} did not answer the SDO for {:#06x}:{:02x} ({} tries): it is reset again; check its power, node id and the bus",
                self.index, self.sub, SDO_TRIES
            ),
            (Some(code), _) => format!(
                "{what}: {} (SDO abort {code:#010x}); it stays stopped until it boots again: configure it to accept this object, or change the config key that sets it",
                sdo::abort_text(code)
            ),
            (None, Some(read)) => format!(
                "{what}: read back {read:#010x}; it stays stopped until it boots again"
            ),
            (None, None) => what,
        }
    }
}

/// Where a drive is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// NMT reset sent; waiting for the boot-up message.
    Reset,
    /// Taking the plan, one SDO at a time.
    Configure { step: usize, tries: u8 },
    /// A step was refused: not started until the drive boots again.
    Refused,
    /// Configured: NMT operational, PDOs, the power state machine.
    Run,
    /// Leaving: its consumer heartbeat switched off, so our silence is no fault.
    Release { tries: u8 },
    /// Let go of.
    Released,
}

/// What the master knows of one drive.
#[derive(Debug, Clone)]
struct Link {
    node: u8,
    plan: [Step; PLAN_LEN],
    phase: Phase,
    /// When the outstanding request of this phase (reset or SDO) was sent.
    sent_ns: Option<u64>,
    state: Option<State402>,
    operational: bool,
    actual_units: i32,
    last_feedback_ns: Option<u64>,
    last_heartbeat_ns: Option<u64>,
    last_nmt_ns: Option<u64>,
    /// The fault-reset bit sent last cycle (a reset acts on the rising edge).
    reset_bit: bool,
    emcy_code: u16,
    error_register: u8,
    /// The step refused last, until a configuration succeeds.
    failed: Option<Refusal>,
    /// `failed` was told to the operator.
    reported: bool,
    /// A TPDO1 of another length than mapped was heard since the last boot.
    tpdo1_len: Option<u8>,
    /// That was told to the operator.
    tpdo1_told: bool,
    /// The drive rebooted or fell silent after we had it running: reported as a fault until
    /// motion is off.
    dropped: bool,
}

impl Link {
    fn new(node: u8, cfg: &MotorConfig) -> Link {
        Link {
            node,
            plan: plan(cfg, node),
            phase: Phase::Reset,
            sent_ns: None,
            state: None,
            operational: false,
            actual_units: 0,
            last_feedback_ns: None,
            last_heartbeat_ns: None,
            last_nmt_ns: None,
            reset_bit: false,
            emcy_code: 0,
            error_register: 0,
            failed: None,
            reported: false,
            tpdo1_len: None,
            tpdo1_told: false,
            dropped: false,
        }
    }

    fn drive_state(&self) -> DriveState {
        match self.state {
            None => DriveState::Unknown,
            Some(State402::OperationEnabled) => DriveState::Enabled,
            Some(State402::QuickStopActive) => DriveState::QuickStop,
            Some(State402::Fault | State402::FaultReactionActive) => DriveState::Fault,
            Some(_) => DriveState::Disabled,
        }
    }

    fn running(&self) -> bool {
        matches!(self.phase, Phase::Run | Phase::Release { .. })
    }

    /// Starts the configuration over (after a boot-up message).
    fn booted(&mut self, now_ns: u64) {
        if self.running() && self.state.is_some() {
            self.dropped = true;
        }
        if self.phase == Phase::Released {
            return;
        }
        self.phase = Phase::Configure { step: 0, tries: 0 };
        self.tpdo1_len = None;
        self.tpdo1_told = false;
        self.sent_ns = None;
        self.state = None;
        self.operational = false;
        self.last_nmt_ns = None;
        self.last_heartbeat_ns = Some(now_ns);
    }

    /// Back to the NMT reset (a lost drive, a drive that does not answer).
    fn restart(&mut self, now_ns: u64) {
        if self.running() && self.state.is_some() {
            self.dropped = true;
        }
        self.phase = Phase::Reset;
        // a fresh reset is sent after the boot timeout, not at once: no reset storm
        self.sent_ns = Some(now_ns);
        self.state = None;
        self.operational = false;
    }

    fn refuse(&mut self, r: Refusal) {
        self.failed = Some(r);
        self.reported = false;
        self.phase = Phase::Refused;
        self.sent_ns = None;
    }

    /// Takes an SDO response during the configuration or the release.
    fn sdo_reply(&mut self, (command, index, sub, data): (u8, u16, u8, u32), now_ns: u64) {
        if let Phase::Release { .. } = self.phase {
            if (index, sub) == (object::CONSUMER_HEARTBEAT, 1) {
                self.phase = Phase::Released;
            }
            return;
        }
        let Phase::Configure { step, .. } = self.phase else {
            return;
        };
        let Some(s) = self.plan.get(step).copied() else {
            return;
        };
        if s.object() != (index, sub) {
            return;
        }
        let refusal = |value, read, code| Refusal {
            index,
            sub,
            value,
            read,
            code,
        };
        let outcome = match (s, command) {
            (Step::Write { .. }, sdo::DOWNLOAD_OK) => Ok(()),
            (Step::Write { tolerate, .. }, sdo::ABORT)
                if matches!(
                    (tolerate, data),
                    (
                        Tolerate::Missing | Tolerate::MissingOrRefused,
                        sdo::ABORT_NO_OBJECT | sdo::ABORT_NO_SUB
                    ) | (Tolerate::MissingOrRefused, _)
                ) =>
            {
                Ok(())
            }
            (Step::Write { value, .. } | Step::Verify { value, .. }, sdo::ABORT) => {
                Err(refusal(value, None, Some(data)))
            }
            (Step::Verify { value, mask, .. }, c) if sdo::is_expedited_upload(c) => {
                let read = sdo::expedited_value(c, data);
                if read & mask == value & mask {
                    Ok(())
                } else {
                    Err(refusal(value, Some(read), None))
                }
            }
            // a response of another kind to this object: not ours to judge; it times out
            _ => return,
        };
        match outcome {
            Err(r) => self.refuse(r),
            Ok(()) if step + 1 >= PLAN_LEN => {
                self.phase = Phase::Run;
                self.sent_ns = None;
                self.failed = None;
                self.last_heartbeat_ns = Some(now_ns);
            }
            Ok(()) => {
                self.phase = Phase::Configure {
                    step: step + 1,
                    tries: 0,
                };
                self.sent_ns = None;
            }
        }
    }

    /// The controlword that moves this drive toward enabled (or toward disabled, or into
    /// quick stop), by the transitions of the CiA 402 power state machine.
    fn controlword(&mut self, enable: bool, quick_stop: bool, at_rest: bool) -> u16 {
        let reset_was = self.reset_bit;
        self.reset_bit = false;
        match self.state {
            Some(State402::Fault) if !enable => {
                // Reset faults only at standstill with motion not requested: a rising edge.
                self.reset_bit = !reset_was;
                if self.reset_bit {
                    cw::FAULT_RESET
                } else {
                    cw::DISABLE_VOLTAGE
                }
            }
            Some(State402::Fault | State402::FaultReactionActive) => cw::DISABLE_VOLTAGE,
            // The drive's own quick stop ramp; it stays there until motion is allowed again.
            Some(State402::OperationEnabled | State402::QuickStopActive) if quick_stop => {
                cw::QUICK_STOP
            }
            // Out of QUICK STOP ACTIVE only by disable voltage (transition 12), and only with
            // the wheel at rest: it switches the power off, and a turning wheel would coast.
            // Enabling again goes the whole way round.
            Some(State402::QuickStopActive) if !at_rest => cw::QUICK_STOP,
            Some(State402::QuickStopActive) => cw::DISABLE_VOLTAGE,
            _ if !enable || quick_stop => cw::SHUTDOWN,
            Some(State402::SwitchOnDisabled) => cw::SHUTDOWN,
            Some(State402::ReadyToSwitchOn) => cw::SWITCH_ON,
            Some(State402::SwitchedOn | State402::OperationEnabled) => cw::ENABLE_OPERATION,
            Some(State402::NotReady) | None => cw::SHUTDOWN,
        }
    }

    /// Start-up and supervision of this drive for one cycle.
    fn supervise(&mut self, frames: &mut FrameBuf, now_ns: u64, lost_ns: u64) {
        let due =
            |sent: Option<u64>, after: u64| sent.is_none_or(|t| now_ns.saturating_sub(t) >= after);
        match self.phase {
            Phase::Reset => {
                if due(self.sent_ns, BOOT_TIMEOUT_NS) {
                    frames.push(cia402::nmt(cia402::NMT_RESET, self.node));
                    self.sent_ns = Some(now_ns);
                }
            }
            Phase::Configure { step, tries } => {
                if self.sent_ns.is_some() && !due(self.sent_ns, SDO_TIMEOUT_NS) {
                    return;
                }
                let Some(s) = self.plan.get(step).copied() else {
                    return;
                };
                if self.sent_ns.is_some() && tries + 1 >= SDO_TRIES {
                    let (index, sub) = s.object();
                    let r = Refusal {
                        index,
                        sub,
                        value: 0,
                        read: None,
                        code: Some(sdo::ABORT_TIMEOUT),
                    };
                    // told once, not at every reset that follows
                    if self.failed != Some(r) {
                        self.failed = Some(r);
                        self.reported = false;
                    }
                    self.restart(now_ns);
                    return;
                }
                let tries = if self.sent_ns.is_some() {
                    tries + 1
                } else {
                    tries
                };
                frames.push(match s {
                    Step::Write {
                        index,
                        sub,
                        value,
                        size,
                        ..
                    } => cia402::sdo_download(self.node, index, sub, value, size),
                    Step::Verify { index, sub, .. } => cia402::sdo_upload(self.node, index, sub),
                });
                self.phase = Phase::Configure { step, tries };
                self.sent_ns = Some(now_ns);
            }
            Phase::Run => {
                if self
                    .last_heartbeat_ns
                    .is_some_and(|t| now_ns.saturating_sub(t) > lost_ns)
                {
                    // Its heartbeat is gone: the drive is lost; start it over.
                    self.restart(now_ns);
                    return;
                }
                if !self.operational && due(self.last_nmt_ns, NMT_RETRY_NS) {
                    frames.push(cia402::nmt(cia402::NMT_START, self.node));
                    self.last_nmt_ns = Some(now_ns);
                }
            }
            Phase::Release { tries } => {
                if self.sent_ns.is_some() && !due(self.sent_ns, SDO_TIMEOUT_NS) {
                    return;
                }
                if tries >= SDO_TRIES {
                    self.phase = Phase::Released;
                    return;
                }
                frames.push(cia402::sdo_download(
                    self.node,
                    object::CONSUMER_HEARTBEAT,
                    1,
                    0,
                    4,
                ));
                self.phase = Phase::Release { tries: tries + 1 };
                self.sent_ns = Some(now_ns);
            }
            Phase::Refused | Phase::Released => {}
        }
    }

    /// Leaving: a drive that is disabled (or was never started, or is silent: there is
    /// nobody to tell) is let go of.
    fn leave(&mut self, now_ns: u64) {
        if self
            .last_feedback_ns
            .is_none_or(|t| now_ns.saturating_sub(t) > SILENT_ON_LEAVING_NS)
        {
            self.phase = Phase::Released;
            return;
        }
        let enabled = matches!(
            self.state,
            Some(
                State402::OperationEnabled
                    | State402::QuickStopActive
                    | State402::FaultReactionActive
            )
        );
        match self.phase {
            Phase::Run if !enabled => {
                self.phase = Phase::Release { tries: 0 };
                self.sent_ns = None;
            }
            Phase::Reset | Phase::Configure { .. } | Phase::Refused => self.phase = Phase::Released,
            _ => {}
        }
    }
}

/// The CiA 402 profile: [`Cia402Master`] and the gate for it.
#[derive(Debug, Clone, Copy)]
pub struct Cia402Profile;

/// The controlwords the CiA 402 master uses (CiA 402 command table).
const CONTROLWORDS: [u16; 6] = [
    cw::DISABLE_VOLTAGE,
    cw::QUICK_STOP,
    cw::SHUTDOWN,
    cw::SWITCH_ON,
    cw::ENABLE_OPERATION,
    cw::FAULT_RESET,
];

impl Profile for Cia402Profile {
    fn master(&self, cfg: &MotorConfig) -> Box<dyn Master> {
        Box::new(Cia402Master::new(cfg))
    }

    fn gate(&self, cfg: &MotorConfig) -> Gate {
        let nodes = [cfg.node_left, cfg.node_right];
        let n = |base: u32, i: usize| base + u32::from(nodes.get(i).copied().unwrap_or(0));
        let rx: Table = [
            // TPDO1 of any length: the master tells a mapping it did not ask for
            Some(Row::std(n(cia402::TPDO1_BASE, 0), None)),
            Some(Row::std(n(cia402::TPDO1_BASE, 1), None)),
            Some(Row::std(n(cia402::EMCY_BASE, 0), Some(8))),
            Some(Row::std(n(cia402::EMCY_BASE, 1), Some(8))),
            Some(Row::std(n(cia402::SDO_TX_BASE, 0), Some(8))),
            Some(Row::std(n(cia402::SDO_TX_BASE, 1), Some(8))),
            Some(Row::std(n(cia402::HEARTBEAT_BASE, 0), Some(1))),
            Some(Row::std(n(cia402::HEARTBEAT_BASE, 1), Some(1))),
        ];
        let tx: Table = [
            Some(Row::std(cia402::NMT_ID, Some(2))),
            Some(Row::std(cia402::SYNC_ID, Some(0))),
            Some(Row::std(n(cia402::RPDO1_BASE, 0), Some(6))),
            Some(Row::std(n(cia402::RPDO1_BASE, 1), Some(6))),
            Some(Row::std(n(cia402::SDO_RX_BASE, 0), Some(8))),
            Some(Row::std(n(cia402::SDO_RX_BASE, 1), Some(8))),
            Some(Row::std(
                cia402::HEARTBEAT_BASE + u32::from(cfg.master_node),
                Some(1),
            )),
            None,
        ];
        let limits = Limits {
            nodes,
            max_target: to_drive_units(cfg.v_max_mps, cfg).saturating_abs(),
        };
        Gate::with_tables(rx, tx, limits, clamp)
    }
}

/// The gate's clamp of a frame in the table: NMT commands to our drives only, an RPDO1 with
/// one of our controlwords and its target within the limit.
fn clamp(limits: &Limits, f: &CanFrame) -> Result<CanFrame, Refused> {
    let mut out = *f;
    let rpdo1 = limits
        .nodes
        .iter()
        .any(|&n| f.id == cia402::RPDO1_BASE + u32::from(n));
    if f.id == cia402::NMT_ID {
        // commands to our drives only, never to all nodes of the bus
        let [_, node, ..] = f.data;
        if !limits.nodes.contains(&node) {
            return Err(Refused::NotInTable);
        }
    }
    if rpdo1 {
        let [c0, c1, v0, v1, v2, v3, ..] = f.data;
        let control = u16::from_le_bytes([c0, c1]);
        if !CONTROLWORDS.contains(&control) {
            return Err(Refused::Controlword(control));
        }
        let target =
            i32::from_le_bytes([v0, v1, v2, v3]).clamp(-limits.max_target, limits.max_target);
        let [t0, t1, t2, t3] = target.to_le_bytes();
        out.data = [c0, c1, t0, t1, t2, t3, 0, 0];
    }
    Ok(out)
}

/// The CiA 402 master of both wheels.
#[derive(Debug, Clone)]
pub struct Cia402Master {
    cfg: MotorConfig,
    links: [Link; 2],
    /// When our next heartbeat is due [ns]: a schedule, so it keeps its period.
    next_heartbeat_ns: Option<u64>,
    /// The interval between the last two cycles [ns].
    cycle_ns: u64,
    last_cycle_ns: Option<u64>,
}

impl Cia402Master {
    /// Both drives unknown; the first cycle resets them.
    pub fn new(cfg: &MotorConfig) -> Cia402Master {
        Cia402Master {
            links: [
                Link::new(cfg.node_left, cfg),
                Link::new(cfg.node_right, cfg),
            ],
            cfg: cfg.clone(),
            next_heartbeat_ns: None,
            cycle_ns: 0,
            last_cycle_ns: None,
        }
    }

    fn link(&mut self, node: u8) -> Option<&mut Link> {
        self.links.iter_mut().find(|l| l.node == node)
    }

    /// Our heartbeat is due at `now_ns`. Sent on the cycle nearest its time: a cycle half a
    /// cycle early counts, so 2.5 ms cycles of some jitter still give 10 ms, not 10 or 12.5.
    fn heartbeat_due(&mut self, now_ns: u64) -> bool {
        let period = (self.cfg.heartbeat_ms * 1e6) as u64;
        match self.next_heartbeat_ns {
            Some(next) if now_ns.saturating_add(self.cycle_ns / 2) < next => false,
            Some(next) => {
                let after = next.saturating_add(period);
                // fallen behind by more than a period (a stalled process): start anew
                self.next_heartbeat_ns = Some(if after <= now_ns {
                    now_ns + period
                } else {
                    after
                });
                true
            }
            None => {
                self.next_heartbeat_ns = Some(now_ns + period);
                true
            }
        }
    }
}

impl Master for Cia402Master {
    fn receive(&mut self, f: &CanFrame, now_ns: u64) -> bool {
        use cia402::Message as M;
        // A TPDO1 of another length than mapped: a drive not configured as we asked.
        if f.len != TPDO1_LEN {
            let tpdo1_of = |l: &&mut Link| f.id == cia402::TPDO1_BASE + u32::from(l.node);
            if let Some(l) = self.links.iter_mut().find(tpdo1_of) {
                // a drive not yet configured sends its factory TPDO1: no news
                if l.running() && l.tpdo1_len.is_none() {
                    l.tpdo1_len = Some(f.len);
                }
                return false;
            }
        }
        match cia402::decode(f) {
            Some(M::Tpdo1 {
                node,
                statusword,
                actual,
            }) => match self.link(node) {
                Some(l) if l.running() => {
                    l.state = Some(State402::from_statusword(statusword));
                    l.actual_units = actual;
                    l.last_feedback_ns = Some(now_ns);
                    l.operational = true;
                    true
                }
                Some(_) => true,
                None => false,
            },
            Some(M::Heartbeat { node, state }) => match self.link(node) {
                Some(l) => {
                    l.last_heartbeat_ns = Some(now_ns);
                    l.operational = state == nmt_state::OPERATIONAL;
                    if state == nmt_state::BOOT_UP {
                        // A drive that booted knows nothing: configure it again, and say
                        // so if it was running: it dropped its wheel.
                        l.booted(now_ns);
                    }
                    true
                }
                None => false,
            },
            Some(M::Emcy {
                node,
                code,
                register,
            }) => match self.link(node) {
                Some(l) => {
                    l.emcy_code = code;
                    l.error_register = register;
                    true
                }
                None => false,
            },
            Some(M::SdoResponse {
                node,
                command,
                index,
                sub,
                data,
            }) => match self.link(node) {
                Some(l) => {
                    l.sdo_reply((command, index, sub, data), now_ns);
                    true
                }
                None => false,
            },
            _ => false,
        }
    }

    fn cycle(
        &mut self,
        sp: &Setpoint,
        leaving: bool,
        now_ns: u64,
        frames: &mut FrameBuf,
    ) -> [Wheel; 2] {
        if let Some(last) = self.last_cycle_ns {
            self.cycle_ns = now_ns.saturating_sub(last);
        }
        self.last_cycle_ns = Some(now_ns);
        let c = &self.cfg;
        let stale_ns = (c.feedback_stale_ms * 1e6) as u64;
        let lost_ns = (c.drive_heartbeat_timeout_ms * 1e6) as u64;
        let mut wheels = [Wheel::default(); 2];
        for ((link, speed), wheel) in self
            .links
            .iter_mut()
            .zip(sp.wheel_mps)
            .zip(wheels.iter_mut())
        {
            if !sp.enable {
                link.dropped = false;
            }
            if leaving && !sp.enable {
                link.leave(now_ns);
            }
            link.supervise(frames, now_ns, lost_ns);
            let at_rest = link
                .last_feedback_ns
                .is_some_and(|t| now_ns.saturating_sub(t) <= stale_ns)
                && from_drive_units(link.actual_units, c).abs() <= AT_REST_MPS;
            let control = link.controlword(sp.enable, sp.quick_stop, at_rest);
            let target =
                if link.state == Some(State402::OperationEnabled) && sp.enable && !sp.quick_stop {
                    to_drive_units(speed, c)
                } else {
                    0
                };
            // and while it is released: a drive watching its RPDO deadline keeps hearing us
            if link.running() {
                frames.push(cia402::rpdo1(link.node, control, target));
            }
            let stale = link
                .last_feedback_ns
                .is_none_or(|t| now_ns.saturating_sub(t) > stale_ns);
            *wheel = Wheel {
                commanded_mps: speed,
                measured_mps: from_drive_units(link.actual_units, c),
                current_a: 0.0,
                drive_state: link.drive_state() as u8,
                fault: link.drive_state() == DriveState::Fault
                    || link.dropped
                    || link.failed.is_some(),
                stale,
                emcy_code: link.emcy_code,
                error_register: link.error_register,
            };
        }
        if !self.released() {
            frames.push(cia402::sync());
            if self.heartbeat_due(now_ns) {
                frames.push(cia402::heartbeat(
                    self.cfg.master_node,
                    nmt_state::OPERATIONAL,
                ));
            }
        }
        wheels
    }

    fn released(&self) -> bool {
        self.links.iter().all(|l| l.phase == Phase::Released)
    }

    fn take_report(&mut self) -> Option<String> {
        for l in self.links.iter_mut() {
            if let (Some(r), false) = (l.failed, l.reported) {
                l.reported = true;
                return Some(r.describe(l.node));
            }
            if let (Some(len), false) = (l.tpdo1_len, l.tpdo1_told) {
                l.tpdo1_told = true;
                return Some(format!(
                    "drive {} sends TPDO1 with {len} bytes, not the {TPDO1_LEN} mapped (statusword, velocity actual): its PDO mapping is not the one written at start-up",
                    l.node
                ));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// CiA 301 7.4.8 (PDO mapping procedure), checked over the plan as a drive would: a PDO's
    /// mapping changes only while the PDO is invalid (COB-ID bit 31) and its count is 0; the
    /// count is the number of entries written; the PDO is valid again at the end.
    #[test]
    fn the_plan_maps_each_pdo_in_the_order_cia_301_asks() {
        let cfg = MotorConfig::default();
        let node = 2u8;
        let plan = plan(&cfg, node);
        // (comm index, map index) -> (valid, count, entries written)
        let mut pdos: std::collections::BTreeMap<u16, (bool, u32, Vec<u32>)> = [
            (object::RPDO_COMM, (true, 1, vec![])),
            (object::TPDO_COMM, (true, 1, vec![])),
        ]
        .into_iter()
        .collect();
        let mut written = std::collections::BTreeMap::new();
        for s in plan {
            match s {
                Step::Write {
                    index, sub, value, ..
                } => {
                    written.insert((index, sub), value);
                    let comm = index & !0x0200;
                    if let Some((valid, count, entries)) = pdos.get_mut(&comm) {
                        let mapping = index & 0x0200 != 0;
                        match (mapping, sub) {
                            (false, 1) => *valid = value & pdo::COB_ID_INVALID == 0,
                            (true, 0) => {
                                assert!(!*valid, "{index:#x}:0 written while the PDO is valid");
                                assert!(value == 0 || value as usize == entries.len());
                                *count = value;
                                if value == 0 {
                                    entries.clear();
                                }
                            }
                            (true, _) => {
                                assert!(!*valid, "{index:#x}:{sub} written while valid");
                                assert_eq!(*count, 0, "{index:#x}:{sub} written with count");
                                entries.push(value);
                            }
                            _ => {}
                        }
                    }
                }
                Step::Verify {
                    index, sub, value, ..
                } => {
                    if let Some(w) = written.get(&(index, sub)) {
                        assert_eq!(*w, value, "{index:#x}:{sub} read back");
                    }
                }
            }
        }
        let rpdo = &pdos[&object::RPDO_COMM];
        assert_eq!((rpdo.0, rpdo.1), (true, 2));
        assert_eq!(rpdo.2, [0x6040_0010, 0x60FF_0020]);
        let tpdo = &pdos[&object::TPDO_COMM];
        assert_eq!((tpdo.0, tpdo.1), (true, 2));
        assert_eq!(tpdo.2, [0x6041_0010, 0x606C_0020]);
        // the COB-IDs of the predefined connection set, node 2
        assert_eq!(written[&(0x1400, 1)], 0x202);
        assert_eq!(written[&(0x1800, 1)], 0x182);
        assert_eq!(written[&(0x1801, 1)], 0x8000_0282);
        assert_eq!(
            written[&(0x1401, 1)],
            0x8000_0302,
            "RPDO2 (controlword, mode) off"
        );
        assert_eq!(written[&(0x1403, 1)], 0x8000_0502);
        assert_eq!(written[&(object::ABORT_CONNECTION_OPTION, 0)], 1);
        // max motor speed: 1.5 m/s on the original wheels is 1191 motor rpm
        assert_eq!(written[&(object::MAX_MOTOR_SPEED, 0)], 1191);
    }

    #[test]
    fn the_heartbeat_keeps_its_period_on_jittering_cycles() {
        let cfg = MotorConfig::default();
        let mut m = Cia402Master::new(&cfg);
        let mut t: u64 = 1_000_000_000;
        let mut beats = Vec::new();
        // 2.5 ms cycles, each off by up to +-0.4 ms (a fixed pseudo-random pattern)
        for i in 0u64..4000 {
            let jitter = ((i * 7919) % 801) as i64 - 400;
            let now = t.saturating_add_signed(jitter * 1000);
            if m.heartbeat_due(now) {
                beats.push(now);
            }
            m.last_cycle_ns.replace(now);
            m.cycle_ns = 2_500_000;
            t += 2_500_000;
        }
        let gaps: Vec<f64> = beats
            .windows(2)
            .map(|w| (w[1] - w[0]) as f64 * 1e-6)
            .collect();
        let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
        assert!((mean - 10.0).abs() < 0.05, "mean {mean} ms");
        assert!(
            gaps.iter().all(|g| (7.9..=12.1).contains(g)),
            "{:?}",
            gaps.iter()
                .fold((f64::MAX, 0.0f64), |(a, b), g| (a.min(*g), b.max(*g)))
        );
    }

    #[test]
    fn refusals_name_the_drive_the_object_and_the_abort() {
        let r = Refusal {
            index: 0x6085,
            sub: 0,
            value: 1191,
            read: None,
            code: Some(sdo::ABORT_RANGE),
        };
        let text = r.describe(2);
        assert!(
            text.starts_with("drive 2 refused 0x6085:00 = 0x000004a7"),
            "{text}"
        );
        assert!(text.contains("invalid value for parameter"), "{text}");
        assert!(text.contains("0x06090030"), "{text}");
    }
}
