#!/usr/bin/env python3
"""Reads a Qolo recording with the official `mcap` Python package (not the project's writer)
and prints one JSON line: channels, messages per channel, compression, time range, metadata.

    python3 tests/oracle/mcap_check.py FILE
"""
import json
import sys

from mcap.reader import make_reader
from mcap.exceptions import McapError

path = sys.argv[1]
out = {"channels": {}, "compression": [], "metadata": {}, "first_log_ns": None, "last_log_ns": None}
with open(path, "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    for chunk in summary.chunk_indexes if summary else []:
        if chunk.compression not in out["compression"]:
            out["compression"].append(chunk.compression)
    for m in reader.iter_metadata():
        out["metadata"][m.name] = dict(m.metadata)
    for _schema, channel, message in reader.iter_messages(log_time_order=False):
        c = out["channels"].setdefault(channel.topic, {"messages": 0, "decoded": 0})
        c["messages"] += 1
        try:
            json.loads(message.data)
            c["decoded"] += 1
        except ValueError:
            pass
        t = message.log_time
        out["first_log_ns"] = t if out["first_log_ns"] is None else min(out["first_log_ns"], t)
        out["last_log_ns"] = t if out["last_log_ns"] is None else max(out["last_log_ns"], t)
print(json.dumps(out))
