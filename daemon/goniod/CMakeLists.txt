# goniod: wires the store, the devices, the run engine and the HTTP API together.
add_library(goniod_core STATIC hardware.cpp engine.cpp api.cpp fitter.cpp rig_checks.cpp)
target_include_directories(goniod_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(goniod_core
  PUBLIC gonio_planner gonio_store gonio_files gonio_drivers gonio_protocol gonio_analysis PkgConfig::HTTPLIB Threads::Threads
  PRIVATE gonio_warnings spdlog::spdlog)
add_executable(goniod main.cpp)
target_link_libraries(goniod PRIVATE goniod_core spdlog::spdlog CLI11::CLI11 gonio_warnings)
# sd_notify readiness, stopping and watchdog pings when libsystemd is found (optional).
if(TARGET PkgConfig::SYSTEMD)
  target_link_libraries(goniod PRIVATE PkgConfig::SYSTEMD)
  target_compile_definitions(goniod PRIVATE GONIO_HAVE_SYSTEMD=1)
endif()
