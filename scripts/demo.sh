#!/usr/bin/env bash
# The main job: installs what is needed, builds, then runs the paper's sweep on the simulated rig.
# gonio-sim plays ground glass (GGX alpha 0.394, n 1.51, lit from the air side as in Walter et al.
# 2007); goniod drives it through the real drivers; gonioctl submits the sweep, follows it, fits
# the models at normal incidence only, validates them at 30, 60 and 80 deg, and writes the plots
# and an export. Every process this script starts is stopped by its pid when it ends.
# Usage: scripts/demo.sh [OUTPUT_DIR]   (default: demo-out/)
# Environment:
#   GONIO_BUILD_DIR         build folder (default build/)
#   GONIO_DEMO_NO_BUILD=1   skip the set-up and the build: use the binaries already in GONIO_BUILD_DIR
#   GONIO_DEMO_PLAN         the plan to run (default plans/paper.toml), e.g. plans/quick-normal.toml
#   GONIO_DEMO_TIME_SCALE   rig seconds per wall second (default 100)
# Every process it starts is listed as "demo: started NAME pid N" and in OUTPUT_DIR/pids; all
# are stopped by pid when the script ends, also on Ctrl-C (SIGINT) or SIGTERM.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
out=$(realpath -m "${1:-demo-out}")
time_scale=${GONIO_DEMO_TIME_SCALE:-100}
build=${GONIO_BUILD_DIR:-build}
plan=${GONIO_DEMO_PLAN:-plans/paper.toml}

if [ "${GONIO_DEMO_NO_BUILD:-0}" = 1 ]; then
  for binary in simulators/gonio-sim daemon/goniod/goniod daemon/gonioctl/gonioctl; do
    if [ ! -x "$build/$binary" ]; then
      echo "demo: $build/$binary is missing: build it, or run without GONIO_DEMO_NO_BUILD" >&2
      exit 1
    fi
  done
else
  bash scripts/setup.sh
  echo "== building (first time: a few minutes on 2 cores)"
  cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DGONIO_BENCH=OFF > /dev/null
  cmake --build "$build" --parallel "$(nproc)" --target gonio-sim goniod gonioctl
fi
if [ ! -f "$plan" ]; then
  echo "demo: no plan file $plan (GONIO_DEMO_PLAN)" >&2
  exit 1
fi

mkdir -p "$out"
work=$(mktemp -d)
pids=()
: > "$out/pids"
# Starts "$@" in the background, records its pid (stdout/stderr redirections are the caller's).
started() {
  pids+=("$1")
  echo "$1 $2" >> "$out/pids"
  echo "demo: started $2 pid $1"
}
cleanup() {
  trap - EXIT INT TERM
  for pid in "${pids[@]}"; do kill -TERM "$pid" 2> /dev/null || true; done
  for pid in "${pids[@]}"; do wait "$pid" 2> /dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT
# A signal stops everything started (the background processes ignore SIGINT, as a
# non-interactive shell's background jobs do), then exits 128 + the signal.
trap 'echo "demo: interrupted, stopping what it started" >&2; cleanup; exit 130' INT
trap 'cleanup; exit 143' TERM
# Runs a long foreground step in the background and waits for it, so a signal is handled at once
# (bash runs traps only between commands, but `wait` returns early on a trapped signal).
step() {
  "$@" &
  local pid=$!
  started "$pid" "$(basename "$1")"
  wait "$pid"
}

# Waits until the process writes its JSON ready line (or dies, or 60 s pass).
wait_ready() {
  local file=$1 pid=$2 name=$3
  for _ in $(seq 600); do
    if grep -q '"ready":true' "$file" 2> /dev/null; then return 0; fi
    if ! kill -0 "$pid" 2> /dev/null; then
      echo "demo: $name exited before it was ready; its messages:" >&2
      cat "$work/$name.err" >&2 || true
      exit 1
    fi
    sleep 0.1
  done
  echo "demo: $name was not ready after 60 s" >&2
  exit 1
}

# The example rig with every port left to the simulator to pick (nothing collides).
sed -e 's/127\.0\.0\.1:150[0-9][0-9]/127.0.0.1:0/' rigs/single-interface.toml > "$work/rig.toml"

echo "== starting gonio-sim: ground glass, GGX alpha 0.394, n 1.51, lit from air, time x$time_scale"
"$build"/simulators/gonio-sim --rig "$work/rig.toml" --sample-model ggx --alpha 0.394 --eta 1.51 \
  --lit-from air --time-scale "$time_scale" --seed 2007 --write-rig "$work/resolved.toml" \
  --command-log "$out/commands.csv" > "$work/gonio-sim.out" 2> "$work/gonio-sim.err" &
started $! gonio-sim
wait_ready "$work/gonio-sim.out" "${pids[-1]}" gonio-sim

(umask 077 && head -c 32 /dev/urandom | base64 > "$work/token")
rm -f "$out/demo.db" "$out/demo.db-wal" "$out/demo.db-shm"
echo "== starting goniod"
"$build"/daemon/goniod/goniod --rig "$work/resolved.toml" --db "$out/demo.db" --listen 127.0.0.1:0 \
  --token-file "$work/token" --time-scale "$time_scale" > "$work/goniod.out" 2> "$work/goniod.err" &
started $! goniod
wait_ready "$work/goniod.out" "${pids[-1]}" goniod
listen=$(sed -n 's/.*"listen":"\([^"]*\)".*/\1/p' "$work/goniod.out" | head -n 1)
export GONIO_URL="http://$listen" GONIO_TOKEN_FILE="$work/token"
ctl="$(realpath "$build")/daemon/gonioctl/gonioctl"

if [ "$plan" = plans/paper.toml ]; then
  echo "== the paper's sweep (plans/paper.toml): incidences 0, 30, 60, 80 deg, transmission"
else
  echo "== the sweep of $plan"
fi
"$ctl" run "$plan" --dry-run
step "$ctl" run "$plan" --follow
run=$("$ctl" runs --json | grep -o '"id": *[0-9]*' | grep -o '[0-9]*$' | tail -n 1)

echo "== fit at normal incidence only (aperture-averaged), validated at the plan's other incidences"
step "$ctl" fit "$run" --incidence 0 > "$out/fit.txt"
cat "$out/fit.txt"
best=$("$ctl" fit "$run" --incidence 0 --models ggx --json | grep -o '"alpha": *[0-9.eE+-]*' |
  head -n 1 | sed 's/.*: *//')

echo "== files"
"$ctl" export "$run" --format csv --out "$out/paper-sweep.csv"
"$ctl" export "$run" --format zemax --out "$out/paper-sweep.bsdf"
"$ctl" export "$run" --format pabopto --out "$out/pabopto"
fit_arg=()
[ -n "$best" ] && fit_arg=(--fit "ggx:$best:1.51")
"$ctl" plot "$run" "${fit_arg[@]}" --out "$out/paper-sweep.svg"
"$ctl" plot "$run" "${fit_arg[@]}" --out "$out/paper-sweep.png"
"$ctl" plot "$run" "${fit_arg[@]}" --residuals --out "$out/paper-residuals.svg"
cp "$work/goniod.err" "$out/goniod.log"
echo "== done: files in $out: fit.txt, paper-sweep.csv, paper-sweep.bsdf, pabopto/, paper-sweep.svg/.png,"
echo "   paper-residuals.svg, demo.db (every sample), commands.csv (every commanded target), goniod.log"
