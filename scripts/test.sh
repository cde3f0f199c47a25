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

# tests/tests/foxglove_live.rs checks the Foxglove server with an independent client, the npm
# package @foxglove/ws-protocol (pinned in tests/node/package-lock.json); node 20 runs it.
if [ ! -d tests/node/node_modules/@foxglove/ws-protocol ] || [ ! -d tests/node/node_modules/ws ]; then
    echo "== npm ci in tests/node for the Foxglove client test"
    (cd tests/node && npm ci --no-audit --no-fund --silent)
fi

echo "== cargo test --workspace"
cargo test --workspace
