// Pages of the API's lists (docs/api.md, "Pages") against a real goniod: a run of 2500 stored
// samples and events, and a few small runs, written into goniod's database while it is stopped,
// then read page by page through the API and whole through gonioctl (samples, events, export,
// runs --limit/--after). Bad limits and cursors are refused with a 400 naming the parameter.
#include <gtest/gtest.h>
#include <sqlite3.h>

#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "e2e.hpp"
#include "gonio/daemon/store.hpp"
#include "run_command.hpp"

namespace gonio::test {
namespace {

using nlohmann::json;
namespace gd = gonio::daemon;

constexpr int kBigPoints = 2500;
constexpr int kSmallRuns = 4;

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);)
    if (!line.empty()) lines.push_back(line);
  return lines;
}

void exec(sqlite3* db, const std::string& sql) {
  ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr), SQLITE_OK) << sql << ": " << sqlite3_errmsg(db);
}

// One goniod for the suite: its database holds kSmallRuns completed runs of 3 points, then a
// completed run of kBigPoints points with a sample and a point event each (the last run).
class ApiPages : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    rig_ = new SimulatedRig();
    rig_->stop_goniod();
    {
      gd::Store store(rig_->db_file());
      gd::NewRun run;
      run.plan_name = "quick-normal";
      run.plan_toml = plan_text("quick-normal.toml");  // real texts: goniod's fitter parses them at start
      run.rig_toml = read_text_file(rig_->rig_file());
      run.sample_json = "{}";
      run.software_version = "test";
      auto add = [&](int points) {
        run.points.clear();
        for (int k = 0; k < points; ++k) {
          gd::PlannedPoint p;
          p.index = k;
          p.theta_o = 0.1 * k;
          p.lit_from = "air";
          p.side = "transmission";
          p.axes_json = "{}";
          run.points.push_back(p);
        }
        const auto id = store.create_run(run);
        store.transition(id, gd::RunTransition::start, "");
        return id;
      };
      for (int k = 0; k < kSmallRuns; ++k) {
        const auto id = add(3);
        for (int p = 0; p < 3; ++p) {
          gd::SampleRecord s;
          s.run_id = id;
          s.point_index = p;
          s.readback_json = "{}";
          store.commit_sample(s, p + 1);
        }
        store.transition(id, gd::RunTransition::complete, "");
      }
      big_ = add(kBigPoints);
    }
    // The big run's rows in bulk (one transaction), as the engine would have left them.
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(rig_->db_file().c_str(), &db), SQLITE_OK);
    const std::string run = std::to_string(big_);
    exec(db, "BEGIN");
    exec(db, "INSERT INTO samples (run_id, point_idx, rig_time, raw_signal, raw_std, repeats, range, gain, dark_id, "
             "reference_id, bsdf, bsdf_sigma, cos_corrected, readback_json, retries, position_error, flags) "
             "SELECT run_id, idx, idx, 1e-6, 0, 1, 3, 1, 0, 0, 1.0 + idx, 0.01, 1.0 + idx, '{}', 0, 0, 0 "
             "FROM planned_points WHERE run_id = " + run);
    exec(db, "INSERT INTO events (run_id, kind, message, data_json) SELECT run_id, 'point', 'point ' || idx || "
             "' stored', '{}' FROM planned_points WHERE run_id = " + run + " ORDER BY idx");
    exec(db, "UPDATE runs SET cursor = " + std::to_string(kBigPoints) + ", sample_count = " +
                 std::to_string(kBigPoints) + ", state = 'completed' WHERE id = " + run);
    exec(db, "COMMIT");
    sqlite3_close(db);
    rig_->restart_goniod();
  }
  static void TearDownTestSuite() {
    delete rig_;
    rig_ = nullptr;
  }

  static json get_ok(const std::string& path) {
    auto [status, body] = rig_->get(path);
    EXPECT_EQ(status, 200) << path << ": " << body.dump();
    return body;
  }

  // Every page of `path` with `limit`; checks each page's size and that `next` is its last cursor.
  static std::vector<json> every_page(const std::string& path, const std::string& key, int limit,
                                      const char* cursor_field) {
    std::vector<json> rows;
    std::string after;
    for (int pages = 0; pages < 10000; ++pages) {
      const json page = get_ok(path + "?limit=" + std::to_string(limit) + after);
      const auto& list = page.at(key);
      EXPECT_LE(static_cast<int>(list.size()), limit);
      for (const auto& row : list) rows.push_back(row);
      if (page.at("next").is_null()) return rows;
      EXPECT_EQ(static_cast<int>(list.size()), limit) << "a page short of its limit is the last";
      EXPECT_EQ(page.at("next"), list.back().at(cursor_field));
      after = "&after=" + page.at("next").dump();
    }
    ADD_FAILURE() << "the pages of " << path << " never ended";
    return rows;
  }

  static CommandResult ctl(std::vector<std::string> args) {
    std::vector<std::string> argv{GONIOCTL_BIN};
    argv.insert(argv.end(), args.begin(), args.end());
    argv.insert(argv.end(), {"--url", rig_->url()});
    return run_command(argv);
  }

  static SimulatedRig* rig_;
  static std::int64_t big_;
};
SimulatedRig* ApiPages::rig_ = nullptr;
std::int64_t ApiPages::big_ = 0;

