# Pure library: no I/O, threads, clocks, logging or globals. Links nothing of the project.
add_library(gonio_analysis
  src/microfacet.cpp
)
target_include_directories(gonio_analysis PUBLIC include)
target_link_libraries(gonio_analysis PUBLIC Eigen3::Eigen PRIVATE gonio_warnings)
