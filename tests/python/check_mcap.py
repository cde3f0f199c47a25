#!/usr/bin/env python3
"""Validate contactd MCAP recordings with the ecosystem's own readers.

Usage: check_mcap.py PATH... [--expect-json SPEC] [--summary-json]

For every file it:
  * opens it with mcap's reader and validate_crcs=True (chunk, data and summary CRCs);
  * decodes every CDR message with mcap_ros2 (geometry_msgs/msg/WrenchStamped, PoseStamped,
    sensor_msgs/msg/JointState, contactd_msgs/msg/ClassifierOutput with its phase_names channel
    metadata) and every JSON message with json + a jsonschema validator built
    from the schema embedded in the file;
  * checks per-topic message counts against the summary statistics, log times in order, header
    stamps equal to publish_time, label/likelihood/decision/prior contents (a decision's
    "unknown" agrees with its unknown_contact flag bit), a time-windowed indexed
    read, the "run" metadata record and the attachments;
  * checks the expectations of SPEC (inline JSON or a path to a JSON file):
      {"topics": {"/lwr/wrench": 6550, ...},          exact counts (null = must be absent)
       "min_topics": {"/classifier/decision": 1},     lower bounds
       "metadata": {"run": {"material": "shore30"}},  required key/values
       "attachments": ["run_00.json"],                required attachment names
       "unknown_decisions": [lo, hi],                 decisions with "unknown": true, inclusive
       "files": {"run_00.mcap": {...}}}               per-file overrides by base name
Exits 0 when every file passes, 1 with one "FAIL <file>: <reason>" line per problem otherwise,
2 when the Python packages are missing.
"""

import argparse
import json
import math
import os
import sys

try:
    import jsonschema
    from mcap.decoder import DecoderFactory
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
except ImportError as e:  # pragma: no cover - environment problem, not a file problem
    print(f"check_mcap.py: missing Python package ({e}); run scripts/test.sh to create .venv "
          "from tests/python/requirements.txt", file=sys.stderr)
    sys.exit(2)

WRENCH = "/lwr/wrench"
LABEL = "/phase/label"
LIKELIHOODS = "/classifier/likelihoods"
DECISION = "/classifier/decision"
POSE = "/lwr/pose"
JOINTS = "/lwr/joints"
PRIOR = "/prior/expected"
OUTPUT = "/classifier/output"
# Subscriber-protocol flag bit of unknown contact (docs/subscriber-protocol.md §7b).
FLAG_UNKNOWN_CONTACT = 128

EXPECTED_SCHEMAS = {
    WRENCH: ("geometry_msgs/msg/WrenchStamped", "ros2msg", "cdr"),
    POSE: ("geometry_msgs/msg/PoseStamped", "ros2msg", "cdr"),
    JOINTS: ("sensor_msgs/msg/JointState", "ros2msg", "cdr"),
    LABEL: ("lwr.PhaseLabel", "jsonschema", "json"),
    LIKELIHOODS: ("lwr.PhaseLikelihoods", "jsonschema", "json"),
    DECISION: ("lwr.PhaseDecision", "jsonschema", "json"),
    PRIOR: ("contactd.PriorExpected", "jsonschema", "json"),
    OUTPUT: ("contactd_msgs/msg/ClassifierOutput", "ros2msg", "cdr"),
}


class Problem(Exception):
    pass


class JsonDecoderFactory(DecoderFactory):
    """json.loads plus validation against the channel's embedded JSON Schema."""

    def __init__(self):
        self.validators = {}

    def decoder_for(self, message_encoding, schema):
        if message_encoding != "json":
            return None
        validator = None
        if schema is not None and schema.encoding == "jsonschema":
            if schema.id not in self.validators:
                doc = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(doc)
                self.validators[schema.id] = jsonschema.Draft202012Validator(doc)
            validator = self.validators[schema.id]

        def decode(data):
            value = json.loads(data)
            if validator is not None:
                errors = sorted(validator.iter_errors(value), key=lambda e: list(e.path))
                if errors:
                    raise Problem(f"schema {schema.name}: {errors[0].message} at "
                                  f"{'/'.join(map(str, errors[0].path)) or '<root>'}")
            return value

        return decode


