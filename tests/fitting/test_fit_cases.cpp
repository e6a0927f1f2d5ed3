// The fitting stage on stiff and extreme data (issue 6): each case sweeps gonio-sim's simulated
// sample through goniod (short plans written here), then fits the stored run with
// daemon::fit_stored_run on the database, as POST /v1/runs/{id}/fits does. Each case converges to
// alpha within a stated tolerance of the truth, with a finite sigma that covers the error; never
// NaN, never a silent wrong answer, and no case passes by being refused. Every case prints one "FITCASE" row (truth,
// alpha +- sigma, relative error, best model, wall time):
//   ctest --test-dir build -R FittingCases --verbose | grep FITCASE
#include <gtest/gtest.h>
#include <sqlite3.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <string>

#include "gonio/daemon/fit_input.hpp"
#include "gonio/daemon/store.hpp"
#include "rig_harness.hpp"

namespace gonio::test {
namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

// A one-incidence transmission plan: a coarse range and a fine one around the refracted direction.
struct PlanSpec {
  double incidence = 0.0;
  double from = -80.0, to = 80.0, step = 5.0;
  double refine_half_width = 0.0, refine_step = 1.0;  // 0: no refinement
  std::string lit_from = "air";
  int repeats = 2;
};

std::string plan_toml(const PlanSpec& p) {
  std::ostringstream s;
  s << "[plan]\nname = \"fitting case\"\n\n[sweep]\nincidences = [" << p.incidence
    << "]\nsides = [\"transmission\"]\nlit_from = \"" << p.lit_from << "\"\n\n"
    << "[[sweep.outgoing]]\nside = \"transmission\"\nfrom = " << p.from << "\nto = " << p.to
    << "\nstep = " << p.step << "\n\n";
  if (p.refine_half_width > 0.0)
    s << "[sweep.refine]\nnear_refraction = { half_width = " << p.refine_half_width
      << ", step = " << p.refine_step << " }\n\n";
  s << "[acquisition]\nintegration = 0.1\nrepeats = " << p.repeats
    << "\nreference_every = 0\ndark_every = 0\ndrift_limit = 0.05\nretries = 3\n";
  return s.str();
}

// Runs `plan` on a fresh simulated rig to completion and stops both processes; the database stays
// in the rig's folder until `rig` is destroyed.
std::int64_t sweep(SimulatedRig& rig, const PlanSpec& plan) {
  auto [status, body] = rig.post("/v1/runs", {{"plan_toml", plan_toml(plan)}, {"plan_name", "case.toml"}});
  if (status != 201) throw std::runtime_error("plan refused: " + body.dump());
  const std::int64_t run = body.at("id").get<std::int64_t>();
  const auto done = rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, 120);
  if (done.at("state") != "completed") throw std::runtime_error("run ended " + done.dump());
  rig.stop();
  return run;
}

RigOptions sample(const std::string& model, double alpha) {
  RigOptions o;
  o.time_scale = 200;
  o.sample_model = model;
  o.alpha = alpha;
  return o;
}

const analysis::ModelFit* fit_of(const analysis::FitReport& r, analysis::Distribution d) {
  for (const auto& f : r.fits)
    if (f.distribution == d) return &f;
  return nullptr;
}

// Every number a report holds is finite (ok or refused).
void expect_finite(const analysis::FitReport& r) {
  for (const auto& f : r.fits) {
    for (double x : {f.alpha, f.alpha_sigma, f.cost, f.chi2, f.reduced_chi2, f.aic, f.bic, f.log_rms})
      EXPECT_TRUE(std::isfinite(x)) << analysis::to_string(f.distribution) << " has a non-finite number";
    if (!f.ok) {
      EXPECT_FALSE(f.refusal.empty()) << "a refused fit must say why";
    }
  }
}

void row(const char* name, const std::string& model, double truth, const analysis::ModelFit& f,
         const analysis::FitReport& r, double seconds) {
  const std::string best = r.best ? analysis::to_string(*r.best) : "-";
  if (f.ok)
    std::printf("FITCASE | %-22s | %-8s %-6g | %.5g +- %.2g | %+.2f %% | chi2/dof %.3g | best %-8s | %.1f s\n",
                name, model.c_str(), truth, f.alpha, f.alpha_sigma, 100.0 * (f.alpha / truth - 1.0),
                f.reduced_chi2, best.c_str(), seconds);
  else
    std::printf("FITCASE | %-22s | %-8s %-6g | refused: %s | best %-8s | %.1f s\n", name, model.c_str(),
                truth, f.refusal.c_str(), best.c_str(), seconds);
  std::fflush(stdout);
}

