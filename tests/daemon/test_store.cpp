// The store: schema migrations, the run state machine (every cell of its table, the abort that
// races a start), one transaction per sample and cursor, no duplicates, durability under kill -9
// of the writing process, pages, indexes, read connections that never delay a commit, and the
// lock that keeps a second goniod off a database.
#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <fstream>
#include <latch>
#include <map>
#include <optional>
#include <mutex>
#include <random>
#include <sstream>
#include <thread>

#include "gonio/daemon/database_lock.hpp"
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

  // A raw connection on the test's database, for what the Store does not offer (old schemas,
  // bulk rows, counting behind its back).
  struct Raw {
    explicit Raw(const std::string& path) {
      if (sqlite3_open(path.c_str(), &db) != SQLITE_OK) ADD_FAILURE() << "open " << path;
      sqlite3_busy_timeout(db, 5000);
    }
    ~Raw() { sqlite3_close(db); }
    void exec(const std::string& sql) const {
      ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr), SQLITE_OK) << sql << ": " << sqlite3_errmsg(db);
    }
    std::int64_t number(const std::string& sql) const {
      sqlite3_stmt* s = nullptr;
      EXPECT_EQ(sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr), SQLITE_OK) << sql << ": " << sqlite3_errmsg(db);
      std::int64_t v = -1;
      if (s && sqlite3_step(s) == SQLITE_ROW) v = sqlite3_column_int64(s, 0);
      sqlite3_finalize(s);
      return v;
    }
    sqlite3* db = nullptr;
  };

  // What a goniod of schema 2 left: no counters in runs, none of schema 3's indexes.
  void downgrade_to_schema_2() const {
    Raw raw(path_);
    for (const char* index : {"runs_by_state", "events_by_run", "events_by_run_kind", "readings_by_run", "fits_by_run"})
      raw.exec(std::string("DROP INDEX ") + index);
    raw.exec("ALTER TABLE runs DROP COLUMN point_count");
    raw.exec("ALTER TABLE runs DROP COLUMN sample_count");
    raw.exec("PRAGMA user_version = 2");
  }

  fs::path dir_;
  std::string path_;
};

using gd::RunState;
using gd::RunTransition;

}  // namespace

