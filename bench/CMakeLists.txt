# Benchmarks and reports (Google Benchmark). Each bench_*.cpp is one program.
file(GLOB GONIO_BENCHES CONFIGURE_DEPENDS bench_*.cpp)
foreach(src ${GONIO_BENCHES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE gonio_analysis gonio_drivers gonio_sim PkgConfig::MODBUS
    benchmark::benchmark Threads::Threads gonio_warnings)
endforeach()
