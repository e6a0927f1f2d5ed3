// Operator control through the API (pause, resume, abort, emergency stop), a run suspended by a
// simulated fault that resumes to completion, and the bearer token: without it every POST is 401
// and nothing moves or is written.
#include <gtest/gtest.h>

#include <chrono>
#include <map>
#include <thread>

#include "e2e.hpp"

namespace gonio::test {
namespace {

std::string run_path(std::int64_t run, const std::string& verb) {
  return "/v1/runs/" + std::to_string(run) + (verb.empty() ? "" : "/" + verb);
}

constexpr double kPausedSpan = 20.0;  // rig seconds

// Polls samples until at least `n` are stored.
void wait_for_samples(SimulatedRig& rig, std::int64_t run, std::size_t n) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (samples(rig, run).size() < n) {
    ASSERT_LT(std::chrono::steady_clock::now(), deadline) << "fewer than " << n << " samples";
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

TEST(GoniodControl, PauseResumeAbortAndEmergencyStop) {
  SimulatedRig rig;
  const std::int64_t run = submit(rig, plan_text("paper.toml"), "paper.toml");
  ASSERT_GT(run, 0);
  wait_for_samples(rig, run, 5);

  auto [st_pause, pause] = rig.post(run_path(run, "pause"), nlohmann::json::object());
  ASSERT_EQ(st_pause, 202) << pause.dump();
  auto paused = rig.wait_for_run_state(run, {"paused"}, 30);
  const auto held = samples(rig, run).size();
  EXPECT_GE(held, 5u);
  // Paused means paused: over kPausedSpan of gonio-sim's rig time (a paper point takes about 1 rig s)
  // no sample is stored and no axis is commanded (its command log, in the same clock).
  const double paused_at = rig.sim_rig_time();
  rig.wait_for_sim_rig_time(paused_at + kPausedSpan, 60);
  const double span_end = rig.sim_rig_time();
  EXPECT_EQ(samples(rig, run).size(), held) << "a sample was stored while paused";
  int commanded = 0;
  for (const auto& row : read_command_log(rig.command_log()))
    commanded += row.rig_time > paused_at && (row.kind == "move" || row.kind == "home");
  EXPECT_EQ(commanded, 0) << "axes commanded between rig time " << paused_at << " and " << span_end;
  EXPECT_EQ(rig.get(run_path(run, "")).second.value("state", ""), "paused");
  auto [st_again, again] = rig.post(run_path(run, "pause"), nlohmann::json::object());
  EXPECT_EQ(st_again, 409) << again.dump();

  auto [st_resume, resume] = rig.post(run_path(run, "resume"), nlohmann::json::object());
  ASSERT_EQ(st_resume, 202) << resume.dump();
  wait_for_samples(rig, run, held + 5);

  // Emergency stop: every axis stops, the run pauses with the reason; resume re-homes.
  auto [st_estop, estop] = rig.post("/v1/estop", nlohmann::json::object());
  ASSERT_EQ(st_estop, 200) << estop.dump();
  EXPECT_TRUE(estop.value("confirmed", false)) << estop.dump();
  auto stopped = rig.wait_for_run_state(run, {"paused"}, 30);
  EXPECT_NE(stopped.at("reason").get<std::string>().find("emergency stop"), std::string::npos) << stopped.dump();
  // The status shows the paused run and why (not "idle"), and that the emergency stop holds.
  nlohmann::json shown;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  do {
    shown = rig.get("/v1/status").second;
    if (shown.value("state", "") == "paused") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // poll interval, not a readiness guess
  } while (std::chrono::steady_clock::now() < deadline);
  EXPECT_EQ(shown.value("state", ""), "paused") << shown.dump();
  EXPECT_EQ(shown.value("run_id", std::int64_t{0}), run) << shown.dump();
  EXPECT_TRUE(shown.value("estopped", false)) << shown.dump();
  EXPECT_NE(shown.value("reason", "").find("emergency stop"), std::string::npos) << shown.dump();
  // gonio-sim logs an "estop" row for every CONTROL = 5 it executes: one for each axis, exactly.
  std::map<std::string, int> estops;
  for (const auto& row : read_command_log(rig.command_log()))
    if (row.kind == "estop") ++estops[row.axis];
  const protocol::Rig config = protocol::load_rig(rig.rig_file());
  EXPECT_EQ(estops.size(), config.axes.size());
  for (const auto& a : config.axes) EXPECT_EQ(estops[a.name], 1) << a.name;
  const auto at_estop = samples(rig, run).size();
  auto [st_r2, r2] = rig.post(run_path(run, "resume"), nlohmann::json::object());
  ASSERT_EQ(st_r2, 202) << r2.dump();
  wait_for_samples(rig, run, at_estop + 3);

  auto [st_abort, abort_body] = rig.post(run_path(run, "abort"), nlohmann::json::object());
  ASSERT_EQ(st_abort, 202) << abort_body.dump();
  auto aborted = rig.wait_for_run_state(run, {"aborted"}, 30);
  const auto final_count = samples(rig, run).size();
  EXPECT_LT(final_count, static_cast<std::size_t>(aborted.at("points").get<std::int64_t>()));
  auto [st_r3, r3] = rig.post(run_path(run, "resume"), nlohmann::json::object());
  EXPECT_EQ(st_r3, 409) << r3.dump();
  std::printf("paused at %zu, estop at %zu, aborted at %zu samples\n", held, at_estop, final_count);
  expect_within_soft_limits(rig);
}

// A stall on the sample axis's 6th move, four times in a row: the engine's three retries are
// exhausted, the run suspends naming the stall, and POST resume finishes it.
TEST(GoniodControl, SuspendedByAStallResumesToCompletion) {
  RigOptions options;
  // The detector arm: it moves at every point (the sample axis stays at normal incidence).
  options.faults_toml = "[[fault]]\nkind = \"axis.stall\"\nunit = 2\nafter = 5\ncount = 4\n";
  SimulatedRig rig(options);
  const std::int64_t run = submit(rig, plan_text("quick-normal.toml"), "quick-normal.toml");
  ASSERT_GT(run, 0);
  auto suspended = rig.wait_for_run_state(run, {"suspended", "completed", "failed"}, 60);
  ASSERT_EQ(suspended.at("state"), "suspended") << suspended.dump();
  const std::string reason = suspended.at("reason").get<std::string>();
  EXPECT_NE(reason.find("stall"), std::string::npos) << reason;
  EXPECT_NE(reason.find("retries"), std::string::npos) << reason;
  auto [st, resume] = rig.post(run_path(run, "resume"), nlohmann::json::object());
  ASSERT_EQ(st, 202) << resume.dump();
  auto done = rig.wait_for_run_state(run, {"completed", "suspended", "failed"}, 60);
  ASSERT_EQ(done.at("state"), "completed") << done.dump();
  const auto list = samples(rig, run);
  EXPECT_EQ(static_cast<std::int64_t>(list.size()), done.at("points").get<std::int64_t>());
  std::printf("suspended: %s\n", reason.c_str());
  expect_within_soft_limits(rig);
}

TEST(GoniodControl, WithoutTheTokenEveryPostIs401AndNothingHappens) {
  SimulatedRig rig;
  const auto plan = plan_text("quick-normal.toml");
  const std::vector<std::pair<std::string, nlohmann::json>> posts = {
      {"/v1/runs", {{"plan_toml", plan}}},
      {"/v1/runs", {{"plan_toml", plan}, {"dry_run", true}}},
      {"/v1/runs/1/pause", nlohmann::json::object()},
      {"/v1/runs/1/resume", nlohmann::json::object()},
      {"/v1/runs/1/abort", nlohmann::json::object()},
      {"/v1/estop", nlohmann::json::object()}};
  for (const auto& [path, body] : posts) {
    auto [status, answer] = rig.post(path, body, false);
    EXPECT_EQ(status, 401) << path << ": " << answer.dump();
  }
  auto [st_runs, runs] = rig.get("/v1/runs");
  ASSERT_EQ(st_runs, 200);
  EXPECT_TRUE(runs.dump().find("\"id\"") == std::string::npos) << "a run was created: " << runs.dump();
  auto [st_status, status] = rig.get("/v1/status");
  EXPECT_EQ(status.value("estopped", false), false) << status.dump();
  EXPECT_EQ(move_count(rig), 0) << "something moved";
}

}  // namespace
}  // namespace gonio::test
