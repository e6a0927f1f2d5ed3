# One executable per test file. Process tests find the gonio-sim binary through GONIO_SIM_BIN.
file(GLOB GONIO_SIM_TESTS CONFIGURE_DEPENDS test_*.cpp)
foreach(src ${GONIO_SIM_TESTS})
  get_filename_component(name ${src} NAME_WE)
  gonio_test(sim_${name} SOURCES ${src} LIBS gonio_sim gonio_drivers gonio_protocol gonio_test_support PkgConfig::MODBUS)
  if(TARGET gonio-sim)
    add_dependencies(sim_${name} gonio-sim)
    target_compile_definitions(sim_${name} PRIVATE GONIO_SIM_BIN="$<TARGET_FILE:gonio-sim>"
      GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  endif()
endforeach()
