// The emergency stop through the whole daemon (issue 12): from POST /v1/estop to the last axis's
// stop command on the wire, as gonio-sim records it on its rig clock (tests/support
// estop_probe.hpp), while the paper's sweep runs: on a healthy rig, with 32 live event streams
// open, with one Modbus link losing half its replies or half its request frames (the detector arm
// on a link of its own), and while fits run. Each row is the median and the largest of several stops; between two stops
// the run is resumed (goniod re-homes) and a point is measured again, so every stop lands on moving
// axes. Aim: <= 50 ms in every case. Usage: bench_estop_daemon [--stops N] (default 5).
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <cstring>
#include <future>
#include <string>
#include <thread>
#include <vector>

#include "estop_probe.hpp"
#include "rig_harness.hpp"

namespace {

using gonio::test::EstopAudit;
using gonio::test::LiveStreams;
using gonio::test::RigOptions;
using gonio::test::SimulatedRig;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

constexpr double kAimSeconds = 0.050;

std::string plan(const char* name) {
  return gonio::test::read_text_file(std::string(GONIO_SOURCE_DIR) + "/plans/" + name);
}

std::int64_t submit(SimulatedRig& rig, const std::string& text) {
  auto [status, body] = rig.post("/v1/runs", {{"plan_toml", text}, {"plan_name", "paper.toml"}});
  if (status != 201) throw std::runtime_error("submit refused: " + body.dump());
  return body.at("id").get<std::int64_t>();
}

std::size_t sample_count(SimulatedRig& rig, std::int64_t run) {
  return rig.get("/v1/runs/" + std::to_string(run)).second.value("samples", std::size_t{0});
}

// Resumes the run until it measures again (a run suspended by the dropping link is resumed too).
void measure_again(SimulatedRig& rig, std::int64_t run) {
  const std::size_t before = sample_count(rig, run);
  const auto deadline = Clock::now() + std::chrono::seconds(120);
  while (sample_count(rig, run) <= before) {
    if (Clock::now() > deadline) throw std::runtime_error("the run measured nothing after a resume");
    const std::string state = rig.get("/v1/runs/" + std::to_string(run)).second.value("state", "");
    if (state == "paused" || state == "suspended") rig.post("/v1/runs/" + std::to_string(run) + "/resume", json::object());
    if (state == "completed" || state == "aborted" || state == "failed") throw std::runtime_error("the run ended: " + state);
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // polling the API
  }
}

struct Row {
  std::string what;
  std::vector<double> latencies;  // seconds
  int unconfirmed = 0;
};

void print(const Row& r) {
  std::vector<double> v = r.latencies;
  std::sort(v.begin(), v.end());
  const double median = v.empty() ? 0 : v[v.size() / 2];
  const double worst = v.empty() ? 0 : v.back();
  std::string figure = "median " + std::to_string(median * 1e3).substr(0, 6) + " ms, max " +
                       std::to_string(worst * 1e3).substr(0, 6) + " ms (" + std::to_string(v.size()) + " stops";
  if (r.unconfirmed) figure += ", " + std::to_string(r.unconfirmed) + " with an axis not stopped at all";
  figure += ")";
  std::printf("| estop: request to the last axis's stop on the wire, %s | %s | <= 50 ms | %s |\n", r.what.c_str(),
              figure.c_str(), !v.empty() && worst <= kAimSeconds ? "PASS" : "MISS");
  std::fflush(stdout);
}

Row measure(const std::string& what, SimulatedRig& rig, int stops, const std::function<void()>& before_each = {}) {
  Row row{what, {}, 0};
  const std::int64_t run = submit(rig, plan("paper.toml"));
  measure_again(rig, run);
  for (int k = 0; k < stops; ++k) {
    if (before_each) before_each();
    const EstopAudit a = gonio::test::estop_and_audit(rig, "", "", 10);
    if (!a.every_axis) ++row.unconfirmed;
    if (!a.stop_rig.empty()) row.latencies.push_back(a.latency_wall());
    if (a.commands_after) throw std::runtime_error(what + ": an axis was commanded after the stop");
    if (k + 1 < stops) measure_again(rig, run);
  }
  rig.post("/v1/runs/" + std::to_string(run) + "/abort", json::object());
  return row;
}


}  // namespace

int main(int argc, char** argv) {
  int stops = 5;
  for (int k = 1; k < argc; ++k)
    if (!std::strcmp(argv[k], "--stops") && k + 1 < argc) stops = std::max(1, std::atoi(argv[++k]));
  try {
    RigOptions options;
    options.time_scale = 5;  // moves of seconds of wall time: every stop lands inside one
    {
      SimulatedRig rig(options);
      print(measure("healthy", rig, stops));
    }
    {
      SimulatedRig rig(options);
      LiveStreams streams([&] {
        const std::string url = rig.url();
        return std::atoi(url.c_str() + url.rfind(':') + 1);
      }(), 32);
      print(measure("with 32 live event streams", rig, stops));
    }
    char dir[] = "/tmp/gonio-bench-estop-XXXXXX";
    if (!::mkdtemp(dir)) throw std::runtime_error("mkdtemp failed");
    // The sample axis's link loses half its replies (the controller carries the request out, the
    // answer never comes) or half its request frames (nothing happens at the controller).
    for (const auto& [what, kind] : {std::pair<const char*, const char*>{"one link losing half its replies", "modbus.lost_reply"},
                                     {"one link losing half its request frames", "modbus.timeout"}}) {
      RigOptions dropping = options;
      dropping.base_rig = gonio::test::two_link_rig(dir);
      dropping.faults_toml = std::string("[[fault]]\nkind = \"") + kind + "\"\nunit = 1\nprobability = 0.5\n";
      SimulatedRig rig(dropping);
      print(measure(what, rig, stops));
    }
    {
      SimulatedRig rig(options);
      const std::int64_t done = submit(rig, plan("quick-normal.toml"));
      rig.wait_for_run_state(done, {"completed"}, 300);
      std::vector<std::future<void>> fits;
      print(measure("during fits", rig, stops, [&] {
        for (int k = 0; k < 2; ++k)
          fits.push_back(std::async(std::launch::async, [&rig, done] {
            rig.post("/v1/runs/" + std::to_string(done) + "/fits", json{{"models", {"ggx", "beckmann", "phong"}}});
          }));
        // The fitter is at work when the stop comes.
        const auto deadline = Clock::now() + std::chrono::seconds(10);
        while (Clock::now() < deadline) {
          bool started = false;
          for (const auto& e : rig.get("/v1/runs/" + std::to_string(done) + "/events").second.value("events", json::array()))
            started = started || (e.value("kind", "") == "fit" && e["data"].value("state", "") == "started");
          if (started) break;
          std::this_thread::sleep_for(std::chrono::milliseconds(5));
        }
      }));
      for (auto& f : fits) f.get();
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_estop_daemon: %s\n", e.what());
    return 1;
  }
  return 0;
}
