# goniod: wires the store, the devices, the run scheduler and the HTTP API together
# (docs/architecture.md draws the rooms).
add_library(goniod_core STATIC
  hardware.cpp          # the rig's devices, held as the drivers' traits; the parallel emergency stop
  run_control.cpp       # the rig clock and the interrupts a run shares with the API threads
  acquisition.cpp       # point acquisition: connect, home, move, poll to in-position, read
  references.cpp        # darks and incident references, drift
  sample_assembly.cpp   # a point's reading -> the stored sample (pure)
  run.cpp               # one run's point loop and commits
  scheduler.cpp         # the queue, the worker, the operator's commands as state transitions
  events.cpp            # the one event sequence and the live buffer
  fitter.cpp            # fits on their own thread
  http_workers.cpp      # a thread for every HTTP connection
  rig_checks.cpp        # the rig checks that need the network or the filesystem (one controller, two spellings)
  api.cpp)              # the HTTP API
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
