# gonioctl: the operator's command line. Each *_commands.cpp registers one family of subcommands.
file(GLOB GONIOCTL_SOURCES CONFIGURE_DEPENDS *.cpp)
add_executable(gonioctl ${GONIOCTL_SOURCES})
target_include_directories(gonioctl PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(gonioctl PRIVATE gonio_analysis gonio_protocol gonio_planner gonio_store gonio_files
  PkgConfig::HTTPLIB CLI11::CLI11 Threads::Threads gonio_warnings)
