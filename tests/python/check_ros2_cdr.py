#!/usr/bin/env python3
"""Decodes contactd's ROS 2 CDR payloads with the PyPI `rosbags` type store, independently of
our Rust decoder, and compares every field with what the Rust side says it encoded.

Usage: check_ros2_cdr.py MANIFEST.json

The manifest (written by tests/tests/ros2_cdr.rs) lists messages:
  {"msg_files": {"contactd_msgs/msg/ContactState": "<path to ContactState.msg>", ...},
   "messages": [{"file": "<payload path>", "type": "geometry_msgs/msg/WrenchStamped",
                 "expect": {...every field...}}],
   "constants": {"contactd_msgs/msg/ContactState": {"FRI_STATE_CMD": 2, ...}}}
Expected floats come as strings (Rust's `{:?}`: "0.25", "-inf", "NaN"): JSON has no infinities.
Types not in the manifest's msg_files come from rosbags' ROS 2 Jazzy store. Nothing is
computed here: only decoded and compared. Exits 1 naming every mismatch; prints one line per
message when all hold.
"""

import json
import math
import sys
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def same_float(got, want):
    want = float(want)
    got = float(got)
    if math.isnan(want):
        return math.isnan(got)
    return got == want


def compare(store, path, got, want, errors):
    if isinstance(want, dict):
        # The type store's field list (constants and __msgtype__ are not fields).
        names = {name for name, _ in store.fielddefs[got.__msgtype__][1]}
        if names != set(want):
            errors.append(f"{path}: fields {sorted(names)} != expected {sorted(want)}")
        for k, v in want.items():
            if k in names:
                compare(store, f"{path}.{k}", getattr(got, k), v, errors)
    elif isinstance(want, list):
        got = list(got)
        if len(got) != len(want):
            errors.append(f"{path}: {len(got)} elements, expected {len(want)}")
            return
        for i, (g, w) in enumerate(zip(got, want)):
            compare(store, f"{path}[{i}]", g, w, errors)
    elif isinstance(want, str) and not isinstance(got, str):
        if not same_float(got, want):
            errors.append(f"{path}: {got!r} != {want}")
    elif isinstance(want, bool):
        if type(got).__name__ not in ("bool", "bool_") or bool(got) != want:
            errors.append(f"{path}: {got!r} != {want!r}")
    else:
        if got != want:
            errors.append(f"{path}: {got!r} != {want!r}")


def main():
    manifest = json.loads(Path(sys.argv[1]).read_text())
    store = get_typestore(Stores.ROS2_JAZZY)
    for name, msg_path in manifest["msg_files"].items():
        store.register(get_types_from_msg(Path(msg_path).read_text(), name))
    errors = []
    for name, consts in manifest.get("constants", {}).items():
        cls = store.types[name]
        for k, v in consts.items():
            if getattr(cls, k, None) != v:
                errors.append(f"{name}.{k}: {getattr(cls, k, None)!r} != {v!r}")
    for m in manifest["messages"]:
        data = Path(m["file"]).read_bytes()
        try:
            msg = store.deserialize_cdr(data, m["type"])
        except Exception as e:  # noqa: BLE001 - the message says which payload
            errors.append(f"{m['file']}: rosbags cannot decode it as {m['type']}: {e}")
            continue
        before = len(errors)
        compare(store, m["type"], msg, m["expect"], errors)
        if len(errors) == before:
            print(f"ok {m['type']} {Path(m['file']).name} ({len(data)} bytes)")
    for e in errors:
        print("MISMATCH", e)
    sys.exit(1 if errors else 0)


if __name__ == "__main__":
    main()
