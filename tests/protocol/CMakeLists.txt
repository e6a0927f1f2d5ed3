# The rig file: parsing, validation messages with their places, and the round trip.
gonio_test(protocol_test_rig SOURCES test_rig.cpp LIBS gonio_protocol)
target_compile_definitions(protocol_test_rig PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# The message codec (error bodies from any server) and the error codes against docs/api.md.
gonio_test(protocol_test_messages SOURCES test_messages.cpp LIBS gonio_protocol)
target_compile_definitions(protocol_test_messages PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# The one TOML table reader under the rig, plan and fault-script parsers.
gonio_test(protocol_test_toml_reader SOURCES test_toml_reader.cpp LIBS gonio_protocol)
gonio_test(protocol_test_profile SOURCES test_profile.cpp LIBS gonio_protocol)
# Meter profiles (profiles/meters/, compiled in) and the [detector] keys that take their defaults.
gonio_test(protocol_test_meter_profile SOURCES test_meter_profile.cpp LIBS gonio_protocol)
target_compile_definitions(protocol_test_meter_profile PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
