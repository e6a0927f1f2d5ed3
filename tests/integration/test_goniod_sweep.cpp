// The paper's sweep (plans/paper.toml: incidences 0, 30, 60, 80 deg) on gonio-sim through goniod:
// it completes with every planned point stored once; the BSDF at normal incidence matches the
// simulated sample's aperture-averaged GGX model within the noise; no target was beyond a soft
// limit; and (a sweep of its own, in real time) the planner's rig-time estimate is within 5 % of
// the rig time gonio-sim measured.
#include <gtest/gtest.h>

#include <cmath>
#include <set>

#include "e2e.hpp"
#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/geometry.hpp"
#include "gonio/analysis/microfacet.hpp"

namespace gonio::test {
namespace {

namespace ga = gonio::analysis;
constexpr double kRelativeNoise = 0.002;  // rigs/single-interface.toml [simulator] relative_noise

struct SweepResult {
  RigOptions options;
  std::int64_t points = 0;
  nlohmann::json samples;
  std::string rig_file;
  bool completed = false;
  std::vector<std::string> violations;
  int moves = 0;
  std::string failure;
  nlohmann::json final_line;  // gonio-sim's, at its stop
  std::map<std::string, int> moves_by_axis;  // commanded legs, from gonio-sim's command log
};

// One paper sweep shared by the checks below (it takes ~10 s of wall time).
class GoniodSweep : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    result_ = new SweepResult;
    SweepResult& r = *result_;
    SimulatedRig rig(r.options);  // GGX alpha 0.394, n 1.51, lit from air, time scale 50
    auto [status, body] = rig.post("/v1/runs", {{"plan_toml", plan_text("paper.toml")}, {"plan_name", "paper.toml"}});
    if (status != 201) {
      r.failure = "submission refused: " + body.dump();
      return;
    }
    const std::int64_t run = body.at("id").get<std::int64_t>();
    r.points = body.at("plan").at("points").get<std::int64_t>();
    const auto done = rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, 150);
    r.completed = done.at("state") == "completed";
    if (!r.completed) r.failure = done.dump();
    r.samples = samples(rig, run);
    r.final_line = rig.stop();  // goniod, then gonio-sim: the command log is complete
    r.rig_file = read_text_file(rig.rig_file());
    r.violations = soft_limit_violations(rig, &r.moves);
    for (const CommandLogRow& row : read_command_log(rig.command_log()))
      if (row.kind == "move") ++r.moves_by_axis[row.axis];
  }
  static void TearDownTestSuite() {
    delete result_;
    result_ = nullptr;
  }
  static SweepResult* result_;
};
SweepResult* GoniodSweep::result_ = nullptr;

TEST_F(GoniodSweep, CompletesWithExactlyThePlannedPoints) {
  const SweepResult& r = *result_;
  ASSERT_TRUE(r.completed) << r.failure;
  ASSERT_EQ(static_cast<std::int64_t>(r.samples.size()), r.points);
  std::set<std::int64_t> seen;
  for (const auto& s : r.samples) EXPECT_TRUE(seen.insert(s.at("point").get<std::int64_t>()).second);
  EXPECT_EQ(static_cast<std::int64_t>(seen.size()), r.points);
  EXPECT_EQ(*seen.begin(), 0);
  EXPECT_EQ(*seen.rbegin(), r.points - 1);
}

