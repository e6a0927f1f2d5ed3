# Pure library: no I/O, threads, clocks, logging or globals. Links nothing of the project.
file(GLOB_RECURSE GONIO_ANALYSIS_SOURCES CONFIGURE_DEPENDS src/*.cpp)
add_library(gonio_analysis ${GONIO_ANALYSIS_SOURCES})
target_include_directories(gonio_analysis PUBLIC include)
target_link_libraries(gonio_analysis PUBLIC Eigen3::Eigen Ceres::ceres PRIVATE gonio_warnings)
