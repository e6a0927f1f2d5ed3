#!/usr/bin/env bash
# The main job: installs what is needed, builds, then runs the paper's sweep on the simulated rig.
# gonio-sim plays ground glass (GGX alpha 0.394, n 1.51, lit from the air side as in Walter et al.
# 2007); goniod drives it through the real drivers; gonioctl submits the sweep, follows it, fits
# the models at normal incidence only, validates them at 30, 60 and 80 deg, and writes the plots
# and an export. Every process this script starts is stopped by its pid when it ends.
# Usage: scripts/demo.sh [OUTPUT_DIR]   (default: demo-out/)
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
out=$(realpath -m "${1:-demo-out}")
time_scale=${GONIO_DEMO_TIME_SCALE:-100}
build=${GONIO_BUILD_DIR:-build}

bash scripts/setup.sh
echo "== building (first time: a few minutes on 2 cores)"
cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DGONIO_BENCH=OFF > /dev/null
cmake --build "$build" --parallel "$(nproc)" --target gonio-sim goniod gonioctl

mkdir -p "$out"
work=$(mktemp -d)
pids=()
cleanup() {
  for pid in "${pids[@]}"; do kill -TERM "$pid" 2> /dev/null || true; done
  for pid in "${pids[@]}"; do wait "$pid" 2> /dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT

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
pids+=($!)
wait_ready "$work/gonio-sim.out" "${pids[-1]}" gonio-sim

(umask 077 && head -c 32 /dev/urandom | base64 > "$work/token")
rm -f "$out/demo.db" "$out/demo.db-wal" "$out/demo.db-shm"
echo "== starting goniod"
"$build"/daemon/goniod/goniod --rig "$work/resolved.toml" --db "$out/demo.db" --listen 127.0.0.1:0 \
  --token-file "$work/token" --time-scale "$time_scale" > "$work/goniod.out" 2> "$work/goniod.err" &
pids+=($!)
wait_ready "$work/goniod.out" "${pids[-1]}" goniod
listen=$(sed -n 's/.*"listen":"\([^"]*\)".*/\1/p' "$work/goniod.out" | head -n 1)
export GONIO_URL="http://$listen" GONIO_TOKEN_FILE="$work/token"
ctl="$(realpath "$build")/daemon/gonioctl/gonioctl"

echo "== the paper's sweep (plans/paper.toml): incidences 0, 30, 60, 80 deg, transmission"
"$ctl" run plans/paper.toml --dry-run
"$ctl" run plans/paper.toml --follow
run=$("$ctl" runs --json | grep -o '"id": *[0-9]*' | grep -o '[0-9]*$' | tail -n 1)

echo "== fit at normal incidence only (aperture-averaged), validated at 30, 60 and 80 deg"
"$ctl" fit "$run" --incidence 0 | tee "$out/fit.txt"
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
