# Mirrors the tree. gonio_test builds one executable; gtest_discover_tests registers every case.

# The end-to-end tests that exercise goniod's threads (runs, commands, estop during a move and a
# commit, requests during a run, fits on completion, kill -9): label "concurrent", which the tsan
# stage of scripts/test.sh runs against ThreadSanitizer builds of goniod and gonio-sim.
set(GONIO_CONCURRENT_E2E_TESTS integration_test_goniod_sweep integration_test_goniod_control
  integration_test_estop_timing integration_test_api_requests integration_test_api_auth
  integration_test_fit_on_completion integration_test_goniod_crash integration_test_estop_paths integration_test_run_states)

function(gonio_test name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest_main gonio_warnings)
  if(name IN_LIST GONIO_CONCURRENT_E2E_TESTS)
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS concurrent)
  else()
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
  endif()
endfunction()

# A test that runs gonioctl (its source names GONIOCTL_BIN) waits for it to be built; the others
# do not, so the ThreadSanitizer tree builds no gonioctl.
function(gonio_test_gonioctl_dependency name src)
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${src})  # re-read when it changes
  file(READ ${src} text)
  if(text MATCHES "GONIOCTL_BIN")
    add_dependencies(${name} gonioctl)
  endif()
endfunction()

foreach(part support analysis protocol drivers/modbus drivers/detector simulators daemon integration fitting reliability fuzz_regressions deploy web)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()

# The "concurrent" end-to-end tests, to build them alone (scripts/test.sh's tsan stage).
add_custom_target(gonio_concurrent_e2e)
foreach(test IN LISTS GONIO_CONCURRENT_E2E_TESTS)
  if(TARGET ${test})
    add_dependencies(gonio_concurrent_e2e ${test})
  endif()
endforeach()
