// Ground truth of the simulated rig against values computed here independently: the golden BTDF
// values of physics.md (GGX 0.394, n 1.51), the exact cone solid angle, the hemisphere's Fresnel
// transmission and the source power.
#include "gonio/sim/optics.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <string>

#include "gonio/protocol/rig.hpp"
#include "gonio/sim/sim_config.hpp"

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

const std::string kExampleRig = std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml";

gonio::protocol::Rig example_rig() { return gonio::protocol::load_rig(kExampleRig); }
// Its [simulator] table (source power and drift).
gonio::sim::SimulatorConfig example_simulator() { return gonio::sim::load_simulator_config(kExampleRig); }

gonio::sim::Optics ground_glass(const gonio::protocol::Rig& rig) {
  return gonio::sim::Optics(
      gonio::sim::optics_from_rig(rig, example_simulator(), gonio::sim::SampleModel::ggx, 0.394, 1.51));
}

gonio::analysis::AxisAngles pose(double sample_deg, double detector_deg) {
  gonio::analysis::AxisAngles angles;
  angles.sample = sample_deg * kDeg;
  angles.detector = detector_deg * kDeg;
  return angles;
}

// Omega = 2 pi (1 - cos beta), beta = atan(r / L), for the example's 2 mm at 229 mm.
double solid_angle() { return 2 * std::numbers::pi * (1 - std::cos(std::atan(2.0 / 229.0))); }
// The hemisphere's curved face, crossed once in transmission: T = 1 - ((n-1)/(n+1))^2.
double hemisphere_t() { return 1 - std::pow(0.51 / 2.51, 2); }

gonio::analysis::Microfacet<double> ggx(double alpha) {
  gonio::analysis::Microfacet<double> model;
  model.distribution = gonio::analysis::Distribution::ggx;
  model.alpha = alpha;
  return model;
}

// The BSDF averaged over the detector cone about wo, by a plain midpoint rule in polar
// coordinates about wo: an independent check of the aperture average the simulator uses.
double cone_average(const gonio::analysis::Microfacet<double>& model, const gonio::analysis::Vec3d& wi,
                    const gonio::analysis::Vec3d& wo, double eta_i, double eta_t, double beta) {
  using gonio::analysis::Vec3d;
  // An orthonormal frame (u, v, wo).
  const Vec3d helper = std::abs(wo.z) < 0.9 ? Vec3d{0, 0, 1} : Vec3d{1, 0, 0};
  Vec3d u{helper.y * wo.z - helper.z * wo.y, helper.z * wo.x - helper.x * wo.z, helper.x * wo.y - helper.y * wo.x};
  const double norm = std::sqrt(u.x * u.x + u.y * u.y + u.z * u.z);
  u = Vec3d{u.x / norm, u.y / norm, u.z / norm};
  const Vec3d v{wo.y * u.z - wo.z * u.y, wo.z * u.x - wo.x * u.z, wo.x * u.y - wo.y * u.x};
  const int radial = 400, around = 64;
  double sum = 0, weight = 0;
  for (int i = 0; i < radial; ++i) {
    const double theta = (i + 0.5) * beta / radial;
    for (int k = 0; k < around; ++k) {
      const double phi = (k + 0.5) * 2 * std::numbers::pi / around;
      const double a = std::sin(theta) * std::cos(phi), b = std::sin(theta) * std::sin(phi), c = std::cos(theta);
      const Vec3d w{a * u.x + b * v.x + c * wo.x, a * u.y + b * v.y + c * wo.y, a * u.z + b * v.z + c * wo.z};
      sum += gonio::analysis::bsdf(model, wi, w, eta_i, eta_t) * std::sin(theta);
      weight += std::sin(theta);
    }
  }
  return sum / weight;
}

}  // namespace

TEST(RigSimOptics, NormalIncidenceFromAirMatchesTheGoldenBtdf) {
  const auto rig = example_rig();
  const auto optics = ground_glass(rig);
  const double power = example_simulator().source_power;
  const double beta = std::atan(2.0 / 229.0);
  const auto d = gonio::analysis::directions_from_axes(gonio::analysis::Kinematics::in_plane, pose(0, 180));
  // The model at the cone's centre is physics.md's golden f_t(theta_t = 0) = 17.233 /sr ...
  EXPECT_NEAR(gonio::analysis::bsdf(ggx(0.394), d.wi, d.wo, 1.0, 1.51), 17.233, 5e-4);
  // ... but the peak is curved enough that the 0.5 deg aperture reads 0.4 % less.
  const double average = cone_average(ggx(0.394), d.wi, d.wo, 1.0, 1.51, beta);
  EXPECT_NEAR(average / 17.233, 0.996, 1e-3);
  const double current = optics.photocurrent(pose(0, 180), 0.0);
  const double expected = average * power * solid_angle() * std::cos(0.0) * hemisphere_t();
  EXPECT_NEAR(current / expected, 1.0, 2e-4) << current;
  // 10 deg off the straight-through beam: f_t = 2.5108, cos theta_o = cos 10.
  const double off = optics.photocurrent(pose(0, 170), 0.0);
  const double expected_off = 2.5108 * power * solid_angle() * std::cos(10 * kDeg) * hemisphere_t();
  EXPECT_NEAR(off / expected_off, 1.0, 2e-3) << off;
  // The lobe is symmetric about the normal at normal incidence.
  EXPECT_NEAR(optics.photocurrent(pose(0, 190), 0.0) / off, 1.0, 1e-6);
}

