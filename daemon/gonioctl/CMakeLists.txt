# gonioctl: the operator's command line. Offline physics commands need only analysis/.
add_executable(gonioctl main.cpp physics_commands.cpp report.cpp)
target_link_libraries(gonioctl PRIVATE gonio_analysis gonio_protocol CLI11::CLI11 gonio_warnings)
