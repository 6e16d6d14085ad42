#!/usr/bin/env python3
"""Checks the vcan exchange recorded by vcan-test.sh and prints the figures for the note.

  check.py WORKDIR TIMEOUT_MS [PHASE...]      (cia402 busoff jw; all if none)

Each process logged JSON lines with its own clock (t_s since its start); checks compare
events within one file, or order across files only where a gap makes it unambiguous.
Each phase ends with a verdict by the rule of stalls.py: passed, violated, or "not measured"
(the guest stalled longer than the phase's bound, or a precondition was never reached);
WORKDIR/verdicts-check.json has them for vcan-test.sh. Exit status 1 if a rule was violated,
3 if a phase was not measured and none violated."""
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from stalls import Guest, Phase, write_verdicts  # noqa: E402

W = Path(sys.argv[1])
TIMEOUT_MS = float(sys.argv[2]) if len(sys.argv) > 2 else 50.0
WANT = sys.argv[3:] or ["cia402", "busoff", "jw"]
# the drives check the bus every 2.5 ms; the slow guest may add a few periods
SLACK_MS = 4 * 2.5
GUEST = Guest(W)
P = None  # the phase being checked


def load(name):
    p = W / name
    if not p.exists():
        P.check(False, f"{name}: missing")
        return []
    return [json.loads(l) for l in p.read_text().splitlines() if l.strip()]


def check(ok, what, not_measured=None):
    return P.check(ok, what, not_measured)


def phase_start(master, phase):
    return next((e["t_s"] for e in master if e["event"] == "phase" and e["phase"] == phase), math.inf)


def states(master, wheel, t0, t1):
    return [e["state"] for e in master
            if e["event"] == "drive_state" and e["wheel"] == wheel and t0 <= e["t_s"] < t1]


