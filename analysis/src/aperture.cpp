#include "gonio/analysis/aperture.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <utility>

namespace gonio::analysis {

std::optional<std::string> validate(const ApertureOptions& options) {
  const auto half_angle_ok = [](double a) {
    return std::isfinite(a) && a >= 0.0 && a < 0.5 * std::numbers::pi;
  };
  if (!half_angle_ok(options.detector_half_angle))
    return "detector_half_angle must be in [0, pi/2) radians";
  if (!half_angle_ok(options.source_half_angle))
    return "source_half_angle must be in [0, pi/2) radians";
  if (!std::isfinite(options.tolerance) || options.tolerance < 1e-13 || options.tolerance >= 1.0)
    return "tolerance must be a relative accuracy in [1e-13, 1)";
  if (options.max_evaluations < 1) return "max_evaluations must be >= 1";
  return std::nullopt;
}

namespace {

constexpr double kPi = std::numbers::pi;

// One BSDF evaluation of the final rule: the estimate is sum weight * f(wi, wo).
struct Node {
  Vec3d wi, wo;
  double weight;
};

struct Estimate {
  double value = 0;
  double error = 0;         // own quadrature error plus the propagated error of inner integrals
  std::vector<Node> nodes;  // filled only when building a rule
};

void scale(Estimate& e, double s) {
  e.value *= s;
  e.error *= std::abs(s);
  for (Node& n : e.nodes) n.weight *= s;
}

// A Gauss-Kronrod pair on [-1, 1]: positive Kronrod abscissae, descending, the last one 0;
// Kronrod weights; weights of the embedded Gauss rule, whose abscissae are the odd-indexed ones.
struct KronrodRule {
  std::array<double, 8> x;
  std::array<double, 8> wk;
  std::array<double, 4> wg;
  std::size_t size;  // abscissae in use
};

// G7/K15 (exact to degree 23; QUADPACK's qk15). A G3/K7 pair for loose tolerances was tried
// and measured worse: it needs more panels wherever the integrand is not a low polynomial.
constexpr KronrodRule kK15 = {
    {0.991455371120812639206854697526329, 0.949107912342758524526189684047851,
     0.864864423359769072789712788640926, 0.741531185599394439863864773280788,
     0.586087235467691130294144845693013, 0.405845151377397166906606412076961,
     0.207784955007898467600689403773245, 0.0},
    {0.022935322010529224963732008058970, 0.063092092629978553290700663189204,
     0.104790010322250183839876322541518, 0.140653259715525918745189590510238,
     0.169004726639267902826583426598550, 0.190350578064785409913256402421014,
     0.204432940075298892414161999234649, 0.209482141084727828012999174891714},
    {0.129484966168869693270611432679082, 0.279705391489276667901467771423780,
     0.381830050505118944950369775488975, 0.417959183673469387755102040816327},
    8};

// The evaluations allowed and used, and the rule every panel uses.
struct Budget {
  long limit;
  long used;
  const KronrodRule& rule;
  bool exhausted() const { return used >= limit; }
};

// The Kronrod sum on [a, b]. own_error is the panel's quadrature error, |K - G| scaled as
// QUADPACK does (resasc min(1, (200 |K - G| / resasc)^1.5), resasc = int |f - mean|): |K - G|
// alone is the error of the Gauss rule, far above that of the Kronrod rule actually used. The
// returned error adds the inner integrals' propagated errors.
template <class G>
Estimate gauss_kronrod(G& g, const KronrodRule& rule, double a, double b, bool record,
                       double& own_error) {
  const double half = 0.5 * (b - a), center = 0.5 * (a + b);
  const std::size_t last = rule.size - 1;  // the centre abscissa
  std::array<double, 15> values{};
  std::array<double, 15> weights{};
  double kronrod = 0, gauss = 0, propagated = 0;
  std::size_t count = 0;
  Estimate out;
  const auto take = [&](double x, double wk, double wg) {
    Estimate e = g(x);
    kronrod += wk * e.value;
    gauss += wg * e.value;
    propagated += wk * e.error;
    values[count] = e.value;
    weights[count++] = wk;
    if (record)
      for (Node& n : e.nodes) {
        n.weight *= wk * half;
        out.nodes.push_back(n);
      }
  };
  for (std::size_t j = 0; j < last; ++j) {
    const double wg = (j % 2 == 1) ? rule.wg[j / 2] : 0.0;
    take(center - half * rule.x[j], rule.wk[j], wg);
    take(center + half * rule.x[j], rule.wk[j], wg);
  }
  take(center, rule.wk[last], rule.wg[last / 2]);
  const double mean = 0.5 * kronrod;
  double resasc = 0, resabs = 0;
  for (std::size_t k = 0; k < count; ++k) {
    resasc += weights[k] * std::abs(values[k] - mean);
    resabs += weights[k] * std::abs(values[k]);
  }
  const double scale_half = std::abs(half);
  double err = std::abs((kronrod - gauss) * half);
  resasc *= scale_half;
  resabs *= scale_half;
  if (resasc > 0.0 && err > 0.0) err = resasc * std::min(1.0, std::pow(200.0 * err / resasc, 1.5));
  // Below 50 ulps of the integral's magnitude the estimate is rounding, not truncation.
  err = std::max(err, 50.0 * std::numeric_limits<double>::epsilon() * resabs);
  out.value = kronrod * half;
  own_error = err;
  out.error = own_error + propagated * scale_half;
  return out;
}

// Globally adaptive Gauss-Kronrod over the panels between consecutive breaks: split the panel with the
// largest own error until the total error is below rel_tol * |value| or the budget is spent.
template <class G>
Estimate adaptive(G&& g, const std::vector<double>& breaks, double rel_tol, Budget& budget,
                  bool record) {
  const KronrodRule& rule = budget.rule;
  struct Panel {
    double a, b, own;
    Estimate est;
    bool splittable = true;
  };
  std::vector<Panel> panels;
  for (std::size_t i = 0; i + 1 < breaks.size(); ++i) {
    if (!(breaks[i + 1] > breaks[i])) continue;
    Panel p{breaks[i], breaks[i + 1], 0.0, {}, true};
    p.est = gauss_kronrod(g, rule, p.a, p.b, record, p.own);
    panels.push_back(std::move(p));
  }
  for (;;) {
    double value = 0, error = 0, own = 0;
    for (const Panel& p : panels) {
      value += p.est.value;
      error += p.est.error;
      own += p.own;
    }
    const double target = rel_tol * std::abs(value);
    if (error <= target || budget.exhausted()) break;
    // What remains is the inner integrals' error: splitting panels here cannot remove it.
    if (own <= 0.1 * target) break;
    std::size_t worst = panels.size();
    for (std::size_t i = 0; i < panels.size(); ++i)
      if (panels[i].splittable && (worst == panels.size() || panels[i].own > panels[worst].own))
        worst = i;
    if (worst == panels.size()) break;
    Panel& p = panels[worst];
    const double mid = 0.5 * (p.a + p.b);
    // A panel a few ulps wide holds a discontinuity that no split resolves further.
    if (!(p.b - p.a > 1e-13 * (std::abs(p.a) + std::abs(p.b)))) {
      p.splittable = false;
      continue;
    }
    Panel left{p.a, mid, 0.0, {}, true}, right{mid, p.b, 0.0, {}, true};
    left.est = gauss_kronrod(g, rule, left.a, left.b, record, left.own);
    right.est = gauss_kronrod(g, rule, right.a, right.b, record, right.own);
    panels[worst] = std::move(left);
    panels.push_back(std::move(right));
  }
  Estimate out;
  for (Panel& p : panels) {
    out.value += p.est.value;
    out.error += p.est.error;
    if (record)
      out.nodes.insert(out.nodes.end(), std::make_move_iterator(p.est.nodes.begin()),
                       std::make_move_iterator(p.est.nodes.end()));
  }
  return out;
}

double angle_between(const Vec3d& a, const Vec3d& b) {
  return std::atan2(length(cross(a, b)), dot(a, b));
}

// Solid angle of a cone, 2 pi (1 - cos a) written without the cancellation of 1 - cos a.
double cone_solid_angle(double a) {
  const double s = std::sin(0.5 * a);
  return 4.0 * kPi * s * s;
}

// Where the lobe of a direction v (in the eta_v medium) peaks and how wide it is: the specular
// reflection and the refraction of v about the macro normal, and the angle by which the scattered
// direction moves when the microfacet normal tilts by alpha (the lobe's width in D).
struct Peak {
  Vec3d direction;
  double width;
};

std::vector<Peak> lobe_peaks(const Microfacet<double>& model, const Vec3d& v, double eta_v,
                             double eta_other) {
  // Phong's exponent as its equivalent Beckmann width.
  const double alpha = visit(model, [](const auto& dist) { return dist.width(); });
  // Past 0.5 rad the lobe is wide anyway; the estimate only grades the first panels.
  const double tilt = std::min(alpha, 0.5);
  const Vec3d n{0.0, 0.0, 1.0};
  const std::array<Vec3d, 3> tilted = {Vec3d{std::sin(tilt), 0.0, std::cos(tilt)},
                                       Vec3d{-std::sin(tilt), 0.0, std::cos(tilt)},
                                       Vec3d{0.0, std::sin(tilt), std::cos(tilt)}};
  std::vector<Peak> peaks;
  const auto add = [&](const Vec3d& peak, auto scatter) {
    double width = std::numeric_limits<double>::infinity();
    for (const Vec3d& m : tilted)
      if (const std::optional<Vec3d> out = scatter(m)) width = std::min(width, angle_between(*out, peak));
    if (!std::isfinite(width)) width = tilt;
    // Index-matched refraction barely moves the ray; keep a positive width for the grading.
    peaks.push_back({peak, std::max(width, 1e-9)});
  };
  add(reflect(v, n), [&](const Vec3d& m) { return std::optional<Vec3d>(reflect(v, m)); });
  const double eta = eta_v / eta_other;
  if (const std::optional<Vec3d> t = refract(v, n, eta))
    add(*t, [&](const Vec3d& m) { return refract(v, m, eta); });
  return peaks;
}

struct Focus {
  Vec3d peak;
  double width;
};

// The pole for a cone around c: the nearest peak, if its lobe is much narrower than the cone and
// it lies inside the cone or close enough that its lobe (or its heavy GGX tail) varies faster
// across the cone than the cone is wide. A lobe about as wide as the cone is smooth on the
// cone's scale, and polar coordinates about the axis suit it better (measured, bench (c)).
std::optional<Focus> choose_focus(const std::vector<Peak>& peaks, const Vec3d& c, double a) {
  std::optional<Focus> best;
  double best_d = std::numeric_limits<double>::infinity();
  for (const Peak& p : peaks) {
    const double d = angle_between(p.direction, c);
    if (d < best_d) {
      best_d = d;
      best = Focus{p.direction, p.width};
    }
  }
  if (!best) return std::nullopt;
  if (best->width > a / 3.0) return std::nullopt;
  // The last condition keeps rays from the pole short of its antipode (r in [0, pi)).
  if (best_d < std::max(3.0 * a, a + 6.0 * best->width) && best_d + a < 0.9 * kPi) return best;
  return std::nullopt;
}

// Integral of f over the cone around unit c with half-angle a, in polar coordinates (r, psi)
// about the pole p (the focus, else c): dw = sin r dr dpsi. With e1 the tangent at p toward c,
// a ray q(r) = cos r p + sin r (cos psi e1 + sin psi e2) meets the cone's boundary where
// cos r cos d + sin r sin d cos psi = cos a (d = angle(p, c)), i.e. at r = beta -+ h with
// beta = atan2(sin d cos psi, cos d), h = atan2(sqrt(sin^2 a - sin^2 d sin^2 psi), cos a).
// Pole inside: r in [0, beta + h], psi all round. Pole outside: |sin psi| <= sin a / sin d, and
// sin psi = (sin a / sin d) sin t with t in [-pi/2, pi/2] makes the limits smooth at the tangent
// rays: h = atan2(sin a cos t, cos a), dpsi/dt = (sin a / sin d) cos t / cos psi.
template <class F>
Estimate integrate_cone(const Vec3d& c, double a, const std::optional<Focus>& focus, F&& f,
                        double rel_tol, Budget& budget, bool record) {
  const Vec3d p = focus ? focus->peak : c;
  const double d = focus ? angle_between(p, c) : 0.0;
  Vec3d e1;
  const Vec3d toward = c - p * dot(p, c);
  if (length(toward) > 1e-14) {
    e1 = normalize(toward);
  } else {  // pole on the axis: any tangent will do
    e1 = Frame(p).s;
  }
  const Vec3d e2 = cross(p, e1);
  const double sd = std::sin(d), cd = std::cos(d), sa = std::sin(a), ca = std::cos(a);
  const double radial_tol = rel_tol / 3.0;

  const auto radial = [&](double cos_psi, double sin_psi, double r_lo, double r_hi) {
    std::vector<double> breaks{r_lo};
    // Panels graded from the lobe width: a lobe far narrower than the cone is found at r = 0.
    if (focus)
      for (double r = focus->width; r < r_hi; r *= 2.0)
        if (r > r_lo) breaks.push_back(r);
    breaks.push_back(r_hi);
    const Vec3d tangent = e1 * cos_psi + e2 * sin_psi;
    return adaptive(
        [&](double r) {
          Estimate e = f(p * std::cos(r) + tangent * std::sin(r));
          scale(e, std::sin(r));
          return e;
        },
        breaks, radial_tol, budget, record);
  };

  if (!focus || d <= a) {
    return adaptive(
        [&](double psi) {
          const double cp = std::cos(psi), sp = std::sin(psi);
          const double beta = std::atan2(sd * cp, cd);
          const double h = std::atan2(std::sqrt(std::max(0.0, sa * sa - sd * sd * sp * sp)), ca);
          return radial(cp, sp, 0.0, beta + h);
        },
        {-kPi, kPi}, rel_tol, budget, record);
  }
  const double s0 = sa / sd;
  return adaptive(
      [&](double t) {
        const double sp = s0 * std::sin(t);
        const double cp = std::sqrt(std::max(0.0, 1.0 - sp * sp));
        const double beta = std::atan2(sd * cp, cd);
        const double h = std::atan2(sa * std::cos(t), ca);
        // cos psi = 0 only at the end points t = -+pi/2 when sin a = sin d, never at a node.
        const double jacobian = cp > 0.0 ? s0 * std::cos(t) / cp : 1.0;
        Estimate e = radial(cp, sp, beta - h, beta + h);
        scale(e, jacobian);
        return e;
      },
      {-0.5 * kPi, 0.5 * kPi}, rel_tol, budget, record);
}

struct Problem {
  const Microfacet<double>& model;
  Vec3d wo;
  double eta_i, eta_t;
  double detector_half_angle, source_half_angle;
};

// The detector average for one source direction wi.
Estimate detector_average(const Problem& pr, const Vec3d& wi, double rel_tol, Budget& budget,
                          bool record) {
  const auto f = [&](const Vec3d& w) {
    ++budget.used;
    Estimate e;
    e.value = bsdf(pr.model, wi, w, pr.eta_i, pr.eta_t);
    if (record) e.nodes.push_back({wi, w, 1.0});
    return e;
  };
  const double a = pr.detector_half_angle;
  if (a == 0.0) return f(pr.wo);
  const std::optional<Focus> focus =
      choose_focus(lobe_peaks(pr.model, wi, pr.eta_i, pr.eta_t), pr.wo, a);
  Estimate e = integrate_cone(pr.wo, a, focus, f, rel_tol, budget, record);
  scale(e, 1.0 / cone_solid_angle(a));
  return e;
}

Estimate source_average(const Problem& pr, const Vec3d& wi, double rel_tol, Budget& budget,
                        bool record) {
  const double a = pr.source_half_angle;
  if (a == 0.0) return detector_average(pr, wi, rel_tol, budget, record);
  // With a point detector the integrand is the lobe seen from wo: it peaks at the source
  // directions that reflect or refract into wo (reciprocity), so focus there. With a detector
  // cone it is a plateau with soft edges; the cone axis is the better pole.
  std::optional<Focus> focus;
  if (pr.detector_half_angle == 0.0) {
    const bool same_side = pr.wo.z * wi.z > 0.0;
    const double eta_wo = same_side ? pr.eta_i : pr.eta_t;
    const double eta_other = same_side ? pr.eta_t : pr.eta_i;
    focus = choose_focus(lobe_peaks(pr.model, pr.wo, eta_wo, eta_other), wi, a);
  }
  Estimate e = integrate_cone(
      wi, a, focus,
      [&](const Vec3d& v) { return detector_average(pr, v, rel_tol / 3.0, budget, record); },
      rel_tol, budget, record);
  scale(e, 1.0 / cone_solid_angle(a));
  return e;
}

void check_unit(const Vec3d& v, const char* name) {
  const double len = length(v);
  if (!std::isfinite(len) || std::abs(len - 1.0) > 1e-6)
    throw std::invalid_argument(std::string(name) +
                                " must be a unit vector (normalize it before calling)");
}

Estimate run(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wo, double eta_i,
             double eta_t, const ApertureOptions& options, bool record, ApertureAverage& result) {
  if (const auto why = validate(model)) throw std::invalid_argument("aperture average: " + *why);
  if (const auto why = validate_indices(eta_i, eta_t))
    throw std::invalid_argument("aperture average: " + *why);
  if (const auto why = validate(options)) throw std::invalid_argument("aperture average: " + *why);
  check_unit(wi, "wi");
  check_unit(wo, "wo");
  Budget budget{options.max_evaluations, 0, kK15};
  const Problem pr{model, wo, eta_i, eta_t, options.detector_half_angle, options.source_half_angle};
  Estimate e = source_average(pr, wi, options.tolerance, budget, record);
  result.value = e.value;
  result.error_estimate = e.error;
  result.evaluations = static_cast<int>(std::min<long>(budget.used, std::numeric_limits<int>::max()));
  result.converged = e.error <= options.tolerance * std::abs(e.value);
  return e;
}

}  // namespace

ApertureAverage aperture_average(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wo,
                                 double eta_i, double eta_t, const ApertureOptions& options) {
  ApertureAverage result;
  run(model, wi, wo, eta_i, eta_t, options, false, result);
  return result;
}

ApertureRule make_aperture_rule(const Microfacet<double>& model_at_start, const Vec3d& wi,
                                const Vec3d& wo, double eta_i, double eta_t,
                                const ApertureOptions& options) {
  ApertureRule rule;
  Estimate e = run(model_at_start, wi, wo, eta_i, eta_t, options, true, rule.built);
  rule.wi_nodes.reserve(e.nodes.size());
  rule.wo_nodes.reserve(e.nodes.size());
  rule.weights.reserve(e.nodes.size());
  for (const Node& n : e.nodes) {
    rule.wi_nodes.push_back(n.wi);
    rule.wo_nodes.push_back(n.wo);
    rule.weights.push_back(n.weight);
  }
  return rule;
}

}  // namespace gonio::analysis
