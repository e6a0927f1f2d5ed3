// Signal-to-BSDF reduction: rig corrections per case, the exact inverse, uncertainty against a
// Monte Carlo of the noise model, flags, refusals, and the side convention against reciprocity.
#include "gonio/analysis/reduction.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "gonio/analysis/microfacet.hpp"

namespace ga = gonio::analysis;
using ga::BtdfConvention;
using ga::DetectorMode;
using ga::Lobe;
using ga::Medium;

namespace {

ga::RigOptics rig_optics() {
  ga::RigOptics o;  // rigs/single-interface.toml: n = 1.51, 2 mm at 229 mm
  o.solid_angle = ga::detector_solid_angle(2.0, 229.0);
  return o;
}

ga::ReductionInput base_input() {
  ga::ReductionInput in;
  in.optics = rig_optics();
  in.geometry = {Medium::air, Lobe::transmission, std::cos(ga::deg_to_rad(20))};
  in.reference.signal = 1.0e-3 + 2e-12;
  in.reference.dark = 2e-12;
  in.scatter.dark = 2e-12;
  in.scatter.signal = 5e-9;
  return in;
}

ga::Reduced reduce_ok(const ga::ReductionInput& in) {
  auto r = ga::reduce(in);
  if (auto* e = std::get_if<std::string>(&r)) {
    ADD_FAILURE() << "refused: " << *e;
    return {};
  }
  return std::get<ga::Reduced>(r);
}

std::string refusal(const ga::ReductionInput& in) {
  auto r = ga::reduce(in);
  if (auto* e = std::get_if<std::string>(&r)) return *e;
  ADD_FAILURE() << "expected a refusal";
  return {};
}

const std::vector<std::pair<Medium, Lobe>> kCases = {{Medium::air, Lobe::reflection},
                                                      {Medium::air, Lobe::transmission},
                                                      {Medium::glass, Lobe::transmission},
                                                      {Medium::glass, Lobe::reflection}};

}  // namespace

TEST(ReductionCorrections, CrossingsAndFresnelPerCase) {
  const auto o = rig_optics();
  const double T = ga::corrections(o, Medium::air, Lobe::transmission).fresnel;
  EXPECT_NEAR(T, 0.9587, 5e-5);  // physics.md
  const int expected_crossings[] = {0, 1, 1, 2};
  for (std::size_t k = 0; k < kCases.size(); ++k) {
    const auto c = ga::corrections(o, kCases[k].first, kCases[k].second);
    EXPECT_EQ(c.crossings, expected_crossings[k]) << k;
    EXPECT_NEAR(c.fresnel, std::pow(T, expected_crossings[k]), 1e-15) << k;
    EXPECT_EQ(c.mode, 1.0);
    EXPECT_EQ(c.convention, 1.0);
    EXPECT_EQ(c.K, c.fresnel);
  }
}

TEST(ReductionCorrections, RadianceModeAndConvention) {
  auto o = rig_optics();
  o.detector_mode = DetectorMode::radiance;
  const double n2 = 1.51 * 1.51;
  EXPECT_EQ(ga::corrections(o, Medium::air, Lobe::reflection).mode, 1.0);
  EXPECT_NEAR(ga::corrections(o, Medium::air, Lobe::transmission).mode, 1.0 / n2, 1e-15);
  EXPECT_NEAR(ga::corrections(o, Medium::glass, Lobe::transmission).mode, n2, 1e-15);
  EXPECT_EQ(ga::corrections(o, Medium::glass, Lobe::reflection).mode, 1.0);

  o.detector_mode = DetectorMode::power;
  o.btdf_convention = BtdfConvention::transmitted;
  EXPECT_EQ(ga::corrections(o, Medium::air, Lobe::reflection).convention, 1.0);
  EXPECT_EQ(ga::corrections(o, Medium::glass, Lobe::reflection).convention, 1.0);
  EXPECT_NEAR(ga::corrections(o, Medium::air, Lobe::transmission).convention, 1.0 / n2, 1e-15);
  EXPECT_NEAR(ga::corrections(o, Medium::glass, Lobe::transmission).convention, n2, 1e-15);
  const auto c = ga::corrections(o, Medium::glass, Lobe::transmission);
  EXPECT_NEAR(c.K, c.fresnel / n2, 1e-15);
}

