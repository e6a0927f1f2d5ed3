// gonioctl's offline physics commands as a user runs them: CSV in, CSV out, exit codes.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>
#include <sstream>

#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/multiple_scattering.hpp"
#include "run_command.hpp"

using gonio::test::run_command;

namespace {

const std::string kBin = GONIOCTL_BIN;

std::vector<std::vector<double>> csv(const std::string& text) {
  std::vector<std::vector<double>> rows;
  std::stringstream lines(text);
  std::string line;
  while (std::getline(lines, line)) {
    std::vector<double> row;
    std::stringstream fields(line);
    std::string f;
    while (std::getline(fields, f, ',')) row.push_back(std::stod(f));
    rows.push_back(row);
  }
  return rows;
}

std::vector<std::string> model_args(std::vector<std::string> head) {
  for (const char* a : {"--model", "ggx", "--alpha", "0.394", "--eta-i", "1", "--eta-t", "1.51"}) head.push_back(a);
  return head;
}

}  // namespace

TEST(GonioctlOffline, EvalPrintsTheGoldenValuesAtFullPrecision) {
  const auto r = run_command(model_args({kBin, "eval"}),
                             "0,0,1,0,0,-1\n# a comment\n0,0,1,0.17364817766693033,0,-0.984807753012208\n");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto rows = csv(r.out);
  ASSERT_EQ(rows.size(), 2u);
  EXPECT_NEAR(rows[0][0], 17.233, 17.233 * 5e-5);
  EXPECT_NEAR(rows[1][0], 2.5108, 2.5108 * 5e-5);
  // Full double precision: the printed value is the library's value to the last bit.
  const gonio::analysis::Microfacet<double> ggx{gonio::analysis::Distribution::ggx, 0.394};
  EXPECT_EQ(rows[0][0], gonio::analysis::bsdf(ggx, gonio::analysis::Vec3d{0, 0, 1},
                                              gonio::analysis::Vec3d{0, 0, -1}, 1.0, 1.51));
}

TEST(GonioctlOffline, EvalRefusesBadLinesWithTheLineNumber) {
  auto r = run_command(model_args({kBin, "eval"}), "0,0,1,0,0,-1\n0,0,1,0,0\n");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.err.find("stdin line 2"), std::string::npos) << r.err;
  r = run_command(model_args({kBin, "eval"}), "0,0,2,0,0,-1\n");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.err.find("not a unit vector"), std::string::npos) << r.err;
  r = run_command(model_args({kBin, "eval"}), "0,0,x,0,0,-1\n");
  EXPECT_NE(r.err.find("'x' is not a finite number"), std::string::npos) << r.err;
}

