// Samplers against their densities: chi-square goodness of fit over the whole sphere, the weight
// and pdf identities for every sample, robustness on the extreme-case grid, and a printout of
// each method's weight variance (the question of which method wins).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <numbers>
#include <ostream>
#include <random>
#include <string>
#include <vector>

#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/sampling.hpp"

namespace ga = gonio::analysis;
using ga::Distribution;
using ga::SamplingMethod;
using ga::Vec3d;

namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180.0;
constexpr double kGlass = 1.51;

// Uniform in [0, 1) from the top 53 bits: the same stream on every platform.
class Uniform {
 public:
  explicit Uniform(std::uint64_t seed) : rng_(seed) {}
  double operator()() { return static_cast<double>(rng_() >> 11) * 0x1p-53; }

 private:
  std::mt19937_64 rng_;
};

// ---- chi-square distribution: regularized upper incomplete gamma Q(a, x) ----
double gamma_q(double a, double x) {
  if (x <= 0.0) return 1.0;
  const double log_prefix = a * std::log(x) - x - std::lgamma(a);
  if (x < a + 1.0) {  // series for P
    double term = 1.0 / a, sum = term;
    for (int n = 1; n < 100000; ++n) {
      term *= x / (a + n);
      sum += term;
      if (std::abs(term) < 1e-16 * std::abs(sum)) break;
    }
    return 1.0 - sum * std::exp(log_prefix);
  }
  // Continued fraction for Q (modified Lentz).
  const double tiny = 1e-300;
  double b = x + 1.0 - a, c = 1.0 / tiny, d = 1.0 / b, h = d;
  for (int i = 1; i < 100000; ++i) {
    const double an = -i * (i - a);
    b += 2.0;
    d = an * d + b;
    if (std::abs(d) < tiny) d = tiny;
    c = b + an / c;
    if (std::abs(c) < tiny) c = tiny;
    d = 1.0 / d;
    const double delta = d * c;
    h *= delta;
    if (std::abs(delta - 1.0) < 1e-16) break;
  }
  return std::exp(log_prefix) * h;
}

double chi2_p_value(double chi2, int dof) {
  return gamma_q(0.5 * dof, 0.5 * chi2);
}

// Pools bins with expected count below 5 and returns {chi2, dof}.
std::pair<double, int> chi_square(const std::vector<double>& expected,
                                  const std::vector<double>& observed) {
  double chi2 = 0.0, pooled_e = 0.0, pooled_o = 0.0;
  int bins = 0;
  std::size_t smallest = expected.size();
  for (std::size_t k = 0; k < expected.size(); ++k) {
    if (expected[k] < 5.0) {
      pooled_e += expected[k];
      pooled_o += observed[k];
      continue;
    }
    if (smallest == expected.size() || expected[k] < expected[smallest]) smallest = k;
  }
  for (std::size_t k = 0; k < expected.size(); ++k) {
    if (expected[k] < 5.0) continue;
    double e = expected[k], o = observed[k];
    if (pooled_e < 5.0 && k == smallest) {  // too little to stand alone: join the smallest bin
      e += pooled_e;
      o += pooled_o;
    }
    chi2 += (o - e) * (o - e) / e;
    ++bins;
  }
  if (pooled_e >= 5.0) {
    chi2 += (pooled_o - pooled_e) * (pooled_o - pooled_e) / pooled_e;
    ++bins;
  }
  return {chi2, bins - 1};
}

// ---- binning of directions in a space warped around the lobes ----
// Each hemisphere (pole +z or -z) is binned in (s, t): theta = theta_c + w_theta sinh(s) from its
// pole, psi = phi - phi_c = w_phi sinh(t). Bins are uniform in (s, t): fine at the lobe centre,
// growing geometrically away from it, so a 0.02-wide lobe spans many bins.
struct Warp {
  double theta_c, w_theta, w_phi, phi_c;
  double s0, s1, t0, t1, s_break;
  int ns, nt, n_low;  // n_low of the ns theta bins lie below s_break
  double pole;        // +1 or -1

