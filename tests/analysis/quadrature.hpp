// Test-only reference quadrature: composite Gauss-Legendre on panels that refine geometrically
// toward a peak, accurate enough to check identities to 1e-6 on lobes as narrow as alpha = 0.02.
#pragma once

#include <cmath>
#include <functional>
#include <vector>

namespace gonio::test {

// Gauss-Legendre nodes and weights on [-1, 1] by Newton iteration on P_n.
inline void gauss_legendre(int n, std::vector<double>& x, std::vector<double>& w) {
  x.assign(n, 0.0);
  w.assign(n, 0.0);
  for (int i = 0; i < n; ++i) {
    double z = std::cos(M_PI * (i + 0.75) / (n + 0.5));
    double dp = 1.0;
    for (int iter = 0; iter < 100; ++iter) {
      double p0 = 1.0, p1 = z;
      for (int k = 2; k <= n; ++k) {
        const double p2 = ((2.0 * k - 1.0) * z * p1 - (k - 1.0) * p0) / k;
        p0 = p1;
        p1 = p2;
      }
      dp = n * (z * p1 - p0) / (z * z - 1.0);
      const double dz = p1 / dp;
      z -= dz;
      if (std::abs(dz) < 1e-15) break;
    }
    x[i] = z;
    w[i] = 2.0 / ((1.0 - z * z) * dp * dp);
  }
}

// Integral of f over [a, b] with panels [a, a+h, a+2h, a+4h, ...] (geometric from the left end,
// where the lobes peak) and n-point Gauss-Legendre on each.
inline double integrate(const std::function<double(double)>& f, double a, double b,
                        double first_panel, int n = 24) {
  std::vector<double> x, w;
  gauss_legendre(n, x, w);
  std::vector<double> edges{a};
  double h = first_panel;
  while (edges.back() + h < b) {
    edges.push_back(edges.back() + h);
    h *= 2.0;
  }
  edges.push_back(b);
  double total = 0.0;
  for (size_t p = 0; p + 1 < edges.size(); ++p) {
    const double lo = edges[p], hi = edges[p + 1];
    const double mid = 0.5 * (lo + hi), half = 0.5 * (hi - lo);
    for (int i = 0; i < n; ++i) total += w[i] * half * f(mid + half * x[i]);
  }
  return total;
}

}  // namespace gonio::test
