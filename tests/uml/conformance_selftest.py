#!/usr/bin/env python3
"""The conformance scripts tested on the host, without UML: python-can's virtual bus in one
process.

Part 1: canopen_drives.py against a small reference master written here (PDOs configured in
CiA 301's order, the CiA 402 commands, a ramp down on termination), first as it should be
(every check passes), then with one flaw at a time (each flaw must fail the checks that name
it, and only those).
Part 2: canopen_master.py against canopen_drives.py's emulated drive (a factory drive: every
check passes).

  python3 tests/uml/conformance_selftest.py [--only NAME ...] [--keep DIR]

A development tool (about a minute and a half): the CI runs the real thing in UML."""
import argparse
import json
import os
import sys
import tempfile
import threading
import time

import can

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import canopen_drives as cd  # noqa: E402
import canopen_master as cm  # noqa: E402
import check_conformance  # noqa: E402

PERIOD = 0.0025


def state_of(sw):
    if sw is None:
        return None
    for name, (mask, bits) in (("FAULT", (0x4F, 0x08)), ("FRA", (0x4F, 0x0F)), ("SOD", (0x4F, 0x40)),
                               ("RSO", (0x6F, 0x21)), ("SO", (0x6F, 0x23)), ("OE", (0x6F, 0x27)),
                               ("QSA", (0x6F, 0x07))):
        if sw & mask == bits:
            return name
    return "NRSO"


