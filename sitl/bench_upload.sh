#!/usr/bin/env bash
# Upload benchmark of issue 4: skyrelay vs MAVSDK's own uploader vs plain pymavlink on the real
# MAVSDK vehicle (100 and 500 items, medians in items/s and ratios), and skyrelay at 30 % loss
# each way against the mock autopilot (ArduPilot and PX4 personalities).
#   bash sitl/bench_upload.sh
# Knobs (env): RUNS=5 SIZES=100,500 LOSS=0.3 LOSS_RUNS=8 LOSS_ITEMS=100 SKIP_SPEED=1 SKIP_LOSS=1
#   LOSS_TOOLS=skyrelay,pymavlink LOSS_PERSONALITIES=ardupilot,px4
# Real ArduCopter SITL through sitl/lossy_relay.py: SITL_UDP=PORT (the UDP port the SITL sends
#   to, 14590 for `start-arducopter 4`) SITL_LOSSES=0.1,0.3 SITL_DUP=0 SITL_ONLY=1
#   SITL_LOSS_TOOLS=skyrelay[,mavsdk,pymavlink]
# Speed against the real ArduCopter SITL, UDP and TCP side by side (skyrelay with its window and
#   with --upload-window 1, MAVSDK's uploader, plain pymavlink; SIZES items, RUNS runs):
#   SITL_UDP=14590 SITL_TCP=5800 SITL_ONLY=1 bash sitl/bench_upload.sh
set -euo pipefail
cd "$(dirname "$0")/.."
venv=sitl/.venv
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r sitl/requirements.txt
cargo build --release --locked --bin skyrelay
export MAVLINK20=1
exec "$venv/bin/python" sitl/bench_upload.py
