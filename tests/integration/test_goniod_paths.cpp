// Relative paths in the rig file ([storage] path, [api] token_file) are relative to the rig
// file's folder, not to wherever goniod happens to be started.
#include <gtest/gtest.h>

#include <sys/stat.h>

#include <filesystem>

#include "e2e.hpp"

namespace gonio::test {
namespace {

TEST(GoniodPaths, RigFileRelativePathsAreBesideTheRigFile) {
  RigOptions options;
  options.start_goniod = false;
  SimulatedRig rig(options);
  const std::string folder = rig.dir() + "/station";
  std::filesystem::create_directory(folder);
  std::string text = read_text_file(rig.rig_file());
  ASSERT_NE(text.find("path = \"gonio.db\""), std::string::npos);
  text.replace(text.find("path = \"gonio.db\""), std::string("path = \"gonio.db\"").size(), "path = \"data/runs.db\"");
  ASSERT_NE(text.find("token_file = \"goniod.token\""), std::string::npos);
  std::filesystem::create_directory(folder + "/data");
  write_text_file(folder + "/rig.toml", text);
  write_text_file(folder + "/goniod.token", rig.token() + "\n");
  ASSERT_EQ(::chmod((folder + "/goniod.token").c_str(), 0600), 0);

  // Started from the test's own working directory, which holds neither file.
  ASSERT_NE(std::filesystem::current_path().string(), folder);
  ChildProcess goniod({GONIOD_BIN, "--rig", folder + "/rig.toml", "--listen", "127.0.0.1:0"}, rig.dir() + "/paths.log");
  const auto ready = goniod.wait_for_line("{", 20000);
  ASSERT_TRUE(ready.has_value()) << read_text_file(rig.dir() + "/paths.log");
  EXPECT_TRUE(std::filesystem::exists(folder + "/data/runs.db")) << "no database beside the rig file";
  goniod.terminate();
  EXPECT_EQ(goniod.exit_code(), 0) << read_text_file(rig.dir() + "/paths.log");
  rig.stop();
}

}  // namespace
}  // namespace gonio::test