// Normal incidence against the aperture-averaged model, inside the transmitted lobe (model > 0).
// Beyond the single-scattering cutoff (n cos theta_o < 1, theta_o > 48.5 deg for n = 1.51) the
// model is exactly 0; see BeyondTheTransmissionCutoffNothingIsMeasured.
void compare_normal_incidence(const SweepResult& r, bool inside_lobe) {
  ASSERT_TRUE(r.completed) << r.failure;
  ga::ApertureOptions aperture;
  aperture.detector_half_angle = ga::half_angle(2.0, 229.0);  // rig file [aperture]
  const ga::Microfacet<double> model{ga::Distribution::ggx, r.options.alpha, ga::G1Form::exact};
  int compared = 0, skipped = 0;
  double chi2 = 0, worst = 0;
  for (const auto& s : r.samples) {
    if (s.at("theta_i").get<double>() != 0.0) continue;
    const bool excluded = s.at("masked").get<bool>() ||
                          std::set<std::string>(s.at("flag_names").begin(), s.at("flag_names").end()).count("below_floor");
    if (excluded) {
      ++skipped;
      continue;
    }
    const ga::MeasurementPoint mp{0.0, ga::Medium::air, ga::deg_to_rad(s.at("theta_o").get<double>()),
                                  ga::Lobe::transmission, ga::deg_to_rad(s.at("phi_o").get<double>()), 0.0};
    const ga::Directions d = ga::directions_from_point(mp);
    const double expected = ga::aperture_average(model, d.wi, d.wo, 1.0, r.options.eta, aperture).value;
    if ((expected > 0) != inside_lobe) continue;
    const double measured = s.at("bsdf").get<double>();
    const double sigma = std::hypot(s.at("bsdf_sigma").get<double>(), kRelativeNoise * expected);
    const double z = (measured - expected) / sigma;
    chi2 += z * z;
    worst = std::max(worst, std::abs(z));
    ++compared;
    EXPECT_LT(std::abs(z), 5.0) << "theta_o " << s.at("theta_o") << ": measured " << measured
                                << " model " << expected << " sigma " << sigma;
  }
  EXPECT_GE(compared, inside_lobe ? 20 : 5);
  const double reduced_chi2 = chi2 / std::max(compared, 1);
  EXPECT_LT(reduced_chi2, 3.0);
  ::testing::Test::RecordProperty("compared", compared);
  ::testing::Test::RecordProperty("excluded", skipped);
  ::testing::Test::RecordProperty("reduced_chi2", std::to_string(reduced_chi2));
  std::printf("normal incidence (%s): %d compared, %d excluded, chi2/N %.3f, worst |z| %.2f\n",
              inside_lobe ? "inside the lobe" : "beyond the cutoff", compared, skipped, reduced_chi2, worst);
}

TEST_F(GoniodSweep, NormalIncidenceMatchesTheApertureAveragedModel) { compare_normal_incidence(*result_, true); }

// Beyond the cutoff the model is 0: every stored point there is flagged below the noise floor or
// consistent with zero. (This caught darks taken on a coarse range, which left the dark current in.)
TEST_F(GoniodSweep, BeyondTheTransmissionCutoffNothingIsMeasured) {
  const SweepResult& r = *result_;
  ASSERT_TRUE(r.completed) << r.failure;
  const double cutoff = std::acos(1.0 / r.options.eta);
  int beyond = 0;
  for (const auto& s : r.samples) {
    if (s.at("theta_i").get<double>() != 0.0) continue;
    if (ga::deg_to_rad(std::abs(s.at("theta_o").get<double>())) <= cutoff + 0.02) continue;
    ++beyond;
    const auto flags = std::set<std::string>(s.at("flag_names").begin(), s.at("flag_names").end());
    if (flags.count("below_floor")) continue;
    EXPECT_LT(std::abs(s.at("bsdf").get<double>()), 5.0 * s.at("bsdf_sigma").get<double>())
        << "theta_o " << s.at("theta_o") << " reads " << s.at("bsdf") << " past the cutoff";
  }
  EXPECT_GE(beyond, 5);
}

TEST_F(GoniodSweep, EveryTargetInsideItsSoftLimits) {
  const SweepResult& r = *result_;
  EXPECT_GT(r.moves, 0);
  EXPECT_TRUE(r.violations.empty()) << r.violations.size() << " beyond a soft limit, first: " << r.violations.front();
}

