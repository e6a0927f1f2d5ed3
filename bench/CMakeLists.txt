# Benchmarks and reports (Google Benchmark). Each bench_*.cpp is one program.
file(GLOB GONIO_BENCHES CONFIGURE_DEPENDS bench_*.cpp)
foreach(src ${GONIO_BENCHES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE gonio_analysis gonio_drivers gonio_sim PkgConfig::MODBUS
    benchmark::benchmark Threads::Threads gonio_warnings)
endforeach()
# bench_detector's USBTMC case uses the umockdev device helper of tests/support.
if(TARGET bench_detector AND TARGET gonio_test_usbtmc)
  target_link_libraries(bench_detector PRIVATE gonio_test_usbtmc)
endif()
