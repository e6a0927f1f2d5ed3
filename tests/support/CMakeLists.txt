# Test-only support libraries. gonio_pty_shim: LD_PRELOAD library that lets libserialport open
# ptys (pty_shim.c); tests set it through the CTest ENVIRONMENT property, never production code.
add_library(gonio_pty_shim SHARED pty_shim.c)
set_target_properties(gonio_pty_shim PROPERTIES C_STANDARD 11 C_EXTENSIONS OFF)
target_link_libraries(gonio_pty_shim PRIVATE ${CMAKE_DL_LIBS} gonio_warnings)

# Process helpers shared by the tests that run the project's programs.
add_library(gonio_test_support STATIC run_command.cpp)
target_include_directories(gonio_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(gonio_test_support PRIVATE gonio_warnings)

# Readers of the export files (file_readers.hpp): the tests read every file goniod's writers make
# back and compare it with the samples it came from. Test-only; the product keeps the writers.
add_library(gonio_test_file_readers STATIC file_readers.cpp)
target_include_directories(gonio_test_file_readers PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(gonio_test_file_readers PUBLIC gonio_files PRIVATE gonio_warnings)

# gonio_test_usbtmc: a simulated USBTMC detector for tests run under umockdev-wrapper
# (usbtmc_device.hpp). Only when umockdev's development files are installed.
if(TARGET PkgConfig::UMOCKDEV)
  add_library(gonio_test_usbtmc STATIC usbtmc_device.cpp)
  target_include_directories(gonio_test_usbtmc PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
  target_link_libraries(gonio_test_usbtmc PUBLIC gonio_sim PkgConfig::UMOCKDEV
    PRIVATE gonio_warnings)
endif()

# The end-to-end harness (additive): child processes (child_process.hpp) and SimulatedRig,
# gonio-sim + goniod in a temporary folder (rig_harness.hpp). The programs' paths are compiled into
# rig_harness.cpp; a test that uses SimulatedRig must add_dependencies(<test> goniod gonio-sim).
# estop_probe: live streams on raw sockets and an emergency stop timed against gonio-sim's log.
target_sources(gonio_test_support PRIVATE child_process.cpp rig_harness.cpp estop_probe.cpp)
set_source_files_properties(rig_harness.cpp estop_probe.cpp PROPERTIES COMPILE_DEFINITIONS
  "GONIO_SIM_BIN=\"$<TARGET_FILE:gonio-sim>\";GONIOD_BIN=\"$<TARGET_FILE:goniod>\";GONIO_SOURCE_DIR=\"${PROJECT_SOURCE_DIR}\"")
target_link_libraries(gonio_test_support PUBLIC nlohmann_json::nlohmann_json gonio_protocol PRIVATE PkgConfig::HTTPLIB)
