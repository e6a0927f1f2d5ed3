# Deployment: deploy/install.sh into a staging root, and goniod's sd_notify messages.
gonio_test(deploy_test_deploy SOURCES test_deploy.cpp LIBS gonio_test_support)
add_dependencies(deploy_test_deploy goniod gonioctl)
target_compile_definitions(deploy_test_deploy PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  GONIO_BUILD_DIR="${PROJECT_BINARY_DIR}" GONIOD_BIN="$<TARGET_FILE:goniod>")
if(TARGET PkgConfig::SYSTEMD)
  target_compile_definitions(deploy_test_deploy PRIVATE GONIO_HAVE_SYSTEMD=1)
endif()
# The demo script on the built tree: runs to the end, and stops on SIGINT, leaving no process.
gonio_test(deploy_test_demo SOURCES test_demo.cpp LIBS gonio_test_support)
add_dependencies(deploy_test_demo goniod gonioctl gonio-sim)
target_compile_definitions(deploy_test_demo PRIVATE GONIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  GONIO_BUILD_DIR="${PROJECT_BINARY_DIR}")
