file(GLOB GONIO_DAEMON_TESTS CONFIGURE_DEPENDS test_*.cpp)
foreach(src ${GONIO_DAEMON_TESTS})
  get_filename_component(name ${src} NAME_WE)
  gonio_test(daemon_${name} SOURCES ${src} LIBS gonio_planner gonio_store gonio_files gonio_test_support SQLite::SQLite3)
  gonio_test_gonioctl_dependency(daemon_${name} ${src})
  if(name STREQUAL "test_hardware" OR name STREQUAL "test_rig_checks" OR name MATCHES "^test_goniod_")  # goniod's own wiring and checks
    target_link_libraries(daemon_${name} PRIVATE goniod_core)
  endif()
  if(name STREQUAL "test_export")  # reads the files back (tests/support/file_readers.hpp)
    target_link_libraries(daemon_${name} PRIVATE gonio_test_file_readers)
  endif()
  target_compile_definitions(daemon_${name} PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    GONIOCTL_BIN="$<TARGET_FILE:gonioctl>")
endforeach()