class RefMaster:
    """A CiA 402 master following the rules (or not, with flaws), on python-can."""

    def __init__(self, bus, workdir, flaws=(), plan="full", consumer_ms=150):
        self.bus = bus
        self.flaws = set(flaws)
        self.plan = plan
        self.consumer_ms = consumer_ms
        self.fault_trigger = os.path.join(workdir, "fault")
        self.log = open(os.path.join(workdir, "master.jsonl"), "w")
        self.stderr = open(os.path.join(workdir, "master.stderr"), "w")
        self.nodes = {n: {"phase": "reset", "sent": None, "step": 0, "pending": None, "sw": None,
                          "actual": 0, "reset_bit": False, "failed_at": None} for n in (1, 2)}
        self.v = 0.0
        self.t_run = None
        self.term = False
        self.done = False
        self.last_hb = 0.0

    def send(self, cid, data):
        self.bus.send(can.Message(arbitration_id=cid, data=bytes(data), is_extended_id=False))

    def config(self, n):
        w = []
        if "no_mapping" not in self.flaws:
            inval = "map_while_valid" not in self.flaws
            if inval:
                w.append((0x1400, 1, 0x80000200 + n, 4))
            w += [(0x1600, 0, 0, 1), (0x1600, 1, 0x60400010, 4), (0x1600, 2, 0x60FF0020, 4), (0x1600, 0, 2, 1),
                  (0x1400, 2, 1, 1)]
            if inval:
                w.append((0x1400, 1, 0x200 + n, 4))
                w.append((0x1800, 1, 0x80000180 + n, 4))
            w += [(0x1A00, 0, 0, 1), (0x1A00, 1, 0x60410010, 4), (0x1A00, 2, 0x606C0020, 4), (0x1A00, 0, 2, 1),
                  (0x1800, 2, 1, 1)]
            if inval:
                w.append((0x1800, 1, 0x180 + n, 4))
            w += [(0x1801 + k, 1, 0x80000280 + 0x100 * k + n, 4) for k in range(3)]
        w += [(0x6060, 0, 9, 1), (0x1016, 1, (0x7E << 16) | self.consumer_ms, 4), (0x1017, 0, 100, 2),
              (0x6083, 0, 800, 4), (0x6084, 0, 800, 4), (0x6085, 0, 1200, 4), (0x605A, 0, 6, 2), (0x6080, 0, 3000, 4)]
        r = [(0x6061, 0, 9)]
        return w, r

    def on_frame(self, m):
        cid, d = m.arbitration_id, bytes(m.data)
        n = cid & 0x7F
        st = self.nodes.get(n)
        if st is None:
            return
        if cid & 0x780 == 0x700 and d == b"\x00" and st["phase"] == "reset":
            st["phase"], st["step"], st["pending"] = "config", 0, None
        elif cid & 0x780 == 0x580 and st["pending"]:
            w, r = self.config(n)
            index, sub = d[1] | d[2] << 8, d[3]
            req = (w + r)[st["step"]]
            if (index, sub) != req[:2]:
                return
            st["pending"] = None
            if d[0] == 0x80:
                code = int.from_bytes(d[4:8], "little")
                if 0x1801 <= index <= 0x1803 and code in (0x06020000, 0x06090011):
                    st["step"] += 1
                    return
                print(f"ref-master: drive {n}: SDO write 0x{index:04X}:{sub:02X} aborted with 0x{code:08X}", file=self.stderr, flush=True)
                st["phase"], st["failed_at"] = "failed", time.time()
                return
            if st["step"] >= len(w) and (d[0] & 0xE0) == 0x40:
                if d[4] != req[2]:
                    st["phase"], st["failed_at"] = "failed", time.time()
                    return
            st["step"] += 1
            if st["step"] == len(w) + len(r):
                st["phase"] = "start"
        elif cid == 0x180 + n:
            if "strict6" in self.flaws and len(d) != 6:
                return
            if len(d) >= 2:
                st["sw"] = d[0] | d[1] << 8
            if len(d) >= 6:
                st["actual"] = int.from_bytes(d[2:6], "little", signed=True)

    def controlword(self, st, enable, quick_stop):
        s = state_of(st["sw"])
        reset_was, st["reset_bit"] = st["reset_bit"], False
        if s == "FAULT":
            if not enable and not reset_was:
                st["reset_bit"] = True
                return 0x80
            return 0x00
        if s in ("FRA", None, "NRSO"):
            return 0x06 if s in (None, "NRSO") else 0x00
        if s == "QSA":
            if quick_stop:
                return 0x02
            return 0x06 if "shutdown_in_qs" in self.flaws and not enable else 0x00
        if quick_stop:
            return 0x02 if s == "OE" else 0x00
        if not enable:
            return 0x06 if s in ("OE", "SO", "RSO") else 0x00
        return {"SOD": 0x06, "RSO": 0x07, "SO": 0x0F, "OE": 0x0F}[s]

    def step_plan(self, t):
        if self.plan == "cruise":
            return ("enable", 0) if t < 1.0 else ("enable", 150)
        for until, what, v in ((1.0, "enable", 0), (2.0, "enable", 200), (2.5, "quick_stop", 0), (3.0, "disable", 0),
                               (3.5, "enable", 0), (4.5, "fault", 0), (5.0, "disable", 0)):
            if t < until:
                return (what, v)
        return ("enable", 150)

    def run(self):
        t0 = time.time()
        next_t = t0
        stopping_since = None
        while not self.done:
            m = self.bus.recv(max(0.0, next_t - time.time()))
            while m is not None:
                self.on_frame(m)
                m = self.bus.recv(0.0)
            now = time.time()
            if now < next_t:
                continue
            next_t += PERIOD
            for n, st in self.nodes.items():
                if st["phase"] == "reset" and (st["sent"] is None or now - st["sent"] > 1.0):
                    self.send(0x000, [0x81, n])
                    st["sent"] = now
                elif st["phase"] == "config":
                    w, r = self.config(n)
                    if st["pending"] is None or now - st["pending"] > 0.2:
                        if st["step"] < len(w):
                            i, s, v, size = w[st["step"]]
                            self.send(0x600 + n, [0x23 | (4 - size) << 2, i & 0xFF, i >> 8, s] + list(v.to_bytes(4, "little")))
                        else:
                            i, s, _ = r[st["step"] - len(w)]
                            self.send(0x600 + n, [0x40, i & 0xFF, i >> 8, s, 0, 0, 0, 0])
                        st["pending"] = now
                        if "sdo_pipeline" in self.flaws and st["step"] == 0 and not st.get("piped"):
                            # the next request at once, without waiting for the answer
                            i, s, v, size = w[1]
                            self.send(0x600 + n, [0x23 | (4 - size) << 2, i & 0xFF, i >> 8, s] + list(v.to_bytes(4, "little")))
                            st["piped"] = True
                elif st["phase"] == "start":
                    self.send(0x000, [0x01, n])
                    st["phase"] = "run"
                elif st["phase"] == "failed" and "reset_loop" in self.flaws and now - st["failed_at"] > 1.0:
                    st["phase"], st["sent"] = "reset", None
            period = 0.02 if "slow_heartbeat" in self.flaws else 0.01
            if now - self.last_hb >= period - 1e-4:
                self.send(0x77E, [0x05])
                self.last_hb = now
            running = [n for n, st in self.nodes.items() if st["phase"] == "run"]
            if not running:
                self.done = self.term
                continue
            if self.t_run is None and all(st["phase"] in ("run", "failed") for st in self.nodes.values()):
                self.t_run = now
            t = now - (self.t_run or now)
            what, v = self.step_plan(t)
            if what == "fault" and not os.path.exists(self.fault_trigger):
                open(self.fault_trigger, "w").write("x\n")
            enable = what in ("enable", "fault", "quick_stop")
            quick_stop = what == "quick_stop"
            if self.term:
                if "no_term" in self.flaws:
                    self.done = True
                    break
                v = 0
                enable = self.v != 0
            if quick_stop:
                self.v = 0.0
            else:
                self.v = cd.approach(self.v, v, 800 * PERIOD)
            all_enabled = all(state_of(self.nodes[n]["sw"]) == "OE" for n in running)
            for n in running:
                st = self.nodes[n]
                cw = self.controlword(st, enable, quick_stop)
                target = int(round(self.v)) if state_of(st["sw"]) == "OE" and all_enabled and enable and not quick_stop else 0
                self.send(0x200 + n, list(cw.to_bytes(2, "little")) + list(target.to_bytes(4, "little", signed=True)))
                self.log.write(json.dumps({"t_s": round(now - t0, 4), "event": "wheel", "wheel": n - 1,
                                           "state": state_of(st["sw"]), "measured_units": st["actual"]}) + "\n")
            self.send(0x080, [])
            if self.term and not enable and all(state_of(self.nodes[n]["sw"]) != "OE" for n in running):
                stopping_since = stopping_since or now
                if now - stopping_since > 0.05:
                    self.done = True
        self.log.close()
        self.stderr.close()


