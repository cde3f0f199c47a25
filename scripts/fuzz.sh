#!/usr/bin/env bash
# The fuzzing campaign of docs/reliability.md: every cargo-fuzz target in fuzz/, seeded with the
# committed corpora in fuzz/seeds/<target>/, for SECONDS each (default 600), two at a time.
#
#   scripts/fuzz.sh [SECONDS] [TARGET...]      e.g. scripts/fuzz.sh 60 msr_parse cmd_parse
#
# Needs cargo-fuzz (`cargo install cargo-fuzz`). Works on the stable toolchain: the targets are
# built with `--sanitizer none` (AddressSanitizer needs `-Zsanitizer`, i.e. nightly or
# RUSTC_BOOTSTRAP=1; with it: FUZZ_SANITIZER=address scripts/fuzz.sh). Debug assertions and
# overflow checks are on, so an arithmetic overflow is a crash. Growing corpora go to
# fuzz/corpus/<target>/ and crashes to fuzz/artifacts/<target>/ (both git-ignored); the
# per-target libFuzzer logs and a summary (executions, corpus size, crashes) to fuzz/artifacts/logs/.
# Exit status: non-zero if any target crashed.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-600}
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    mapfile -t targets < <(cargo fuzz list)
fi
sanitizer=${FUZZ_SANITIZER:-none}
jobs=${FUZZ_PARALLEL:-2}
rss_mb=${FUZZ_RSS_MB:-2048}
if [ "$sanitizer" != none ] && ! rustc --version | grep -q nightly; then
    export RUSTC_BOOTSTRAP=1
fi

echo "== building ${#targets[@]} targets (sanitizer: $sanitizer)"
cargo fuzz build --sanitizer "$sanitizer" --codegen-units 16

mkdir -p fuzz/artifacts/logs
run_one() {
    local t=$1
    mkdir -p "fuzz/corpus/$t" "fuzz/artifacts/$t"
    # -max_len 65536: MCAP and model seeds are tens of KiB; the rest are far smaller.
    nice -n 10 cargo fuzz run --sanitizer "$sanitizer" --codegen-units 16 "$t" \
        "fuzz/corpus/$t" "fuzz/seeds/$t" -- \
        -max_total_time="$secs" -max_len=65536 -rss_limit_mb="$rss_mb" -timeout=10 \
        -print_final_stats=1 >"fuzz/artifacts/logs/$t.log" 2>&1 && echo ok || echo CRASH
}

summary=fuzz/artifacts/logs/summary.txt
printf '%-22s %12s %8s %8s %s\n' target executions exec/s corpus result >"$summary"
running=0
for t in "${targets[@]}"; do
    (
        result=$(run_one "$t")
        execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "fuzz/artifacts/logs/$t.log" | grep -o '[0-9]*$' || echo "?")
        rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "fuzz/artifacts/logs/$t.log" | grep -o '[0-9]*$' || echo "?")
        corpus=$(find "fuzz/corpus/$t" -type f | wc -l)
        printf '%-22s %12s %8s %8s %s\n' "$t" "$execs" "$rate" "$corpus" "$result" >>"$summary"
        echo "== $t: $result, $execs executions, corpus $corpus (log fuzz/artifacts/logs/$t.log)"
    ) &
    running=$((running + 1))
    if [ "$running" -ge "$jobs" ]; then
        wait -n
        running=$((running - 1))
    fi
done
wait
echo
cat "$summary"
! grep -q CRASH "$summary"
