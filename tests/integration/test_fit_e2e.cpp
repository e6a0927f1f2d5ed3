// The fitting stage end to end: the paper's sweep (plans/paper.toml) measured on gonio-sim's ground
// glass (GGX alpha 0.394) through goniod, then POST /v1/runs/{id}/fits with the paper's protocol
// (normal incidence only, aperture-averaged with the rig's detector half-angle): alpha within 1 %,
// GGX wins the comparison, every other incidence validated; the point-model fit is stored too and
// its alpha recorded (the bias the aperture causes); both fits listed with their settings.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <set>
#include <sstream>

#include "rig_harness.hpp"

namespace gonio::test {
namespace {

using nlohmann::json;

std::string paper_plan() {
  std::ifstream in(std::string(GONIO_SOURCE_DIR) + "/plans/paper.toml");
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

const json& model_fit(const json& report, const std::string& model) {
  for (const auto& f : report.at("fits"))
    if (f.at("model") == model) return f;
  throw std::runtime_error("no fit of " + model + " in " + report.dump());
}

TEST(FitEndToEnd, GroundGlassGgxRecoveredByTheApertureAveragedFit) {
  RigOptions options;  // GGX 0.394, n 1.51, lit from air
  options.time_scale = 200;
  SimulatedRig rig(options);
  auto [status, body] = rig.post("/v1/runs", {{"plan_toml", paper_plan()}, {"plan_name", "paper.toml"}});
  ASSERT_EQ(status, 201) << body.dump();
  const std::int64_t run = body.at("id").get<std::int64_t>();
  const auto done = rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, 150);
  ASSERT_EQ(done.at("state"), "completed") << done.dump();
  const std::string fits = "/v1/runs/" + std::to_string(run) + "/fits";

  // Writes need the token.
  EXPECT_EQ(rig.post(fits, json::object(), false).first, 401);
  // A setting that does not exist is refused, naming it.
  const auto [bad_status, bad] = rig.post(fits, {{"modles", {"ggx"}}});
  EXPECT_EQ(bad_status, 400);
  EXPECT_NE(bad.dump().find("modles"), std::string::npos) << bad.dump();

  // The paper's protocol: the defaults.
  const auto [averaged_status, averaged] = rig.post(fits, json::object());
  ASSERT_EQ(averaged_status, 201) << averaged.dump();
  const json& report = averaged.at("report");
  EXPECT_EQ(averaged.at("settings").at("aperture"), "averaged");
  EXPECT_NEAR(averaged.at("settings").at("detector_half_angle").get<double>(),
              std::atan(2.0 / 229.0) * 180.0 / M_PI, 1e-9);
  const json& ggx = model_fit(report, "ggx");
  ASSERT_TRUE(ggx.at("ok").get<bool>()) << ggx.dump();
  const double alpha = ggx.at("alpha").get<double>();
  const double sigma = ggx.at("alpha_sigma").get<double>();
  ::testing::Test::RecordProperty("averaged_alpha", std::to_string(alpha));
  ::testing::Test::RecordProperty("averaged_sigma", std::to_string(sigma));
  EXPECT_NEAR(alpha, options.alpha, 0.01 * options.alpha) << report.dump(1);
  EXPECT_GT(sigma, 0.0);
  EXPECT_EQ(report.at("best"), "ggx") << report.at("comparison");
  // Validated at every incidence of the sweep, the fitted one in-sample.
  std::set<double> incidences;
  for (const auto& row : ggx.at("validation")) {
    incidences.insert(std::round(row.at("incidence").get<double>() * 1e6) / 1e6);  // rad -> deg rounding
    EXPECT_EQ(row.at("in_fit").get<bool>(), std::abs(row.at("incidence").get<double>()) < 1e-9);
    EXPECT_TRUE(std::isfinite(row.at("log_rms").get<double>()));
  }
  EXPECT_EQ(incidences, (std::set<double>{0.0, 30.0, 60.0, 80.0}));

  // The point-value fit on the same data, for the bias.
  const auto [point_status, point] = rig.post(fits, {{"aperture", "point"}});
  ASSERT_EQ(point_status, 201) << point.dump();
  const json& ggx_point = model_fit(point.at("report"), "ggx");
  ASSERT_TRUE(ggx_point.at("ok").get<bool>()) << ggx_point.dump();
  ::testing::Test::RecordProperty("point_alpha", std::to_string(ggx_point.at("alpha").get<double>()));
  std::printf("GGX alpha: averaged %.5f +- %.5f, point %.5f +- %.5f (truth %.3f)\n", alpha, sigma,
              ggx_point.at("alpha").get<double>(), ggx_point.at("alpha_sigma").get<double>(), options.alpha);

  // Both stored, with settings that reproduce them.
  const auto [list_status, list] = rig.get(fits);
  ASSERT_EQ(list_status, 200);
  ASSERT_EQ(list.at("fits").size(), 2u);
  EXPECT_EQ(list.at("fits")[0].at("settings"), averaged.at("settings"));
  EXPECT_EQ(list.at("fits")[1].at("settings").at("aperture"), "point");
  EXPECT_EQ(rig.get("/v1/runs/999/fits").first, 404);
}

}  // namespace
}  // namespace gonio::test
