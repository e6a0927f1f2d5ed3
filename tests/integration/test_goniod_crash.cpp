// kill -9 of goniod at random moments of a sweep (seeded: after a random number of newly stored
// points plus a random delay, so the kill lands in motion, settle, integration or the commit),
// each followed by a restart on the same database: the run ends with exactly the planned points.
#include <gtest/gtest.h>

#include <chrono>
#include <random>
#include <set>
#include <thread>

#include "e2e.hpp"

namespace gonio::test {
namespace {

TEST(GoniodCrash, KillNineAtRandomMomentsKeepsExactlyThePlannedPoints) {
  RigOptions options;
  options.time_scale = 100;
  SimulatedRig rig(options);
  auto [status, body] = rig.post("/v1/runs", {{"plan_toml", plan_text("paper.toml")}, {"plan_name", "paper.toml"}});
  ASSERT_EQ(status, 201) << body.dump();
  const std::int64_t run = body.at("id").get<std::int64_t>();
  const auto points = body.at("plan").at("points").get<std::size_t>();

  std::mt19937 random(20261213);
  std::uniform_int_distribution<int> more_points(1, 20);
  std::uniform_int_distribution<int> delay_ms(0, 60);
  int kills = 0;
  std::size_t stored = 0;
  while (kills < 12) {
    const std::size_t want = stored + static_cast<std::size_t>(more_points(random));
    if (want >= points) break;
    // Wait (by polling the store through the API) until `want` points are stored.
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (stored < want && std::chrono::steady_clock::now() < deadline) {
      stored = samples(rig, run).size();
      if (stored < want) std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    ASSERT_GE(stored, want) << "goniod stopped making progress after kill " << kills;
    std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms(random)));  // the random moment
    rig.kill_goniod();
    ++kills;
    rig.restart_goniod();
    stored = samples(rig, run).size();
  }
  EXPECT_GE(kills, 10);
  const auto done = rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, 120);
  ASSERT_EQ(done.at("state"), "completed") << done.dump();

  const auto list = samples(rig, run);
  EXPECT_EQ(list.size(), points);
  std::set<std::int64_t> seen;
  int retaken = 0;
  for (const auto& s : list) {
    EXPECT_TRUE(seen.insert(s.at("point").get<std::int64_t>()).second) << "point " << s.at("point") << " twice";
    for (const auto& f : s.at("flag_names")) retaken += f == "retaken";
  }
  EXPECT_EQ(seen.size(), points);
  EXPECT_EQ(*seen.begin(), 0);
  EXPECT_EQ(*seen.rbegin(), static_cast<std::int64_t>(points) - 1);
  RecordProperty("kills", kills);
  RecordProperty("retaken", retaken);
  std::printf("%d kills, %zu samples of %zu planned, %d flagged retaken\n", kills, list.size(), points, retaken);
  expect_within_soft_limits(rig);
}

}  // namespace
}  // namespace gonio::test