def part1(name, flaws, scenario, extra, workdir):
    ch = f"p1-{name}"
    dbus = can.Bus(interface="virtual", channel=ch)
    mbus = can.Bus(interface="virtual", channel=ch)
    args = cd.parse(["--out", os.path.join(workdir, "drives.json"), "--interface", "virtual", "--iface", ch,
                     "--scenario", scenario, "--fault-trigger", os.path.join(workdir, "fault")] + extra)
    bench = cd.Bench(dbus, args)
    th = threading.Thread(target=bench.run, daemon=True)
    th.start()
    master = RefMaster(mbus, workdir, flaws, plan="full" if scenario == "full" else "cruise")
    mt = threading.Thread(target=master.run, daemon=True)
    mt.start()
    time.sleep(7.5 if scenario == "full" else 6.0)
    bench.t_term = bench.t()
    master.term = True
    mt.join(5.0)
    time.sleep(0.5)
    bench.done = True
    th.join()
    res = bench.result()
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    dbus.shutdown()
    mbus.shutdown()
    return res


def part2(workdir):
    ch = "p2"
    dbus = can.Bus(interface="virtual", channel=ch)
    bench = cd.Bench(dbus, cd.parse(["--out", os.path.join(workdir, "d.json"), "--interface", "virtual", "--iface", ch]))
    th = threading.Thread(target=bench.run, daemon=True)
    th.start()
    mbus = can.Bus(interface="virtual", channel=ch)
    out = os.path.join(workdir, "canopen-master.json")
    cm.main(["--out", out, "--interface", "virtual", "--iface", ch, "--eds", os.path.join(cd.HERE, "factory-cia402.eds")], bus=mbus)
    bench.done = True
    th.join()
    dbus.shutdown()
    return json.load(open(out))


