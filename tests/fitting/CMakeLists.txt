# The fitting stage on stiff and extreme data from gonio-sim (issue 6): goniod sweeps, fits of the
# stored runs (tests/support/rig_harness.hpp).
gonio_test(fitting_test_fit_cases SOURCES test_fit_cases.cpp
  LIBS gonio_test_support gonio_planner gonio_store gonio_files SQLite::SQLite3 nlohmann_json::nlohmann_json)
add_dependencies(fitting_test_fit_cases goniod gonio-sim)
target_compile_definitions(fitting_test_fit_cases PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  GONIO_SIM_BIN="$<TARGET_FILE:gonio-sim>" GONIOD_BIN="$<TARGET_FILE:goniod>")
