#!/usr/bin/env bash
# The performance report of issue 7 (docs/performance.md): builds goniod, gonio-sim and the bench
# programs (Release) and prints the whole table from one run of bench/bench_perf, with the machine
# load before and after. Usage: scripts/perf.sh [bench_perf options, e.g. --scales 25,100 | --quick]
# Environment: GONIO_BUILD_DIR (default build-bench), GONIO_JOBS (build parallelism, default 2).
set -euo pipefail
cd "$(dirname "$0")/.."
build="${GONIO_BUILD_DIR:-build-bench}"
cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DGONIO_BENCH=ON >/dev/null
cmake --build "$build" --target bench_perf --parallel "${GONIO_JOBS:-2}" >/dev/null
# The analysis rows come from these two; when one does not build, its rows say n/a.
for target in bench_analysis bench_fit; do
  cmake --build "$build" --target "$target" --parallel "${GONIO_JOBS:-2}" >/dev/null 2>&1 ||
    echo "perf.sh: $target did not build; its rows will say n/a" >&2
done
echo "gonio performance report, $(date -u +%Y-%m-%dT%H:%M:%SZ), $(nproc) cores, commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
"$build/bench/bench_perf" --db-dir "$build" "$@"
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
