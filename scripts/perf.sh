#!/usr/bin/env bash
# The performance report of issues 7, 12 and 14 (docs/performance.md): builds goniod, gonio-sim and
# the bench programs (Release) and prints the whole table from one run of bench/bench_perf, then
# the store-at-scale table of bench/bench_store_scale and the web page's row of bench/bench_web.py,
# with the machine load before and after.
# Usage: scripts/perf.sh [bench_perf options, e.g. --scales 25,100 | --quick]; --quick also gives
# bench_store_scale its --quick (1,000 runs, 500,000 samples instead of 10,000 and 5 million).
# Environment: GONIO_BUILD_DIR (default build-bench), GONIO_JOBS (build parallelism, default 2),
# GONIO_KEEP_BIG_DB=1 (keep the big database in the build folder and reuse it next time, ~2.5 GB).
set -euo pipefail
cd "$(dirname "$0")/.."
build="${GONIO_BUILD_DIR:-build-bench}"
cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DGONIO_BENCH=ON >/dev/null
cmake --build "$build" --target bench_perf bench_store_scale --parallel "${GONIO_JOBS:-2}" >/dev/null
# The analysis rows come from these two; when one does not build, its rows say n/a.
for target in bench_analysis bench_fit; do
  cmake --build "$build" --target "$target" --parallel "${GONIO_JOBS:-2}" >/dev/null 2>&1 ||
    echo "perf.sh: $target did not build; its rows will say n/a" >&2
done
echo "gonio performance report, $(date -u +%Y-%m-%dT%H:%M:%SZ), $(nproc) cores, commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
"$build/bench/bench_perf" --db-dir "$build" "$@"
echo "load between: $(cut -d' ' -f1-3 /proc/loadavg)"
scale_args=()
for arg in "$@"; do [[ "$arg" == --quick ]] && scale_args+=(--quick); done
[[ "${GONIO_KEEP_BIG_DB:-0}" == 1 ]] && scale_args+=(--keep "$build")
echo
"$build/bench/bench_store_scale" "${scale_args[@]}"
# The web page's row (bench/bench_web.py, docs/web.md): 8 pages in headless chromium during a sweep.
echo
if cmake --build "$build" --target goniod gonio-sim --parallel "${GONIO_JOBS:-2}" >/dev/null; then
  web_args=()
  for arg in "$@"; do [[ "$arg" == --quick ]] && web_args+=(--quick); done
  /usr/bin/python3 bench/bench_web.py --goniod "$build/daemon/goniod/goniod" \
    --gonio-sim "$build/simulators/gonio-sim" "${web_args[@]}" ||
    echo "perf.sh: bench_web.py failed (it needs chromium, chromium-driver, python3-selenium: scripts/setup.sh)" >&2
fi
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
