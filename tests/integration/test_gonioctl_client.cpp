// gonioctl's client commands against a real goniod + gonio-sim (SimulatedRig): every command,
// its exit code and its --json output parsed; unreachable daemon -> 3; wrong token -> 4; a
// followed run that is aborted -> 5.
#include <gtest/gtest.h>

#include <signal.h>

#include <cstdlib>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "child_process.hpp"
#include "rig_harness.hpp"
#include "run_command.hpp"

namespace gonio::test {
namespace {

using nlohmann::json;

const std::string kGonioctl = GONIOCTL_BIN;
const std::string kPlans = std::string(GONIO_SOURCE_DIR) + "/plans/";

std::vector<std::string> split_lines(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);)
    if (!line.empty()) lines.push_back(line);
  return lines;
}

std::vector<std::string> split(const std::string& line, char sep) {
  std::vector<std::string> fields;
  std::string field;
  std::istringstream in(line);
  while (std::getline(in, field, sep)) fields.push_back(field);
  if (!line.empty() && line.back() == sep) fields.emplace_back();
  return fields;
}

class GonioctlClient : public ::testing::Test {
 protected:
  void SetUp() override { rig_ = std::make_unique<SimulatedRig>(); }
  void TearDown() override { rig_.reset(); }

  // gonioctl ARGS --url URL --token-file FILE
  CommandResult ctl(std::vector<std::string> args, const std::string& token_file = "") {
    std::vector<std::string> argv{kGonioctl};
    argv.insert(argv.end(), args.begin(), args.end());
    argv.insert(argv.end(), {"--url", rig_->url(), "--token-file", token_file.empty() ? rig_->token_file() : token_file});
    return run_command(argv);
  }

  json ctl_json(std::vector<std::string> args, int expected_exit = 0) {
    args.push_back("--json");
    const auto r = ctl(args);
    EXPECT_EQ(r.exit_code, expected_exit) << r.err;
    const json j = json::parse(r.out, nullptr, false);
    EXPECT_FALSE(j.is_discarded()) << r.out;
    return j;
  }

  // Submits quick-normal.toml with --follow --json; returns the final run JSON (last line).
  json run_quick_followed() {
    const auto r = ctl({"run", kPlans + "quick-normal.toml", "--follow", "--json"});
    EXPECT_EQ(r.exit_code, 0) << r.err;
    const auto lines = split_lines(r.out);
    EXPECT_GE(lines.size(), 2u) << r.out;
    // Every line is JSON: the run's events, then the run itself.
    for (const auto& line : lines) EXPECT_FALSE(json::parse(line, nullptr, false).is_discarded()) << line;
    return lines.empty() ? json() : json::parse(lines.back(), nullptr, false);
  }

  std::unique_ptr<SimulatedRig> rig_;
};

TEST_F(GonioctlClient, DryRunReportsThePlanCheck) {
  const json j = ctl_json({"run", kPlans + "paper.toml", "--dry-run"});
  EXPECT_EQ(j.value("dry_run", false), true) << j.dump();
  ASSERT_TRUE(j.contains("plan")) << j.dump();
  const auto points = j["plan"].value("points", std::int64_t{0});
  EXPECT_GT(points, 0);
  EXPECT_GT(j["plan"].value("estimated_rig_time", 0.0), 0.0);
  // The text form names the same point count and an h:mm:ss time; no run was created.
  const auto text = ctl({"run", kPlans + "paper.toml", "--dry-run"});
  ASSERT_EQ(text.exit_code, 0) << text.err;
  EXPECT_NE(text.out.find("points:              " + std::to_string(points) + "\n"), std::string::npos) << text.out;
  EXPECT_NE(text.out.find("estimated rig time:  "), std::string::npos) << text.out;
  const json runs = ctl_json({"runs"});
  EXPECT_TRUE(runs["runs"].empty()) << runs.dump();
}

