#!/usr/bin/env bash
# Benchmark of the FRI emulator's sender (issue 6): at 1 kHz for DURATION s (default 65) against
# a minimal answering remote (examples/min_remote.rs, a separate process built with contactd-fri)
# on loopback, once with absolute-deadline scheduling and once with a naive thread::sleep(T)
# loop (the peer), measured the same way in the same session. Prints a Markdown table.
#
#   scripts/bench_emulator.sh            # 65 s per mode
#   DURATION=10 scripts/bench_emulator.sh
#   PROFILE=dev NO_BUILD=1 scripts/bench_emulator.sh   # use the existing debug binaries
set -euo pipefail
cd "$(dirname "$0")/.."

export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/work/targets/emulator}"
DURATION="${DURATION:-65}"
PORT="${PORT:-49939}"
OUT="${OUT:-$CARGO_TARGET_DIR/bench-emulator-${PROFILE:-release}}"
mkdir -p "$OUT"

PROFILE="${PROFILE:-release}"
if [ "$PROFILE" = release ]; then dir=release; flag=--release; else dir=debug; flag=; fi
if [ -z "${NO_BUILD:-}" ]; then
    cargo build $flag -q -p contactd-emulator --bin fri-emulator --example min_remote
fi
BIN="$CARGO_TARGET_DIR/$dir/fri-emulator"
REMOTE="$CARGO_TARGET_DIR/$dir/examples/min_remote"
echo "== profile $PROFILE: $BIN"

echo "== machine: $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), load $(cut -d' ' -f1-3 /proc/loadavg)"

for mode in absolute naive_sleep; do
    "$REMOTE" "127.0.0.1:$PORT" "$((DURATION + 5))" > "$OUT/remote-$mode.json" &
    rpid=$!
    sleep 0.5
    echo "== $mode: $BIN --sim shore30 --seed 7 --period-ms 1 --target 127.0.0.1:$PORT --duration $DURATION --schedule $mode"
    "$BIN" --sim shore30 --seed 7 --period-ms 1 --target "127.0.0.1:$PORT" \
        --duration "$DURATION" --schedule "$mode" --quiet --json "$OUT/$mode.json" | tail -n +2 | head -4
    wait "$rpid"
done

python3 - "$OUT" <<'PY'
import json, sys, os
out = sys.argv[1]
rows = []
for mode in ("absolute", "naive_sleep"):
    r = json.load(open(os.path.join(out, mode + ".json")))["report"]
    j, i, t = r["send_jitter_us"], r["send_interval_us"], r["rtt_us"]
    rows.append((mode, r["sent"], r["duration_s"], r["achieved_rate_hz"], r["overruns"],
                 j["p50"], j["p99"], j["p999"], j["max"], i["p50"], i["p99"], i["max"],
                 t["p50"], t["p99"], t["p999"], t["max"], r["answer_rate"],
                 r["quality"]["perfect_s"]))
print()
print("| schedule | sent | s | rate Hz | overruns | lateness p50 µs | p99 | p99.9 | max | interval p50 µs | p99 | max | RTT p50 µs | p99 | p99.9 | max | answer rate | PERFECT s |")
print("|---|" + "---|" * 17)
for r in rows:
    print("| " + " | ".join(x if isinstance(x, str) else (f"{x:.1f}" if isinstance(x, float) else str(x)) for x in r) + " |")
PY
