// Run states as one table of transitions, each a compare-and-set in the store (issue 12): an abort
// that races the start of a run is never measured and never overwritten by `completed`; a command
// in the wrong state is refused with the state it found; and a follower of a run (gonioctl run
// --follow, the live stream) never hangs and never misses an event, with fits running alongside.
#include <gtest/gtest.h>

#include <httplib.h>

#include <chrono>
#include <future>
#include <set>
#include <thread>

#include "e2e.hpp"
#include "run_command.hpp"

namespace gonio::test {
namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

std::string run_path(std::int64_t run, const std::string& verb = "") {
  return "/v1/runs/" + std::to_string(run) + (verb.empty() ? "" : "/" + verb);
}

TEST(RunStates, AnAbortRacingTheStartIsNeverMeasuredNorOverwritten) {
  SimulatedRig rig;
  const std::string plan = plan_text("quick-normal.toml");
  std::vector<std::int64_t> runs;
  std::map<std::string, int> was;  // the state each abort found
  for (int k = 0; k < 100; ++k) {
    const std::int64_t run = submit(rig, plan, "quick-normal.toml");
    ASSERT_GT(run, 0);
    auto [status, reply] = rig.post(run_path(run, "abort"), json::object());
    ASSERT_EQ(status, 202) << reply.dump();
    ++was[reply.value("was", "?")];
    runs.push_back(run);
  }
  // Every run ends aborted, with nothing measured: the worker's start lost the race (queued ->
  // aborted first) or its first commit found the run no longer running.
  for (std::int64_t run : runs) {
    const json r = rig.wait_for_run_state(run, {"aborted", "completed", "failed", "suspended"}, 60);
    EXPECT_EQ(r.value("state", ""), "aborted") << r.dump();
    EXPECT_EQ(r.value("samples", -1), 0) << "run " << run << " was measured after its abort";
  }
  for (const auto& [state, n] : was) RecordProperty("abort_found_" + state, n);
  EXPECT_EQ(was["queued"] + was["running"], 100) << "an abort found another state";
  // The worker is free again: a run submitted now completes.
  const std::int64_t last = submit(rig, plan, "quick-normal.toml");
  EXPECT_EQ(rig.wait_for_run_state(last, {"completed", "suspended", "failed"}, 120).value("state", ""), "completed");
}

TEST(RunStates, ACommandInTheWrongStateIsRefusedWithTheStateFound) {
  SimulatedRig rig;
  const std::int64_t run = submit(rig, plan_text("quick-normal.toml"), "quick-normal.toml");
  rig.wait_for_run_state(run, {"completed"}, 120);
  for (const char* verb : {"pause", "resume", "abort"}) {
    SCOPED_TRACE(verb);
    auto [status, reply] = rig.post(run_path(run, verb), json::object());
    EXPECT_EQ(status, 409) << reply.dump();
    EXPECT_EQ(reply["error"].value("state", ""), "completed") << reply.dump();
    EXPECT_NE(reply["error"].value("message", "").find("is completed"), std::string::npos) << reply.dump();
  }
  EXPECT_EQ(rig.get(run_path(run)).second.value("state", ""), "completed");
  // No such run: 404, not a state.
  auto [status, reply] = rig.post(run_path(run + 100, "pause"), json::object());
  EXPECT_EQ(status, 404) << reply.dump();
}

// A live stream read in the test process from the first event on: the ids it was sent.
class StreamReader {
 public:
  explicit StreamReader(const SimulatedRig& rig) {
    const std::string url = rig.url();
    port_ = std::atoi(url.c_str() + url.rfind(':') + 1);
    thread_ = std::thread([this] {
      httplib::Client client("127.0.0.1", port_);
      client.set_read_timeout(5, 0);
      std::string buffer;
      while (!stop_) {
        client.Get("/v1/events?after=" + std::to_string(last_), [&](const char* data, size_t n) {
          buffer.append(data, n);
          for (auto end = buffer.find("\n\n"); end != std::string::npos; end = buffer.find("\n\n")) {
            const std::string frame = buffer.substr(0, end);
            buffer.erase(0, end + 2);
            const auto at = frame.find("id: ");
            if (at == std::string::npos) continue;
            const std::int64_t id = std::atoll(frame.c_str() + at + 4);
            std::lock_guard lock(mutex_);
            ids_.push_back(id);
            last_ = id;
          }
          return !stop_.load();
        });
      }
    });
  }
  ~StreamReader() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
  }
  std::vector<std::int64_t> ids() {
    std::lock_guard lock(mutex_);
    return ids_;
  }

