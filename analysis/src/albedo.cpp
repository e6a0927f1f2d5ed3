#include "gonio/analysis/albedo.hpp"

#include <algorithm>
#include <cmath>
#include <deque>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <string>
#include <vector>

namespace gonio::analysis {

namespace {

constexpr double kPi = std::numbers::pi;

// Gauss-Legendre nodes and weights on [0, 1], by Newton on P_n from the usual cosine guesses.
struct Rule {
  std::vector<double> x, w;
};

Rule gauss_legendre(int n) {
  Rule r;
  r.x.resize(static_cast<std::size_t>(n));
  r.w.resize(static_cast<std::size_t>(n));
  for (int k = 0; k < (n + 1) / 2; ++k) {
    double z = std::cos(kPi * (k + 0.75) / (n + 0.5));
    double dp = 1.0;
    for (int it = 0; it < 100; ++it) {
      double p0 = 1.0, p1 = z;
      for (int j = 2; j <= n; ++j) {
        const double p2 = ((2.0 * j - 1.0) * z * p1 - (j - 1.0) * p0) / j;
        p0 = p1;
        p1 = p2;
      }
      if (n == 1) p0 = 1.0;
      dp = n * (z * p1 - p0) / (z * z - 1.0);
      const double dz = p1 / dp;
      z -= dz;
      if (std::abs(dz) < 1e-16) break;
    }
    // Recompute the derivative at the converged node for the weight.
    double p0 = 1.0, p1 = z;
    for (int j = 2; j <= n; ++j) {
      const double p2 = ((2.0 * j - 1.0) * z * p1 - (j - 1.0) * p0) / j;
      p0 = p1;
      p1 = p2;
    }
    dp = n * (z * p1 - p0) / (z * z - 1.0);
    const double w = 2.0 / ((1.0 - z * z) * dp * dp);
    const auto a = static_cast<std::size_t>(k), b = static_cast<std::size_t>(n - 1 - k);
    r.x[a] = 0.5 * (1.0 - z);
    r.x[b] = 0.5 * (1.0 + z);
    r.w[a] = 0.5 * w;
    r.w[b] = 0.5 * w;
  }
  return r;
}

// Rules are made once per call and reused across the nested integrals (no global cache: the
// library holds no state). A deque, so references stay valid while inner levels add rules.
class Rules {
 public:
  const Rule& get(int n) {
    for (auto& [order, rule] : rules_)
      if (order == n) return rule;
    rules_.emplace_back(n, gauss_legendre(n));
    return rules_.back().second;
  }

 private:
  std::deque<std::pair<int, Rule>> rules_;
};

struct RT {
  double R = 0.0, T = 0.0;
  RT& operator+=(const RT& o) {
    R += o.R;
    T += o.T;
    return *this;
  }
  RT operator*(double s) const { return {R * s, T * s}; }
};

// A point of the D|m.n| sampling square in its first coordinate: u and its complement 1 - u,
// carried separately so that the tail (u -> 1, grazing microfacets) keeps full precision.
using U = UnitInterval;

template <class Dist>
class Integrator {
 public:
  Integrator(const Dist& dist, const Vec3d& wi, double eta_i, double eta_t, double tolerance)
      : dist_(dist), wi_(wi), eta_i_(eta_i), eta_t_(eta_t), tol_(tolerance) {
    sgn_ = wi.z > 0.0 ? 1.0 : -1.0;
    // Total internal reflection about m when (wi.m)^2 < 1 - (eta_t/eta_i)^2.
    const double ratio = eta_t / eta_i;
    k0_ = ratio < 1.0 ? 1.0 - ratio * ratio : 0.0;
  }

  Albedo run() {
    // Outer integral over phi in [0, pi] (wi lies in the xz plane, the integrand is even in
    // phi). Its integrand has kinks where a cut of the inner one appears or vanishes (e.g. the
    // onset of total internal reflection), so Gauss-Legendre panels are halved adaptively there
    // instead of raising one order globally. Panels split first at pi/2, where the back-facing
    // cut appears.
    RT total;
    for (int panel = 0; panel < 2; ++panel) {
      const double a = panel * kPi / 2.0, b = a + kPi / 2.0;
      total += adapt(a, b, outer_panel(a, b), tol_ / std::sqrt(2.0), 0);
    }
    return {total.R, total.T, error_, evaluations_};
  }

