#!/usr/bin/env python3
"""Per heartbeat window, the share of each process's cycles that were late, from a recording.

What `mesh.watchdog_late_share` is judged against: a service under systemd kicks its watchdog
for a window only while at most that share of the window's cycles were late. Read with the
official MCAP reader (pip install mcap), from the heartbeats the logger recorded:

    qolo up --config deploy/config/vm.toml --scenario stand-drive-sit
    bench/tools/late_share.py logs/qolo/run.mcap
"""
import collections
import json
import sys

from mcap.reader import make_reader


def main(path):
    beats = collections.defaultdict(list)
    with open(path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/qolo/health/heartbeat"]):
            d = json.loads(msg.data)
            beats[(d["node"], d["pid"])].append(d)
    for (node, pid), ds in sorted(beats.items()):
        shares = sorted(
            (b["deadline_misses"] - a["deadline_misses"]) / (b["cycles"] - a["cycles"])
            for a, b in zip(ds, ds[1:])
            if b["cycles"] > a["cycles"]
        )
        if not shares:
            print(f"{node:8} pid {pid}: no window with cycles")
            continue
        q = lambda f: shares[min(len(shares) - 1, int(f * len(shares)))]
        print(
            f"{node:8} pid {pid}: {len(shares)} windows, late share p50 {q(.5):.3f} "
            f"p90 {q(.9):.3f} worst {shares[-1]:.3f}; windows over 0.1: {sum(s > 0.1 for s in shares)}"
        )


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: late_share.py RECORDING.mcap")
    main(sys.argv[1])