// The planner's estimate against the rig time gonio-sim measured, from its first command (homing)
// to its last detector reply. At time scale 1 the simulated rig runs in real time, as hardware
// does: a faster clock would multiply goniod's own milliseconds per point by the scale, which no
// real rig does. The plan crosses incidences (a long sample move), reverses the arm against its
// backlash side and re-takes the reference twice, so every term of the estimate is exercised.
// An axis already resting on its next target is not commanded again: along one incidence the
// sample axis stays put, so it moves (a backlash take-up and the final leg at most) only when the
// incidence changes; the detector arm moves at every point.
TEST_F(GoniodSweep, AnAxisAlreadyOnItsTargetIsNotCommanded) {
  const SweepResult& r = *result_;
  ASSERT_TRUE(r.completed) << r.failure;
  int incidences = 0;
  double last = std::nan("");
  for (const auto& s : r.samples) {  // in point order, the order they were measured
    const double theta_i = s.at("theta_i").get<double>();
    if (!(theta_i == last)) ++incidences;
    last = theta_i;
  }
  ASSERT_GE(incidences, 2);
  EXPECT_LE(r.moves_by_axis.at("sample"), 2 * incidences);
  EXPECT_GE(r.moves_by_axis.at("detector"), r.points);
}

// goniod waits out each range change's settle in rig time (its detector driver gets
// range_settle / time_scale of wall time): at x50 the only unsettled readings are the ones that
// made an auto-range switch (the driver discards them), and the sweep did switch (its BSDF spans
// 9 decades; every reference ranges the monitor up from range 0).
TEST_F(GoniodSweep, NoReadingStartsWhileTheAmplifierSettles) {
  ASSERT_TRUE(result_->completed) << result_->failure;
  const nlohmann::json& f = result_->final_line;
  ASSERT_TRUE(f.contains("detector_auto_range_changes")) << f.dump();
  EXPECT_GT(f.at("detector_auto_range_changes").get<int>(), 10) << f.dump();
  EXPECT_EQ(f.at("detector_reads_during_settle"), f.at("detector_auto_range_changes")) << f.dump();
  EXPECT_GT(f.at("monitor_auto_range_changes").get<int>(), 0) << f.dump();
  EXPECT_EQ(f.at("monitor_reads_during_settle"), f.at("monitor_auto_range_changes")) << f.dump();
}

TEST(RigTimeEstimate, WithinFivePercentOfTheSimulatorsRigTime) {
  RigOptions options;
  options.time_scale = 1;
  SimulatedRig rig(options);
  const std::string plan = R"(
[plan]
name = "estimate-check"
[sweep]
incidences = [0.0, 40.0]
sides = ["transmission"]
[[sweep.outgoing]]
side = "transmission"
from = -60.0
to = 60.0
step = 15.0
[acquisition]
integration = 0.05
repeats = 2
reference_every = 5
)";
  auto [status, body] = rig.post("/v1/runs", {{"plan_toml", plan}, {"plan_name", "estimate-check"}});
  ASSERT_EQ(status, 201) << body.dump();
  const std::int64_t run = body.at("id").get<std::int64_t>();
  const double estimate = body.at("plan").at("estimated_rig_time").get<double>();
  const auto points = body.at("plan").at("points").get<std::int64_t>();
  const auto done = rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, 120);
  ASSERT_EQ(done.at("state"), "completed") << done.dump();
  const nlohmann::json final_line = rig.stop();
  const auto log = read_command_log(rig.command_log());
  ASSERT_FALSE(log.empty());
  ASSERT_TRUE(final_line.contains("detector_last_reply")) << final_line.dump();
  const double measured = final_line.at("detector_last_reply").get<double>() - log.front().rig_time;
  std::printf("rig time: estimated %.2f s, measured %.2f s (%lld points, %+.1f %%)\n", estimate, measured,
              static_cast<long long>(points), 100.0 * (estimate / measured - 1.0));
  const auto requests = final_line.at("modbus").at("requests").get<double>();
  std::printf("modbus requests: %.0f (%.1f per point)\n", requests, requests / static_cast<double>(points));
  RecordProperty("estimated_rig_time", std::to_string(estimate));
  RecordProperty("measured_rig_time", std::to_string(measured));
  EXPECT_NEAR(estimate, measured, 0.05 * measured);
  // The polls of a move are timed by its trapezoids (engine.cpp, next_poll_delay): polling every
  // 0.01 s throughout each move made 209 requests per point in this plan, timed polling 63.
  EXPECT_LT(requests / static_cast<double>(points), 100.0) << "axes polled throughout their moves";
}

}  // namespace
}  // namespace gonio::test
