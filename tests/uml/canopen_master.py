#!/usr/bin/env python3
"""Qolo's simulated wheel drive (qolo-can-drives --nodes 1) against the `canopen` package's
master: canopen.Network and canopen.BaseNode402 with tests/uml/qolo-sim-drive.eds, checking
CiA 301 / CiA 402 rules on the drive with code this project did not write.

Checks, in order (each names its rule; the JSON result lists them all):
  SDO upload of 0x1000 (profile 402), 0x1018:1..4, 0x6502 (pv / csv); 0x1017 reads back,
  heartbeats at that period, 0 stops them; NMT reset communication is followed by a boot-up
  and brings 0x1017 back to its default; the PDO configuration (canopen's PdoMap.read()) is the
  CiA 402 predefined connection set; TPDO1 remapped with canopen's PDO API (clear,
  add_variable, trans_type, enabled, save) and sent on every SYNC; canopen's
  setup_402_state_machine(), op_mode, state = 'OPERATION ENABLED' through transitions 2, 3, 4;
  0x606C approaches a target written to 0x60FF; quick stop in OPERATION ENABLED gives QUICK
  STOP ACTIVE (11) and the wheel stops; Disable voltage leaves it (12); quick stop in SWITCHED
  ON (10) and READY TO SWITCH ON (7) gives SWITCH ON DISABLED; SDO aborts 0x06010002 (write
  to 0x6041), 0x06020000 (no object), 0x06090011 (no sub-index); a client's abort frame is
  not answered.

  canopen_master.py --iface vcan0 --out R.json [--node 1] [--eds ...] [--interface socketcan]
"""
import argparse
import json
import os
import statistics
import sys
import threading
import time

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

HERE = os.path.dirname(os.path.abspath(__file__))


class Recorder(can.Listener):
    """Every frame on the bus, with its (kernel) time stamp."""

    def __init__(self):
        self.frames = []
        self.lock = threading.Lock()

    def on_message_received(self, msg):
        if msg.is_error_frame:
            return
        with self.lock:
            self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))

    def since(self, t, cob=None):
        with self.lock:
            return [f for f in self.frames if f[0] >= t and (cob is None or f[1] == cob)]