def stamp_ns(stamp, sec_key, nsec_key):
    return int(getattr(stamp, sec_key) if not isinstance(stamp, dict) else stamp[sec_key]) * 1_000_000_000 + int(
        getattr(stamp, nsec_key) if not isinstance(stamp, dict) else stamp[nsec_key])


def check_file(path, spec):
    problems = []
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True,
                             decoder_factories=[JsonDecoderFactory(), Ros2DecoderFactory()])
        header = reader.get_header()
        if not header.library.startswith("contactd-recording/"):
            problems.append(f"header library {header.library!r} is not contactd-recording")
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise Problem("no summary section with statistics (unfinished file?)")
        for cid, ch in summary.channels.items():
            want = EXPECTED_SCHEMAS.get(ch.topic)
            if want is None:
                continue
            sch = summary.schemas.get(ch.schema_id)
            got = (sch.name if sch else None, sch.encoding if sch else None, ch.message_encoding)
            if got != want:
                problems.append(f"topic {ch.topic}: schema/encodings {got}, expected {want}")

        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        run_meta = meta.get("run")
        phase_names = []
        if run_meta is not None:
            for key in ("name", "source", "phase_names"):
                if key not in run_meta:
                    problems.append(f"metadata 'run' lacks key {key!r}")
            try:
                phase_names = json.loads(run_meta.get("phase_names", "[]"))
                if not (isinstance(phase_names, list) and all(isinstance(p, str) for p in phase_names)):
                    problems.append("metadata 'run'.phase_names is not a JSON list of strings")
                    phase_names = []
            except json.JSONDecodeError as e:
                problems.append(f"metadata 'run'.phase_names is not JSON: {e}")
            if "rate_hz" in run_meta:
                try:
                    if not float(run_meta["rate_hz"]) > 0:
                        problems.append(f"metadata 'run'.rate_hz = {run_meta['rate_hz']} is not > 0")
                except ValueError:
                    problems.append(f"metadata 'run'.rate_hz = {run_meta['rate_hz']!r} is not a number")

        attachments = {}
        for a in reader.iter_attachments():
            if a.name in attachments:
                problems.append(f"attachment {a.name!r} appears twice")
            attachments[a.name] = a
            if a.media_type == "application/json":
                try:
                    json.loads(a.data)
                except (json.JSONDecodeError, UnicodeDecodeError) as e:
                    problems.append(f"attachment {a.name!r} is application/json but not JSON: {e}")

        output_phases = {}
        for cid, ch in summary.channels.items():
            if ch.topic == OUTPUT:
                try:
                    output_phases[cid] = json.loads(ch.metadata.get("phase_names", "null"))
                except json.JSONDecodeError as e:
                    problems.append(f"{OUTPUT}: channel metadata phase_names is not JSON: {e}")
                if not isinstance(output_phases.get(cid), list):
                    problems.append(f"{OUTPUT}: channel metadata lacks a phase_names list")
                    output_phases[cid] = None

        counts = {}
        last_log = {}
        wrench_logs = []
        unknown_decisions = 0
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if message.log_time < last_log.get(topic, 0):
                problems.append(f"{topic}: log time goes backwards at message {counts[topic] - 1}")
            last_log[topic] = message.log_time
            where = f"{topic} message {counts[topic] - 1}"
            if topic == WRENCH:
                wrench_logs.append(message.log_time)
                st = decoded.header.stamp
                if st.sec * 1_000_000_000 + st.nanosec != message.publish_time:
                    problems.append(f"{where}: header stamp != publish_time")
                if not decoded.header.frame_id:
                    problems.append(f"{where}: empty frame_id")
                for part in (decoded.wrench.force, decoded.wrench.torque):
                    for v in (part.x, part.y, part.z):
                        if not isinstance(v, float):
                            problems.append(f"{where}: wrench value {v!r} is not a float")
            elif topic == POSE:
                q = decoded.pose.orientation
                n = math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2)
                if abs(n - 1.0) > 1e-9:
                    problems.append(f"{where}: orientation quaternion has norm {n}")
            elif topic == JOINTS:
                if len(decoded.position) != len(decoded.name):
                    problems.append(f"{where}: {len(decoded.position)} positions, {len(decoded.name)} names")
            elif topic == LABEL:
                p = decoded["phase"]
                if phase_names and p != 0:
                    if not 1 <= p <= len(phase_names):
                        problems.append(f"{where}: phase {p} outside 1..={len(phase_names)}")
                    elif decoded["name"] != phase_names[p - 1]:
                        problems.append(f"{where}: name {decoded['name']!r} != {phase_names[p - 1]!r}")
                if stamp_ns(decoded["timestamp"], "sec", "nsec") != message.log_time:
                    problems.append(f"{where}: timestamp != log_time")
            elif topic == LIKELIHOODS:
                n = len(decoded["phases"])
                for key in ("log_likelihood", "posterior", "posterior_filtered"):
                    if len(decoded[key]) != n:
                        problems.append(f"{where}: {key} has {len(decoded[key])} values for {n} phases")
                for key in ("posterior", "posterior_filtered"):
                    vals = [v for v in decoded[key] if v is not None]
                    if vals and len(vals) == n and abs(sum(vals) - 1.0) > 1e-6:
                        problems.append(f"{where}: {key} sums to {sum(vals)}")
                if stamp_ns(decoded["timestamp"], "sec", "nsec") != message.publish_time:
                    problems.append(f"{where}: timestamp != publish_time")
            elif topic == OUTPUT:
                st = decoded.stamp
                if st.sec * 1_000_000_000 + st.nanosec != message.publish_time:
                    problems.append(f"{where}: stamp != publish_time")
                n = len(decoded.log_likelihood)
                names = output_phases.get(channel.id)
                if names is not None and len(names) != n:
                    problems.append(f"{where}: {n} values for {len(names)} phase names")
                for key in ("posterior", "posterior_filtered"):
                    vals = list(getattr(decoded, key))
                    if len(vals) != n:
                        problems.append(f"{where}: {key} has {len(vals)} values for {n} phases")
                    elif vals and abs(sum(vals) - 1.0) > 1e-5:  # float32 values
                        problems.append(f"{where}: {key} sums to {sum(vals)}")
                for key in ("phase_index", "phase_filtered_index"):
                    if n and not 0 <= getattr(decoded, key) < n:
                        problems.append(f"{where}: {key} {getattr(decoded, key)} outside 0..{n}")
            elif topic == DECISION:
                if stamp_ns(decoded["timestamp"], "sec", "nsec") != message.publish_time:
                    problems.append(f"{where}: timestamp != publish_time")
                # Unknown contact: the key (optional, absent in older files) agrees with the
                # flag bit it mirrors, and an unknown decision has a novelty.
                if "unknown" in decoded:
                    if decoded["unknown"] != bool(decoded["flags"] & FLAG_UNKNOWN_CONTACT):
                        problems.append(f"{where}: unknown={decoded['unknown']} but flags={decoded['flags']:#x}")
                    if decoded["unknown"]:
                        unknown_decisions += 1
                        if decoded.get("novelty") is None:
                            problems.append(f"{where}: unknown without a novelty")
            elif topic == PRIOR:
                if stamp_ns(decoded["timestamp"], "sec", "nsec") != message.publish_time:
                    problems.append(f"{where}: timestamp != publish_time")
                if not decoded["material"]:
                    problems.append(f"{where}: empty material")
                # Written only for valid outputs: a prediction is there, its std is a std.
                if decoded["deviation"] is None or not all(
                        v is not None for v in decoded["expected_wrench"]):
                    problems.append(f"{where}: a recorded prior output without a prediction")
                if any(v is not None and v < 0 for v in decoded["expected_std"]):
                    problems.append(f"{where}: negative expected_std {decoded['expected_std']}")
                if decoded["onset"] and decoded["time_since_contact_s"] != 0:
                    problems.append(f"{where}: onset at time_since_contact_s "
                                    f"{decoded['time_since_contact_s']}")
            if len(problems) > 20:
                break

        by_channel = summary.statistics.channel_message_counts
        summary_counts = {}
        for cid, n in by_channel.items():
            topic = summary.channels[cid].topic
            summary_counts[topic] = summary_counts.get(topic, 0) + n
        if summary_counts != counts:
            problems.append(f"message counts {counts} differ from the summary's {summary_counts}")
        if summary.statistics.message_count != sum(counts.values()):
            problems.append(f"statistics.message_count {summary.statistics.message_count} != "
                            f"{sum(counts.values())} messages read")

        # Indexed, time-windowed read of the wrench topic agrees with the linear pass.
        if len(wrench_logs) >= 3:
            lo = wrench_logs[len(wrench_logs) // 3]
            hi = wrench_logs[2 * len(wrench_logs) // 3]
            want = sum(1 for t in wrench_logs if lo <= t < hi)
            got = sum(1 for _ in reader.iter_messages(topics=[WRENCH], starting_at=lo, ending_before=hi))
            if got != want:
                problems.append(f"windowed read of {WRENCH} gave {got} messages, expected {want}")

    # Expectations.
    for topic, n in (spec.get("topics") or {}).items():
        got = counts.get(topic)
        if n is None:
            if got:
                problems.append(f"topic {topic}: expected absent, found {got} messages")
        elif got != n:
            problems.append(f"topic {topic}: {got or 0} messages, expected {n}")
    for topic, n in (spec.get("min_topics") or {}).items():
        if counts.get(topic, 0) < n:
            problems.append(f"topic {topic}: {counts.get(topic, 0)} messages, expected at least {n}")
    bounds = spec.get("unknown_decisions")
    if bounds is not None and not bounds[0] <= unknown_decisions <= bounds[1]:
        problems.append(f"{unknown_decisions} decisions say unknown, expected {bounds[0]}..={bounds[1]}")
    for name, kv in (spec.get("metadata") or {}).items():
        if name not in meta:
            problems.append(f"metadata record {name!r} missing (have {sorted(meta)})")
            continue
        for k, v in kv.items():
            if meta[name].get(k) != v:
                problems.append(f"metadata {name!r}.{k} = {meta[name].get(k)!r}, expected {v!r}")
    for name in spec.get("attachments") or []:
        if name not in attachments:
            problems.append(f"attachment {name!r} missing (have {sorted(attachments)})")
    return counts, problems


def load_spec(text):
    if text is None:
        return {}
    if text.lstrip().startswith("{"):
        return json.loads(text)
    with open(text, encoding="utf-8") as f:
        return json.load(f)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("paths", nargs="+", help="MCAP files")
    ap.add_argument("--expect-json", help="expectations: inline JSON or a JSON file")
    ap.add_argument("--summary-json", action="store_true", help="print per-file counts as JSON")
    args = ap.parse_args()
    try:
        spec = load_spec(args.expect_json)
    except (OSError, json.JSONDecodeError) as e:
        print(f"check_mcap.py: bad --expect-json: {e}", file=sys.stderr)
        return 2
    failed = 0
    report = {}
    for path in args.paths:
        file_spec = dict(spec)
        file_spec.pop("files", None)
        file_spec.update((spec.get("files") or {}).get(os.path.basename(path), {}))
        try:
            counts, problems = check_file(path, file_spec)
        except Exception as e:  # any reader/decoder error is a failed file, reported clearly
            counts, problems = {}, [f"{type(e).__name__}: {e}"]
        report[path] = counts
        if problems:
            failed += 1
            for p in problems:
                print(f"FAIL {path}: {p}")
        else:
            print(f"OK {path}: " + ", ".join(f"{t}={n}" for t, n in sorted(counts.items())))
    if args.summary_json:
        print(json.dumps(report, sort_keys=True))
    if failed:
        print(f"check_mcap.py: {failed} of {len(args.paths)} file(s) failed", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
