#!/usr/bin/env bash
# Flight recorder cost (issue 21): `contactd run` (bundled shore30 model, no recording, no
# subscribers) driven by the FRI emulator at 1 kHz for CYCLES cycles, alternately with
# [blackbox] enabled = false and true, ROUNDS times, side by side in one run. Per daemon
# process it reads utime+stime from /proc/<pid>/stat over the emulator's run and VmRSS /
# VmHWM at its end, and prints CPU per 10 000 cycles (the process, its FRI thread and the
# flight recorder's thread, from /proc/<pid>/task/<tid>/stat) and RSS per mode, and the on/off
# ratios.
# Usage: scripts/bench_blackbox.sh [CYCLES (10000)] [ROUNDS (3)]
set -euo pipefail
cd "$(dirname "$0")/.."
cycles="${1:-10000}"
rounds="${2:-3}"
cargo build --release -p contactd --bin contactd -p contactd-emulator --bin fri-emulator >&2
bin="${CARGO_TARGET_DIR:-target}/release"
tck=$(getconf CLK_TCK)
# utime+stime (ticks) of the thread of $1 named $2 (0 when there is none).
thread_ticks() {
  local t
  for t in /proc/"$1"/task/*; do
    if [ "$(cat "$t/comm" 2>/dev/null)" = "$2" ]; then
      awk '{ print $14 + $15 }' "$t/stat"
      return
    fi
  done
  echo 0
}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'), $(uname -r)"
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
secs=$(awk -v c="$cycles" 'BEGIN { printf "%.3f", c / 1000 }')
port=49971
printf "%-5s %-4s %9s %11s %10s %10s %9s %9s %6s\n" round mode answered "cpu_ms/10k" "fri_ms/10k" "bb_ms/10k" rss_kib hwm_kib dumps
for r in $(seq 1 "$rounds"); do
  for mode in off on; do
    port=$((port + 2))
    enabled=$([ "$mode" = on ] && echo true || echo false)
    cat > "$work/c.toml" <<TOML
[fri]
listen = "127.0.0.1:$port"
[publish]
listen = "127.0.0.1:$((port + 1))"
[telemetry]
status_interval_s = 0
[blackbox]
enabled = $enabled
dir = "$work/dumps"
TOML
    "$bin/contactd" run --config "$work/c.toml" --model config/models/shore30.json > "$work/run.log" 2>&1 &
    pid=$!
    sleep 1
    t0=$(awk '{ print $14 + $15 }' "/proc/$pid/stat")
    f0=$(thread_ticks "$pid" contactd-fri-rt)
    b0=$(thread_ticks "$pid" contactd-blackb)
    "$bin/fri-emulator" --run sim/runs/shore30/run_05.mcap --target "127.0.0.1:$port" \
      --period-ms 1 --duration "$secs" --quiet > "$work/emu.log" 2>&1 || true
    t1=$(awk '{ print $14 + $15 }' "/proc/$pid/stat")
    f1=$(thread_ticks "$pid" contactd-fri-rt)
    b1=$(thread_ticks "$pid" contactd-blackb)
    rss=$(awk '/^VmRSS/ { print $2 }' "/proc/$pid/status")
    hwm=$(awk '/^VmHWM/ { print $2 }' "/proc/$pid/status")
    kill -INT "$pid"
    wait "$pid" || true
    answered=$(sed -n 's/^FRI: .* \([0-9]*\) answered.*/\1/p' "$work/run.log")
    dumps=$(sed -n 's/^flight recorder: .* \([0-9]*\) dumps written.*/\1/p' "$work/run.log")
    per10k() { awk -v a="$1" -v b="$2" -v t="$tck" -v n="$answered" 'BEGIN { printf "%.1f", (b - a) * 1000 / t / n * 10000 }'; }
    cpu=$(per10k "$t0" "$t1")
    fri=$(per10k "$f0" "$f1")
    bbx=$(per10k "$b0" "$b1")
    printf "%-5s %-4s %9s %11s %10s %10s %9s %9s %6s\n" "$r" "$mode" "$answered" "$cpu" "$fri" "$bbx" "$rss" "$hwm" "${dumps:--}"
    echo "$mode $cpu $rss $hwm $fri $bbx" >> "$work/rows"
  done
done
awk '{ n[$1]++; c[$1] += $2; r[$1] += $3; h[$1] += $4; f[$1] += $5; b[$1] += $6 }
     END {
       printf "mean off: %.1f ms CPU / 10k cycles, RSS %.0f KiB (HWM %.0f)\n", c["off"]/n["off"], r["off"]/n["off"], h["off"]/n["off"]
       printf "mean on:  %.1f ms CPU / 10k cycles, RSS %.0f KiB (HWM %.0f)\n", c["on"]/n["on"], r["on"]/n["on"], h["on"]/n["on"]
       printf "mean FRI thread: off %.1f, on %.1f ms / 10k cycles (ratio %.2f); flight recorder thread (on): %.1f ms / 10k cycles\n", f["off"]/n["off"], f["on"]/n["on"], (f["on"]/n["on"])/(f["off"]/n["off"]), b["on"]/n["on"]
       printf "ratio on/off: CPU %.2f, RSS %.2f; RSS on - off: %.0f KiB\n", (c["on"]/n["on"])/(c["off"]/n["off"]), (r["on"]/n["on"])/(r["off"]/n["off"]), r["on"]/n["on"] - r["off"]/n["off"]
     }' "$work/rows"
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
