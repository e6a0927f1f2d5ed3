// The emergency stop's own path (issue 12): it is taken with any body or none, it never waits for
// an HTTP worker (live streams hold theirs), a fit, or a failing Modbus link's retries, it reaches
// every axis, nothing moves after it, and the reply says per axis what the controller confirmed.
// Each stop is checked against gonio-sim's own record (the command log, on its rig clock, which
// this process reads through the ready line's clock_start_ns). The bounds are generous (they prove
// the stop did not wait for a worker, a fit or a retry loop: before this path it waited 22.6 s
// behind 8 streams and 0.65-1.2 s behind a failing link); bench/bench_estop_daemon.cpp measures.
#include <gtest/gtest.h>

#include <chrono>
#include <future>
#include <regex>
#include <thread>

#include "e2e.hpp"
#include "estop_probe.hpp"
#include "run_command.hpp"

namespace gonio::test {
namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

int port_of(const SimulatedRig& rig) {
  const std::string url = rig.url();
  return std::atoi(url.c_str() + url.rfind(':') + 1);
}

// Waits until the run has stored at least `n` samples (it is moving between points then).
void wait_for_samples(SimulatedRig& rig, std::int64_t run, std::size_t n) {
  const auto deadline = Clock::now() + std::chrono::seconds(120);
  while (samples(rig, run).size() < n) {
    ASSERT_LT(Clock::now(), deadline) << "fewer than " << n << " samples";
    std::this_thread::sleep_for(std::chrono::milliseconds(10));  // polling the API
  }
}

void expect_stopped_everything(const EstopAudit& a, const char* what) {
  SCOPED_TRACE(what);
  EXPECT_EQ(a.status, 200) << a.reply.dump();
  EXPECT_TRUE(a.reply.value("confirmed", false)) << a.reply.dump();
  EXPECT_TRUE(a.every_axis) << "the command log shows an estop for " << a.stop_rig.size() << " axes";
  EXPECT_EQ(a.commands_after, 0) << "an axis was commanded after the emergency stop";
  ASSERT_TRUE(a.reply.contains("axes")) << a.reply.dump();
  for (const auto& axis : a.reply["axes"]) EXPECT_TRUE(axis.value("confirmed", false)) << axis.dump();
}

TEST(EstopPaths, AcceptedWithAnyBodyOrNone) {
  SimulatedRig rig;
  const std::int64_t run = submit(rig, plan_text("paper.toml"), "paper.toml");
  ASSERT_GT(run, 0);
  wait_for_samples(rig, run, 3);
  // What curl -d, a form, a panic button or a broken client may send: every one stops the rig.
  const std::string junk(200 * 1024, '\x07');
  const std::vector<std::tuple<const char*, std::string, std::string>> bodies = {
      {"no body", "", ""},
      {"text/plain", "stop now", "text/plain"},
      {"a form (curl -d)", "reason=panic&who=me", "application/x-www-form-urlencoded"},
      {"200 kB of binary", junk, "application/octet-stream"},
      {"broken JSON", "{\"why\":", "application/json"},
  };
  for (const auto& [what, body, type] : bodies) {
    const EstopAudit a = estop_and_audit(rig, body, type);
    expect_stopped_everything(a, what);
  }
  const json stopped = rig.wait_for_run_state(run, {"paused"}, 30);
  EXPECT_NE(stopped.value("reason", "").find("emergency stop"), std::string::npos) << stopped.dump();
  // The connection a body was left unread on is closed; the next request on a new one is served.
  EXPECT_EQ(rig.get("/v1/status").first, 200);
}

TEST(EstopPaths, LiveStreamsDoNotDelayIt) {
  RigOptions options;
  options.time_scale = 5;  // long moves: the stop lands inside one
  SimulatedRig rig(options);
  const std::int64_t run = submit(rig, plan_text("paper.toml"), "paper.toml");
  ASSERT_GT(run, 0);
  wait_for_samples(rig, run, 2);
  // goniod's cap on live streams is 32 (ApiOptions): all 32 are served, the 33rd is told why.
  LiveStreams streams(port_of(rig), 33);
  int served = 0, refused = 0;
  for (int s : streams.statuses()) {
    if (s == 200) ++served;
    if (s == 503) ++refused;
  }
  EXPECT_EQ(served, 32);
  EXPECT_EQ(refused, 1);
  const EstopAudit a = estop_and_audit(rig);
  expect_stopped_everything(a, "with 32 live streams");
  EXPECT_LT(a.latency_wall(), 1.0 * timing_slowdown()) << "request to the last axis's stop, wall seconds";
  EXPECT_EQ(streams.open_streams(), 32) << "a stream was dropped by the emergency stop";
  RecordProperty("latency_ms", std::to_string(a.latency_wall() * 1000));
}

TEST(EstopPaths, AFitRunningAlongsideDoesNotDelayIt) {
  SimulatedRig rig;
  const std::int64_t done = submit(rig, plan_text("quick-normal.toml"), "quick-normal.toml");
  rig.wait_for_run_state(done, {"completed"}, 120);
  const std::int64_t run = submit(rig, plan_text("paper.toml"), "paper.toml");
  wait_for_samples(rig, run, 2);
  // Fits of the finished run keep the fitter (and a CPU) busy while the stop comes.
  std::vector<std::future<std::pair<int, json>>> fits;
  for (int k = 0; k < 3; ++k)
    fits.push_back(std::async(std::launch::async, [&] {
      return rig.post("/v1/runs/" + std::to_string(done) + "/fits", json{{"models", {"ggx", "beckmann", "phong"}}});
    }));
  const EstopAudit a = estop_and_audit(rig);
  expect_stopped_everything(a, "during fits");
  EXPECT_LT(a.latency_wall(), 1.0 * timing_slowdown());
  for (auto& f : fits) EXPECT_LT(f.get().first, 300);
}

// The detector arm on a controller of its own (a second Modbus TCP link), the sample axis's link
// dead from its 60th request on: every request to it times out and is retried with backoff.
TEST(EstopPaths, AFailingLinkDelaysNeitherTheOtherAxisNorTheAnswer) {
  const std::string dir = ::testing::TempDir();
  RigOptions options;
  options.base_rig = two_link_rig(dir);
  options.faults_toml = "[[fault]]\nkind = \"modbus.timeout\"\nunit = 1\nafter = 60\ncount = 1000000\n";
  SimulatedRig rig(options);
  ASSERT_EQ(rig.sim_ready().at("modbus_tcp").size(), 2u) << rig.sim_ready().dump();
  const std::int64_t run = submit(rig, plan_text("paper.toml"), "paper.toml");
  ASSERT_GT(run, 0);
  // The first point retried because the sample axis stopped answering: its link is in retries.
  const auto deadline = Clock::now() + std::chrono::seconds(60);
  bool retrying = false;
  while (!retrying) {
    ASSERT_LT(Clock::now(), deadline) << "the dead link never made goniod retry";
    auto [st, events] = rig.get("/v1/runs/" + std::to_string(run) + "/events");
    for (const auto& e : events.value("events", json::array())) retrying = retrying || e.value("kind", "") == "fault";
    if (!retrying) std::this_thread::sleep_for(std::chrono::milliseconds(10));  // polling the API
  }
  const EstopAudit a = estop_and_audit(rig, "", "", 5);
  // The healthy axis stops at once; the dead one cannot confirm, and the answer says so at once,
  // not after the link's retries, backoffs and reconnects.
  ASSERT_TRUE(a.stop_rig.count("detector")) << "the detector arm got no stop";
  EXPECT_LT((a.stop_rig.at("detector") - a.request_rig) / a.time_scale, 0.5 * timing_slowdown());
  EXPECT_EQ(a.status, 502) << a.reply.dump();
  EXPECT_FALSE(a.reply.value("confirmed", true)) << a.reply.dump();
  EXPECT_LT(a.reply_wall, 0.5 * timing_slowdown()) << "the unconfirmed stop was reported after " << a.reply_wall << " s";
  bool named = false;
  for (const auto& axis : a.reply.value("axes", json::array())) {
    if (axis.value("axis", "") == "sample") {
      EXPECT_FALSE(axis.value("confirmed", true)) << axis.dump();
      EXPECT_NE(axis.value("action", "").find("by hand"), std::string::npos) << axis.dump();
      named = true;
    } else {
      EXPECT_TRUE(axis.value("confirmed", false)) << axis.dump();
    }
  }
  EXPECT_TRUE(named) << a.reply.dump();
  EXPECT_NE(a.reply["error"].value("message", "").find("sample"), std::string::npos) << a.reply.dump();
  EXPECT_EQ(a.commands_after, 0);
  // gonioctl says which axis to stop by hand, and fails.
  const CommandResult ctl = run_command({GONIOCTL_BIN, "estop", "--url", rig.url(), "--token-file", rig.token_file()});
  EXPECT_NE(ctl.exit_code, 0) << ctl.out << ctl.err;
  EXPECT_NE(ctl.err.find("sample"), std::string::npos) << ctl.err;
  EXPECT_NE(ctl.err.find("by hand"), std::string::npos) << ctl.err;
}

}  // namespace
}  // namespace gonio::test
