# One executable per test file, so one broken file does not stop the others from building.
file(GLOB GONIO_ANALYSIS_TESTS CONFIGURE_DEPENDS test_*.cpp)
foreach(src ${GONIO_ANALYSIS_TESTS})
  get_filename_component(name ${src} NAME_WE)
  gonio_test(analysis_${name} SOURCES ${src} LIBS gonio_analysis Ceres::ceres)
endforeach()
