# End-to-end tests: goniod and gonio-sim as real processes (tests/support/rig_harness.hpp).
file(GLOB GONIO_INTEGRATION_TESTS CONFIGURE_DEPENDS test_*.cpp)
foreach(src ${GONIO_INTEGRATION_TESTS})
  get_filename_component(name ${src} NAME_WE)
  gonio_test(integration_${name} SOURCES ${src}
    LIBS gonio_test_support gonio_analysis gonio_protocol nlohmann_json::nlohmann_json)
  add_dependencies(integration_${name} goniod gonio-sim)
  gonio_test_gonioctl_dependency(integration_${name} ${src})
  target_compile_definitions(integration_${name} PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    GONIO_SIM_BIN="$<TARGET_FILE:gonio-sim>" GONIOD_BIN="$<TARGET_FILE:goniod>"
    GONIOCTL_BIN="$<TARGET_FILE:gonioctl>")
endforeach()
# The files test reads exports back with the test readers (tests/support/file_readers.hpp) and
# goniod's database directly.
if(TARGET integration_test_files_e2e)
  target_link_libraries(integration_test_files_e2e PRIVATE gonio_test_file_readers gonio_files SQLite::SQLite3)
endif()
# The run-state test follows the live stream itself.
if(TARGET integration_test_run_states)
  target_link_libraries(integration_test_run_states PRIVATE PkgConfig::HTTPLIB)
endif()
# Additive: the API security test speaks HTTP with its own headers and reads the database read-only.
if(TARGET integration_test_api_auth)
  target_link_libraries(integration_test_api_auth PRIVATE PkgConfig::HTTPLIB SQLite::SQLite3)
endif()
# Additive: the fit-on-completion test reads the live event stream and writes a run the way a
# killed goniod leaves it.
if(TARGET integration_test_fit_on_completion)
  target_link_libraries(integration_test_fit_on_completion PRIVATE PkgConfig::HTTPLIB gonio_files)
endif()
# Additive: the pages test writes a big run into goniod's database (the store, and SQLite in bulk).
if(TARGET integration_test_api_pages)
  target_link_libraries(integration_test_api_pages PRIVATE gonio_store SQLite::SQLite3)
endif()
# The estop timing test reads goniod's acquisition defaults (a header without dependencies).
if(TARGET integration_test_estop_timing)
  target_include_directories(integration_test_estop_timing PRIVATE ${PROJECT_SOURCE_DIR}/daemon/goniod)
endif()
