#!/usr/bin/env bash
# The test command README.md gives. It installs what the tests need (a Python venv with the
# PyPI `mcap` reader, used to check our MCAP files outside Rust) and runs the whole suite.
set -euo pipefail
cd "$(dirname "$0")/.."

venv=.venv
if ! "$venv/bin/python" -c 'import mcap, mcap_ros2, jsonschema, sklearn, rosbags, zenoh' 2>/dev/null; then
    echo "== creating $venv for the Python MCAP check"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check -r tests/python/requirements.txt
fi
export CONTACTD_PYTHON="$PWD/$venv/bin/python"

echo "== cargo test --workspace"
cargo test --workspace