double since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// A converged fit (a refusal fails, naming its reason) within `tolerance` (relative) of the
// truth, with a finite positive sigma that covers the error (4 sigma).
void expect_converged(const analysis::ModelFit& f, double truth, double tolerance) {
  ASSERT_TRUE(f.ok) << "refused: " << f.refusal;
  EXPECT_NEAR(f.alpha, truth, tolerance * truth) << f.termination;
  EXPECT_TRUE(std::isfinite(f.alpha_sigma));
  EXPECT_GT(f.alpha_sigma, 0.0);
  EXPECT_LT(std::abs(f.alpha - truth), 4.0 * f.alpha_sigma) << "sigma " << f.alpha_sigma << " does not cover the error";
}

// The stored run fitted with GGX alone (`request` adds settings), checked finite and printed as
// a FITCASE row; the fit is fits.at(0) of its report.
daemon::StoredFit fit_ggx(const SimulatedRig& rig, std::int64_t run, json request, const char* name, double truth,
                          Clock::time_point t0) {
  request["models"] = {"ggx"};
  daemon::Store store(rig.db_file());
  daemon::StoredFit fit = daemon::fit_stored_run(store, run, request, "test");
  expect_finite(fit.report);
  EXPECT_EQ(fit.report.fits.size(), 1u);
  row(name, "ggx", truth, fit.report.fits.at(0), fit.report, since(t0));
  return fit;
}

TEST(FittingCases, AntiGlareBeckmannApertureAveragedRecoversAlphaPointFitIsBiased) {
  const auto t0 = Clock::now();
  // Beckmann 0.023: the transmitted lobe is about (1 - 1/n) alpha = 0.45 deg wide, the detector
  // cone 0.50 deg (the rig file's aperture table): the detector smears the lobe.
  SimulatedRig rig(sample("beckmann", 0.023));
  PlanSpec plan;
  plan.from = -20, plan.to = 20, plan.step = 2, plan.refine_half_width = 2.5, plan.refine_step = 0.1;
  const auto run = sweep(rig, plan);
  daemon::Store store(rig.db_file());
  const auto averaged = daemon::fit_stored_run(store, run, json::object(), "test");
  const auto point = daemon::fit_stored_run(store, run, {{"aperture", "point"}}, "test");
  const double seconds = since(t0);
  expect_finite(averaged.report);
  expect_finite(point.report);
  const auto* fa = fit_of(averaged.report, analysis::Distribution::beckmann);
  const auto* fp = fit_of(point.report, analysis::Distribution::beckmann);
  ASSERT_TRUE(fa && fp);
  row("anti-glare averaged", "beckmann", 0.023, *fa, averaged.report, seconds);
  row("anti-glare point", "beckmann", 0.023, *fp, point.report, seconds);
  ASSERT_TRUE(fa->ok) << fa->refusal;
  EXPECT_NEAR(fa->alpha, 0.023, 0.03 * 0.023);
  EXPECT_GT(fa->alpha_sigma, 0.0);
  const double averaged_error = std::abs(fa->alpha / 0.023 - 1.0);
  // The point model converges, biased (+25 %) far beyond the averaged fit's error.
  ASSERT_TRUE(fp->ok) << fp->refusal;
  const double point_bias = fp->alpha / 0.023 - 1.0;
  std::printf("FITCASE | anti-glare point bias %+.1f %% against averaged error %.2f %%\n", 100 * point_bias,
              100 * averaged_error);
  EXPECT_GT(point_bias, 0.1);
  EXPECT_GT(std::abs(point_bias), 10.0 * averaged_error);
}

