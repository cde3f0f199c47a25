#!/usr/bin/env bash
# The fleet benchmark (issue 18): `contactd fleet-demo` with N = 1, 4, 16 robots at 100 Hz and
# one robot at 1 kHz. Each robot is an emulated KRC (in the fleet-demo process) and a
# `contactd run` child process publishing on Zenoh; one consumer subscribes to
# contactd/*/state and also holds a UDP subscription to every daemon, so both paths are
# measured in the same run on the same samples:
#   delivered   distinct samples received / samples produced (measurements answered)
#   p50, p99    wrench received by the daemon -> sample received by the consumer, µs
#               (both ends read this host's CLOCK_REALTIME)
#   cpu/robot   utime+stime of each daemon process over the run, % of one core (mean)
# Usage: scripts/bench_fleet.sh [SECONDS per run, default 20] [SETS, default "1x100 4x100 16x100 1x1000"]
# Writes one JSON per set to ${BENCH_OUT:-target/bench_fleet}/ and prints a table.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-20}
sets=${2:-"1x100 4x100 16x100 1x1000"}
target_dir=${CARGO_TARGET_DIR:-target}
out=${BENCH_OUT:-$target_dir/bench_fleet}
mkdir -p "$out"
nice -n 10 cargo build --release -q -p contactd --bin contactd
bin=$target_dir/release/contactd
printf '%-8s %-6s %10s %10s %12s %12s %10s\n' robots rate_hz zenoh_dlv udp_dlv "zenoh p50/p99" "udp p50/p99" cpu/robot
for s in $sets; do
  n=${s%x*}
  hz=${s#*x}
  j="$out/fleet-${n}x${hz}.json"
  "$bin" fleet-demo --robots "$n" --rate-hz "$hz" --seconds "$secs" --quiet --json "$j" > "$out/fleet-${n}x${hz}.txt"
  python3 - "$j" <<'PY'
import json, sys
f = json.load(open(sys.argv[1]))
z, u = f["zenoh_latency_us"], f["udp_latency_us"]
print(f'{f["robots"]:<8} {f["rate_hz"]:<6g} {f["zenoh_delivered_ratio"]:>10.4f} {f["udp_delivered_ratio"]:>10.4f} '
      f'{z[0]:>6.0f}/{z[1]:<6.0f} {u[0]:>6.0f}/{u[1]:<6.0f} {f["cpu_per_robot_pct"]:>9.1f}%')
PY
done
echo "machine: $(nproc) vCPU, load $(cut -d' ' -f1-3 /proc/loadavg); JSON in $out"
