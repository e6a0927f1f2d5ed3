#!/usr/bin/env bash
# The whole test suite, in stages; CI (.ci/run) runs exactly `bash scripts/test.sh`.
#
#   setup   install the Debian packages (scripts/setup.sh)
#   build   normal build in build/ with warnings as errors, whole ctest
#   asan    AddressSanitizer + UndefinedBehaviorSanitizer build in build-asan/, whole ctest
#   tsan    ThreadSanitizer build in build-tsan/ of the concurrent tests only
#           (target gonio_concurrent_tests, cmake/sanitizers.cmake), those tests
#   fuzz    every libFuzzer target for a short while (scripts/fuzz.sh --smoke, build-fuzz/)
#
# Usage: scripts/test.sh                 the default stages (setup asan tsan fuzz) in order; stops at the first failure
#        scripts/test.sh --stage asan    one stage (repeat --stage for several)
#        scripts/test.sh --from tsan     that stage and the ones after it
#        scripts/test.sh --list          the stage names
# Environment: GONIO_JOBS (build and ctest jobs, default nproc; one more build job was not faster
# on two cores: asan stage 918 s against 849 s), GONIO_TEST_TIMEOUT (seconds per test, default
# 600). --sanitize is kept as the old spelling of --stage asan.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

all_stages=(setup build asan tsan fuzz)
# What a run without --stage/--from does (CI): the whole suite once, under ASan + UBSan; the
# concurrent parts under TSan; the fuzz smoke. The plain -O2 build (stage build, what the demo and
# the install use) is left to --stage build: a third compile of the tree would take CI past 20
# minutes on two cores (README.md, "Set-up on Debian 12").
default_stages=(setup asan tsan fuzz)
declare -A title=(
  [setup]="install packages (scripts/setup.sh)"
  [build]="normal build (-DGONIO_WERROR=ON) in build/ + whole ctest"
  [asan]="AddressSanitizer + UBSan build in build-asan/ + whole ctest"
  [tsan]="ThreadSanitizer build of the concurrent tests in build-tsan/ + those tests"
  [fuzz]="fuzz smoke: every libFuzzer target for a short run (build-fuzz/)"
)
jobs=${GONIO_JOBS:-$(nproc)}
timeout=${GONIO_TEST_TIMEOUT:-600}

usage() { awk 'NR > 1 && !/^#/ { exit } NR > 1 { sub(/^# ?/, ""); print }' "$0"; }  # the header comment
known() { [[ " ${all_stages[*]} " == *" $1 "* ]] || { echo "test.sh: no stage '$1' (stages: ${all_stages[*]})" >&2; exit 2; }; }

selected=()
while [ $# -gt 0 ]; do
  case "$1" in
    --stage) shift; known "${1:-}"; selected+=("$1") ;;
    --stage=*) known "${1#--stage=}"; selected+=("${1#--stage=}") ;;
    --from)
      shift; known "${1:-}"; on=0
      for s in "${all_stages[@]}"; do [ "$s" = "$1" ] && on=1; [ $on -eq 1 ] && selected+=("$s"); done ;;
    --sanitize) selected+=(asan) ;;
    --list) printf '%s\t%s\n' setup "${title[setup]}" build "${title[build]}" asan "${title[asan]}" \
              tsan "${title[tsan]}" fuzz "${title[fuzz]}"; exit 0 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "test.sh: unknown argument '$1'" >&2; usage >&2; exit 2 ;;
  esac
  shift
