# Pieces goniod and gonioctl share: the SQLite store (and, later, config glue).
file(GLOB GONIO_DAEMON_COMMON_SOURCES CONFIGURE_DEPENDS src/*.cpp)
add_library(gonio_daemon_common ${GONIO_DAEMON_COMMON_SOURCES})
target_include_directories(gonio_daemon_common PUBLIC include)
target_link_libraries(gonio_daemon_common
  PUBLIC gonio_protocol gonio_analysis
  PRIVATE SQLite::SQLite3 tomlplusplus::tomlplusplus gonio_warnings)
# cairo renders the plots' PNG (plot.cpp); without it only SVG is written.
pkg_check_modules(CAIRO IMPORTED_TARGET cairo)
if(CAIRO_FOUND)
  target_link_libraries(gonio_daemon_common PRIVATE PkgConfig::CAIRO)
  target_compile_definitions(gonio_daemon_common PRIVATE GONIO_HAVE_CAIRO)
endif()