TEST_F(GonioctlClient, RunFollowThenReadBackEveryView) {
  const json run = run_quick_followed();
  ASSERT_EQ(run.value("state", ""), "completed") << run.dump();
  const auto id = run.value("id", std::int64_t{0});
  ASSERT_GT(id, 0);
  const std::string run_id = std::to_string(id);
  const auto samples_count = run.value("samples", std::int64_t{0});
  EXPECT_GT(samples_count, 0);

  const json status = ctl_json({"status"});
  EXPECT_EQ(status.value("api_version", 0), 1) << status.dump();
  EXPECT_EQ(status.value("state", ""), "idle") << status.dump();

  const json runs = ctl_json({"runs"});
  ASSERT_EQ(runs["runs"].size(), 1u) << runs.dump();
  EXPECT_EQ(runs["runs"][0].value("id", std::int64_t{0}), id);

  const json shown = ctl_json({"show", run_id});
  EXPECT_EQ(shown.value("id", std::int64_t{0}), id);
  EXPECT_FALSE(shown.value("plan_toml", "").empty()) << shown.dump();
  const auto show_text = ctl({"show", run_id});
  EXPECT_EQ(show_text.exit_code, 0);
  EXPECT_EQ(show_text.out.rfind("run " + run_id + ": completed", 0), 0u) << show_text.out;

  // samples: JSON and CSV agree, line for line, to the last bit of every BSDF.
  const json samples = ctl_json({"samples", run_id, "--format", "json"});
  ASSERT_EQ(samples["samples"].size(), static_cast<size_t>(samples_count)) << samples.dump();
  const auto csv = ctl({"samples", run_id});
  ASSERT_EQ(csv.exit_code, 0) << csv.err;
  const auto lines = split_lines(csv.out);
  ASSERT_EQ(lines.size(), static_cast<size_t>(samples_count) + 1);
  const auto header = split(lines[0], ',');
  size_t bsdf_col = header.size(), point_col = header.size();
  for (size_t c = 0; c < header.size(); ++c) {
    if (header[c] == "bsdf") bsdf_col = c;
    if (header[c] == "point") point_col = c;
  }
  ASSERT_LT(bsdf_col, header.size()) << lines[0];
  ASSERT_LT(point_col, header.size()) << lines[0];
  for (size_t i = 0; i < samples["samples"].size(); ++i) {
    const auto fields = split(lines[i + 1], ',');
    ASSERT_EQ(fields.size(), header.size()) << lines[i + 1];
    const auto& s = samples["samples"][i];
    EXPECT_EQ(std::stoll(fields[point_col]), s.value("point", std::int64_t{-1}));
    EXPECT_EQ(std::strtod(fields[bsdf_col].c_str(), nullptr), s.value("bsdf", -1.0)) << lines[i + 1];
  }

  const json events = ctl_json({"events", run_id});
  bool completed = false;
  for (const auto& e : events["events"])
    if (e.value("kind", "") == "state" && e.value("message", "") == "completed") completed = true;
  EXPECT_TRUE(completed) << events.dump();
  const auto events_text = ctl({"events", run_id});
  EXPECT_EQ(split_lines(events_text.out).size(), events["events"].size());

  // A finished run cannot be paused: goniod refuses (409) and gonioctl exits 1 with its reason.
  const auto refused = ctl({"pause", run_id});
  EXPECT_EQ(refused.exit_code, 1) << refused.err;
  EXPECT_NE(refused.err.find("goniod refused"), std::string::npos) << refused.err;
  const auto missing = ctl({"show", "999999"});
  EXPECT_EQ(missing.exit_code, 1);
  EXPECT_NE(missing.err.find("no run 999999"), std::string::npos) << missing.err;
}

