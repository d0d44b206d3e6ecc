#!/usr/bin/env bash
# The whole test suite, from a fresh machine: creates sitl/.venv with the pinned Python peers
# (pymavlink, mavsdk, jsonschema), then runs every Rust test (unit, integration, doc) in release.
# The SITL flight tests (tests/sitl_*.rs) fly the real ArduCopter and PX4 from ../shared/sitl
# when it exists (or from SKYRELAY_SITL_DIR); without it they print "skipped" (CI=true: they fail).
set -euo pipefail
cd "$(dirname "$0")/.."
venv=sitl/.venv
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r sitl/requirements.txt
export SKYRELAY_PYTHON="$PWD/$venv/bin/python"
export MAVLINK20=1
if [ -z "${SKYRELAY_SITL_DIR:-}" ] && [ -d ../shared/sitl ]; then
  SKYRELAY_SITL_DIR="$(cd ../shared/sitl && pwd)"
  export SKYRELAY_SITL_DIR
fi
cargo test --release --locked "$@"
