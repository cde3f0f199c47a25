#!/usr/bin/env bash
# CI: prove the fuzz targets still compile against the current APIs (a plain stable build, no
# libFuzzer instrumentation needed; `scripts/fuzz.sh` does the instrumented build and runs them).
# The fuzz crate has its own workspace (the root Cargo.toml excludes it), so `cargo test
# --workspace` never builds it; this script is what keeps the targets from rotting.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --manifest-path fuzz/Cargo.toml --bins --examples
