// The analysis library's error-against-run-time report (issue 2), printed as plain tables:
//  (a) BSDF evaluations per second for each distribution, on a fixed mix of reflection and
//      transmission pairs (double);
//  (b) sampler weight variance and samples per second for each sampling method at 0, 60 and
//      80 deg incidence (GGX and Beckmann, alpha 0.394, light from air), and which method wins;
//  (c) aperture-averaged BSDF: relative error against evaluations and microseconds, for Beckmann
//      0.023 and GGX 0.394 at half-angles 0.25, 0.5, 1 and 2 deg, for the adaptive method over a
//      sequence of tolerances and for plain fixed-order Gauss-Legendre rules about the cone axis.
// Timing: std::chrono::steady_clock, each measurement repeated until it has run >= 20 ms;
// benchmark::DoNotOptimize keeps the work from being optimised away. Runs in well under a minute.
#include <benchmark/benchmark.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/sampling.hpp"

namespace {

using namespace gonio::analysis;
using Clock = std::chrono::steady_clock;

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr double kGlass = 1.51;

// Seconds per call of work(), repeating until at least min_seconds have passed.
template <class F>
double seconds_per_call(F&& work, double min_seconds = 0.02) {
  long calls = 0;
  const auto start = Clock::now();
  double elapsed = 0.0;
  do {
    work();
    ++calls;
    elapsed = std::chrono::duration<double>(Clock::now() - start).count();
  } while (elapsed < min_seconds);
  return elapsed / static_cast<double>(calls);
}

const char* name(Distribution d) {
  switch (d) {
    case Distribution::beckmann: return "beckmann";
    case Distribution::phong: return "phong";
    case Distribution::ggx: return "ggx";
  }
  return "?";
}

void rule(int width) { std::printf("%s\n", std::string(static_cast<std::size_t>(width), '-').c_str()); }

// (a) -------------------------------------------------------------------------------------------
void report_evaluation_rate() {
  std::printf("\n(a) BSDF evaluations per second (double; 4096 pairs, half reflection, half "
              "transmission, wi from air and from glass, theta 0-85 deg)\n");
  struct Pair {
    Vec3d wi, wo;
    double eta_i, eta_t;
  };
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<Pair> pairs;
  for (int k = 0; k < 4096; ++k) {
    const bool from_glass = k % 4 >= 2, transmit = k % 2 == 1;
    Vec3d wi = spherical_direction(85.0 * kDeg * u(rng), 2.0 * std::numbers::pi * u(rng));
    Vec3d wo = spherical_direction(85.0 * kDeg * u(rng), 2.0 * std::numbers::pi * u(rng));
    if (from_glass) wi.z = -wi.z;
    if ((wo.z * wi.z > 0.0) == transmit) wo.z = -wo.z;
    pairs.push_back({wi, wo, from_glass ? kGlass : 1.0, from_glass ? 1.0 : kGlass});
  }
  struct Row {
    Microfacet<double> model;
    const char* label;
  };
  const std::vector<Row> rows = {
      {{Distribution::beckmann, 0.023, G1Form::exact}, "alpha_b 0.023, exact G1"},
      {{Distribution::beckmann, 0.394, G1Form::exact}, "alpha_b 0.394, exact G1"},
      {{Distribution::beckmann, 0.394, G1Form::rational}, "alpha_b 0.394, rational G1"},
      {{Distribution::phong, phong_from_beckmann(0.394), G1Form::exact},
       "alpha_p 10.9 (= alpha_b 0.394), exact G1"},
      {{Distribution::phong, phong_from_beckmann(0.394), G1Form::rational},
       "alpha_p 10.9, rational G1"},
      {{Distribution::ggx, 0.394, G1Form::exact}, "alpha_g 0.394"},
  };
  std::printf("%-10s %-42s %14s %10s\n", "model", "parameters", "evals/s", "ns/eval");
  rule(79);
  for (const Row& row : rows) {
    const double t = seconds_per_call(
        [&] {
          for (const Pair& p : pairs)
            benchmark::DoNotOptimize(bsdf(row.model, p.wi, p.wo, p.eta_i, p.eta_t));
        },
        0.2);
    const double per_eval = t / static_cast<double>(pairs.size());
    std::printf("%-10s %-42s %14.3e %10.1f\n", name(row.model.distribution), row.label,
                1.0 / per_eval, per_eval * 1e9);
  }
}

// (b) -------------------------------------------------------------------------------------------
void report_sampling() {
  std::printf("\n(b) Sampler weights (estimator of R + T, a failed sample counts as weight 0): "
              "mean, variance, samples/s;\n    light from air into glass, 400000 samples each "
              "(mt19937_64). Efficiency = 1 / (variance x seconds per sample).\n");
  const std::vector<SamplingMethod> methods = {SamplingMethod::walter,
                                               SamplingMethod::walter_widened,
                                               SamplingMethod::visible};
  const std::vector<Microfacet<double>> models = {{Distribution::ggx, 0.394, G1Form::exact},
                                                  {Distribution::beckmann, 0.394, G1Form::exact}};
  const int n = 400000;
  std::printf("%-9s %5s %-15s %10s %12s %11s %12s %11s %9s\n", "model", "theta", "method", "mean",
              "variance", "max weight", "samples/s", "efficiency", "failed");
  rule(101);
  std::vector<std::string> verdicts;
  for (const Microfacet<double>& model : models)
    for (const double theta : {0.0, 60.0, 80.0}) {
      const Vec3d wi = spherical_direction(theta * kDeg, 0.0);
      double best_variance = INFINITY, best_efficiency = 0.0;
      std::string lowest_variance, most_efficient;
      for (const SamplingMethod method : methods) {
        std::mt19937_64 rng(12345);
        std::uniform_real_distribution<double> u(0.0, 1.0);
        double sum = 0.0, sum2 = 0.0, max_weight = 0.0;
        long failed = 0;
        const auto start = Clock::now();
        for (int k = 0; k < n; ++k) {
          const double us = u(rng), u1 = u(rng), u2 = u(rng);
          const std::optional<BsdfSample> s = sample_bsdf(model, wi, 1.0, kGlass, us, u1, u2, method);
          const double w = s ? s->weight : 0.0;
          if (!s) ++failed;
          sum += w;
          sum2 += w * w;
          max_weight = std::max(max_weight, w);
        }
        const double seconds = std::chrono::duration<double>(Clock::now() - start).count();
        const double mean = sum / n;
        const double variance = sum2 / n - mean * mean;
        const double per_sample = seconds / n;
        const double efficiency = 1.0 / (variance * per_sample);
        std::printf("%-9s %5.0f %-15s %10.6f %12.4e %11.3f %12.3e %11.3e %9ld\n",
                    name(model.distribution), theta, std::string(to_string(method)).c_str(), mean,
                    variance, max_weight, 1.0 / per_sample, efficiency, failed);
        if (variance < best_variance) {
          best_variance = variance;
          lowest_variance = to_string(method);
        }
        if (efficiency > best_efficiency) {
          best_efficiency = efficiency;
          most_efficient = to_string(method);
        }
      }
      char line[200];
      std::snprintf(line, sizeof line, "%-9s %2.0f deg: lowest variance %-15s most efficient %s",
                    name(model.distribution), theta, lowest_variance.c_str(),
                    most_efficient.c_str());
      verdicts.emplace_back(line);
    }
  std::printf("Measured winners:\n");
  for (const std::string& v : verdicts) std::printf("  %s\n", v.c_str());
}

// (c) -------------------------------------------------------------------------------------------
// Plain tensor Gauss-Legendre in (theta, phi) about the cone axis, order n x 2n: what one would
// write without looking for the peak.
double fixed_gauss_legendre(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wo,
                            double a, int n, int& evaluations) {
  std::vector<double> x(static_cast<std::size_t>(2 * n)), w(x.size());
  const auto nodes = [](int m, std::vector<double>& xs, std::vector<double>& ws) {
    xs.resize(static_cast<std::size_t>(m));
    ws.resize(xs.size());
    for (int i = 0; i < m; ++i) {
      double z = std::cos(std::numbers::pi * (i + 0.75) / (m + 0.5)), dp = 1.0;
      for (int it = 0; it < 100; ++it) {
        double p0 = 1.0, p1 = z;
        for (int k = 2; k <= m; ++k) {
          const double p2 = ((2.0 * k - 1.0) * z * p1 - (k - 1.0) * p0) / k;
          p0 = p1;
          p1 = p2;
        }
        dp = m * (z * p1 - p0) / (z * z - 1.0);
        const double dz = p1 / dp;
        z -= dz;
        if (std::abs(dz) < 1e-15) break;
      }
      xs[static_cast<std::size_t>(i)] = z;
      ws[static_cast<std::size_t>(i)] = 2.0 / ((1.0 - z * z) * dp * dp);
    }
  };
  std::vector<double> xt, wt, xp, wp;
  nodes(n, xt, wt);
  nodes(2 * n, xp, wp);
  const Frame frame(wo);
  double total = 0.0;
  for (std::size_t i = 0; i < xt.size(); ++i) {
    const double theta = 0.5 * a * (1.0 + xt[i]);
    double ring = 0.0;
    for (std::size_t j = 0; j < xp.size(); ++j) {
      const double phi = std::numbers::pi * (1.0 + xp[j]);
      ring += wp[j] * bsdf(model, wi, frame.to_world(spherical_direction(theta, phi)), 1.0, kGlass);
    }
    total += wt[i] * std::sin(theta) * ring;
  }
  evaluations = 2 * n * n;
  return total * 0.5 * a * std::numbers::pi / (2.0 * std::numbers::pi * (1.0 - std::cos(a)));
}

void aperture_rows(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wo,
                   double half_deg, const char* where) {
  const double a = half_deg * kDeg;
  ApertureOptions options;
  options.detector_half_angle = a;
  options.tolerance = 1e-12;
  const ApertureAverage ref = aperture_average(model, wi, wo, 1.0, kGlass, options);
  int check_evals = 0;
  const double check = fixed_gauss_legendre(model, wi, wo, a, 1024, check_evals);
  const double point = bsdf(model, wi, wo, 1.0, kGlass);
  std::printf("%-9s %6.3g %5.2f %-9s %-14s %12.6g   point value %.6g (x%.3f of it); ref check %.1e\n",
              name(model.distribution), model.alpha, half_deg, where, "reference", ref.value, point,
              point / ref.value, std::abs(check - ref.value) / ref.value);
  for (const double tolerance : {1e-1, 1e-2, 1e-3, 1e-4, 1e-6, 1e-8}) {
    options.tolerance = tolerance;
    ApertureAverage r;
    const double t =
        seconds_per_call([&] { r = aperture_average(model, wi, wo, 1.0, kGlass, options); });
    char label[32];
    std::snprintf(label, sizeof label, "adaptive %.0e", tolerance);
    std::printf("%-9s %6.3g %5.2f %-9s %-14s %12.6g %10.2e %9d %10.1f %5s\n",
                name(model.distribution), model.alpha, half_deg, where, label, r.value,
                std::abs(r.value - ref.value) / ref.value, r.evaluations, t * 1e6,
                r.converged ? "yes" : "no");
  }
  for (const int n : {4, 8, 16, 32}) {
    int evals = 0;
    double v = 0.0;
    const double t =
        seconds_per_call([&] { v = fixed_gauss_legendre(model, wi, wo, a, n, evals); });
    char label[32];
    std::snprintf(label, sizeof label, "GL %dx%d", n, 2 * n);
    std::printf("%-9s %6.3g %5.2f %-9s %-14s %12.6g %10.2e %9d %10.1f %5s\n",
                name(model.distribution), model.alpha, half_deg, where, label, v,
                std::abs(v - ref.value) / ref.value, evals, t * 1e6, "-");
  }
}

void report_aperture() {
  std::printf(
      "\n(c) Aperture-averaged BSDF, light from air at normal incidence, detector cone about the\n"
      "    transmission peak (wo = -z: 'peak') or with the peak 0.7 half-angles off the cone's axis\n"
      "    in the plane of incidence ('0.7 off'). rel error against the adaptive result at\n"
      "    tolerance 1e-12 ('ref check': its own difference from a 1024 x 2048-node Gauss-Legendre\n"
      "    rule). 'GL nx2n': plain tensor Gauss-Legendre in (theta, phi) about the cone's axis.\n"
      "    adaptive = aperture_average(); us = microseconds per call.\n");
  const std::vector<Microfacet<double>> models = {{Distribution::beckmann, 0.023, G1Form::exact},
                                                  {Distribution::ggx, 0.394, G1Form::exact}};
  const Vec3d wi{0.0, 0.0, 1.0};
  const auto header = [] {
    std::printf("%-9s %6s %5s %-9s %-14s %12s %10s %9s %10s %5s\n", "model", "alpha", "half",
                "where", "method", "value 1/sr", "rel error", "evals", "us", "conv");
    rule(98);
  };
  header();
  for (const Microfacet<double>& model : models)
    for (const double half_deg : {0.25, 0.5, 1.0, 2.0})
      for (const double off : {0.0, 0.7}) {
        const Vec3d wo = spherical_direction(std::numbers::pi - off * half_deg * kDeg, 0.0);
        aperture_rows(model, wi, wo, half_deg, off == 0.0 ? "peak" : "0.7 off");
      }
  std::printf("\n    A lobe much narrower than the cone (Beckmann alpha 1e-3, lobe ~0.02 deg wide), peak\n"
              "    0.3 deg off the axis of a 0.5 deg cone, out of the plane of incidence:\n");
  header();
  const Microfacet<double> narrow{Distribution::beckmann, 1e-3, G1Form::exact};
  const Vec3d peak{0.0, 0.0, -1.0};
  const Vec3d wo = Frame(peak).to_world(spherical_direction(0.3 * kDeg, 1.0));
  aperture_rows(narrow, wi, wo, 0.5, "0.3 off");
}

}  // namespace

int main() {
  const auto start = Clock::now();
  std::printf("gonio analysis report: error against run time (issue 2)\n");
  report_evaluation_rate();
  report_sampling();
  report_aperture();
  std::printf("\ntotal report time %.1f s\n",
              std::chrono::duration<double>(Clock::now() - start).count());
  return 0;
}
