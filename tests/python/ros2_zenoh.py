"""A ROS 2 consumer without a ROS install: PyPI `eclipse-zenoh` subscribes to the daemon's topics
by rmw_zenoh's key expressions and PyPI `rosbags` decodes the CDR payloads.

Driven by tests/tests/zenoh_fleet.rs over stdin/stdout (one JSON object per stdout line):
  start  -> subscribes to <domain>/<ns>/wrench/geometry_msgs::msg::dds_::WrenchStamped_/* and
            <domain>/<ns>/contact_state/contactd_msgs::msg::dds_::ContactState_/* (the type
            hash chunk is a wildcard: the key it arrives on is reported, and checked by the
            test), prints {"ready": true}
  "graph" -> gets the rmw_zenoh liveliness tokens @ros2_lv/<domain>/** and prints them
  "stop"  -> prints every message decoded, with its rmw_zenoh attachment
Decoding follows docs/ros2.md and the .msg file only.
"""

import argparse
import json
import struct
import sys
import threading
from pathlib import Path

import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def parse_attachment(b: bytes) -> dict:
    # rmw_zenoh >= 0.2.4: int64 sequence_number, int64 source_timestamp, then the GID as a
    # zenoh-ext sequence: its length (one byte, 16) and 16 bytes.
    if len(b) != 33 or b[16] != 16:
        raise ValueError(f"attachment of {len(b)} bytes: {b.hex()}")
    seq, ts = struct.unpack_from("<qq", b, 0)
    return {"seq": seq, "source_timestamp_ns": ts, "gid": b[17:33].hex()}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--namespace", required=True, help="e.g. /lwr_r (no trailing slash)")
    ap.add_argument("--msg", required=True, help="path to ContactState.msg")
    args = ap.parse_args()

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(Path(args.msg).read_text(), "contactd_msgs/msg/ContactState"))

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    ns = args.namespace.strip("/")
    lock = threading.Lock()
    got = {"wrench": [], "contact_state": [], "errors": []}

    def on(topic, msgtype):
        def cb(sample):
            try:
                att = sample.attachment
                if att is None:
                    raise ValueError("no attachment (an rmw_zenoh subscriber would drop it)")
                a = parse_attachment(att.to_bytes())
                m = store.deserialize_cdr(sample.payload.to_bytes(), msgtype)
                stamp_ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                if topic == "wrench":
                    v = {
                        "stamp_ns": stamp_ns,
                        "frame_id": m.header.frame_id,
                        "force": [m.wrench.force.x, m.wrench.force.y, m.wrench.force.z],
                        "torque": [m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z],
                    }
                else:
                    v = {
                        "stamp_ns": stamp_ns,
                        "frame_id": m.header.frame_id,
                        "seq": int(m.seq),
                        "fri_seq": int(m.fri_seq),
                        "phases": list(m.phases),
                        "decision": int(m.decision),
                        "decision_filtered": int(m.decision_filtered),
                        "phase": m.phase,
                        "phase_filtered": m.phase_filtered,
                        "posterior_filtered": [float(x) for x in m.posterior_filtered],
                        "valid": bool(m.valid),
                        "force": [m.wrench.force.x, m.wrench.force.y, m.wrench.force.z],
                    }
                with lock:
                    got[topic].append({"key": str(sample.key_expr), "att": a, "msg": v})
            except Exception as e:  # noqa: BLE001 - reported to the Rust side
                with lock:
                    got["errors"].append(f"{topic}: {e!r}")

        return cb

    d = args.domain
    subs = [
        session.declare_subscriber(
            f"{d}/{ns}/wrench/geometry_msgs::msg::dds_::WrenchStamped_/*",
            on("wrench", "geometry_msgs/msg/WrenchStamped"),
        ),
        session.declare_subscriber(
            f"{d}/{ns}/contact_state/contactd_msgs::msg::dds_::ContactState_/*",
            on("contact_state", "contactd_msgs/msg/ContactState"),
        ),
    ]
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "graph":
            tokens = []
            for reply in session.liveliness().get(f"@ros2_lv/{d}/**", timeout=5.0):
                if reply.ok is not None:
                    tokens.append(str(reply.ok.key_expr))
            print(json.dumps({"graph": sorted(tokens)}), flush=True)
        elif cmd == "stop":
            with lock:
                print(json.dumps({"result": got}), flush=True)
            break
    for s in subs:
        s.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