TEST(ReductionValue, HandComputedAirTransmission) {
  // 5 nA over a 1 mA beam, 20 deg from the normal, through the curved face once:
  // f = (5e-9 - 2e-12) / 1e-3 / (Omega cos 20 T).
  auto in = base_input();
  const auto r = reduce_ok(in);
  const double omega = 2 * ga::kPi * (1 - 229.0 / std::sqrt(229.0 * 229.0 + 4.0));
  const double T = 1 - std::pow(0.51 / 2.51, 2);
  const double f = (5e-9 - 2e-12) / 1e-3 / (omega * std::cos(ga::deg_to_rad(20)) * T);
  EXPECT_NEAR(r.bsdf, f, 1e-9 * f);
  EXPECT_NEAR(r.cc_bsdf, f * std::cos(ga::deg_to_rad(20)), 1e-9 * f);
  EXPECT_NEAR(r.ratio, (5e-9 - 2e-12) / 1e-3, 1e-15);
  EXPECT_EQ(r.flags, 0u);
  // Range gains divide each net signal: a 10x gain on the scatter range gives f / 10.
  in.scatter.gain = 10.0;
  EXPECT_NEAR(reduce_ok(in).bsdf, f / 10, 1e-9 * f);
  in.scatter.gain = 1.0;
  in.reference.gain = 0.5;
  EXPECT_NEAR(reduce_ok(in).bsdf, f / 2, 1e-9 * f);
}

TEST(ReductionValue, RawInputsKeptAndRecomputable) {
  auto in = base_input();
  in.scatter.repeats = 5;
  in.scatter.spread = 1e-11;
  in.noise.read_noise = 5e-13;
  const auto r = reduce_ok(in);
  EXPECT_EQ(r.input.scatter.signal, in.scatter.signal);
  EXPECT_EQ(r.input.scatter.spread, in.scatter.spread);
  EXPECT_EQ(r.input.reference.signal, in.reference.signal);
  EXPECT_EQ(r.input.noise.read_noise, in.noise.read_noise);
  const auto again = reduce_ok(r.input);
  EXPECT_EQ(again.bsdf, r.bsdf);
  EXPECT_EQ(again.u_bsdf, r.u_bsdf);
}

TEST(ReductionInverse, ReduceOfExpectedSignalIsTheBsdf) {
  int checked = 0;
  for (auto mode : {DetectorMode::power, DetectorMode::radiance})
    for (auto conv : {BtdfConvention::incident, BtdfConvention::transmitted})
      for (const auto& [lit, lobe] : kCases)
        for (double cos_s : {1.0, 0.7, 0.05, 1e-6})
          for (double gain : {1.0, 0.97, 10.0})
            for (double f = 1e-7; f < 1e4; f *= 3.7) {
              auto in = base_input();
              in.optics.detector_mode = mode;
              in.optics.btdf_convention = conv;
              in.geometry = {lit, lobe, cos_s};
              in.scatter.gain = gain;
              in.scatter.dark = 0.0;
              in.scatter.signal = ga::expected_signal(f, in);
              const auto r = reduce_ok(in);
              // Exact up to rounding: a handful of ulps through (R4) and back through (R1).
              EXPECT_NEAR(r.bsdf, f, 4 * std::numeric_limits<double>::epsilon() * f) << f;
              // With a dark, S - D cancels: the error grows as D / (S - D) ulps.
              in.scatter.dark = 2e-12;
              in.scatter.signal = ga::expected_signal(f, in);
              const double net = in.scatter.signal - in.scatter.dark;
              const double tol =
                  8 * std::numeric_limits<double>::epsilon() * f * (1 + in.scatter.dark / net);
              EXPECT_NEAR(reduce_ok(in).bsdf, f, tol) << f;
              ++checked;
            }
  EXPECT_GT(checked, 1000);
}

TEST(ReductionInverse, AgreesWithThePartsForm) {
  auto in = base_input();
  in.reference.gain = 2.0;
  in.scatter.gain = 3.0;
  const double ref = (in.reference.signal - in.reference.dark) / in.reference.gain;
  EXPECT_EQ(ga::expected_signal(0.3, in),
            ga::expected_signal(0.3, in.geometry, in.optics, ref, in.scatter.gain, in.scatter.dark));
}

