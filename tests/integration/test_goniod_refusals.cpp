// Bad rig files and bad plans are refused with a message naming what is wrong, and nothing moves:
// a bad rig file makes goniod exit 2 with file:line before it connects to anything; a bad plan is
// answered 400/422 naming the offending keys or points. The simulator's command log stays empty.
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <cstdio>
#include <regex>

#include "e2e.hpp"

namespace gonio::test {
namespace {

std::string replace_once(std::string text, const std::string& from, const std::string& to) {
  const auto at = text.find(from);
  EXPECT_NE(at, std::string::npos) << "the example rig no longer contains " << from;
  if (at != std::string::npos) text.replace(at, from.size(), to);
  return text;
}

struct BadRig {
  const char* what;
  const char* from;
  const char* to;
  const char* message;  // a word the refusal must contain
};

TEST(GoniodRefusals, BadRigFilesExitTwoWithFileAndLineBeforeConnecting) {
  RigOptions options;
  options.start_goniod = false;
  SimulatedRig rig(options);
  const std::string good = read_text_file(rig.source_rig_file());
  const BadRig cases[] = {
      {"unknown key", "kinematics = \"in-plane\"", "kinematics = \"in-plane\"\ncolour = \"red\"", "colour"},
      {"missing value", "steps_per_degree = 1000.0\nspeed = 30.0", "speed = 30.0", "steps_per_degree"},
      {"soft limits outside the hard limits", "soft_limits = [-185.0, 185.0]", "soft_limits = [-195.0, 185.0]", "limit"},
      {"unknown kinematics", "kinematics = \"in-plane\"", "kinematics = \"sideways\"", "kinematics"},
      {"negative speed", "speed = 30.0", "speed = -30.0", "speed"},
      {"gains and ranges differ in length", "gains = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]          #",
       "gains = [1.0, 1.0, 1.0]          #", "gains"},
      {"TOML syntax error", "name = \"ground glass\"", "name = \"ground glass", "TOML syntax"},
      {"unknown axis role", "role = \"detector_arm\"", "role = \"detector_wheel\"", "role"},
  };
  int refused = 0;
  for (const BadRig& c : cases) {
    const std::string path = rig.dir() + "/bad.toml";
    write_text_file(path, replace_once(good, c.from, c.to));
    const std::string log = rig.dir() + "/bad-goniod.log";
    write_text_file(log, "");
    ChildProcess goniod({GONIOD_BIN, "--rig", path, "--db", rig.dir() + "/bad.db", "--listen", "127.0.0.1:0",
                         "--token-file", rig.token_file()},
                        log);
    const bool served = goniod.wait_for_line("{", 10000).has_value();
    EXPECT_FALSE(served) << c.what << ": goniod accepted the rig file";
    goniod.terminate();
    const std::string err = read_text_file(log);
    EXPECT_EQ(goniod.exit_code(), 2) << c.what << ": " << err;
    EXPECT_TRUE(std::regex_search(err, std::regex("bad\\.toml:[0-9]+"))) << c.what << ": no file:line in " << err;
    EXPECT_NE(err.find(c.message), std::string::npos) << c.what << ": " << err;
    refused += goniod.exit_code() == 2;
    std::printf("%-40s -> %s", c.what, err.c_str());
  }
  EXPECT_EQ(move_count(rig), 0);
  const auto final_line = rig.stop();
  EXPECT_EQ(final_line.at("modbus").at("connections").get<int>(), 0) << final_line.dump();
  EXPECT_EQ(final_line.at("detector_queries").get<int>(), 0) << final_line.dump();
  RecordProperty("bad_rigs_refused", refused);
}

// One controller spelled twice (localhost:P and 127.0.0.1:P) with one unit id: before it, the
// detector arm's targets went to the sample controller, which ran into its limit switch. parse_rig
// cannot tell from the text; goniod resolves the names at start and refuses, naming both axes.
TEST(GoniodRefusals, OneControllerSpelledTwoWaysIsRefusedBeforeConnecting) {
  RigOptions options;
  options.start_goniod = false;
  SimulatedRig rig(options);
  std::string text = read_text_file(rig.rig_file());  // the served ports
  const auto detector = text.find("name = \"detector\"");
  ASSERT_NE(detector, std::string::npos);
  const auto endpoint = text.find("endpoint = \"127.0.0.1:", detector);
  ASSERT_NE(endpoint, std::string::npos);
  text.replace(endpoint, std::string("endpoint = \"127.0.0.1:").size(), "endpoint = \"localhost:");
  text = std::regex_replace(text, std::regex("(name = \"detector\"[^\\[]*?)unit = 2"), "$1unit = 1");
  const std::string path = rig.dir() + "/two-spellings.toml";
  write_text_file(path, text);
  const std::string log = rig.dir() + "/two-spellings.log";
  ChildProcess goniod({GONIOD_BIN, "--rig", path, "--db", rig.dir() + "/spellings.db", "--listen", "127.0.0.1:0",
                       "--token-file", rig.token_file()},
                      log);
  EXPECT_FALSE(goniod.wait_for_line("{", 10000).has_value()) << read_text_file(log);
  goniod.terminate();
  const std::string err = read_text_file(log);
  EXPECT_EQ(goniod.exit_code(), 2) << err;
  EXPECT_NE(err.find("sample"), std::string::npos) << err;
  EXPECT_NE(err.find("detector"), std::string::npos) << err;
  EXPECT_NE(err.find("localhost"), std::string::npos) << err;
  const auto final_line = rig.stop();
  EXPECT_EQ(final_line.at("modbus").at("connections").get<int>(), 0) << final_line.dump();
}

struct BadPlan {
  const char* what;
  std::string body;  // the POST body, raw
  int status;
  const char* message;
};

TEST(GoniodRefusals, BadPlansAreRefusedNamingTheOffenderAndNothingMoves) {
  SimulatedRig rig;
  const std::string paper = plan_text("paper.toml");
  auto plan_body = [](const std::string& toml) { return nlohmann::json{{"plan_toml", toml}}.dump(); };
  const BadPlan cases[] = {
      {"body is not JSON", "{plan", 400, "JSON"},
      {"no plan_toml", "{\"plan_name\": \"x.toml\"}", 400, "plan_toml"},
      {"unknown key", plan_body(replace_once(paper, "repeats = 2", "repeats = 2\ncolour = 1")), 422, "colour"},
      {"incidence past grazing", plan_body(replace_once(paper, "[0.0, 30.0, 60.0, 80.0]", "[0.0, 95.0]")), 422, "incidence"},
      {"zero step", plan_body(replace_once(paper, "step = 5.0", "step = 0.0")), 422, "step"},
      {"negative integration", plan_body(replace_once(paper, "integration = 0.2", "integration = -0.2")), 422, "integration"},
      {"unknown side", plan_body(replace_once(paper, "sides = [\"transmission\"]", "sides = [\"sideways\"]")), 422, "side"},
      {"TOML syntax error", plan_body(replace_once(paper, "name = \"paper\"", "name = \"paper")), 422, "plan.toml:"},
  };
  for (const BadPlan& c : cases) {
    auto [status, answer] = rig.post_raw("/v1/runs", c.body);
    EXPECT_EQ(status, c.status) << c.what << ": " << answer.dump();
    const std::string message = answer.is_object() && answer.contains("error")
                                    ? answer["error"].value("message", "")
                                    : answer.dump();
    EXPECT_NE(message.find(c.message), std::string::npos) << c.what << ": " << message;
    std::printf("%-28s -> %d %s\n", c.what, status, message.c_str());
  }
  auto [st_runs, runs] = rig.get("/v1/runs");
  EXPECT_EQ(st_runs, 200);
  EXPECT_EQ(runs.dump().find("\"id\""), std::string::npos) << "a refused plan made a run: " << runs.dump();
  EXPECT_EQ(move_count(rig), 0);
  const auto final_line = rig.stop();
  EXPECT_EQ(final_line.at("modbus").at("connections").get<int>(), 0) << final_line.dump();
}

// A rig whose detector arm cannot reach the far transmitted angles: the plan is refused naming
// the points outside the soft limit, before anything moves.
TEST(GoniodRefusals, PointsOutsideASoftLimitAreNamed) {
  RigOptions probe_options;
  probe_options.start_goniod = false;
  SimulatedRig probe(probe_options);  // only for its temporary folder
  const std::string narrow = probe.dir() + "/narrow.toml";
  write_text_file(narrow, replace_once(read_text_file(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml"),
                                       "soft_limits = [-270.0, 270.0]", "soft_limits = [-150.0, 150.0]"));
  RigOptions options;
  options.base_rig = narrow;
  SimulatedRig rig(options);
  auto [status, answer] = rig.post("/v1/runs", {{"plan_toml", plan_text("paper.toml")}});
  EXPECT_EQ(status, 422) << answer.dump();
  const std::string message = answer.dump();
  EXPECT_NE(message.find("point"), std::string::npos) << message;
  EXPECT_NE(message.find("limit"), std::string::npos) << message;
  std::printf("narrow detector limits -> %d %s\n", status, message.substr(0, 300).c_str());
  EXPECT_EQ(move_count(rig), 0);
}

}  // namespace
}  // namespace gonio::test

namespace gonio::test {
namespace {

// The database and its log: sizes and modification times, to show another process wrote nothing
// (not the -shm index, which the first goniod's own reads touch).
std::string db_files_state(const SimulatedRig& rig) {
  std::string out;
  for (const std::string suffix : {"", "-wal"}) {
    struct stat st {};
    const std::string path = rig.db_file() + suffix;
    if (::stat(path.c_str(), &st) != 0) continue;
    out += path + " " + std::to_string(st.st_size) + " " + std::to_string(st.st_mtim.tv_sec) + "." +
           std::to_string(st.st_mtim.tv_nsec) + "\n";
  }
  return out;
}

// A second goniod on the same --db is refused at start, naming the first (pid, since when) and
// what to do; it writes nothing and connects to nothing, and the first keeps serving. After a
// kill -9 of the first, no stale lock remains: the next goniod starts.
TEST(GoniodRefusals, ASecondGoniodOnOneDatabaseIsRefusedNamingTheFirst) {
  SimulatedRig rig;
  ASSERT_EQ(rig.get("/v1/status").first, 200);
  const std::string before = db_files_state(rig);
  ASSERT_FALSE(before.empty());
  const std::string log = rig.dir() + "/second-goniod.log";
  write_text_file(log, "");
  ChildProcess second({goniod_binary(), "--rig", rig.rig_file(), "--db", rig.db_file(), "--listen", "127.0.0.1:0",
                       "--token-file", rig.token_file()},
                      log);
  EXPECT_FALSE(second.wait_for_line("{", 10000).has_value()) << "the second goniod served";
  second.wait(10000);
  const std::string err = read_text_file(log);
  EXPECT_NE(second.exit_code(), 0) << err;
  EXPECT_NE(err.find("is in use by another goniod (pid " + std::to_string(rig.goniod_pid()) + " on host "),
            std::string::npos)
      << err;
  EXPECT_NE(err.find(" since 20"), std::string::npos) << err;
  EXPECT_NE(err.find("stop that goniod first, or start this one with another --db"), std::string::npos) << err;
  std::printf("second goniod -> exit %d: %s", second.exit_code(), err.c_str());
  EXPECT_EQ(db_files_state(rig), before) << "the refused goniod wrote to the database";
  EXPECT_TRUE(rig.goniod_running());
  auto [status, body] = rig.get("/v1/status");
  EXPECT_EQ(status, 200) << body.dump();

  rig.kill_goniod();  // SIGKILL: the kernel drops its lock
  rig.restart_goniod();
  EXPECT_EQ(rig.get("/v1/status").first, 200);
  const auto final_line = rig.stop();
  EXPECT_EQ(final_line.at("modbus").at("connections").get<int>(), 0) << final_line.dump();
}

}  // namespace
}  // namespace gonio::test
