#!/usr/bin/env python3
"""Minimal contactd subscriber, Python 3 standard library only.

Speaks version 1 of the subscriber protocol (docs/subscriber-protocol.md):

  1. SUBSCRIBE (binary encoding 0, or with --prior encoding 2: binary + the behaviour prior),
     zero-padded to 512 bytes so the daemon's ACK always fits;
  2. the ACK carries the lease id, the lease length and the phase names;
  3. RENEW with that lease id confirms the lease (samples start only after this), and is
     repeated every lease/3 to keep it;
  4. each 256-byte SAMPLE (320-byte SAMPLE_PRIOR with --prior) is decoded with `struct` and one
     line is printed per sample;
  5. UNSUBSCRIBE on exit (Ctrl-C, --count or --duration reached).
  With --health the SUBSCRIBE sets option bit 1 (byte 20) and the 128-byte HEALTH records
  (kind 0x12, once a second and when the daemon's warning rises) are decoded too.

Usage:
  python3 examples/subscriber.py [--daemon 127.0.0.1:49950] [--decimate N] [--prior]
                                 [--health] [--count N] [--duration SECONDS]

Output, one line per sample, then a summary line:
  seq=1234 fri_seq=1234 state=MON quality=PERFECT decision=contact filtered=contact margin=3.210 truth=2 flags=0x0 unknown=0 novelty=-2.000
  unknown=1 (flag 0x80, unknown_contact): the wrench is unlike every phase the model knows, and
  decision/filtered only name the nearest phase; novelty is the best phase's log-likelihood
  (nan when the output is not valid), the value the model compares with its threshold
  with --prior the line goes on with the prior block:
  ... prior_flags=0x3 deviation=2.310 t_contact=12.500 expected_fz=8.750 std_fz=1.250
  (deviation, expected_fz and std_fz are nan when the prior has no prediction, bit 0x1 unset)
  with --health, one line per health record:
  health seq=12 level=warning reasons=jitter_high,jitter_rising state=CMD quality=PERFECT answered=100/100 reply_p99_us=41.0 ctrl_jitter_ms=0.560 ctrl_latency_ms=1.020 jitter_trend_ms_per_s=0.125 eta_s=3.5
  summary received=200 lease_id=0x... phases=approach,contact,...
"""

import argparse
import os
import socket
import struct
import sys
import time

MAGIC = b"CDSP"
VERSION = 1
SUBSCRIBE, RENEW, UNSUBSCRIBE = 0x01, 0x02, 0x03
SAMPLE, SAMPLE_PRIOR, HEALTH, ACK, NAK = 0x10, 0x11, 0x12, 0x81, 0x82
HEALTH_LEN = 128
OPTION_HEALTH = 1  # SUBSCRIBE byte 20
LEVELS = {0: "ok", 1: "warning", 2: "degraded"}
REASONS = [(1, "reply_time_high"), (2, "jitter_high"), (4, "jitter_rising"), (8, "latency_high"),
           (16, "answer_rate_low"), (32, "measurements_missing"), (64, "quality_dropped"),
           (128, "no_controller")]
SUBSCRIBE_MIN_LEN, CONTROL_MIN_LEN, SAMPLE_LEN, SAMPLE_PRIOR_LEN = 512, 32, 256, 320
ENCODING_BINARY, ENCODING_BINARY_PRIOR = 0, 2
NO_DECISION = 0xFF
FLAG_UNKNOWN_CONTACT = 0x80  # docs/subscriber-protocol.md §7b
STATES = {0: "OFF", 1: "MON", 2: "CMD"}
QUALITIES = {0: "UNACCEPTABLE", 1: "BAD", 2: "OK", 3: "PERFECT"}
NAK_REASONS = {1: "not_allowed", 2: "full", 3: "unknown_lease", 4: "bad_value",
               5: "too_short", 6: "reply_too_large", 7: "unsupported_version", 8: "unknown_kind"}

