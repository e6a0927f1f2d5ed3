# Detector driver tests: pure parsing, then the driver against the simulated detector over TCP,
# a pty (libserialport with the test-only pty shim preloaded) and USBTMC (under umockdev).
gonio_test(detector_parse_test SOURCES test_parse.cpp LIBS gonio_drivers)
gonio_test(detector_tcp_test SOURCES test_tcp.cpp LIBS gonio_drivers gonio_sim)

# libserialport needs the shim on ptys: preload it into the test process (never into goniod).
add_executable(detector_serial_test test_serial.cpp)
target_link_libraries(detector_serial_test PRIVATE gonio_drivers gonio_sim GTest::gtest_main
  gonio_warnings)
add_dependencies(detector_serial_test gonio_pty_shim)
gtest_discover_tests(detector_serial_test DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "LD_PRELOAD=$<TARGET_FILE:gonio_pty_shim>")

# USBTMC through libusb against a umockdev-emulated device: the test process is both the libusb
# client and (on umockdev's handler thread) the device; it must run under umockdev-wrapper, for
# discovery too, so the wrapper is the test's emulator.
find_program(UMOCKDEV_WRAPPER umockdev-wrapper)
if(TARGET gonio_test_usbtmc AND UMOCKDEV_WRAPPER)
  add_executable(detector_usbtmc_test test_usbtmc.cpp)
  target_link_libraries(detector_usbtmc_test PRIVATE gonio_drivers gonio_sim gonio_test_usbtmc
    GTest::gtest_main gonio_warnings)
  set_target_properties(detector_usbtmc_test PROPERTIES CROSSCOMPILING_EMULATOR ${UMOCKDEV_WRAPPER})
  gtest_discover_tests(detector_usbtmc_test DISCOVERY_TIMEOUT 60)
endif()

gonio_test(detector_sim_test SOURCES test_sim_detector.cpp LIBS gonio_sim gonio_drivers)

# The meter models against their twins, wired from a rig file as goniod and gonio-sim wire them
# (meter_fixture.hpp: goniod_core's make_detector, gonio-sim's twin_config).
gonio_test(detector_meter_parse_test SOURCES test_meter_parse.cpp LIBS gonio_drivers goniod_core)
target_compile_definitions(detector_meter_parse_test PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# Keithley 6485/6487 on RS-232 (a pty: the shim is preloaded) and on a serial device server (TCP).
add_executable(detector_keithley_test test_keithley.cpp)
target_link_libraries(detector_keithley_test PRIVATE goniod_core gonio_drivers gonio_sim GTest::gtest_main
  gonio_warnings)
target_compile_definitions(detector_keithley_test PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(detector_keithley_test gonio_pty_shim)
gtest_discover_tests(detector_keithley_test DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "LD_PRELOAD=$<TARGET_FILE:gonio_pty_shim>")

# Thorlabs PM100 on USBTMC: libusb against the twin as a umockdev device at Thorlabs' VID:PID.
if(TARGET gonio_test_usbtmc AND UMOCKDEV_WRAPPER)
  add_executable(detector_thorlabs_test test_thorlabs.cpp)
  target_link_libraries(detector_thorlabs_test PRIVATE goniod_core gonio_drivers gonio_sim gonio_test_usbtmc
    GTest::gtest_main gonio_warnings)
  target_compile_definitions(detector_thorlabs_test PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  set_target_properties(detector_thorlabs_test PROPERTIES CROSSCOMPILING_EMULATOR ${UMOCKDEV_WRAPPER})
  gtest_discover_tests(detector_thorlabs_test DISCOVERY_TIMEOUT 60)
endif()

# The Keithley driver against keithley_peer.py (a Python meter written from real-devices.md) on a pty.
add_executable(detector_keithley_peer_test test_keithley_peer.cpp)
target_link_libraries(detector_keithley_peer_test PRIVATE goniod_core gonio_drivers gonio_sim gonio_test_support
  GTest::gtest_main gonio_warnings)
target_compile_definitions(detector_keithley_peer_test PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  GONIO_KEITHLEY_PEER="${CMAKE_CURRENT_SOURCE_DIR}/keithley_peer.py")
add_dependencies(detector_keithley_peer_test gonio_pty_shim)
gtest_discover_tests(detector_keithley_peer_test DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "LD_PRELOAD=$<TARGET_FILE:gonio_pty_shim>")
