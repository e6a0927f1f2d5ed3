# The reliability suite (issue 7): fault scenarios, power loss, kill -9 and a full disk, end to end
# with goniod and gonio-sim as real processes (tests/support/rig_harness.hpp). Label: reliability.
add_library(gonio_reliability_checks STATIC reliability.cpp)
target_include_directories(gonio_reliability_checks PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(gonio_reliability_checks PUBLIC gonio_test_support gonio_protocol gonio_planner gonio_store gonio_files
  PRIVATE SQLite::SQLite3 gonio_warnings)

foreach(group fault_scenarios power_and_crash)
  gonio_test(reliability_${group} SOURCES test_${group}.cpp LIBS gonio_reliability_checks SQLite::SQLite3)
  add_dependencies(reliability_${group} goniod gonio-sim)
  target_compile_definitions(reliability_${group} PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endforeach()
