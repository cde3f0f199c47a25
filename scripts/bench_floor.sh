#!/usr/bin/env bash
# The floor benchmark (issue 20): contactd against the floor responder
# (crates/emulator/examples/floor_responder.rs) under the same fri-emulator, alternating, at
# 100 Hz and 1 kHz, in three set-ups: the floor, contactd with no model, contactd with the
# bundled model + 8 subscribers (examples/subscriber.py) + recording. Per run it reports:
#   cpu_s_10k   CPU seconds (utime+stime of the responder process, /proc/<pid>/stat) per 10 000
#               measurements the emulator sent, measured over the emulator's run only
#   vcs_cycle   voluntary context switches per measurement, summed over the responder's threads
#               (/proc/<pid>/task/*/status), with the per-thread split for contactd
#   rtt         the emulator's RTT percentiles (µs) and its answer rate
# Usage: scripts/bench_floor.sh [SECONDS per run, default 20] [ROUNDS, default 2] [PERIODS, default "10 1"]
# Prints one line per run and writes them to ${BENCH_OUT:-target/bench_floor.tsv}.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-20}
rounds=${2:-2}
periods=${3:-"10 1"}
target_dir=${CARGO_TARGET_DIR:-target}
out=${BENCH_OUT:-$target_dir/bench_floor.tsv}
nice -n 10 cargo build --release -q -p contactd -p contactd-emulator --bin contactd --bin fri-emulator --example floor_responder
bin=$target_dir/release
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fri_port=49838
pub_port=49850
hz=$(getconf CLK_TCK)

# proc_sample PID: "cpu_ticks vcs" and the per-thread vcs split on stderr-free stdout lines.
proc_sample() {
  python3 - "$1" <<'PY'
import sys, glob
pid = sys.argv[1]
stat = open(f"/proc/{pid}/stat").read()
fields = stat[stat.rindex(")") + 2:].split()
ticks = int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15)
threads = {}
for st in glob.glob(f"/proc/{pid}/task/*/status"):
    try:
        kv = dict(l.split(":", 1) for l in open(st).read().splitlines() if ":" in l)
    except OSError:
        continue
    name = kv["Name"].strip()
    threads[name] = threads.get(name, 0) + int(kv["voluntary_ctxt_switches"])
print(ticks, sum(threads.values()), ";".join(f"{k}={v}" for k, v in sorted(threads.items())))
PY
}

run_one() { # variant period round
  local variant=$1 period=$2 round=$3 pid subs=()
  case $variant in
    floor) "$bin/examples/floor_responder" "127.0.0.1:$fri_port" 2>/dev/null & pid=$! ;;
    nomodel) "$bin/contactd" run --fri-listen "127.0.0.1:$fri_port" --publish-listen "127.0.0.1:$pub_port" >/dev/null 2>&1 & pid=$! ;;
    full) "$bin/contactd" run --fri-listen "127.0.0.1:$fri_port" --publish-listen "127.0.0.1:$pub_port" \
            --model config/models/shore30.json --record "$tmp/session.mcap" >/dev/null 2>&1 & pid=$! ;;
  esac
  sleep 1
  if [ "$variant" = full ]; then
    for _ in 1 2 3 4 5 6 7 8; do
      python3 examples/subscriber.py --daemon "127.0.0.1:$pub_port" --duration $((secs + 3)) >/dev/null 2>&1 & subs+=($!)
    done
    sleep 1
  fi
  read -r t0 v0 split0 < <(proc_sample "$pid")
  "$bin/fri-emulator" --sim shore30 --period-ms "$period" --duration "$secs" \
    --target "127.0.0.1:$fri_port" --quiet --json "$tmp/r.json" >/dev/null
  read -r t1 v1 split < <(proc_sample "$pid")
  kill -TERM "$pid" 2>/dev/null || true  # not INT: background jobs of a script ignore SIGINT
  wait "$pid" 2>/dev/null || true
  for s in "${subs[@]}"; do kill "$s" 2>/dev/null || true; wait "$s" 2>/dev/null || true; done
  python3 - "$variant" "$period" "$round" "$t0" "$t1" "$v0" "$v1" "$hz" "$tmp/r.json" "$split0" "$split" <<'PY' | tee -a "$out"
import json, sys
variant, period, rnd, t0, t1, v0, v1, hz, path, split0, split = sys.argv[1:]
kv = lambda t: dict(x.split("=") for x in t.split(";") if "=" in x)
a, b = kv(split0), kv(split)
r = json.load(open(path))["report"]
sent = max(r["sent"], 1)
cpu = (int(t1) - int(t0)) / int(hz)
rtt = r["rtt_us"]
print(f"{variant}\t{period}ms\tround {rnd}\tsent {sent}\tcpu_s_10k {cpu / sent * 1e4:.3f}\t"
      f"vcs_cycle {(int(v1) - int(v0)) / sent:.3f}\trtt p50 {rtt['p50']:.1f} p99 {rtt['p99']:.1f} "
      f"p99.9 {rtt['p999']:.1f}\tanswer {r['answer_rate']:.4f}\tvcs/cycle by thread "
      + " ".join(f"{k}={(int(b[k]) - int(a.get(k, 0))) / sent:.3f}" for k in sorted(b)))
PY
  sleep 1
}

: > "$out"
echo "# $(date -u +%FT%TZ) $(nproc) CPUs, $(uname -r), ${secs}s per run, ${rounds} rounds" | tee -a "$out"
for period in $periods; do
  for round in $(seq 1 "$rounds"); do
    for variant in floor nomodel floor full; do
      run_one "$variant" "$period" "$round"
    done
  done
done
