#!/usr/bin/env bash
# The floor benchmark (issue 20): contactd against the floor responder
# (crates/emulator/examples/floor_responder.rs) under the same fri-emulator, alternating, at
# 100 Hz and 1 kHz. Per round and period, five runs in this order:
#   floor            the floor responder, SCHED_OTHER (the issue's peer)
#   floor_rt         the floor responder under `chrt -f 80`: contactd's FRI thread runs
#                    SCHED_FIFO 80 by default, and a real-time thread costs more per wake-up
#                    than a normal one, so this is the like-for-like peer
#   nomodel          `contactd run`, shipped config, no model, nobody subscribed
#   floor_fanout_rt  floor_rt that also sends one 256-byte datagram per cycle to 8 UDP sinks:
#                    the least any daemon can do to hand each sample to 8 subscribers
#   full             `contactd run` with the bundled model, 8 subscribers (examples/subscriber.py,
#                    binary SAMPLEs, every sample) and recording to MCAP
# Per run it reports:
#   cpu_us_cycle  CPU per measurement the emulator sent, µs: the sum over the responder's
#                 threads of /proc/<pid>/task/*/schedstat (run time in ns), over the
#                 emulator's run only. cpu_s_10k is the same per 10 000 cycles in seconds, and
#                 ticks_s_10k the utime+stime of /proc/<pid>/stat (10 ms ticks: coarse at 100 Hz)
#   vcs_cycle     voluntary context switches per measurement over all threads, and per thread
#   rtt           the emulator's RTT percentiles (µs) and its answer rate
#   reply         the responder's own receive → reply-sent percentiles (µs): the floor prints
#                 its histogram when the emulator stops; contactd's comes from its status query
#                 (`latency_ns.reply`), as does `sub_p99_us`, wrench received → subscriber
#                 datagram sent (`publisher.latency_ns`)
# Usage: scripts/bench_floor.sh [SECONDS per run, default 20] [ROUNDS, default 2] [PERIODS, default "10 1"]
# Writes one JSON object per run to ${BENCH_OUT:-target/bench_floor.jsonl} and prints, at the
# end, the ratios of each round (contactd over the peer run just before it) as a Markdown table.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-20}
rounds=${2:-2}
periods=${3:-"10 1"}
target_dir=${CARGO_TARGET_DIR:-target}
out=${BENCH_OUT:-$target_dir/bench_floor.jsonl}
nice -n 10 cargo build --release -q -p contactd -p contactd-emulator --bin contactd --bin fri-emulator --example floor_responder
bin=$target_dir/release
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"; kill $(jobs -p) 2>/dev/null || true' EXIT
fri_port=49838
pub_port=49850
sink_base=49860
hz=$(getconf CLK_TCK)
rt_ok=1
chrt -f 80 true 2>/dev/null || rt_ok=0

# proc_sample PID: JSON {ticks, threads: {name: [run_ns, vcs]}}.
proc_sample() {
  python3 - "$1" <<'PY'
import glob, json, sys
pid = sys.argv[1]
stat = open(f"/proc/{pid}/stat").read()
fields = stat[stat.rindex(")") + 2:].split()
threads = {}
for d in glob.glob(f"/proc/{pid}/task/*"):
    try:
        name = open(d + "/comm").read().strip()
        run_ns = int(open(d + "/schedstat").read().split()[0])
        kv = dict(l.split(":", 1) for l in open(d + "/status").read().splitlines() if ":" in l)
    except OSError:
        continue
    t = threads.setdefault(name, [0, 0])
    t[0] += run_ns
    t[1] += int(kv["voluntary_ctxt_switches"])
print(json.dumps({"ticks": int(fields[11]) + int(fields[12]), "threads": threads}))
PY
}

start_sinks() { # 8 UDP sinks for floor_fanout_rt
  for i in 0 1 2 3 4 5 6 7; do
    python3 -c "import socket,sys
s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM); s.bind(('127.0.0.1',$((sink_base + i))))
while True: s.recv(2048)" & subs+=($!)
  done
}

