// The store: schema migration, one transaction per sample and cursor, no duplicates, and
// durability under kill -9 of the writing process.
#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>
#include <random>

#include "gonio/daemon/store.hpp"

namespace gd = gonio::daemon;
namespace fs = std::filesystem;

namespace {

class StoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("gonio-store-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    path_ = (dir_ / "gonio.db").string();
  }
  void TearDown() override { fs::remove_all(dir_); }

  static gd::NewRun plan(int points) {
    gd::NewRun run;
    run.plan_name = "quick";
    run.plan_toml = "[plan]\nname = \"quick\"\n";
    run.rig_toml = "[rig]\n";
    run.sample_json = R"({"name":"ground glass"})";
    run.software_version = "test";
    run.estimated_rig_time = 12.5;
    for (int k = 0; k < points; ++k) {
      gd::PlannedPoint p;
      p.index = k;
      p.theta_i = 0;
      p.theta_o = 180 + k;
      p.lit_from = "air";
      p.side = "transmission";
      p.axes_json = R"({"sample":0,"detector":)" + std::to_string(180 + k) + "}";
      run.points.push_back(p);
    }
    return run;
  }

  static gd::SampleRecord sample(std::int64_t run, std::int64_t point) {
    gd::SampleRecord s;
    s.run_id = run;
    s.point_index = point;
    s.raw_signal = 1e-6 * static_cast<double>(point + 1);
    s.bsdf = 17.0 / static_cast<double>(point + 1);
    s.bsdf_sigma = 0.01;
    s.readback_json = "{}";
    return s;
  }

  fs::path dir_;
  std::string path_;
};

}  // namespace

TEST_F(StoreTest, CreatesSchemaAndRoundTripsARun) {
  std::int64_t id = 0;
  {
    gd::Store store(path_);
    EXPECT_EQ(store.schema_version(), gd::Store::kSchemaVersion);
    id = store.create_run(plan(5));
    store.set_state(id, gd::RunState::running, "");
    store.commit_sample(sample(id, 0), 1);
    store.append_event({0, id, "", "state", "running", ""});
  }
  gd::Store reopened(path_);  // migration is idempotent on reopen
  const auto run = reopened.run(id);
  ASSERT_TRUE(run.has_value());
  EXPECT_EQ(run->state, gd::RunState::running);
  EXPECT_EQ(run->point_count, 5);
  EXPECT_EQ(run->sample_count, 1);
  EXPECT_EQ(run->cursor, 1);
  EXPECT_DOUBLE_EQ(run->estimated_rig_time, 12.5);
  EXPECT_EQ(reopened.planned_points(id).at(3).axes_json, R"({"sample":0,"detector":183})");
  EXPECT_EQ(reopened.samples(id).at(0).bsdf, 17.0);
  EXPECT_EQ(reopened.events(id).size(), 1u);
}

TEST_F(StoreTest, DuplicateSampleIsRefusedAndChangesNothing) {
  gd::Store store(path_);
  const auto id = store.create_run(plan(3));
  store.commit_sample(sample(id, 0), 1);
  try {
    store.commit_sample(sample(id, 0), 2);
    FAIL() << "a second sample for point 0 was accepted";
  } catch (const gd::StoreError& e) {
    EXPECT_TRUE(e.duplicate()) << e.what();
    EXPECT_FALSE(e.retryable());
  }
  EXPECT_EQ(store.run(id)->cursor, 1);  // the cursor did not move with the refused sample
  EXPECT_EQ(store.samples(id).size(), 1u);
}

// The point's progress event commits with its sample: both or neither.
TEST_F(StoreTest, SampleAndItsEventCommitTogether) {
  gd::Store store(path_);
  const auto id = store.create_run(plan(3));
  const gd::EventRecord stored{0, id, "", "point", "point 0 stored", R"({"point":0})"};
  const std::int64_t event_id = store.commit_sample(sample(id, 0), 1, &stored);
  EXPECT_GT(event_id, 0);
  ASSERT_EQ(store.events(id).size(), 1u);
  EXPECT_EQ(store.events(id).at(0).id, event_id);
  EXPECT_EQ(store.events(id).at(0).message, "point 0 stored");
  const gd::EventRecord again{0, id, "", "point", "point 0 stored again", "{}"};
  EXPECT_THROW(store.commit_sample(sample(id, 0), 2, &again), gd::StoreError);
  EXPECT_EQ(store.events(id).size(), 1u);  // the refused sample took its event with it
  EXPECT_EQ(store.commit_sample(sample(id, 1), 2), 0);
}

