"""An independent fleet consumer: the PyPI `eclipse-zenoh` client reads contactd's key space.

Driven over stdin/stdout by tests/tests/zenoh_fleet.rs (one JSON object per stdout line):
  start   -> subscribes to contactd/*/state, contactd/*/wrench, contactd/*/health and the
             liveliness of contactd/*, then prints {"ready": true}
  "query" -> gets contactd/*/state, contactd/*/model, contactd/*/config, prints the answers
  "stop"  -> waits (up to --leave-timeout s) for every robot's liveliness token to go, then
             prints everything received, decoded from the documented formats (docs/zenoh.md)
Only what docs/zenoh.md says is used; nothing is imported from this repository.
"""

import argparse
import json
import sys
import threading
import time

import zenoh

def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True, help="zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--leave-timeout", type=float, default=10.0)
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    lock = threading.Lock()
    got = {"state": {}, "wrench": {}, "health": {}, "alive": {}, "errors": []}

    def robot_of(key: str) -> str:
        parts = key.split("/")
        return parts[1] if len(parts) > 1 else ""

    def on(kind):
        def cb(sample):
            key = str(sample.key_expr)
            try:
                payload = sample.payload.to_bytes()
                enc = str(sample.encoding)
                if kind == "state" and enc.startswith("application/octet-stream"):
                    value = {"binary_len": len(payload)}
                else:
                    value = json.loads(payload)
                with lock:
                    got[kind].setdefault(robot_of(key), []).append(
                        {"v": value, "enc": enc, "t_ns": time.time_ns()}
                    )
            except Exception as e:  # noqa: BLE001 - reported to the Rust side
                with lock:
                    got["errors"].append(f"{kind} {key}: {e!r}")

        return cb

    def on_alive(sample):
        with lock:
            got["alive"].setdefault(str(sample.key_expr), []).append(str(sample.kind))

    subs = [
        session.declare_subscriber("contactd/*/state", on("state")),
        session.declare_subscriber("contactd/*/wrench", on("wrench")),
        session.declare_subscriber("contactd/*/health", on("health")),
        session.liveliness().declare_subscriber("contactd/*", on_alive, history=True),
    ]
    print(json.dumps({"ready": True}), flush=True)

    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "query":
            answers = {}
            for sel in ("contactd/*/state", "contactd/*/model", "contactd/*/config"):
                out = []
                for reply in session.get(sel, timeout=5.0):
                    if reply.ok is not None:
                        s = reply.ok
                        body = s.payload.to_bytes()
                        enc = str(s.encoding)
                        if enc.startswith("application/json"):
                            body = json.loads(body)
                        else:
                            body = body.decode("utf-8", "replace")
                        out.append({"key": str(s.key_expr), "enc": enc, "body": body})
                    else:
                        out.append({"error": reply.err.payload.to_string()})
                answers[sel] = out
            print(json.dumps({"query": answers}), flush=True)
        elif cmd == "stop":
            deadline = time.monotonic() + args.leave_timeout
            while time.monotonic() < deadline:
                with lock:
                    gone = all(
                        kinds and kinds[-1] == "SampleKind.DELETE"
                        for kinds in got["alive"].values()
                    )
                if gone and got["alive"]:
                    break
                time.sleep(0.05)
            with lock:
                print(json.dumps({"result": got}), flush=True)
            break
    for s in subs:
        s.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
