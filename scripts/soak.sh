#!/usr/bin/env bash
# The fault soak of docs/reliability.md: the emulator at 1 kHz for 100 000 cycles (~100 s) with
# 10 % loss, 1 % duplicates, 1 % reordering, 2 % corruption, 1 % truncation, 2 ms jitter and
# 1 % foreign-source copies against the real daemon (model, publisher, recorder), checking
# that every counter equals the injected count. The short version (5 000 cycles) runs in the
# normal suite.
#
#   scripts/soak.sh [CYCLES] [SEED]        defaults: 100000 2026
#
# Release build: the daemon is meant to run optimised; `SOAK_PROFILE=dev` uses the test profile.
set -euo pipefail
cd "$(dirname "$0")/.."
export SOAK_CYCLES=${1:-100000}
export SOAK_SEED=${2:-2026}
profile=()
if [ "${SOAK_PROFILE:-release}" = release ]; then
    profile=(--release)
fi
echo "== fault soak: $SOAK_CYCLES cycles at 1 kHz, seed $SOAK_SEED"
cargo test "${profile[@]}" -p contactd-tests --test reliability_soak -- \
    --ignored --exact soak_100k_cycles_1khz_combined_faults --nocapture
