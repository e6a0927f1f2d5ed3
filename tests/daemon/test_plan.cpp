// Plans: parsing with file:line errors, expansion (refinement, symmetry, masking), the check
// against the rig before any motion, and the planner's order and estimate.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <fstream>
#include <map>
#include <numbers>
#include <sstream>

#include "gonio/daemon/plan.hpp"

namespace gd = gonio::daemon;
namespace ga = gonio::analysis;
namespace gp = gonio::protocol;

namespace {

gp::Rig example_rig() { return gp::load_rig(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml"); }

const char* kMinimal = R"(
[plan]
name = "t"
[sweep]
incidences = [30.0]
sides = ["transmission"]
[[sweep.outgoing]]
side = "transmission"
from = -40.0
to = 40.0
step = 10.0
[acquisition]
integration = 0.1
)";

std::string refusal(const std::string& text, const gp::Rig& rig) {
  try {
    gd::expand_plan(gd::parse_plan(text, "bad.toml", rig), rig);
  } catch (const gd::PlanError& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST(Plan, ExamplePlansParseAndExpand) {
  const gp::Rig rig = example_rig();
  for (const char* name : {"paper", "quick-normal"}) {
    const std::string path = std::string(GONIO_SOURCE_DIR) + "/plans/" + name + ".toml";
    const gd::Plan plan = gd::load_plan(path, rig);
    const gd::ExpandedPlan expanded = gd::expand_plan(plan, rig);
    EXPECT_GT(expanded.points.size(), 10u) << name;
    EXPECT_GT(expanded.estimate.total(), 0.0) << name;
    for (const auto& p : expanded.points) {
      if (p.masked) continue;
      for (const auto& axis : rig.axes) {
        const double target = axis.role == gp::AxisRole::sample_rotation ? p.axes.sample : p.axes.detector;
        EXPECT_TRUE(axis.soft_limits.contains(target)) << name << " axis " << axis.name;
      }
    }
  }
}

TEST(Plan, SymmetryDropsMirrorPointsAtNormalIncidence) {
  const gp::Rig rig = example_rig();
  const gd::Plan plan = gd::load_plan(std::string(GONIO_SOURCE_DIR) + "/plans/quick-normal.toml", rig);
  const gd::ExpandedPlan expanded = gd::expand_plan(plan, rig);
  EXPECT_GT(expanded.dropped_by_symmetry, 0);
  for (const auto& p : expanded.points) EXPECT_GE(p.point.theta_o, -1e-9);
  gd::Plan anisotropic = plan;
  anisotropic.isotropic = false;
  const gd::ExpandedPlan full = gd::expand_plan(anisotropic, rig);
  EXPECT_EQ(full.dropped_by_symmetry, 0);
  EXPECT_EQ(full.points.size(), expanded.points.size() + static_cast<size_t>(expanded.dropped_by_symmetry));
}

TEST(Plan, RefinementAddsPointsNearTheRefractedDirection) {
  const gp::Rig rig = example_rig();
  std::string text = kMinimal;
  const auto coarse = gd::expand_plan(gd::parse_plan(text, "t.toml", rig), rig);
  const std::string refined_text = std::string(kMinimal).replace(
      std::string(kMinimal).find("[acquisition]"), 13,
      "[sweep.refine]\nnear_refraction = { half_width = 4.0, step = 1.0 }\n[acquisition]");
  const auto refined = gd::expand_plan(gd::parse_plan(refined_text, "t.toml", rig), rig);
  EXPECT_GT(refined.points.size(), coarse.points.size());
  const double theta_t = std::asin(std::sin(ga::deg_to_rad(30)) / rig.sample.index);
  int near = 0;
  for (const auto& p : refined.points)
    if (std::abs(p.point.theta_o - theta_t) <= ga::deg_to_rad(4.0) + 1e-9) ++near;
  EXPECT_GE(near, 8);
}

TEST(Plan, ReflectionIntoTheSourceIsMasked) {
  const gp::Rig rig = example_rig();
  // Retro-reflection: theta_o = -theta_i puts the detector on the source.
  const std::string text = R"(
[plan]
name = "retro"
[sweep]
incidences = [20.0]
sides = ["reflection"]
[[sweep.outgoing]]
side = "reflection"
from = -30.0
to = 30.0
step = 1.0
[acquisition]
integration = 0.1
)";
  const auto expanded = gd::expand_plan(gd::parse_plan(text, "retro.toml", rig), rig);
  EXPECT_GT(expanded.masked, 0);
  for (const auto& p : expanded.points)
    if (std::abs(p.point.theta_o + ga::deg_to_rad(20)) < 1e-9) {
      EXPECT_TRUE(p.masked);
    }
  std::string refuse = text;
  refuse += "blocked = \"refuse\"\n";
  const std::string message = refusal(refuse, rig);
  EXPECT_NE(message.find("blocked by 'detector shadows the source'"), std::string::npos) << message;
}

TEST(Plan, BadPlansAreRefusedWithTheirPlace) {
  const gp::Rig rig = example_rig();
  struct Bad {
    std::string text;
    std::string expected;
  };
  auto with = [](const std::string& from, const std::string& to) {
    std::string s = kMinimal;
    const auto at = s.find(from);
    EXPECT_NE(at, std::string::npos) << from;
    return s.replace(at, from.size(), to);
  };
  const std::vector<Bad> cases = {
      {with("name = \"t\"", "name = \"t\"\ncolour = 3"),
       "bad.toml:4:1: unknown key 'colour' in [plan] (known keys: name, description)"},
      {with("incidences = [30.0]", "incidences = []"),
       "bad.toml:5:14: incidences in [sweep] has 0 elements, expected at least 1"},
      {with("incidences = [30.0]", "incidences = [95.0]"),
       "bad.toml:5:15: incidences (element 1) = 95.0 in [sweep] is outside (-90, 90) (give a value in (-90, 90) degrees)"},
      {with("step = 10.0", "step = 0.0"),
       "bad.toml:11:8: step = 0.0 in [sweep.outgoing 1] must be positive (give a value > 0 degrees)"},
      {with("from = -40.0", "from = 50.0"), "bad.toml:9:8: from = 50.0 > to = 40.0 in [sweep.outgoing 1] (write the range with from <= to"},
      {with("sides = [\"transmission\"]", "sides = [\"reflection\"]"), "range for a side not listed in 'sides'"},
      {with("sides = [\"transmission\"]", "sides = [\"transmision\"]"),
       "bad.toml:6:10: sides (element 1) = \"transmision\" in [sweep] is not one of reflection | transmission (did you mean \"transmission\"?)"},
      {with("sides = [\"transmission\"]", "sides = [\"transmission\", \"transmission\"]"), "side \"transmission\" listed twice"},
      {with("integration = 0.1", "integration = -1"),
       "bad.toml:13:15: integration = -1 in [acquisition] is outside (0, 3600] (give a value in (0, 3600] seconds)"},
      {with("integration = 0.1", "integration = 0.1\nrepeats = 0"),
       "bad.toml:14:11: repeats = 0 in [acquisition] is outside [1, 1000000] (give an integer from 1 to 1000000)"},
      {with("integration = 0.1", "integration = 0.1\nrepeats = 2.0"), "repeats in [acquisition] is a float, expected an integer"},
      {with("integration = 0.1", "integration = 0.1\nblocked = \"skip\""), "blocked = \"skip\" in [acquisition] is not one of mask | refuse"},
      {with("[sweep]", "[sweep]\nazimuths = [0.0, 45.0]"), "this rig is in-plane"},
      {with("[plan]", "[plan]\n[plan.x]"), "unknown key 'x' in [plan] (known keys: name, description)"},
      {"[plan\nname=1", "TOML syntax: "},
      {with("integration = 0.1", "integration = \"fast\""),
       "bad.toml:13:15: integration in [acquisition] is a string, expected a number (write integration as a number)"},
      {with("[acquisition]\nintegration = 0.1\n", ""), "bad.toml:1:1: missing table [acquisition]"},
      {with("step = 10.0", "step = 1e-6"), "(to - from) / step = 8e+07 in [sweep.outgoing 1] is more than 100000 points"},
  };
  for (const Bad& b : cases) {
    const std::string message = refusal(b.text, rig);
    EXPECT_NE(message.find(b.expected), std::string::npos)
        << "expected '" << b.expected << "' in: " << message;
  }
}

TEST(Plan, PointsOutsideTheSoftLimitsAreRefusedByName) {
  gp::Rig rig = example_rig();
  for (auto& axis : rig.axes)
    if (axis.role == gp::AxisRole::detector_arm) axis.soft_limits = {ga::deg_to_rad(150), ga::deg_to_rad(210)};
  const std::string message = refusal(kMinimal, rig);
  EXPECT_NE(message.find("cannot be measured on this rig (nothing has moved)"), std::string::npos) << message;
  EXPECT_NE(message.find("theta_o -40"), std::string::npos) << message;
}

TEST(Plan, TrapezoidTimeMatchesTheFormula) {
  // Triangular: never reaches cruise, t = 2 sqrt(D / a).
  EXPECT_NEAR(gd::trapezoid_time(1.0, 10.0, 4.0), 2.0 * std::sqrt(1.0 / 4.0), 1e-12);
  // Trapezoidal: D / v + v / a.
  EXPECT_NEAR(gd::trapezoid_time(100.0, 10.0, 4.0), 100.0 / 10.0 + 10.0 / 4.0, 1e-12);
  EXPECT_EQ(gd::trapezoid_time(0.0, 10.0, 4.0), 0.0);
  // Continuous at the switch-over distance v^2 / a.
  EXPECT_NEAR(gd::trapezoid_time(25.0 - 1e-9, 10.0, 4.0), gd::trapezoid_time(25.0 + 1e-9, 10.0, 4.0), 1e-6);
}

TEST(Plan, PlannerIsNoSlowerThanTheNestedLoop) {
  const gp::Rig rig = example_rig();
  const gd::Plan plan = gd::load_plan(std::string(GONIO_SOURCE_DIR) + "/plans/paper.toml", rig);
  const gd::ExpandedPlan expanded = gd::expand_plan(plan, rig);
  const auto naive = gd::estimate(plan, rig, gd::nested_loop_order(expanded.points));
  EXPECT_LE(expanded.estimate.motion, naive.motion * (1 + 1e-12));
  EXPECT_EQ(expanded.estimate.integration, naive.integration);  // same points, same work
}

TEST(Plan, FitTableAsksForAFitOnCompletion) {
  const gp::Rig rig = example_rig();
  EXPECT_FALSE(gd::parse_plan(kMinimal, "t.toml", rig).fit.requested);
  const std::string with_fit =
      std::string(kMinimal) + "[fit]\nmodels = [\"ggx\", \"phong\"]\nincidence = [0.0, 30.0]\npoint_model = true\n";
  const gd::Plan plan = gd::parse_plan(with_fit, "t.toml", rig);
  EXPECT_TRUE(plan.fit.requested);
  EXPECT_EQ(plan.fit.models, (std::vector<std::string>{"ggx", "phong"}));
  EXPECT_EQ(plan.fit.incidences_deg, (std::vector<double>{0.0, 30.0}));
  EXPECT_TRUE(plan.fit.point_model);
  EXPECT_TRUE(gd::parse_plan(std::string(kMinimal) + "[fit]\n", "t.toml", rig).fit.requested);
  EXPECT_NE(refusal(std::string(kMinimal) + "[fit]\nmodels = [\"cook\"]\n", rig)
                .find("models (element 1) = \"cook\" in [fit] is not one of ggx | beckmann | phong"),
            std::string::npos);
  EXPECT_NE(refusal(std::string(kMinimal) + "[fit]\nsolver = 1\n", rig).find("solver"), std::string::npos);
}

// The full transmitted hemisphere on the out-of-plane rig (plans/full-hemisphere.toml): the elevation
// changes with every point, so no two points share the slow axes' pose. The planner's order holds
// the same points, needs less motion than the nested loop by a margin (the first planner, arm sweeps
// per slow-axis pose chained greedily, needed twice the nested loop's), and stays near the motion
// lower bound: every point must be entered by at least its cheapest incoming move.
TEST(Plan, FullHemisphereOrderBeatsTheNestedLoopAndNearsTheBound) {
  const gp::Rig rig = gp::load_rig(std::string(GONIO_SOURCE_DIR) + "/rigs/out-of-plane.toml");
  const gd::Plan plan = gd::load_plan(std::string(GONIO_SOURCE_DIR) + "/plans/full-hemisphere.toml", rig);
  const gd::ExpandedPlan expanded = gd::expand_plan(plan, rig);
  ASSERT_GT(expanded.points.size(), 400u);
  const auto nested_points = gd::nested_loop_order(expanded.points);
  const auto naive = gd::estimate(plan, rig, nested_points);
  // The same points: every (theta_i, phi_o, theta_o) once in both orders.
  auto keys = [](const std::vector<gd::SweepPoint>& points) {
    std::vector<std::tuple<double, double, double>> out;
    for (const auto& p : points) out.emplace_back(p.point.theta_i, p.point.phi_o, p.point.theta_o);
    std::sort(out.begin(), out.end());
    return out;
  };
  EXPECT_EQ(keys(expanded.points), keys(nested_points));
  EXPECT_EQ(expanded.estimate.integration, naive.integration);
  // 0.82 with the isotropic symmetry drop (462 points; 0.73 of 1056 points before it).
  EXPECT_LT(expanded.estimate.motion, 0.85 * naive.motion);
  double bound = 0;
  for (const auto& b : expanded.points) {
    if (b.masked) continue;
    double cheapest = gd::move_time(rig, ga::AxisAngles{}, b.axes);
    for (const auto& a : expanded.points)
      if (&a != &b && !a.masked) cheapest = std::min(cheapest, gd::move_time(rig, a.axes, b.axes));
    bound += cheapest;
  }
  EXPECT_GE(expanded.estimate.motion, bound * (1 - 1e-12));
  EXPECT_LT(expanded.estimate.motion, 1.25 * bound);
  std::printf("full hemisphere: motion %.1f s planner, %.1f s nested loop, %.1f s lower bound; total %.1f s vs %.1f s\n",
              expanded.estimate.motion, naive.motion, bound, expanded.estimate.total(), naive.total());
}

// Every direction the plan names is measured, once: for an isotropic sample a direction or its
// mirror image in the plane of incidence (f depends on |phi_o - phi_i|), at normal incidence any
// azimuth; for an anisotropic one only a direction named twice (-theta_o at phi is theta_o at
// phi + 180 deg) is dropped.
TEST(Plan, EachDirectionOrItsMirrorIsMeasuredOnce) {
  const gp::Rig rig = gp::load_rig(std::string(GONIO_SOURCE_DIR) + "/rigs/out-of-plane.toml");
  gd::Plan plan = gd::load_plan(std::string(GONIO_SOURCE_DIR) + "/plans/full-hemisphere.toml", rig);
  ASSERT_TRUE(plan.isotropic);
  // Unit vector of a direction in the sample frame, x in the plane of incidence.
  auto vec = [](double theta, double phi) {
    return std::array<double, 3>{std::sin(theta) * std::cos(phi), std::sin(theta) * std::sin(phi), std::cos(theta)};
  };
  auto same = [](const std::array<double, 3>& a, const std::array<double, 3>& b) {
    return std::abs(a[0] - b[0]) < 1e-9 && std::abs(a[1] - b[1]) < 1e-9 && std::abs(a[2] - b[2]) < 1e-9;
  };
  for (bool isotropic : {true, false}) {
    plan.isotropic = isotropic;
    const gd::ExpandedPlan expanded = gd::expand_plan(plan, rig);
    size_t requested = 0;
    for (double theta_i : plan.incidences) {
      std::vector<std::array<double, 3>> kept;
      for (const auto& p : expanded.points)
        if (p.point.theta_i == theta_i) kept.push_back(vec(p.point.theta_o, p.point.phi_o));
      auto covered = [&](const std::array<double, 3>& d) {
        for (const auto& k : kept) {
          if (same(k, d)) return true;
          if (isotropic && same(k, {d[0], -d[1], d[2]})) return true;  // mirror image
          if (isotropic && theta_i == 0 && std::abs(k[2] - d[2]) < 1e-9) return true;  // any azimuth
        }
        return false;
      };
      // Never two points for one class.
      for (size_t a = 0; a < kept.size(); ++a) {
        const auto saved = kept;
        kept.erase(kept.begin() + static_cast<long>(a));
        EXPECT_FALSE(covered(saved[a])) << "theta_i " << theta_i << ": a direction measured twice";
        kept = saved;
      }
      // Every requested direction covered.
      for (double phi : plan.azimuths)
        for (double deg = -85; deg <= 85; deg += 5) {
          ++requested;
          EXPECT_TRUE(covered(vec(deg * std::numbers::pi / 180, phi))) << "theta_o " << deg << " phi " << phi;
        }
    }
    EXPECT_EQ(expanded.points.size() + static_cast<size_t>(expanded.dropped_by_symmetry), requested);
    std::printf("%s: %zu points measured for %zu requested\n", isotropic ? "isotropic" : "anisotropic",
                expanded.points.size(), requested);
  }
}

// theta_o = 0 is one direction whatever the azimuth: an out-of-plane sweep measures it once per
// incidence and side, not once per azimuth.
TEST(Plan, TheNormalDirectionIsMeasuredOncePerIncidence) {
  const gp::Rig rig = gp::load_rig(std::string(GONIO_SOURCE_DIR) + "/rigs/out-of-plane.toml");
  const gd::Plan plan = gd::load_plan(std::string(GONIO_SOURCE_DIR) + "/plans/full-hemisphere.toml", rig);
  ASSERT_GT(plan.azimuths.size(), 1u);
  const gd::ExpandedPlan expanded = gd::expand_plan(plan, rig);
  std::map<std::pair<double, int>, int> at_pole;
  for (const gd::SweepPoint& p : expanded.points)
    if (std::abs(p.point.theta_o) < 1e-9) ++at_pole[{p.point.theta_i, static_cast<int>(p.point.lobe)}];
  ASSERT_FALSE(at_pole.empty());
  for (const auto& [key, n] : at_pole) EXPECT_EQ(n, 1) << "theta_i " << key.first << " rad: " << n << " points at theta_o = 0";
}

