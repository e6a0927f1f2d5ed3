// The truths no single model fits exactly (truth.hpp): a mixture is the weighted sum of its
// roughnesses; multiple scattering is the height-correlated single scattering plus a positive part
// that grows with alpha, reciprocal, with its Monte Carlo error on target and computed once per
// pose; a measured table is read from a CSV export, interpolated, mirrored, and refused with the
// line that is wrong.
#include "gonio/sim/truth.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <sstream>
#include <string>

#include "gonio/analysis/multiple_scattering.hpp"

namespace {

namespace ga = gonio::analysis;
namespace gs = gonio::sim;

constexpr double kDeg = std::numbers::pi / 180.0;

ga::Microfacet<double> ggx(double alpha) {
  ga::Microfacet<double> m;
  m.distribution = ga::Distribution::ggx;
  m.alpha = alpha;
  return m;
}

ga::Directions pair(double theta_i_deg, double theta_o_deg, ga::Lobe lobe) {
  ga::MeasurementPoint p;
  p.theta_i = theta_i_deg * kDeg;
  p.theta_o = theta_o_deg * kDeg;
  p.lobe = lobe;
  return ga::directions_from_point(p);
}

ga::ApertureOptions cone(double half_angle_deg) {
  ga::ApertureOptions o;
  o.detector_half_angle = half_angle_deg * kDeg;
  return o;
}

// A walk as fast as a unit test allows: its error target is still far below the effects checked.
gs::TruthOptions walk_options() {
  gs::TruthOptions o;
  o.multiple_scattering = true;
  o.batch_walks = 5000;
  o.max_walks = 400000;
  o.target_relative_error = 5e-3;
  o.seed = 7;
  return o;
}

// The radiometric incident-side value: the rig's stored convention is `incident` by default.
ga::RigOptics optics() { return ga::RigOptics{}; }

TEST(SampleTruth, AMixtureIsTheWeightedSumOfItsRoughnesses) {
  gs::TruthOptions mixture;
  mixture.mixture = {{0.3, 0.15}, {0.7, 0.6}};
  const gs::SampleTruth mixed(ggx(0.394), mixture, optics());
  const gs::SampleTruth narrow(ggx(0.15), {}, optics());
  const gs::SampleTruth wide(ggx(0.6), {}, optics());
  for (const double theta_o : {-40.0, -10.0, 0.0, 19.3, 35.0, 60.0}) {
    for (const ga::Lobe lobe : {ga::Lobe::transmission, ga::Lobe::reflection}) {
      const ga::Directions d = pair(30.0, theta_o, lobe);
      const double expected = 0.3 * narrow.stored_average(d, 1.0, 1.51, cone(0.5)) +
                              0.7 * wide.stored_average(d, 1.0, 1.51, cone(0.5));
      EXPECT_NEAR(mixed.stored_average(d, 1.0, 1.51, cone(0.5)), expected, 1e-12 * expected) << theta_o;
    }
  }
  EXPECT_EQ(mixed.report()["kind"], "mixture");
  EXPECT_EQ(mixed.report()["components"].size(), 2u);
}

TEST(SampleTruth, MultipleScatteringIsNegligibleInASmoothLobeAndLargeOnRoughGlass) {
  // A point detector: the single-scattering part is then bsdf_height_correlated itself. Smooth
  // glass near its specular peak (60 deg in, 58 out); rough glass off it (60 in, 30 backward).
  struct Case {
    double alpha, theta_o;
  };
  for (const Case c : {Case{0.1, 58.0}, Case{0.9, -30.0}}) {
    const ga::Directions d = pair(60.0, c.theta_o, ga::Lobe::reflection);
    const gs::SampleTruth truth(ggx(c.alpha), walk_options(), optics());
    const double single = ga::bsdf_height_correlated(ggx(c.alpha), d.wi, d.wo, 1.0, 1.51);
    const double value = truth.stored_average(d, 1.0, 1.51, cone(0.0));
    const double share = (value - single) / value;
    const double error = truth.report()["max_relative_error"].get<double>();
    std::printf("alpha %.2f: single %.6g, with multiple scattering %.6g (share %.4f), error %.2g\n", c.alpha,
                single, value, share, error);
    EXPECT_GT(share, -3 * error) << c.alpha;  // the higher orders only add
    if (c.alpha < 0.5)
      EXPECT_LT(share, 0.005) << c.alpha;
    else
      EXPECT_GT(share, 0.05) << c.alpha;  // Heitz et al. fig. 1: a visible part at alpha ~ 1
    EXPECT_LE(error, 5e-3);
    EXPECT_EQ(truth.report()["poses_over_target"], 0);
  }
}

TEST(SampleTruth, TheWalkTruthIsReciprocalInReflection) {
  const gs::SampleTruth truth(ggx(0.7), walk_options(), optics());
  const ga::Directions forward = pair(50.0, 20.0, ga::Lobe::reflection);
  ga::Directions backward;
  backward.wi = forward.wo;
  backward.wo = forward.wi;
  const double a = truth.stored_average(forward, 1.0, 1.51, cone(0.0));
  const double b = truth.stored_average(backward, 1.0, 1.51, cone(0.0));
  const double error = truth.report()["max_relative_error"].get<double>();
  EXPECT_NEAR(a, b, 4.0 * std::sqrt(2.0) * error * a) << "f(wi,wo) " << a << " f(wo,wi) " << b;
}

TEST(SampleTruth, APoseIsWalkedOnceAndATighterTargetTakesMoreWalks) {
  const ga::Directions d = pair(30.0, 10.0, ga::Lobe::transmission);
  const gs::SampleTruth truth(ggx(0.6), walk_options(), optics());
  const double first = truth.stored_average(d, 1.0, 1.51, cone(0.5));
  const auto walks = truth.report()["walks"].get<std::int64_t>();
  EXPECT_GT(walks, 0);
  EXPECT_EQ(truth.stored_average(d, 1.0, 1.51, cone(0.5)), first);
  EXPECT_EQ(truth.report()["walks"].get<std::int64_t>(), walks);
  EXPECT_EQ(truth.report()["poses"], 1);

  gs::TruthOptions tight = walk_options();
  tight.target_relative_error = 1e-3;
  const gs::SampleTruth finer(ggx(0.6), tight, optics());
  const double second = finer.stored_average(d, 1.0, 1.51, cone(0.5));
  EXPECT_GT(finer.report()["walks"].get<std::int64_t>(), walks);
  // Both estimate one value: they agree within their errors.
  EXPECT_NEAR(first, second, 4.0 * 5e-3 * first);
}

// A CSV export as gonioctl writes it (docs/file-formats.md), with g(theta_i, theta_o) linear, so
// that bilinear interpolation must reproduce it exactly between the nodes.
double g(double theta_i_deg, double theta_o_deg) { return 1.0 + 0.05 * theta_i_deg + 0.025 * theta_o_deg; }

std::string table_csv() {
  std::ostringstream out;
  out << "# gonio BSDF export\n# lit_from: air\n# btdf_convention: incident\n"
      << "theta_i,theta_o,phi_o,side,bsdf,sigma,cos_corrected,flags,masked\n";
  for (const double ti : {0.0, 20.0, 40.0})
    for (double to = -60; to <= 60; to += 10) out << ti << "," << to << ",0,transmission," << g(ti, to) << ",0,0,0,0\n";
  out << "20,5,0,transmission,1e6,0,0,0,1\n";   // masked: not used
  out << "20,15,30,transmission,1e6,0,0,0,0\n"; // out of plane: not used
  return out.str();
}

std::string write_temp(const std::string& text) {
  char dir[] = "/tmp/gonio-truth-XXXXXX";
  const std::string path = std::string(mkdtemp(dir)) + "/table.csv";
  std::ofstream(path) << text;
  return path;
}

TEST(BsdfTable, InterpolatesMirrorsAndSaysWhereItEnds) {
  const std::string path = write_temp(table_csv());
  const gs::BsdfTable table = gs::BsdfTable::load(path);
  EXPECT_EQ(table.rows(), 39u);
  const auto at = [&](double ti, double to) { return table.lookup(ga::Lobe::transmission, ti * kDeg, to * kDeg); };
  ASSERT_TRUE(at(10, 15));
  EXPECT_NEAR(*at(10, 15), g(10, 15), 1e-12);
  EXPECT_NEAR(*at(20, 5), g(20, 5), 1e-12);    // the masked row is not read
  EXPECT_NEAR(*at(20, 15), g(20, 15), 1e-12);  // nor the out-of-plane one
  EXPECT_NEAR(*at(33.3, -47.5), g(33.3, -47.5), 1e-12);
  ASSERT_TRUE(at(-20, -15));  // an isotropic sample's mirror image
  EXPECT_NEAR(*at(-20, -15), g(20, 15), 1e-12);
  EXPECT_FALSE(at(50, 0));   // past the last incidence
  EXPECT_FALSE(at(20, 70));  // past the last direction
  EXPECT_FALSE(table.lookup(ga::Lobe::reflection, 20 * kDeg, 10 * kDeg));  // no reflection measured
  std::filesystem::remove_all(std::filesystem::path(path).parent_path());
}

TEST(BsdfTable, ABadFileIsRefusedWithItsLine) {
  const auto refusal = [](const std::string& text) {
    const std::string path = write_temp(text);
    std::string message;
    try {
      (void)gs::BsdfTable::load(path);
    } catch (const std::runtime_error& e) {
      message = e.what();
    }
    std::filesystem::remove_all(std::filesystem::path(path).parent_path());
    return message;
  };
  EXPECT_NE(refusal("theta_i,theta_o,side\n0,0,transmission\n").find("no column 'bsdf'"), std::string::npos);
  EXPECT_NE(refusal("theta_i,theta_o,side,bsdf\n0,0,transmission,1\n0,x,transmission,1\n").find(":3: theta_o 'x' is not a number"),
            std::string::npos);
  EXPECT_NE(refusal("theta_i,theta_o,side,bsdf\n0,0,sideways,1\n").find(":2: side 'sideways'"), std::string::npos);
  EXPECT_NE(refusal("theta_i,theta_o,side,bsdf\n0,0,transmission\n").find("3 cells where the column line has 4"),
            std::string::npos);
  EXPECT_NE(refusal("# only comments\n").find("no in-plane, unmasked sample rows"), std::string::npos);
}

TEST(SampleTruth, ATableTruthReadsTheTableAndCountsWhatLiesOutside) {
  const std::string path = write_temp(table_csv());
  gs::TruthOptions options;
  options.table_path = path;
  const gs::SampleTruth truth(ggx(0.394), options, optics());
  EXPECT_NEAR(truth.stored_average(pair(10, 15, ga::Lobe::transmission), 1.0, 1.51, cone(0.5)), g(10, 15), 1e-12);
  EXPECT_EQ(truth.stored_average(pair(60, 0, ga::Lobe::transmission), 1.0, 1.51, cone(0.5)), 0.0);
  EXPECT_EQ(truth.report()["outside"], 1);
  EXPECT_EQ(truth.report()["rows"], 39);

  ga::RigOptics transmitted = optics();
  transmitted.btdf_convention = ga::BtdfConvention::transmitted;
  EXPECT_THROW(gs::SampleTruth(ggx(0.394), options, transmitted), std::invalid_argument);
  std::filesystem::remove_all(std::filesystem::path(path).parent_path());
}

TEST(TruthOptions, RefusalsNameWhatIsWrong) {
  gs::TruthOptions o;
  EXPECT_FALSE(o.validate());
  o.mixture = gs::parse_mixture("0.25:0.1, 0.75:0.8");
  ASSERT_EQ(o.mixture.size(), 2u);
  EXPECT_EQ(o.mixture[1], (gs::MixtureComponent{0.75, 0.8}));
  EXPECT_FALSE(o.validate());
  o.multiple_scattering = true;
  EXPECT_NE(o.validate().value_or("").find("choose one"), std::string::npos);
  o.multiple_scattering = false;
  o.mixture[1].alpha = -1;
  EXPECT_NE(o.validate().value_or("").find("alpha must be positive"), std::string::npos);
  EXPECT_THROW((void)gs::parse_mixture("0.5:0.1,0.5:"), std::invalid_argument);
}

}  // namespace