TEST(GonioctlOffline, BadArgumentsExitTwoWithAMessage) {
  auto r = run_command({kBin, "eval", "--model", "cook", "--alpha", "0.3", "--eta-i", "1", "--eta-t", "1.5"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--model"), std::string::npos) << r.err;
  r = run_command({kBin, "eval", "--model", "ggx", "--alpha", "1e-7", "--eta-i", "1", "--eta-t", "1.5"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("optically smooth"), std::string::npos) << r.err;
  r = run_command({kBin, "eval", "--model", "ggx", "--alpha", "0.3", "--eta-i", "0.5", "--eta-t", "1.5"});
  EXPECT_EQ(r.exit_code, 2);
  r = run_command({kBin, "sample", "--model", "phong", "--alpha", "30", "--eta-i", "1", "--eta-t", "1.5",
                   "--wi", "0,0,1", "--method", "visible"});
  EXPECT_EQ(r.exit_code, 2);
  r = run_command(model_args({kBin, "sample", "--wi", "0,0,1,4"}));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("expected x,y,z"), std::string::npos) << r.err;
  r = run_command({kBin});
  EXPECT_EQ(r.exit_code, 2);
}

TEST(GonioctlOffline, SampleWeightsAverageToTheAlbedo) {
  auto a = run_command(model_args({kBin, "albedo", "--theta-i", "30"}));
  ASSERT_EQ(a.exit_code, 0) << a.err;
  const auto rt = csv(a.out).at(0);
  EXPECT_NEAR(rt[0], 0.03508, 1e-4);
  EXPECT_NEAR(rt[1], 0.93525, 1e-4);
  const long count = 40000;
  const auto s = run_command(model_args({kBin, "sample", "--wi", "-0.5,0,0.8660254037844386", "--count",
                                         std::to_string(count), "--seed", "3", "--method", "visible"}));
  ASSERT_EQ(s.exit_code, 0) << s.err;
  const auto rows = csv(s.out);
  ASSERT_GT(rows.size(), static_cast<size_t>(count * 9 / 10));
  double sum = 0;
  for (const auto& row : rows) {
    ASSERT_EQ(row.size(), 5u);
    EXPECT_NEAR(std::hypot(row[0], row[1], row[2]), 1.0, 1e-12);
    EXPECT_GT(row[4], 0.0);
    sum += row[3];
  }
  EXPECT_NEAR(sum / count, rt[0] + rt[1], 0.01);
}

TEST(GonioctlOffline, ApertureAveragesTheNarrowLobeBelowItsPeak) {
  const std::vector<std::string> args = {kBin, "aperture", "--model", "beckmann", "--alpha", "0.023",
                                         "--eta-i", "1", "--eta-t", "1.51", "--wi", "0,0,1", "--wo", "0,0,-1",
                                         "--half-angle", "0.5", "--tolerance", "1e-5"};
  const auto r = run_command(args);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto row = csv(r.out).at(0);
  ASSERT_EQ(row.size(), 2u);
  const gonio::analysis::Microfacet<double> b{gonio::analysis::Distribution::beckmann, 0.023};
  const double peak = gonio::analysis::bsdf(b, gonio::analysis::Vec3d{0, 0, 1},
                                            gonio::analysis::Vec3d{0, 0, -1}, 1.0, 1.51);
  EXPECT_LT(row[0], 0.7 * peak);
  EXPECT_GT(row[1], 1.0);  // evaluations
  auto half = args;
  half[15] = "0";  // --half-angle 0 is the point value, one evaluation
  const auto p = csv(run_command(half).out).at(0);
  EXPECT_EQ(p[0], peak);
  EXPECT_EQ(p[1], 1.0);
}

// The multiple-scattering model's energy from outside: R,T of the random walk, the library's
// numbers to the last bit for the same seed, R + T = 1 (a non-absorbing dielectric), and with
// --verbose the standard errors, the single-scattering part and the mean bounce count.
TEST(GonioctlOffline, AlbedoMultipleScatteringPrintsTheWalksEnergy) {
  namespace ga = gonio::analysis;
  const std::vector<std::string> args = {kBin, "albedo", "--model", "ggx", "--alpha", "0.9",
                                         "--eta-i", "1", "--eta-t", "1.51", "--theta-i", "45",
                                         "--multiple-scattering", "--samples", "20000", "--seed", "2"};
  const auto plain = run_command(args);
  ASSERT_EQ(plain.exit_code, 0) << plain.err;
  auto verbose_args = args;
  verbose_args.push_back("--verbose");
  const auto verbose = run_command(verbose_args);
  ASSERT_EQ(verbose.exit_code, 0) << verbose.err;
  const auto rows = csv(plain.out), vrows = csv(verbose.out);
  ASSERT_EQ(rows.size(), 1u);
  ASSERT_EQ(rows[0].size(), 2u);
  ASSERT_EQ(vrows.size(), 1u);
  ASSERT_EQ(vrows[0].size(), 7u) << "R,T,sigma_R,sigma_T,R_single,T_single,mean_bounces";
  EXPECT_NEAR(rows[0][0] + rows[0][1], 1.0, 1e-12);
  ga::WalkOptions o;
  o.walks = 20000;
  std::mt19937_64 rng(2);
  const double s = std::sin(45.0 * std::numbers::pi / 180.0), c = std::cos(45.0 * std::numbers::pi / 180.0);
  const ga::WalkResult w = ga::random_walk({ga::Distribution::ggx, 0.9}, ga::Vec3d{s, 0, c}, 1.0, 1.51, {}, o, rng);
  EXPECT_EQ(rows[0][0], w.R.value);
  EXPECT_EQ(rows[0][1], w.T.value);
  EXPECT_EQ(vrows[0][2], w.R.sigma);
  EXPECT_EQ(vrows[0][4], w.R_single.value);
  EXPECT_EQ(vrows[0][5], w.T_single.value);
  // physics.md: the single-scattering model keeps 0.811 here; the walk's own first bounce 0.799.
  EXPECT_NEAR(vrows[0][4] + vrows[0][5], 0.799, 4.0 * std::hypot(vrows[0][2], vrows[0][3]) + 1e-3);
  EXPECT_GT(vrows[0][6], 1.0);

  auto r = run_command(model_args({kBin, "albedo", "--theta-i", "30", "--verbose"}));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--multiple-scattering"), std::string::npos) << r.err;
  r = run_command({kBin, "albedo", "--model", "beckmann", "--alpha", "0.3", "--eta-i", "1", "--eta-t",
                   "1.51", "--theta-i", "30", "--g1", "rational", "--multiple-scattering"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("exact Smith"), std::string::npos) << r.err;
}
