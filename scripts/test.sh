#!/usr/bin/env bash
# The whole test suite, from a fresh machine: creates sitl/.venv with the pinned Python peers
# (pymavlink, mavsdk, jsonschema), then runs every Rust test (unit, integration, doc) in release.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=sitl/.venv
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r sitl/requirements.txt
export SKYRELAY_PYTHON="$PWD/$venv/bin/python"
export MAVLINK20=1
cargo test --release --locked "$@"