TEST(ReductionConvention, TransmittedSideMatchesReciprocity) {
  // Measure one transmission pair both ways with the microfacet model as the sample. In the
  // "transmitted" convention, the air-lit value of (wi, wo) must equal the glass-lit value of
  // (wo, wi) in the "incident" convention: f(wi, wo) / eta_o^2 = f(wo, wi) / eta_i^2.
  const ga::Microfacet<double> model{ga::Distribution::ggx, 0.394, ga::G1Form::exact};
  const double n = 1.51;
  const ga::Vec3d wi = ga::spherical_direction(ga::deg_to_rad(30), ga::kPi);
  const ga::Vec3d wo = ga::spherical_direction(ga::kPi - ga::deg_to_rad(15), 0.0);
  const double f_air = ga::bsdf(model, wi, wo, 1.0, n);    // lit from air, wo in the glass
  const double f_glass = ga::bsdf(model, wo, wi, n, 1.0);  // lit from glass, wo in the air
  ASSERT_GT(f_air, 0);
  ASSERT_GT(f_glass, 0);
  EXPECT_NEAR(f_air / f_glass, n * n, 1e-9);  // the two sides' conventions differ by eta^2

  for (auto mode : {DetectorMode::power, DetectorMode::radiance}) {
    auto in = base_input();
    in.optics.detector_mode = mode;
    // The rig measures the air-lit pair with the "transmitted" convention...
    in.optics.btdf_convention = BtdfConvention::transmitted;
    in.geometry = ga::scatter_case({wi, wo});
    in.scatter.signal = ga::expected_signal(ga::to_stored_convention(f_air, in.optics, Medium::air, Lobe::transmission), in);
    const double stored_air = reduce_ok(in).bsdf;
    // ...and the glass-lit pair with the "incident" convention.
    in.optics.btdf_convention = BtdfConvention::incident;
    in.geometry = ga::scatter_case({wo, wi});
    EXPECT_EQ(in.geometry.lit_from, Medium::glass);
    in.scatter.signal = ga::expected_signal(f_glass, in);
    const double stored_glass = reduce_ok(in).bsdf;
    EXPECT_NEAR(stored_air, stored_glass, 1e-9 * stored_glass);
    EXPECT_NEAR(ga::from_stored_convention(stored_air, {in.optics.sample_index, in.optics.hemisphere_index, 1.0,
                                                        mode, BtdfConvention::transmitted, in.optics.solid_angle},
                                           Medium::air, Lobe::transmission),
                f_air, 1e-9 * f_air);
  }
}

TEST(ReductionUncertainty, MonteCarloOfTheNoiseModel) {
  // Draw readings with the simulator's noise (reading_sigma), reduce each, compare the scatter
  // of the results with the propagated standard uncertainty.
  ga::NoiseModel noise;
  noise.read_noise = 5e-13;
  noise.integration_time = 0.1;
  noise.relative = 0.002;
  std::mt19937_64 rng(20070625);
  std::normal_distribution<double> unit(0.0, 1.0);
  for (double f_true : {1e-4, 0.05, 3.0}) {
    auto in = base_input();
    in.noise = noise;
    in.scatter.repeats = 4;
    in.reference.repeats = 4;
    const double mean_s = ga::expected_signal(f_true, in);
    const double mean_i = in.reference.signal;
    const auto draw_mean = [&](double mean, double dark, double gain, unsigned n, bool flicker) {
      const double sigma = ga::reading_sigma(mean, dark, gain, noise, flicker);
      double sum = 0;
      for (unsigned k = 0; k < n; ++k) sum += mean + sigma * unit(rng);
      return sum / n;
    };
    const int trials = 4000;
    double sum = 0, sum2 = 0, u_mean = 0;
    for (int t = 0; t < trials; ++t) {
      auto x = in;
      x.scatter.signal = draw_mean(mean_s, in.scatter.dark, 1.0, 4, true);
      x.scatter.dark = draw_mean(in.scatter.dark, in.scatter.dark, 1.0, 1, false);
      x.reference.signal = draw_mean(mean_i, in.reference.dark, 1.0, 4, true);
      x.reference.dark = draw_mean(in.reference.dark, in.reference.dark, 1.0, 1, false);
      const auto r = reduce_ok(x);
      sum += r.bsdf;
      sum2 += r.bsdf * r.bsdf;
      u_mean += r.u_bsdf;
    }
    const double mean = sum / trials;
    const double sd = std::sqrt(sum2 / trials - mean * mean);
    u_mean /= trials;
    EXPECT_NEAR(mean, f_true, 4 * sd / std::sqrt(trials)) << f_true;
    // The sample sd of 4000 draws is within ~3 % of the truth (1 / sqrt(2 N) = 1.1 %).
    EXPECT_NEAR(sd / u_mean, 1.0, 0.05) << f_true << " sd " << sd << " u " << u_mean;
  }
}