# SAMPLE layout after the 8-byte prefix (little-endian):
# seq u64, recv_realtime_ns u64, fri_timestamp f32, fri_seq u16, state u8, quality u8,
# flags u32, truth_phase i32, n_phases u8, decision u8, decision_filtered u8, valid u8,
# missing_before u32, margin f64, margin_filtered f64, then 3 x 8 f64 (log-likelihood,
# posterior, filtered posterior).
SAMPLE_FMT = "<QQfHBBIiBBBBIdd8d8d8d"
assert struct.calcsize(SAMPLE_FMT) == SAMPLE_LEN - 8
# SAMPLE_PRIOR (kind 0x11) = the SAMPLE layout + this block at offset 256: expected wrench
# 6 x f32, its std 6 x f32, deviation f32, time since contact f32, prior flags u32 (1 valid,
# 2 in_contact, 4 onset, 8 beyond_horizon, 16 no_prior), 4 reserved bytes.
PRIOR_FMT = "<6f6fffI4x"
assert struct.calcsize(PRIOR_FMT) == SAMPLE_PRIOR_LEN - SAMPLE_LEN
# HEALTH (kind 0x12, docs/subscriber-protocol.md §7c) after the prefix: seq u64, realtime_ns u64,
# window_s f32, level u8, trigger u8, state u8, quality u8, reasons u32, period_s f32,
# fri_timestamp f32, accepted/replied/missing u32, answer_rate f32, reply p50/p99/p999/max u32 ns,
# controller answer_rate/latency_s/jitter_s/miss_rate f32, miss_counter u32, trend window_s,
# reply_p99 ns/s, jitter s/s, latency s/s, answer_rate 1/s, jitter_eta_s f32, 8 reserved bytes.
HEALTH_FMT = "<QQfBBBBIffIIIfIIIIffffIffffff8x"
assert struct.calcsize(HEALTH_FMT) == HEALTH_LEN - 8


def header(kind, request_id):
    return MAGIC + bytes([VERSION, kind, 0, 0]) + struct.pack("<I", request_id)


def subscribe_msg(request_id, decimation, encoding=ENCODING_BINARY, options=0):
    body = header(SUBSCRIBE, request_id) + struct.pack("<BBHIB", encoding, 0, decimation, 0, options)
    return body.ljust(SUBSCRIBE_MIN_LEN, b"\0")


def lease_msg(kind, request_id, lease_id):
    return (header(kind, request_id) + struct.pack("<Q", lease_id)).ljust(CONTROL_MIN_LEN, b"\0")


def parse_ack(d):
    lease_id, lease_ms, decimation, encoding, n = struct.unpack_from("<QIHBB", d, 12)
    names, at = [], 28
    for _ in range(n):
        ln = d[at]
        names.append(d[at + 1:at + 1 + ln].decode("utf-8"))
        at += 1 + ln
    return lease_id, lease_ms, decimation, names


def exchange(sock, msg, request_id, attempts=5, timeout=0.3):
    """Sends msg until an ACK/NAK with our request id arrives; returns (kind, datagram)."""
    for _ in range(attempts):
        sock.send(msg)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            sock.settimeout(max(deadline - time.monotonic(), 0.001))
            try:
                d = sock.recv(65536)
            except socket.timeout:
                break
            if len(d) >= 12 and d[:4] == MAGIC and struct.unpack_from("<I", d, 8)[0] == request_id:
                if d[5] in (ACK, NAK):
                    return d[5], d
    raise SystemExit("no answer from the daemon")


def refused(d):
    reason, detail = d[12], struct.unpack_from("<I", d, 16)[0]
    return "refused: %s (detail %d)" % (NAK_REASONS.get(reason, reason), detail)


