// Plans: parsing with file:line errors, expansion (refinement, symmetry, masking), the check
// against the rig before any motion, and the planner's order and estimate.
#include <gtest/gtest.h>

#include <array>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <map>
#include <new>
#include <numbers>
#include <sstream>

#include "gonio/daemon/plan.hpp"

namespace gd = gonio::daemon;
namespace ga = gonio::analysis;
namespace gp = gonio::protocol;

// The largest single allocation since the last reset: a plan refused before its expansion never
// asks for the memory its points would take (this binary's operator new records every request).
namespace {
std::atomic<std::size_t> largest_allocation{0};
}  // namespace

// The replacement pair is malloc and free; GCC sees free() on what operator new returned once it
// inlines the two into a container and warns, wrongly for a replacement.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
void* operator new(std::size_t size) {
  std::size_t seen = largest_allocation.load(std::memory_order_relaxed);
  while (size > seen && !largest_allocation.compare_exchange_weak(seen, size, std::memory_order_relaxed)) {
  }
  if (void* memory = std::malloc(size == 0 ? 1 : size)) return memory;
  throw std::bad_alloc();
}
// The nothrow pair too (std::stable_sort's buffer): otherwise the sanitizer's operator new hands
// out what this free() releases, which AddressSanitizer rightly reports as a mismatch.
void* operator new(std::size_t size, const std::nothrow_t&) noexcept {
  try {
    return ::operator new(size);
  } catch (const std::bad_alloc&) {
    return nullptr;
  }
}
void operator delete(void* memory) noexcept { std::free(memory); }
void operator delete(void* memory, std::size_t) noexcept { std::free(memory); }
void operator delete(void* memory, const std::nothrow_t&) noexcept { std::free(memory); }
#pragma GCC diagnostic pop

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

// goniod takes every incident-beam reference through the beam monitor: without [monitor] no plan
// can run, so the plan is refused when it is submitted, not suspended at its first reference.
TEST(Plan, ARigWithoutAMonitorRefusesEveryPlan) {
  gp::Rig rig = example_rig();
  rig.monitor.reset();
  const gd::Plan plan = gd::parse_plan(kMinimal, "t.toml", rig);  // the plan itself is fine
  const std::string expected = "t.toml: the rig file " + rig.source_name +
                               " has no [monitor]: goniod measures every incident-beam reference through the beam "
                               "monitor, so no plan can run on this rig (nothing has moved) (add [monitor] to the "
                               "rig file (docs/rig-file.md) and restart goniod)";
  try {
    gd::check_plan_against_rig(plan, rig);
    ADD_FAILURE() << "accepted";
  } catch (const gd::PlanError& e) {
    EXPECT_EQ(std::string(e.what()), expected);
  }
  EXPECT_EQ(refusal(kMinimal, rig), "bad.toml" + expected.substr(std::string("t.toml").size()));  // expand_plan checks first
  EXPECT_NO_THROW(gd::check_plan_against_rig(plan, example_rig()));
}

