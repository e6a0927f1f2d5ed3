// The composed simulated rig in-process: the axes' physical angles drive the ground truth the
// detector reads, the served rig names every endpoint, and a rig the simulator cannot serve is
// refused with the reason.
#include "gonio/sim/rig_sim.hpp"

#include <gtest/gtest.h>
#include <modbus.h>

#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>

#include "gonio/protocol/rig.hpp"

namespace gp = gonio::protocol;
namespace gs = gonio::sim;

namespace {

const std::string kExampleRig = std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml";

gp::Rig rig_with_free_ports() {
  gp::Rig rig = gp::load_rig(kExampleRig);
  for (auto& axis : rig.axes) axis.endpoint = "127.0.0.1:0";
  rig.detector.endpoint = "127.0.0.1:0";
  if (rig.monitor) rig.monitor->instrument.endpoint = "127.0.0.1:0";
  return rig;
}

// Moves an axis (controller coordinates = physical after power-up at home) and waits out the
// motion on the virtual clock: the end time is known exactly, nothing is guessed.
void move_and_arrive(gs::SimAxis& axis, const gs::VirtualClock& clock, double target_deg) {
  ASSERT_EQ(axis.move_to(target_deg), 0);
  const gs::SimAxisState moving = axis.state();
  clock.sleep_for(moving.motion_end - clock.now());
  gs::SimAxisState state = axis.state();
  for (int i = 0; state.moving && i < 1000; ++i) {
    clock.sleep_for(state.motion_end - clock.now() + 1e-3);
    state = axis.state();
  }
  ASSERT_FALSE(state.moving);
  // Approached from below, the load sits on the target; from above it lags by the backlash.
  EXPECT_NEAR(state.load, target_deg, 0.02 + 1e-9);
}

double reading_value(const std::string& reply) { return std::stod(reply.substr(0, reply.find(','))); }

}  // namespace

TEST(RigSim, DetectorReadsTheGroundTruthOfThePresentPose) {
  gs::RigSimOptions options;
  options.simulator = gs::load_simulator_config(kExampleRig);
  options.time_scale = 1000;
  gs::RigSim sim(rig_with_free_ports(), options);
  const auto ready = sim.ready_json();
  ASSERT_EQ(ready["modbus_tcp"].size(), 1u);
  EXPECT_EQ(sim.served_rig().axes[0].endpoint, ready["modbus_tcp"][0]["endpoint"].get<std::string>());
  EXPECT_EQ(sim.served_rig().detector.endpoint, ready["detector"]["tcp"].get<std::string>());
  EXPECT_EQ(sim.model(), gs::SampleModel::ggx);
  EXPECT_DOUBLE_EQ(sim.alpha(), 0.394);
  EXPECT_DOUBLE_EQ(sim.eta(), 1.51);
  // What --write-rig writes is a valid rig file, and its [simulator] table reads back the same.
  const std::string written = gp::to_toml(sim.served_rig()) + "\n" + gs::to_toml(sim.simulator());
  EXPECT_NO_THROW(gp::parse_rig(written, "served.toml"));
  EXPECT_EQ(gs::parse_simulator_config(written, "served.toml"), options.simulator);

  // Parked at home (0, 0): the detector stands in front of the source and shadows it.
  EXPECT_EQ(sim.true_current(), 0.0);
  gs::SimAxis* detector_arm = sim.axis(gp::AxisRole::detector_arm);
  ASSERT_NE(detector_arm, nullptr);
  move_and_arrive(*detector_arm, sim.clock(), 180.0);
  const auto angles = sim.angles();
  EXPECT_NEAR(angles.detector, gonio::analysis::kPi, 1e-12);
  const double truth = sim.optics().photocurrent(angles, sim.rig_time());
  EXPECT_NEAR(sim.true_current() / truth, 1.0, 1e-12);
  EXPECT_GT(truth, 2e-6);  // about 3.9 uA straight through ground glass

  gs::SimDetector& detector = sim.detector();
  detector.handle("CONF:RANGE 4");  // 20 uA full scale
  detector.handle("CONF:INT 0.1");
  (void)detector.handle("READ?");  // may still see the range change settle
  double sum = 0;
  const int repeats = 20;
  for (int i = 0; i < repeats; ++i) sum += reading_value(detector.handle("READ?"));
  const double mean = sum / repeats;
  // Flicker 0.2 % rms per reading: the mean of 20 has 0.045 %; 0.3 % is over 6 sigma.
  EXPECT_NEAR(mean / (truth + sim.simulator().dark_current), 1.0, 3e-3) << mean;

  // The lobe falls off 10 deg away, as the model says (approached from below: no backlash lag).
  move_and_arrive(*detector_arm, sim.clock(), 160.0);
  move_and_arrive(*detector_arm, sim.clock(), 170.0);
  EXPECT_NEAR(sim.angles().detector, 170.0 * gonio::analysis::kPi / 180, 1e-12);
  EXPECT_NEAR(sim.true_current() / truth, 2.5108 / 17.233 * std::cos(10 * gonio::analysis::kPi / 180), 5e-3);
  sim.stop();
  EXPECT_TRUE(sim.final_json()["stopped"].get<bool>());
}