TEST(RigSimOptics, NormalIncidenceFromGlassMatchesTheGoldenBtdf) {
  const auto rig = example_rig();
  const auto optics = ground_glass(rig);
  // Lit through the hemisphere (sample at 180): f_t(0) = 7.5580 /sr, one curved-face crossing.
  const auto d = gonio::analysis::directions_from_axes(gonio::analysis::Kinematics::in_plane, pose(180, 180));
  EXPECT_NEAR(gonio::analysis::bsdf(ggx(0.394), d.wi, d.wo, 1.51, 1.0), 7.5580, 5e-4);
  const double average = cone_average(ggx(0.394), d.wi, d.wo, 1.51, 1.0, std::atan(2.0 / 229.0));
  const double current = optics.photocurrent(pose(180, 180), 0.0);
  const double expected = average * example_simulator().source_power * solid_angle() * hemisphere_t();
  EXPECT_NEAR(current / expected, 1.0, 2e-4) << current;
}

TEST(RigSimOptics, SourceDriftsAndTheShadowedDetectorReadsNothing) {
  const auto rig = example_rig();
  auto simulator = example_simulator();
  simulator.source_drift = 0.05;
  const gonio::sim::Optics optics(
      gonio::sim::optics_from_rig(rig, simulator, gonio::sim::SampleModel::ggx, 0.394, 1.51, 0.01));
  EXPECT_DOUBLE_EQ(optics.source_power(0.0), 1e-3);
  EXPECT_NEAR(optics.source_power(3600.0), 1e-3 * 1.06, 1e-15);
  EXPECT_NEAR(optics.photocurrent(pose(0, 180), 1800.0) / optics.photocurrent(pose(0, 180), 0.0), 1.03,
              1e-12);
  // The detector in front of the source blocks the beam.
  EXPECT_EQ(optics.photocurrent(pose(0, 0.2), 0.0), 0.0);
  // Grazing incidence: the holder's edge takes the light.
  EXPECT_EQ(optics.photocurrent(pose(90, 180), 0.0), 0.0);
}

TEST(RigSimOptics, RadianceModeAndTransmittedConventionScaleAsTheReductionSays) {
  auto rig = example_rig();
  const double power_mode = ground_glass(rig).photocurrent(pose(0, 175), 0.0);
  rig.sample.detector_mode = gonio::protocol::DetectorMode::radiance;
  const double radiance_mode = ground_glass(rig).photocurrent(pose(0, 175), 0.0);
  // Leaving through the hemisphere, a field inside the spot collects 1/n^2 of the light.
  EXPECT_NEAR(radiance_mode / power_mode, 1.0 / (1.51 * 1.51), 1e-12);
  // The stored convention changes the stored number, never the light on the detector.
  rig.sample.detector_mode = gonio::protocol::DetectorMode::power;
  rig.sample.btdf_convention = gonio::protocol::BtdfConvention::transmitted;
  EXPECT_NEAR(ground_glass(rig).photocurrent(pose(0, 175), 0.0) / power_mode, 1.0, 1e-12);
}

TEST(RigSimOptics, ReflectionLobeAtThirtyDegrees) {
  const auto rig = example_rig();
  const auto optics = ground_glass(rig);
  // Sample at 30 deg, detector at 60 deg: the specular direction, lit from air, no hemisphere
  // crossing. The point value of the model there is the reference (the lobe is smooth at 0.5 deg).
  const auto model = ggx(0.394);
  const auto d = gonio::analysis::directions_from_axes(gonio::analysis::Kinematics::in_plane, pose(30, 60));
  const double point = gonio::analysis::bsdf(model, d.wi, d.wo, 1.0, 1.51);
  ASSERT_GT(point, 0.0);
  const double expected = point * example_simulator().source_power * solid_angle() * std::cos(30 * kDeg);
  EXPECT_NEAR(optics.photocurrent(pose(30, 60), 0.0) / expected, 1.0, 1e-3);
}