 private:
  RT outer_panel(double a, double b) {
    const Rule& rule = rules_.get(kOuterOrder);
    RT sum;
    for (std::size_t k = 0; k < rule.x.size(); ++k)
      sum += inner(a + (b - a) * rule.x[k]) * (rule.w[k] * (b - a) / kPi);
    return sum;
  }

  RT adapt(double a, double b, RT whole, double tol, int depth) {
    const double mid = 0.5 * (a + b);
    const RT left = outer_panel(a, mid), right = outer_panel(mid, b);
    RT both = left;
    both += right;
    const double diff = std::max(std::abs(both.R - whole.R), std::abs(both.T - whole.T));
    if (diff < tol || depth >= kMaxDepth) {
      error_ += diff;
      return both;
    }
    RT out = adapt(a, mid, left, tol / std::sqrt(2.0), depth + 1);
    out += adapt(mid, b, right, tol / std::sqrt(2.0), depth + 1);
    return out;
  }

  static constexpr int kOuterOrder = 16;
  static constexpr int kMaxDepth = 30;
  static constexpr int kMaxOrder = 1024;
  static constexpr int kScan = 96;

  Vec3d normal(U p, double phi) const {
    // Same transform as the walter sampler (physics.md table), from (u, 1 - u).
    const double comp = std::max(p.comp, std::numeric_limits<double>::min());  // log(0) guard
    const Cos2Sin2 cs = dist_.d_cos_transform({p.u, comp});
    const double s = std::sqrt(cs.sin2);
    return {s * std::cos(phi), s * std::sin(phi), std::sqrt(cs.cos2)};
  }

  // The inverse of the transform along theta_m: (u, 1 - u) of a polar angle.
  U from_theta(double theta) const {
    if (theta <= 0.0) return {0.0, 1.0};
    if (theta >= kPi / 2.0) return {1.0, 0.0};
    return dist_.d_cos_inverse(std::cos(theta), std::sin(theta));
  }

  // (41) weights of both branches at m: the integrand in the sampling square.
  RT integrand(const Vec3d& m) {
    ++evaluations_;
    const double c = dot(wi_, m);
    if (!(c * sgn_ > 0.0) || !(m.z > 0.0)) return {};
    const double base = std::abs(c) / (std::abs(wi_.z) * m.z);
    const double F = fresnel_dielectric(std::abs(c), eta_i_, eta_t_);
    RT out;
    out.R = F * dist_.G(wi_, reflect(wi_, m), m) * base;
    if (F < 1.0) {
      if (const auto wt = refract(wi_, m, eta_i_ / eta_t_))
        out.T = (1.0 - F) * dist_.G(wi_, *wt, m) * base;
    }
    return out;
  }

  // Smooth functions of theta_m (at fixed phi) whose zeros are where the integrand is cut or
  // has a kink: back-facing microfacet, reflected ray in the plane, total internal reflection
  // onset, refracted ray in the plane (continued through the TIR region so it stays continuous).
  static constexpr int kCuts = 4;
  double cut(int which, double theta, double phi) const {
    const Vec3d m = spherical_direction(theta, phi);
    const double c = dot(wi_, m);
    switch (which) {
      case 0:
        return sgn_ * c;
      case 1:
        return sgn_ * (2.0 * c * m.z - wi_.z);
      case 2:
        return k0_ > 0.0 ? c * c - k0_ : 1.0;
      default: {
        const double eta = eta_i_ / eta_t_;
        const double k = std::max(0.0, 1.0 + eta * eta * (c * c - 1.0));
        return -sgn_ * ((eta * c - sgn_ * std::sqrt(k)) * m.z - eta * wi_.z);
      }
    }
  }