TEST_F(ApiPages, EveryListComesInPagesThatJoinToTheWhole) {
  const json first = get_ok("/v1/runs");
  EXPECT_TRUE(first.at("next").is_null()) << "five runs fit in the default page";
  ASSERT_EQ(first.at("runs").size(), static_cast<size_t>(kSmallRuns + 1));
  const auto runs = every_page("/v1/runs", "runs", 2, "id");
  ASSERT_EQ(runs.size(), first.at("runs").size());
  for (size_t k = 0; k < runs.size(); ++k) EXPECT_EQ(runs[k], first.at("runs")[k]);
  EXPECT_EQ(runs.back().at("samples"), kBigPoints);
  EXPECT_EQ(runs.back().at("points"), kBigPoints);
  EXPECT_EQ(runs.back().at("plan_toml"), "") << "a list carries no plan text";

  const std::string base = "/v1/runs/" + std::to_string(big_);
  const json default_page = get_ok(base + "/samples");
  EXPECT_EQ(default_page.at("samples").size(), 1000u);
  EXPECT_EQ(default_page.at("next"), 999);
  const auto samples = every_page(base + "/samples", "samples", 700, "point");
  ASSERT_EQ(samples.size(), static_cast<size_t>(kBigPoints));
  for (int k = 0; k < kBigPoints; ++k) {
    ASSERT_EQ(samples[static_cast<size_t>(k)].at("point"), k);
    // Each page carries its own points' geometry.
    ASSERT_NEAR(samples[static_cast<size_t>(k)].at("theta_o").get<double>(), 0.1 * k, 1e-9) << k;
  }
  EXPECT_TRUE(get_ok(base + "/samples?limit=10000").at("next").is_null());
  EXPECT_EQ(get_ok(base + "/samples?after=2497").at("samples").size(), 2u);

  const auto events = every_page(base + "/events", "events", 999, "id");
  ASSERT_EQ(events.size(), static_cast<size_t>(kBigPoints));
  EXPECT_EQ(events.front().at("message"), "point 0 stored");
  EXPECT_EQ(events.back().at("message"), "point " + std::to_string(kBigPoints - 1) + " stored");
  for (size_t k = 1; k < events.size(); ++k) ASSERT_LT(events[k - 1].at("id"), events[k].at("id"));
}

TEST_F(ApiPages, GonioctlReadsEveryPageOfARun) {
  const std::string run = std::to_string(big_);
  const auto as_json = ctl({"samples", run, "--format", "json"});
  ASSERT_EQ(as_json.exit_code, 0) << as_json.err;
  const json body = json::parse(as_json.out, nullptr, false);
  ASSERT_FALSE(body.is_discarded()) << as_json.out.substr(0, 300);
  ASSERT_EQ(body.at("samples").size(), static_cast<size_t>(kBigPoints));
  EXPECT_EQ(body.at("samples").back().at("point"), kBigPoints - 1);
  EXPECT_TRUE(body.at("next").is_null());
  const auto csv = ctl({"samples", run});
  ASSERT_EQ(csv.exit_code, 0) << csv.err;
  EXPECT_EQ(lines_of(csv.out).size(), static_cast<size_t>(kBigPoints + 1));  // header + one per sample

  const auto events = ctl({"events", run});
  ASSERT_EQ(events.exit_code, 0) << events.err;
  EXPECT_EQ(lines_of(events.out).size(), static_cast<size_t>(kBigPoints));

  const std::string out = rig_->dir() + "/big.csv";
  const auto exported = ctl({"export", run, "--format", "csv", "--out", out});
  ASSERT_EQ(exported.exit_code, 0) << exported.err;
  size_t rows = 0;
  for (const auto& line : lines_of(read_text_file(out)))
    if (line.front() != '#') ++rows;
  EXPECT_EQ(rows, static_cast<size_t>(kBigPoints + 1));  // the column line + one per sample
}