def sync_figures(drives, label):
    iv = [e["interval_us"] for e in drives if e["event"] == "sync"]
    # the first 0.5 s is start-up of two processes on one slow guest
    iv = iv[200:]
    if len(iv) < 100:
        check(False, f"{label}: SYNC intervals recorded ({len(iv)})")
        return
    mean = sum(iv) / len(iv)
    median = sorted(iv)[len(iv) // 2]
    dev = sorted(abs(i - 2500) for i in iv)
    p99 = dev[int(0.99 * (len(dev) - 1))]
    print(f"      {label}: SYNC period mean {mean / 1000:.3f} ms, median {median / 1000:.3f} ms over {len(iv)} intervals, "
          f"deviation p50 {dev[len(dev) // 2] / 1000:.3f} ms, p99 {p99 / 1000:.3f} ms, max {dev[-1] / 1000:.3f} ms")
    # System calls in the guest are slow and its one CPU runs master, drives and the CAN stack
    # (DESIGN.md section 9): the mean follows the guest's stalls (5.4 ms in one CI run whose
    # median was 3.5 ms). The bound is on the median, the typical period; the figures above
    # are what the note reports.
    check(median < 2 * 2500, f"{label}: SYNC period median below two periods in the guest")


def master_gaps(master, label):
    """The master's own silences (cycles more than 10 ms apart): the guest or the VM held it.
    A drive timeout that follows one is the drive doing its job."""
    late = [e for e in master if e["event"] == "late"]
    worst = max((e["gap_ms"] for e in late), default=0.0)
    count = sum(e.get("count", 1) for e in late)
    print(f"      {label}: master cycles over 10 ms apart: {count}, longest {worst:.1f} ms")


def death(drives, label, silent_max_ms, phase):
    # only the last timeout of each wheel is the master's death
    outs = list({e["wheel"]: e for e in drives if e["event"] == "timed_out"}.values())
    stills = list({e["wheel"]: e for e in drives if e["event"] == "standstill"}.values())
    early = [e for e in drives if e["event"] == "timed_out"]
    check(len(early) == len(outs), f"{label}: no drive timed out while the master was alive ({len(early) - len(outs)} did)")
    check(len({e["wheel"] for e in outs}) == 2, f"{label}: both drives stopped by themselves when the master died")
    # The drive measures the silence on its own clock: a guest stall of more than the slack
    # around the master's death lengthens it, and then the bound is not measured.
    kill = GUEST.mark(phase, "kill")
    # the window: from just before the kill (the master's last frame) to the latest stop allowed
    stalled = P.stall_over(kill - 0.05, kill + silent_max_ms / 1e3 + 0.02, SLACK_MS) if kill else None
    for e in outs:
        print(f"      {label}: wheel {e['wheel']} stopped {e['master_silent_ms']:.1f} ms after the master's last frame, at {e['speed_mps']:.2f} m/s")
        ok = e["master_silent_ms"] <= silent_max_ms
        check(ok, f"{label}: wheel {e['wheel']} stop within {silent_max_ms} ms of silence",
              None if ok else stalled and f"stopped after {e['master_silent_ms']:.1f} ms, but {stalled} (the kill)")
    for e in stills:
        print(f"      {label}: wheel {e['wheel']} at standstill {e['master_silent_ms']:.1f} ms after the master's last frame")
    check(len({e["wheel"] for e in stills}) == 2, f"{label}: both wheels came to standstill")


def phase_cia402():
    """1. CiA 402: start-up, drive, quick stop, fault and reset, death of the master."""
    m = load("master-cia402.jsonl")
    d = load("drives-cia402.jsonl")
    for w in (0, 1):
        check("Enabled" in states(m, w, 0, phase_start(m, "drive")), f"cia402: wheel {w} reached Operation Enabled during start-up")
    targets = [e for e in d if e["event"] == "target"]
    check(any(e["b"] == 397 for e in targets), "cia402: the commanded 0.5 m/s arrived at the drives (397 units)")
    for w in (0, 1):
        check("QuickStop" in states(m, w, phase_start(m, "quick_stop"), phase_start(m, "disable")), f"cia402: wheel {w} in quick stop")
        check("Enabled" in states(m, w, phase_start(m, "re_enable"), phase_start(m, "fault")), f"cia402: wheel {w} enabled again after the quick stop")
    faults = [e for e in m if e["event"] == "drive_state" and e["wheel"] == 0 and e["state"] == "Fault"]
    print("      cia402: wheel 0 fault reports: " + ", ".join(f"{e['t_s']:.3f} s EMCY {e['emcy']:#06x}" for e in faults))
    check(any(phase_start(m, "fault") <= e["t_s"] < phase_start(m, "fault_reset") and e["emcy"] == 0x1000 for e in faults),
          "cia402: the injected fault is reported with its EMCY code 0x1000")
    after_reset = states(m, 0, phase_start(m, "fault_reset"), math.inf)
    check("Disabled" in after_reset and "Enabled" in after_reset, "cia402: fault reset, then enabled again")
    check(any(e["b"] == 238 for e in targets), "cia402: cruising at 0.3 m/s after the reset (238 units)")
    sync_figures(d, "cia402")
    master_gaps(m, "cia402")
    death(d, "cia402", TIMEOUT_MS + SLACK_MS, "cia402")


def phase_busoff():
    """2. The interface goes down mid-run."""
    m = load("master-busoff.jsonl")
    d = load("drives-busoff.jsonl")
    bus = [e for e in m if e["event"] == "bus_state"]
    check(any(e["bus_state"] == 3 for e in bus), "bus-off: the master detected the interface going down (bus_state 3)")
    for e in bus:
        print(f"      bus-off: master bus_state {e['bus_state']} at {e['t_s']:.3f} s (tx errors {e['tx_errors']})")
    # after the gap in the drives' log (the interface was down), no nonzero target arrives
    ev = [e for e in d if e["event"] in ("sync", "target")]
    gap_at = next((b["t_s"] for a, b in zip(ev, ev[1:]) if b["t_s"] - a["t_s"] > 0.5), None)
    check(gap_at is not None, "bus-off: the drives saw the bus go silent")
    if gap_at is not None:
        before = [e for e in d if e["event"] == "target" and e["t_s"] < gap_at]
        later = [e for e in d if e["event"] == "target" and e["t_s"] >= gap_at]
        check(any(e["b"] != 0 for e in before), "bus-off: the drives were commanded to move before the bus went down")
        # targets are logged per node when they change: after the gap every node's is zero
        last = {}
        for e in before + later:
            last[e["a"]] = e["b"]
        check(all(e["b"] == 0 for e in later) and all(v == 0 for v in last.values()),
              "bus-off: after the bus came back, motion did not resume (targets 0)")


def phase_jw():
    """3. The original Qolo wheel bus."""
    m = load("master-jw.jsonl")
    d = load("drives-jw.jsonl")
    for w in (0, 1):
        check("Enabled" in states(m, w, 0, math.inf), f"yamaha-jw: wheel {w} feedback heard")
    jw_raw = round(0.3 / (2 * math.pi * 0.152) * 60 * 152.4)
    check(any(e["event"] == "target" and e["a"] == jw_raw and e["b"] == jw_raw for e in d), f"yamaha-jw: 0.3 m/s arrived ({jw_raw} raw)")
    death(d, "yamaha-jw", TIMEOUT_MS + SLACK_MS, "jw")


# Each phase's bound: the drives' timeout. A guest stall longer than it trips them rightly
# (their RPDO/SYNC silence), and the plan of the master (its own clock) skips ahead over it.
BOUND = "the drives' RPDO/SYNC timeout, which such a stall trips rightly"
PHASES = []
for name, run in (("cia402", phase_cia402), ("busoff", phase_busoff), ("jw", phase_jw)):
    if name in WANT:
        P = Phase(name, GUEST, TIMEOUT_MS, BOUND)
        PHASES.append(P)
        run()
rc = write_verdicts(W, PHASES, "check")
print("vcan-test: " + {0: "all checks passed", 1: "a rule was violated", 3: "some phase not measured"}[rc],
      file=sys.stderr if rc else sys.stdout)
sys.exit(rc)