  // theta_break (optional) becomes a bin edge: the transmitted density jumps there (below).
  Warp(double theta_c_, double width, double phi_c_, double pole_, int ns_, int nt_,
       double theta_break = -1.0)
      : theta_c(theta_c_), phi_c(phi_c_), ns(ns_), nt(nt_), pole(pole_) {
    w_theta = std::max(width, 1e-3);
    w_phi = std::min(kPi, std::max(width, 1e-3) / std::max(std::sin(theta_c), width));
    s0 = std::asinh((0.0 - theta_c) / w_theta);
    s1 = std::asinh((kPi / 2.0 - theta_c) / w_theta);
    t0 = std::asinh(-kPi / w_phi);
    t1 = std::asinh(kPi / w_phi);
    s_break = s1;
    n_low = ns;
    if (theta_break > 0.0 && theta_break < kPi / 2.0) {
      s_break = std::asinh((theta_break - theta_c) / w_theta);
      n_low = std::clamp(static_cast<int>(std::lround(ns * (s_break - s0) / (s1 - s0))), 1, ns - 1);
    }
  }
  // Lower edge of theta bin i (i = ns gives s1).
  double s_edge(int i) const {
    if (i <= n_low) return s0 + (s_break - s0) * i / n_low;
    return s_break + (s1 - s_break) * (i - n_low) / (ns - n_low);
  }
  double theta(double s) const { return theta_c + w_theta * std::sinh(s); }
  double psi(double t) const { return w_phi * std::sinh(t); }
  Vec3d direction(double s, double t) const {
    const double th = theta(s), ph = phi_c + psi(t);
    return {std::sin(th) * std::cos(ph), std::sin(th) * std::sin(ph), pole * std::cos(th)};
  }
  // dw = sin(theta) dtheta dpsi = sin(theta) w_theta cosh(s) w_phi cosh(t) ds dt
  double jacobian(double s, double t) const {
    return std::sin(theta(s)) * w_theta * std::cosh(s) * w_phi * std::cosh(t);
  }
  // Bin of a direction on this hemisphere, or -1.
  int bin(const Vec3d& w) const {
    if (!(w.z * pole > 0.0)) return -1;
    const double th = std::atan2(std::sqrt(w.x * w.x + w.y * w.y), pole * w.z);
    double ps = std::atan2(w.y, w.x) - phi_c;
    while (ps < -kPi) ps += 2.0 * kPi;
    while (ps >= kPi) ps -= 2.0 * kPi;
    const double s = std::asinh((th - theta_c) / w_theta);
    const double t = std::asinh(ps / w_phi);
    const int i =
        s < s_break
            ? std::clamp(static_cast<int>((s - s0) / (s_break - s0) * n_low), 0, n_low - 1)
            : std::clamp(n_low + static_cast<int>((s - s_break) / (s1 - s_break) * (ns - n_low)),
                         n_low, ns - 1);
    const int j = std::clamp(static_cast<int>((t - t0) / (t1 - t0) * nt), 0, nt - 1);
    return i * nt + j;
  }
};

constexpr double kGaussX[4] = {-0.8611363115940526, -0.3399810435848563, 0.3399810435848563,
                               0.8611363115940526};
constexpr double kGaussW[4] = {0.3478548451374538, 0.6521451548625461, 0.6521451548625461,
                               0.3478548451374538};

template <class Pdf>
double gauss4x4(const Warp& w, const Pdf& pdf, double sa, double sb, double ta, double tb) {
  double sum = 0.0;
  for (int a = 0; a < 4; ++a) {
    const double s = 0.5 * (sa + sb) + 0.5 * (sb - sa) * kGaussX[a];
    for (int b = 0; b < 4; ++b) {
      const double t = 0.5 * (ta + tb) + 0.5 * (tb - ta) * kGaussX[b];
      sum += kGaussW[a] * kGaussW[b] * pdf(w.direction(s, t)) * w.jacobian(s, t);
    }
  }
  return sum * 0.25 * (sb - sa) * (tb - ta);
}

