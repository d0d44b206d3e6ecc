#!/usr/bin/env bash
# The whole test suite, from a fresh machine: creates sitl/.venv with the pinned Python peers
# (pymavlink, mavsdk, jsonschema), then runs every Rust test (unit, integration, doc) in release.
# The SITL flight tests (tests/sitl_*.rs, tests/tracking_sitl.rs) fly the real ArduCopter and PX4
# from ../shared/sitl when it exists (or from SKYRELAY_SITL_DIR); without it they print
# "skipped" (CI=true: they fail).
#
# With arguments, they go to `cargo test --release --locked` as they are (one test binary, a
# filter...). Without, the suite is built once and its test binaries run in three groups at
# once, because most of the time is waiting, not computing: the SITL flights (real-time
# simulators), the mock flights and protocol tests (real-time mock autopilots), and the
# CPU-bound planner and export tests. Each binary's output goes to target/test-logs/NAME.log,
# printed whole when it fails; one line per binary says how it ended and how long it took.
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
if [ "$#" -gt 0 ]; then
  exec cargo test --release --locked "$@"
fi

started=$(date +%s)
logs=target/test-logs
rm -rf "$logs"
mkdir -p "$logs"
# Build everything once; list the test executables (name, path) from cargo's JSON messages.
cargo test --release --locked --no-run --message-format=json-render-diagnostics \
  >"$logs/build.json"
"$SKYRELAY_PYTHON" - "$logs/build.json" >"$logs/binaries" <<'EOF'
import json, sys
for line in open(sys.argv[1]):
    try:
        m = json.loads(line)
    except ValueError:
        continue
    exe = m.get("executable")
    if m.get("reason") == "compiler-artifact" and exe and m.get("profile", {}).get("test"):
        kind = m["target"]["kind"][0]
        name = m["target"]["name"] if kind == "test" else kind + "-" + m["target"]["name"]
        print(name, exe)
EOF
echo "test.sh: built in $(( $(date +%s) - started )) s; $(wc -l <"$logs/binaries") test binaries"

# Runs one test binary (bounded), logging to $logs/NAME.log; records its status. Extra
# arguments go to the test binary.
run_one() {
  local name=$1 exe=$2
  shift 2
  local t0 rc=0
  t0=$(date +%s)
  timeout 1200 "$exe" "$@" >"$logs/$name.log" 2>&1 || rc=$?
  local summary
  summary=$(grep -E '^test result:' "$logs/$name.log" | tail -1 || true)
  echo "$name: exit $rc in $(( $(date +%s) - t0 )) s: ${summary:-no result line}"
  echo "$rc" >"$logs/$name.rc"
}

# Runs the binaries of one group one after the other (extra arguments to each binary).
run_group() {
  local pattern=$1
  shift
  while read -r name exe; do
    if [[ "$name" =~ $pattern ]]; then
      run_one "$name" "$exe" "$@"
    fi
  done <"$logs/binaries"
}

sitl='^(sitl_.*|tracking_sitl)$'
wall='^(daemon_.*|score_mock|mock_peer|cli_ops|upload_mock)$'
# The SITL flights print their figures (tracking, flown score, upload times): kept with
# --nocapture and printed at the end. The mock flights wait on real time (40 s horizons): four
# at once.
run_group "$sitl" --nocapture &
sitl_pid=$!
run_group "$wall" --test-threads 4 &
wall_pid=$!
while read -r name exe; do
  if ! [[ "$name" =~ $sitl || "$name" =~ $wall ]]; then
    run_one "$name" "$exe"
  fi
done <"$logs/binaries"
t0=$(date +%s)
rc=0
cargo test --release --locked --doc >"$logs/doc.log" 2>&1 || rc=$?
echo "doc: exit $rc in $(( $(date +%s) - t0 )) s: $(grep -E '^test result:' "$logs/doc.log" | tail -1 || true)"
echo "$rc" >"$logs/doc.rc"
wait "$sitl_pid" "$wall_pid" || true

echo "===== figures printed by the SITL flights"
grep -h -E '^(SITL-[A-Z-]+|TRACKING|LIMITS) ' "$logs"/sitl_*.log "$logs"/tracking_sitl.log 2>/dev/null || true
failed=0
for f in "$logs"/*.rc; do
  name=$(basename "$f" .rc)
  if [ "$(cat "$f")" != 0 ]; then
    failed=$((failed + 1))
    echo "===== FAILED: $name (log $logs/$name.log)"
    cat "$logs/$name.log"
  fi
done
echo "test.sh: $(ls "$logs"/*.rc | wc -l) binaries, $failed failed, $(( $(date +%s) - started )) s in all"
[ "$failed" = 0 ]
