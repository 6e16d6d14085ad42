#!/usr/bin/env python3
"""Reads a Qolo recording with the official `mcap` Python package (not the project's writer),
front to back with its stream reader and CRC checks, as one reads the file a killed logger
left (no summary, no footer, a cut last record). Every message is parsed as JSON and checked
against its channel's JSON Schema with the `jsonschema` package; sample losses are counted
from each publisher's header seq (by epoch). Prints one JSON line:

  {"channels": {topic: {messages, decoded, invalid, first_invalid, lost, first_log_ns,
                        last_log_ns, schema_fields, schema_undescribed}},
   "messages", "first_log_ns", "last_log_ns", "compression": [...], "metadata": {...},
   "ended": "footer" | "cut: <why>"}

    python3 tests/oracle/mcap_check.py FILE
"""
import json
import sys

import jsonschema
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader


def leaves(schema, path=""):
    """(path, subschema) of every field a viewer shows."""
    props = schema.get("properties")
    if props is not None:
        for k, v in props.items():
            yield from leaves(v, f"{path}.{k}")
    elif isinstance(schema.get("items"), dict) and "properties" in schema["items"]:
        yield from leaves(schema["items"], path)
    else:
        yield path, schema


out = {"channels": {}, "messages": 0, "first_log_ns": None, "last_log_ns": None,
       "compression": [], "metadata": {}, "ended": "no footer"}
schemas, channels, validators, last_seq = {}, {}, {}, {}
with open(sys.argv[1], "rb") as f:
    try:
        for record in StreamReader(f, validate_crcs=True, skip_magic=False).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
                schema = schemas.get(record.schema_id)
                c = out["channels"].setdefault(record.topic, {
                    "messages": 0, "decoded": 0, "invalid": 0, "first_invalid": None, "lost": 0,
                    "first_log_ns": None, "last_log_ns": None, "schema": None,
                    "schema_fields": 0, "schema_undescribed": []})
                if schema is not None and schema.encoding == "jsonschema":
                    s = json.loads(schema.data)
                    c["schema"] = schema.name
                    fields = list(leaves(s))
                    c["schema_fields"] = len(fields)
                    c["schema_undescribed"] = [p for p, v in fields if "description" not in v]
                    jsonschema.Draft202012Validator.check_schema(s)
                    validators[record.id] = jsonschema.Draft202012Validator(s)
            elif isinstance(record, Metadata):
                out["metadata"][record.name] = dict(record.metadata)
            elif isinstance(record, Chunk):
                if record.compression not in out["compression"]:
                    out["compression"].append(record.compression)
            elif isinstance(record, Footer):
                out["ended"] = "footer"
            elif isinstance(record, Message):
                ch = channels[record.channel_id]
                c = out["channels"][ch.topic]
                c["messages"] += 1
                out["messages"] += 1
                t = record.log_time
                for o in (c, out):
                    o["first_log_ns"] = t if o["first_log_ns"] is None else min(o["first_log_ns"], t)
                    o["last_log_ns"] = t if o["last_log_ns"] is None else max(o["last_log_ns"], t)
                try:
                    msg = json.loads(record.data)
                except ValueError:
                    continue
                c["decoded"] += 1
                v = validators.get(record.channel_id)
                if v is not None:
                    err = jsonschema.exceptions.best_match(v.iter_errors(msg))
                    if err is not None:
                        c["invalid"] += 1
                        if c["first_invalid"] is None:
                            c["first_invalid"] = f"{list(err.path)}: {err.message}"
                h = msg.get("header") if isinstance(msg, dict) else None
                if isinstance(h, dict) and "seq" in h and "epoch" in h:
                    key = (ch.topic, h["epoch"])
                    if key not in last_seq:
                        last_seq[key] = h["seq"]
                    elif h["seq"] > last_seq[key]:
                        # a repeated or older seq (a rogue's replay) is no loss and moves nothing
                        c["lost"] += h["seq"] - last_seq[key] - 1
                        last_seq[key] = h["seq"]
    except (McapError, EOFError, ValueError, KeyError) as e:
        out["ended"] = f"cut: {type(e).__name__}: {e}"[:200]
print(json.dumps(out))
