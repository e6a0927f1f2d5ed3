// Crashes and lost resources, end to end, on the reliability plan (30 points):
// - the rig "loses power": kill -9 of gonio-sim mid-sweep, restarted on the same ports; goniod
//   suspends naming the unreachable device, resume re-homes and the run ends with the planned points;
// - kill -9 of goniod at 24 seeded moments, half of them the instant goniod's WAL file grows (inside
//   or right after a commit), each followed by a restart on the same database;
// - the database's disk full: RLIMIT_FSIZE set on the running goniod (it ignores SIGXFSZ, so its
//   writes fail with EFBIG), then lifted by restarting it without the limit.
// Each ends with exactly the planned points (SQLite file read read-only), an intact database and
// no command beyond a soft limit in any of gonio-sim's command logs.
#include <gtest/gtest.h>
#include <sqlite3.h>
#include <sys/resource.h>
#include <sys/stat.h>

#include <chrono>
#include <cstdio>
#include <random>
#include <thread>

#include "gonio/daemon/store.hpp"
#include "reliability.hpp"

namespace gonio::test::reliability {
namespace {

std::string plan() {
  return read_text_file(std::string(GONIO_SOURCE_DIR) + "/tests/reliability/reliability-plan.toml");
}

std::int64_t submit(SimulatedRig& rig) {
  auto [status, body] = rig.post("/v1/runs", {{"plan_toml", plan()}, {"plan_name", "reliability"}});
  if (status != 201) throw std::runtime_error("plan refused: " + body.dump());
  return body.at("id").get<std::int64_t>();
}

std::size_t stored_count(const SimulatedRig& rig, std::int64_t run) {
  auto [status, body] = rig.get("/v1/runs/" + std::to_string(run) + "/samples");
  return status == 200 ? body.at("samples").size() : 0;
}

// Polls the API (the only way to see progress from outside) until `n` samples are stored.
bool wait_for_stored(const SimulatedRig& rig, std::int64_t run, std::size_t n, double timeout_s) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  while (stored_count(rig, run) < n) {
    if (std::chrono::steady_clock::now() > deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return true;
}

std::string integrity(const std::string& db) {
  sqlite3* handle = nullptr;
  std::string out = "cannot open";
  if (sqlite3_open_v2(db.c_str(), &handle, SQLITE_OPEN_READONLY, nullptr) == SQLITE_OK) {
    sqlite3_stmt* stmt = nullptr;
    if (sqlite3_prepare_v2(handle, "PRAGMA integrity_check", -1, &stmt, nullptr) == SQLITE_OK &&
        sqlite3_step(stmt) == SQLITE_ROW)
      out = reinterpret_cast<const char*>(sqlite3_column_text(stmt, 0));
    sqlite3_finalize(stmt);
  }
  sqlite3_close(handle);
  return out;
}

void expect_exactly_the_plan(const StoredRun& stored) {
  const auto problems = sample_set_problems(stored);
  EXPECT_TRUE(problems.empty()) << problems.size() << " problems, first: " << problems.front();
  EXPECT_EQ(static_cast<std::int64_t>(stored.samples.size()), stored.planned);
}

void expect_within_soft_limits(const SimulatedRig& rig) {
  int moves = 0;
  const auto bad = soft_limit_violations(rig, &moves);
  EXPECT_TRUE(bad.empty()) << bad.size() << " targets beyond a soft limit, first: " << bad.front();
  EXPECT_GT(moves, 0);
}

std::string summary(const StoredRun& stored) {
  std::map<std::string, int> seen;
  for (const StoredSample& s : stored.samples)
    if (s.flags) ++seen[flag_names(s.flags)];
  std::string out;
  for (const auto& [name, n] : seen) out += name + " x" + std::to_string(n) + " ";
  return out;
}

struct PowerLoss {
  std::vector<std::string> reasons;  // the first suspension's, then one per further suspension
  std::vector<CommandLogRow> after_power;  // the restarted controller's command log
};

// gonio-sim killed after a seeded number of stored samples and restarted on its ports; the run is
// resumed (up to `max_resumes` times) until it completes. Checks what must hold in every case.
PowerLoss lose_power(int max_resumes) {
  const std::uint64_t seed = 8101;
  std::mt19937_64 random(seed);
  const auto at = static_cast<std::size_t>(std::uniform_int_distribution<int>(4, 18)(random));
  SCOPED_TRACE("seed " + std::to_string(seed) + ": gonio-sim killed after " + std::to_string(at) + " samples");
  RigOptions options;
  options.time_scale = 100;  // slower than the scenarios: the kill must land before the end
  SimulatedRig rig(options);
  const std::int64_t run = submit(rig);
  PowerLoss out;
  if (!wait_for_stored(rig, run, at, 60)) {
    ADD_FAILURE() << "no progress before the kill";
    return out;
  }
  rig.kill_sim();

  // goniod's link gives up after its retries and reconnects; the engine's retries fail too: the
  // run suspends with a reason that names the unreachable link.
  const auto suspended = rig.wait_for_run_state(run, {"suspended", "completed", "failed"}, 60);
  EXPECT_EQ(suspended.at("state"), "suspended") << suspended.dump();
  const std::string reason = suspended.value("reason", "");
  EXPECT_TRUE(reason.find("link is down") != std::string::npos || reason.find("reach") != std::string::npos ||
              reason.find("connect") != std::string::npos)
      << "the reason does not say the device is unreachable: " << reason;
  const std::size_t before = stored_count(rig, run);
  out.reasons.push_back(reason);

  rig.restart_sim();  // power back: same ports, axes not homed
  EXPECT_EQ(drive_to_end(rig, run, max_resumes, 60, out.reasons), "completed");
  const auto logs = rig.command_logs();
  EXPECT_EQ(logs.size(), 2u);
  if (logs.size() == 2) out.after_power = read_command_log(logs[1]);
  expect_within_soft_limits(rig);
  rig.stop();
  const StoredRun stored = read_run(rig.db_file(), run);
  EXPECT_EQ(stored.state, "completed");
  expect_exactly_the_plan(stored);
  EXPECT_EQ(integrity(rig.db_file()), "ok");
  std::string first_commands;
  for (std::size_t i = 0; i < out.after_power.size() && i < 4; ++i) first_commands += out.after_power[i].kind + " ";
  std::printf("RESULT rig_power_loss seed %llu: killed after %zu samples, %zu stored at the suspension, "
              "%zu suspensions, %zu/%lld samples, flags: %s; restarted rig's first commands: %s\n",
              static_cast<unsigned long long>(seed), at, before, out.reasons.size(), stored.samples.size(),
              static_cast<long long>(stored.planned), summary(stored).c_str(), first_commands.c_str());
  for (const std::string& r : out.reasons) std::printf("  suspended: %s\n", r.c_str());
  return out;
}

TEST(ReliabilityPowerLoss, KillNineOfGonioSimSuspendsAndResumesToExactlyThePlannedPoints) {
  const PowerLoss p = lose_power(5);
  EXPECT_FALSE(p.after_power.empty()) << "nothing was commanded after the power came back";
}

// After the rig lost power, goniod trusts neither the controllers' configuration nor their
// positions: the resume reconnects, reconfigures and homes every axis before the first move, and
// the stale instrument connections cost no further suspension.
TEST(ReliabilityPowerLoss, ResumeRehomesBeforeTheFirstMoveAndOneResumeIsEnough) {
  const PowerLoss p = lose_power(5);
  std::size_t homes = 0;
  for (const CommandLogRow& row : p.after_power) {
    if (row.kind == "move") break;
    homes += row.kind == "home";
  }
  EXPECT_GE(homes, 2u) << "an axis moved on the restarted rig before every axis was homed";
  // reasons: the suspension seen at the kill, then the same one seen (and resumed) by drive_to_end.
  EXPECT_EQ(p.reasons.size(), 2u) << "more than one resume was needed once the rig was back";
}

off_t file_size(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) == 0 ? st.st_size : -1;
}

// Complements tests/integration/test_goniod_crash.cpp (12 kills after stored points plus a delay):
// 24 kills, every other one the instant the WAL file changes size, i.e. while SQLite writes a
// transaction's frames (a sample commit or an event append).
TEST(ReliabilityCrash, KillNineAtTwentyFourSeededMomentsIncludingInsideCommits) {
  const std::uint64_t seed = 8202;
  std::mt19937_64 random(seed);
  std::uniform_int_distribution<int> more_points(0, 1);
  std::uniform_int_distribution<int> delay_us(0, 20000);
  RigOptions options;
  options.time_scale = 50;  // ~0.15 s of wall time per point: room for 24 kills in 30 points
  SimulatedRig rig(options);
  const std::int64_t run = submit(rig);
  const std::string wal = rig.db_file() + "-wal";
  int kills = 0, in_commit = 0;
  std::size_t stored = 0;
  std::vector<std::string> moments, suspensions;
  while (kills < 24) {
    const std::size_t want = stored + static_cast<std::size_t>(more_points(random));
    if (want >= 29) break;  // leave the last point to finish
    // A restart may find the rig mid-fault (a kill during homing leaves a controller busy): a
    // suspension with its reason is resumed, as an operator would.
    auto progress_deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (!wait_for_stored(rig, run, want, 0.5)) {
      auto [status, body] = rig.get("/v1/runs/" + std::to_string(run));
      if (status == 200 && body.value("state", "") == "suspended") {
        suspensions.push_back(body.value("reason", ""));
        EXPECT_FALSE(suspensions.back().empty());
        rig.post("/v1/runs/" + std::to_string(run) + "/resume", nlohmann::json::object());
      }
      ASSERT_LT(std::chrono::steady_clock::now(), progress_deadline)
          << "no progress after kill " << kills << "; run: " << body.dump() << "; goniod log:\n"
          << read_text_file(rig.goniod_log()).substr(0, 4000);
    }
    if (kills % 2 == 1) {
      // Busy-poll the WAL's size (no sleep: the write lasts microseconds to milliseconds).
      const off_t size = file_size(wal);
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
      while (file_size(wal) == size && std::chrono::steady_clock::now() < deadline) {
      }
      ++in_commit;
      moments.push_back("wal-grew@" + std::to_string(want));
    } else {
      const int us = delay_us(random);
      std::this_thread::sleep_for(std::chrono::microseconds(us));  // the random moment itself
      moments.push_back(std::to_string(want) + "+" + std::to_string(us) + "us");
    }
    rig.kill_goniod();
    ++kills;
    rig.restart_goniod();
    stored = stored_count(rig, run);
  }
  SCOPED_TRACE("seed " + std::to_string(seed));
  EXPECT_GE(kills, 20);
  EXPECT_GE(in_commit, 10);
  std::vector<std::string> reasons = suspensions;
  ASSERT_EQ(drive_to_end(rig, run, 3, 90, reasons), "completed");
  expect_within_soft_limits(rig);
  rig.stop();
  const StoredRun stored_run = read_run(rig.db_file(), run);
  expect_exactly_the_plan(stored_run);
  EXPECT_EQ(integrity(rig.db_file()), "ok");
  int retaken = 0;
  for (const StoredSample& s : stored_run.samples) retaken += (s.flags & daemon::kFlagRetaken) != 0;
  EXPECT_GT(retaken, 0) << "no sample re-taken after a kill is flagged retaken";
  std::string list;
  for (const auto& m : moments) list += m + " ";
  for (const auto& r : reasons) list += "\n  suspended: " + r;
  std::printf("RESULT goniod_kill9 seed %llu: %d kills (%d at a WAL write), %zu resumes, %zu/%lld samples, "
              "flags: %s\n  moments: %s\n",
              static_cast<unsigned long long>(seed), kills, in_commit, reasons.size(), stored_run.samples.size(),
              static_cast<long long>(stored_run.planned), summary(stored_run).c_str(), list.c_str());
}

// goniod started through a shell that ignores SIGXFSZ (inherited across exec), so a write past
// RLIMIT_FSIZE fails with EFBIG instead of killing it: SQLite sees a failed write, as on a full disk.
std::vector<std::string> ignore_sigxfsz() { return {"/bin/sh", "-c", "trap '' XFSZ; exec \"$@\"", "sh"}; }

// Sets goniod's file-size limit to one byte past its largest file in the folder: the next write
// that grows the database or its WAL fails.
void fill_the_disk(SimulatedRig& rig) {
  off_t largest = 0;
  for (const std::string& f : {rig.db_file(), rig.db_file() + "-wal", rig.db_file() + "-shm", rig.goniod_log()})
    largest = std::max(largest, file_size(f));
  struct rlimit limit {};
  limit.rlim_cur = static_cast<rlim_t>(largest) + 1;
  limit.rlim_max = RLIM_INFINITY;
  if (::prlimit(rig.goniod_pid(), RLIMIT_FSIZE, &limit, nullptr) != 0)
    throw std::runtime_error("prlimit on goniod failed");
}

struct DiskFullStart {
  std::int64_t run = 0;
  std::size_t stored_before = 0;
};

DiskFullStart start_and_fill(SimulatedRig& rig) {
  DiskFullStart s;
  s.run = submit(rig);
  if (!wait_for_stored(rig, s.run, 8, 60)) throw std::runtime_error("no progress before the disk filled");
  fill_the_disk(rig);
  s.stored_before = stored_count(rig, s.run);
  return s;
}

TEST(ReliabilityDiskFull, AfterTheLimitIsLiftedTheRunEndsWithExactlyThePlannedPoints) {
  RigOptions options;
  options.time_scale = 100;
  options.goniod_wrapper = ignore_sigxfsz();
  SimulatedRig rig(options);
  const DiskFullStart start = start_and_fill(rig);
  // Whatever goniod does with the failed writes (see the disabled test below), it stores nothing
  // more: wait until it stops or its run leaves `running`.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  std::string state = "running";
  while (rig.goniod_running() && state == "running" && std::chrono::steady_clock::now() < deadline) {
    auto [status, body] = rig.get("/v1/runs/" + std::to_string(start.run));
    if (status == 200) state = body.at("state").get<std::string>();
    // A goniod that cannot write the state either holds the run suspended in memory (status).
    auto [st_status, status_body] = rig.get("/v1/status");
    if (st_status == 200 && status_body.value("state", "") == "suspended") state = "suspended (held)";
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  const bool died = !rig.goniod_running();
  ASSERT_TRUE(died || state != "running") << "goniod kept running the run on a full disk";
  ASSERT_NE(state, "completed") << "the run completed although its writes fail";

  rig.set_goniod_wrapper({});
  rig.restart_goniod();  // the limit lifted: a fresh goniod on the same database
  std::vector<std::string> reasons;
  ASSERT_EQ(drive_to_end(rig, start.run, 3, 60, reasons), "completed");
  expect_within_soft_limits(rig);
  rig.stop();
  const StoredRun stored = read_run(rig.db_file(), start.run);
  expect_exactly_the_plan(stored);  // nothing half-stored, nothing twice
  EXPECT_EQ(integrity(rig.db_file()), "ok");
  std::printf("RESULT disk_full: %zu stored when the limit was set, goniod %s, %zu resumes, %zu/%lld samples, "
              "flags: %s\n",
              start.stored_before, died ? "died" : ("left the run " + state).c_str(), reasons.size(),
              stored.samples.size(), static_cast<long long>(stored.planned), summary(stored).c_str());
}

// A full disk mid-run: the sample commit fails, and so would the suspension's own state write;
// goniod holds the run suspended in memory with a reason naming the database, and keeps serving.
TEST(ReliabilityDiskFull, SuspendsNamingTheDatabaseAndKeepsServing) {
  RigOptions options;
  options.time_scale = 100;
  options.goniod_wrapper = ignore_sigxfsz();
  SimulatedRig rig(options);
  const DiskFullStart start = start_and_fill(rig);
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  nlohmann::json status_body;
  while (std::chrono::steady_clock::now() < deadline) {
    ASSERT_TRUE(rig.goniod_running()) << "goniod died on the full disk";
    auto [status, body] = rig.get("/v1/status");
    if (status == 200 && body.value("state", "") == "suspended") {
      status_body = body;
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ASSERT_FALSE(status_body.is_null()) << "goniod never showed the run suspended";
  const std::string reason = status_body.value("reason", "");
  EXPECT_NE(reason.find("store"), std::string::npos) << reason;
  EXPECT_NE(reason.find("disk"), std::string::npos) << reason;
  // Lifted on the running goniod: the state it could not write goes to the database on resume.
  struct rlimit unlimited {RLIM_INFINITY, RLIM_INFINITY};
  ASSERT_EQ(::prlimit(rig.goniod_pid(), RLIMIT_FSIZE, &unlimited, nullptr), 0);
  std::vector<std::string> reasons;
  auto [st, body] = rig.post("/v1/runs/" + std::to_string(start.run) + "/resume", nlohmann::json::object());
  ASSERT_EQ(st, 202) << body.dump();
  ASSERT_EQ(drive_to_end(rig, start.run, 3, 60, reasons), "completed");
  rig.stop();
  expect_exactly_the_plan(read_run(rig.db_file(), start.run));
}

}  // namespace
}  // namespace gonio::test::reliability
