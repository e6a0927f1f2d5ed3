# libFuzzer targets (docs/fuzzing.md); only with clang and -DGONIO_FUZZ=ON. scripts/fuzz.sh
# configures build-fuzz so that every library is built with -fsanitize=fuzzer-no-link,address,
# undefined (coverage for libFuzzer, sanitizers to turn silent bugs into crashes); the targets
# alone link with -fsanitize=fuzzer, which brings libFuzzer's main.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(WARNING "GONIO_FUZZ=ON needs clang (CXX=clang++); the fuzz targets are skipped")
  return()
endif()
if(NOT CMAKE_CXX_FLAGS MATCHES "fuzzer-no-link")
  message(WARNING "the libraries are not built with -fsanitize=fuzzer-no-link: libFuzzer sees no "
                  "coverage inside them. Use scripts/fuzz.sh, or set CMAKE_CXX_FLAGS as it does.")
endif()

# The plan parser and the planner's point order come from gonio_planner, which needs neither SQLite
# nor the store and exporters (less to build, less to break).
add_library(gonio_fuzz_entry STATIC entry_points.cpp)
target_include_directories(gonio_fuzz_entry PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(gonio_fuzz_entry
  PRIVATE GONIO_EXAMPLE_RIG="${PROJECT_SOURCE_DIR}/rigs/single-interface.toml")
target_link_libraries(gonio_fuzz_entry
  PUBLIC gonio_planner gonio_protocol gonio_drivers gonio_analysis
  PRIVATE tomlplusplus::tomlplusplus gonio_warnings)

set(GONIO_FUZZ_TARGETS protocol_decoder rig_parser plan_parser detector_reply modbus_status)
foreach(target IN LISTS GONIO_FUZZ_TARGETS)
  add_executable(fuzz_${target} fuzzer_main.cpp)
  target_compile_definitions(fuzz_${target} PRIVATE GONIO_FUZZ_TARGET=${target})
  target_compile_options(fuzz_${target} PRIVATE -fsanitize=fuzzer)
  target_link_options(fuzz_${target} PRIVATE -fsanitize=fuzzer)
  target_link_libraries(fuzz_${target} PRIVATE gonio_fuzz_entry gonio_warnings)
endforeach()
list(TRANSFORM GONIO_FUZZ_TARGETS PREPEND fuzz_ OUTPUT_VARIABLE GONIO_FUZZ_EXECUTABLES)
add_custom_target(fuzz_all DEPENDS ${GONIO_FUZZ_EXECUTABLES})