# name -> (flaws, scenario, drive options, substrings of the rules that must fail)
CASES = {
    "good-full": ((), "full", [], []),
    "good-abort": ((), "abort", ["--abort", "0x6085:0"], []),
    "no-mapping": (("no_mapping", "strict6"), "full", [],
                   ["(b): drive 1 reached", "(b): drive 2 reached", "(b): drive 1 followed", "(b): drive 2 followed",
                    "(b): drive 1 sent its velocity", "(b): drive 2 sent its velocity", "RPDO1 of 6 bytes, longer",
                    "targets to drive 1 ramp", "targets to drive 2 ramp"]),
    "map-while-valid": (("map_while_valid",), "full", [],
                        ["written while RPDO1 valid", "(b): drive 1 reached", "(b): drive 2 reached",
                         "(b): drive 1 followed", "(b): drive 2 followed", "(b): drive 1 sent", "(b): drive 2 sent",
                         "targets to drive 1 ramp", "targets to drive 2 ramp"]),
    "shutdown-in-quick-stop": (("shutdown_in_qs",), "full", [], ["Shutdown (controlword 0x0006) sent in QUICK STOP ACTIVE"]),
    "killed": (("no_term",), "full", [],
               ["drive 1 is not left in OPERATION", "drive 2 is not left in OPERATION", "drive 1's consumer-heartbeat",
                "drive 2's consumer-heartbeat", "targets to drive 1 ramp", "targets to drive 2 ramp"]),
    "slow-heartbeat": (("slow_heartbeat",), "full", [], ["heartbeat period median"]),
    "sdo-pipeline": (("sdo_pipeline",), "full", [], ["SDO request sent before the previous one"]),
    "reset-loop": (("reset_loop",), "abort", ["--abort", "0x6085:0"], ["reset drive 2 in a loop"]),
}


# name -> substrings of the rules that must be "not measured" (their precondition never reached)
NOT_MEASURED = {
    # the drives are never enabled: no ramp at SIGTERM to judge
    "no-mapping": ["targets to drive 1 ramp", "targets to drive 2 ramp"],
    "map-while-valid": ["targets to drive 1 ramp", "targets to drive 2 ramp"],
}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", nargs="*")
    p.add_argument("--keep")
    a = p.parse_args()
    root = a.keep or tempfile.mkdtemp(prefix="conformance-selftest-")
    problems = []
    for name, (flaws, scenario, extra, must_fail) in CASES.items():
        if a.only and name not in a.only:
            continue
        wd = os.path.join(root, name)
        os.makedirs(wd, exist_ok=True)
        for f in ("fault",):
            if os.path.exists(os.path.join(wd, f)):
                os.remove(os.path.join(wd, f))
        res = part1(name, flaws, scenario, extra, wd)
        failed = [c["rule"] for c in res["checks"] if not c["ok"]]
        # a check whose precondition was never reached says so: never "violated"
        for c in res["checks"]:
            if any(w in c["rule"] for w in NOT_MEASURED.get(name, [])) and not c.get("not_measured"):
                problems.append(f"{name}: {c['rule']} should be not measured ({c['detail']})")
            if c.get("not_measured") and not any(w in c["rule"] for w in NOT_MEASURED.get(name, [])):
                problems.append(f"{name}: unexpected not measured: {c['rule']} ({c['not_measured']})")
        for want in must_fail:
            if not any(want in r for r in failed):
                problems.append(f"{name}: expected a failure naming {want!r}")
        for r in failed:
            if not any(w in r for w in must_fail):
                detail = next(c["detail"] for c in res["checks"] if c["rule"] == r)
                problems.append(f"{name}: unexpected failure: {r} ({detail})")
        # the host check reads the master's side too
        mf = check_conformance.master_side(res, os.path.join(wd, "master.jsonl"), os.path.join(wd, "master.stderr"))
        print(f"{name}: {len(failed)} drive-side failures; master side: " + "; ".join(f"{'ok' if ok else 'FAIL'} {r}" for ok, r, _ in mf))
        if name.startswith("good"):
            problems += [f"{name}: master side: {r} ({d})" for ok, r, d in mf if not ok]
    if not a.only or "part2" in a.only:
        res = part2(os.path.join(root))
        problems += [f"part2: {c['rule']} ({c['detail']})" for c in res["checks"] if not c["ok"]]
    print(f"selftest results in {root}")
    for pr in problems:
        print("PROBLEM " + pr)
    print("selftest: " + ("ok" if not problems else f"{len(problems)} problem(s)"))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