 private:
  int port_ = 0;
  std::atomic<bool> stop_{false};
  std::atomic<std::int64_t> last_{0};
  std::mutex mutex_;
  std::vector<std::int64_t> ids_;
  std::thread thread_;
};

TEST(RunStates, TwoHundredFollowedRunsNeverHangNorMissAnEvent) {
  RigOptions options;
  options.time_scale = 1000;
  SimulatedRig rig(options);
  // A short plan that asks for a fit when it completes: the fitter runs beside the next runs.
  const std::string plan = R"([plan]
name = "tiny"
[sweep]
incidences = [0.0]
sides = ["transmission"]
[[sweep.outgoing]]
side = "transmission"
from = 0.0
to = 20.0
step = 5.0
[acquisition]
integration = 0.05
[fit]
models = ["ggx"]
)";
  const std::string plan_file = rig.dir() + "/tiny.toml";
  write_text_file(plan_file, plan);
  StreamReader everything(rig);
  // 4 x 50 runs; under ThreadSanitizer (timing_slowdown() > 1) 4 x 10: the same check, in its time.
  constexpr int kFollowers = 4;
  const int kEach = timing_slowdown() > 1 ? 10 : 50;
  std::vector<std::future<std::vector<std::pair<std::int64_t, std::vector<std::int64_t>>>>> followers;
  for (int f = 0; f < kFollowers; ++f)
    followers.push_back(std::async(std::launch::async, [&] {
      std::vector<std::pair<std::int64_t, std::vector<std::int64_t>>> seen;  // run, event ids
      for (int k = 0; k < kEach; ++k) {
        // --json: every event of the run as one line, then the run itself.
        const CommandResult r = run_command({"/usr/bin/timeout", "-s", "KILL", std::to_string(60 * timing_slowdown()), GONIOCTL_BIN,
                                             "run", plan_file, "--follow", "--json", "--url", rig.url(), "--token-file",
                                             rig.token_file()});
        std::vector<std::int64_t> ids;
        std::int64_t run = 0;
        std::size_t start = 0;
        std::string last_line;
        while (start < r.out.size()) {
          const auto end = r.out.find('\n', start);
          const std::string line = r.out.substr(start, end - start);
          start = end == std::string::npos ? r.out.size() : end + 1;
          const json j = json::parse(line, nullptr, false);
          if (!j.is_object()) continue;
          if (j.contains("kind")) ids.push_back(j.value("id", std::int64_t{0}));
          else run = j.value("id", std::int64_t{0});
          last_line = line;
        }
        EXPECT_EQ(r.exit_code, 0) << "gonioctl hung or failed (137: killed after 60 s): " << r.err;
        EXPECT_NE(last_line.find("\"completed\""), std::string::npos) << last_line;
        seen.emplace_back(run, ids);
      }
      return seen;
    }));
  std::set<std::int64_t> runs;
  std::map<std::int64_t, std::vector<std::int64_t>> followed;
  for (auto& f : followers)
    for (auto& [run, ids] : f.get()) {
      runs.insert(run);
      followed[run] = ids;
    }
  ASSERT_EQ(runs.size(), static_cast<std::size_t>(kFollowers * kEach));
  RecordProperty("followed_runs", static_cast<int>(runs.size()));
  // Each follower saw every event of its run the store has, up to the run's end (the fit's come after).
  for (std::int64_t run : runs) {
    SCOPED_TRACE("run " + std::to_string(run));
    std::vector<std::int64_t> stored;
    for (const auto& e : rig.get(run_path(run, "events")).second.value("events", json::array())) {
      stored.push_back(e.value("id", std::int64_t{0}));
      if (e.value("kind", "") == "state" && e["data"].value("state", "") == "completed") break;
    }
    EXPECT_EQ(followed[run], stored);
  }
  // And the live stream, read from the first event on through 200 runs, fits and reconnects,
  // has every stored id exactly once, in order.
  const auto deadline = Clock::now() + std::chrono::seconds(30);
  std::int64_t newest = 0;
  for (std::int64_t run : runs)
    for (const auto& e : rig.get(run_path(run, "events")).second.value("events", json::array()))
      newest = std::max(newest, e.value("id", std::int64_t{0}));
  while ((everything.ids().empty() || everything.ids().back() < newest) && Clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // polling what the reader got
  const auto ids = everything.ids();
  ASSERT_FALSE(ids.empty());
  for (std::size_t k = 1; k < ids.size(); ++k) ASSERT_EQ(ids[k], ids[k - 1] + 1) << "a gap or a repeat at " << k;
  EXPECT_EQ(ids.front(), 1);
  EXPECT_GE(ids.back(), newest);
}

}  // namespace
}  // namespace gonio::test
