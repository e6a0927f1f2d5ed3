// The demo (scripts/demo.sh) on the already-built tree leaves no process behind: a quick plan to
// the end (exit 0, the fit printed, plots and exports written), and SIGINT in the middle of the
// paper's sweep (exit 130). Every gonio-sim / goniod / gonioctl pid the script reports
// ("demo: started NAME pid N", also OUTPUT/pids) must be gone afterwards.
#include <gtest/gtest.h>

#include <signal.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "child_process.hpp"

namespace fs = std::filesystem;
using gonio::test::ChildProcess;

namespace {

std::string read_text(const fs::path& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

struct TempDir {
  TempDir() {
    std::string pattern = (fs::temp_directory_path() / "gonio-demo-XXXXXX").string();
    if (::mkdtemp(pattern.data()) == nullptr) throw std::runtime_error("mkdtemp failed");
    path = pattern;
  }
  ~TempDir() {
    std::error_code ignored;
    fs::remove_all(path, ignored);
  }
  fs::path path;
};

// The demo with the test's build tree, no set-up or build step, `plan` at `time_scale`.
std::unique_ptr<ChildProcess> start_demo(const fs::path& out, const std::string& plan, int time_scale) {
  return std::make_unique<ChildProcess>(
      std::vector<std::string>{"/usr/bin/env", "GONIO_BUILD_DIR=" GONIO_BUILD_DIR, "GONIO_DEMO_NO_BUILD=1",
                               "GONIO_DEMO_PLAN=" + plan, "GONIO_DEMO_TIME_SCALE=" + std::to_string(time_scale),
                               "/bin/bash", GONIO_SOURCE_DIR "/scripts/demo.sh", out.string()},
      (out.parent_path() / "demo.err").string());
}

// "demo: started NAME pid N" lines -> pid -> name.
void collect_pids(const std::vector<std::string>& lines, std::map<pid_t, std::string>& pids) {
  for (const std::string& line : lines) {
    const std::string prefix = "demo: started ";
    if (!line.starts_with(prefix)) continue;
    const std::size_t at = line.find(" pid ");
    if (at == std::string::npos) continue;
    pids[static_cast<pid_t>(std::stol(line.substr(at + 5)))] = line.substr(prefix.size(), at - prefix.size());
  }
}

// Alive and still the program it was (a recycled pid running something else does not count);
// a zombie has exited.
bool alive(pid_t pid, const std::string& name) {
  const std::string stat = read_text("/proc/" + std::to_string(pid) + "/stat");
  if (stat.empty()) return false;
  const std::size_t paren = stat.rfind(')');
  if (paren != std::string::npos && paren + 2 < stat.size() && stat[paren + 2] == 'Z') return false;
  std::string cmdline = read_text("/proc/" + std::to_string(pid) + "/cmdline");
  return cmdline.find(name) != std::string::npos;
}

}  // namespace

TEST(Demo, QuickPlanRunsToTheEndAndLeavesNoProcessBehind) {
  TempDir dir;
  const fs::path out = dir.path / "out";
  auto demo = start_demo(out, "plans/quick-normal.toml", 400);
  // The demo ends by itself: fit, files, cleanup. Generous for a loaded machine; typically ~15 s.
  const int status = demo->wait(120000);
  const auto lines = demo->read_lines(1000);
  std::string all;
  for (const auto& l : lines) all += l + "\n";
  ASSERT_NE(status, -1) << "demo still running after 120 s:\n" << all;
  ASSERT_EQ(demo->exit_code(), 0) << all << read_text(dir.path / "demo.err");
  std::map<pid_t, std::string> pids;
  collect_pids(lines, pids);
  std::set<std::string> names;
  for (const auto& [pid, name] : pids) names.insert(name);
  EXPECT_TRUE(names.count("gonio-sim") && names.count("goniod")) << all;
  // The same pids in OUTPUT/pids.
  std::istringstream recorded(read_text(out / "pids"));
  std::size_t n = 0;
  for (pid_t pid; recorded >> pid;) {
    std::string name;
    recorded >> name;
    EXPECT_EQ(pids[pid], name);
    ++n;
  }
  EXPECT_EQ(n, pids.size());
  for (const auto& [pid, name] : pids) EXPECT_FALSE(alive(pid, name)) << name << " pid " << pid << " left running";
  // The fit printed (and kept), the exports and plots written.
  const std::string fit = read_text(out / "fit.txt");
  EXPECT_NE(fit.find("ggx"), std::string::npos) << fit;
  EXPECT_NE(all.find(fit.substr(0, std::min<std::size_t>(fit.size(), 40))), std::string::npos) << "fit not printed";
  for (const char* file : {"paper-sweep.csv", "paper-sweep.bsdf", "paper-sweep.svg", "paper-sweep.png",
                           "paper-residuals.svg", "demo.db", "commands.csv"})
    EXPECT_GT(fs::exists(out / file) ? fs::file_size(out / file) : 0u, 0u) << file;
  EXPECT_TRUE(fs::exists(out / "pabopto") && !fs::is_empty(out / "pabopto"));
  EXPECT_NE(read_text(out / "paper-sweep.svg").find("<path id=\"measured-0\""), std::string::npos);
}

TEST(Demo, SigintMidRunStopsEverythingItStarted) {
  TempDir dir;
  const fs::path out = dir.path / "out";
  // The paper's sweep at a low time scale: minutes of work, interrupted once it is under way.
  auto demo = start_demo(out, "plans/paper.toml", 20);
  std::vector<std::string> lines;
  for (;;) {
    const auto line = demo->wait_for_line("", 60000);
    ASSERT_TRUE(line.has_value()) << "the demo ended or stalled before its sweep started";
    lines.push_back(*line);
    // `gonioctl run --follow` has started: the run is submitted and the rig is moving.
    if (line->starts_with("demo: started gonioctl")) break;
  }
  std::map<pid_t, std::string> pids;
  collect_pids(lines, pids);
  ASSERT_GE(pids.size(), 2u);
  for (const auto& [pid, name] : pids) ASSERT_TRUE(alive(pid, name)) << name << " not running before SIGINT";
  ASSERT_EQ(::kill(demo->pid(), SIGINT), 0);
  const int status = demo->wait(30000);
  ASSERT_NE(status, -1) << "demo did not stop within 30 s of SIGINT";
  EXPECT_EQ(demo->exit_code(), 130);
  collect_pids(demo->read_lines(1000), pids);
  for (const auto& [pid, name] : pids) EXPECT_FALSE(alive(pid, name)) << name << " pid " << pid << " left running";
}
