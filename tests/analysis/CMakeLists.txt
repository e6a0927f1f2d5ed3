gonio_test(test_analysis
  SOURCES test_microfacet.cpp
  LIBS gonio_analysis Ceres::ceres)
