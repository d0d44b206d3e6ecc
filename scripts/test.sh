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
# The SITL sits beside the checkout (../shared/sitl); a clone made elsewhere on the same
# machine (e.g. CI's clean clone in a temporary folder) finds it at /work/shared/sitl.
if [ -z "${SKYRELAY_SITL_DIR:-}" ]; then
  for d in ../shared/sitl /work/shared/sitl; do
    if [ -d "$d" ]; then
      SKYRELAY_SITL_DIR="$(cd "$d" && pwd)"
      export SKYRELAY_SITL_DIR
      break
    fi
  done
fi
cargo test --release --locked "$@"
