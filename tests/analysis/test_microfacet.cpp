// Golden values of physics.md and the model's identities.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "gonio/analysis/microfacet.hpp"

namespace ga = gonio::analysis;
using ga::Vec3d;

namespace {
constexpr double kDeg = std::numbers::pi / 180.0;

Vec3d below(double theta_deg) {  // transmitted direction, theta measured from -n, in-plane
  return {std::sin(theta_deg * kDeg), 0.0, -std::cos(theta_deg * kDeg)};
}
}  // namespace

TEST(Fresnel, NormalIncidenceAndCriticalAngle) {
  EXPECT_NEAR(ga::fresnel_dielectric(1.0, 1.0, 1.51), 0.041285, 5e-7);
  EXPECT_NEAR(ga::fresnel_dielectric(1.0, 1.51, 1.0), 0.041285, 5e-7);
  const double crit = *ga::critical_angle(1.51, 1.0);
  EXPECT_NEAR(crit / kDeg, 41.47, 0.005);
  EXPECT_EQ(ga::fresnel_dielectric(std::cos(crit + 1e-9), 1.51, 1.0), 1.0);
  EXPECT_LT(ga::fresnel_dielectric(std::cos(crit - 1e-3), 1.51, 1.0), 1.0);
  EXPECT_EQ(ga::fresnel_dielectric(0.3, 1.51, 1.51), 0.0);  // index matched: no reflection
}

TEST(Bsdf, GoldenGgxAirIntoGlass) {
  const ga::Microfacet<double> ggx{ga::Distribution::ggx, 0.394};
  const Vec3d wi{0, 0, 1};
  const double expected[] = {17.233, 2.5108, 0.30968, 0.063436, 0.010849};
  for (int k = 0; k < 5; ++k) {
    const double f = ga::bsdf(ggx, wi, below(10.0 * k), 1.0, 1.51);
    EXPECT_NEAR(f / expected[k], 1.0, 5e-5) << "theta_t = " << 10 * k;
  }
}

TEST(Bsdf, GoldenGgxGlassIntoAir) {
  const ga::Microfacet<double> ggx{ga::Distribution::ggx, 0.394};
  // Light inside the glass: wi points down to the source in the glass; wo up into air.
  const Vec3d wi{0, 0, -1};
  const double expected[] = {7.5580, 2.3052, 0.41850, 0.096246, 0.017090};
  for (int k = 0; k < 5; ++k) {
    const Vec3d wo{std::sin(10.0 * k * kDeg), 0.0, std::cos(10.0 * k * kDeg)};
    const double f = ga::bsdf(ggx, wi, wo, 1.51, 1.0);
    EXPECT_NEAR(f / expected[k], 1.0, 5e-5) << "theta_t = " << 10 * k;
  }
}