TEST(ReductionUncertainty, TermsAddAsDocumented) {
  auto in = base_input();
  // No noise at all: u = 0.
  EXPECT_EQ(reduce_ok(in).u_bsdf, 0.0);
  // Gains alone: u / f = sqrt(2) g.
  in.noise.gain_relative = 0.01;
  auto r = reduce_ok(in);
  EXPECT_NEAR(r.u_bsdf / r.bsdf, std::sqrt(2.0) * 0.01, 1e-12);
  in.noise.gain_relative = 0;
  // Measured spread over N repeats: u(S) = spread / sqrt(N), when it exceeds the model.
  in.scatter.repeats = 9;
  in.scatter.spread = 3e-11;
  in.noise.read_noise = 1e-13;
  r = reduce_ok(in);
  const double c = r.bsdf / (in.scatter.signal - in.scatter.dark);
  const double u_s2 = std::pow(3e-11, 2) / 9 + std::pow(1e-13, 2);  // dark: one reading, model
  const double u_i2 = 2 * std::pow(1e-13, 2);
  const double net_i = in.reference.signal - in.reference.dark;
  EXPECT_NEAR(r.u_bsdf, std::sqrt(c * c * u_s2 + r.bsdf * r.bsdf * u_i2 / (net_i * net_i)), 1e-12 * r.u_bsdf);
  EXPECT_NEAR(r.u_cc_bsdf, r.u_bsdf * in.geometry.cos_theta_s, 1e-15 * r.u_bsdf);
  // A spread below the model does not lower the uncertainty.
  in.scatter.spread = 1e-15;
  const double u_model = reduce_ok(in).u_bsdf;
  in.scatter.spread = 0;
  EXPECT_EQ(reduce_ok(in).u_bsdf, u_model);
  // Finite at zero net signal.
  in.scatter.signal = in.scatter.dark;
  r = reduce_ok(in);
  EXPECT_EQ(r.bsdf, 0.0);
  EXPECT_GT(r.u_bsdf, 0.0);
  EXPECT_TRUE(std::isfinite(r.u_bsdf));
}

TEST(ReductionFlags, NoiseFloorAndOverload) {
  auto in = base_input();
  in.noise.noise_floor = 1e-11;
  in.scatter.signal = in.scatter.dark + 5e-12;
  auto r = reduce_ok(in);
  EXPECT_EQ(r.flags, ga::reduction_flag::below_noise_floor);
  EXPECT_EQ(ga::describe_flags(r.flags), "below_noise_floor");
  // The floor as a BSDF is the BSDF a signal at the floor would give.
  in.scatter.signal = in.scatter.dark + 1e-11;
  r = reduce_ok(in);
  EXPECT_NEAR(r.bsdf_floor, r.bsdf, 1e-9 * r.bsdf);
  in.scatter.signal = in.scatter.dark + 2e-11;
  EXPECT_EQ(reduce_ok(in).flags, 0u);
  // Below the dark: reduced to a negative value and flagged, not refused.
  in.scatter.signal = in.scatter.dark - 1e-12;
  r = reduce_ok(in);
  EXPECT_LT(r.bsdf, 0.0);
  EXPECT_TRUE(r.flags & ga::reduction_flag::below_noise_floor);

  in = base_input();
  in.scatter.full_scale = 2e-9;
  r = reduce_ok(in);  // 5 nA on a 2 nA range
  EXPECT_EQ(r.flags, ga::reduction_flag::overload);
  in.scatter.full_scale = 2e-8;
  EXPECT_EQ(reduce_ok(in).flags, 0u);
  in.scatter.overload = true;
  EXPECT_EQ(reduce_ok(in).flags, ga::reduction_flag::overload);
  in.scatter.overload = false;
  in.reference.full_scale = 1e-3;
  EXPECT_EQ(ga::describe_flags(reduce_ok(in).flags), "reference_overload");
  in.reference.full_scale = 0;
  in.noise.noise_floor = 2e-3;
  EXPECT_EQ(ga::describe_flags(reduce_ok(in).flags), "below_noise_floor,reference_below_noise_floor");
}

