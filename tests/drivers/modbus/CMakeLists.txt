# Modbus axis driver tests. The in-test libmodbus server is a small library of its own.
add_library(gonio_modbus_test_server STATIC test_server.cpp)
target_include_directories(gonio_modbus_test_server PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(gonio_modbus_test_server PUBLIC PkgConfig::MODBUS Threads::Threads
  PRIVATE gonio_warnings)

file(GLOB GONIO_MODBUS_TESTS CONFIGURE_DEPENDS test_modbus_*.cpp)

foreach(src ${GONIO_MODBUS_TESTS})
  get_filename_component(name ${src} NAME_WE)
  set(libs gonio_drivers gonio_modbus_test_server gonio_test_support)
  if(name MATCHES "^test_modbus_(sim|applied_motion)")
    # Only once gonio-sim's Modbus server is implemented, not just declared.
    if(NOT TARGET gonio_sim OR NOT EXISTS ${PROJECT_SOURCE_DIR}/simulators/src/modbus_server.cpp)
      continue()
    endif()
    list(APPEND libs gonio_sim)
  endif()
  gonio_test(drivers_${name} SOURCES ${src} LIBS ${libs})
  target_compile_definitions(drivers_${name} PRIVATE
    GONIO_PYMODBUS_SERVER="${CMAKE_CURRENT_SOURCE_DIR}/pymodbus_axis_server.py"
    GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endforeach()
