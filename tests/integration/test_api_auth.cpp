// Security (issue 7): every endpoint that moves hardware or writes data refuses a request
// without the right bearer token (none, a wrong one, a malformed Authorization header) with 401,
// and then nothing is written (row counts of every table, read through SQLite read-only) and
// nothing is commanded (the simulator's command log). Hostile strings are stored verbatim. goniod
// refuses a token file its group or others can read, a missing and a short one, saying what to
// do; it listens on loopback unless --listen says otherwise.
#include <gtest/gtest.h>
#include <httplib.h>
#include <sqlite3.h>
#include <sys/stat.h>
#include <sys/wait.h>

#include <map>
#include <regex>
#include <string>
#include <vector>

#include "e2e.hpp"
#include "gonio/protocol/rig.hpp"

namespace gonio::test {
namespace {

using nlohmann::json;

// Row counts of every table, through a read-only connection (WAL: goniod may keep writing).
std::map<std::string, long long> row_counts(const std::string& db) {
  sqlite3* handle = nullptr;
  if (sqlite3_open_v2(db.c_str(), &handle, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK) {
    sqlite3_close(handle);
    throw std::runtime_error("cannot open " + db + " read-only");
  }
  std::map<std::string, long long> out;
  for (const char* table : {"runs", "planned_points", "samples", "readings", "events", "fits"}) {
    sqlite3_stmt* statement = nullptr;
    const std::string sql = std::string("SELECT count(*) FROM ") + table;
    if (sqlite3_prepare_v2(handle, sql.c_str(), -1, &statement, nullptr) == SQLITE_OK &&
        sqlite3_step(statement) == SQLITE_ROW)
      out[table] = sqlite3_column_int64(statement, 0);
    else
      out[table] = -1;  // a missing table shows as a difference
    sqlite3_finalize(statement);
  }
  sqlite3_close(handle);
  return out;
}

std::string stored_plan_name(const std::string& db, std::int64_t run) {
  sqlite3* handle = nullptr;
  std::string name = "<not found>";
  if (sqlite3_open_v2(db.c_str(), &handle, SQLITE_OPEN_READONLY, nullptr) == SQLITE_OK) {
    sqlite3_stmt* statement = nullptr;
    if (sqlite3_prepare_v2(handle, "SELECT plan_name FROM runs WHERE id = ?", -1, &statement, nullptr) == SQLITE_OK) {
      sqlite3_bind_int64(statement, 1, run);
      if (sqlite3_step(statement) == SQLITE_ROW)
        name = reinterpret_cast<const char*>(sqlite3_column_text(statement, 0));
    }
    sqlite3_finalize(statement);
  }
  sqlite3_close(handle);
  return name;
}

std::pair<int, json> post_with(const SimulatedRig& rig, const std::string& path, const json& body,
                               const std::string& authorization) {
  httplib::Client client(rig.url());
  client.set_connection_timeout(5);
  client.set_read_timeout(30);
  httplib::Headers headers;
  if (!authorization.empty()) headers.emplace("Authorization", authorization);
  const auto result = client.Post(path.c_str(), headers, body.dump(), "application/json");
  if (!result) return {0, json()};
  return {result->status, json::parse(result->body, nullptr, false)};
}

TEST(ApiAuth, EveryWritingEndpointIs401WithoutTheRightTokenAndNothingHappens) {
  SimulatedRig rig;
  const std::string plan = plan_text("quick-normal.toml");
  // A finished run, so that pause, resume, abort and fits have something to act on.
  const std::int64_t run = submit(rig, plan, "quick-normal.toml");
  ASSERT_GT(run, 0);
  rig.wait_for_run_state(run, {"completed"}, 60);
  const auto counts_before = row_counts(rig.db_file());
  const auto log_before = read_command_log(rig.command_log()).size();
  ASSERT_GT(counts_before.at("samples"), 0);

  const std::string r = "/v1/runs/" + std::to_string(run);
  const std::vector<std::pair<std::string, json>> endpoints = {
      {"/v1/runs", {{"plan_toml", plan}}},
      {"/v1/runs", {{"plan_toml", plan}, {"dry_run", true}}},
      {r + "/pause", json::object()},
      {r + "/resume", json::object()},
      {r + "/abort", json::object()},
      {"/v1/estop", json::object()},
      {r + "/fits", json::object()},
      {r + "/fits", {{"models", {"ggx"}}}},
  };
  std::string wrong = rig.token();
  wrong[0] = wrong[0] == 'A' ? 'B' : 'A';  // same length, one character off
  const std::vector<std::pair<std::string, std::string>> credentials = {
      {"no Authorization header", ""},
      {"a wrong token of the same length", "Bearer " + wrong},
      {"the token with a character more", "Bearer " + rig.token() + "x"},
      {"a prefix of the token", "Bearer " + rig.token().substr(0, 16)},
      {"an empty bearer token", "Bearer "},
      {"the scheme alone", "Bearer"},
      {"the token without a scheme", rig.token()},
      {"another scheme", "Basic " + rig.token()},
      {"the token and more", "Bearer " + rig.token() + " " + rig.token()},
  };
  int refused = 0;
  for (const auto& [path, body] : endpoints)
    for (const auto& [what, header] : credentials) {
      SCOPED_TRACE("POST " + path + " with " + what);
      auto [status, answer] = post_with(rig, path, body, header);
      EXPECT_EQ(status, 401) << answer.dump();
      ASSERT_TRUE(answer.is_object() && answer.contains("error")) << answer.dump();
      EXPECT_EQ(answer["error"].value("code", ""), "unauthorized") << answer.dump();
      EXPECT_NE(answer["error"].value("message", "").find("Authorization: Bearer"), std::string::npos);
      refused += status == 401;
    }
  RecordProperty("refused", refused);
  EXPECT_EQ(row_counts(rig.db_file()), counts_before) << "a refused request wrote to the database";
  EXPECT_EQ(read_command_log(rig.command_log()).size(), log_before) << "a refused request commanded an axis";
  auto [st, status] = rig.get("/v1/status");
  EXPECT_FALSE(status.value("estopped", true)) << status.dump();
  EXPECT_EQ(rig.get(r).second.value("state", ""), "completed");
  std::printf("%d unauthorized requests refused with 401; %lld rows in every table unchanged\n", refused,
              counts_before.at("samples"));
}

// Hostile text (quotes, a statement terminator, SQL) goes through bound parameters: stored and
// returned byte for byte, and every table is still there.
TEST(ApiAuth, HostileStringsAreStoredVerbatim) {
  SimulatedRig rig;
  const std::string hostile = "Robert'); DROP TABLE runs; -- \"x\" ' OR '1'='1";
  std::string plan = plan_text("quick-normal.toml");
  // The [plan] name becomes the run's plan_name (a TOML basic string: escape the double quotes).
  const std::string toml_string = std::regex_replace(hostile, std::regex("\""), "\\\"");
  plan = std::regex_replace(plan, std::regex("name = \"[^\"]*\""), "name = \"" + toml_string + "\"",
                            std::regex_constants::format_first_only);
  ASSERT_NE(plan.find("DROP TABLE"), std::string::npos);
  plan += "\n# a comment with quotes ' \" and ; DELETE FROM samples; --\n";
  const std::int64_t run = submit(rig, plan, "x'; DROP TABLE samples; --.toml");
  ASSERT_GT(run, 0);
  rig.wait_for_run_state(run, {"completed"}, 60);
  auto [st, stored] = rig.get("/v1/runs/" + std::to_string(run));
  ASSERT_EQ(st, 200) << stored.dump();
  EXPECT_EQ(stored.value("plan_name", ""), hostile);
  EXPECT_EQ(stored.value("plan_toml", ""), plan);
  EXPECT_EQ(stored_plan_name(rig.db_file(), run), hostile);
  const auto counts = row_counts(rig.db_file());
  for (const auto& [table, n] : counts) EXPECT_GE(n, 0) << "table " << table << " is gone";
  EXPECT_EQ(counts.at("samples"), stored.value("points", -1));
}

// goniod on the simulated rig's resolved rig file with the given token file and extra arguments;
// returns its exit status (or -1 if it started serving, then it is stopped) and its stderr.
struct Start {
  int exit_code = 0;
  std::optional<json> ready;
  bool stopped_by_sigterm = false;  // served, then exited 0 on SIGTERM (not killed after the grace)
  std::string stderr_text;
};
Start start_goniod(const SimulatedRig& rig, const std::string& rig_file, const std::string& token_file,
                   std::vector<std::string> extra) {
  static int n = 0;
  const std::string log = rig.dir() + "/goniod-" + std::to_string(++n) + ".log";
  std::vector<std::string> argv{goniod_binary(), "--rig", rig_file, "--db", rig.dir() + "/auth.db",
                                "--token-file", token_file, "--time-scale", "50"};
  argv.insert(argv.end(), extra.begin(), extra.end());
  ChildProcess goniod(argv, log);
  Start out;
  if (auto line = goniod.wait_for_line("{", 20000)) {
    out.ready = json::parse(*line, nullptr, false);
    // SIGTERM right after the ready line: goniod must not lose it (it did while the server was
    // bound but not yet serving).
    const int status = goniod.terminate();
    out.stopped_by_sigterm = WIFEXITED(status) && WEXITSTATUS(status) == 0;
    out.exit_code = -1;
  } else {
    goniod.wait(20000);
    out.exit_code = goniod.exit_code();
  }
  out.stderr_text = read_text_file(log);
  return out;
}

TEST(ApiAuth, TokenFileRefusedUnlessPrivateAndLongEnough) {
  RigOptions options;
  options.start_goniod = false;
  SimulatedRig rig(options);
  const std::string token = rig.dir() + "/token";
  struct Case {
    std::string name;
    std::string content;  // empty with mode 0: no file
    mode_t mode;
    std::string stderr_has;
  };
  const std::vector<Case> cases = {
      {"mode 644", "0123456789abcdef0123456789", 0644, "chmod 600"},
      {"mode 640", "0123456789abcdef0123456789", 0640, "chmod 600"},
      {"mode 604", "0123456789abcdef0123456789", 0604, "chmod 600"},
      {"mode 620 (group may write)", "0123456789abcdef0123456789", 0620, "chmod 600"},
      {"missing", "", 0, "does not exist: create it with"},
      {"short", "short-token\n", 0600, "fewer than 16"},
      {"empty", "\n", 0600, "fewer than 16"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    std::remove(token.c_str());
    if (c.mode != 0) {
      write_text_file(token, c.content);
      ASSERT_EQ(::chmod(token.c_str(), c.mode), 0);
    }
    const Start s = start_goniod(rig, rig.rig_file(), token, {"--listen", "127.0.0.1:0"});
    EXPECT_FALSE(s.ready.has_value()) << "goniod served with a bad token file";
    EXPECT_EQ(s.exit_code, 2) << s.stderr_text;
    EXPECT_NE(s.stderr_text.find(c.stderr_has), std::string::npos) << s.stderr_text;
    EXPECT_NE(s.stderr_text.find(token), std::string::npos) << "the message names the file: " << s.stderr_text;
  }
  // The same file at mode 600 is accepted.
  write_text_file(token, "0123456789abcdef0123456789\n");
  ASSERT_EQ(::chmod(token.c_str(), 0600), 0);
  const Start ok = start_goniod(rig, rig.rig_file(), token, {"--listen", "127.0.0.1:0"});
  ASSERT_TRUE(ok.ready.has_value()) << ok.stderr_text;
  EXPECT_TRUE(ok.stopped_by_sigterm) << "goniod needed SIGKILL: " << ok.stderr_text;
}

TEST(ApiAuth, ListensOnLoopbackUnlessToldOtherwise) {
  EXPECT_EQ(protocol::Rig{}.api.listen.rfind("127.0.0.1:", 0), 0u) << "the built-in default";
  RigOptions options;
  options.start_goniod = false;
  SimulatedRig rig(options);
  // The example rig's [api] listen is loopback; port 0 so that parallel tests do not collide.
  std::string text = read_text_file(rig.rig_file());
  ASSERT_NE(text.find("listen = \"127.0.0.1:8750\""), std::string::npos);
  text = std::regex_replace(text, std::regex("listen = \"127\\.0\\.0\\.1:8750\""), "listen = \"127.0.0.1:0\"");
  const std::string rig_file = rig.dir() + "/loopback.toml";
  write_text_file(rig_file, text);
  const Start by_default = start_goniod(rig, rig_file, rig.token_file(), {});
  ASSERT_TRUE(by_default.ready.has_value()) << by_default.stderr_text;
  EXPECT_TRUE(by_default.stopped_by_sigterm) << "goniod needed SIGKILL: " << by_default.stderr_text;
  const std::string listen = by_default.ready->value("listen", "");
  EXPECT_EQ(listen.rfind("127.0.0.1:", 0), 0u) << listen;
  // Anything but loopback is refused without --allow-remote, before anything is opened...
  const Start refused = start_goniod(rig, rig_file, rig.token_file(), {"--listen", "0.0.0.0:0"});
  EXPECT_FALSE(refused.ready.has_value()) << refused.stderr_text;
  EXPECT_EQ(refused.exit_code, 2) << refused.stderr_text;
  EXPECT_NE(refused.stderr_text.find("not a loopback address"), std::string::npos) << refused.stderr_text;
  EXPECT_NE(refused.stderr_text.find("--allow-remote"), std::string::npos) << refused.stderr_text;
  // ... and with it goniod listens where it is told, warning who can then reach the rig.
  const Start told = start_goniod(rig, rig_file, rig.token_file(), {"--listen", "0.0.0.0:0", "--allow-remote"});
  ASSERT_TRUE(told.ready.has_value()) << told.stderr_text;
  EXPECT_EQ(told.ready->value("listen", "").rfind("0.0.0.0:", 0), 0u) << told.ready->dump();
  EXPECT_NE(told.stderr_text.find("WARNING: listening on 0.0.0.0:0: every host that can reach"), std::string::npos)
      << told.stderr_text;
  // A name that resolves to loopback only is loopback.
  const Start by_name = start_goniod(rig, rig_file, rig.token_file(), {"--listen", "localhost:0"});
  EXPECT_TRUE(by_name.ready.has_value()) << by_name.stderr_text;
}

}  // namespace
}  // namespace gonio::test