TEST(ReductionRefusal, BadInputsNamed) {
  auto in = base_input();
  in.reference.signal = in.reference.dark;
  EXPECT_NE(refusal(in).find("re-measure the incident beam"), std::string::npos);
  in = base_input();
  in.scatter.gain = 0;
  EXPECT_NE(refusal(in).find("scatter reading: gain"), std::string::npos);
  in = base_input();
  in.geometry.cos_theta_s = 0;
  EXPECT_NE(refusal(in).find("cos theta_s"), std::string::npos);
  in = base_input();
  in.optics.solid_angle = 0;
  EXPECT_NE(refusal(in).find("solid angle"), std::string::npos);
  in = base_input();
  in.reference.repeats = 0;
  EXPECT_NE(refusal(in).find("reference reading: has zero repeats"), std::string::npos);
  in = base_input();
  in.scatter.signal = NAN;
  EXPECT_NE(refusal(in).find("not finite"), std::string::npos);
  in = base_input();
  in.noise.read_noise = -1;
  EXPECT_NE(refusal(in).find("read_noise"), std::string::npos);
  in = base_input();
  in.optics.hemisphere_index = 0.5;
  EXPECT_NE(refusal(in).find("hemisphere_index"), std::string::npos);
}

TEST(ReductionGeometry, ScatterCaseFromDirections) {
  const auto g = ga::directions_from_point(
      {ga::deg_to_rad(10), Medium::glass, ga::deg_to_rad(40), Lobe::reflection, 0.0, 0.0});
  const auto c = ga::scatter_case(g);
  EXPECT_EQ(c.lit_from, Medium::glass);
  EXPECT_EQ(c.lobe, Lobe::reflection);
  EXPECT_NEAR(c.cos_theta_s, std::cos(ga::deg_to_rad(40)), 1e-15);
}

TEST(ReductionNames, ParseAndPrint) {
  EXPECT_EQ(ga::parse_detector_mode("radiance"), DetectorMode::radiance);
  EXPECT_EQ(ga::parse_detector_mode("Power"), std::nullopt);
  EXPECT_EQ(ga::parse_btdf_convention("transmitted"), BtdfConvention::transmitted);
  EXPECT_EQ(ga::to_string(BtdfConvention::incident), "incident");
  EXPECT_EQ(ga::to_string(DetectorMode::power), "power");
}

TEST(ReductionUncertainty, ShotNoiseIsAPhotocurrentsOnly) {
  // (R2)'s q |S| / (G t) is the shot noise of a current: in watts (a power meter) or volts (a
  // lock-in) only the read noise and the flicker remain, and the BSDF, a ratio, is the same.
  ga::NoiseModel amperes;
  amperes.read_noise = 1e-12;
  amperes.integration_time = 0.01;
  amperes.relative = 0.001;
  ga::NoiseModel watts = amperes;
  watts.unit = ga::SignalUnit::watt;
  const double signal = 2e-6, dark = 1e-9, gain = 1.0;
  const double flicker = 0.001 * (signal - dark);
  EXPECT_DOUBLE_EQ(ga::reading_sigma(signal, dark, gain, watts), std::sqrt(1e-24 + flicker * flicker));
  EXPECT_DOUBLE_EQ(ga::reading_sigma(signal, dark, gain, amperes),
                   std::sqrt(1e-24 + 1.602176634e-19 * signal / 0.01 + flicker * flicker));
  auto in = base_input();
  in.noise = amperes;
  const auto in_amperes = reduce_ok(in);
  in.noise = watts;
  const auto in_watts = reduce_ok(in);
  EXPECT_DOUBLE_EQ(in_watts.bsdf, in_amperes.bsdf);
  EXPECT_LT(in_watts.u_bsdf, in_amperes.u_bsdf);  // the shot term is gone
}
