# The web page (issue 14, docs/web.md).
# web_test_web_api: the API the page added (exports, plot, a fit's curve, the page's files and
# headers, the estop-token setting), with goniod + gonio-sim as real processes (SimulatedRig).
gonio_test(web_test_web_api SOURCES test_web_api.cpp
  LIBS gonio_test_support gonio_files gonio_analysis gonio_protocol PkgConfig::HTTPLIB nlohmann_json::nlohmann_json)
add_dependencies(web_test_web_api goniod gonio-sim gonioctl)
target_compile_definitions(web_test_web_api PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  GONIO_SIM_BIN="$<TARGET_FILE:gonio-sim>" GONIOD_BIN="$<TARGET_FILE:goniod>" GONIOCTL_BIN="$<TARGET_FILE:gonioctl>")
# As cmake/sanitizers.cmake does for the other folders that include cpp-httplib: GCC's
# -Wmaybe-uninitialized misfires inside <regex> under sanitizer instrumentation.
if((GONIO_SANITIZE OR GONIO_TSAN) AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(web_test_web_api PRIVATE -Wno-maybe-uninitialized)
endif()

# web_browser: the page in Debian's chromium (headless), driven by chromium-driver through
# python3-selenium (test_page.py; harness.py starts gonio-sim and goniod). Debian's python3, where
# apt puts selenium (a python3 earlier on PATH, e.g. pyenv's, has no Debian packages).
find_program(GONIO_DEBIAN_PYTHON3 python3 PATHS /usr/bin NO_DEFAULT_PATH)
find_program(GONIO_CHROMIUM chromium)
find_program(GONIO_CHROMEDRIVER chromedriver)
set(web_missing "")
if(NOT GONIO_DEBIAN_PYTHON3)
  string(APPEND web_missing " python3")
else()
  execute_process(COMMAND ${GONIO_DEBIAN_PYTHON3} -c "import selenium" RESULT_VARIABLE no_selenium OUTPUT_QUIET ERROR_QUIET)
  if(no_selenium)
    string(APPEND web_missing " python3-selenium")
  endif()
endif()
if(NOT GONIO_CHROMIUM)
  string(APPEND web_missing " chromium")
endif()
if(NOT GONIO_CHROMEDRIVER)
  string(APPEND web_missing " chromium-driver")
endif()
if(web_missing STREQUAL "")
  add_test(NAME web_browser
    COMMAND ${GONIO_DEBIAN_PYTHON3} ${CMAKE_CURRENT_SOURCE_DIR}/test_page.py
      --goniod $<TARGET_FILE:goniod> --gonio-sim $<TARGET_FILE:gonio-sim>
      --source-dir ${PROJECT_SOURCE_DIR} --shots ${CMAKE_CURRENT_BINARY_DIR}/screenshots)
  set_tests_properties(web_browser PROPERTIES TIMEOUT 400 LABELS browser)
else()
  # Not skipped in silence: the test is there and fails, saying what to install.
  add_test(NAME web_browser COMMAND ${CMAKE_COMMAND} -E echo
    "web_browser needs Debian's${web_missing}: run bash scripts/setup.sh, then configure again")
  set_tests_properties(web_browser PROPERTIES FAIL_REGULAR_EXPRESSION "needs Debian" LABELS browser)
endif()