TEST_F(StoreTest, CreatesSchemaAndRoundTripsARun) {
  std::int64_t id = 0;
  {
    gd::Store store(path_);
    EXPECT_EQ(store.schema_version(), gd::Store::kSchemaVersion);
    id = store.create_run(plan(5));
    ASSERT_TRUE(store.transition(id, RunTransition::start, "").applied);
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
  store.transition(id, RunTransition::start, "");
  store.commit_sample(sample(id, 0), 1);
  try {
    store.commit_sample(sample(id, 0), 2);
    FAIL() << "a second sample for point 0 was accepted";
  } catch (const gd::StoreError& e) {
    EXPECT_TRUE(e.duplicate()) << e.what();
    EXPECT_FALSE(e.retryable());
  }
  EXPECT_EQ(store.run(id)->cursor, 1);  // the cursor did not move with the refused sample
  EXPECT_EQ(store.run(id)->sample_count, 1);
  EXPECT_EQ(store.samples(id).size(), 1u);
}

// The point's progress event commits with its sample: both or neither.
TEST_F(StoreTest, SampleAndItsEventCommitTogether) {
  gd::Store store(path_);
  const auto id = store.create_run(plan(3));
  store.transition(id, RunTransition::start, "");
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
// `completed` also sees its `completed` event (CI once counted the events in between); a refused
// change and a missing run store no event.
TEST_F(StoreTest, StateAndItsEventCommitTogether) {
  gd::Store store(path_);
  const auto id = store.create_run(plan(2));
  ASSERT_TRUE(store.transition(id, RunTransition::start, "").applied);
  const gd::EventRecord completed{0, id, "", "state", "completed", R"({"state":"completed"})"};
  const auto done = store.transition(id, RunTransition::complete, "", &completed);
  EXPECT_TRUE(done.applied);
  EXPECT_EQ(done.found, RunState::running);
  EXPECT_GT(done.event_id, 0);
  EXPECT_EQ(store.run(id)->state, RunState::completed);
  ASSERT_EQ(store.events(id).size(), 1u);
  EXPECT_EQ(store.events(id).at(0).id, done.event_id);
  const gd::EventRecord late{0, id, "", "state", "aborted", "{}"};
  const auto refused = store.transition(id, RunTransition::abort, "too late", &late);
  EXPECT_FALSE(refused.applied);
  EXPECT_EQ(refused.found, RunState::completed);
  EXPECT_EQ(refused.event_id, 0);
  EXPECT_EQ(store.events(id).size(), 1u);  // the refused change took its event with it
  EXPECT_EQ(store.run(id)->reason, "");    // and wrote nothing
  const gd::EventRecord orphan{0, id + 1, "", "state", "aborted", "{}"};
  try {
    store.transition(id + 1, RunTransition::abort, "no such run", &orphan);
    FAIL() << "a transition of a missing run was not refused";
  } catch (const gd::StoreError& e) {
    EXPECT_NE(std::string(e.what()).find("no such run"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(store.events(id + 1).empty());
}

TEST_F(StoreTest, SampleForAnUnplannedPointIsRefused) {
  gd::Store store(path_);
  const auto id = store.create_run(plan(2));
  store.transition(id, RunTransition::start, "");
  EXPECT_THROW(store.commit_sample(sample(id, 7), 8), gd::StoreError);
  EXPECT_EQ(store.run(id)->cursor, 0);
  EXPECT_EQ(store.run(id)->sample_count, 0);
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
  downgrade_to_schema_2();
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
    store.transition(id, RunTransition::start, "");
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
    ASSERT_EQ(run->sample_count, run->cursor) << "round " << round;
    for (size_t k = 0; k < stored.size(); ++k) ASSERT_EQ(stored[k].point_index, static_cast<std::int64_t>(k));
    ASSERT_GE(run->cursor, previous);
    if (run->cursor > previous) ++rounds_with_progress;
    previous = run->cursor;
  }
  // The kills landed mid-stream: the writer made progress every round and never finished.
  EXPECT_EQ(rounds_with_progress, 8);
  EXPECT_LT(previous, kPoints);
}

// ---- The run state machine ----

namespace {

// The table of the task (issue 12), written out here as the oracle: for each transition, the
// states it may leave and the one it enters. The store's table must be this one.
struct Cell {
  RunTransition t;
  std::vector<RunState> from;
  RunState to;
};
const std::vector<Cell>& expected_table() {
  using S = RunState;
  using T = RunTransition;
  static const std::vector<Cell> cells = {
      {T::start, {S::queued}, S::running},
      {T::pause, {S::queued, S::running}, S::paused},
      {T::resume, {S::paused, S::suspended}, S::running},
      {T::suspend, {S::running}, S::suspended},
      {T::complete, {S::running}, S::completed},
      {T::abort, {S::queued, S::running, S::paused, S::suspended}, S::aborted},
      {T::fail, {S::queued, S::running, S::paused, S::suspended}, S::failed},
  };
  return cells;
}

constexpr RunState kAllStates[] = {RunState::queued,    RunState::running, RunState::paused, RunState::suspended,
                                   RunState::completed, RunState::aborted, RunState::failed};

// A new run brought into `state` the way goniod would (only through transitions).
std::int64_t run_in_state(gd::Store& store, const gd::NewRun& plan, RunState state) {
  const std::int64_t id = store.create_run(plan);
  auto go = [&](RunTransition t) {
    if (!store.transition(id, t, "").applied) throw std::logic_error("cannot reach a state");
  };
  switch (state) {
    case RunState::queued: break;
    case RunState::running: go(RunTransition::start); break;
    case RunState::paused: go(RunTransition::pause); break;
    case RunState::suspended:
      go(RunTransition::start);
      go(RunTransition::suspend);
      break;
    case RunState::completed:
      go(RunTransition::start);
      go(RunTransition::complete);
      break;
    case RunState::aborted: go(RunTransition::abort); break;
    case RunState::failed: go(RunTransition::fail); break;
  }
  if (store.run(id)->state != state) throw std::logic_error("reached another state");
  return id;
}

}  // namespace

TEST(RunStates, TheTableIsTheIssuesTableInEnumOrder) {
  const auto& table = gd::transition_table();
  ASSERT_EQ(table.size(), expected_table().size());
  for (std::size_t k = 0; k < table.size(); ++k) {
    const auto& cell = expected_table()[k];
    SCOPED_TRACE(gd::to_string(cell.t));
    EXPECT_EQ(table[k].transition, cell.t);
    EXPECT_EQ(&gd::rule_of(cell.t), &table[k]);
    EXPECT_EQ(table[k].from, cell.from);
    EXPECT_EQ(table[k].to, cell.to);
    EXPECT_GT(std::string(table[k].meaning).size(), 10u);
  }
  for (RunState s : kAllStates) {
    EXPECT_EQ(gd::run_state_from_string(gd::to_string(s)), s);
    // A terminal state is one no transition leaves.
    bool left = false;
    for (const auto& rule : table)
      for (RunState from : rule.from) left = left || from == s;
    EXPECT_EQ(gd::is_terminal(s), !left) << gd::to_string(s);
  }
  EXPECT_FALSE(gd::run_state_from_string("Running").has_value());
  EXPECT_STREQ(gd::to_string(RunTransition::resume), "resume");
}

// Every cell: each transition tried from each of the seven states, on the store. Applied where
// the table allows it (state, reason and event written), else refused naming the state found and
// nothing written.
TEST_F(StoreTest, EveryTransitionFromEveryStateIsAppliedOrRefusedWithTheStateFound) {
  gd::Store store(path_);
  int applied = 0, refused = 0;
  for (const Cell& cell : expected_table()) {
    for (RunState from : kAllStates) {
      SCOPED_TRACE(std::string(gd::to_string(cell.t)) + " from " + gd::to_string(from));
      const std::int64_t id = run_in_state(store, plan(1), from);
      const auto before = store.run(id);
      const auto events_before = store.events(id).size();
      const gd::EventRecord e{0, id, "", "state", gd::to_string(cell.t), "{}"};
      const auto r = store.transition(id, cell.t, "because", &e);
      const bool allowed = std::find(cell.from.begin(), cell.from.end(), from) != cell.from.end();
      EXPECT_EQ(r.applied, allowed);
      EXPECT_EQ(r.found, from);
      const auto after = store.run(id);
      if (allowed) {
        ++applied;
        EXPECT_EQ(after->state, cell.to);
        EXPECT_EQ(after->reason, "because");
        EXPECT_GT(r.event_id, 0);
        ASSERT_EQ(store.events(id).size(), events_before + 1);
        EXPECT_EQ(store.events(id).back().id, r.event_id);
      } else {
        ++refused;
        EXPECT_EQ(after->state, from);
        EXPECT_EQ(after->reason, before->reason);
        EXPECT_EQ(after->updated_at, before->updated_at);
        EXPECT_EQ(r.event_id, 0);
        EXPECT_EQ(store.events(id).size(), events_before);
      }
    }
  }
  EXPECT_EQ(applied, 15);  // the table's cells: 1 + 2 + 2 + 1 + 1 + 4 + 4
  EXPECT_EQ(refused, 7 * 7 - 15);
}

// docs/api.md shows the table the store runs: one row per transition, with its states and meaning.
TEST(RunStates, TheApiDocsShowTheTable) {
  std::ifstream in(std::string(GONIO_SOURCE_DIR) + "/docs/api.md");
  ASSERT_TRUE(in.good());
  std::stringstream text;
  text << in.rdbuf();
  for (const auto& rule : gd::transition_table()) {
    std::string from;
    for (RunState s : rule.from) from += (from.empty() ? "`" : ", `") + std::string(gd::to_string(s)) + "`";
    const std::string row = "| `" + std::string(gd::to_string(rule.transition)) + "` | " + from + " | `" +
                            gd::to_string(rule.to) + "` | " + rule.meaning + " |";
    EXPECT_NE(text.str().find(row), std::string::npos) << "docs/api.md lacks the row\n" << row;
  }
}

// A sample commits only while its run is running: after an abort or a pause nothing is stored,
// the cursor stays, and the refusal carries the state found; a resumed run takes samples again.
TEST_F(StoreTest, ASampleIsRefusedAfterAnAbortOrAPause) {
  gd::Store store(path_);
  const auto aborted = store.create_run(plan(4));
  store.transition(aborted, RunTransition::start, "");
  store.commit_sample(sample(aborted, 0), 1);
  ASSERT_TRUE(store.transition(aborted, RunTransition::abort, "aborted by the operator").applied);
  const gd::EventRecord point{0, aborted, "", "point", "point 1 stored", "{}"};
  try {
    store.commit_sample(sample(aborted, 1), 2, &point);
    FAIL() << "a sample of an aborted run was stored";
  } catch (const gd::RunNotRunning& e) {
    EXPECT_EQ(e.found(), RunState::aborted);
    EXPECT_EQ(e.run_id(), aborted);
    EXPECT_FALSE(e.retryable());
    EXPECT_FALSE(e.duplicate());
    EXPECT_NE(std::string(e.what()).find("is aborted, not running"), std::string::npos) << e.what();
  }
  EXPECT_EQ(store.samples(aborted).size(), 1u);
  EXPECT_EQ(store.run(aborted)->cursor, 1);
  EXPECT_EQ(store.run(aborted)->sample_count, 1);
  EXPECT_EQ(store.events(aborted, 0, "point").size(), 0u);  // its event went with it

  const auto paused = store.create_run(plan(4));
  store.transition(paused, RunTransition::start, "");
  store.commit_sample(sample(paused, 0), 1);
  store.transition(paused, RunTransition::pause, "paused by the operator");
  try {
    store.commit_sample(sample(paused, 1), 2);
    FAIL() << "a sample of a paused run was stored";
  } catch (const gd::RunNotRunning& e) {
    EXPECT_EQ(e.found(), RunState::paused);
  }
  EXPECT_EQ(store.run(paused)->cursor, 1);
  ASSERT_TRUE(store.transition(paused, RunTransition::resume, "").applied);
  store.commit_sample(sample(paused, 1), 2);
  EXPECT_EQ(store.samples(paused).size(), 2u);

  // A queued run (never started) takes none either, and a missing run is an error of its own.
  const auto queued = store.create_run(plan(2));
  EXPECT_THROW(store.commit_sample(sample(queued, 0), 1), gd::RunNotRunning);
  try {
    store.commit_sample(sample(queued + 1, 0), 1);
    FAIL();
  } catch (const gd::RunNotRunning&) {
    FAIL() << "a missing run reported as not running";
  } catch (const gd::StoreError& e) {
    EXPECT_NE(std::string(e.what()).find("no such run"), std::string::npos) << e.what();
  }
}

// The race of issue 12 (46 of 100 runs aborted right after submission were measured and ended
// `completed`): one thread starts a run, commits its points and completes it; another aborts it,
// both released at once. The first thread goes on regardless of refusals (it commits and
// completes whatever the start said, as a careless engine would): the store alone must keep
// order. Whoever wins, no sample is stored after the abort (their events' ids are the store's
// commit order) and no aborted run ends completed.
TEST_F(StoreTest, AnAbortRacingTheStartIsNeverOverwritten) {
  gd::Store store(path_);
  constexpr int kRounds = 60, kPoints = 5;
  std::map<std::string, int> outcomes;
  for (int round = 0; round < kRounds; ++round) {
    SCOPED_TRACE("round " + std::to_string(round));
    const std::int64_t id = store.create_run(plan(kPoints));
    std::latch go(2);
    bool started = false, completed = false;
    int stored = 0;
    std::string worker_error;
    std::thread worker([&] {
      go.arrive_and_wait();
      try {
        started = store.transition(id, RunTransition::start, "").applied;
        for (int k = 0; k < kPoints; ++k) {
          const gd::EventRecord e{0, id, "", "point", "point " + std::to_string(k), "{}"};
          try {
            store.commit_sample(sample(id, k), k + 1, &e);
            ++stored;
          } catch (const gd::RunNotRunning& refused) {
            if (refused.found() != RunState::aborted) worker_error = refused.what();
            break;
          }
        }
        completed = store.transition(id, RunTransition::complete, "").applied;
      } catch (const std::exception& e) {
        worker_error = e.what();
      }
    });
    go.arrive_and_wait();
    const gd::EventRecord abort_event{0, id, "", "state", "aborted", "{}"};
    const auto abort = store.transition(id, RunTransition::abort, "aborted by the operator", &abort_event);
    worker.join();
    ASSERT_EQ(worker_error, "");
    const auto run = store.run(id);
    const auto points = store.events(id, 0, "point");
    ASSERT_EQ(static_cast<int>(points.size()), stored);
    ASSERT_EQ(static_cast<int>(store.samples(id).size()), stored);
    ASSERT_EQ(run->cursor, stored);
    ASSERT_EQ(run->sample_count, stored);
    if (abort.applied) {
      ASSERT_EQ(run->state, RunState::aborted);
      ASSERT_FALSE(completed);
      for (const auto& e : points) ASSERT_LT(e.id, abort.event_id) << "a sample stored after the abort";
      ++outcomes[!started ? "aborted before the start" : stored < kPoints ? "aborted mid-run" : "aborted before completing"];
    } else {
      ASSERT_EQ(abort.found, RunState::completed);
      ASSERT_EQ(run->state, RunState::completed);
      ASSERT_EQ(stored, kPoints);
      ++outcomes["completed before the abort"];
    }
  }
  std::string summary;
  for (const auto& [what, n] : outcomes) summary += what + ": " + std::to_string(n) + "; ";
  std::printf("%d rounds: %s\n", kRounds, summary.c_str());
  RecordProperty("outcomes", summary);
}

// ---- The store at scale ----

// A run's counts are stored with it: the points planned, and one sample per point in order, so
// the sample count equals the cursor (masked points commit their row too).
TEST_F(StoreTest, CountsAreStoredAndTheSampleCountIsTheCursor) {
  gd::Store store(path_);
  auto with_masks = plan(6);
  with_masks.points[2].masked = true;
  with_masks.points[3].masked = true;
  const auto id = store.create_run(with_masks);
  EXPECT_EQ(store.run(id)->point_count, 6);
  EXPECT_EQ(store.run(id)->sample_count, 0);
  store.transition(id, RunTransition::start, "");
  Raw raw(path_);
  for (int k = 0; k < 5; ++k) {
    auto s = sample(id, k);
    if (with_masks.points[static_cast<std::size_t>(k)].masked) s.flags = gd::kFlagMasked;
    store.commit_sample(s, k + 1);
    const auto run = store.run(id);
    EXPECT_EQ(run->sample_count, raw.number("SELECT COUNT(*) FROM samples WHERE run_id = " + std::to_string(id)));
    EXPECT_EQ(run->sample_count, run->cursor);
  }
  EXPECT_EQ(raw.number("SELECT COUNT(*) FROM planned_points WHERE run_id = " + std::to_string(id)), 6);
  const auto listed = store.runs(0, 10);
  ASSERT_EQ(listed.size(), 1u);
  EXPECT_EQ(listed[0].point_count, 6);
  EXPECT_EQ(listed[0].sample_count, 5);
  EXPECT_EQ(listed[0].plan_name, "quick");
}

// Migration 3 from a schema-2 database: the counts are filled in from the rows, the indexes made,
// every row kept.
TEST_F(StoreTest, Schema2MigratesWithItsCountsAndIndexes) {
  std::int64_t first = 0, second = 0;
  {
    gd::Store store(path_);
    first = store.create_run(plan(4));
    store.transition(first, RunTransition::start, "");
    for (int k = 0; k < 3; ++k) store.commit_sample(sample(first, k), k + 1);
    store.append_event({0, first, "", "command", "submit", "{}"});
    second = store.create_run(plan(2));
  }
  downgrade_to_schema_2();
  {
    Raw raw(path_);
    EXPECT_EQ(raw.number("SELECT COUNT(*) FROM sqlite_master WHERE type = 'index' AND name = 'events_by_run'"), 0);
  }
  gd::Store store(path_);
  EXPECT_EQ(store.schema_version(), 3);
  const auto a = store.run(first), b = store.run(second);
  EXPECT_EQ(a->point_count, 4);
  EXPECT_EQ(a->sample_count, 3);
  EXPECT_EQ(a->cursor, 3);
  EXPECT_EQ(a->state, RunState::running);
  EXPECT_EQ(b->point_count, 2);
  EXPECT_EQ(b->sample_count, 0);
  EXPECT_EQ(store.events(first).size(), 1u);
  EXPECT_EQ(store.samples(first).size(), 3u);
  Raw raw(path_);
  for (const char* index : {"runs_by_state", "events_by_run", "events_by_run_kind", "readings_by_run", "fits_by_run"})
    EXPECT_EQ(raw.number(std::string("SELECT COUNT(*) FROM sqlite_master WHERE type = 'index' AND name = '") + index + "'"), 1)
        << index;
  store.commit_sample(sample(first, 3), 4);  // and the migrated counters go on counting
  EXPECT_EQ(store.run(first)->sample_count, 4);
}

// Every per-run lookup (and the scheduler's and the stream's) is an index search, never a scan of
// a table; only the scheduler's list of several states sorts its (few) rows by id.
TEST_F(StoreTest, EveryLookupUsesAnIndex) {
  gd::Store store(path_);
  for (int k = 0; k < 3; ++k) {
    const auto id = store.create_run(plan(3));
    store.append_event({0, id, "", "command", "submit", "{}"});
  }
  const auto plans = store.query_plans();
  EXPECT_GE(plans.size(), 12u);
  for (const auto& q : plans) {
    SCOPED_TRACE(q.name + ": " + q.sql + "\n" + q.plan);
    std::printf("%-22s %s\n", q.name.c_str(), q.plan.c_str());
    std::istringstream lines(q.plan);
    std::string line;
    int searches = 0;
    while (std::getline(lines, line)) {
      if (line.rfind("SEARCH ", 0) == 0) {
        ++searches;
        EXPECT_NE(line.find(" USING "), std::string::npos);
      } else if (line == "USE TEMP B-TREE FOR ORDER BY") {
        EXPECT_EQ(q.name, "runs in states");
      } else {
        ADD_FAILURE() << "not an index search: " << line;
      }
    }
    EXPECT_EQ(searches, 1);
  }
  std::map<std::string, std::string> index_of;
  for (const auto& q : plans) index_of[q.name] = q.plan;
  EXPECT_NE(index_of["events page"].find("events_by_run"), std::string::npos) << index_of["events page"];
  EXPECT_NE(index_of["events of a kind"].find("events_by_run_kind"), std::string::npos);
  EXPECT_NE(index_of["readings"].find("readings_by_run"), std::string::npos);
  EXPECT_NE(index_of["fits"].find("fits_by_run"), std::string::npos);
  EXPECT_NE(index_of["runs in states"].find("runs_by_state"), std::string::npos);
}

TEST_F(StoreTest, ListsComeInPages) {
  gd::Store store(path_);
  std::vector<std::int64_t> ids;
  for (int k = 0; k < 5; ++k) ids.push_back(store.create_run(plan(7)));
  auto ids_of = [](const std::vector<gd::RunSummary>& runs) {
    std::vector<std::int64_t> out;
    for (const auto& r : runs) out.push_back(r.id);
    return out;
  };
  EXPECT_EQ(ids_of(store.runs(0, 2)), (std::vector<std::int64_t>{ids[0], ids[1]}));
  EXPECT_EQ(ids_of(store.runs(ids[1], 2)), (std::vector<std::int64_t>{ids[2], ids[3]}));
  EXPECT_EQ(ids_of(store.runs(ids[3], 2)), (std::vector<std::int64_t>{ids[4]}));
  EXPECT_TRUE(store.runs(ids[4], 2).empty());

  const auto run = ids[2];
  store.transition(run, RunTransition::start, "");
  for (int k = 0; k < 7; ++k) store.commit_sample(sample(run, k), k + 1, nullptr);
  std::vector<std::int64_t> points;
  for (std::int64_t after = -1;;) {
    const auto page = store.samples(run, after, 3);
    if (page.empty()) break;
    EXPECT_LE(page.size(), 3u);
    for (const auto& x : page) points.push_back(x.point_index);
    after = page.back().point_index;
  }
  EXPECT_EQ(points, (std::vector<std::int64_t>{0, 1, 2, 3, 4, 5, 6}));
  EXPECT_EQ(store.samples(run, 4, 100).size(), 2u);
  const auto geometry = store.planned_points(run, 2, 4);
  ASSERT_EQ(geometry.size(), 3u);
  EXPECT_EQ(geometry.front().index, 2);
  EXPECT_EQ(geometry.back().index, 4);

  std::vector<std::int64_t> event_ids;
  for (int k = 0; k < 5; ++k) {
    event_ids.push_back(store.append_event({0, run, "", "fault", "f" + std::to_string(k), "{}"}));
    store.append_event({0, ids[0], "", "fault", "elsewhere", "{}"});  // another run's, between them
  }
  const auto events = store.events(run, event_ids[1], std::size_t{2});
  ASSERT_EQ(events.size(), 2u);
  EXPECT_EQ(events[0].id, event_ids[2]);
  EXPECT_EQ(events[1].id, event_ids[3]);
  // The global catch-up: every run's events after an id, in order.
  const auto after = store.events_after(event_ids[3], 100);
  ASSERT_EQ(after.size(), 3u);  // ids[0]'s after event 3, run's event 4, ids[0]'s after it
  EXPECT_EQ(after[1].id, event_ids[4]);
  EXPECT_EQ(after[0].run_id, ids[0]);
  EXPECT_EQ(store.events_after(0, 4).size(), 4u);
}

TEST_F(StoreTest, RunsInStatesAreTheSchedulersQuestion) {
  gd::Store store(path_);
  std::map<RunState, std::vector<std::int64_t>> by_state;
  for (int round = 0; round < 2; ++round)
    for (RunState s : kAllStates) by_state[s].push_back(run_in_state(store, plan(1), s));
  const auto waiting = store.runs_in_states({RunState::paused, RunState::queued});
  std::vector<std::int64_t> got;
  for (const auto& r : waiting) {
    got.push_back(r.id);
    EXPECT_TRUE(r.state == RunState::paused || r.state == RunState::queued);
  }
  std::vector<std::int64_t> want = by_state[RunState::queued];
  want.insert(want.end(), by_state[RunState::paused].begin(), by_state[RunState::paused].end());
  std::sort(want.begin(), want.end());
  EXPECT_EQ(got, want);  // by id
  EXPECT_EQ(store.runs_in_states({RunState::completed}).size(), 2u);
  EXPECT_TRUE(store.runs_in_states({}).empty());
}

// A long read (a page of many samples, its read transaction held open) on one thread does not
// delay commits on another: while the reader is inside the page, the writer commits its points.
// The bound only proves the commits happened during the read; a store whose reads took the
// writer's lock never gets there.
TEST_F(StoreTest, ALongReadDoesNotDelayCommits) {
  gd::Store store(path_);
  constexpr int kStored = 20000, kCommits = 25;
  const auto big = store.create_run(plan(kStored));
  {
    Raw raw(path_);  // the big run's samples in bulk: one transaction
    raw.exec("BEGIN");
    raw.exec("INSERT INTO samples (run_id, point_idx, rig_time, raw_signal, raw_std, repeats, range, gain, dark_id, "
             "reference_id, bsdf, bsdf_sigma, cos_corrected, readback_json, retries, position_error, flags) "
             "SELECT run_id, idx, 0, 1e-6, 0, 1, 0, 1, 0, 0, 0.5, 0.01, 0.5, '{}', 0, 0, 0 FROM planned_points "
             "WHERE run_id = " + std::to_string(big));
    raw.exec("COMMIT");
  }
  const auto live = store.create_run(plan(kCommits));
  store.transition(live, RunTransition::start, "");

  std::mutex m;
  std::condition_variable changed;
  bool reading = false, committed = false;
  std::thread writer([&] {
    {
      std::unique_lock lock(m);
      changed.wait(lock, [&] { return reading; });
    }
    for (int k = 0; k < kCommits; ++k) store.commit_sample(sample(live, k), k + 1);
    {
      std::lock_guard lock(m);
      committed = true;
    }
    changed.notify_all();
  });
  int visited = 0;
  bool commits_inside_the_read = false;
  store.visit_samples(big, -1, kStored, [&](const gd::SampleRecord&) {
    if (visited++ != 0) return;
    {
      std::lock_guard lock(m);
      reading = true;
    }
    changed.notify_all();
    std::unique_lock lock(m);
    commits_inside_the_read = changed.wait_for(lock, std::chrono::seconds(20), [&] { return committed; });
  });
  writer.join();
  EXPECT_TRUE(commits_inside_the_read) << "the commits waited for the read";
  EXPECT_EQ(visited, kStored);
  EXPECT_EQ(store.run(live)->cursor, kCommits);
}

// One read connection per concurrent reader, reused afterwards, never more than the cap: a third
// reader waits for one of two busy ones instead of opening its own.
TEST_F(StoreTest, ReadConnectionsAreReusedAndCapped) {
  gd::StoreOptions options;
  options.max_readers = 2;
  gd::Store store(path_, options);
  const auto id = store.create_run(plan(3));
  store.transition(id, RunTransition::start, "");
  for (int k = 0; k < 3; ++k) store.commit_sample(sample(id, k), k + 1);
  for (int k = 0; k < 10; ++k) ASSERT_TRUE(store.run(id).has_value());
  EXPECT_EQ(store.reader_stats().opened, 1u);  // sequential reads share one
  EXPECT_EQ(store.reader_stats().in_use, 0u);

  std::latch inside(2), release_first(1), release_second(1);
  auto hold = [&](std::latch& release) {
    store.visit_samples(id, -1, 1, [&](const gd::SampleRecord&) {
      inside.count_down();
      release.wait();
    });
  };
  std::thread a(hold, std::ref(release_first)), b(hold, std::ref(release_second));
  inside.wait();
  EXPECT_EQ(store.reader_stats().opened, 2u);
  EXPECT_EQ(store.reader_stats().in_use, 2u);
  std::atomic<bool> third_done{false};
  std::thread c([&] {
    EXPECT_EQ(store.samples(id).size(), 3u);
    third_done = true;
  });
  // Until the third reader waits (or, with no cap, has read on a connection of its own).
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while (!third_done && store.reader_stats().waiting == 0 && std::chrono::steady_clock::now() < deadline)
    std::this_thread::yield();
  EXPECT_FALSE(third_done) << "a third reader did not wait at the cap";
  EXPECT_EQ(store.reader_stats().waiting, 1u);
  EXPECT_EQ(store.reader_stats().opened, 2u);
  release_first.count_down();  // the third reader gets the first one's connection
  c.join();
  EXPECT_TRUE(third_done);
  EXPECT_EQ(store.reader_stats().opened, 2u);
  EXPECT_EQ(store.reader_stats().waiting, 0u);
  release_second.count_down();
  a.join();
  b.join();
  EXPECT_EQ(store.reader_stats().opened, 2u);
  EXPECT_EQ(store.reader_stats().in_use, 0u);

  gd::StoreOptions none;
  none.max_readers = 0;
  EXPECT_NE(none.validate().value_or("").find("max_readers"), std::string::npos);
  EXPECT_THROW(gd::Store((dir_ / "other.db").string(), none), gd::StoreError);
  EXPECT_THROW(gd::Store(":memory:"), gd::StoreError);  // the readers could not see it
}

// ---- One goniod per database ----

TEST_F(StoreTest, ASecondLockOnOneDatabaseIsRefusedNamingTheHolder) {
  { gd::Store store(path_); }  // the database exists, as it does when a second goniod starts
  std::optional<gd::DatabaseLock> first(std::in_place, path_);
  EXPECT_TRUE(fs::exists(path_ + "-lock"));
  // However the database is spelled: "./", another folder's "..", a symbolic link.
  fs::create_directories(dir_ / "sub");
  fs::create_symlink(path_, dir_ / "link.db");
  for (const std::string& other : {(dir_ / "." / "gonio.db").string(), (dir_ / "sub" / ".." / "gonio.db").string(),
                                   (dir_ / "link.db").string()}) {
    SCOPED_TRACE(other);
    try {
      gd::DatabaseLock second(other);
      ADD_FAILURE() << "a second lock was taken";
    } catch (const gd::DatabaseLocked& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find("in use by another goniod"), std::string::npos) << what;
      EXPECT_NE(what.find("pid " + std::to_string(::getpid()) + " on host "), std::string::npos) << what;
      EXPECT_NE(what.find(" since 20"), std::string::npos) << what;  // when it started
      EXPECT_NE(what.find("stop that goniod first, or start this one with another --db"), std::string::npos) << what;
      EXPECT_EQ(e.holder().rfind("pid ", 0), 0u) << e.holder();
    }
  }
  first.reset();
  EXPECT_NO_THROW(gd::DatabaseLock again(path_));  // released with its holder
  EXPECT_THROW(gd::DatabaseLock((dir_ / "missing-dir" / "x.db").string()), std::runtime_error);
}

// The kernel drops the lock of a process killed with SIGKILL: no stale lock, no clean-up needed.
TEST_F(StoreTest, KillNineOfTheHolderReleasesTheLock) {
  int ready[2];
  ASSERT_EQ(::pipe(ready), 0);
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    ::close(ready[0]);
    try {
      gd::DatabaseLock lock(path_);
      char byte = 1;
      if (::write(ready[1], &byte, 1) != 1) ::_exit(3);
      for (;;) ::pause();  // until killed
    } catch (...) {
      ::_exit(4);
    }
  }
  ::close(ready[1]);
  char byte = 0;
  ASSERT_EQ(::read(ready[0], &byte, 1), 1);  // the child holds the lock
  ::close(ready[0]);
  try {
    gd::DatabaseLock mine(path_);
    ADD_FAILURE() << "took the lock a live process holds";
  } catch (const gd::DatabaseLocked& e) {
    EXPECT_NE(std::string(e.what()).find("pid " + std::to_string(child) + " "), std::string::npos) << e.what();
  }
  ::kill(child, SIGKILL);
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  EXPECT_TRUE(WIFSIGNALED(status));
  EXPECT_NO_THROW(gd::DatabaseLock mine(path_));
}
