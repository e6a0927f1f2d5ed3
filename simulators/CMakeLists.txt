# gonio-sim: the rig at the wire. Links analysis (ground truth), protocol (the rig file) and
# libmodbus as a server; never the drivers.
file(GLOB_RECURSE GONIO_SIM_SOURCES CONFIGURE_DEPENDS src/*.cpp)
add_library(gonio_sim ${GONIO_SIM_SOURCES})
target_include_directories(gonio_sim PUBLIC include)
target_link_libraries(gonio_sim
  PUBLIC gonio_analysis gonio_protocol Threads::Threads
  PRIVATE PkgConfig::MODBUS util gonio_warnings)
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/gonio-sim/main.cpp)
  add_executable(gonio-sim gonio-sim/main.cpp)
  target_link_libraries(gonio-sim PRIVATE gonio_sim CLI11::CLI11 gonio_warnings)
endif()