// Adaptive: a cell is accepted when its 4x4 rule agrees with the sum over its quarters.
template <class Pdf>
double integrate_cell(const Warp& w, const Pdf& pdf, double sa, double sb, double ta, double tb,
                      double whole, int depth) {
  const double sm = 0.5 * (sa + sb), tm = 0.5 * (ta + tb);
  const double q[4] = {gauss4x4(w, pdf, sa, sm, ta, tm), gauss4x4(w, pdf, sm, sb, ta, tm),
                       gauss4x4(w, pdf, sa, sm, tm, tb), gauss4x4(w, pdf, sm, sb, tm, tb)};
  const double sum = q[0] + q[1] + q[2] + q[3];
  // 3e-4 relative (plus 1e-8 absolute, under 1e-3 of a count) keeps the error of an expected
  // count far below its Poisson noise.
  if (depth >= 4 || std::abs(sum - whole) <= 3e-4 * std::abs(sum) + 1e-8) return sum;
  return integrate_cell(w, pdf, sa, sm, ta, tm, q[0], depth + 1) +
         integrate_cell(w, pdf, sm, sb, ta, tm, q[1], depth + 1) +
         integrate_cell(w, pdf, sa, sm, tm, tb, q[2], depth + 1) +
         integrate_cell(w, pdf, sm, sb, tm, tb, q[3], depth + 1);
}

template <class Pdf>
std::vector<double> bin_integrals(const Warp& w, const Pdf& pdf) {
  std::vector<double> out(static_cast<std::size_t>(w.ns * w.nt));
  const double dt = (w.t1 - w.t0) / w.nt;
  for (int i = 0; i < w.ns; ++i)
    for (int j = 0; j < w.nt; ++j) {
      const double sa = w.s_edge(i), sb = w.s_edge(i + 1), ta = w.t0 + j * dt;
      const double whole = gauss4x4(w, pdf, sa, sb, ta, ta + dt);
      out[static_cast<std::size_t>(i * w.nt + j)] =
          integrate_cell(w, pdf, sa, sb, ta, ta + dt, whole, 0);
    }
  return out;
}

// ---- the configurations ----
struct Config {
  Distribution dist;
  double alpha_b;  // Beckmann-equivalent width (Phong: converted to its exponent)
  double theta_deg;
  bool inside;  // light inside the glass
  SamplingMethod method;
};

ga::Microfacet<double> model_of(const Config& c) {
  return {c.dist, c.dist == Distribution::phong ? ga::phong_from_beckmann(c.alpha_b) : c.alpha_b,
          ga::G1Form::exact};
}

Vec3d wi_of(double theta_deg, bool inside) {
  const double t = theta_deg * kDeg;
  return {std::sin(t), 0.0, inside ? -std::cos(t) : std::cos(t)};
}

std::string name_of(const Config& c) {
  const char* d = c.dist == Distribution::ggx        ? "ggx"
                  : c.dist == Distribution::beckmann ? "beckmann"
                                                     : "phong";
  std::string m(ga::to_string(c.method));
  std::replace(m.begin(), m.end(), '-', '_');
  char buf[160];
  std::snprintf(buf, sizeof buf, "%s_a%03d_t%02d_%s_%s", d, static_cast<int>(c.alpha_b * 100 + 0.5),
                static_cast<int>(c.theta_deg), c.inside ? "inside" : "air", m.c_str());
  return buf;
}

std::vector<Config> chi2_configs() {
  std::vector<Config> out;
  for (Distribution d : {Distribution::beckmann, Distribution::ggx, Distribution::phong})
    for (SamplingMethod m :
         {SamplingMethod::walter, SamplingMethod::walter_widened, SamplingMethod::visible}) {
      if (ga::sampling_supported(d, m)) continue;
      for (bool inside : {false, true})
        for (double alpha : {0.02, 0.2, 1.0}) {
          // From inside, 60 deg is past the critical angle (41.47 deg): total internal reflection
          // of the mean surface, transmission only through tilted microfacets.
          const std::vector<double> thetas = inside ? std::vector<double>{0.0, 35.0, 60.0, 89.0}
                                                    : std::vector<double>{0.0, 45.0, 89.0};
          for (double t : thetas) out.push_back({d, alpha, t, inside, m});
        }
    }
  return out;
}

