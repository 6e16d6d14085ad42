#!/usr/bin/env python3
"""Host-side check of the CANopen conformance phases of vcan-test.sh: reads the JSON results
of canopen_drives.py (Qolo's master against canopen LocalNode drives) and canopen_master.py
(Qolo's simulated drive against canopen's BaseNode402), adds what only the master's own files
show (its JSON events, its stderr, how it exited), and prints one line per check; every
failed check is one line naming the rule it violates, or saying "not measured: <why>" when its
precondition was never reached. Each phase ends with a verdict by the rule of stalls.py (a
phase that failed while the guest stalled longer than its bound is not measured, not
violated); WORKDIR/verdicts-conformance.json has them for vcan-test.sh. Exit status 1 if a
rule was violated, 3 if a phase was not measured and none violated.

  check_conformance.py WORKDIR [CONSUMER_MS [PHASE...]]   (conf-full conf-abort conf-sim)"""
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from stalls import Guest, Phase, write_verdicts  # noqa: E402

NUMBER = (int, float)
SPEED_KEY = re.compile(r"measur|actual|speed|veloc", re.I)


def speeds_in(event):
    """The numbers under speed-like keys (a number, or a list of them: one per wheel)."""
    out = []
    for k, v in event.items():
        if not SPEED_KEY.search(k):
            continue
        for x in v if isinstance(v, list) else [v]:
            if isinstance(x, NUMBER) and not isinstance(x, bool):
                out.append(x)
    return out


def master_side(res, jsonl, stderr, exit_file=None):
    """(ok, rule, detail) for what the master's own files show."""
    out = []
    jsonl, stderr = Path(jsonl), Path(stderr)
    events = []
    if jsonl.exists():
        for line in jsonl.read_text().splitlines():
            try:
                events.append(json.loads(line))
            except ValueError:
                pass
    err = stderr.read_text(errors="replace") if stderr.exists() else ""
    scenario = res.get("scenario")
    if scenario == "full":
        moving = [e for e in events if any(abs(v) > 1e-9 for v in speeds_in(e))]
        keys = sorted({k for e in events for k in e if SPEED_KEY.search(k)})
        out.append((bool(moving), "CiA 402 (b): the master's own events show the measured wheel speed (decoded from TPDO1's 0x606C)",
                    f"{len(moving)} events with a nonzero measured speed; speed-like keys seen: {keys or 'none'}; events: "
                    + ", ".join(sorted({str(e.get('event')) for e in events}))))
    if exit_file and Path(exit_file).exists():
        status = Path(exit_file).read_text().split()
        code = int(status[0]) if status and status[0].lstrip("-").isdigit() else None
        forced = "killed" in status
        out.append((code is not None and code < 128 and not forced,
                    "CiA 402 (d): the master handles SIGTERM and exits by itself",
                    f"exit status {code}" + (" (a signal: not handled)" if code is not None and code >= 128 else "")
                    + (", still running after the grace time: killed with SIGKILL" if forced else "")))
    if scenario == "abort" and res.get("refuse"):
        index, sub = (int(x, 0) for x in res["refuse"].split(":"))
        names_drive = re.search(r"\b(node|drive)[ _-]?(id)?\s*[#:=]?\s*2\b|\bwheel\s*[#:=]?\s*1\b|\bright\b", err, re.I)
        names_object = re.search(rf"(0x)?{index:04x}\b", err, re.I)
        names_code = re.search(r"(0x)?0*6090030\b", err, re.I)
        out.append((bool(names_drive and names_object and names_code),
                    f"CiA 301 (f): the master's stderr names the drive (node 2), the object (0x{index:04X}:{sub:02X}) and the abort code (0x06090030)",
                    f"drive {'named' if names_drive else 'not named'}, object {'named' if names_object else 'not named'}, "
                    f"code {'named' if names_code else 'not named'}; stderr: {err.strip()[-300:]!r}"))
    return out


def master_late(jsonl, t0=None, t1=None):
    """The master's own late cycles (more than 10 ms apart, its "late" events, summed per
    second on its clock), optionally only those reported in [t0, t1] of its clock: (count,
    longest ms)."""
    jsonl = Path(jsonl)
    if not jsonl.exists():
        return 0, 0.0
    late = []
    for line in jsonl.read_text().splitlines():
        try:
            e = json.loads(line)
        except ValueError:
            continue
        if e.get("event") == "late" and (t0 is None or t0 <= e["t_s"] <= t1 + 1.0):
            late.append(e)
    return sum(e.get("count", 1) for e in late), max((e["gap_ms"] for e in late), default=0.0)


def master_time(jsonl, event):
    jsonl = Path(jsonl)
    if jsonl.exists():
        for line in jsonl.read_text().splitlines():
            try:
                e = json.loads(line)
            except ValueError:
                continue
            if e.get("event") == event:
                return e["t_s"]
    return None


