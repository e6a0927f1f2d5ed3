// gonioctl plan as an operator runs it (offline, no goniod): the paper's plan on the example rig,
// a target sigma(alpha); the proposed plan is saved from stdout and run through gonioctl plan
// again, and checked against the library's Fisher prediction on the same expanded points.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <regex>
#include <sstream>
#include <string>

#include "gonio/analysis/design.hpp"
#include "gonio/daemon/fit_input.hpp"
#include "gonio/daemon/plan.hpp"
#include "gonio/protocol/rig.hpp"
#include "run_command.hpp"

using gonio::test::run_command;
namespace ga = gonio::analysis;
namespace gd = gonio::daemon;

namespace {

const std::string kBin = GONIOCTL_BIN;
const std::string kRig = std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml";
const std::string kPaper = std::string(GONIO_SOURCE_DIR) + "/plans/paper.toml";

struct Line {
  std::size_t points = 0;
  double rig_time = 0, sigma = 0;
};

// "...: N points (M fitted), estimated rig time T s, predicted sigma(alpha) S" after `label`.
Line parse_line(const std::string& text, const std::string& label) {
  const std::regex re(label + "[^\\n]*: ([0-9]+) points \\([0-9]+ fitted\\), estimated rig time ([0-9.]+) s, "
                              "predicted sigma\\(alpha\\) ([0-9.eE+-]+)");
  std::smatch m;
  if (!std::regex_search(text, m, re)) {
    ADD_FAILURE() << "no '" << label << "' line in:\n" << text;
    return {};
  }
  return {std::stoul(m[1]), std::stod(m[2]), std::stod(m[3])};
}

std::string write_file(const std::string& name, const std::string& text) {
  const std::string path = ::testing::TempDir() + "/" + name;
  std::ofstream(path) << text;
  return path;
}

// The library's prediction on a plan file, computed here independently of gonioctl: every
// unmasked point at normal incidence, aperture-averaged with the rig's cone, 1 % noise.
double library_sigma(const std::string& plan_path) {
  const auto rig = gonio::protocol::load_rig(kRig);
  const auto plan = gd::load_plan(plan_path, rig);
  const auto expanded = gd::expand_plan(plan, rig);
  std::vector<ga::PlannedPoint> points;
  for (const auto& sp : expanded.points) {
    if (sp.masked || std::abs(sp.point.theta_i) > 1e-9) continue;
    const auto d = ga::directions_from_point(sp.point);
    ga::PlannedPoint p;
    p.wi = d.wi;
    p.wo = d.wo;
    p.eta_i = 1.0;
    p.eta_t = rig.sample.index;
    points.push_back(p);
  }
  ga::DesignOptions design;
  design.noise.relative = 0.01;
  design.aperture = gd::aperture_of(rig);
  const auto r = ga::predict_sigma({ga::Distribution::ggx, 0.394}, points, design);
  EXPECT_TRUE(r.ok) << r.refusal;
  return r.sigma_alpha;
}

}  // namespace

TEST(GonioctlPlan, ProposesAShorterPlanThatReachesTheTargetAndRunsAgain) {
  const double paper_sigma = library_sigma(kPaper);
  const double target = 4.0 * paper_sigma;  // a looser target than the paper's sweep reaches
  std::ostringstream t;
  t << target;
  const auto r = run_command({kBin, "plan", kPaper, "--rig", kRig, "--target-sigma", t.str()});
  ASSERT_EQ(r.exit_code, 0) << r.err << r.out;
  const Line given = parse_line(r.out, "# given plan");
  const Line proposed = parse_line(r.out, "proposed");
  EXPECT_NEAR(given.sigma, paper_sigma, 2e-3 * paper_sigma) << r.out;
  EXPECT_LE(proposed.sigma, target);
  EXPECT_LT(proposed.rig_time, given.rig_time);
  EXPECT_LT(proposed.points, given.points);

  // Stdout is a plan file: saved as is, the planner accepts it, gonioctl plan predicts the same
  // sigma for it as written, and the library agrees.
  const std::string saved = write_file("proposed.toml", r.out);
  const auto rig = gonio::protocol::load_rig(kRig);
  const auto expanded = gd::expand_plan(gd::load_plan(saved, rig), rig);
  EXPECT_EQ(expanded.points.size() - static_cast<std::size_t>(expanded.masked), proposed.points);
  EXPECT_NEAR(expanded.estimate.total(), proposed.rig_time, 0.05 + 1e-3 * proposed.rig_time);
  EXPECT_NEAR(library_sigma(saved), proposed.sigma, 2e-3 * proposed.sigma);
  const auto again = run_command({kBin, "plan", saved, "--rig", kRig, "--target-sigma", t.str()});
  ASSERT_EQ(again.exit_code, 0) << again.err;
  EXPECT_NEAR(parse_line(again.out, "# given plan").sigma, proposed.sigma, 1e-3 * proposed.sigma);
  EXPECT_LE(parse_line(again.out, "proposed").rig_time, proposed.rig_time + 1e-6);

  // A tighter target costs more rig time.
  std::ostringstream tight;
  tight << 0.5 * target;
  const auto longer = run_command({kBin, "plan", kPaper, "--rig", kRig, "--target-sigma", tight.str()});
  ASSERT_EQ(longer.exit_code, 0) << longer.err;
  EXPECT_GT(parse_line(longer.out, "proposed").rig_time, proposed.rig_time);
}

TEST(GonioctlPlan, OutputFileAndOtherModels) {
  const std::string out = ::testing::TempDir() + "/antiglare.toml";
  const auto r = run_command({kBin, "plan", kPaper, "--rig", kRig, "--target-sigma", "1e-4", "--model", "beckmann",
                              "--alpha", "0.023", "--fit-only", "-o", out});
  ASSERT_EQ(r.exit_code, 0) << r.err << r.out;
  EXPECT_NE(r.out.find("written to " + out), std::string::npos) << r.out;
  const auto rig = gonio::protocol::load_rig(kRig);
  const auto plan = gd::load_plan(out, rig);
  EXPECT_EQ(plan.incidences, std::vector<double>{0.0});  // --fit-only: the fitted incidence only
  EXPECT_LE(parse_line(r.out, "proposed").sigma, 1e-4);
}

TEST(GonioctlPlan, UnreachableTargetExitsTwoWithTheClosest) {
  const auto r = run_command({kBin, "plan", kPaper, "--rig", kRig, "--target-sigma", "1e-7"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("no plan in the search space reaches sigma(alpha) <= 1e-07"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("# closest:"), std::string::npos) << r.err;
  EXPECT_TRUE(r.out.empty()) << r.out;
}

TEST(GonioctlPlan, BadInputIsNamed) {
  auto r = run_command({kBin, "plan", kPaper, "--rig", kRig, "--target-sigma", "-1"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--target-sigma must be a positive number"), std::string::npos) << r.err;
  r = run_command({kBin, "plan", kPaper, "--rig", kRig});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--target-sigma"), std::string::npos) << r.err;
  const std::string bad = write_file("bad.toml", "[plan]\nname = \"x\"\n[sweep]\nincidences = [0.0]\n");
  r = run_command({kBin, "plan", bad, "--rig", kRig, "--target-sigma", "0.01"});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.err.find("plan refused: "), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("bad.toml"), std::string::npos) << r.err;
  r = run_command({kBin, "plan", kPaper, "--rig", "/nonexistent/rig.toml", "--target-sigma", "0.01"});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.err.find("rig file refused"), std::string::npos) << r.err;
}