// gtest prints a failing parameter with this instead of its bytes.
void PrintTo(const Config& c, std::ostream* os) {
  *os << name_of(c);
}

const std::vector<Config>& all_configs() {
  static const std::vector<Config> configs = chi2_configs();
  return configs;
}

constexpr int kSamples = 60000;

class SamplerChiSquare : public ::testing::TestWithParam<Config> {};

TEST_P(SamplerChiSquare, MatchesPdfAndWeightIdentities) {
  const Config c = GetParam();
  const auto model = model_of(c);
  const Vec3d wi = wi_of(c.theta_deg, c.inside);
  const double eta_i = c.inside ? kGlass : 1.0, eta_t = c.inside ? 1.0 : kGlass;

  // Lobe centres: specular reflection about n, and the refracted direction (grazing under total
  // internal reflection); both at azimuth pi since wi lies at azimuth 0.
  const double ti = c.theta_deg * kDeg;
  const double sin_t = eta_i / eta_t * std::sin(ti);
  const double theta_t = sin_t < 1.0 ? std::asin(sin_t) : kPi / 2.0;
  const double pole_r = c.inside ? -1.0 : 1.0;
  const Warp warp_r(ti, 2.0 * c.alpha_b, kPi, pole_r, 24, 48);
  // The transmitted density jumps to 0 where h_t ~ -(eta_i wi + eta_t wo) passes the horizon
  // (microfacets lie above it): on the circle |wo.z| = eta_i |wi.z| / eta_t. Make it a bin edge.
  const double z_break = eta_i * std::abs(wi.z) / eta_t;
  const Warp warp_t(theta_t, 0.7 * c.alpha_b, kPi, -pole_r, 24, 48,
                    z_break < 1.0 ? std::acos(z_break) : -1.0);

  auto pdf = [&](const Vec3d& wo) { return ga::pdf_bsdf(model, wi, wo, eta_i, eta_t, c.method); };
  std::vector<double> expected = bin_integrals(warp_r, pdf);
  const std::vector<double> et = bin_integrals(warp_t, pdf);
  expected.insert(expected.end(), et.begin(), et.end());
  double total = 0.0;
  for (double e : expected) total += e;

  std::vector<double> observed(expected.size() + 1, 0.0);
  std::uint64_t seed = 1469598103934665603ull;  // FNV-1a of the name: a fixed seed per case
  for (char ch : name_of(c)) seed = (seed ^ static_cast<unsigned char>(ch)) * 1099511628211ull;
  Uniform u(seed);
  int rejected = 0, weight_mismatch = 0, pdf_mismatch = 0, over_one = 0;
  const std::size_t nr = expected.size() / 2;
  for (int k = 0; k < kSamples; ++k) {
    const double us = u(), u1 = u(), u2 = u();
    const auto s = ga::sample_bsdf(model, wi, eta_i, eta_t, us, u1, u2, c.method);
    if (!s) {
      ++rejected;
      continue;
    }
    ASSERT_TRUE(std::isfinite(s->weight) && std::isfinite(s->pdf) && s->pdf > 0.0);
    ASSERT_NEAR(length(s->wo), 1.0, 1e-12);
    ASSERT_EQ(s->reflected, s->wo.z * wi.z > 0.0);
    const int br = warp_r.bin(s->wo), bt = warp_t.bin(s->wo);
    ASSERT_TRUE(br >= 0 || bt >= 0);
    observed[br >= 0 ? static_cast<std::size_t>(br) : nr + static_cast<std::size_t>(bt)] += 1.0;

    const double p = pdf(s->wo);
    const double f = ga::bsdf(model, wi, s->wo, eta_i, eta_t);
    if (std::abs(p / s->pdf - 1.0) > 1e-9) ++pdf_mismatch;
    const double w = f * std::abs(s->wo.z) / p;
    if (std::abs(w - s->weight) > 1e-9 * std::max(w, 1e-300)) ++weight_mismatch;
    if (c.method == SamplingMethod::visible && s->weight > 1.0 + 1e-12) ++over_one;
  }
  EXPECT_EQ(pdf_mismatch, 0) << "pdf_bsdf differs from the sample's pdf";
  EXPECT_EQ(weight_mismatch, 0) << "weight != f |wo.n| / pdf_bsdf";
  EXPECT_EQ(over_one, 0) << "visible-normal weight above 1";

  // The density integrates to what the sampler accepts.
  const double accepted = 1.0 - static_cast<double>(rejected) / kSamples;
  EXPECT_LT(total, 1.0 + 1e-3);
  EXPECT_NEAR(total, accepted, 5.0 * std::sqrt(accepted * (1.0 - accepted) / kSamples) + 2e-3)
      << "integral of pdf_bsdf over the sphere vs accepted fraction";

  for (double& e : expected) e *= kSamples;
  expected.push_back(std::max(0.0, 1.0 - total) * kSamples);  // the rejections are a bin too
  observed.back() = rejected;
  const auto [chi2, dof] = chi_square(expected, observed);
  // Bins with fewer than 5 expected samples are pooled: with too few left the test could not
  // tell (the narrowest configurations keep 22).
  ASSERT_GE(dof, 10) << "too few bins to judge the sampler";
  const double p_value = chi2_p_value(chi2, dof);
  const double significance = 1e-3 / static_cast<double>(all_configs().size());  // Bonferroni
  EXPECT_GT(p_value, significance) << "chi2 = " << chi2 << " with " << dof << " dof";
  if (p_value <= significance) {  // name the worst bins to help whoever debugs this
    std::vector<std::size_t> order(expected.size());
    for (std::size_t k = 0; k < order.size(); ++k) order[k] = k;
    auto term = [&](std::size_t k) {
      return expected[k] > 0.0
                 ? (observed[k] - expected[k]) * (observed[k] - expected[k]) / expected[k]
                 : observed[k];
    };
    std::partial_sort(order.begin(), order.begin() + 5, order.end(),
                      [&](std::size_t a, std::size_t b) { return term(a) > term(b); });
    for (int k = 0; k < 5; ++k) {
      const std::size_t b = order[static_cast<std::size_t>(k)];
      std::printf("  bin %zu (%s, s %zu, t %zu): expected %.2f observed %.0f\n", b,
                  b == expected.size() - 1 ? "rejected"
                  : b < nr                 ? "reflection"
                                           : "transmission",
                  (b % nr) / 48, (b % nr) % 48, expected[b], observed[b]);
    }
  }
}

