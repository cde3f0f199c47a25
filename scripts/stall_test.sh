#!/usr/bin/env bash
# Runs one test binary of the workspace while freezing it (SIGSTOP ... SIGCONT) for STALL_MS
# every EVERY_MS: a stand-in for a VM's steal time or a host busy elsewhere, which is what made
# clean-clone CI runs fail where a local run passed (docs/reliability.md, findings 6-7).
#
# Usage: scripts/stall_test.sh <test-name> [stall_ms=4] [every_ms=100] [-- test args]
#   e.g. scripts/stall_test.sh reliability_soak 5 50
#        scripts/stall_test.sh krc_judgement
# The test binary is built first (debug, as `cargo test` does). Exit status: the test's.
set -euo pipefail
cd "$(dirname "$0")/.."
name="$1"; shift
stall_ms="${1:-4}"; [ $# -gt 0 ] && shift
every_ms="${1:-100}"; [ $# -gt 0 ] && shift
[ "${1:-}" = "--" ] && shift
cargo test -q -p contactd-tests --test "$name" --no-run
bin=$(ls -t target/debug/deps/"$name"-* | grep -v '\.d$' | head -1)
"$bin" "$@" &
pid=$!
secs() { awk -v ms="$1" 'BEGIN { printf "%.3f", ms / 1000 }'; }
(
    while kill -0 "$pid" 2>/dev/null; do
        sleep "$(secs "$every_ms")"
        kill -STOP "$pid" 2>/dev/null || break
        sleep "$(secs "$stall_ms")"
        kill -CONT "$pid" 2>/dev/null || break
    done
) &
staller=$!
status=0
wait "$pid" || status=$?
kill "$staller" 2>/dev/null || true
exit "$status"