def machine_figures(c, jsonl, res):
    """Why a failed check that judges the master's timing (its heartbeat period, the size of
    its ramp's steps, both made by its own cycle) judged the machine instead: the master ran
    late, on its own clock; None if it did not."""
    if c["ok"] or c.get("not_measured"):
        return None
    if "heartbeat period median" in c["rule"]:
        # the master sends a SYNC every cycle, its heartbeat at the first cycle it is due
        sync = res.get("master_sync_median_ms")
        if sync is not None and sync > 1.2 * 2.5:
            return (f"the master's SYNC, sent every cycle, came every {sync} ms (median), not 2.5 ms: its cycle, and the "
                    f"heartbeat scheduled on it, ran at the machine's pace")
        n, worst = master_late(jsonl)
        cycles = 400 * (master_time(jsonl, "leaving") or 1.0)
        # one cycle in twenty late (400 a second): its period is the machine's
        if n >= 0.05 * cycles:
            return f"the master ran {n} cycles late (over 10 ms apart, longest {worst:.1f} ms, its own clock): its period was the machine's"
    if "ramp down to 0" in c["rule"] and "largest step" in c["detail"]:
        t_leave = master_time(jsonl, "leaving")
        if t_leave is not None:
            n, worst = master_late(jsonl, t_leave - 1.0, master_time(jsonl, "left") or t_leave + 4.0)
            if n:
                return (f"the master ran {n} cycles late while ramping down (longest {worst:.1f} ms, its own clock): "
                        f"its steps follow its cycle, so their size was the machine's ({c['detail']})")
    return None


def main():
    w = Path(sys.argv[1])
    consumer_ms = float(sys.argv[2]) if len(sys.argv) > 2 else 150.0
    want = sys.argv[3:] or ["conf-full", "conf-abort", "conf-sim"]
    guest = Guest(w)
    phases = []

    def report(p, c, label):
        nm = c.get("not_measured")
        p.check(c["ok"], f"{label}: {c['rule']}" + ("" if c["ok"] or nm else f": {c['detail']}"), nm)

    for tag in ("full", "abort"):
        if f"conf-{tag}" not in want:
            continue
        # the bound: the consumer heartbeat time the master writes into the drives; a guest
        # stall longer than it makes them time out rightly
        p = Phase(f"conf-{tag}", guest, consumer_ms, "the drives' consumer heartbeat time, which such a stall trips rightly")
        phases.append(p)
        f = w / f"conf-drives-{tag}.json"
        label = f"conformance {tag} (qolo-can-exercise vs canopen drives)"
        if not f.exists():
            p.check(False, f"{label}: canopen_drives.py wrote its result: {f.name} missing (guest log: {w / 'guest.log'})")
            continue
        res = json.loads(f.read_text())
        print(f"      {label}: canopen {res.get('canopen')}, python-can {res.get('python_can')}, "
              f"{res.get('frames_received')} frames received, {res.get('frames_sent')} sent, longest tick gap "
              f"{res.get('longest_tick_gap_ms')} ms at {res.get('longest_tick_gap_at_s')} s, master heartbeat {res.get('master_heartbeat')}")
        for n, d in res.get("nodes", {}).items():
            print(f"      {label}: node {n}: final {d['final_state']} / NMT {d['final_nmt']}, resets at {d['resets'][:6]}, "
                  f"PDOs at NMT start {json.dumps(d['pdo_at_start'][-1]['pdo']) if d['pdo_at_start'] else 'never started'}")
            for r in d.get("sdo_retries", []):
                print(f"      {label}: node {n}: SDO {r['object']} asked again at {r['t']:.3f} s, {r['waited_ms']} ms after "
                      f"the first (its answer was sent after {r['answered_after_ms']} ms): the master's retry after its timeout")
        for c in res["checks"]:
            why = machine_figures(c, w / f"conf-master-{tag}.jsonl", res)
            if why:
                c = dict(c, not_measured=why)
            report(p, c, label)
        for ok, rule, detail in master_side(res, w / f"conf-master-{tag}.jsonl", w / f"conf-master-{tag}.stderr",
                                            w / f"conf-master-{tag}.exit"):
            p.check(ok, f"{label}: {rule}" + ("" if ok else f": {detail}"))
    if "conf-sim" in want:
        # canopen's master judges the sim drive's heartbeat period to +/-30 % of 100 ms
        p = Phase("conf-sim", guest, 30.0, "the sim drive's heartbeat tolerance (30 % of 100 ms)")
        phases.append(p)
        f = w / "conf-canopen-master.json"
        label = "conformance sim drive (qolo-can-drives vs canopen BaseNode402)"
        if not f.exists():
            p.check(False, f"{label}: canopen_master.py wrote its result: {f.name} missing (guest log: {w / 'guest.log'})")
        else:
            res = json.loads(f.read_text())
            print(f"      {label}: drive started with {res.get('drive_args')!r}")
            for c in res["checks"]:
                report(p, c, label)
    rc = write_verdicts(w, phases, "conformance")
    print("conformance: " + {0: "all checks passed", 1: "a rule was violated", 3: "some phase not measured"}[rc],
          file=sys.stderr if rc else sys.stdout)
    return rc


if __name__ == "__main__":
    sys.exit(main())
