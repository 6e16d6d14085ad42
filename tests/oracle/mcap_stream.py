#!/usr/bin/env python3
"""Reads a recording front to back with the official `mcap` package's stream reader, as one
reads the file a killed logger left (no summary, no footer, a cut last record): prints one
JSON line with the messages read, the last log_time, and how the file ended.

    python3 tests/oracle/mcap_stream.py FILE
"""
import json
import sys

from mcap.exceptions import McapError
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader

try:
    from mcap.decoder import DecoderFactory  # noqa: F401  (not needed: raw records)
except ImportError:
    pass

out = {"messages": 0, "first_log_ns": None, "last_log_ns": None, "ended": "footer"}
with open(sys.argv[1], "rb") as f:
    try:
        for record in StreamReader(f, validate_crcs=True).records:
            if isinstance(record, Message):
                out["messages"] += 1
                t = record.log_time
                out["first_log_ns"] = t if out["first_log_ns"] is None else min(out["first_log_ns"], t)
                out["last_log_ns"] = t if out["last_log_ns"] is None else max(out["last_log_ns"], t)
    except (McapError, EOFError, ValueError) as e:
        out["ended"] = f"cut: {type(e).__name__}"
print(json.dumps(out))