class Conformance:
    def __init__(self, args, bus=None):
        self.args = args
        self.checks = []
        self.notes = {}
        self.rec = Recorder()
        self.net = canopen.Network(bus)
        self.net.listeners.append(self.rec)
        if bus is None:
            self.net.connect(interface=args.interface, channel=args.iface)
        else:
            self.net.connect()
        self.node = canopen.BaseNode402(args.node, args.eds)
        self.net.add_node(self.node)
        # the guest is slow: be loose on timing, strict on rules
        self.node.sdo.RESPONSE_TIMEOUT = 1.0
        self.node.sdo.MAX_RETRIES = 2
        self.node.TIMEOUT_SWITCH_STATE_SINGLE = 2.0
        self.node.TIMEOUT_SWITCH_STATE_FINAL = 6.0
        self.node.TIMEOUT_SWITCH_OP_MODE = 3.0
        self.node.TIMEOUT_CHECK_TPDO = 1.0
        self.id = args.node

    def check(self, ok, rule, detail=""):
        self.checks.append({"rule": rule, "ok": bool(ok), "detail": detail})
        print(("ok    " if ok else "FAIL  ") + rule + (f" ({detail})" if detail else ""), file=sys.stderr)
        return ok

    def expect_abort(self, fn, code, rule):
        try:
            fn()
            return self.check(False, rule, "no abort: the transfer succeeded")
        except SdoAbortedError as e:
            return self.check(e.code == code, rule, f"abort 0x{e.code:08X}")
        except SdoCommunicationError as e:
            return self.check(False, rule, f"no answer: {e}")

    def wait_state(self, want, timeout=2.0):
        end = time.monotonic() + timeout
        seen = []
        while time.monotonic() < end:
            try:
                self.node.check_statusword(0.5)
            except RuntimeError:
                pass
            s = self.node.state
            if not seen or seen[-1] != s:
                seen.append(s)
            if s == want:
                return True, seen
        return False, seen

    def run(self):
        node, nid = self.node, self.id
        # 0. the drive is there (its process may start after us, or we after it)
        end = time.monotonic() + self.args.wait_s
        device_type = None
        while time.monotonic() < end:
            try:
                device_type = node.sdo.upload(0x1000, 0)
                break
            except (SdoCommunicationError, SdoAbortedError) as e:
                last = str(e)
                time.sleep(0.2)
        if not self.check(device_type is not None, f"CiA 301: node {nid} answers an SDO upload of 0x1000",
                          "" if device_type is not None else f"no answer in {self.args.wait_s} s: {last}"):
            return
        dt = int.from_bytes(device_type, "little")
        self.check(dt & 0xFFFF == 402, "CiA 402: 0x1000 (device type) names profile 402 in its low 16 bits", f"0x{dt:08X}")
        # 1. identity
        try:
            highest = node.sdo.upload(0x1018, 0)[0]
            ident = [int.from_bytes(node.sdo.upload(0x1018, s), "little") for s in range(1, 5)]
            self.notes["identity"] = [f"0x{v:08X}" for v in ident]
            self.check(highest >= 4, "CiA 301: 0x1018 (identity) has sub-indices 1..4, all readable",
                       f"0x1018:00 = {highest}, vendor/product/revision/serial = {self.notes['identity']}")
        except (SdoAbortedError, SdoCommunicationError) as e:
            self.check(False, "CiA 301: 0x1018 (identity) has sub-indices 1..4, all readable", str(e))
        # 2. supported drive modes
        modes = 0
        try:
            modes = node.sdo[0x6502].raw
            self.check(modes & 0x104, "CiA 402: 0x6502 (supported drive modes) lists pv (bit 2) or csv (bit 8)", f"0x{modes:08X}")
        except (SdoAbortedError, SdoCommunicationError) as e:
            self.check(False, "CiA 402: 0x6502 (supported drive modes) lists pv (bit 2) or csv (bit 8)", str(e))
        self.eds_sweep()
        self.heartbeat()
        self.reset_communication()
        self.pdos()
        self.state_machine(modes)
        self.aborts()
        try:
            node.state = "SWITCH ON DISABLED"
        except Exception:
            pass

    def eds_sweep(self):
        """Every object of the EDS, uploaded from the drive as delivered: there, of its data
        type's size, and at the EDS default (but for the objects that report live values)."""
        node = self.node
        od = node.object_dictionary
        live = {0x1001, 0x603F, 0x6041, 0x606C}
        missing, size, value, write_only = [], [], [], []
        count = 0
        for index in od:
            obj = od[index]
            for v in [obj] if isinstance(obj, canopen.objectdictionary.ODVariable) else list(obj.values()):
                name = f"0x{v.index:04X}:{v.subindex:02X}"
                if not v.readable:
                    write_only.append(v)
                    continue
                count += 1
                try:
                    data = node.sdo.upload(v.index, v.subindex)
                except SdoAbortedError as e:
                    missing.append(f"{name} (abort 0x{e.code:08X})")
                    continue
                except SdoCommunicationError as e:
                    missing.append(f"{name} ({e})")
                    continue
                if v.data_type in canopen.objectdictionary.datatypes.NUMBER_TYPES and 8 * len(data) != len(v):
                    size.append(f"{name}: {len(data)} bytes, the EDS says {len(v) // 8}")
                elif v.default is not None and v.index not in live and v.decode_raw(data) != v.default:
                    value.append(f"{name} = {v.decode_raw(data)!r}, the EDS says {v.default!r}")
        self.check(not missing, f"EDS: every readable object of {os.path.basename(self.args.eds)} answers an SDO upload",
                   f"{count} objects; missing: {missing}")
        self.check(not size, "CiA 301: every object uploads with its data type's size (as the EDS declares)", f"{size}")
        self.check(not value, f"EDS: the drive is delivered with the defaults {os.path.basename(self.args.eds)} declares", f"{value}")
        for v in write_only[:1]:
            self.expect_abort(lambda: node.sdo.upload(v.index, v.subindex), 0x06010001,
                              f"CiA 301: an SDO upload of the write-only 0x{v.index:04X}:{v.subindex:02X} aborts 0x06010001")

    def heartbeat(self):
        node, nid = self.node, self.id
        hb = 0x700 + nid
        try:
            node.sdo[0x1017].raw = 100
            back = node.sdo[0x1017].raw
            self.check(back == 100, "CiA 301: 0x1017 (producer heartbeat time) reads back what was written", f"wrote 100, read {back}")
            t = time.time()
            time.sleep(1.3)
            frames = [f for f in self.rec.since(t + 0.15, hb)]
            iv = [(b[0] - a[0]) * 1e3 for a, b in zip(frames, frames[1:])]
            med = statistics.median(iv) if iv else None
            states = sorted({f[2].hex() for f in frames})
            self.check(med is not None and 70 <= med <= 130,
                       "CiA 301: heartbeats appear at the 0x1017 period (100 ms, +/-30 % in the guest)",
                       f"{len(frames)} heartbeats, median interval {med and round(med, 1)} ms, payloads {states}")
            self.check(frames and all(len(f[2]) == 1 and f[2][0] in (0x04, 0x05, 0x7F) for f in frames),
                       "CiA 301: a heartbeat is one byte, the NMT state (0x04, 0x05 or 0x7F)", f"payloads {states}")
            node.sdo[0x1017].raw = 0
            t = time.time()
            time.sleep(1.0)
            late = self.rec.since(t + 0.25, hb)
            self.check(not late, "CiA 301: 0x1017 = 0 stops the heartbeat", f"{len(late)} heartbeats 0.25..1.0 s after")
        except (SdoAbortedError, SdoCommunicationError) as e:
            self.check(False, "CiA 301: 0x1017 (producer heartbeat time) reads back what was written", str(e))

    def reset_communication(self):
        node, nid = self.node, self.id
        try:
            node.sdo[0x1017].raw = 250
        except (SdoAbortedError, SdoCommunicationError):
            pass
        t = time.time()
        node.nmt.send_command(0x82)
        boot = None
        end = time.monotonic() + 3.0
        while time.monotonic() < end and boot is None:
            time.sleep(0.02)
            boot = next((f for f in self.rec.since(t, 0x700 + nid) if f[2] == b"\x00"), None)
        self.check(boot is not None, "CiA 301: NMT reset communication is followed by a boot-up message (0x700+node, [00])",
                   f"after {round((boot[0] - t) * 1e3, 1)} ms" if boot else "none within 3 s")
        time.sleep(0.1)
        try:
            default = node.object_dictionary[0x1017].default
            back = node.sdo[0x1017].raw
            self.check(back == default, "CiA 301: reset communication brings 0x1017 back to its default",
                       f"wrote 250 before the reset, read {back}, EDS default {default}")
        except (SdoAbortedError, SdoCommunicationError) as e:
            self.check(False, "CiA 301: reset communication brings 0x1017 back to its default", str(e))
        node.nmt.state = "PRE-OPERATIONAL"

    def pdos(self):
        node, nid = self.node, self.id
        try:
            node.tpdo.read()
            node.rpdo.read()
        except (SdoAbortedError, SdoCommunicationError) as e:
            self.check(False, "CiA 301: the PDO configuration reads with canopen's PdoMap.read()", str(e))
            return
        self.check(True, "CiA 301: the PDO configuration reads with canopen's PdoMap.read()")

        def desc(p):
            return {"cob_id": f"0x{p.cob_id:X}" if p.cob_id is not None else None, "enabled": p.enabled,
                    "type": p.trans_type, "map": [f"0x{v.index:04X}:{v.subindex:02X}" for v in p.map]}

        self.notes["pdo_factory"] = {f"RPDO{k}": desc(node.rpdo[k]) for k in node.rpdo.map} | {
            f"TPDO{k}": desc(node.tpdo[k]) for k in node.tpdo.map}
        f = self.notes["pdo_factory"]

        def is_(name, cob, enabled, objects):
            p = f.get(name)
            return p is not None and p["enabled"] == enabled and (not enabled or (
                p["cob_id"] == f"0x{cob:X}" and p["map"] == [f"0x{o:04X}:00" for o in objects]))

        self.check(is_("RPDO1", 0x200 + nid, True, [0x6040]),
                   f"CiA 402 predefined connection set: RPDO1 valid on 0x{0x200 + nid:X}, mapping 0x6040 only", json.dumps(f.get("RPDO1")))
        self.check(is_("TPDO1", 0x180 + nid, True, [0x6041]),
                   f"CiA 402 predefined connection set: TPDO1 valid on 0x{0x180 + nid:X}, mapping 0x6041 only", json.dumps(f.get("TPDO1")))
        self.check(is_("TPDO2", 0x280 + nid, True, [0x6041, 0x6061]),
                   f"CiA 402 predefined connection set: TPDO2 valid on 0x{0x280 + nid:X}, mapping 0x6041 and 0x6061", json.dumps(f.get("TPDO2")))
        self.check(is_("TPDO3", 0, False, []) and is_("TPDO4", 0, False, []),
                   "CiA 402 predefined connection set: TPDO3 and TPDO4 invalid", json.dumps([f.get("TPDO3"), f.get("TPDO4")]))
        # remap with canopen's own PDO API: TPDO1 = statusword + velocity actual on every SYNC
        try:
            t = node.tpdo[1]
            t.clear()
            t.add_variable(0x6041)
            t.add_variable(0x606C)
            t.trans_type = 1
            t.enabled = True
            t.save()
            r = node.rpdo[1]
            r.clear()
            r.add_variable(0x6040)
            r.trans_type = 255
            r.enabled = True
            r.save()
            self.check(True, "CiA 301: TPDO1 (0x6041, 0x606C, type 1) and RPDO1 (0x6040, type 255) remapped with canopen's PdoMap.save()")
        except (SdoAbortedError, SdoCommunicationError) as e:
            self.check(False, "CiA 301: TPDO1 (0x6041, 0x606C, type 1) and RPDO1 (0x6040, type 255) remapped with canopen's PdoMap.save()", str(e))
            return
        try:
            node.tpdo.read()
            now = desc(node.tpdo[1])
            self.check(now["map"] == ["0x6041:00", "0x606C:00"] and now["type"] == 1 and now["enabled"],
                       "CiA 301: the new TPDO1 mapping reads back", json.dumps(now))
        except (SdoAbortedError, SdoCommunicationError) as e:
            self.check(False, "CiA 301: the new TPDO1 mapping reads back", str(e))

    def state_machine(self, modes):
        node, nid = self.node, self.id
        try:
            node.setup_402_state_machine()
        except Exception as e:
            self.check(False, "canopen: setup_402_state_machine() on the drive", f"{type(e).__name__}: {e}")
            return
        self.check(0x6041 in node.tpdo_values and 0x6040 in node.rpdo_pointers,
                   "canopen: setup_402_state_machine() finds the statusword in a TPDO and the controlword in an RPDO")
        node.nmt.state = "OPERATIONAL"
        self.net.sync.start(0.01)
        t = time.time()
        time.sleep(1.0)
        # SocketCAN hands us the SYNCs of canopen's producer (the kernel's broadcast manager
        # sends them from another socket); python-can's virtual bus does not: count periods then
        syncs = len(self.rec.since(t + 0.1, 0x80)) or round(0.9 / 0.01)
        tpdo1 = self.rec.since(t + 0.1, 0x180 + nid)
        lengths = sorted({len(f[2]) for f in tpdo1})
        self.check(len(tpdo1) >= 0.8 * syncs and lengths == [6],
                   "CiA 301: TPDO1 (type 1) is sent on every SYNC in OPERATIONAL, 6 bytes as mapped",
                   f"{len(tpdo1)} TPDO1 for {syncs} SYNC, lengths {lengths}")
        # 'PROFILED VELOCITY' if the drive has it, else cyclic synchronous velocity
        mode = "PROFILED VELOCITY" if modes & 0x4 else "CYCLIC SYNCHRONOUS VELOCITY"
        code = {"PROFILED VELOCITY": 3, "CYCLIC SYNCHRONOUS VELOCITY": 9}[mode]
        try:
            node.op_mode = mode
            shown = node.sdo[0x6061].raw
            self.check(shown == code, f"CiA 402: 0x6061 shows the mode written to 0x6060 ({mode})", f"0x6061 = {shown}")
        except (SdoAbortedError, SdoCommunicationError, TypeError) as e:
            self.check(False, f"CiA 402: 0x6061 shows the mode written to 0x6060 ({mode})", str(e))
        try:
            node.sdo[0x605A].raw = 6  # quick stop ramp, then stay in QUICK STOP ACTIVE
        except (SdoAbortedError, SdoCommunicationError) as e:
            self.notes["0x605A=6"] = str(e)
        # Every TPDO that carries the statusword: canopen steps on whichever comes first (the
        # predefined TPDO2 sends 0x6041 on change, before TPDO1's next SYNC), so watching TPDO1
        # alone misses a state canopen saw and acted on within one SYNC period.
        path = []
        def seen(_m):
            if not path or path[-1] != node.state:
                path.append(node.state)
        for pdo in node.tpdo.map.values():
            if pdo.enabled and any(v.index == 0x6041 for v in pdo):
                pdo.add_callback(seen)
        try:
            node.state = "OPERATION ENABLED"
            ok = True
        except (RuntimeError, ValueError) as e:
            ok = False
            self.notes["enable_error"] = str(e)
        want = ["SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"]
        through = path[path.index(want[0]):] if want[0] in path else path
        self.check(ok and node.state == "OPERATION ENABLED" and through == want[want.index(through[0]):] if through and through[0] in want else False,
                   "CiA 402: canopen's state = 'OPERATION ENABLED' gets there through transitions 2, 3, 4",
                   f"states seen {path}")
        if node.state != "OPERATION ENABLED":
            return
        target = 200
        try:
            node.sdo[0x60FF].raw = target
        except (SdoAbortedError, SdoCommunicationError) as e:
            self.check(False, "CiA 402: 0x606C (velocity actual) approaches the target written to 0x60FF", str(e))
            return
        samples = []
        end = time.monotonic() + 4.0
        while time.monotonic() < end:
            node.tpdo[1].wait_for_reception(0.5)
            samples.append(node.tpdo_values.get(0x606C, 0))
            if abs(samples[-1] - target) <= 0.05 * target:
                break
        best = min((abs(s - target) for s in samples), default=target)
        self.check(best <= 0.5 * target and samples and samples[-1] * target > 0,
                   f"CiA 402: 0x606C (velocity actual) approaches the target written to 0x60FF ({target})",
                   f"0x606C went {samples[:1]} .. {samples[-1:]}, closest {target - best if best <= target else None}, {len(samples)} samples")
        moving = samples[-1] if samples else 0
        # quick stop while moving: QUICK STOP ACTIVE, and the wheel stops there
        try:
            node.controlword = 0x0002
        except Exception as e:
            self.notes["quick_stop_error"] = str(e)
        reached, seen = self.wait_state("QUICK STOP ACTIVE", 2.0)
        self.check(reached, "CiA 402: Quick stop in OPERATION ENABLED gives QUICK STOP ACTIVE (transition 11)", f"states seen {seen}")
        if reached:
            stop = []
            end = time.monotonic() + 4.0
            while time.monotonic() < end:
                node.tpdo[1].wait_for_reception(0.5)
                stop.append(node.tpdo_values.get(0x606C, 0))
                if stop[-1] == 0:
                    break
            self.check(stop and stop[-1] == 0, "CiA 402: the wheel stops in QUICK STOP ACTIVE",
                       f"0x606C from {moving} to {stop[-1:] or None} in {len(stop)} SYNC periods; 0x605A note {self.notes.get('0x605A=6', 'set to 6')}")
            node.controlword = 0x0000
            reached, seen = self.wait_state("SWITCH ON DISABLED", 2.0)
            self.check(reached, "CiA 402: Disable voltage in QUICK STOP ACTIVE gives SWITCH ON DISABLED (transition 12)", f"states seen {seen}")
        try:
            node.sdo[0x60FF].raw = 0
        except (SdoAbortedError, SdoCommunicationError):
            pass
        # quick stop in SWITCHED ON and in READY TO SWITCH ON: SWITCH ON DISABLED
        for where, transition in (("SWITCHED ON", "10"), ("READY TO SWITCH ON", "7")):
            try:
                node.state = where
            except (RuntimeError, ValueError) as e:
                self.check(False, f"CiA 402: Quick stop in {where} gives SWITCH ON DISABLED (transition {transition})", f"could not reach {where}: {e}")
                continue
            node.controlword = 0x0002
            reached, seen = self.wait_state("SWITCH ON DISABLED", 2.0)
            self.check(reached, f"CiA 402: Quick stop in {where} gives SWITCH ON DISABLED (transition {transition})", f"states seen {seen}")

    def aborts(self):
        node, nid = self.node, self.id
        self.expect_abort(lambda: node.sdo.download(0x6041, 0, b"\x00\x00"), 0x06010002,
                          "CiA 301: an SDO write to the read-only 0x6041 aborts 0x06010002")
        self.expect_abort(lambda: node.sdo.upload(0x5FFE, 0), 0x06020000,
                          "CiA 301: an SDO upload of an object that does not exist (0x5FFE) aborts 0x06020000")
        self.expect_abort(lambda: node.sdo.upload(0x1018, 0x3F), 0x06090011,
                          "CiA 301: an SDO upload of a sub-index that does not exist (0x1018:3F) aborts 0x06090011")
        # a client's abort (here of no transfer at all) gets no answer
        t = time.time()
        self.net.send_message(0x600 + nid, bytes([0x80, 0x00, 0x10, 0x00, 0x00, 0x00, 0x04, 0x05]))
        time.sleep(0.5)
        answers = self.rec.since(t, 0x580 + nid)
        self.check(not answers, "CiA 301: an SDO abort frame from the client is not answered",
                   f"{len(answers)} answers: {[a[2].hex() for a in answers]}")

    def result(self):
        return {"script": "canopen_master", "canopen": canopen.__version__, "python_can": can.__version__,
                "interface": f"{self.args.interface}:{self.args.iface}", "node": self.id,
                "drive_args": self.args.drive_args, "checks": self.checks, "notes": self.notes}

    def close(self):
        try:
            self.net.sync.stop()
        except Exception:
            pass
        self.net.disconnect()


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iface", default="vcan0")
    p.add_argument("--interface", default="socketcan", help="python-can interface (virtual for host tests)")
    p.add_argument("--eds", default=os.path.join(HERE, "qolo-sim-drive.eds"))
    p.add_argument("--node", type=int, default=1)
    p.add_argument("--out", required=True)
    p.add_argument("--wait-s", type=float, default=15.0, help="how long to wait for the drive's first SDO answer")
    p.add_argument("--drive-args", default="", help="how the drive was started (for the record)")
    return p.parse_args(argv)


def main(argv=None, bus=None):
    args = parse(argv)
    c = Conformance(args, bus)
    try:
        c.run()
    except Exception as e:  # a crash is a failed check, not a missing result
        c.check(False, "canopen_master: the run completed", f"{type(e).__name__}: {e}")
        raise
    finally:
        with open(args.out, "w") as f:
            json.dump(c.result(), f, indent=1)
        c.close()
    bad = [x for x in c.checks if not x["ok"]]
    print(f"canopen_master: {len(c.checks) - len(bad)} checks passed, {len(bad)} failed", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