// Another process reads the rig clock from the ready line (tests/support's sim_rig_time): its
// reading lies between two of the simulator's own taken before and after it.
TEST(RigSim, ReadyLineGivesTheRigClock) {
  gs::RigSimOptions options;
  options.time_scale = 1000;
  gs::RigSim sim(rig_with_free_ports(), options);
  const auto ready = sim.ready_json();
  ASSERT_TRUE(ready.contains("clock_start_ns")) << ready.dump();
  const auto start_ns = ready["clock_start_ns"].get<std::int64_t>();
  const double before = sim.rig_time();
  const auto now_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                          std::chrono::steady_clock::now().time_since_epoch()).count();
  const double after = sim.rig_time();
  const double read = static_cast<double>(now_ns - start_ns) * 1e-9 * ready["time_scale"].get<double>();
  EXPECT_LE(before, read);
  EXPECT_LE(read, after);
  sim.stop();
}

TEST(RigSim, OptionsOverrideTheSimulatedSample) {
  gs::RigSimOptions options;
  options.model = gs::SampleModel::beckmann;
  options.alpha = 0.2;
  options.eta = 1.45;
  options.lit_from = gp::LitFrom::glass;
  gp::Rig rig = rig_with_free_ports();
  rig.sample.index = 1.46;
  rig.sample.hemisphere_index = 1.46;
  gs::RigSim sim(rig, options);
  EXPECT_EQ(sim.ready_json()["sample"]["model"], "beckmann");
  EXPECT_DOUBLE_EQ(sim.optics().config().model.alpha, 0.2);
  EXPECT_EQ(sim.optics().config().model.distribution, gonio::analysis::Distribution::beckmann);
  EXPECT_DOUBLE_EQ(sim.eta(), 1.45);
  EXPECT_EQ(sim.lit_from(), gp::LitFrom::glass);
}

TEST(RigSim, MonitorReadsTheSourcePowerTimesItsRatio) {
  gp::Rig rig = rig_with_free_ports();
  gp::MonitorConfig monitor;
  monitor.instrument = rig.detector;
  monitor.instrument.identity = "GONIO,MON-1";
  monitor.ratio = 0.01;
  rig.monitor = monitor;
  gs::RigSimOptions options;
  options.time_scale = 1000;
  gs::RigSim sim(rig, options);
  const auto ready = sim.ready_json();
  ASSERT_TRUE(ready.contains("monitor"));
  EXPECT_NE(ready["monitor"]["tcp"], ready["detector"]["tcp"]);
  EXPECT_EQ(sim.served_rig().monitor->instrument.endpoint, ready["monitor"]["tcp"].get<std::string>());
  EXPECT_EQ(ready["monitor"]["identity"].get<std::string>().rfind("GONIO,MON-1", 0), 0u);
}

// Two RTU axes on one device are one multi-drop line: one pty, each axis a slave on it (the rig
// file has made them agree on the line's settings). A frame for a unit the line lacks gets no reply.
TEST(RigSim, ServesTwoRtuAxesOnOneLine) {
  gp::Rig rig = rig_with_free_ports();
  for (auto& axis : rig.axes) {
    axis.driver = gp::AxisDriver::modbus_rtu;
    axis.endpoint = "/dev/ttyUSB0";
    axis.baud = 115200;
  }
  rig.axes[1].unit = 2;
  gs::RigSim sim(rig, {});
  const auto ready = sim.ready_json();
  ASSERT_EQ(ready["modbus_rtu"].size(), 2u);
  const std::string path = ready["modbus_rtu"][0]["path"];
  EXPECT_EQ(ready["modbus_rtu"][1]["path"], path);
  EXPECT_EQ(sim.served_rig().axes[0].endpoint, path);
  EXPECT_EQ(sim.served_rig().axes[1].endpoint, path);

  modbus_t* ctx = modbus_new_rtu(path.c_str(), 115200, 'N', 8, 1);
  ASSERT_NE(ctx, nullptr);
  ASSERT_EQ(modbus_connect(ctx), 0);
  modbus_set_response_timeout(ctx, 0, 300000);
  std::uint16_t ident[4] = {};
  for (int unit : {1, 2}) {
    modbus_set_slave(ctx, unit);
    EXPECT_EQ(modbus_read_registers(ctx, 100, 4, ident), 4) << "unit " << unit << ": " << modbus_strerror(errno);
    EXPECT_EQ(ident[0], ('G' << 8) | 'O');
  }
  modbus_set_slave(ctx, 3);  // nobody on the line answers
  EXPECT_EQ(modbus_read_registers(ctx, 100, 4, ident), -1);
  EXPECT_EQ(errno, ETIMEDOUT);
  modbus_set_slave(ctx, 1);  // and the line is still in step
  EXPECT_EQ(modbus_read_registers(ctx, 100, 4, ident), 4) << modbus_strerror(errno);
  modbus_close(ctx);
  modbus_free(ctx);
}

