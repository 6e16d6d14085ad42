"""The one rule of the vcan harness (check.py, check_conformance.py, vcan-test.sh), as the
scenario harness has it (`machine_stalled`): a phase whose precondition was never reached, or
during which the guest stalled longer than the phase's own bound, is "not measured: <why>",
not passed and not failed; vcan-test.sh runs it once more, and only a second such run fails,
saying "not measured".

The stalls come from guesttick (tests/uml/guesttick.c: WORKDIR/guest-ticks.txt, the guest's
own CLOCK_MONOTONIC, stamped with CLOCK_REALTIME), the phases' times from guest-phases.sh
(WORKDIR/marks.txt: "PHASE what REALTIME_S")."""
import json
from pathlib import Path

PASSED, VIOLATED, NOT_MEASURED = "passed", "violated", "not measured"
NAP_MS = 2.0  # guesttick's nap


class Guest:
    def __init__(self, w):
        w = Path(w)
        self.marks = {}
        p = w / "marks.txt"
        if p.exists():
            for line in p.read_text().splitlines():
                parts = line.split()
                if len(parts) == 3:
                    self.marks.setdefault(parts[0], {})[parts[1]] = float(parts[2])
        self.stalls = []  # (start, end, ms), CLOCK_REALTIME
        self.ticking = False
        p = w / "guest-ticks.txt"
        if p.exists():
            for line in p.read_text().splitlines():
                parts = line.split()
                if parts and parts[0] == "start":
                    self.ticking = True
                elif len(parts) == 2:
                    end, ms = float(parts[0]), float(parts[1])
                    self.stalls.append((end - ms / 1e3, end, ms))

    def mark(self, phase, what):
        return self.marks.get(phase, {}).get(what)

    def worst(self, t0, t1):
        """The longest stall that overlaps [t0, t1]: (ms, its start), or (0.0, None)."""
        hits = [(ms, a) for a, b, ms in self.stalls if b >= t0 and a <= t1]
        return max(hits, default=(0.0, None))

    def lost(self, t0, t1):
        """What a process of the guest lost in [t0, t1] to stalls (the sum of those over the
        meter's threshold, clipped to the window) [ms], and how many."""
        # a gap is the meter's 2 ms nap and the stall after it
        hits = [max(0.0, (min(b, t1) - max(a, t0)) * 1e3 - NAP_MS) for a, b, _ in self.stalls if b >= t0 and a <= t1]
        return sum(hits), len(hits)

    def phase_stall(self, phase):
        """(ms, at [s into the phase], duration of the phase [s]) of its longest stall; None if
        the phase has no marks or guesttick did not run (the stall is then not known)."""
        t0, t1 = self.mark(phase, "start"), self.mark(phase, "end")
        if t0 is None or t1 is None or not self.ticking:
            return None
        ms, at = self.worst(t0, t1)
        return ms, (at - t0 if at is not None else None), t1 - t0


class Phase:
    """The checks of one phase: each passed, violated, or not measured (with why)."""

    def __init__(self, name, guest, bound_ms, what):
        self.name, self.guest, self.bound_ms, self.what = name, guest, bound_ms, what
        self.results = []  # (status, line)

    def check(self, ok, what, not_measured=None):
        status = NOT_MEASURED if not_measured else PASSED if ok else VIOLATED
        line = what + (f": {not_measured}" if not_measured else "")
        self.results.append((status, line))
        print({PASSED: "ok    ", VIOLATED: "FAIL  ", NOT_MEASURED: "not measured: "}[status] + line)
        return ok and not not_measured

    def stall_over(self, t0, t1, bound_ms):
        """Why a check over [t0, t1] (CLOCK_REALTIME) is not measured: the guest stalled longer
        than bound_ms in it; None if it did not (or nothing is known)."""
        if t0 is None or t1 is None or not self.guest.ticking:
            return None
        ms, at = self.guest.worst(t0, t1)
        if ms > bound_ms:
            return f"the guest stalled {ms:.1f} ms (its own clock) {at - t0:+.3f} s into the window, over its bound of {bound_ms:g} ms"
        lost, n = self.guest.lost(t0, t1)
        if lost > bound_ms:
            return f"the guest lost {lost:.1f} ms in {n} stalls (its own clock) in the window, over its bound of {bound_ms:g} ms"
        return None

    def verdict(self):
        """(status, why) of the phase, by the one rule."""
        violated = [l for s, l in self.results if s == VIOLATED]
        unmeasured = [l for s, l in self.results if s == NOT_MEASURED]
        stall = self.guest.phase_stall(self.name)
        if stall is not None:
            ms, at, span = stall
            print(f"      {self.name}: the guest's longest stall {ms:.1f} ms"
                  + (f", {at:.2f} s into the phase" if at is not None else "") + f" ({span:.1f} s long, bound {self.bound_ms:g} ms)")
        else:
            print(f"      {self.name}: the guest's stalls are not known (no guesttick or no phase marks)")
        if violated and stall is not None and stall[0] > self.bound_ms:
            return NOT_MEASURED, (f"the guest stalled {stall[0]:.1f} ms during the phase, longer than its bound of "
                                  f"{self.bound_ms:g} ms ({self.what}); so {len(violated)} failed check(s) judged the machine: "
                                  + "; ".join(violated))
        if violated:
            return VIOLATED, "; ".join(violated)
        if unmeasured:
            return NOT_MEASURED, "; ".join(unmeasured)
        return PASSED, ""


def write_verdicts(w, phases, name):
    """Prints each phase's verdict and writes WORKDIR/verdicts-NAME.json; exit status: 1 if a
    rule was violated, 3 if some phase was not measured (and none violated), 0 otherwise."""
    out = {}
    for p in phases:
        status, why = p.verdict()
        out[p.name] = {"verdict": status, "why": why}
        print(f"phase {p.name}: " + (status if status != NOT_MEASURED else f"not measured: {why}")
              + (f": {why}" if status == VIOLATED else ""))
    (Path(w) / f"verdicts-{name}.json").write_text(json.dumps(out, indent=1))
    statuses = {v["verdict"] for v in out.values()}
    return 1 if VIOLATED in statuses else 3 if NOT_MEASURED in statuses else 0
