// A meter model on a wire, wired as the programs wire it: a rig file's [detector] table (the
// example rig with its detector replaced), the twin gonio-sim builds from it (sim::twin_config)
// and the driver goniod builds from it (goniod::make_detector, the model's profile, its
// transport and terminator). Each transport's Wire serves the twin and names the endpoint.
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "gonio/drivers/meters.hpp"
#include "gonio/protocol/rig.hpp"
#include "gonio/sim/detector.hpp"
#include "gonio/sim/rig_sim.hpp"
#include "hardware.hpp"

namespace meter_test {

namespace gd = gonio::drivers;
namespace gp = gonio::protocol;
namespace gs = gonio::sim;

inline std::string example_text() {
  std::ifstream in(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml");
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

// The example rig with `detector` (keys, no header) as its [detector] and `sample_extra` added
// to [sample].
inline gp::Rig rig_with(const std::string& detector, const std::string& sample_extra = "") {
  std::string text = example_text();
  const auto start = text.find("[detector]");
  const auto end = text.find("\n# The beam monitor");
  text = text.substr(0, start) + "[detector]\n" + detector + "\n" + text.substr(end);
  if (!sample_extra.empty()) {
    const auto sample = text.find("\n[sample]\n") + 10;
    text.insert(sample, sample_extra + "\n");
  }
  return gp::parse_rig(text, "meter-test.toml");
}

// [simulator] for tests: no source flicker, so a reading is the input within its shot and read noise.
inline gs::SimulatorConfig quiet_simulator() {
  gs::SimulatorConfig sim;
  sim.relative_noise = 0.0;
  return sim;
}

inline std::string unique_link() {
  static int counter = 0;
  return (std::filesystem::temp_directory_path() /
          ("gonio-meter-" + std::to_string(::getpid()) + "-" + std::to_string(++counter)))
      .string();
}

// The twin on a pty (its stable link), reached as transport = "serial".
struct PtyWire {
  static constexpr const char* transport = "serial";
  std::unique_ptr<gs::DetectorPtyServer> server;
  std::string link;
  std::string start(gs::SimDetector& sim) {
    server = std::make_unique<gs::DetectorPtyServer>(sim);
    link = unique_link();
    server->start(link);
    return link;
  }
  void stop() {
    if (server) server->stop();
  }
};

// The twin on TCP, as a serial device server exposes a meter: transport = "tcp".
struct TcpWire {
  static constexpr const char* transport = "tcp";
  std::unique_ptr<gs::DetectorTcpServer> server;
  std::string start(gs::SimDetector& sim) {
    server = std::make_unique<gs::DetectorTcpServer>(sim);
    return "127.0.0.1:" + std::to_string(server->start("127.0.0.1", 0));
  }
  void stop() {
    if (server) server->stop();
  }
};

// One instrument: the rig's table, its twin, its driver. `twin_edit` may change the twin's
// config before it starts (another identity, terminator, a fault's parameters).
template <class Wire>
struct MeterOnWire {
  gs::VirtualClock clock{1.0};
  std::atomic<double> input{1e-7};
  std::unique_ptr<gs::FaultScript> faults;
  std::unique_ptr<gs::SimDetector> twin;
  Wire wire;
  gp::Rig rig;
  std::unique_ptr<gd::Detector> driver;

  template <class Edit>
  void start(const std::string& detector_keys, std::vector<gs::Fault> scripted, Edit twin_edit,
             const std::string& sample_extra = "") {
    rig = rig_with(detector_keys, sample_extra);
    faults = scripted.empty() ? std::make_unique<gs::FaultScript>()
                              : std::make_unique<gs::FaultScript>(std::move(scripted), 7);
    gs::SimDetectorConfig config = gs::twin_config(rig.detector, rig, quiet_simulator(), "SIM0001");
    twin_edit(config);
    twin = std::make_unique<gs::SimDetector>(config, clock, *faults, [this] { return input.load(); }, nullptr, 42);
    rig.detector.endpoint = wire.start(*twin);
    driver = gonio::goniod::make_detector(rig.detector, rig, 1.0, "[detector]");
    ASSERT_NE(driver, nullptr);
  }
  void start(const std::string& detector_keys, std::vector<gs::Fault> scripted = {}) {
    start(detector_keys, std::move(scripted), [](gs::SimDetectorConfig&) {});
  }
  void stop() {
    driver.reset();
    wire.stop();
  }
};

}  // namespace meter_test