// A state change and the event announcing it commit together, so a reader that sees a run
// `completed` also sees its `completed` event (CI once counted the events in between).
TEST_F(StoreTest, StateAndItsEventCommitTogether) {
  gd::Store store(path_);
  const auto id = store.create_run(plan(2));
  const gd::EventRecord completed{0, id, "", "state", "completed", R"({"state":"completed"})"};
  const std::int64_t event_id = store.set_state(id, gd::RunState::completed, "", &completed);
  EXPECT_GT(event_id, 0);
  EXPECT_EQ(store.run(id)->state, gd::RunState::completed);
  ASSERT_EQ(store.events(id).size(), 1u);
  EXPECT_EQ(store.events(id).at(0).id, event_id);
  const gd::EventRecord orphan{0, id + 1, "", "state", "aborted", "{}"};
  EXPECT_THROW(store.set_state(id + 1, gd::RunState::aborted, "no such run", &orphan), gd::StoreError);
  EXPECT_TRUE(store.events(id + 1).empty());  // the refused state took its event with it
  EXPECT_EQ(store.set_state(id, gd::RunState::completed, ""), 0);
}

TEST_F(StoreTest, SampleForAnUnplannedPointIsRefused) {
  gd::Store store(path_);
  const auto id = store.create_run(plan(2));
  EXPECT_THROW(store.commit_sample(sample(id, 7), 8), gd::StoreError);
  EXPECT_EQ(store.run(id)->cursor, 0);
}

TEST_F(StoreTest, EventLogIsAppendOnly) {
  gd::Store store(path_);
  const auto id = store.create_run(plan(1));
  store.append_event({0, id, "", "command", "submit", R"({"by":"test"})"});
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path_.c_str(), &db), SQLITE_OK);
  EXPECT_NE(sqlite3_exec(db, "DELETE FROM events", nullptr, nullptr, nullptr), SQLITE_OK);
  EXPECT_NE(sqlite3_exec(db, "UPDATE events SET message = 'x'", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
  EXPECT_EQ(store.events(id).size(), 1u);
}

TEST_F(StoreTest, ReadingsKeepTheirRepeatsAndRelativeSigmaAndOldOnesMigrate) {
  std::int64_t run = 0;
  {
    gd::Store store(path_);
    run = store.create_run(plan(1));
    gd::ReferenceRecord r;
    r.run_id = run;
    r.kind = "reference";
    r.signal = 2e-5;
    r.signal_std = 4e-8;
    r.repeats = 5;
    r.relative_sigma = 0.0009;
    store.add_reference(r);
  }
  // A database of schema 1 (before those columns): what an older goniod left.
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path_.c_str(), &db), SQLITE_OK);
  for (const char* sql : {"ALTER TABLE readings DROP COLUMN repeats", "ALTER TABLE readings DROP COLUMN relative_sigma",
                          "INSERT INTO readings (run_id, kind, rig_time, signal, signal_std, range, gain) "
                          "VALUES (1, 'dark', 3.0, 1e-10, 1e-11, 0, 1.0)",
                          "PRAGMA user_version = 1"})
    ASSERT_EQ(sqlite3_exec(db, sql, nullptr, nullptr, nullptr), SQLITE_OK) << sql << ": " << sqlite3_errmsg(db);
  sqlite3_close(db);
  gd::Store store(path_);
  EXPECT_EQ(store.schema_version(), gd::Store::kSchemaVersion);
  const auto readings = store.references(run);
  ASSERT_EQ(readings.size(), 2u);
  // The migration keeps every row; what schema 1 did not store reads as 0 (unknown).
  EXPECT_EQ(readings[0].kind, "reference");
  EXPECT_EQ(readings[0].repeats, 0);
  EXPECT_EQ(readings[0].relative_sigma, 0.0);
  EXPECT_DOUBLE_EQ(readings[0].signal, 2e-5);
  EXPECT_EQ(readings[1].kind, "dark");
  gd::ReferenceRecord r = readings[0];
  r.repeats = 7;
  r.relative_sigma = 0.0012;
  const std::int64_t id = store.add_reference(r);
  const auto after = store.references(run);
  ASSERT_EQ(after.size(), 3u);
  EXPECT_EQ(after[2].id, id);
  EXPECT_EQ(after[2].repeats, 7);
  EXPECT_DOUBLE_EQ(after[2].relative_sigma, 0.0012);
  EXPECT_DOUBLE_EQ(after[2].signal_std, 4e-8);
}