INSTANTIATE_TEST_SUITE_P(AllSamplers, SamplerChiSquare, ::testing::ValuesIn(all_configs()),
                         [](const ::testing::TestParamInfo<Config>& param) {
                           return name_of(param.param);
                         });

// sample_wm against pdf_wm on its own (the microfacet-normal sampler).
TEST(MicrofacetNormalSampler, ChiSquareAndNormalisation) {
  struct Case {
    Distribution d;
    double alpha_b, theta_deg;
    SamplingMethod m;
  };
  const Case cases[] = {{Distribution::ggx, 0.02, 60, SamplingMethod::visible},
                        {Distribution::ggx, 1.0, 89, SamplingMethod::visible},
                        {Distribution::beckmann, 0.05, 80, SamplingMethod::visible},
                        {Distribution::beckmann, 1.0, 30, SamplingMethod::visible},
                        {Distribution::phong, 0.3, 60, SamplingMethod::walter_widened},
                        {Distribution::ggx, 0.3, 60, SamplingMethod::walter}};
  const double significance = 1e-3 / std::size(cases);
  for (const Case& k : cases) {
    const Config cfg{k.d, k.alpha_b, k.theta_deg, false, k.m};
    const auto model = model_of(cfg);
    const Vec3d wi = wi_of(k.theta_deg, true);  // from below: visibility by symmetry
    const Warp warp(0.0, k.alpha_b, 0.0, 1.0, 24, 24);
    auto pdf = [&](const Vec3d& m) { return ga::pdf_wm(model, wi, m, k.m); };
    std::vector<double> expected = bin_integrals(warp, pdf);
    double total = 0.0;
    for (double e : expected) total += e;
    EXPECT_NEAR(total, 1.0, 1e-3) << name_of(cfg);
    std::vector<double> observed(expected.size(), 0.0);
    Uniform u(77);
    constexpr int n = 50000;
    for (int s = 0; s < n; ++s) {
      const Vec3d m = ga::sample_wm(model, wi, u(), u(), k.m);
      ASSERT_GT(m.z, 0.0);
      ASSERT_NEAR(length(m), 1.0, 1e-12);
      if (k.m == SamplingMethod::visible) {
        ASSERT_LT(dot(wi, m), 0.0) << "not visible from wi";
      }
      observed[static_cast<std::size_t>(warp.bin(m))] += 1.0;
    }
    for (double& e : expected) e *= n;
    const auto [chi2, dof] = chi_square(expected, observed);
    EXPECT_GT(chi2_p_value(chi2, dof), significance) << name_of(cfg) << " chi2 " << chi2;
  }
}

