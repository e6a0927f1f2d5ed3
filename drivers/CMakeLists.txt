# Hardware traits and the real drivers. Links only vendor libraries (design.md link rules).
file(GLOB_RECURSE GONIO_DRIVER_SOURCES CONFIGURE_DEPENDS src/*.cpp)
add_library(gonio_drivers ${GONIO_DRIVER_SOURCES})
target_include_directories(gonio_drivers PUBLIC include)
target_link_libraries(gonio_drivers
  PUBLIC Threads::Threads
  PRIVATE PkgConfig::MODBUS PkgConfig::SERIALPORT PkgConfig::LIBUSB gonio_warnings)
