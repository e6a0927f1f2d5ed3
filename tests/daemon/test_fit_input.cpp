// Stored run -> fit input: geometry, eta, the stored BTDF convention, the sigma floor and the flags;
// fit settings and reports through JSON; a fit of a synthetic stored run, stored with its settings.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>

#include "gonio/analysis/geometry.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/reduction.hpp"
#include "gonio/daemon/fit_input.hpp"
#include "gonio/protocol/rig.hpp"

namespace ga = gonio::analysis;
namespace gd = gonio::daemon;
namespace gp = gonio::protocol;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

gp::Rig example_rig() { return gp::load_rig(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml"); }

ga::RigOptics optics(const gp::Rig& rig) {
  ga::RigOptics o;
  o.sample_index = rig.sample.index;
  o.hemisphere_index = rig.sample.hemisphere_index;
  o.btdf_convention = rig.sample.btdf_convention == gp::BtdfConvention::incident ? ga::BtdfConvention::incident
                                                                                : ga::BtdfConvention::transmitted;
  o.solid_angle = 1e-4;
  return o;
}

class FitInputTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("gonio-fit-input-" + std::to_string(::getpid()) + "-" +
                                        ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  // A run on `rig` with transmission points at theta_i in `incidences` (deg), lit from
  // `lit_from`, whose stored values are the GGX model (in the rig's stored convention) with a
  // relative sigma `rel_sigma`; with `reference_sigma` > 0, reduced with one stored reference of
  // that relative uncertainty. Returns the run id.
  std::int64_t synthetic_run(gd::Store& store, const gp::Rig& rig, const std::vector<double>& incidences,
                             const std::string& lit_from, double alpha, double rel_sigma,
                             double reference_sigma = 0.0) {
    gd::NewRun run;
    run.plan_name = "synthetic";
    run.plan_toml = "[plan]\n";
    run.rig_toml = gp::to_toml(rig);
    run.software_version = "test";
    const ga::Medium medium = *ga::parse_medium(lit_from);
    for (double ti : incidences)
      for (double to = -80; to <= 80; to += 4) {
        gd::PlannedPoint p;
        p.index = static_cast<std::int64_t>(run.points.size());
        p.theta_i = ti;
        p.theta_o = to;
        p.lit_from = lit_from;
        p.side = "transmission";
        p.axes_json = "{}";
        run.points.push_back(p);
      }
    const std::int64_t id = store.create_run(run);
    std::int64_t reference_id = 0;
    if (reference_sigma > 0) {
      gd::ReferenceRecord ref;
      ref.run_id = id;
      ref.kind = "reference";
      ref.signal = 1e-5;
      ref.repeats = 5;
      ref.relative_sigma = reference_sigma;
      reference_id = store.add_reference(ref);
    }
    const ga::Microfacet<double> model{ga::Distribution::ggx, alpha};
    const double n = rig.sample.index;
    store.transition(id, gd::RunTransition::start, "");  // samples commit only while running
    for (const auto& p : run.points) {
      const ga::Directions d = ga::directions_from_point(
          {ga::deg_to_rad(p.theta_i), medium, ga::deg_to_rad(p.theta_o), ga::Lobe::transmission, 0, 0});
      const double f = medium == ga::Medium::air ? ga::bsdf(model, d.wi, d.wo, 1.0, n)
                                                 : ga::bsdf(model, d.wi, d.wo, n, 1.0);
      gd::SampleRecord s;
      s.run_id = id;
      s.point_index = p.index;
      s.bsdf = ga::to_stored_convention(f, optics(rig), medium, ga::Lobe::transmission);
      s.bsdf_sigma = rel_sigma * s.bsdf;
      s.reference_id = reference_id;
      s.readback_json = "{}";
      store.commit_sample(s, p.index + 1);
    }
    return id;
  }

  fs::path dir_;
};

TEST_F(FitInputTest, GeometryEtaConventionSigmaFloorAndFlags) {
  gp::Rig rig = example_rig();
  rig.sample.btdf_convention = gp::BtdfConvention::transmitted;  // stored = radiometric (1/n)^2
  std::vector<gd::PlannedPoint> points;
  std::vector<gd::SampleRecord> samples;
  const char* lit[] = {"air", "glass", "air", "air", "air"};
  for (int k = 0; k < 5; ++k) {
    gd::PlannedPoint p;
    p.index = k;
    p.theta_i = 10.0 * k;
    p.theta_o = -20.0 + 7.0 * k;
    p.lit_from = lit[k];
    p.side = k == 4 ? "reflection" : "transmission";
    p.masked = k == 2;
    points.push_back(p);
    gd::SampleRecord s;
    s.point_index = k;
    s.bsdf = 2.0 + k;
    s.bsdf_sigma = k == 0 ? 0.001 : 0.5;  // point 0: below the 1 % floor
    s.flags = k == 3 ? (gd::kFlagOverload | gd::kFlagBelowFloor) : 0;
    samples.push_back(s);
  }
  const gd::FitInput in = gd::fit_input(samples, points, rig, {0.01});
  ASSERT_EQ(in.samples.size(), 5u);
  const double n = rig.sample.index;
  for (int k = 0; k < 5; ++k) {
    const auto& m = in.samples[static_cast<size_t>(k)];
    const auto& p = points[static_cast<size_t>(k)];
    const ga::Medium medium = *ga::parse_medium(p.lit_from);
    const ga::Lobe lobe = *ga::parse_lobe(p.side);
    const ga::Directions d = ga::directions_from_point(
        {ga::deg_to_rad(p.theta_i), medium, ga::deg_to_rad(p.theta_o), lobe, 0, 0});
    EXPECT_NEAR(ga::length(m.wi - d.wi), 0.0, 1e-15) << k;
    EXPECT_NEAR(ga::length(m.wo - d.wo), 0.0, 1e-15) << k;
    EXPECT_DOUBLE_EQ(m.incidence, ga::deg_to_rad(p.theta_i));
    EXPECT_DOUBLE_EQ(m.eta_i, medium == ga::Medium::air ? 1.0 : n);
    EXPECT_DOUBLE_EQ(m.eta_t, medium == ga::Medium::air ? n : 1.0);
    EXPECT_EQ(m.side, lobe == ga::Lobe::reflection ? ga::Side::reflection : ga::Side::transmission);
    // Transmitted convention: C = (1/n)^2 lit from air, n^2 from glass; reflection C = 1.
    const double c = lobe == ga::Lobe::reflection ? 1.0 : medium == ga::Medium::air ? 1.0 / (n * n) : n * n;
    EXPECT_NEAR(m.value, samples[static_cast<size_t>(k)].bsdf / c, 1e-12 * m.value) << k;
    const double sigma = samples[static_cast<size_t>(k)].bsdf_sigma / c;
    EXPECT_NEAR(m.sigma, std::max(sigma, 0.01 * m.value), 1e-12 * m.sigma) << k;
  }
  EXPECT_GT(in.samples[0].sigma, samples[0].bsdf_sigma / (1.0 / (n * n)));  // the floor raised it
  EXPECT_EQ(in.sigma_floored, 1u);
  EXPECT_TRUE(in.samples[2].masked);
  EXPECT_TRUE(in.samples[3].overload);
  EXPECT_TRUE(in.samples[3].below_floor);
  EXPECT_FALSE(in.samples[0].masked || in.samples[0].overload || in.samples[0].below_floor);
  EXPECT_EQ(in.masked, 1u);
  EXPECT_EQ(in.overload, 1u);
  EXPECT_EQ(in.below_floor, 1u);
}

TEST_F(FitInputTest, ZeroSigmaIsBelowFloorAndDamagedStoreIsRefused) {
  const gp::Rig rig = example_rig();
  gd::PlannedPoint p;
  p.lit_from = "air";
  p.side = "transmission";
  gd::SampleRecord s;  // bsdf 0, sigma 0: nothing measurable
  const gd::FitInput in = gd::fit_input({s}, {p}, rig);
  ASSERT_EQ(in.samples.size(), 1u);
  EXPECT_TRUE(in.samples[0].below_floor);
  EXPECT_GT(in.samples[0].sigma, 0.0);
  s.point_index = 3;
  EXPECT_THROW(gd::fit_input({s}, {p}, rig), std::invalid_argument);
  s.point_index = 0;
  p.lit_from = "vacuum";
  EXPECT_THROW(gd::fit_input({s}, {p}, rig), std::invalid_argument);
}

TEST_F(FitInputTest, SettingsRoundTripAndRefusals) {
  const gp::Rig rig = example_rig();
  const gd::FitSettings paper = gd::paper_fit_settings(rig);
  EXPECT_EQ(paper.options.aperture, ga::ApertureModel::averaged);
  EXPECT_NEAR(paper.options.aperture_options.detector_half_angle, std::atan(2.0 / 229.0), 1e-12);
  EXPECT_EQ(paper.options.selection, ga::FitOptions::Selection::incidence);

  json changed = gd::to_json(paper);
  changed["models"] = {"phong", "ggx"};
  changed["incidence"] = 30.0;
  changed["side"] = "transmission";
  changed["aperture"] = "point";
  changed["loss"] = "huber";
  changed["starts"] = 4;
  changed["fit_scale"] = true;
  changed["trust_region"] = "dogleg";
  changed["relative_sigma_floor"] = 0.02;
  const gd::FitSettings s = gd::fit_settings_from_json(changed, paper);
  EXPECT_EQ(s.options.models, (std::vector<ga::Distribution>{ga::Distribution::phong, ga::Distribution::ggx}));
  EXPECT_NEAR(s.options.incidence, ga::deg_to_rad(30.0), 1e-15);
  ASSERT_TRUE(s.options.side.has_value());
  EXPECT_EQ(*s.options.side, ga::Side::transmission);
  EXPECT_EQ(s.options.aperture, ga::ApertureModel::point);
  EXPECT_EQ(s.options.loss, ga::LossKind::huber);
  EXPECT_EQ(s.options.starts, 4);
  EXPECT_TRUE(s.options.fit_scale);
  EXPECT_EQ(s.options.trust_region, ga::FitOptions::TrustRegion::dogleg);
  EXPECT_DOUBLE_EQ(s.input.relative_sigma_floor, 0.02);
  // What is stored parses back to the same settings, whatever the defaults.
  const gd::FitSettings back = gd::fit_settings_from_json(gd::to_json(s), gd::FitSettings{});
  EXPECT_EQ(gd::to_json(back), gd::to_json(s));
  // Fields left out keep the defaults.
  const gd::FitSettings partial = gd::fit_settings_from_json(json{{"models", {"beckmann"}}}, paper);
  EXPECT_EQ(partial.options.models, std::vector<ga::Distribution>{ga::Distribution::beckmann});
  EXPECT_EQ(partial.options.aperture, ga::ApertureModel::averaged);

  auto message = [&](const json& j) -> std::string {
    try {
      gd::fit_settings_from_json(j, paper);
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "";
  };
  EXPECT_NE(message(json{{"modles", {"ggx"}}}).find("'modles' is not a fit setting"), std::string::npos);
  EXPECT_NE(message(json{{"models", {"cook"}}}).find("unknown model 'cook'"), std::string::npos);
  EXPECT_NE(message(json{{"models", {"ggx", "ggx"}}}).find("twice"), std::string::npos);
  EXPECT_NE(message(json{{"aperture", "wide"}}).find("point, averaged"), std::string::npos);
  EXPECT_NE(message(json{{"starts", "many"}}).find("'starts' must be an integer"), std::string::npos);
  EXPECT_NE(message(json{{"alpha_min", 5.0}, {"alpha_max", 1.0}}), "");
  EXPECT_NE(message(json::array()), "");
}

TEST_F(FitInputTest, FitOfAStoredRunIsStoredWithItsSettings) {
  const gp::Rig rig = example_rig();
  gd::Store store((dir_ / "gonio.db").string());
  const double alpha = 0.394;
  const std::int64_t id = synthetic_run(store, rig, {0.0, 30.0, 60.0}, "air", alpha, 0.02);
  const json request{{"aperture", "point"}, {"models", {"ggx", "beckmann"}}};
  const gd::StoredFit fit = gd::fit_stored_run(store, id, request, "test");
  ASSERT_EQ(fit.report.fits.size(), 2u);
  ASSERT_TRUE(fit.report.fits[0].ok) << fit.report.fits[0].refusal;
  // Noise-free GGX data fitted with the point model at normal incidence only.
  EXPECT_NEAR(fit.report.fits[0].alpha, alpha, 1e-4 * alpha);
  ASSERT_TRUE(fit.report.best.has_value());
  EXPECT_EQ(*fit.report.best, ga::Distribution::ggx);
  // Normal incidence: the stored points with a positive value (past a limit angle the air-to-glass
  // transmission lobe is exactly 0, which the default policy drops).
  std::size_t positive = 0;
  const auto points = store.planned_points(id);
  for (const auto& x : store.samples(id))
    positive += points[static_cast<size_t>(x.point_index)].theta_i == 0.0 && x.bsdf > 0.0;
  EXPECT_GT(positive, 20u);
  EXPECT_EQ(fit.report.samples_selected, positive);
  ASSERT_EQ(fit.report.validation[0].size(), 3u);
  for (const auto& row : fit.report.validation[0]) {
    EXPECT_EQ(row.in_fit, std::abs(row.incidence) < 1e-9);
    EXPECT_LT(row.log_rms, 1e-3);  // the exact model predicts every other incidence
  }

  const auto stored = store.fits(id);
  ASSERT_EQ(stored.size(), 1u);
  EXPECT_EQ(stored[0].id, fit.record.id);
  const json settings = json::parse(stored[0].settings_json);
  EXPECT_EQ(settings, gd::to_json(fit.settings));
  EXPECT_EQ(settings.at("aperture"), "point");
  EXPECT_NEAR(settings.at("detector_half_angle").get<double>(), ga::rad_to_deg(std::atan(2.0 / 229.0)), 1e-9);
  const json result = json::parse(stored[0].result_json);
  const ga::FitReport report = gd::fit_report_from_json(result.at("report"));
  EXPECT_EQ(gd::to_json(report), gd::to_json(fit.report));
  EXPECT_EQ(result.at("input").at("samples"), 123);

  // Reproduce: the stored settings, posted again, give the same alpha.
  const gd::StoredFit again = gd::fit_stored_run(store, id, settings, "test");
  EXPECT_DOUBLE_EQ(again.report.fits[0].alpha, fit.report.fits[0].alpha);
  EXPECT_EQ(store.fits(id).size(), 2u);

  EXPECT_THROW(gd::fit_stored_run(store, id + 100, json::object(), "test"), std::out_of_range);
  EXPECT_THROW(gd::fit_stored_run(store, id, json{{"bogus", 1}}, "test"), std::invalid_argument);
}

TEST_F(FitInputTest, AReferencesSharedErrorLeavesEachSigmaForTheScale) {
  const gp::Rig rig = example_rig();
  gd::Store store((dir_ / "gonio.db").string());
  const std::int64_t id = synthetic_run(store, rig, {0.0}, "air", 0.394, 0.02);
  gd::ReferenceRecord dark;
  dark.run_id = id;
  dark.kind = "dark";
  dark.repeats = 5;
  const std::int64_t dark_id = store.add_reference(dark);
  gd::ReferenceRecord ref = dark;
  ref.kind = "reference";
  ref.signal = 1e-5;
  ref.relative_sigma = 0.012;
  const std::int64_t first = store.add_reference(ref);
  ref.relative_sigma = 0.008;
  const std::int64_t second = store.add_reference(ref);
  auto samples = store.samples(id);
  ASSERT_GT(samples.size(), 20u);
  for (auto& x : samples) x.reference_id = x.point_index < 20 ? first : second;
  samples[5].reference_id = dark_id;  // a dark is no shared scale
  const gd::FitInput in = gd::fit_input(samples, store.planned_points(id), rig, {0.0}, store.references(id));
  ASSERT_EQ(in.samples.size(), samples.size());
  for (std::size_t k = 0; k < samples.size(); ++k) {
    const auto& m = in.samples[k];
    const double e = k == 5 ? 0.0 : samples[k].point_index < 20 ? 0.012 : 0.008;
    EXPECT_EQ(m.reference, k == 5 ? -1 : samples[k].reference_id) << k;
    EXPECT_DOUBLE_EQ(m.reference_sigma, e) << k;
    // (R3) without the shared term: sqrt(0.02^2 - e^2) of the value (past the limit angle the
    // lobe is 0: nothing to weigh).
    if (m.value > 0) {
      EXPECT_NEAR(m.sigma, std::sqrt(0.02 * 0.02 - e * e) * m.value, 1e-12 * m.value) << k;
    }
  }

  // Through the store: one reference for the whole run, so the free scale carries all of its
  // error (W_g / W = 1), added in quadrature to the covariance's part.
  const std::int64_t shared = synthetic_run(store, rig, {0.0}, "air", 0.394, 0.02, 0.01);
  const json request{{"aperture", "point"}, {"models", {"ggx"}}, {"fit_scale", true}};
  const gd::StoredFit fit = gd::fit_stored_run(store, shared, request, "test");
  const auto& f = fit.report.fits.at(0);
  ASSERT_TRUE(f.ok) << f.refusal;
  EXPECT_NEAR(f.scale_sigma_reference, 0.01 * f.scale, 1e-12);
  EXPECT_GT(f.scale_sigma, f.scale_sigma_reference);
  const json result = json::parse(store.fits(shared).at(0).result_json);
  EXPECT_DOUBLE_EQ(gd::fit_report_from_json(result.at("report")).fits.at(0).scale_sigma_reference,
                   f.scale_sigma_reference);
}

TEST_F(FitInputTest, GlassSideRunFitsWithSwappedIndices) {
  const gp::Rig rig = example_rig();
  gd::Store store((dir_ / "gonio.db").string());
  const std::int64_t id = synthetic_run(store, rig, {0.0, 20.0}, "glass", 0.2, 0.02);
  const gd::StoredFit fit = gd::fit_stored_run(store, id, json{{"aperture", "point"}, {"models", {"ggx"}}}, "test");
  ASSERT_TRUE(fit.report.fits[0].ok) << fit.report.fits[0].refusal;
  EXPECT_NEAR(fit.report.fits[0].alpha, 0.2, 1e-4 * 0.2);
}

}  // namespace