TEST(Sampling, PhongVisibleIsRefused) {
  const ga::Microfacet<double> phong{Distribution::phong, 100.0};
  const auto why = ga::sampling_supported(Distribution::phong, SamplingMethod::visible);
  ASSERT_TRUE(why.has_value());
  EXPECT_NE(why->find("Phong"), std::string::npos);
  EXPECT_FALSE(ga::sampling_supported(Distribution::beckmann, SamplingMethod::visible));
  EXPECT_FALSE(ga::sampling_supported(Distribution::phong, SamplingMethod::walter_widened));
  const Vec3d wi{0.0, 0.0, 1.0};
  EXPECT_FALSE(ga::sample_bsdf(phong, wi, 1.0, kGlass, 0.5, 0.5, 0.5, SamplingMethod::visible));
  EXPECT_EQ(ga::pdf_bsdf(phong, wi, {0.0, 0.0, -1.0}, 1.0, kGlass, SamplingMethod::visible), 0.0);
  EXPECT_EQ(ga::pdf_wm(phong, wi, {0.0, 0.0, 1.0}, SamplingMethod::visible), 0.0);
  // The same model samples fine with the other methods.
  EXPECT_TRUE(ga::sample_bsdf(phong, wi, 1.0, kGlass, 0.5, 0.5, 0.5, SamplingMethod::walter));
}

TEST(Sampling, MethodNamesRoundTrip) {
  for (SamplingMethod m :
       {SamplingMethod::walter, SamplingMethod::walter_widened, SamplingMethod::visible})
    EXPECT_EQ(ga::parse_sampling_method(ga::to_string(m)), m);
  EXPECT_FALSE(ga::parse_sampling_method("walter_widened"));
  EXPECT_FALSE(ga::parse_sampling_method(""));
}

TEST(Sampling, ErfcInverseRoundTripsIncludingTails) {
  for (double q : {1e-300, 1e-30, 1e-16, 1e-8, 0.01, 0.3, 0.999, 1.0, 1.2, 1.9, 2.0 - 1e-12}) {
    const double x = ga::erfc_inverse(q);
    ASSERT_TRUE(std::isfinite(x)) << q;
    // d log erfc / dx ~ -2x: a last-bit error in x is a 2x^2 * 1e-16 relative error in erfc.
    EXPECT_NEAR(std::erfc(x) / q, 1.0, 1e-15 * (4.0 + 4.0 * x * x)) << "q = " << q;
  }
  EXPECT_TRUE(std::isfinite(ga::erfc_inverse(0.0)));
  EXPECT_TRUE(std::isfinite(ga::erfc_inverse(2.0)));
}

TEST(Sampling, WidenedAlphaFollowsThePaper) {
  EXPECT_NEAR(ga::widened_alpha(Distribution::ggx, 0.5, 1.0), 0.5, 1e-15);
  EXPECT_NEAR(ga::widened_alpha(Distribution::beckmann, 0.5, 0.25), 0.55, 1e-15);
  // Phong: widen the equivalent Beckmann width.
  const double ap = ga::widened_alpha(Distribution::phong, ga::phong_from_beckmann(0.2), 0.0);
  EXPECT_NEAR(ga::beckmann_from_phong(ap), 0.24, 1e-12);
}