TEST_F(GonioctlClient, RunFollowTextShowsProgressAndSummary) {
  const auto r = ctl({"run", kPlans + "quick-normal.toml", "--follow"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  // stderr is not a terminal here: progress comes as lines, the last one at every point done.
  EXPECT_NE(r.err.find("submitted; following it"), std::string::npos) << r.err;
  const json run = ctl_json({"show", "1"});
  const auto points = std::to_string(run.value("points", std::int64_t{0}));
  EXPECT_NE(r.err.find(points + "/" + points + " points"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("last BSDF"), std::string::npos) << r.err;
  EXPECT_EQ(r.out.rfind("run 1 completed: ", 0), 0u) << r.out;
}

TEST_F(GonioctlClient, PauseResumeAbortSteerARun) {
  const json submitted = ctl_json({"run", kPlans + "paper.toml"});
  const auto id = submitted.value("id", std::int64_t{0});
  ASSERT_GT(id, 0) << submitted.dump();
  const std::string run_id = std::to_string(id);
  rig_->wait_for_run_state(id, {"running"}, 30);

  const json paused = ctl_json({"pause", run_id});
  EXPECT_EQ(paused.value("accepted", ""), "pause") << paused.dump();
  rig_->wait_for_run_state(id, {"paused"}, 30);
  EXPECT_EQ(ctl_json({"show", run_id}).value("state", ""), "paused");

  const json resumed = ctl_json({"resume", run_id});
  EXPECT_EQ(resumed.value("accepted", ""), "resume") << resumed.dump();
  rig_->wait_for_run_state(id, {"running"}, 30);

  const json aborted = ctl_json({"abort", run_id});
  EXPECT_EQ(aborted.value("accepted", ""), "abort") << aborted.dump();
  rig_->wait_for_run_state(id, {"aborted"}, 30);
}

TEST_F(GonioctlClient, FollowedRunThatIsAbortedExitsFive) {
  ChildProcess follower({kGonioctl, "run", kPlans + "paper.toml", "--follow", "--json", "--url", rig_->url(),
                         "--token-file", rig_->token_file()},
                        rig_->dir() + "/follow.err");
  // Wait for the first measured point, then abort from outside.
  std::int64_t id = 0;
  for (int i = 0; i < 1000 && id == 0; ++i) {
    const auto line = follower.wait_for_line("{", 30000);
    ASSERT_TRUE(line.has_value()) << "follower stopped before any point";
    const json e = json::parse(*line, nullptr, false);
    if (e.value("kind", "") == "point") id = e.value("run_id", std::int64_t{0});
  }
  ASSERT_GT(id, 0);
  const auto [status, body] = rig_->post("/v1/runs/" + std::to_string(id) + "/abort", json::object());
  ASSERT_EQ(status, 202) << body.dump();
  ASSERT_GE(follower.wait(30000), 0) << "gonioctl did not end after the abort";
  EXPECT_EQ(follower.exit_code(), 5);
}

TEST_F(GonioctlClient, CtrlCWithoutATerminalDetaches) {
  // stdin of the child is the test's; with a terminal there gonioctl would ask instead.
  if (isatty(STDIN_FILENO)) GTEST_SKIP() << "stdin is a terminal: gonioctl would ask p/a/d";
  ChildProcess follower({kGonioctl, "run", kPlans + "paper.toml", "--follow", "--json", "--url", rig_->url(),
                         "--token-file", rig_->token_file()},
                        rig_->dir() + "/follow.err");
  std::int64_t id = 0;
  for (int i = 0; i < 1000 && id == 0; ++i) {
    const auto line = follower.wait_for_line("{", 30000);
    ASSERT_TRUE(line.has_value());
    const json e = json::parse(*line, nullptr, false);
    if (e.value("kind", "") == "point") id = e.value("run_id", std::int64_t{0});
  }
  ASSERT_GT(id, 0);
  ASSERT_EQ(::kill(follower.pid(), SIGINT), 0);
  ASSERT_GE(follower.wait(10000), 0) << "gonioctl did not detach on SIGINT";
  EXPECT_EQ(follower.exit_code(), 0);
  EXPECT_NE(read_text_file(rig_->dir() + "/follow.err").find("detached"), std::string::npos);
  // The run goes on without the follower: neither paused nor aborted by the detach.
  const auto state = ctl_json({"show", std::to_string(id)}).value("state", "");
  EXPECT_TRUE(state == "running" || state == "completed") << state;
}

TEST_F(GonioctlClient, EstopIsAcceptedAndReported) {
  const json r = ctl_json({"estop"});
  EXPECT_EQ(r.value("accepted", ""), "estop") << r.dump();
  EXPECT_EQ(ctl_json({"status"}).value("estopped", false), true);
}

TEST_F(GonioctlClient, WrongTokenExitsFourNamingTheFile) {
  const std::string wrong = rig_->dir() + "/wrong.token";
  write_text_file(wrong, "not-the-token-0123456789\n");
  for (const std::vector<std::string>& args :
       {std::vector<std::string>{"estop"}, {"run", kPlans + "quick-normal.toml"}, {"pause", "1"}}) {
    const auto r = ctl(args, wrong);
    EXPECT_EQ(r.exit_code, 4) << args[0] << ": " << r.err;
    EXPECT_NE(r.err.find(wrong), std::string::npos) << r.err;
  }
  // Nothing was submitted.
  EXPECT_TRUE(ctl_json({"runs"})["runs"].empty());
}

TEST(GonioctlOffline, UnreachableDaemonExitsThreeSayingHowToStartIt) {
  // Port 1 on loopback: nothing listens there (tcpmux is not served on a test machine).
  const auto r = run_command({kGonioctl, "status", "--url", "http://127.0.0.1:1"});
  EXPECT_EQ(r.exit_code, 3) << r.err;
  EXPECT_NE(r.err.find("cannot reach goniod at http://127.0.0.1:1"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("goniod --rig"), std::string::npos) << r.err;
}

TEST(GonioctlOffline, UrlComesFromFlagThenEnvironmentThenConfigFile) {
  char dir_template[] = "/tmp/gonioctl-config-XXXXXX";
  ASSERT_NE(mkdtemp(dir_template), nullptr);
  const std::string dir = dir_template;
  ASSERT_EQ(run_command({"/bin/mkdir", "-p", dir + "/gonio"}).exit_code, 0);
  write_text_file(dir + "/gonio/gonioctl.toml", "# test\nurl = \"http://127.0.0.1:3\"\n");
  const std::string xdg = "XDG_CONFIG_HOME=" + dir;
  auto env_run = [&](std::vector<std::string> extra) {
    std::vector<std::string> argv{"/usr/bin/env", "-u", "GONIO_URL", "-u", "GONIO_TOKEN_FILE", xdg};
    argv.insert(argv.end(), extra.begin(), extra.end());
    return run_command(argv);
  };
  const auto from_file = env_run({kGonioctl, "status"});
  EXPECT_EQ(from_file.exit_code, 3);
  EXPECT_NE(from_file.err.find("http://127.0.0.1:3"), std::string::npos) << from_file.err;
  const auto from_env = env_run({"GONIO_URL=http://127.0.0.1:2", kGonioctl, "status"});
  EXPECT_NE(from_env.err.find("http://127.0.0.1:2"), std::string::npos) << from_env.err;
  const auto from_flag = env_run({"GONIO_URL=http://127.0.0.1:2", kGonioctl, "status", "--url", "http://127.0.0.1:1"});
  EXPECT_NE(from_flag.err.find("http://127.0.0.1:1"), std::string::npos) << from_flag.err;
  // A malformed config file is a usage error naming the file and line.
  write_text_file(dir + "/gonio/gonioctl.toml", "url = http://nope\n");
  const auto bad = env_run({kGonioctl, "status"});
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_NE(bad.err.find("gonioctl.toml:1"), std::string::npos) << bad.err;
  run_command({"/bin/rm", "-rf", dir});
}

TEST(GonioctlOffline, BadArgumentsExitTwo) {
  EXPECT_EQ(run_command({kGonioctl, "show", "abc", "--url", "http://127.0.0.1:1"}).exit_code, 2);
  EXPECT_EQ(run_command({kGonioctl, "samples", "1", "--format", "xml"}).exit_code, 2);
  EXPECT_EQ(run_command({kGonioctl, "run", "/nonexistent/plan.toml", "--url", "http://127.0.0.1:1"}).exit_code, 2);
}

}  // namespace
}  // namespace gonio::test
