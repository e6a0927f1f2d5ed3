// A sweep through goniod on gonio-sim with real meter models instead of the reference PD-300: a
// Keithley 6485 as the arm detector and another as the beam monitor, each on a serial device
// server (TCP: goniod's libserialport cannot open gonio-sim's ptys without the test-only shim,
// so RS-232 is covered by detector_keithley_test), both speaking the Keithley dialect at the wire
// (twin_keithley.cpp). The run completes, the connect sequence is on the run's record with the
// meters' identities, and the BSDF at normal incidence matches the simulated sample's
// aperture-averaged GGX model within the noise.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <set>

#include "e2e.hpp"
#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/geometry.hpp"
#include "gonio/analysis/microfacet.hpp"

namespace gonio::test {
namespace {

namespace ga = gonio::analysis;
constexpr double kRelativeNoise = 0.002;  // rigs/single-interface.toml [simulator] relative_noise

// The example rig with its [detector] and [monitor] replaced by Keithley 6485s.
std::string keithley_rig(const std::string& dir) {
  std::string text = read_text_file(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml");
  const auto start = text.find("[detector]");
  const auto end = text.find("[aperture]");
  text = text.substr(0, start) +
         "[detector]\nmodel = \"keithley-6485\"\ntransport = \"tcp\"\nendpoint = \"127.0.0.1:0\"\n"
         "line_frequency = 60\ntimeout = 2.0\n\n"
         "[monitor]\nmodel = \"keithley-6485\"\ntransport = \"tcp\"\nendpoint = \"127.0.0.1:0\"\n"
         "line_frequency = 60\ntimeout = 2.0\nratio = 0.01\n\n" +
         text.substr(end);
  const std::string path = dir + "/keithley-rig.toml";
  write_text_file(path, text);
  return path;
}

// Every stored point at normal incidence inside the transmitted lobe against the aperture-averaged
// model: |z| < 5 each, chi2/N < 3 (as integration_test_goniod_sweep checks the PD-300 rig).
void expect_normal_incidence_matches(const nlohmann::json& all, const RigOptions& options, const char* what) {
  ASSERT_FALSE(all.empty());
  ga::ApertureOptions aperture;
  aperture.detector_half_angle = ga::half_angle(2.0, 229.0);  // rig file [aperture]
  const ga::Microfacet<double> model{ga::Distribution::ggx, options.alpha, ga::G1Form::exact};
  int compared = 0;
  double chi2 = 0;
  for (const auto& s : all) {
    const auto flags = std::set<std::string>(s.at("flag_names").begin(), s.at("flag_names").end());
    if (s.at("masked").get<bool>() || flags.count("below_floor")) continue;
    const ga::MeasurementPoint mp{0.0, ga::Medium::air, ga::deg_to_rad(s.at("theta_o").get<double>()),
                                  ga::Lobe::transmission, ga::deg_to_rad(s.at("phi_o").get<double>()), 0.0};
    const ga::Directions d = ga::directions_from_point(mp);
    const double expected = ga::aperture_average(model, d.wi, d.wo, 1.0, options.eta, aperture).value;
    if (!(expected > 0)) continue;
    const double measured = s.at("bsdf").get<double>();
    const double sigma = std::hypot(s.at("bsdf_sigma").get<double>(), kRelativeNoise * expected);
    const double z = (measured - expected) / sigma;
    chi2 += z * z;
    ++compared;
    EXPECT_LT(std::abs(z), 5.0) << what << ": theta_o " << s.at("theta_o") << ": measured " << measured << " model "
                                << expected;
  }
  EXPECT_GE(compared, 10) << what;
  EXPECT_LT(chi2 / std::max(compared, 1), 3.0) << what;
  std::printf("%s, normal incidence: %d compared, chi2/N %.3f\n", what, compared, chi2 / std::max(compared, 1));
}

TEST(MeterSweep, AKeithleyRigSweepsAndMatchesTheModel) {
  char folder[] = "/tmp/gonio-meter-sweep-XXXXXX";
  ASSERT_NE(::mkdtemp(folder), nullptr);
  RigOptions options;
  options.base_rig = keithley_rig(folder);
  SimulatedRig rig(options);
  const std::int64_t run = submit(rig, plan_text("quick-normal.toml"), "quick-normal.toml");
  ASSERT_GT(run, 0);
  const auto done = rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, 120);
  ASSERT_EQ(done.at("state"), "completed") << done.dump();

  // The connect on the run's record: both meters' *IDN? (the twin's serials) and the zero.
  auto [status, events] = rig.get("/v1/runs/" + std::to_string(run) + "/events");
  ASSERT_EQ(status, 200) << events.dump();
  std::string connected;
  for (const auto& e : events.at("events"))
    if (e.at("message").get<std::string>().rfind("connected to every device", 0) == 0) connected = e.at("message");
  EXPECT_NE(connected.find("detector KEITHLEY INSTRUMENTS INC.,MODEL 6485,SIM0001,"), std::string::npos) << connected;
  EXPECT_NE(connected.find("monitor KEITHLEY INSTRUMENTS INC.,MODEL 6485,MON0001,"), std::string::npos) << connected;
  EXPECT_NE(connected.find("zero correction acquired"), std::string::npos) << connected;

  expect_normal_incidence_matches(samples(rig, run), options, "keithley rig");
  rig.stop();
  std::remove(options.base_rig.c_str());
  ::rmdir(folder);
}

// The Keithley loses power mid-sweep: a query goes unanswered and the meter comes back with its
// power-on settings. goniod retries the point; the driver runs the connect sequence again
// (reset, zero correction, NPLC, auto range) and the run completes with every point.
TEST(MeterSweep, AKeithleyPowerCycleMidSweepIsRetriedAndTheRunCompletes) {
  char folder[] = "/tmp/gonio-meter-sweep-XXXXXX";
  ASSERT_NE(::mkdtemp(folder), nullptr);
  RigOptions options;
  options.base_rig = keithley_rig(folder);
  options.faults_toml = "[[fault]]\nkind = \"detector.power_cycle\"\nafter = 20\nduration = 2.0\n";
  SimulatedRig rig(options);
  const std::int64_t run = submit(rig, plan_text("quick-normal.toml"), "quick-normal.toml");
  ASSERT_GT(run, 0);
  const auto done = rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, 120);
  ASSERT_EQ(done.at("state"), "completed") << done.dump();
  const nlohmann::json all = samples(rig, run);
  EXPECT_EQ(static_cast<std::int64_t>(all.size()), done.at("points").get<std::int64_t>());
  // The points after the power cycle too: a meter left in its power-on state (zero check on)
  // would read its offset, not the light.
  expect_normal_incidence_matches(all, options, "keithley rig with a power cycle");
  auto [status, events] = rig.get("/v1/runs/" + std::to_string(run) + "/events");
  ASSERT_EQ(status, 200) << events.dump();
  int retried = 0;
  for (const auto& e : events.at("events"))
    retried += e.at("message").get<std::string>().find("retrying") != std::string::npos;
  EXPECT_GE(retried, 1) << events.dump();  // the lost reading was a retried point, not a silent gap
  const nlohmann::json final_line = rig.stop();
  EXPECT_EQ(final_line.value("detector_power_cycles", -1), 1) << final_line.dump();
  std::remove(options.base_rig.c_str());
  ::rmdir(folder);
}

}  // namespace
}  // namespace gonio::test