// The count: per incidence and azimuth, each side's ranges and the refinements that apply to it.
TEST(Plan, CountPointsIsArithmeticAndBoundsTheExpansion) {
  const gp::Rig rig = example_rig();
  const gd::Plan minimal = gd::parse_plan(kMinimal, "t.toml", rig);
  EXPECT_EQ(gd::count_points(minimal).total, 9u);  // -40..40 step 10
  EXPECT_EQ(gd::expand_plan(minimal, rig).points.size(), 9u);
  const std::string refined = R"(
[plan]
name = "refined"
[sweep]
incidences = [0.0, 20.0, 40.0]
sides = ["transmission", "reflection"]
[[sweep.outgoing]]
side = "transmission"
from = -40.0
to = 40.0
step = 10.0
[[sweep.outgoing]]
side = "reflection"
from = 0.0
to = 80.0
step = 20.0
[sweep.refine]
near_refraction = { half_width = 4.0, step = 1.0 }
near_specular = { half_width = 2.0, step = 0.5 }
near_critical = { half_width = 1.0, step = 0.5 }
[acquisition]
)";
  const gd::Plan plan = gd::parse_plan(refined, "refined.toml", rig);
  // Transmission 9 + refraction 9 + critical 2 x 5 (lit from air: wo in the glass); reflection
  // 5 + specular 9: 42 an incidence.
  const gd::PointCount count = gd::count_points(plan);
  EXPECT_EQ(count.outgoing, 42u);
  EXPECT_EQ(count.total, 3u * 42u);
  // Lit from the glass the critical angle shows in reflection instead: the same sum here.
  gd::Plan from_glass = plan;
  from_glass.lit_from = ga::Medium::glass;
  EXPECT_EQ(gd::count_points(from_glass).outgoing, 42u);
  from_glass.sides = {ga::Lobe::transmission};
  EXPECT_EQ(gd::count_points(from_glass).outgoing, 9u + 9u);  // no critical angle in transmission
  // An upper bound of what expand_plan makes, for every example plan.
  struct Example {
    const char* rig;
    const char* plan;
  };
  for (const Example& e : {Example{"single-interface", "paper"}, Example{"single-interface", "quick-normal"},
                           Example{"out-of-plane", "full-hemisphere"}}) {
    const gp::Rig r = gp::load_rig(std::string(GONIO_SOURCE_DIR) + "/rigs/" + e.rig + ".toml");
    const gd::Plan p = gd::load_plan(std::string(GONIO_SOURCE_DIR) + "/plans/" + e.plan + ".toml", r);
    const gd::ExpandedPlan expanded = gd::expand_plan(p, r);
    const std::uint64_t made = expanded.points.size() + static_cast<std::uint64_t>(expanded.dropped_by_symmetry);
    EXPECT_GE(gd::count_points(p).total, made) << e.plan;
    std::printf("%s: counted %llu, expanded %llu\n", e.plan, static_cast<unsigned long long>(gd::count_points(p).total),
                static_cast<unsigned long long>(made));
  }
}

// The limit comes from the rig file ([planner] max_points) and the refusal names the count.
TEST(Plan, ThePointLimitIsTheRigFiles) {
  gp::Rig rig = example_rig();
  rig.planner.max_points = 9;
  EXPECT_NO_THROW(gd::expand_plan(gd::parse_plan(kMinimal, "t.toml", rig), rig));
  rig.planner.max_points = 8;
  EXPECT_EQ(refusal(kMinimal, rig),
            "bad.toml: the plan asks for up to 9 points (1 incidences x 1 azimuths x 9 outgoing angles), more than "
            "this rig's limit of 8 (nothing has moved) (use coarser steps, fewer incidences, azimuths or "
            "refinements, or split the plan into several runs; the limit is [planner] max_points in the rig file)");
}

