# The sanitizer builds of scripts/test.sh (docs/testing section of README.md).
#
# gonio_concurrent_tests: what the ThreadSanitizer tree (-DGONIO_TSAN=ON) builds. goniod (engine,
# API and fitter threads, event stream, store) and gonio-sim (Modbus and detector servers), which
# the end-to-end tests labelled "concurrent" (tests/CMakeLists.txt) run as real processes, built in
# the ASan tree; and the tests of the parts that run several threads in one process: the Modbus
# link shared by axes and an estop from another thread (tests/drivers/modbus), gonio-sim's servers
# (tests/simulators), the store's writer (daemon_test_store) and the detector over TCP. Every
# executable in those two folders counts, so a new test file there is covered without an edit
# here. gonioctl is single-threaded and left out.
# Every folder CMake has processed, to skip the listed ones that a tree does not have (yet).
function(gonio_all_subdirs dir out)
  get_property(subdirs DIRECTORY ${dir} PROPERTY SUBDIRECTORIES)
  set(all ${subdirs})
  foreach(sub IN LISTS subdirs)
    gonio_all_subdirs(${sub} more)
    list(APPEND all ${more})
  endforeach()
  set(${out} ${all} PARENT_SCOPE)
endfunction()
gonio_all_subdirs(${PROJECT_SOURCE_DIR} GONIO_ALL_SUBDIRS)

# GCC's -Wmaybe-uninitialized is unreliable with sanitizer instrumentation (GCC's manual says so for
# -fsanitize=address): at -O1 it flags std::function inside libstdc++'s <regex>, which cpp-httplib
# and a few tests use. Off for the targets of those folders in the sanitizer trees only; the normal
# build keeps the warning.
if((GONIO_SANITIZE OR GONIO_TSAN) AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  foreach(dir daemon/goniod tests/support tests/daemon tests/simulators tests/integration tests/reliability)
    if(${PROJECT_SOURCE_DIR}/${dir} IN_LIST GONIO_ALL_SUBDIRS)
      get_property(targets DIRECTORY ${PROJECT_SOURCE_DIR}/${dir} PROPERTY BUILDSYSTEM_TARGETS)
      foreach(target IN LISTS targets)
        get_target_property(type ${target} TYPE)
        if(type MATCHES "EXECUTABLE|LIBRARY" AND NOT type STREQUAL "INTERFACE_LIBRARY")
          target_compile_options(${target} PRIVATE -Wno-maybe-uninitialized)
        endif()
      endforeach()
    endif()
  endforeach()
endif()

set(GONIO_CONCURRENT_TEST_DIRS tests/drivers/modbus tests/simulators)
set(GONIO_CONCURRENT_TEST_EXTRA daemon_test_store detector_tcp_test goniod gonio-sim)

add_custom_target(gonio_concurrent_tests)
set(GONIO_CONCURRENT_TESTS "")
foreach(dir IN LISTS GONIO_CONCURRENT_TEST_DIRS)
  if(NOT ${PROJECT_SOURCE_DIR}/${dir} IN_LIST GONIO_ALL_SUBDIRS)
    continue()
  endif()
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
