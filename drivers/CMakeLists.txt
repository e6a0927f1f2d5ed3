# Hardware traits and the real drivers. Links only vendor libraries (design.md link rules), and
# takes controller profiles as plain data (profiles/include, header only).
file(GLOB_RECURSE GONIO_DRIVER_SOURCES CONFIGURE_DEPENDS src/*.cpp)
add_library(gonio_drivers ${GONIO_DRIVER_SOURCES})
target_include_directories(gonio_drivers PUBLIC include)
# gonio_profile: the plain profile struct (header only, standard library only).
target_link_libraries(gonio_drivers
  PUBLIC Threads::Threads gonio_profile
  PRIVATE PkgConfig::MODBUS PkgConfig::SERIALPORT PkgConfig::LIBUSB gonio_warnings)
