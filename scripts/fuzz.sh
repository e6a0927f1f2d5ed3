#!/usr/bin/env bash
# Builds the libFuzzer targets (fuzz/) with clang and runs each one for a while (docs/fuzzing.md).
#   scripts/fuzz.sh --smoke          every target 20 s (what scripts/test.sh runs in CI)
#   scripts/fuzz.sh                  the same
#   scripts/fuzz.sh --long           every target 10 min
#   scripts/fuzz.sh --seconds 5 rig_parser plan_parser
# Two targets run at a time (FUZZ_JOBS, default 2). Exit status 1 if any target found a crash;
# the input is saved under build-fuzz/fuzz-artifacts/<target>/ and belongs, once fixed, in
# tests/fuzz_regressions/<target>/. Seeds: fuzz/corpus/<target>/ and tests/fuzz_regressions/<target>/.
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
build=${GONIO_FUZZ_BUILD:-$root/build-fuzz}
seconds=20
jobs=${FUZZ_JOBS:-2}
all_targets=(protocol_decoder rig_parser plan_parser detector_reply modbus_status)
targets=()
while [ $# -gt 0 ]; do
  case "$1" in
    --smoke) seconds=20 ;;
    --long) seconds=600 ;;
    --seconds) shift; seconds=${1:?--seconds needs a number} ;;
    -h|--help) sed -n 2,11p "$0"; exit 0 ;;
    -*) echo "fuzz.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
    *) targets+=("$1") ;;
  esac
  shift
done
[ ${#targets[@]} -gt 0 ] || targets=("${all_targets[@]}")
for t in "${targets[@]}"; do
  [ -d "$root/fuzz/corpus/$t" ] || { echo "fuzz.sh: no target '$t' (known: ${all_targets[*]})" >&2; exit 2; }
done

start=$(date +%s)
# Coverage and sanitizers in every library; -fsanitize=fuzzer only on the targets (fuzz/CMakeLists.txt).
flags="-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
CC=clang CXX=clang++ cmake -S "$root" -B "$build" -G Ninja -DGONIO_FUZZ=ON -DGONIO_BENCH=OFF \
  -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_C_FLAGS="$flags" -DCMAKE_CXX_FLAGS="$flags" >/dev/null
ninja -C "$build" -j "${FUZZ_BUILD_JOBS:-2}" "${targets[@]/#/fuzz_}"
echo "fuzz.sh: built in $(( $(date +%s) - start )) s; running ${#targets[@]} target(s) for $seconds s each"

run_one() {
  local t=$1 work="$build/fuzz-corpus/$1" artifacts="$build/fuzz-artifacts/$1/"
  local seeds=("$root/fuzz/corpus/$1")
  [ -d "$root/tests/fuzz_regressions/$1" ] && seeds+=("$root/tests/fuzz_regressions/$1")
  mkdir -p "$work" "$artifacts"
  # New inputs go to the work folder; the committed seeds stay as they are.
  ASAN_OPTIONS=detect_leaks=1:abort_on_error=0 UBSAN_OPTIONS=print_stacktrace=1 \
    "$build/fuzz/fuzz_$t" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 \
      -max_len=8192 -print_final_stats=1 -artifact_prefix="$artifacts" \
      "$work" "${seeds[@]}" >"$build/fuzz-$t.log" 2>&1
}

declare -A pids=()
failed=()
for t in "${targets[@]}"; do
  while [ "$(jobs -rp | wc -l)" -ge "$jobs" ]; do wait -n || true; done
  echo "fuzz.sh: $t: started ($seconds s)"
  run_one "$t" & pids[$t]=$!
done
for t in "${targets[@]}"; do
  if wait "${pids[$t]}"; then
    runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$build/fuzz-$t.log" | grep -o '[0-9]*$' || echo "?")
    echo "fuzz.sh: $t: no crash in $seconds s ($runs inputs)"
  else
    failed+=("$t")
    echo "fuzz.sh: $t: CRASH (log $build/fuzz-$t.log); inputs:" >&2
    ls "$build/fuzz-artifacts/$t/" >&2 || true
    tail -n 40 "$build/fuzz-$t.log" >&2
  fi
done
echo "fuzz.sh: total $(( $(date +%s) - start )) s"
if [ ${#failed[@]} -gt 0 ]; then
  echo "fuzz.sh: crashes in: ${failed[*]}. Reproduce: $build/fuzz/fuzz_<target> <input>; once fixed," >&2
  echo "fuzz.sh: copy the input to tests/fuzz_regressions/<target>/ (docs/fuzzing.md, 'When it finds a crash')." >&2
  exit 1
fi