run_one() { # variant period round
  local variant=$1 period=$2 round=$3 pid subs=() fanout="" chrt_cmd=()
  [ "$rt_ok" = 1 ] && chrt_cmd=(chrt -f 80)
  case $variant in
    floor_rt|floor_fanout_rt) [ "$rt_ok" = 1 ] || { echo "skip $variant: chrt -f 80 refused"; return; } ;;
  esac
  case $variant in
    floor) "$bin/examples/floor_responder" "127.0.0.1:$fri_port" --idle-exit-ms 1500 >"$tmp/floor.json" 2>/dev/null & pid=$! ;;
    floor_rt) "${chrt_cmd[@]}" "$bin/examples/floor_responder" "127.0.0.1:$fri_port" --idle-exit-ms 1500 >"$tmp/floor.json" 2>/dev/null & pid=$! ;;
    floor_fanout_rt)
      start_sinks
      fanout=$(seq -s, -f "127.0.0.1:%g" $sink_base $((sink_base + 7)))
      "${chrt_cmd[@]}" "$bin/examples/floor_responder" "127.0.0.1:$fri_port" --idle-exit-ms 1500 --fanout "$fanout" >"$tmp/floor.json" 2>/dev/null & pid=$! ;;
    nomodel) "$bin/contactd" run --fri-listen "127.0.0.1:$fri_port" --publish-listen "127.0.0.1:$pub_port" >/dev/null 2>&1 & pid=$! ;;
    full) "$bin/contactd" run --fri-listen "127.0.0.1:$fri_port" --publish-listen "127.0.0.1:$pub_port" \
            --model config/models/shore30.json --record "$tmp/session.mcap" >/dev/null 2>&1 & pid=$! ;;
  esac
  sleep 1
  if [ "$variant" = full ]; then
    for _ in 1 2 3 4 5 6 7 8; do
      python3 examples/subscriber.py --daemon "127.0.0.1:$pub_port" --duration $((secs + 4)) >/dev/null 2>&1 & subs+=($!)
    done
    sleep 1
  fi
  proc_sample "$pid" >"$tmp/a.json"
  "$bin/fri-emulator" --sim shore30 --period-ms "$period" --duration "$secs" \
    --target "127.0.0.1:$fri_port" --quiet --json "$tmp/r.json" >/dev/null
  proc_sample "$pid" >"$tmp/b.json"
  case $variant in
    floor*) wait "$pid" 2>/dev/null || true ;;  # exits after 1.5 s of silence, printing its figures
    *)
      "$bin/contactd" watch --status --daemon "127.0.0.1:$pub_port" >"$tmp/status.json" 2>/dev/null || echo '{}' >"$tmp/status.json"
      kill -TERM "$pid" 2>/dev/null || true  # not INT: background jobs of a script ignore SIGINT
      wait "$pid" 2>/dev/null || true ;;
  esac
  for s in "${subs[@]}"; do kill "$s" 2>/dev/null || true; wait "$s" 2>/dev/null || true; done
  python3 - "$variant" "$period" "$round" "$hz" "$tmp" <<'PY' | tee -a "$out"
import json, sys
variant, period, rnd, hz, tmp = sys.argv[1:]
a, b = (json.load(open(f"{tmp}/{x}.json")) for x in "ab")
r = json.load(open(f"{tmp}/r.json"))["report"]
sent = max(r["sent"], 1)
ta, tb = a["threads"], b["threads"]
run_ns = sum(tb[k][0] - ta.get(k, [0, 0])[0] for k in tb)
vcs = sum(tb[k][1] - ta.get(k, [0, 0])[1] for k in tb)
if variant.startswith("floor"):
    rep = json.load(open(f"{tmp}/floor.json"))["reply_ns"]
    sub_p99 = None
else:
    st = json.load(open(f"{tmp}/status.json"))
    rep = st.get("latency_ns", {}).get("reply", {})
    pub = st.get("publisher") or {}
    sub_p99 = pub.get("latency_ns", {}).get("p99") if pub.get("sent_datagrams") else None
us = lambda v: None if v is None else round(v / 1e3, 1)
rtt = r["rtt_us"]
row = {
    "variant": variant, "period_ms": int(period), "round": int(rnd), "sent": sent,
    "cpu_us_cycle": round(run_ns / sent / 1e3, 2),
    "cpu_s_10k": round(run_ns / sent * 1e4 / 1e9, 4),
    "ticks_s_10k": round((b["ticks"] - a["ticks"]) / int(hz) / sent * 1e4, 3),
    "vcs_cycle": round(vcs / sent, 3),
    "vcs_by_thread": {k: round((tb[k][1] - ta.get(k, [0, 0])[1]) / sent, 3) for k in sorted(tb)},
    "cpu_us_by_thread": {k: round((tb[k][0] - ta.get(k, [0, 0])[0]) / sent / 1e3, 2) for k in sorted(tb)},
    "rtt_us": {k: round(rtt[k], 1) for k in ("p50", "p99", "p999")},
    "answer_rate": r["answer_rate"],
    "reply_us": {k: us(rep.get(k)) for k in ("p50", "p99", "p999")},
    "sub_p99_us": us(sub_p99),
}
print(json.dumps(row))
PY
  sleep 1
}

: > "$out"
echo "# $(date -u +%FT%TZ) $(nproc) CPUs, $(uname -r), ${secs}s per run, ${rounds} rounds, load $(cut -d' ' -f1-3 /proc/loadavg)" >&2
for period in $periods; do
  for round in $(seq 1 "$rounds"); do
    for variant in floor floor_rt nomodel floor_fanout_rt full; do
      run_one "$variant" "$period" "$round"
    done
  done
done
echo "# done $(date -u +%FT%TZ), load $(cut -d' ' -f1-3 /proc/loadavg)" >&2
python3 scripts/bench_floor_table.py "$out"