// A scripted alarm must be one of the axis's profile: gonio-default has no alarm word.
TEST(RigSim, RefusesAnAlarmTheAxisProfileLacks) {
  const auto path = std::filesystem::temp_directory_path() / ("gonio-alarm-faults-" + std::to_string(::getpid()) + ".toml");
  {
    std::ofstream out(path);
    out << "[[fault]]\nkind = \"axis.alarm\"\nunit = 1\nalarm = \"over_current\"\n";
  }
  gs::RigSimOptions options;
  options.faults_path = path.string();
  try {
    gs::RigSim sim(rig_with_free_ports(), options);
    ADD_FAILURE() << "accepted";
  } catch (const std::invalid_argument& error) {
    const std::string what = error.what();
    EXPECT_NE(what.find("axis.alarm \"over_current\" for unit 1"), std::string::npos) << what;
    EXPECT_NE(what.find("use axis.stall or axis.limit"), std::string::npos) << what;
  }
  std::filesystem::remove(path);
}

TEST(RigSim, ServesRtuAxesOnPtys) {
  gp::Rig rig = rig_with_free_ports();
  rig.axes[1].driver = gp::AxisDriver::modbus_rtu;
  rig.axes[1].endpoint = "/dev/ttyUSB0";
  rig.axes[1].baud = 115200;
  gs::RigSim sim(rig, {});
  const auto ready = sim.ready_json();
  ASSERT_EQ(ready["modbus_rtu"].size(), 1u);
  const std::string path = ready["modbus_rtu"][0]["path"];
  EXPECT_EQ(path.rfind("/dev/pts/", 0), 0u) << path;
  EXPECT_EQ(sim.served_rig().axes[1].endpoint, path);
  EXPECT_EQ(ready["modbus_tcp"][0]["units"], nlohmann::json({1}));
}

TEST(RigSim, WrittenRigStaysValidForEveryDetectorTransport) {
  for (const auto transport : {gp::DetectorTransport::serial, gp::DetectorTransport::usbtmc}) {
    gp::Rig rig = rig_with_free_ports();
    rig.detector.transport = transport;
    rig.detector.endpoint = transport == gp::DetectorTransport::serial ? "/nonexistent-dir/detector" : "1209:0001";
    rig.detector.baud = transport == gp::DetectorTransport::serial ? 115200 : 0;
    gs::RigSim sim(rig, {});
    const gp::Rig served = gp::parse_rig(gp::to_toml(sim.served_rig()), "served.toml");
    if (transport == gp::DetectorTransport::serial) {
      // No folder to put a link in: the pty itself.
      EXPECT_EQ(served.detector.endpoint, sim.ready_json()["detector"]["pty"].get<std::string>());
      EXPECT_EQ(served.detector.endpoint.rfind("/dev/pts/", 0), 0u);
    } else {
      EXPECT_EQ(served.detector.endpoint, "1209:0001");
    }
  }
}

TEST(RigSim, SerialDetectorEndpointBecomesALinkToThePty) {
  const auto dir = std::filesystem::temp_directory_path() / ("gonio-rig-sim-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const std::string link = (dir / "detector").string();
  {
    gp::Rig rig = rig_with_free_ports();
    rig.detector.transport = gp::DetectorTransport::serial;
    rig.detector.endpoint = link;
    rig.detector.baud = 115200;
    gs::RigSim sim(rig, {});
    EXPECT_EQ(sim.served_rig().detector.endpoint, link);
    ASSERT_TRUE(std::filesystem::is_symlink(link));
    EXPECT_EQ(std::filesystem::read_symlink(link).string().rfind("/dev/pts/", 0), 0u);
  }
  std::filesystem::remove_all(dir);
}
