# What is made from a stored run: the exports (CSV, Zemax, pab-opto), the plots, and the fitting
# stage's input and settings.
add_library(gonio_files src/export.cpp src/plot.cpp src/fit_input.cpp)
target_include_directories(gonio_files PUBLIC include)
target_link_libraries(gonio_files
  PUBLIC gonio_store gonio_planner gonio_protocol gonio_analysis nlohmann_json::nlohmann_json
  PRIVATE gonio_warnings)
# cairo renders the plots' PNG (plot.cpp); without it only SVG is written.
pkg_check_modules(CAIRO IMPORTED_TARGET cairo)
if(CAIRO_FOUND)
  target_link_libraries(gonio_files PRIVATE PkgConfig::CAIRO)
  target_compile_definitions(gonio_files PRIVATE GONIO_HAVE_CAIRO)
endif()