// Finite results (or a clean nullopt) on the extreme-case grid of physics.md.
TEST(Sampling, ExtremeCasesStayFinite) {
  const double alphas[] = {1e-4, 1e-3, 0.02, 1.0, 10.0};
  const double phong_exponents[] = {0.0, 1.0, 1e3, 1e6};
  const double cosines[] = {1.0, 0.5, 1e-3, 1e-6, 1e-9};
  const double us[] = {0.0, 1e-300, 0.5, 1.0 - 0x1p-53, 1.0};
  const std::pair<double, double> indices[] = {
      {1.0, kGlass}, {kGlass, 1.0}, {kGlass, kGlass}, {kGlass, kGlass + 1e-12}};
  std::vector<ga::Microfacet<double>> models;
  for (double a : alphas) {
    models.push_back({Distribution::ggx, a, ga::G1Form::exact});
    models.push_back({Distribution::beckmann, a, ga::G1Form::exact});
    models.push_back({Distribution::beckmann, a, ga::G1Form::rational});
  }
  for (double e : phong_exponents) models.push_back({Distribution::phong, e, ga::G1Form::exact});
  int samples = 0;
  for (const auto& model : models)
    for (SamplingMethod m :
         {SamplingMethod::walter, SamplingMethod::walter_widened, SamplingMethod::visible})
      for (double c : cosines)
        for (double side : {1.0, -1.0})
          for (auto [ei, et] : indices) {
            const Vec3d wi{std::sqrt((1.0 - c) * (1.0 + c)), 0.0, side * c};
            for (double u1 : us)
              for (double u2 : {0.0, 0.3, 1.0 - 0x1p-53}) {
                const Vec3d wm = ga::sample_wm(model, wi, u1, u2, m);
                ASSERT_TRUE(std::isfinite(wm.x) && std::isfinite(wm.y) && std::isfinite(wm.z));
                ASSERT_GT(wm.z, 0.0);
                ASSERT_TRUE(std::isfinite(ga::pdf_wm(model, wi, wm, m)));
                for (double sel : {0.0, 0.999999}) {
                  const auto s = ga::sample_bsdf(model, wi, ei, et, sel, u1, u2, m);
                  if (!s) continue;
                  ++samples;
                  ASSERT_TRUE(std::isfinite(s->weight) && s->weight >= 0.0);
                  ASSERT_TRUE(std::isfinite(s->pdf) && s->pdf > 0.0);
                  ASSERT_TRUE(std::isfinite(s->wo.z));
                  ASSERT_TRUE(std::isfinite(ga::pdf_bsdf(model, wi, s->wo, ei, et, m)));
                }
              }
            // Arbitrary pairs, including in-plane and exactly opposite directions.
            for (const Vec3d& wo :
                 {Vec3d{0, 0, 1}, Vec3d{0, 0, -1}, -wi, Vec3d{1, 0, 0}, Vec3d{wi.x, 0.0, -wi.z}})
              ASSERT_TRUE(std::isfinite(ga::pdf_bsdf(model, wi, wo, ei, et, m)));
          }
  EXPECT_GT(samples, 1000);
  // Index matched: the transmitted ray is a delta, never sampled; eta within 1e-12 likewise.
  const ga::Microfacet<double> ggx{Distribution::ggx, 0.3};
  for (auto [ei, et] : {std::pair{kGlass, kGlass}, std::pair{kGlass, kGlass + 1e-12}}) {
    const auto s =
        ga::sample_bsdf(ggx, {0.0, 0.0, 1.0}, ei, et, 0.5, 0.3, 0.3, SamplingMethod::visible);
    EXPECT_FALSE(s.has_value());
  }
  // Refused input.
  EXPECT_FALSE(ga::sample_bsdf(ggx, {0, 0, 1}, 0.5, kGlass, 0.5, 0.5, 0.5, SamplingMethod::walter));
  EXPECT_FALSE(ga::sample_bsdf(ggx, {1, 0, 0}, 1.0, kGlass, 0.5, 0.5, 0.5, SamplingMethod::walter));
}

