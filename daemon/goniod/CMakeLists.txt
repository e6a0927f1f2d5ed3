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
  api.cpp               # the HTTP API and the web page's files
  run_files.cpp         # a stored run's exports, plot and fitted curve, for the API
  ${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp)  # the web page, embedded (web/embed.cmake)
target_include_directories(goniod_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/web)

# The web page (docs/web.md): its own files from web/ and the plotting library from Debian's
# libjs-dygraphs, compiled into goniod at build time. Nothing is fetched at run time; no npm.
set(GONIO_DYGRAPHS_DIR /usr/share/javascript/dygraphs CACHE PATH
  "libjs-dygraphs' files (dygraph.min.js, dygraph.min.css)")
if(NOT EXISTS ${GONIO_DYGRAPHS_DIR}/dygraph.min.js OR NOT EXISTS ${GONIO_DYGRAPHS_DIR}/dygraph.min.css)
  message(FATAL_ERROR "goniod's web page needs dygraphs: ${GONIO_DYGRAPHS_DIR}/dygraph.min.js is missing. "
    "Install Debian's libjs-dygraphs (bash scripts/setup.sh does), or give -DGONIO_DYGRAPHS_DIR=<folder with dygraph.min.js>")
endif()
file(GLOB GONIO_WEB_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/web/*.html
  ${CMAKE_CURRENT_SOURCE_DIR}/web/*.js ${CMAKE_CURRENT_SOURCE_DIR}/web/*.css ${CMAKE_CURRENT_SOURCE_DIR}/web/*.svg)
set(web_pairs "/=${CMAKE_CURRENT_SOURCE_DIR}/web/index.html")
foreach(file IN LISTS GONIO_WEB_FILES)
  get_filename_component(name ${file} NAME)
  if(NOT name STREQUAL "index.html")
    string(APPEND web_pairs "|/web/${name}=${file}")
  endif()
endforeach()
string(APPEND web_pairs "|/web/vendor/dygraph.min.js=${GONIO_DYGRAPHS_DIR}/dygraph.min.js"
  "|/web/vendor/dygraph.min.css=${GONIO_DYGRAPHS_DIR}/dygraph.min.css")
add_custom_command(OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp
  COMMAND ${CMAKE_COMMAND} -DOUTPUT=${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp -DFILES=${web_pairs}
    -P ${CMAKE_CURRENT_SOURCE_DIR}/web/embed.cmake
  DEPENDS ${GONIO_WEB_FILES} ${GONIO_DYGRAPHS_DIR}/dygraph.min.js ${GONIO_DYGRAPHS_DIR}/dygraph.min.css
    ${CMAKE_CURRENT_SOURCE_DIR}/web/embed.cmake
  COMMENT "Embedding the web page's files into goniod"
  VERBATIM)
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
