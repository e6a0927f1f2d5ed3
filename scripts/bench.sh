#!/usr/bin/env bash
# Builds the bench programs (Release, in build-bench/) and runs the analysis report of issue 2
# (error against run time), printed as tables; then issue 6's error against run time (sweep density
# on gonio-sim + goniod with the Fisher prediction, fit cost against error) and the scipy peer.
# Usage: scripts/bench.sh   (GONIO_JOBS=N to limit the build's parallelism; default: all cores)
set -euo pipefail
cd "$(dirname "$0")/.."
cmake -S . -B build-bench -G Ninja -DCMAKE_BUILD_TYPE=Release -DGONIO_BENCH=ON >/dev/null
cmake --build build-bench --target bench_analysis bench_error_vs_time bench_fit --parallel "${GONIO_JOBS:-$(nproc)}"
build-bench/bench/bench_analysis
build-bench/bench/bench_error_vs_time
build-bench/bench/bench_fit
