#!/usr/bin/env python3
"""Two factory-default CiA 402 drives (nodes 1 and 2) emulated with the `canopen` package, to
test Qolo's wheel-bus master (qolo-can-exercise) with code this project did not write.

What canopen's LocalNode does itself, and is used as it is: the SDO server (expedited and
segmented transfers, aborts for unknown objects 0x06020000, missing sub-indices 0x06090011,
read-only objects 0x06010002, wrong sizes 0x06070010), the object dictionary from the EDS
(tests/uml/factory-cia402.eds), the NMT slave state (start, stop, pre-operational), the
heartbeat producer driven by 0x1017, the boot-up frame, EMCY frames.

What is written here on top of it, from CiA 301 and CiA 402: the reaction to NMT reset node /
reset communication (object dictionary back to defaults, boot-up, pre-operational), the PDO
engine (RPDO reception and TPDO transmission from the mapping and communication objects as
the master wrote them into the OD: SYNC types 1..240 every nth SYNC, 0 acyclic, 254/255 on
change with inhibit time and event timer; RPDOs of types 0..240 applied at the next SYNC), the
rules a drive enforces on PDO configuration (mapping written only while the PDO is invalid and
its sub-index 0 is 0; COB-ID changed only while invalid; entries must be mappable and fit 64
bits), the power state machine (CiA 402 state and command tables, quick stop option codes),
a velocity model, the heartbeat consumer (0x1016) with the abort connection option (0x6007).

Every rule the master breaks is recorded; at the end the script evaluates the scenario's
checks and writes one JSON file (tests/uml/check_conformance.py reads it on the host).

  canopen_drives.py --iface vcan0 --out R.json [--scenario full|abort] [--fault-trigger F]
                    [--abort 0x6085:0] [--term-file F] [--stop-file F] [--ready-file F]
"""
import argparse
import bisect
import json
import os
import statistics
import sys
import time

import can
import canopen
from canopen.sdo import SdoAbortedError

HERE = os.path.dirname(os.path.abspath(__file__))
PERIOD_S = 0.0025
# The same request again this long after an unanswered one is a client's retry after its SDO
# timeout (Qolo's master: 50 ms on its own clock, services/motor/src/master/cia402.rs, from the
# start of the cycle that sent it: on the bus a retry came 37.6 ms after the first when the
# master was held between the two), not impatience; a master repeating it every few cycles is.
SDO_CLIENT_TIMEOUT_MS = 20.0
# A command this soon after the statusword of a new state first went out may have been sent
# before the master heard of it (several SYNC periods, and the guest's scheduling).
CROSSING_S = 0.05
BOOT_S = 0.02  # from NMT reset to the boot-up frame
A_PHYS = 20000.0  # what the motor itself can do [velocity units/s^2] (cyclic synchronous mode)
A_COAST = 1000.0  # deceleration without torque (friction)

NRSO, SOD, RSO, SO, OE, QSA, FRA, FAULT = (
    "NOT READY TO SWITCH ON", "SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON",
    "OPERATION ENABLED", "QUICK STOP ACTIVE", "FAULT REACTION ACTIVE", "FAULT")
# CiA 402 statusword state bits (bits 0-3, 5, 6)
STATE_BITS = {NRSO: 0x00, SOD: 0x40, RSO: 0x21, SO: 0x23, OE: 0x27, QSA: 0x07, FRA: 0x0F, FAULT: 0x08}
# CiA 402 device control commands (controlword bits 0-3; bit 7 is fault reset on its rising edge)
SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_VOLTAGE, QUICK_STOP = (
    "Shutdown", "Switch on", "Enable operation", "Disable voltage", "Quick stop")
# (state, command) -> (next state, transition number)
TRANSITIONS = {
    (SOD, SHUTDOWN): (RSO, "2"),
    (RSO, SWITCH_ON): (SO, "3"),
    (RSO, ENABLE): (OE, "3+4"),
    (RSO, DISABLE_VOLTAGE): (SOD, "7"),
    (RSO, QUICK_STOP): (SOD, "7"),
    (SO, ENABLE): (OE, "4"),
    (SO, SHUTDOWN): (RSO, "6"),
    (SO, DISABLE_VOLTAGE): (SOD, "10"),
    (SO, QUICK_STOP): (SOD, "10"),
    (OE, SWITCH_ON): (SO, "5"),  # Disable operation
    (OE, SHUTDOWN): (RSO, "8"),
    (OE, DISABLE_VOLTAGE): (SOD, "9"),
    (OE, QUICK_STOP): (QSA, "11"),
}
NMT_NAMES = {1: "start", 2: "stop", 0x80: "pre-operational", 0x81: "reset node", 0x82: "reset communication"}
# 0x6060 value -> 0x6502 bit
MODE_BIT = {1: 0, 2: 1, 3: 2, 4: 3, 6: 5, 7: 6, 8: 7, 9: 8, 10: 9}


def command_of(cw):
    """The CiA 402 command that controlword bits 0-3 encode."""
    if not cw & 0x2:
        return DISABLE_VOLTAGE  # 0 x x 0 x
    if not cw & 0x4:
        return QUICK_STOP  # 0 x 0 1 x
    if not cw & 0x1:
        return SHUTDOWN  # 0 x 1 1 0
    if not cw & 0x8:
        return SWITCH_ON  # 0 0 1 1 1 (Disable operation in OPERATION ENABLED)
    return ENABLE  # 0 1 1 1 1


def approach(x, target, step):
    return min(x + step, target) if x < target else max(x - step, target)


def obj_name(index, sub):
    return f"0x{index:04X}:{sub:02X}"


def entry_name(e):
    return obj_name(e >> 16, (e >> 8) & 0xFF)


class RecordingNetwork(canopen.Network):
    """canopen's Network, counting what the drives send."""

    def __init__(self, bus):
        super().__init__(bus)
        self.last_sent = {}
        self.sent_at = {}
        self.sent = 0

    def send_message(self, can_id, data, remote=False):
        self.last_sent[can_id] = bytes(data)
        # stamped before the frame leaves: whatever the master sends in answer to it is
        # later (on the guest's one CPU the master may run before this call returns)
        self.sent_at[can_id] = time.time()
        self.sent += 1
        try:
            super().send_message(can_id, data, remote)
        except can.CanError as e:
            self.send_errors = getattr(self, "send_errors", 0) + 1
            self.last_send_error = str(e)