void ggx_family_case(const char* name, double truth, double tolerance) {
  const auto t0 = Clock::now();
  SimulatedRig rig(sample("ggx", truth));
  PlanSpec plan;
  plan.refine_half_width = 10, plan.refine_step = 1;
  const auto run = sweep(rig, plan);
  daemon::Store store(rig.db_file());
  const auto fit = daemon::fit_stored_run(store, run, json::object(), "test");
  expect_finite(fit.report);
  const auto* f = fit_of(fit.report, analysis::Distribution::ggx);
  ASSERT_TRUE(f);
  row(name, "ggx", truth, *f, fit.report, since(t0));
  ASSERT_TRUE(f->ok) << f->refusal;
  EXPECT_NEAR(f->alpha, truth, tolerance * truth);
  EXPECT_GT(f->alpha_sigma, 0.0);
  // The right model's chi2 per degree of freedom is near 1 (fit_input's sigma floor matches the
  // noise); the wrong families' are orders of magnitude above, and the comparison says so.
  EXPECT_GT(f->reduced_chi2, 0.3);
  EXPECT_LT(f->reduced_chi2, 3.0);
  EXPECT_NE(fit.report.comparison.find("does not describe the data"), std::string::npos)
      << fit.report.comparison;
  ASSERT_TRUE(fit.report.best.has_value()) << fit.report.comparison;
  EXPECT_EQ(*fit.report.best, analysis::Distribution::ggx) << fit.report.comparison;
  // GGX data fitted by the other families: each either converges inside its bounds or says why.
  for (const auto& other : fit.report.fits) {
    if (other.distribution != analysis::Distribution::ggx && other.ok) {
      EXPECT_GT(other.aic, f->aic) << analysis::to_string(other.distribution);
    }
  }
  // goniod stored each incident reference with its repeats and relative uncertainty; a free
  // scale carries that shared error, so the simulator's calibration (scale 1) is within it.
  int references = 0;
  for (const auto& r : store.references(run)) {
    if (r.kind != "reference") continue;
    ++references;
    EXPECT_GE(r.repeats, 5);
    EXPECT_GT(r.relative_sigma, 0.0);
    EXPECT_LT(r.relative_sigma, 0.01);
  }
  EXPECT_GT(references, 0);
  const auto scaled = fit_ggx(rig, run, {{"fit_scale", true}}, name, truth, t0);
  const auto& s = scaled.report.fits.at(0);
  ASSERT_TRUE(s.ok) << s.refusal;
  std::printf("FITCASE | %s free scale %.5f +- %.5f (references' part %.5f)\n", name, s.scale, s.scale_sigma,
              s.scale_sigma_reference);
  EXPECT_GT(s.scale_sigma_reference, 0.0);
  EXPECT_NEAR(s.scale, 1.0, 3.0 * s.scale_sigma);
}

TEST(FittingCases, GroundGlassGgxWithinOnePercentAndGgxWins) { ggx_family_case("ground glass", 0.394, 0.01); }
TEST(FittingCases, AcidEtchedGgxWithinTwoPercentAndGgxWins) { ggx_family_case("acid-etched", 0.553, 0.02); }

TEST(FittingCases, NearlySmoothSurfaceConvergesWithinOnePercent) {
  const auto t0 = Clock::now();
  SimulatedRig rig(sample("ggx", 1e-3));
  PlanSpec plan;
  plan.from = -20, plan.to = 20, plan.step = 2, plan.refine_half_width = 1.5, plan.refine_step = 0.1;
  const auto fit = fit_ggx(rig, sweep(rig, plan), json::object(), "nearly smooth", 1e-3, t0);
  const auto& f = fit.report.fits.at(0);
  // A lobe twenty times narrower than the detector cone: the aperture-averaged fit still finds
  // it (-0.06 %, sigma 0.04 %).
  expect_converged(f, 1e-3, 0.01);
}

TEST(FittingCases, VeryRoughSurfaceConverges) {
  const auto t0 = Clock::now();
  SimulatedRig rig(sample("ggx", 1.0));
  PlanSpec plan;
  plan.refine_half_width = 0;
  const auto fit = fit_ggx(rig, sweep(rig, plan), json::object(), "very rough", 1.0, t0);
  const auto& f = fit.report.fits.at(0);
  expect_converged(f, 1.0, 0.03);
}

TEST(FittingCases, LitFromGlassNearTheCriticalAngle) {
  const auto t0 = Clock::now();
  RigOptions o = sample("ggx", 0.394);
  o.lit_from = "glass";
  SimulatedRig rig(o);
  // theta_c = asin(1/1.51) = 41.5 deg: at 40 deg the refracted ray leaves at 76 deg, and much of
  // the lobe is past the critical angle (totally reflected).
  PlanSpec plan;
  plan.incidence = 40, plan.lit_from = "glass", plan.refine_half_width = 10, plan.refine_step = 1;
  const auto fit = fit_ggx(rig, sweep(rig, plan), {{"incidence", 40.0}}, "glass side, 40 deg", 0.394, t0);
  const auto& f = fit.report.fits.at(0);
  expect_converged(f, 0.394, 0.03);
}

TEST(FittingCases, SaturatedPointsAreLeftOut) {
  const auto t0 = Clock::now();
  RigOptions o = sample("ggx", 0.394);
  // Detector queries overload now and then (the references are read before the first point).
  o.faults_toml =
      "[[fault]]\nkind = \"detector.saturate\"\nafter = 20\n"
      "[[fault]]\nkind = \"detector.saturate\"\nafter = 30\n"
      "[[fault]]\nkind = \"detector.saturate\"\nafter = 44\n";
  SimulatedRig rig(o);
  PlanSpec plan;
  plan.refine_half_width = 10, plan.refine_step = 1;
  const auto fit = fit_ggx(rig, sweep(rig, plan), json::object(), "saturated points", 0.394, t0);
  const auto input = json::parse(fit.record.result_json).at("input");
  EXPECT_GT(input.at("overload").get<int>(), 0) << input.dump();
  EXPECT_GT(fit.report.samples_left_out, 0u);
  const auto& f = fit.report.fits.at(0);
  ASSERT_TRUE(f.ok) << f.refusal;
  EXPECT_NEAR(f.alpha, 0.394, 0.01 * 0.394);
}