TEST_F(ApiPages, GonioctlRunsTakesLimitAndAfter) {
  const auto page = ctl({"runs", "--limit", "2"});
  ASSERT_EQ(page.exit_code, 0) << page.err;
  const auto lines = lines_of(page.out);
  ASSERT_EQ(lines.size(), 3u) << page.out;  // the header and two runs
  EXPECT_NE(lines[1].find(" 1  "), std::string::npos) << lines[1];
  EXPECT_NE(page.err.find("more runs follow: gonioctl runs --after 2 --limit 2"), std::string::npos) << page.err;
  const auto last = ctl({"runs", "--limit", "2", "--after", "4"});
  ASSERT_EQ(last.exit_code, 0) << last.err;
  ASSERT_EQ(lines_of(last.out).size(), 2u) << last.out;
  EXPECT_NE(lines_of(last.out)[1].find(" 5  "), std::string::npos) << last.out;
  EXPECT_EQ(last.err.find("more runs"), std::string::npos) << last.err;
  const auto as_json = ctl({"runs", "--after", "3", "--json"});
  ASSERT_EQ(as_json.exit_code, 0) << as_json.err;
  const json j = json::parse(as_json.out);
  ASSERT_EQ(j.at("runs").size(), 2u);
  EXPECT_EQ(j.at("runs")[0].at("id"), 4);
  EXPECT_TRUE(j.at("next").is_null());
  EXPECT_EQ(ctl({"runs", "--limit", "0"}).exit_code, 2);  // a usage error, before asking goniod
}

TEST_F(ApiPages, BadLimitsAndCursorsAreRefusedNamingTheParameter) {
  const std::string run = "/v1/runs/" + std::to_string(big_);
  struct Case {
    std::string path, message_has;
  };
  const Case cases[] = {
      {"/v1/runs?limit=0", "'limit' must be a whole number from 1 to 1000 (runs per page; 100 when not given), not '0'"},
      {"/v1/runs?limit=1001", "from 1 to 1000"},
      {"/v1/runs?limit=ten", "not 'ten'"},
      {"/v1/runs?limit=-3", "not '-3'"},
      {"/v1/runs?after=x", "'after' must be a run id (a whole number >= 0: the previous page's 'next'"},
      {"/v1/runs?after=-1", "not '-1'"},
      {"/v1/runs?after=1.5", "not '1.5'"},
      {"/v1/runs?offset=3", "unknown query parameter 'offset' for GET /v1/runs (it takes: limit, after)"},
      {run + "/samples?limit=10001", "from 1 to 10000 (samples per page; 1000 when not given)"},
      {run + "/samples?after=point3", "'after' must be a point index"},
      {run + "/events?limit=", "not ''"},
      {run + "/events?after=99999999999999999999", "'after' must be an event id"},
      {run + "?limit=5", "unknown query parameter 'limit'"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.path);
    auto [status, body] = rig_->get(c.path);
    EXPECT_EQ(status, 400) << body.dump();
    ASSERT_TRUE(body.is_object() && body.contains("error")) << body.dump();
    EXPECT_EQ(body["error"].value("code", ""), "bad_request");
    const std::string message = body["error"].value("message", "");
    EXPECT_NE(message.find(c.message_has), std::string::npos) << message;
  }
  EXPECT_EQ(rig_->get("/v1/runs?limit=1000&after=0").first, 200);  // the bounds themselves are fine
}

}  // namespace
}  // namespace gonio::test
