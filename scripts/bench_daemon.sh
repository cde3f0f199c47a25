#!/usr/bin/env bash
# Daemon benchmark (issue 7): `contactd run` driven by the FRI emulator at 1 kHz for N cycles
# (default 100000) while classifying, publishing to 8 subscribers and recording.
# Usage: [BENCH_RT=1] scripts/bench_daemon.sh [CYCLES] [SUBSCRIBERS]   (BENCH_RT=1: SCHED_FIFO, pinning, mlockall)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p contactd --bin contactd
cargo build --release -p contactd-daemon --example bench_daemon
target_dir="${CARGO_TARGET_DIR:-target}"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'), $(uname -r)"
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
"$target_dir/release/examples/bench_daemon" "${1:-100000}" "${2:-8}"