class Drive:
    def __init__(self, bench, node_id, eds, refuse=None):
        self.b = bench
        self.id = node_id
        self.node = canopen.LocalNode(node_id, eds)
        bench.network.add_node(self.node)
        # The bench hands frames to the SDO server and the NMT slave itself (no Notifier thread:
        # one thread does it all): our write callback goes first, before canopen's own for 0x1017.
        self.node._write_callbacks.insert(0, self.on_write)
        self.node.add_read_callback(self.on_read)
        self.od = self.node.object_dictionary
        self.refuse = refuse
        self.refused = []
        self.s402 = NRSO
        self.v = 0.0
        self.target = 0
        self.cw = 0
        self.error_code = 0
        self.error_register = 0
        self.booting_until = bench.now()
        self.pdo = None  # cached PDO configuration, rebuilt after writes to 0x1400-0x1BFF
        self.pending_sync_rpdo = {}
        self.tpdo_rt = {}
        self.touched_maps = set()
        self.consumer = None  # (producer node, time [s])
        self.hb_last = None
        self.hb_timed_out = False
        self.emcy_sent = set()
        # the SDO exchange in hand: the request's bytes, when it (and any repeat of it) came,
        # and when its first answer was sent
        self.sdo_txn = None
        self.sdo_retries = []
        # records
        self.states = []
        self.nmt_log = []
        self.resets = []
        self.boots = []
        self.sdo_log = []
        self.targets = []
        self.pdo_at_start = []
        self.consumer_timeouts = []
        self.followed_s = 0.0
        self.max_target_oe = 0
        self.tpdo_sent = {}
        self.tpdo_velocity_moving = 0
        self.rpdo_lengths = {}
        self.rpdo_not_operational = 0
        self.cw_by_state = {}
        self.state_reported_at = None  # when a TPDO first carried the statusword of this state
        self.crossed = []
        self.to(NRSO, "0")

    # --- object dictionary access -------------------------------------------------------
    def var(self, index, sub=0):
        obj = self.od[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[sub]
        return obj

    def get(self, index, sub=0):
        return self.var(index, sub).decode_raw(self.node.get_data(index, sub))

    def store(self, index, sub, value):
        """Internal write (PDO reception, resets): no SDO rules, no callbacks."""
        self.node.data_store.setdefault(index, {})[sub] = self.var(index, sub).encode_raw(value)

    def on_read(self, index, subindex, od):
        if index == 0x6041:
            return self.statusword()
        if index == 0x606C:
            return int(round(self.v))
        if index == 0x6061:
            return self.mode()
        if index == 0x603F:
            return self.error_code
        if index == 0x1001:
            return self.error_register
        return None

    def mode(self):
        return self.get(0x6060)

    def statusword(self):
        s = self.s402
        sw = STATE_BITS[s]
        if s in (RSO, SO, OE, QSA, FRA):
            sw |= 0x10  # voltage enabled
        sw |= 0x200  # remote: the controlword is processed
        if s == OE and abs(self.v - self.effective_target()) <= max(2.0, 0.02 * abs(self.target)):
            sw |= 0x400  # target reached
        if self.mode() == 3 and abs(self.v) < 1.0:
            sw |= 0x1000  # pv: speed is zero
        if self.mode() == 9 and s == OE:
            sw |= 0x1000  # csv: the drive follows the command value
        return sw

    # --- PDO configuration ----------------------------------------------------------------
    def pdo_config(self):
        if self.pdo is None:
            cfg = {"rpdo": [], "tpdo": []}
            for kind, comm, mapping in (("rpdo", 0x1400, 0x1600), ("tpdo", 0x1800, 0x1A00)):
                k = 0
                while comm + k in self.od:
                    cob = self.get(comm + k, 1)
                    n = self.get(mapping + k, 0)
                    entries = [self.get(mapping + k, s) for s in range(1, n + 1)]
                    p = {"k": k, "cob": cob, "valid": not cob & 0x80000000, "type": self.get(comm + k, 2),
                         "map": entries, "bytes": sum((e & 0xFF) for e in entries) // 8}
                    if kind == "tpdo":
                        p["inhibit_100us"] = self.get(comm + k, 3)
                        p["event_ms"] = self.get(comm + k, 5)
                    cfg[kind].append(p)
                    k += 1
            self.pdo = cfg
        return self.pdo

    def pdo_summary(self):
        out = {}
        for kind in ("rpdo", "tpdo"):
            for p in self.pdo_config()[kind]:
                out[f"{kind.upper()}{p['k'] + 1}"] = {
                    "cob_id": f"0x{p['cob']:08X}", "valid": p["valid"], "type": p["type"],
                    "map": [f"{entry_name(e)}/{e & 0xFF}" for e in p["map"]]}
        return out

    def mappable(self, entry, rx):
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        try:
            obj = self.var(index, sub)
        except KeyError:
            return f"{obj_name(index, sub)} does not exist"
        if not obj.pdo_mappable:
            return f"{obj_name(index, sub)} is not PDO-mappable"
        if rx and not obj.writable:
            return f"{obj_name(index, sub)} is read-only: not RPDO-mappable"
        if not rx and not obj.readable:
            return f"{obj_name(index, sub)} is write-only: not TPDO-mappable"
        if bits != len(obj):
            return f"{obj_name(index, sub)} has {len(obj)} bits, not {bits}"
        return None

    # --- SDO rules --------------------------------------------------------------------------
    def on_write(self, index, subindex, od, data, **_):
        value = od.decode_raw(data)
        name = obj_name(index, subindex)
        if self.refuse == (index, subindex):
            self.refused.append(round(self.b.t(), 4))
            raise SdoAbortedError(0x06090030)
        if isinstance(value, int):
            if od.min is not None and value < od.min:
                self.b.violate(self, f"CiA 301: {name} = {value} below its range ({od.min}..{od.max}): abort 0x06090032")
                raise SdoAbortedError(0x06090032)
            if od.max is not None and value > od.max:
                self.b.violate(self, f"CiA 301: {name} = {value} above its range ({od.min}..{od.max}): abort 0x06090031")
                raise SdoAbortedError(0x06090031)
        if 0x1400 <= index < 0x1600 or 0x1800 <= index < 0x1A00:
            self.check_comm(index, subindex, value)
        elif 0x1600 <= index < 0x1800 or 0x1A00 <= index < 0x1C00:
            self.check_map(index, subindex, value)
        elif index == 0x1016:
            self.b.after_store.append(self.configure_consumer)
        elif index == 0x6060:
            if value != 0 and not (self.get(0x6502) >> MODE_BIT.get(value, 31)) & 1:
                self.b.violate(self, f"CiA 402: 0x6060 = {value}, a mode 0x6502 does not list: abort 0x06090030")
                raise SdoAbortedError(0x06090030)
        elif index == 0x6040:
            self.on_controlword(value)
        elif index == 0x60FF:
            self.set_target(value)

    def check_comm(self, index, sub, value):
        rx = index < 0x1600
        k = index - (0x1400 if rx else 0x1800)
        pdo = f"{'R' if rx else 'T'}PDO{k + 1}"
        name = obj_name(index, sub)
        cur = self.get(index, 1)
        valid = not cur & 0x80000000
        if sub == 1:
            becomes_valid = not value & 0x80000000
            if valid and becomes_valid and (value & 0x3FFFFFFF) != (cur & 0x3FFFFFFF):
                self.b.violate(self, f"CiA 301: {name} COB-ID changed while {pdo} valid (set bit 31 first): abort 0x06090030")
                raise SdoAbortedError(0x06090030)
            if value & 0x20000000:
                self.b.violate(self, f"CiA 301: {name} asks for a 29-bit COB-ID, which this drive does not support: abort 0x06090030")
                raise SdoAbortedError(0x06090030)
            if becomes_valid and not valid:
                mapping = (0x1600 if rx else 0x1A00) + k
                if self.get(mapping, 0) == 0:
                    self.b.violate(self, f"CiA 301: {pdo} enabled with no mapped objects ({obj_name(mapping, 0)} = 0)")
        elif sub == 2:
            if not (value <= 240 or value in ((254, 255) if rx else (252, 253, 254, 255))):
                self.b.violate(self, f"CiA 301: {name} = {value}: a reserved transmission type: abort 0x06090030")
                raise SdoAbortedError(0x06090030)
        elif sub in (3, 6) and not rx:
            if valid and value != self.get(index, sub):
                what = "inhibit time" if sub == 3 else "SYNC start value"
                self.b.violate(self, f"CiA 301: {name} ({what}) changed while {pdo} valid: abort 0x06090030")
                raise SdoAbortedError(0x06090030)
        self.pdo = None

    def check_map(self, index, sub, value):
        rx = index < 0x1A00
        k = index - (0x1600 if rx else 0x1A00)
        pdo = f"{'R' if rx else 'T'}PDO{k + 1}"
        name = obj_name(index, sub)
        comm = (0x1400 if rx else 0x1800) + k
        if not self.get(comm, 1) & 0x80000000:
            self.b.violate(self, f"CiA 301: {name} written while {pdo} valid (set bit 31 of {obj_name(comm, 1)} first): abort 0x08000022")
            raise SdoAbortedError(0x08000022)
        n = self.get(index, 0)
        if sub == 0:
            bits = 0
            for s in range(1, value + 1):
                e = self.get(index, s)
                why = self.mappable(e, rx) if e else "the entry is empty"
                if why:
                    self.b.violate(self, f"CiA 301: {name} = {value}, but entry {s} ({e:#010x}): {why}: abort 0x06040041")
                    raise SdoAbortedError(0x06040041)
                bits += e & 0xFF
            if bits > 64:
                self.b.violate(self, f"CiA 301: {name} = {value} maps {bits} bits, over 64: abort 0x06040042")
                raise SdoAbortedError(0x06040042)
        else:
            if n != 0:
                self.b.violate(self, f"CiA 301: {name} written while {obj_name(index, 0)} = {n} (set it to 0 first): abort 0x08000022")
                raise SdoAbortedError(0x08000022)
            why = self.mappable(value, rx) if value else None
            if why:
                self.b.violate(self, f"CiA 301: {name} = {value:#010x}: {why}: abort 0x06040041")
                raise SdoAbortedError(0x06040041)
        self.touched_maps.add((rx, k))
        self.pdo = None

    def on_sdo(self, data, ts):
        t = self.b.t(ts)
        if self.booting_until is not None or self.node.nmt.state == "STOPPED":
            self.sdo_log.append([round(t, 4), "unanswered", data.hex()])
            return
        if len(data) != 8:
            self.b.violate(self, f"CiA 301: SDO request of {len(data)} bytes (it has 8)")
            return
        ccs = data[0] >> 5
        index = data[1] | data[2] << 8
        sub = data[3]
        value = int.from_bytes(data[4:8], "little")
        # ts is the kernel's stamp of the request; an answer's stamp is taken when it is handed
        # to the kernel (both CLOCK_REALTIME): a request stamped before the answer to the one
        # in hand was sent did not wait for it. The same request again, after the client's own
        # SDO timeout (this drive late: the guest held it), is a retry of the exchange in hand:
        # listed, not judged; its first answer answers both.
        txn = self.sdo_txn
        if ccs == 4:
            self.sdo_txn = None  # the client aborted the exchange: the next one is new
        elif txn is not None and bytes(data) == txn["data"]:
            waited_ms = (ts - txn["last"]) * 1e3
            if txn["answered"] is not None and ts < txn["answered"] - 1e-4:
                if waited_ms >= SDO_CLIENT_TIMEOUT_MS:
                    self.sdo_retries.append({"t": round(t, 4), "object": obj_name(index, sub), "waited_ms": round(waited_ms, 1),
                                             "answered_after_ms": round((txn["answered"] - txn["first"]) * 1e3, 1)})
                else:
                    self.b.violate(self, "CiA 301: SDO request sent before the previous one to the same server was answered",
                                   f"{obj_name(index, sub)} repeated at {t:.4f} s, {waited_ms:.1f} ms after the first, "
                                   f"{(txn['answered'] - ts) * 1e3:.1f} ms before the answer was sent")
            txn["last"] = ts
        else:
            if txn is not None and txn["answered"] is not None and ts < txn["answered"] - 1e-4:
                self.b.violate(self, "CiA 301: SDO request sent before the previous one to the same server was answered",
                               f"{obj_name(index, sub)} at {t:.4f} s, {(txn['answered'] - ts) * 1e3:.1f} ms before the answer "
                               f"to {txn['object']} was sent")
            self.sdo_txn = txn = {"data": bytes(data), "object": obj_name(index, sub), "first": ts, "last": ts, "answered": None}
        self.b.network.last_sent.pop(0x580 + self.id, None)
        self.b.network.sent_at.pop(0x580 + self.id, None)
        self.node.sdo.on_request(0x600 + self.id, bytearray(data), ts)
        answered = self.b.network.sent_at.get(0x580 + self.id)
        if self.sdo_txn is not None and self.sdo_txn["answered"] is None and answered is not None:
            self.sdo_txn["answered"] = answered
        for f in self.b.after_store:
            f()
        self.b.after_store.clear()
        resp = self.b.network.last_sent.get(0x580 + self.id)
        abort = int.from_bytes(resp[4:8], "little") if resp and resp[0] == 0x80 else 0
        kind = {1: "download", 2: "upload", 4: "abort"}.get(ccs, f"ccs{ccs}")
        if len(self.sdo_log) < 4000:
            self.sdo_log.append([round(t, 4), kind, obj_name(index, sub), value if ccs == 1 else None, f"0x{abort:08X}" if abort else None])

    # --- NMT ----------------------------------------------------------------------------------
    def on_nmt(self, cmd, ts):
        t = self.b.t(ts)
        self.nmt_log.append([round(t, 4), NMT_NAMES.get(cmd, hex(cmd))])
        if cmd == 0x81:
            self.resets.append(round(t, 4))
            self.begin_reset(application=True)
        elif cmd == 0x82:
            self.resets.append(round(t, 4))
            self.begin_reset(application=False)
        elif self.booting_until is not None:
            return  # still initialising
        else:
            old = self.node.nmt.state
            self.node.nmt.on_command(0, bytearray([cmd, self.id]), ts)  # canopen's NMT slave
            new = self.node.nmt.state
            if new != old:
                self.nmt_changed(old, new, t)

    def nmt_changed(self, old, new, t):
        if new == "OPERATIONAL":
            self.pdo_at_start.append({"t": round(t, 4), "pdo": self.pdo_summary()})
            for rx, k in sorted(self.touched_maps):
                p = self.pdo_config()["rpdo" if rx else "tpdo"][k]
                if not p["valid"]:
                    self.b.violate(self, f"CiA 301: {'R' if rx else 'T'}PDO{k + 1} mapping rewritten but the PDO not re-enabled before NMT start")
            self.tpdo_rt = {}
            self.pending_sync_rpdo = {}
        if new == "STOPPED" and self.s402 == OE:
            self.abort_connection("NMT stopped")

    def begin_reset(self, application):
        self.node.nmt.stop_heartbeat()
        if application:
            self.node.data_store.clear()
            self.target = 0
            self.error_code = 0
            self.error_register = 0
            self.cw = 0
            self.to(NRSO, "reset")
        else:
            for index in [i for i in self.node.data_store if 0x1000 <= i < 0x2000]:
                del self.node.data_store[index]
        self.node.nmt._state = 0
        self.pdo = None
        self.tpdo_rt = {}
        self.pending_sync_rpdo = {}
        self.touched_maps = set()
        self.consumer = None
        self.hb_last = None
        self.hb_timed_out = False
        self.sdo_txn = None
        self.booting_until = self.b.now() + BOOT_S

    def finish_boot(self):
        self.booting_until = None
        self.node.nmt.send_command(0x81)  # canopen: INITIALISING, sends the boot-up frame
        self.node.nmt.send_command(0x80)  # canopen: PRE-OPERATIONAL, starts the heartbeat (0x1017)
        self.boots.append(round(self.b.t(), 4))
        if self.s402 == NRSO:
            self.to(SOD, "1")

    # --- heartbeat consumer -----------------------------------------------------------------
    def configure_consumer(self):
        v = self.get(0x1016, 1)
        node, ms = (v >> 16) & 0x7F, v & 0xFFFF
        self.consumer = (node, ms / 1000.0) if node and ms else None
        self.hb_last = None
        self.hb_timed_out = False

    def on_heartbeat(self, node, ts):
        if self.consumer and node == self.consumer[0]:
            self.hb_last = ts
            self.hb_timed_out = False

    def check_consumer(self, now):
        if not self.consumer or self.hb_last is None or self.hb_timed_out:
            return
        gap = now - self.hb_last
        if gap > self.consumer[1]:
            self.hb_timed_out = True
            self.consumer_timeouts.append({"t": round(self.b.t(now), 4), "state": self.s402,
                                           "gap_ms": round(gap * 1e3, 1), "speed": round(self.v, 1)})
            self.send_emcy(0x8130, 0x11)
            self.abort_connection("heartbeat")

    def abort_connection(self, why):
        option = self.get(0x6007)
        if option == 1:
            self.fault(0x8130 if why == "heartbeat" else 0x8100)
        elif option == 2 and self.s402 in (RSO, SO, OE, QSA):
            self.to(SOD, f"abort connection ({why}): disable voltage")
        elif option == 3 and self.s402 == OE:
            self.to(QSA, f"abort connection ({why}): quick stop")

    # --- faults --------------------------------------------------------------------------------
    def send_emcy(self, code, register):
        self.error_code = code
        self.error_register = register
        self.node.emcy.send(code, register)

    def fault(self, code):
        if self.s402 in (FAULT, FRA):
            return
        self.send_emcy(code, 0x01 | (0x10 if code & 0xFF00 == 0x8100 else 0))
        self.to(FRA, "13")

    # --- power state machine --------------------------------------------------------------
    def to(self, state, transition):
        if state != self.s402 or not self.states:
            self.states.append([round(self.b.t_event(), 4), state, transition])
            self.state_reported_at = None
        self.s402 = state
        if state == QSA and self.get(0x605A) == 0:
            self.to(SOD, "12 (quick stop option 0)")

    def on_controlword(self, cw):
        prev, self.cw = self.cw, cw
        s = self.s402
        if s == FAULT:
            if cw & 0x80 and not prev & 0x80:
                self.to(SOD, "15")
                self.node.emcy.reset()
                self.error_code = 0
                self.error_register = 0
            return
        if s in (FRA, NRSO):
            return
        cmd = command_of(cw)
        key = f"{s}: {cmd}"
        self.cw_by_state[key] = self.cw_by_state.get(key, 0) + 1
        if s == QSA:
            option = self.get(0x605A)
            if cmd == QUICK_STOP:
                return
            if cmd == DISABLE_VOLTAGE:
                self.to(SOD, "12")
            elif cmd == ENABLE and 5 <= option <= 8:
                self.to(OE, "16")
            else:
                # A command sent before the master could know the new state crossed the change
                # on the bus (on the slow guest a TPDO may reach it tens of ms late): not a rule
                # broken. Judged only once a statusword saying QUICK STOP ACTIVE went out
                # CROSSING_S before the command.
                ts = self.b.frame_ts
                told = self.state_reported_at
                if told is None or ts is None or ts - told < CROSSING_S:
                    if len(self.crossed) < 100:
                        self.crossed.append([round(self.b.t_event(), 4), cmd, None if told is None else round((ts - told) * 1e3, 1)])
                    return
                allowed = "Disable voltage (transition 12)" + (
                    " or Enable operation (transition 16)" if 5 <= option <= 8 else "")
                self.b.violate(self, f"CiA 402: {cmd} (controlword 0x{cw:04X}) sent in QUICK STOP ACTIVE, "
                                     f"where it has no transition: only {allowed} leaves it",
                               f"{(ts - told) * 1e3:.1f} ms after a TPDO said QUICK STOP ACTIVE")
            return
        nxt = TRANSITIONS.get((s, cmd))
        if nxt:
            self.to(*nxt)

    def set_target(self, value):
        if value != self.target and len(self.targets) < 20000:
            self.targets.append([round(self.b.t_event(), 4), value])
        self.target = value

    def effective_target(self):
        tgt = self.target
        limit = self.get(0x607F)
        if limit:
            tgt = max(-limit, min(limit, tgt))
        if self.cw & 0x100 and self.mode() == 3:
            tgt = 0  # halt
        return tgt

    def step(self, dt):
        s = self.s402
        if s == OE:
            tgt = self.effective_target()
            mode = self.mode()
            if mode == 9:
                a = A_PHYS
            elif mode == 3:
                speeding_up = abs(tgt) > abs(self.v) and tgt * self.v >= 0
                a = self.get(0x6083 if speeding_up else 0x6084) or A_PHYS
            else:
                tgt, a = 0, A_PHYS
            if tgt and abs(self.v - tgt) <= max(2.0, 0.05 * abs(tgt)):
                self.followed_s += dt
            self.max_target_oe = max(self.max_target_oe, abs(tgt))
        elif s == QSA:
            option = self.get(0x605A)
            tgt = 0
            a = {1: self.get(0x6084), 5: self.get(0x6084), 2: self.get(0x6085), 6: self.get(0x6085)}.get(option) or A_PHYS
        elif s == FRA:
            tgt, a = 0, self.get(0x6085) or A_PHYS
        else:
            tgt, a = 0, A_COAST
        self.v = approach(self.v, tgt, a * dt)
        if s == QSA and self.v == 0 and 1 <= self.get(0x605A) <= 4:
            self.to(SOD, "12 (quick stop completed)")
        if s == FRA and self.v == 0:
            self.to(FAULT, "14")

    # --- PDOs -------------------------------------------------------------------------------------
    def on_rpdo(self, cob, data, ts):
        """Whether the frame was one of this drive's RPDO COB-IDs (valid or not)."""
        for p in self.pdo_config()["rpdo"]:
            if p["cob"] & 0x7FF != cob:
                continue
            name = f"RPDO{p['k'] + 1}"
            if not p["valid"]:
                if self.node.nmt.state == "OPERATIONAL":
                    self.b.violate(self, f"CiA 301: frames on 0x{cob:03X} while {name} is invalid (bit 31 of 0x{0x1400 + p['k']:04X}:01 set): not received")
                return True
            if self.node.nmt.state != "OPERATIONAL":
                self.rpdo_not_operational += 1
                return True
            self.rpdo_lengths[name] = len(data)
            mapped = ", ".join(entry_name(e) for e in p["map"]) or "nothing"
            if len(data) < p["bytes"]:
                self.b.violate(self, f"CiA 301: {name} of {len(data)} bytes, shorter than its mapping ({p['bytes']} bytes: {mapped}): not processed, EMCY 0x8210")
                if (name, 0x8210) not in self.emcy_sent:
                    self.emcy_sent.add((name, 0x8210))
                    self.node.emcy.send(0x8210, 0x11)
                return True
            if len(data) > p["bytes"]:
                self.b.violate(self, f"CiA 301: {name} of {len(data)} bytes, longer than its mapping ({p['bytes']} bytes: {mapped}): the bytes beyond are not mapped to any object")
            if p["type"] <= 240:
                self.pending_sync_rpdo[p["k"]] = bytes(data[:p["bytes"]])
            else:
                self.apply_rpdo(p, bytes(data))
            return True
        return False

    def apply_rpdo(self, p, data):
        off = 0
        for e in p["map"]:
            index, sub, n = e >> 16, (e >> 8) & 0xFF, (e & 0xFF) // 8
            chunk = data[off:off + n]
            off += n
            value = self.var(index, sub).decode_raw(chunk)
            self.node.data_store.setdefault(index, {})[sub] = chunk
            if index == 0x6040:
                self.on_controlword(value)
            elif index == 0x60FF:
                self.set_target(value)

    def on_sync(self, ts):
        if self.node.nmt.state != "OPERATIONAL":
            return
        for k in sorted(self.pending_sync_rpdo):
            self.apply_rpdo(self.pdo_config()["rpdo"][k], self.pending_sync_rpdo[k])
        self.pending_sync_rpdo.clear()
        for p in self.pdo_config()["tpdo"]:
            if not p["valid"] or p["type"] > 240:
                continue
            rt = self.tpdo_rt.setdefault(p["k"], {"count": 0, "last": None, "t": None})
            if p["type"] == 0:
                data = self.tpdo_data(p)
                if data != rt["last"]:
                    self.send_tpdo(p, data, rt, ts)
            else:
                rt["count"] += 1
                if rt["count"] >= p["type"]:
                    rt["count"] = 0
                    self.send_tpdo(p, self.tpdo_data(p), rt, ts)

    def tpdo_data(self, p):
        return b"".join(self.node.get_data(e >> 16, (e >> 8) & 0xFF)[:(e & 0xFF) // 8] for e in p["map"])

    def send_tpdo(self, p, data, rt, now):
        self.b.network.send_message(p["cob"] & 0x7FF, data)
        rt["last"] = data
        rt["t"] = now
        name = f"TPDO{p['k'] + 1}"
        c = self.tpdo_sent.setdefault(name, {"count": 0, "bytes": len(data)})
        c["count"] += 1
        c["bytes"] = len(data)
        if self.state_reported_at is None and any(e >> 16 == 0x6041 for e in p["map"]):
            self.state_reported_at = time.time()
        if abs(self.v) >= 1.0 and any(e >> 16 == 0x606C for e in p["map"]):
            self.tpdo_velocity_moving += 1

    def event_tpdos(self, now):
        if self.node.nmt.state != "OPERATIONAL":
            return
        for p in self.pdo_config()["tpdo"]:
            if not p["valid"] or p["type"] < 254:
                continue
            rt = self.tpdo_rt.setdefault(p["k"], {"count": 0, "last": None, "t": None})
            data = self.tpdo_data(p)
            since = None if rt["t"] is None else now - rt["t"]
            if since is not None and since < p["inhibit_100us"] * 1e-4:
                continue
            timer = p["event_ms"] and since is not None and since >= p["event_ms"] * 1e-3
            if data != rt["last"] or timer:
                self.send_tpdo(p, data, rt, now)

    def state_at(self, t):
        """The state after everything that happened by t; the states' times are rounded to
        0.1 ms, so a change made by the frame stamped t (the master's last, say) counts."""
        i = bisect.bisect_right([s[0] for s in self.states], round(t, 4) + 1e-9) - 1
        return self.states[i][1] if i >= 0 else NRSO

    def report(self):
        return {
            "final_state": self.s402, "final_nmt": self.node.nmt.state, "states": self.states,
            "nmt": self.nmt_log, "resets": self.resets, "boots": self.boots,
            "sdo": self.sdo_log, "refused": self.refused, "pdo_at_start": self.pdo_at_start,
            "pdo_now": self.pdo_summary(), "targets": self.targets,
            "followed_s": round(self.followed_s, 3), "max_target_oe": self.max_target_oe,
            "tpdo_sent": self.tpdo_sent, "tpdo_velocity_while_moving": self.tpdo_velocity_moving,
            "rpdo_lengths": self.rpdo_lengths, "rpdo_not_operational": self.rpdo_not_operational,
            "consumer": self.consumer, "consumer_timeouts": self.consumer_timeouts, "sdo_retries": self.sdo_retries,
            "commands_crossing_a_state_change": self.crossed,
            "commands_by_state": self.cw_by_state,
        }


class Bench:
    def __init__(self, bus, args):
        self.bus = bus
        self.args = args
        self.t0 = time.time()
        self.network = RecordingNetwork(bus)
        self.frame_ts = None  # the kernel's stamp of the frame in hand
        self.sync_ts = []  # the master's SYNCs: it sends one every cycle
        self.after_store = []
        self.violations = {}
        refuse = None
        if args.abort:
            i, s = args.abort.split(":")
            refuse = (int(i, 0), int(s, 0))
        eds = args.eds
        self.drives = {n: Drive(self, n, eds, refuse if n == 2 else None) for n in (1, 2)}
        self.master_hb = {}
        self.last_master_frame = None
        self.t_term = None
        self.fault_injected = None
        self.rx = 0
        self.done = False
        self.moving = False

    def now(self):
        return time.time()

    def t(self, ts=None):
        return (time.time() if ts is None else ts) - self.t0

    def t_event(self):
        """When what is being done now happened on the bus: the kernel's stamp of the frame in
        hand (it may be read late, behind a queue), else now. States and targets are kept on
        this timeline, the one of the master's frames and of the SIGTERM."""
        return self.t(self.frame_ts)

    def violate(self, drive, rule, example=None):
        v = self.violations.get(rule)
        if v is None:
            self.violations[rule] = {"rule": rule, "nodes": [drive.id] if drive else [], "first_t": round(self.t(), 4), "count": 1}
            if example:
                self.violations[rule]["first"] = example
        else:
            v["count"] += 1
            if drive and drive.id not in v["nodes"]:
                v["nodes"].append(drive.id)

    def on_frame(self, msg):
        self.rx += 1
        if msg.is_error_frame or msg.is_extended_id:
            return
        cid = msg.arbitration_id
        data = bytes(msg.data)
        ts = msg.timestamp
        own = cid & 0x7F in self.drives and cid & 0x780 in (0x700, 0x080, 0x180, 0x280, 0x380, 0x480, 0x580)
        if own:
            return  # our own heartbeats (the kernel's broadcast manager sends them from another socket)
        self.last_master_frame = ts
        if msg.is_remote_frame:
            self.violate(None, f"CiA 301: remote frame on 0x{cid:03X} (these drives allow no RTR)")
            return
        if cid == 0:
            if len(data) != 2:
                self.violate(None, f"CiA 301: NMT frame of {len(data)} bytes (it has 2)")
                return
            if data[0] not in NMT_NAMES:
                self.violate(None, f"CiA 301: NMT command specifier 0x{data[0]:02X} does not exist")
                return
            for d in self.drives.values():
                if data[1] in (0, d.id):
                    d.on_nmt(data[0], ts)
            return
        for d in self.drives.values():
            if d.booting_until is None and cid == d.get(0x1005) & 0x7FF:
                if len(data) != 0:
                    self.violate(None, f"CiA 301: SYNC with {len(data)} data bytes (0x1019 does not exist: no counter)")
                d.on_sync(ts)
        if cid == 0x80:
            if len(self.sync_ts) < 200000:
                self.sync_ts.append(ts)
            return
        if 0x701 <= cid <= 0x77F:
            node = cid - 0x700
            if len(data) != 1 or data[0] & 0x7F not in (0x00, 0x04, 0x05, 0x7F):
                self.violate(None, f"CiA 301: heartbeat of node {node} is {data.hex() or 'empty'} (one byte: 0x00, 0x04, 0x05 or 0x7F)")
            self.master_hb.setdefault(node, []).append(ts)
            for d in self.drives.values():
                d.on_heartbeat(node, ts)
            return
        if 0x601 <= cid <= 0x67F:
            d = self.drives.get(cid - 0x600)
            if d:
                d.on_sdo(data, ts)
            return
        for d in self.drives.values():
            if d.booting_until is None and d.on_rpdo(cid, data, ts):
                return

    def tick(self, now, dt, drained=True):
        for d in self.drives.values():
            if d.booting_until is not None:
                if now >= d.booting_until:
                    d.finish_boot()
                continue
            d.step(dt)
            if drained:
                d.check_consumer(now)
            d.event_tpdos(now)

    def poll_files(self):
        a = self.args
        if a.fault_trigger and self.fault_injected is None and os.path.exists(a.fault_trigger):
            self.fault_injected = round(self.t(), 4)
            self.drives[1].fault(0x1000)
        if a.term_file and self.t_term is None and os.path.exists(a.term_file):
            # the phase script writes when it sent SIGTERM (CLOCK_REALTIME); read late, the
            # file's time is still the signal's
            try:
                self.t_term = float(open(a.term_file).read().split()[0]) - self.t0
            except (ValueError, IndexError, OSError):
                self.t_term = self.t()
        if a.stop_file and os.path.exists(a.stop_file):
            self.done = True
        if a.moving_file:
            # there while every drive is enabled and commanded to move: the SIGTERM checks'
            # precondition (the phase script waits for it)
            moving = all(d.s402 == OE and d.target != 0 for d in self.drives.values())
            if moving != self.moving:
                self.moving = moving
                if moving:
                    with open(a.moving_file, "w") as f:
                        f.write(f"{self.t():.4f}\n")
                elif os.path.exists(a.moving_file):
                    os.remove(a.moving_file)

    def run(self):
        next_tick = time.time()
        last_tick = next_tick
        ticks = 0
        stall = 0.0
        while not self.done:
            msg = self.bus.recv(max(0.0, next_tick - time.time()))
            # Frames until the tick is due, not until none is queued: on the slow guest frames
            # can come faster than this loop takes them, and a loop that drains first starved
            # its own ticks for seconds (the velocity model frozen, TPDOs reporting a stale
            # speed, the trigger files unread). A tick taken with frames still queued does not
            # judge the heartbeat consumer: a heartbeat may be among them.
            drained = True
            while msg is not None:
                self.frame_ts = msg.timestamp
                try:
                    self.on_frame(msg)
                finally:
                    self.frame_ts = None
                if time.time() >= next_tick + PERIOD_S:
                    drained = False
                    break
                msg = self.bus.recv(0.0)
            now = time.time()
            if now < next_tick:
                continue
            dt = now - last_tick
            if dt > stall:
                stall = dt
                self.longest_tick_gap_at = round(self.t(now), 3)
            last_tick = now
            self.tick(now, min(dt, 0.02), drained)
            ticks += 1
            next_tick += PERIOD_S
            if next_tick < now:
                next_tick = now + PERIOD_S
            if ticks % 20 == 0:
                self.poll_files()
                if self.t() > self.args.duration_s:
                    self.done = True
        self.longest_tick_gap_ms = round(stall * 1e3, 1)

    def sync_median_ms(self):
        """The master's cycle as the bus saw it: the median interval of its SYNCs after its
        first 0.5 s."""
        ts = [t for t in self.sync_ts if self.sync_ts and t - self.sync_ts[0] > 0.5]
        iv = [(b - a) * 1e3 for a, b in zip(ts, ts[1:])]
        return round(statistics.median(iv), 3) if iv else None

    # --- the scenario's checks ---------------------------------------------------------------------
    def evaluate(self):
        checks = []

        def check(ok, rule, detail="", not_measured=None):
            """not_measured: why the rule could not be judged (its precondition was never
            reached); such a check is not ok, and is reported as "not measured", not as broken."""
            c = {"rule": rule, "ok": bool(ok) and not not_measured, "detail": detail}
            if not_measured:
                c["not_measured"] = not_measured
            checks.append(c)

        scenario = self.args.scenario
        t_last = self.t(self.last_master_frame) if self.last_master_frame else None
        # (e) the master's heartbeat
        hb = self.master_hb.get(0x7E) or max(self.master_hb.values(), key=len, default=[])
        if len(hb) > 20:
            iv = [(b - a) * 1e3 for a, b in zip(hb, hb[1:]) if a - hb[0] > 0.5]
            med = statistics.median(iv) if iv else float("nan")
            self.hb_figures = {"count": len(hb), "median_ms": round(med, 2),
                               "p90_ms": round(sorted(iv)[int(0.9 * (len(iv) - 1))], 2) if iv else None,
                               "max_ms": round(max(iv), 2) if iv else None}
            check(8.0 <= med <= 12.0, "CiA 301 heartbeat (e): the master's heartbeat period median is 10 ms +/- 2 ms",
                  f"median {med:.2f} ms over {len(iv)} intervals")
        else:
            self.hb_figures = {"count": len(hb)}
            check(False, "CiA 301 heartbeat (e): the master's heartbeat period median is 10 ms +/- 2 ms",
                  f"only {len(hb)} master heartbeats seen")
        for n, d in self.drives.items():
            # consumer heartbeat: a timeout while the master was still sending, or while the
            # drive was enabled, is the master's (or the bus's) failure
            bad = []
            for to in d.consumer_timeouts:
                to["master_alive_after"] = t_last is not None and t_last > to["t"] + 0.01
                if to["master_alive_after"] or to["state"] in (OE, QSA):
                    bad.append(to)
            check(not bad, f"CiA 301 heartbeat (d): drive {n}'s consumer-heartbeat timeout did not fire while the master ran or the drive was enabled",
                  "; ".join(f"fired at {to['t']:.3f} s after {to['gap_ms']} ms, drive in {to['state']}, master "
                            f"{'still sending' if to['master_alive_after'] else 'gone'}" for to in d.consumer_timeouts) or "never fired")
            if scenario == "full":
                started = [s for s in d.states if s[1] == OE]
                check(started, f"CiA 402 (b): drive {n} reached OPERATION ENABLED",
                      f"states seen: {sorted({s[1] for s in d.states})}; commands by state: {d.cw_by_state}")
                pdo = d.pdo_at_start[-1]["pdo"] if d.pdo_at_start else d.pdo_summary()
                rx_maps = [m for k, p in pdo.items() if k.startswith("RPDO") and p["valid"] for m in p["map"]]
                tx_maps = [m for k, p in pdo.items() if k.startswith("TPDO") and p["valid"] for m in p["map"]]
                check(d.followed_s >= 0.1, f"CiA 402 (b): drive {n} followed a nonzero target velocity in OPERATION ENABLED",
                      f"followed {d.followed_s:.2f} s, largest target {d.max_target_oe}; valid RPDOs at NMT start map {rx_maps}, "
                      f"RPDO lengths received {d.rpdo_lengths}")
                check(d.tpdo_velocity_moving > 0, f"CiA 301/402 (b): drive {n} sent its velocity actual (0x606C) in a TPDO while turning",
                      f"valid TPDOs at NMT start map {tx_maps}; sent {d.tpdo_sent}")
                # (d) SIGTERM
                if self.t_term is None:
                    check(False, f"CiA 402 (d): after SIGTERM the targets to drive {n} ramp down to 0 before it is disabled",
                          not_measured="the drives never saw the SIGTERM (no --term-file, or it never appeared)")
                else:
                    end_state = d.state_at(t_last) if t_last else d.s402
                    check(end_state != OE and d.s402 != OE, f"CiA 402 (d): after SIGTERM drive {n} is not left in OPERATION ENABLED",
                          f"state at the master's last frame: {end_state}, at the end: {d.s402}")
                    before = [v for t, v in d.targets if t <= self.t_term]
                    v0 = before[-1] if before else 0
                    enabled_at_term = d.state_at(self.t_term) == OE
                    t_off = next((s[0] for s in d.states if s[0] > self.t_term and s[1] != OE), None) if enabled_at_term else None
                    after = [v for t, v in d.targets if t > self.t_term and (t_off is None or t <= t_off)]
                    seq = [v0] + after
                    steps = [abs(b - a) for a, b in zip(seq, seq[1:])]
                    ok = v0 != 0 and seq[-1] == 0 and len(after) >= 3 and max(steps, default=0) <= 0.25 * abs(v0)
                    # The ramp is judged only where there was one to make: the drive enabled and
                    # commanded to move when SIGTERM came. A drive still being started then
                    # (a guest that stalled seconds at start-up) has nothing to ramp down.
                    precondition = None
                    if not enabled_at_term or v0 == 0:
                        precondition = (f"drive {n} was in {d.state_at(self.t_term)} with target {v0} at SIGTERM "
                                        f"({self.t_term:.3f} s): never enabled and moving by then, so nothing to ramp down")
                    check(ok, f"CiA 402 (d): after SIGTERM the targets to drive {n} ramp down to 0 before it is disabled",
                          f"target at SIGTERM {v0}, then {len(after)} changes, largest step {max(steps, default=0)}, last {seq[-1]}"
                          + (f"; left OPERATION ENABLED at {t_off:.3f} s" if t_off else "")
                          + ("" if enabled_at_term else f"; in {d.state_at(self.t_term)} at SIGTERM"),
                          not_measured=precondition)
            if scenario == "abort" and d.refuse:
                check(d.refused, f"(f) setup: the master wrote {obj_name(*d.refuse)} to drive {n}, which refused it (abort 0x06090030)",
                      f"refused at {d.refused[:5]}")
                if d.refused:
                    first = d.refused[0]
                    span = (t_last or self.t()) - first
                    worst = max((sum(1 for u in d.resets if t <= u < t + 5.0) for t in d.resets if t >= first - 1.0), default=0)
                    check(worst <= 2, f"CiA 301 NMT (f): the master does not reset drive {n} in a loop after the abort (at most 2 resets in 5 s)",
                          f"{worst} resets within 5 s (resets at {d.resets[:12]}), watched {span:.1f} s after the abort")
                check(not any(s[1] == OE for s in d.states), f"CiA 402 (f): the master never enables drive {n} after its configuration was refused",
                      f"states: {d.states[-8:]}")
        for v in self.violations.values():
            check(False, v["rule"], f"{v['count']}x, first at {v['first_t']:.3f} s, node(s) {v['nodes']}"
                  + (f" ({v['first']})" if v.get("first") else ""))
        return checks

    def result(self):
        checks = self.evaluate()
        return {
            "script": "canopen_drives", "scenario": self.args.scenario,
            "canopen": canopen.__version__, "python_can": can.__version__,
            "interface": f"{self.args.interface}:{self.args.iface}",
            "t_term": self.t_term and round(self.t_term, 4),
            "t_last_master_frame": self.last_master_frame and round(self.t(self.last_master_frame), 4),
            "fault_injected": self.fault_injected, "refuse": self.args.abort,
            "frames_received": self.rx, "frames_sent": self.network.sent,
            "send_errors": getattr(self.network, "send_errors", 0),
            "longest_tick_gap_ms": getattr(self, "longest_tick_gap_ms", None),
            "longest_tick_gap_at_s": getattr(self, "longest_tick_gap_at", None),
            "t0_wall": round(self.t0, 6),
            "master_heartbeat": self.hb_figures,
            "master_sync_median_ms": self.sync_median_ms(),
            "checks": checks,
            "violations": list(self.violations.values()),
            "nodes": {str(n): d.report() for n, d in self.drives.items()},
        }


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iface", default="vcan0")
    p.add_argument("--interface", default="socketcan", help="python-can interface (virtual for host tests)")
    p.add_argument("--eds", default=os.path.join(HERE, "factory-cia402.eds"))
    p.add_argument("--out", required=True)
    p.add_argument("--scenario", choices=("full", "abort"), default="full")
    p.add_argument("--fault-trigger", help="node 1 faults (EMCY 0x1000) when this file appears")
    p.add_argument("--abort", help="INDEX:SUB that node 2 refuses to be written (abort 0x06090030)")
    p.add_argument("--term-file", help="appears when the master is sent SIGTERM")
    p.add_argument("--stop-file", help="the run ends when this file appears")
    p.add_argument("--ready-file", help="written once the drives have booted")
    p.add_argument("--moving-file", help="there while every drive is enabled and commanded to move")
    p.add_argument("--duration-s", type=float, default=60.0)
    return p.parse_args(argv)


def main(argv=None, bus=None):
    args = parse(argv)
    own_bus = bus is None
    if own_bus:
        bus = can.Bus(interface=args.interface, channel=args.iface)
    bench = Bench(bus, args)
    try:
        if args.ready_file:
            # booted first: the master must find them (it resets them anyway)
            while any(d.booting_until is not None for d in bench.drives.values()):
                bench.tick(time.time(), 0.0)
                time.sleep(0.005)
            with open(args.ready_file, "w") as f:
                f.write("ready\n")
        bench.run()
    finally:
        for d in bench.drives.values():
            d.node.nmt.stop_heartbeat()
        res = bench.result()
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
        if own_bus:
            bus.shutdown()
    bad = [c for c in res["checks"] if not c["ok"]]
    print(f"canopen_drives: {len(res['checks']) - len(bad)} checks passed, {len(bad)} failed", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