// gonio-sim has no fault that returns a plausible but wrong reading (garble is refused by the
// driver), so the outliers are written into a copy of the database: three normal-incidence samples
// near the peak multiplied or divided by 20.
TEST(FittingCases, WildOutliersAreDownWeighted) {
  const auto t0 = Clock::now();
  SimulatedRig rig(sample("ggx", 0.394));
  PlanSpec plan;
  plan.refine_half_width = 10, plan.refine_step = 1;
  const auto run = sweep(rig, plan);
  const std::string copy = rig.dir() + "/outliers.db";
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(rig.db_file().c_str(), &db), SQLITE_OK);
    const std::string sql = "VACUUM INTO '" + copy + "'";
    ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr), SQLITE_OK) << sqlite3_errmsg(db);
    sqlite3_close(db);
    ASSERT_EQ(sqlite3_open(copy.c_str(), &db), SQLITE_OK);
    const std::string update =
        "UPDATE samples SET bsdf = bsdf * CASE point_idx % 2 WHEN 0 THEN 20.0 ELSE 0.05 END "
        "WHERE run_id = " + std::to_string(run) +
        " AND point_idx IN (SELECT idx FROM planned_points WHERE run_id = " + std::to_string(run) +
        " AND (abs(abs(theta_o) - 5.0) < 1e-6 OR abs(abs(theta_o) - 10.0) < 1e-6))";
    ASSERT_EQ(sqlite3_exec(db, update.c_str(), nullptr, nullptr, nullptr), SQLITE_OK) << sqlite3_errmsg(db);
    EXPECT_EQ(sqlite3_changes(db), 2) << "expected to corrupt the samples at 5 and 10 deg";
    sqlite3_close(db);
  }
  daemon::Store store(copy);
  const auto robust = daemon::fit_stored_run(store, run, {{"models", {"ggx"}}}, "test");
  const auto plain = daemon::fit_stored_run(store, run, {{"models", {"ggx"}}, {"loss", "none"}}, "test");
  expect_finite(robust.report);
  expect_finite(plain.report);
  const auto& f = robust.report.fits.at(0);
  const auto& p = plain.report.fits.at(0);
  row("outliers, cauchy loss", "ggx", 0.394, f, robust.report, since(t0));
  row("outliers, no loss", "ggx", 0.394, p, plain.report, since(t0));
  ASSERT_TRUE(f.ok) << f.refusal;
  EXPECT_NEAR(f.alpha, 0.394, 0.01 * 0.394);
  // Even discounted by the Cauchy loss (which grows as log r^2) two residuals of ~1000 sigma
  // leave the robust chi2 well above 1: the comparison warns of a wrong model or outliers.
  EXPECT_NE(robust.report.comparison.find("outliers"), std::string::npos) << robust.report.comparison;
  // Without the robust loss the outliers pull the fit off (+4 %), but not silently: the misfit
  // is taken as noise (White's sandwich, fit.hpp), whose sigma covers the error.
  ASSERT_TRUE(p.ok) << p.refusal;
  EXPECT_GT(std::abs(p.alpha - 0.394), 3.0 * std::abs(f.alpha - 0.394));
  EXPECT_LT(std::abs(p.alpha - 0.394), 3.0 * p.alpha_sigma);
}

void few_points_case(const char* name, double step, double tolerance) {
  const auto t0 = Clock::now();
  SimulatedRig rig(sample("ggx", 0.394));
  PlanSpec plan;
  plan.from = -80, plan.to = 80, plan.step = step, plan.refine_half_width = 0;
  const auto fit = fit_ggx(rig, sweep(rig, plan), json::object(), name, 0.394, t0);
  const auto& f = fit.report.fits.at(0);
  std::printf("FITCASE | %s: %zu samples stored, %zu usable; input %s\n", name, fit.report.samples_total,
              fit.report.samples_selected, json::parse(fit.record.result_json).at("input").dump().c_str());
  expect_converged(f, 0.394, tolerance);
}

// theta_o 0, 30, 60 deg after symmetry, and 0, 20, 40, 60, 80; three points usable in each (the
// rest past the transmission cutoff), the fewest the fit accepts for one parameter: -0.09 % and
// -0.02 %, sigma 0.1 %.
TEST(FittingCases, ThreePointSweepConvergesWithinOnePercent) { few_points_case("3-point sweep", 30, 0.01); }
TEST(FittingCases, FivePointSweepConvergesWithinOnePercent) { few_points_case("5-point sweep", 20, 0.01); }

}  // namespace
}  // namespace gonio::test
