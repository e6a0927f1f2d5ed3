# Mirrors the tree. gonio_test builds one executable; gtest_discover_tests registers every case.
function(gonio_test name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest_main gonio_warnings)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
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

foreach(part support analysis protocol drivers/modbus drivers/detector simulators daemon integration fitting reliability fuzz_regressions deploy)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