def health_line(d):
    h = struct.unpack_from(HEALTH_FMT, d, 8)
    seq, level, state, quality, reasons = h[0], h[3], h[5], h[6], h[7]
    accepted, replied, p99 = h[10], h[11], h[15]
    ctrl_latency, ctrl_jitter, jitter_trend, eta = h[19], h[20], h[25], h[28]
    names = ",".join(n for b, n in REASONS if reasons & b) or "-"
    return ("health seq=%d level=%s reasons=%s state=%s quality=%s answered=%d/%d reply_p99_us=%.1f"
            " ctrl_jitter_ms=%.3f ctrl_latency_ms=%.3f jitter_trend_ms_per_s=%.3f eta_s=%.1f"
            % (seq, LEVELS.get(level, level), names, STATES.get(state, "none"),
               QUALITIES.get(quality, "none"), replied, accepted, p99 / 1e3, ctrl_jitter * 1e3,
               ctrl_latency * 1e3, jitter_trend * 1e3, eta))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--daemon", default="127.0.0.1:49950")
    ap.add_argument("--decimate", type=int, default=1)
    ap.add_argument("--prior", action="store_true",
                    help="subscribe with encoding 2 (SAMPLE_PRIOR) and print the prior block")
    ap.add_argument("--health", action="store_true",
                    help="also receive and print the link-health records (kind 0x12)")
    ap.add_argument("--count", type=int, default=0, help="stop after N samples (0 = never)")
    ap.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0 = never)")
    args = ap.parse_args()
    host, port = args.daemon.rsplit(":", 1)
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect((host.strip("[]"), int(port)))

    rid = int.from_bytes(os.urandom(4), "little")
    encoding = ENCODING_BINARY_PRIOR if args.prior else ENCODING_BINARY
    want_kind, want_len = (SAMPLE_PRIOR, SAMPLE_PRIOR_LEN) if args.prior else (SAMPLE, SAMPLE_LEN)
    options = OPTION_HEALTH if args.health else 0
    kind, d = exchange(sock, subscribe_msg(rid, args.decimate, encoding, options), rid)
    if kind == NAK:
        raise SystemExit("SUBSCRIBE " + refused(d))
    lease_id, lease_ms, _, phases = parse_ack(d)
    rid += 1
    kind, d = exchange(sock, lease_msg(RENEW, rid, lease_id), rid)  # confirm
    if kind == NAK:
        raise SystemExit("RENEW " + refused(d))

    def name(i):
        return "none" if i == NO_DECISION or i >= len(phases) else phases[i]

    received, start = 0, time.monotonic()
    next_renew = start + lease_ms / 3000.0
    try:
        while True:
            now = time.monotonic()
            if args.duration and now - start >= args.duration:
                break
            if now >= next_renew:
                rid += 1
                sock.send(lease_msg(RENEW, rid, lease_id))
                next_renew = now + lease_ms / 3000.0
            sock.settimeout(max(min(next_renew - now, 0.2), 0.001))
            try:
                d = sock.recv(65536)
            except socket.timeout:
                continue
            except ConnectionRefusedError:
                raise SystemExit("daemon went away")
            if len(d) < 8 or d[:4] != MAGIC or d[4] != VERSION:
                continue
            if d[5] == NAK and d[12] == 3:  # unknown_lease: lease lost, stop
                raise SystemExit("lease lost")
            if d[5] == HEALTH and len(d) == HEALTH_LEN:
                print(health_line(d))
                continue
            if d[5] != want_kind or len(d) != want_len:
                continue  # renewal ACKs
            f = struct.unpack_from(SAMPLE_FMT, d, 8)
            seq, _, _, fri_seq, state, quality, flags, truth, n, dec, dec_f, valid, _, margin = f[:14]
            log_likelihood = f[15:15 + min(n, 8)]
            # The binary SAMPLE has no novelty field: it is the best phase's log-likelihood.
            novelty = max(log_likelihood) if valid and log_likelihood else float("nan")
            line = ("seq=%d fri_seq=%d state=%s quality=%s decision=%s filtered=%s margin=%.3f truth=%d flags=%#x"
                    " unknown=%d novelty=%.3f"
                    % (seq, fri_seq, STATES.get(state, "UNKNOWN"), QUALITIES.get(quality, "UNKNOWN"),
                       name(dec), name(dec_f), margin, truth, flags,
                       1 if flags & FLAG_UNKNOWN_CONTACT else 0, novelty))
            if args.prior:
                p = struct.unpack_from(PRIOR_FMT, d, SAMPLE_LEN)
                expected, std, deviation, t_contact, pflags = p[0:6], p[6:12], p[12], p[13], p[14]
                line += (" prior_flags=%#x deviation=%.3f t_contact=%.3f expected_fz=%.3f std_fz=%.3f"
                         % (pflags, deviation, t_contact, expected[2], std[2]))
            print(line)
            received += 1
            if args.count and received >= args.count:
                break
    except KeyboardInterrupt:
        pass
    finally:
        rid += 1
        try:
            sock.send(lease_msg(UNSUBSCRIBE, rid, lease_id))
        except OSError:
            pass
    print("summary received=%d lease_id=%#x phases=%s" % (received, lease_id, ",".join(phases)))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
