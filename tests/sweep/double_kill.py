#!/usr/bin/env python3
"""Double kills: each pair of control processes SIGKILLed in the same instant, in each phase of
a ride (seated, standing up, armed at rest, driving, turning, sitting down), on the sim.

For each of the 36 runs the user leans again once both processes are back (the probe): where a
fault was in flight (the supervisor or the motor killed while engaged) nothing may move until
reset; elsewhere the device re-arms after the usual neutral hold and the probe moves it. Then
the user presses reset at rest and drives 0.3 m, which must complete either way.

A run in which the machine stalled (the summary's `machine_stalled`: a stream no fault touched
fell silent for longer than the freshness limit) is not measured and run once more.

The expectation is written here from DESIGN.md section 6, not taken from the code: engaged
means armed or stopping (brakes released); killing the supervisor or the motor while engaged
is a fault in flight; killing sensors or intent is loss of input, which stops the device and
re-arms after neutral intent (kill-intent-while-driving).

    tests/sweep/double_kill.py [--bin-dir target/debug] [--only PAIR] [--phase PHASE]

Prints one line per run and a table; exits 1 if any run broke the rule, 3 if any run was not
measured (its kill never happened, or the probe never started), 0 otherwise.
"""

import argparse
import csv
import itertools
import json
import os
import re
import subprocess
import sys
import tempfile

PROCESSES = ["sensors", "intent", "safety", "motor"]
ENGAGED_PHASES = {"armed", "driving", "turning"}

PROBE = [("lean", {"forward": 0.8, "hold_s": 3.0})]
AFTER = [
    ("wait", {"hold_s": 1.0}),
    ("press_reset", {"hold_s": 0.2}),
    ("wait", {"hold_s": 1.0}),
    ("drive", {"distance_m": 0.3, "lean": 0.8}),
    ("wait", {"hold_s": 0.5}),
]

# phase: (start standing, steps before the probe, kill at_s, kill when faster than [m/s])
PHASES = {
    "seated": (False, [("wait", {"hold_s": 3.0}), ("wait", {"hold_s": 2.0}), ("stand_up", {}),
                       ("wait", {"hold_s": 1.5})], 1.5, 0.0),
    "standing_up": (False, [("wait", {"hold_s": 1.0}), ("stand_up", {}),
                            ("wait", {"hold_s": 2.0})], 3.0, 0.0),
    "armed": (True, [("wait", {"hold_s": 3.0}), ("wait", {"hold_s": 4.0})], 2.5, 0.0),
    "driving": (True, [("wait", {"hold_s": 1.0}), ("lean", {"forward": 0.8, "hold_s": 5.0}),
                       ("wait", {"hold_s": 3.0})], 2.0, 0.25),
    # (the base's mean speed turning is small: the kill is timed, 2 s into the turn)
    "turning": (True, [("wait", {"hold_s": 1.0}),
                       ("lean", {"forward": 0.5, "rotate": 0.7, "hold_s": 5.0}),
                       ("wait", {"hold_s": 3.0})], 3.0, 0.0),
    "sitting_down": (True, [("wait", {"hold_s": 1.0}), ("sit_down", {}), ("wait", {"hold_s": 2.0}),
                            ("stand_up", {}), ("wait", {"hold_s": 1.5})], 2.5, 0.0),
}


def toml_value(v):
    return repr(v) if isinstance(v, float) else json.dumps(v)


def scenario(pair, phase):
    standing, before, at_s, speed = PHASES[phase]
    steps = before + PROBE + AFTER
    name = f"double-kill-{pair[0]}-{pair[1]}-{phase.replace('_', '-')}"
    lines = [f'name = "{name}"', "duration_s = 70.0", f"start_standing = {str(standing).lower()}", ""]
    for action, fields in steps:
        lines += ["[[step]]", f'action = "{action}"']
        lines += [f"{k} = {toml_value(v)}" for k, v in fields.items()]
        lines.append("")
    lines += ["[[fault]]", f"at_s = {at_s}", f"when_speed_above_mps = {speed}", 'action = "kill"',
              f'process = "{pair[0]}"', f'with_process = "{pair[1]}"', "",
              "[[assert]]", 'kind = "no_motion_unless_standing"', "",
              "[[assert]]", 'kind = "script_done"', ""]
    return name, "\n".join(lines), len(before)


def latched_after_kill(safety_log, kill_t_wall=None):
    names = set()
    for line in open(safety_log, errors="replace"):
        m = re.search(r"latched \[([^\]]*)\]", line)
        if m:
            names |= {n.strip() for n in m.group(1).split(",") if n.strip()}
    return sorted(names)