// A plan file of about a kilobyte that names 10^9 points (the one that once ended in bad_alloc
// after 14.7 s named millions): refused by the count, before any of them is made.
TEST(Plan, APlanOfABillionPointsIsRefusedBeforeItIsExpanded) {
  const gp::Rig rig = gp::load_rig(std::string(GONIO_SOURCE_DIR) + "/rigs/out-of-plane.toml");
  std::string text = "[plan]\nname = \"huge\"\n[sweep]\nsides = [\"transmission\"]\nincidences = [";
  for (int i = 0; i < 40; ++i) text += (i ? "," : "") + std::to_string(i);
  text += "]\nazimuths = [";
  for (int i = 0; i < 30; ++i) text += (i ? "," : "") + std::to_string(5 * i);
  text += "]\n";
  for (int i = 0; i < 10; ++i) text += "[[sweep.outgoing]]\nside = \"transmission\"\nfrom = -90\nto = 90\nstep = 0.002\n";
  text += "[acquisition]\n";
  EXPECT_LT(text.size(), 1200u);
  const gd::Plan plan = gd::parse_plan(text, "huge.toml", rig);
  // 40 incidences x 30 azimuths x 10 ranges x (180 / 0.002 + 1) points.
  const std::uint64_t expected = 40ull * 30ull * 10ull * 90001ull;
  const gd::PointCount count = gd::count_points(plan);
  EXPECT_EQ(count.total, expected);
  EXPECT_GT(count.total, 1'000'000'000u);
  largest_allocation = 0;
  const std::string message = refusal(text, rig);
  EXPECT_EQ(message.rfind("bad.toml: the plan asks for up to " + std::to_string(expected) +
                              " points (40 incidences x 30 azimuths x 900010 outgoing angles), more than this rig's "
                              "limit of 20000",
                          0),
            0u)
      << message;
  // Far below what even one incidence's outgoing angles would take (900010 doubles: 7.2 MB).
  EXPECT_LT(largest_allocation.load(), std::size_t{1} << 20);
}

// A step that gives no countable number of points: zero, or a denormal that the degree to radian
// conversion turns into zero, or one so small the count is not finite.
TEST(Plan, AStepOfZeroOrADenormalIsRefusedNotExpanded) {
  const gp::Rig rig = example_rig();
  const gd::Plan minimal = gd::parse_plan(kMinimal, "t.toml", rig);
  auto count_refusal = [](const gd::Plan& plan) -> std::string {
    try {
      gd::count_points(plan);
    } catch (const gd::PlanError& e) {
      return e.what();
    }
    return "";
  };
  gd::Plan zero = minimal;
  zero.outgoing[0].step = 0;
  const std::string zero_refusal = count_refusal(zero);
  EXPECT_EQ(zero_refusal.rfind("t.toml: [[sweep.outgoing]] range 1: a step of 0.0 deg over ", 0), 0u) << zero_refusal;
  EXPECT_NE(zero_refusal.find(" deg does not give at most 100000 steps (give a step > 0"), std::string::npos)
      << zero_refusal;
  gd::Plan denormal = minimal;
  denormal.outgoing[0].step = std::numeric_limits<double>::denorm_min();
  EXPECT_NE(count_refusal(denormal).find("range 1: a step of"), std::string::npos);
  gd::Plan nan_step = minimal;
  nan_step.outgoing[0].step = std::numeric_limits<double>::quiet_NaN();
  EXPECT_NE(count_refusal(nan_step), "");
  gd::Plan nan_range = minimal;  // a NaN end makes every comparison false: refused, not expanded
  nan_range.outgoing[0].from = std::numeric_limits<double>::quiet_NaN();
  EXPECT_NE(count_refusal(nan_range).find("range 1: a step of"), std::string::npos);
  gd::Plan infinite_range = minimal;
  infinite_range.outgoing[0].to = std::numeric_limits<double>::infinity();
  EXPECT_NE(count_refusal(infinite_range).find("range 1: a step of"), std::string::npos);
  gd::Plan refinement = minimal;
  refinement.near_refraction = {ga::deg_to_rad(2.0), 0.0};
  EXPECT_NE(count_refusal(refinement).find("[sweep.refine] near_refraction: a step of 0.0 deg"), std::string::npos);
  refinement.near_refraction = {std::numeric_limits<double>::quiet_NaN(), 1.0};
  EXPECT_NE(count_refusal(refinement).find("near_refraction: half_width is not a number"), std::string::npos);
  // From a file: 5e-324 deg passes as > 0 but is 0 rad; a range of one angle makes the 0 / 0.
  const std::string tiny = R"(
[plan]
name = "t"
[sweep]
incidences = [30.0]
sides = ["transmission"]
[[sweep.outgoing]]
side = "transmission"
from = 10.0
to = 10.0
step = 5e-324
[acquisition]
)";
  EXPECT_NE(refusal(tiny, rig).find("bad.toml: [[sweep.outgoing]] range 1: a step of 0.0 deg"), std::string::npos)
      << refusal(tiny, rig);
  // A single angle with a tiny but real step is one point.
  gd::Plan one = minimal;
  one.outgoing[0] = {ga::Lobe::transmission, 0.1, 0.1, 1e-300};
  EXPECT_EQ(gd::count_points(one).total, 1u);
}
