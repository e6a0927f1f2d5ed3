# The daemon's control protocol and the rig/plan file formats shared by goniod, gonio-sim and
# gonioctl: message types, JSON codec, the rig parser and the one TOML table reader the rig, plan
# and fault-script parsers share (toml++ stays private to it), the controller profile files
# (profiles/*.toml, embedded by gonio_profile_texts). No sockets.
file(GLOB_RECURSE GONIO_PROTOCOL_SOURCES CONFIGURE_DEPENDS src/*.cpp)
add_library(gonio_protocol ${GONIO_PROTOCOL_SOURCES})
target_include_directories(gonio_protocol PUBLIC include)
target_link_libraries(gonio_protocol
  PUBLIC nlohmann_json::nlohmann_json gonio_profile
  PRIVATE tomlplusplus::tomlplusplus gonio_profile_texts gonio_warnings)