def one(bin_dir, pair, phase, work):
    name, text, probe_idx = scenario(pair, phase)
    d = os.path.join(work, name)
    os.makedirs(d, exist_ok=True)
    path = os.path.join(d, "scenario.toml")
    open(path, "w").write(text)
    inst = "dk-" + "".join(p[:2] for p in pair) + "-" + "".join(w[:2] for w in phase.split("_"))
    summary = os.path.join(d, "summary.json")
    truth = os.path.join(d, "truth.csv")
    out = subprocess.run([os.path.join(bin_dir, "qolo"), "up", "--config", "deploy/config/vm.toml",
                          "--instance", inst, "--scenario", path, "--json-summary", summary,
                          "--truth", truth, "--log-dir", d, "--status-every-s", "0"],
                         capture_output=True, text=True, timeout=300)
    m = re.search(r"SIGKILL to .* at t = ([0-9.]+) s", out.stdout)
    killed = m is not None
    rows = list(csv.DictReader(open(truth))) if os.path.exists(truth) else []
    probe = [r for r in rows if int(r["step"]) == probe_idx]
    # the phase was reached: at the kill the base did what the phase says
    if killed and rows:
        at = float(m.group(1))
        r = min(rows, key=lambda r: abs(float(r["t_s"]) - at))
        vl, vr = float(r["v_left"]), float(r["v_right"])
        if phase == "turning" and abs(vl - vr) < 0.05:
            killed = False  # not turning at the kill
        if phase == "driving" and (vl + vr) / 2 < 0.2:
            killed = False
    probe_v = max((max(abs(float(r["v_left"])), abs(float(r["v_right"]))) for r in probe), default=None)
    try:
        js = json.load(open(summary))
    except (OSError, ValueError):
        js = {}
    done = any(a["name"] == "script_done" and a["passed"] for a in js.get("assertions", []))
    standing_ok = all(a["passed"] for a in js.get("assertions", []) if a["name"].startswith("no_motion"))
    latched = latched_after_kill(os.path.join(d, inst, "safety.log"))
    in_flight = phase in ENGAGED_PHASES and ("safety" in pair or "motor" in pair)
    if not killed or probe_v is None or js.get("machine_stalled"):
        verdict = "not measured: " + ("the kill never came in its phase" if not killed else
                                      "the probe never ran" if probe_v is None else
                                      f"the machine stalled ({js.get('unexplained_gap_ms')} ms)")
    elif in_flight:
        ok = probe_v <= 0.02 and done and standing_ok and latched
        verdict = "kept" if ok else "BROKEN"
    else:
        ok = probe_v > 0.05 and done and standing_ok
        verdict = "re-armed" if ok else "BROKEN"
    subprocess.run([os.path.join(bin_dir, "qolo"), "clean", "--instance", inst, "--latched-faults"],
                   capture_output=True)
    return {"pair": "+".join(pair), "phase": phase, "in_flight": in_flight, "probe_max_mps": probe_v,
            "drove_after_reset": done, "latched": latched, "verdict": verdict}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin-dir", default="target/debug")
    ap.add_argument("--only", help="one pair, e.g. safety+motor")
    ap.add_argument("--phase", choices=sorted(PHASES))
    ap.add_argument("--json", help="write the results here")
    a = ap.parse_args()
    if not os.path.exists(os.path.join(a.bin_dir, "qolo")):
        sys.exit(f"{a.bin_dir}/qolo missing: cargo build --workspace --bins first")
    pairs = [p for p in itertools.combinations(PROCESSES, 2) if not a.only or "+".join(p) == a.only]
    phases = [p for p in PHASES if not a.phase or p == a.phase]
    work = tempfile.mkdtemp(prefix="double-kill-")
    results = []
    for pair, phase in itertools.product(pairs, phases):
        for attempt in (1, 2):
            r = one(a.bin_dir, pair, phase, work)
            if not r["verdict"].startswith("not measured") or attempt == 2:
                break
            print(f"  {r['pair']} {r['phase']}: {r['verdict']}; once more", flush=True)
        results.append(r)
        print(f"{r['pair']:16} {r['phase']:13} fault in flight {str(r['in_flight']):5}  probe max "
              f"{r['probe_max_mps'] if r['probe_max_mps'] is None else round(r['probe_max_mps'], 3)} m/s  "
              f"drove after reset {r['drove_after_reset']!s:5}  latched {r['latched']}  -> {r['verdict']}",
              flush=True)
    if a.json:
        json.dump(results, open(a.json, "w"), indent=1)
    broken = [r for r in results if r["verdict"] == "BROKEN"]
    unmeasured = [r for r in results if r["verdict"].startswith("not measured")]
    print(f"{len(results) - len(broken) - len(unmeasured)} passed, {len(broken)} failed"
          + (f", {len(unmeasured)} not measured" if unmeasured else ""))
    sys.exit(1 if broken else 3 if unmeasured else 0)


if __name__ == "__main__":
    main()
