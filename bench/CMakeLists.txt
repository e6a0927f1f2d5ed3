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
# bench_perf (the performance report of issue 7, scripts/perf.sh): goniod + gonio-sim through the
# test harness, the planner and the store; bench_analysis and bench_fit run as child programs
# (scripts/perf.sh builds them; a row says n/a when one is missing).
if(TARGET bench_perf AND TARGET gonio_test_support)
  target_link_libraries(bench_perf PRIVATE gonio_planner gonio_store gonio_files gonio_protocol gonio_test_support)
  add_dependencies(bench_perf goniod gonio-sim)
  target_compile_definitions(bench_perf PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    BENCH_ANALYSIS_BIN="$<TARGET_FILE:bench_analysis>" BENCH_FIT_BIN="$<TARGET_FILE:bench_fit>")
endif()
# bench_error_vs_time runs gonio-sim + goniod through the end-to-end harness (tests/support) and
# fits the stored runs (daemon/files).
if(TARGET bench_error_vs_time AND TARGET gonio_test_support)
  target_link_libraries(bench_error_vs_time PRIVATE gonio_planner gonio_store gonio_files gonio_protocol gonio_test_support)
  add_dependencies(bench_error_vs_time goniod gonio-sim)
endif()
# bench_estop (issue 12): the emergency stop's latency at the driver level, against the in-test
# Modbus server of tests/drivers/modbus, which logs when each request arrived.
if(TARGET bench_estop AND TARGET gonio_modbus_test_server)
  target_link_libraries(bench_estop PRIVATE gonio_modbus_test_server)
endif()
# bench_estop_daemon (issue 12): the emergency stop through goniod, against gonio-sim's command log
# (tests/support estop_probe.hpp): healthy, 32 live streams, a link dropping replies, during fits.
if(TARGET bench_estop_daemon AND TARGET gonio_test_support)
  target_link_libraries(bench_estop_daemon PRIVATE gonio_protocol gonio_test_support)
  add_dependencies(bench_estop_daemon goniod gonio-sim)
  target_compile_definitions(bench_estop_daemon PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
# bench_store_scale (issue 12, scripts/perf.sh's second table): a big database built by bulk
# inserts, then goniod + gonio-sim on it through the test harness, timed over HTTP.
if(TARGET bench_store_scale AND TARGET gonio_test_support)
  target_link_libraries(bench_store_scale PRIVATE gonio_store gonio_test_support SQLite::SQLite3 PkgConfig::HTTPLIB)
  add_dependencies(bench_store_scale goniod gonio-sim)
  target_compile_definitions(bench_store_scale PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
