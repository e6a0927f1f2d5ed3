# Replays the fuzz seeds (fuzz/corpus) and every crash input found so far (this folder) through the
# fuzz targets' own entry points, in the normal build (no clang or libFuzzer needed).
gonio_test(fuzz_regressions_test SOURCES test_fuzz_regressions.cpp ${PROJECT_SOURCE_DIR}/fuzz/entry_points.cpp
  LIBS gonio_protocol gonio_drivers gonio_planner)
target_include_directories(fuzz_regressions_test PRIVATE ${PROJECT_SOURCE_DIR}/fuzz)
target_compile_definitions(fuzz_regressions_test PRIVATE
  GONIO_EXAMPLE_RIG="${PROJECT_SOURCE_DIR}/rigs/single-interface.toml"
  GONIO_FUZZ_CORPUS="${PROJECT_SOURCE_DIR}/fuzz/corpus"
  GONIO_FUZZ_REGRESSIONS="${CMAKE_CURRENT_SOURCE_DIR}")
