# The planner: plan files, their expansion and order, the rig model (rig file -> analysis). No
# SQLite and no I/O beyond reading a plan file, so the fuzz targets link it as it is. Plan files
# are read with protocol's TOML reader (toml_reader.hpp).
add_library(gonio_planner src/plan.cpp src/order.cpp src/rig_model.cpp)
target_include_directories(gonio_planner PUBLIC include)
target_link_libraries(gonio_planner
  PUBLIC gonio_protocol gonio_analysis
  PRIVATE gonio_warnings)