// The rational G1 changes the weights (not the densities): the identities still hold.
TEST(Sampling, RationalG1WeightsMatchTheBsdf) {
  for (Distribution d : {Distribution::beckmann, Distribution::phong})
    for (SamplingMethod m :
         {SamplingMethod::walter, SamplingMethod::walter_widened, SamplingMethod::visible}) {
      if (ga::sampling_supported(d, m)) continue;
      const ga::Microfacet<double> model{
          d, d == Distribution::phong ? ga::phong_from_beckmann(0.3) : 0.3, ga::G1Form::rational};
      for (bool inside : {false, true}) {
        const Vec3d wi = wi_of(70.0, inside);
        const double ei = inside ? kGlass : 1.0, et = inside ? 1.0 : kGlass;
        Uniform u(5);
        int checked = 0;
        for (int k = 0; k < 2000; ++k) {
          const auto s = ga::sample_bsdf(model, wi, ei, et, u(), u(), u(), m);
          if (!s) continue;
          const double p = ga::pdf_bsdf(model, wi, s->wo, ei, et, m);
          const double f = ga::bsdf(model, wi, s->wo, ei, et);
          ASSERT_NEAR(p / s->pdf, 1.0, 1e-9);
          ASSERT_NEAR(f * std::abs(s->wo.z) / p, s->weight, 1e-9 * s->weight + 1e-300);
          ++checked;
        }
        EXPECT_GT(checked, 500);
      }
    }
}

// Total internal reflection: past the critical angle a smooth-ish surface reflects everything.
TEST(Sampling, TotalInternalReflectionAlwaysReflects) {
  const ga::Microfacet<double> ggx{Distribution::ggx, 1e-3};
  const Vec3d wi = wi_of(60.0, true);
  Uniform u(3);
  for (int k = 0; k < 1000; ++k) {
    const auto s = ga::sample_bsdf(ggx, wi, kGlass, 1.0, u(), u(), u(), SamplingMethod::visible);
    ASSERT_TRUE(s.has_value());
    EXPECT_TRUE(s->reflected);
    EXPECT_LT(s->wo.z, 0.0);
  }
}

// The report the lead asked for: weight variance of each method (rejections count as weight 0,
// i.e. the variance of the one-sample estimator of R + T), air into glass.
TEST(Sampling, WeightVarianceReport) {
  struct Row {
    const char* label;
    ga::Microfacet<double> model;
  };
  const Row rows[] = {{"ggx 0.394", {Distribution::ggx, 0.394}},
                      {"beckmann 0.1", {Distribution::beckmann, 0.1}}};
  constexpr int n = 100000;
  std::printf("%-13s %5s %15s %15s %15s\n", "model", "theta", "walter", "walter-widened",
              "visible");
  for (const Row& r : rows)
    for (double theta : {0.0, 60.0, 80.0}) {
      double var[3];
      for (int mi = 0; mi < 3; ++mi) {
        const auto method = static_cast<SamplingMethod>(mi);
        Uniform u(2024);
        double sum = 0.0, sum2 = 0.0;
        for (int k = 0; k < n; ++k) {
          const auto s =
              ga::sample_bsdf(r.model, wi_of(theta, false), 1.0, kGlass, u(), u(), u(), method);
          const double w = s ? s->weight : 0.0;
          sum += w;
          sum2 += w * w;
        }
        const double mean = sum / n;
        var[mi] = sum2 / n - mean * mean;
      }
      std::printf("%-13s %5.0f %15.5g %15.5g %15.5g\n", r.label, theta, var[0], var[1], var[2]);
      if (theta >= 60.0) {
        EXPECT_LT(var[2], var[0]) << r.label << " at " << theta << " deg";
        EXPECT_LT(var[2], var[1]) << r.label << " at " << theta << " deg";
      }
    }
}

}  // namespace
