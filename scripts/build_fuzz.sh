#!/usr/bin/env bash
# CI: prove the fuzz targets still compile against the current APIs (a plain stable type check:
# no code generation, no libFuzzer instrumentation; `scripts/fuzz.sh` does the instrumented
# build and runs them). A check catches every API change that would break a target, at a third
# of a full build's time (CI's budget, see README).
# The fuzz crate has its own workspace (the root Cargo.toml excludes it), so `cargo test
# --workspace` never builds it; this script is what keeps the targets from rotting.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo check --manifest-path fuzz/Cargo.toml --bins --examples
