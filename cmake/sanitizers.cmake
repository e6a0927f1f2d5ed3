# The sanitizer builds of scripts/test.sh (docs/testing section of README.md).
#
# gonio_concurrent_tests: the test executables that exercise the parts running on several threads,
# built alone in the ThreadSanitizer tree (-DGONIO_TSAN=ON). They are goniod (engine, API threads,
# store) and gonio-sim (Modbus and detector servers) run as real processes by tests/integration,
# the Modbus link shared by axes (tests/drivers/modbus), gonio-sim's servers in-process
# (tests/simulators), the store's writer (daemon_test_store) and the detector over TCP. Every
# executable in those folders counts, so a new test file there is covered without an edit here.
set(GONIO_CONCURRENT_TEST_DIRS tests/integration tests/drivers/modbus tests/simulators)
set(GONIO_CONCURRENT_TEST_EXTRA daemon_test_store detector_tcp_test)

add_custom_target(gonio_concurrent_tests)
set(GONIO_CONCURRENT_TESTS "")
foreach(dir IN LISTS GONIO_CONCURRENT_TEST_DIRS)
  get_property(targets DIRECTORY ${PROJECT_SOURCE_DIR}/${dir} PROPERTY BUILDSYSTEM_TARGETS)
  foreach(target IN LISTS targets)
    get_target_property(type ${target} TYPE)
    if(type STREQUAL "EXECUTABLE")
      list(APPEND GONIO_CONCURRENT_TESTS ${target})
    endif()
  endforeach()
endforeach()
foreach(target IN LISTS GONIO_CONCURRENT_TEST_EXTRA)
  if(TARGET ${target})
    list(APPEND GONIO_CONCURRENT_TESTS ${target})
  endif()
endforeach()
if(GONIO_CONCURRENT_TESTS)
  add_dependencies(gonio_concurrent_tests ${GONIO_CONCURRENT_TESTS})
endif()