TEST_F(StoreTest, RefusesADatabaseFromANewerVersion) {
  { gd::Store store(path_); }
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path_.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "PRAGMA user_version = 99", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
  try {
    gd::Store store(path_);
    FAIL() << "opened a schema from the future";
  } catch (const gd::StoreError& e) {
    EXPECT_NE(std::string(e.what()).find("newer than this goniod"), std::string::npos) << e.what();
  }
}

TEST_F(StoreTest, UnwritablePathSaysWhatToCheck) {
  try {
    gd::Store store((dir_ / "missing-dir" / "x.db").string());
    FAIL();
  } catch (const gd::StoreError& e) {
    EXPECT_NE(std::string(e.what()).find("check the path"), std::string::npos) << e.what();
  }
}

// A child process writes samples as fast as it can and is killed with SIGKILL at a random moment;
// every time, the stored samples are exactly points 0 .. cursor-1: none lost, none twice.
TEST_F(StoreTest, KillNineNeverSplitsASampleFromItsCursor) {
  constexpr int kPoints = 100000;
  std::int64_t id = 0;
  {
    gd::Store store(path_);
    id = store.create_run(plan(kPoints));
  }
  std::mt19937 rng(2026);
  std::uniform_int_distribution<int> commits_before_kill(1, 60);
  std::int64_t previous = 0;
  int rounds_with_progress = 0;
  for (int round = 0; round < 8; ++round) {
    int ready[2];
    ASSERT_EQ(::pipe(ready), 0);
    const pid_t child = ::fork();
    ASSERT_GE(child, 0);
    if (child == 0) {
      ::close(ready[0]);
      gd::Store store(path_);
      std::int64_t next = store.run(id)->cursor;
      char byte = 1;
      if (::write(ready[1], &byte, 1) != 1) ::_exit(3);
      while (next < kPoints) {
        store.commit_sample(sample(id, next), next + 1);
        ++next;
        // Tell the parent one more commit is done (it kills us after a random number of them).
        if (::write(ready[1], &byte, 1) != 1) ::_exit(4);
      }
      ::_exit(0);
    }
    ::close(ready[1]);
    char byte = 0;
    ASSERT_EQ(::read(ready[0], &byte, 1), 1);  // the child has opened the store
    // Let it commit a random number of samples, then kill it wherever it is in the next one.
    const int commits = commits_before_kill(rng);
    for (int k = 0; k < commits; ++k) ASSERT_EQ(::read(ready[0], &byte, 1), 1);
    ::kill(child, SIGKILL);
    ::close(ready[0]);
    int status = 0;
    ::waitpid(child, &status, 0);

    gd::Store store(path_);
    const auto run = store.run(id);
    const auto stored = store.samples(id);
    ASSERT_EQ(static_cast<std::int64_t>(stored.size()), run->cursor) << "round " << round;
    for (size_t k = 0; k < stored.size(); ++k) ASSERT_EQ(stored[k].point_index, static_cast<std::int64_t>(k));
    ASSERT_GE(run->cursor, previous);
    if (run->cursor > previous) ++rounds_with_progress;
    previous = run->cursor;
  }
  // The kills landed mid-stream: the writer made progress every round and never finished.
  EXPECT_EQ(rounds_with_progress, 8);
  EXPECT_LT(previous, kPoints);
}
