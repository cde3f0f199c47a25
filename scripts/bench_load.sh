#!/usr/bin/env bash
# The load benchmark (issue 20): at 1 kHz, with a CPU hog on every core, how many
# measurements are answered in time and whether the KRC holds command mode, for contactd with
# its default config (SCHED_FIFO 80 + mlockall) and with real-time opted out, side by side
# with the floor responder (crates/emulator/examples/floor_responder.rs) run SCHED_OTHER and
# under `chrt -f 80`, all under the same fri-emulator (itself SCHED_FIFO 50 via --sched-fifo,
# so the measuring side is not the noise). Set-ups alternate within each round.
# Per run: answered in time / judged, the emulator's RTT p50/p99/p99.9 (µs), seconds the KRC
# spent at each quality, and CMD->MON fallbacks (0 = command mode held).
# Usage: scripts/bench_load.sh [SECONDS per run, default 20] [ROUNDS, default 2] [HOGS, default nproc]
# Needs SCHED_FIFO (root, or CAP_SYS_NICE / an rtprio limit); it says so if refused.
# Prints one line per run and writes them to ${BENCH_OUT:-target/bench_load.tsv}.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-20}
rounds=${2:-2}
hogs=${3:-$(nproc)}
target_dir=${CARGO_TARGET_DIR:-target}
out=${BENCH_OUT:-$target_dir/bench_load.tsv}
nice -n 10 cargo build --release -q -p contactd -p contactd-emulator --bin contactd --bin fri-emulator --example floor_responder
bin=$target_dir/release
tmp=$(mktemp -d)
hog_pids=()
cleanup() {
  for p in "${hog_pids[@]}"; do kill "$p" 2>/dev/null || true; done
  rm -rf "$tmp"
}
trap cleanup EXIT
fri_port=49839
pub_port=49851
# The shipped config with real-time opted out: the only difference between the two contactd runs.
sed -e 's/^sched_fifo_priority = .*/sched_fifo_priority = 0/' -e 's/^mlockall = .*/mlockall = false/' \
  config/contactd.toml > "$tmp/no-rt.toml"
grep -q '^sched_fifo_priority = 0' "$tmp/no-rt.toml"

run_one() { # variant round
  local variant=$1 round=$2 pid
  case $variant in
    floor) "$bin/examples/floor_responder" "127.0.0.1:$fri_port" 2>/dev/null & pid=$! ;;
    floor_fifo) chrt -f 80 "$bin/examples/floor_responder" "127.0.0.1:$fri_port" 2>/dev/null & pid=$! ;;
    contactd) "$bin/contactd" run --config config/contactd.toml --fri-listen "127.0.0.1:$fri_port" \
                --publish-listen "127.0.0.1:$pub_port" >"$tmp/log" 2>&1 & pid=$! ;;
    contactd_no_rt) "$bin/contactd" run --config "$tmp/no-rt.toml" --fri-listen "127.0.0.1:$fri_port" \
                --publish-listen "127.0.0.1:$pub_port" >"$tmp/log" 2>&1 & pid=$! ;;
  esac
  sleep 1
  "$bin/fri-emulator" --sim shore30 --period-ms 1 --duration "$secs" --sched-fifo 50 \
    --target "127.0.0.1:$fri_port" --quiet --json "$tmp/r.json" >/dev/null 2>"$tmp/emu.err" || true
  kill -TERM "$pid" 2>/dev/null || true
  wait "$pid" 2>/dev/null || true
  local rt="-"
  if [ "${variant#contactd}" != "$variant" ]; then
    rt=$(grep -o 'real-time: [^"]*' "$tmp/log" | head -1 | sed 's/\x1b\[[0-9;]*m//g' | tr '\t' ' ')
  fi
  python3 - "$variant" "$round" "$tmp/r.json" "$rt" "$(cat "$tmp/emu.err")" <<'PY' | tee -a "$out"
import json, sys
variant, rnd, path, rt, emu_err = sys.argv[1:]
r = json.load(open(path))["report"]
judged = max(r.get("judged") or r["sent"], 1)
q = r["quality"]
fallbacks = sum(1 for t in r["transitions"] if t["from"] == "cmd" and t["to"] == "mon")
rtt = r["rtt_us"]
note = " | emulator: " + emu_err.strip() if r.get("sched_fifo_refused") else ""
print(f"{variant}\tround {rnd}\tin_time {r['answered_in_time']}/{judged} = {100 * r['answered_in_time'] / judged:.3f} %\t"
      f"rtt p50 {rtt['p50']:.1f} p99 {rtt['p99']:.1f} p99.9 {rtt['p999']:.1f}\t"
      f"quality s perfect/ok/bad/unacc {q['perfect_s']:.1f}/{q['ok_s']:.1f}/{q['bad_s']:.1f}/{q['unacceptable_s']:.1f}\t"
      f"entered_cmd {any(t['to'] == 'cmd' for t in r['transitions'])}\tcmd_to_mon {fallbacks}\t{rt}{note}")
PY
  sleep 1
}

: > "$out"
echo "# $(date -u +%FT%TZ) $(nproc) CPUs, $(uname -r), ${secs}s per run at 1 kHz, ${rounds} rounds, ${hogs} CPU hogs" | tee -a "$out"
for _ in $(seq 1 "$hogs"); do
  sh -c 'while :; do :; done' & hog_pids+=($!)
done
for round in $(seq 1 "$rounds"); do
  for variant in floor contactd_no_rt floor_fifo contactd; do
    run_one "$variant" "$round"
  done
done
