#!/usr/bin/env bash
# Builds the bench programs (Release, build-bench/) and runs them: bench_analysis prints the
# analysis report of issue 2 (error against run time) as tables. Usage: scripts/bench.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cmake -S . -B build-bench -G Ninja -DCMAKE_BUILD_TYPE=Release -DGONIO_BENCH=ON >/dev/null
cmake --build build-bench --target bench_analysis
build-bench/bench/bench_analysis