done
[ ${#selected[@]} -gt 0 ] || selected=("${default_stages[@]}")

# Sanitizer reports of every process a test starts (goniod, gonio-sim, gonioctl as children
# included) go to files under <build>/sanitizer-reports: a child's report must fail the stage even
# when the test only sees the child die, or never looks at its exit status. The suppression files
# (third-party code only) are in cmake/sanitizers/.
reset_reports() { rm -rf "$1/sanitizer-reports"; mkdir -p "$1/sanitizer-reports"; }
check_reports() {
  local dir=$1/sanitizer-reports files
  files=$(find "$dir" -type f -size +0 2>/dev/null | sort)
  [ -z "$files" ] && { echo "test.sh: no sanitizer report"; return 0; }
  echo "test.sh: sanitizer reports in $dir:" >&2
  for f in $files; do echo "----- $f" >&2; head -n 60 "$f" >&2; done
  return 1
}
run_ctest() { # build dir, extra ctest arguments...
  local build=$1; shift
  ctest --test-dir "$build" --output-on-failure --parallel "$jobs" --timeout "$timeout" "$@"
}
# The sanitizer trees build at -O1 with line tables only (-g1): the stacks keep file:line, and the
# build is markedly faster than -O2 -g on two shared cores.
sanitizer_flags=(-DCMAKE_C_FLAGS_RELWITHDEBINFO="-O1 -g1" -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g1")
configure() { # build dir, cmake arguments...
  local build=$1; shift
  cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DGONIO_WERROR=ON "$@"
}

stage_setup() { bash scripts/setup.sh; }

stage_build() {
  configure build
  cmake --build build --parallel "$jobs"
  run_ctest build
}

umockdev_tests='^(Usbtmc|Thorlabs)'  # the tests under umockdev-wrapper: detector_usbtmc_test (Usbtmc/..., UsbtmcDevice.*), detector_thorlabs_test (Thorlabs.*)
configure_asan() { configure build-asan -DGONIO_SANITIZE=ON -DGONIO_BENCH=OFF "${sanitizer_flags[@]}"; }

stage_asan() {
  local build=build-asan
  configure_asan
  # verify_asan_link_order=0: umockdev-wrapper preloads libumockdev-preload and the pty tests
  # preload gonio_pty_shim, so libasan cannot come first in those processes' library lists (the
  # build needs it too: gtest_discover_tests runs the USBTMC test under umockdev-wrapper).
  ASAN_OPTIONS=verify_asan_link_order=0 cmake --build $build --parallel "$jobs"
  reset_reports $build
  local reports=$root/$build/sanitizer-reports supp=$root/cmake/sanitizers
  export ASAN_OPTIONS="detect_leaks=1:halt_on_error=1:verify_asan_link_order=0:log_path=$reports/asan"
  export LSAN_OPTIONS="suppressions=$supp/lsan.supp:print_suppressions=0"
  export UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1:log_path=$reports/ubsan"
  local status=0
  run_ctest $build -E "$umockdev_tests" || status=$?
  # The USBTMC tests run under umockdev-wrapper, whose preload makes ASan's own log_path file
  # open crash the process at start (SIGSEGV, no report): their ASan reports go to stderr.
  ASAN_OPTIONS="$ASAN_OPTIONS:log_path=stderr" run_ctest $build -R "$umockdev_tests" || status=$?
  check_reports $build || status=1
  unset ASAN_OPTIONS LSAN_OPTIONS UBSAN_OPTIONS
  return $status
}

stage_tsan() {
  local build=build-tsan
  configure $build -DGONIO_TSAN=ON -DGONIO_BENCH=OFF "${sanitizer_flags[@]}"
  cmake --build $build --parallel "$jobs" --target gonio_concurrent_tests
  # The end-to-end tests labelled "concurrent" are the ASan tree's executables (built by the asan
  # stage; here too when it did not run): what they test is the goniod and gonio-sim they start,
  # here the ThreadSanitizer ones, so the tree is not compiled a third time.
  configure_asan
  ASAN_OPTIONS=verify_asan_link_order=0 cmake --build build-asan --parallel "$jobs" --target gonio_concurrent_e2e
  reset_reports $build
  local reports=$root/$build/sanitizer-reports
  export TSAN_OPTIONS="halt_on_error=0:second_deadlock_stack=1:history_size=4:suppressions=$root/cmake/sanitizers/tsan.supp:log_path=$reports/tsan"
  local status=0
  # Only the concurrent tests are built; the others are registered as <target>_NOT_BUILT.
  run_ctest $build -E '_NOT_BUILT$' || status=$?
  # The rig-time estimate is checked against the wall clock at time scale 1, which TSan's slowdown
  # stretches: it runs in the other stages. Other wall-clock bounds stretch 20 times.
  GONIO_TEST_GONIOD=$root/$build/daemon/goniod/goniod GONIO_TEST_GONIO_SIM=$root/$build/simulators/gonio-sim \
    GONIO_TEST_TIMING_SLOWDOWN=20 \
    ASAN_OPTIONS="detect_leaks=1:halt_on_error=1:verify_asan_link_order=0:log_path=$reports/asan" \
    LSAN_OPTIONS="suppressions=$root/cmake/sanitizers/lsan.supp:print_suppressions=0" \
    UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1:log_path=$reports/ubsan" \
    run_ctest build-asan -L concurrent -E '^RigTimeEstimate[.]' || status=$?
  check_reports $build || status=1
  unset TSAN_OPTIONS
  return $status
}

stage_fuzz() { FUZZ_BUILD_JOBS=$jobs bash scripts/fuzz.sh --smoke; }

declare -A took=()
summary() {
  local s
  echo
  echo "test.sh: stage times"
  for s in "${selected[@]}"; do
    [ -n "${took[$s]:-}" ] && printf '  %-6s %5d s  %s\n' "$s" "${took[$s]}" "${took[$s.result]}"
  done
  return 0
}

total_start=$(date +%s)
n=0
for s in "${selected[@]}"; do
  n=$((n + 1))
  echo
  echo "=================================================================================="
  echo "== test.sh stage $n/${#selected[@]}: $s - ${title[$s]}"
  echo "== $(date -u +%H:%M:%S) UTC, load average $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "=================================================================================="
  start=$(date +%s)
  # A subshell of its own, so that -e holds inside the stage (it would not under `||`).
  set +e
  ( set -euo pipefail; "stage_$s" )
  status=$?
  set -e
  took[$s]=$(( $(date +%s) - start ))
  if [ $status -ne 0 ]; then
    took[$s.result]="FAILED (exit $status)"
    summary
    echo
    echo "test.sh: stage '$s' FAILED (exit $status) after ${took[$s]} s: ${title[$s]}" >&2
    echo "test.sh: rerun just this stage with:  bash scripts/test.sh --stage $s" >&2
    echo "test.sh: and the stages after it with: bash scripts/test.sh --from $s" >&2
    exit 1
  fi
  took[$s.result]=passed
  echo "== test.sh: stage $s passed in ${took[$s]} s"
done
summary
echo "test.sh: all ${#selected[@]} stage(s) passed in $(( $(date +%s) - total_start )) s"
