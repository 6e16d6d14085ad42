#!/usr/bin/env python3
"""Host-side check of the CANopen conformance phases of vcan-test.sh: reads the JSON results
of canopen_drives.py (Qolo's master against canopen LocalNode drives) and canopen_master.py
(Qolo's simulated drive against canopen's BaseNode402), adds what only the master's own files
show (its JSON events, its stderr, how it exited), and prints one line per check; every
failed check is one line naming the rule it violates. Exit status 1 if any failed.

  check_conformance.py WORKDIR"""
import json
import re
import sys
from pathlib import Path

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


def main():
    w = Path(sys.argv[1])
    failures = []

    def report(ok, rule, detail, label):
        line = f"{label}: {rule}" + (f": {detail}" if detail else "")
        print(("ok    " if ok else "FAIL  ") + line)
        if not ok:
            failures.append(line)

    for tag in ("full", "abort"):
        p = w / f"conf-drives-{tag}.json"
        label = f"conformance {tag} (qolo-can-exercise vs canopen drives)"
        if not p.exists():
            report(False, "canopen_drives.py wrote its result", f"{p.name} missing (guest log: {w / 'guest.log'})", label)
            continue
        res = json.loads(p.read_text())
        print(f"      {label}: canopen {res.get('canopen')}, python-can {res.get('python_can')}, "
              f"{res.get('frames_received')} frames received, {res.get('frames_sent')} sent, longest tick gap "
              f"{res.get('longest_tick_gap_ms')} ms, master heartbeat {res.get('master_heartbeat')}")
        for n, d in res.get("nodes", {}).items():
            print(f"      {label}: node {n}: final {d['final_state']} / NMT {d['final_nmt']}, resets at {d['resets'][:6]}, "
                  f"PDOs at NMT start {json.dumps(d['pdo_at_start'][-1]['pdo']) if d['pdo_at_start'] else 'never started'}")
        for c in res["checks"]:
            report(c["ok"], c["rule"], "" if c["ok"] else c["detail"], label)
        for ok, rule, detail in master_side(res, w / f"conf-master-{tag}.jsonl", w / f"conf-master-{tag}.stderr",
                                            w / f"conf-master-{tag}.exit"):
            report(ok, rule, "" if ok else detail, label)
    p = w / "conf-canopen-master.json"
    label = "conformance sim drive (qolo-can-drives vs canopen BaseNode402)"
    if not p.exists():
        report(False, "canopen_master.py wrote its result", f"{p.name} missing (guest log: {w / 'guest.log'})", label)
    else:
        res = json.loads(p.read_text())
        print(f"      {label}: drive started with {res.get('drive_args')!r}")
        for c in res["checks"]:
            report(c["ok"], c["rule"], "" if c["ok"] else c["detail"], label)
    if failures:
        print(f"conformance: {len(failures)} rule(s) violated", file=sys.stderr)
        for f in failures:
            print("  " + f, file=sys.stderr)
        return 1
    print("conformance: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
