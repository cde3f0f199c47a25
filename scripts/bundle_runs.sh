#!/usr/bin/env bash
# Converts the simulated recordings (CSV + parameter JSON) into the bundled MCAP runs in
# sim/runs/{shore30,shore6}/ with the real CLI (`contactd import`).
#
# Usage: scripts/bundle_runs.sh [SOURCE_DIR]     (default: ../shared/recordings beside the repo)
# Env:   CONTACTD=/path/to/contactd to use a prebuilt binary instead of building one.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
src="${1:-$repo/../shared/recordings}"
if [[ ! -d "$src/shore30" || ! -d "$src/shore6" ]]; then
    echo "bundle_runs.sh: $src has no shore30/ and shore6/ folders" >&2
    exit 1
fi

contactd="${CONTACTD:-}"
if [[ -z "$contactd" ]]; then
    cargo build --quiet -p contactd --manifest-path "$repo/Cargo.toml"
    contactd="${CARGO_TARGET_DIR:-$repo/target}/debug/contactd"
fi

count=0
for material in shore30 shore6; do
    out_dir="$repo/sim/runs/$material"
    mkdir -p "$out_dir"
    for csv in "$src/$material"/run_*.csv; do
        stem="$(basename "$csv" .csv)"
        "$contactd" import "$csv" \
            --meta "${csv%.csv}.json" \
            --material "$material" \
            --rate-hz 100 \
            --name "${material}_${stem}" \
            --source "mujoco-sim (shared/recordings)" \
            --extra "source_file=shared/recordings/$material/$stem.csv" \
            -o "$out_dir/$stem.mcap"
        count=$((count + 1))
    done
done
echo "bundle_runs.sh: wrote $count runs under $repo/sim/runs"