  std::vector<double> breakpoints(double phi) const {
    std::vector<double> out{0.0, kPi / 2.0};
    const double step = (kPi / 2.0) / kScan;
    for (int which = 0; which < kCuts; ++which) {
      double a = 0.0, fa = cut(which, a, phi);
      for (int k = 1; k <= kScan; ++k) {
        const double b = k * step;
        const double fb = cut(which, b, phi);
        if ((fa < 0.0) != (fb < 0.0)) {
          double lo = a, hi = b, flo = fa;
          for (int it = 0; it < 60 && hi - lo > 1e-15; ++it) {
            const double mid = 0.5 * (lo + hi);
            const double fm = cut(which, mid, phi);
            if ((fm < 0.0) == (flo < 0.0)) {
              lo = mid;
              flo = fm;
            } else {
              hi = mid;
            }
          }
          out.push_back(0.5 * (lo + hi));
        }
        a = b;
        fa = fb;
      }
    }
    std::sort(out.begin(), out.end());
    return out;
  }

  // One piece [a, b] of the u1 axis, integrated in t with u = a + (b - a) g(t), where
  // g(t) = t^2 (3 - 2t) has g' = 0 at both ends. That makes the square-root behaviour at a total
  // internal reflection onset (1 - F ~ sqrt) smooth, and cancels the integrable (1 - u)^-1/2
  // growth of the GGX weight at grazing microfacets (u -> 1), so Gauss-Legendre converges fast.
  RT segment(U a, U b, double phi, int n) {
    const Rule& rule = rules_.get(n);
    RT sum;
    for (std::size_t k = 0; k < rule.x.size(); ++k) {
      const double t = rule.x[k];
      const double g = t * t * (3.0 - 2.0 * t);
      const double one_minus_g = (1.0 - t) * (1.0 - t) * (1.0 + 2.0 * t);
      // The complement is interpolated from the ends' complements: exact near u = 1.
      const U p{a.u + (b.u - a.u) * g, b.comp + (a.comp - b.comp) * one_minus_g};
      const double jac = (b.u - a.u) * 6.0 * t * (1.0 - t);
      sum += integrand(normal(p, phi)) * (rule.w[k] * jac);
    }
    return sum;
  }

  RT inner(double phi) {
    const std::vector<double> thetas = breakpoints(phi);
    RT total;
    for (std::size_t j = 0; j + 1 < thetas.size(); ++j) {
      const U a = from_theta(thetas[j]), b = from_theta(thetas[j + 1]);
      if (!(b.u > a.u)) continue;  // empty in u (e.g. both ends round to u = 1)
      RT prev = segment(a, b, phi, 8);
      for (int n = 16; n <= kMaxOrder; n *= 2) {
        const RT next = segment(a, b, phi, n);
        const double d = std::max(std::abs(next.R - prev.R), std::abs(next.T - prev.T));
        prev = next;
        if (d < 0.05 * tol_) break;
      }
      total += prev;
    }
    return total;
  }

  Dist dist_;
  Vec3d wi_;
  double eta_i_, eta_t_, tol_;
  double sgn_ = 1.0, k0_ = 0.0;
  int evaluations_ = 0;
  double error_ = 0.0;
  Rules rules_;
};

}  // namespace

Albedo albedo(const Microfacet<double>& model, const Vec3d& wi, double eta_i, double eta_t,
              double tolerance) {
  if (auto why = validate(model)) throw std::invalid_argument("albedo: " + *why);
  if (auto why = validate_indices(eta_i, eta_t)) throw std::invalid_argument("albedo: " + *why);
  if (!(tolerance > 0.0) || !std::isfinite(tolerance))
    throw std::invalid_argument("albedo: tolerance must be a positive number");
  if (!std::isfinite(wi.x) || !std::isfinite(wi.y) || !std::isfinite(wi.z) ||
      !(length_squared(wi) > 0.0))
    throw std::invalid_argument("albedo: wi must be a finite, non-zero direction");
  const Vec3d w = normalize(wi);
  if (!(w.z != 0.0))
    throw std::invalid_argument("albedo: wi lies in the surface plane (theta_i = 90 deg)");
  // Isotropic surface: rotate wi into the xz plane (x >= 0) so the integrand is even in phi.
  const Vec3d wi_xz{std::sqrt(sin2_theta(w)), 0.0, w.z};
  return visit(model, [&](const auto& dist) {
    Integrator integrator(dist, wi_xz, eta_i, eta_t, tolerance);
    return integrator.run();
  });
}

}  // namespace gonio::analysis
