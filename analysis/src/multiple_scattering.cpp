#include "gonio/analysis/multiple_scattering.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <utility>

namespace gonio::analysis {

namespace {

constexpr double kPi = std::numbers::pi;

// [0, 1) and (0, 1) from the top 53 bits: the same numbers on every standard library.
double uniform(std::mt19937_64& rng) { return static_cast<double>(rng() >> 11) * 0x1p-53; }
double uniform_open(std::mt19937_64& rng) {
  return (static_cast<double>(rng() >> 11) + 0.5) * 0x1p-53;
}

// Rejection trials for a normal visible from below the horizon. The acceptance rate is
// Lambda / (1 + Lambda) of the mirrored view, small only for a nearly vertical upward ray, which
// almost never meets the surface (its hit probability is ~Lambda too); past this many trials the
// walk is counted as lost.
constexpr int kMaxRejections = 100000;

// The walk's state in the frame of the medium the ray is in (that medium above the surface).
struct State {
  Vec3d w;         // direction of travel
  double c = 1.0;  // C1 of the height: 1 at the top of the microsurface
  bool top = true;  // in the medium the light came from
};

struct Media {
  double here, there;  // index of the ray's medium, and across the interface
};

// Projected area of the microsurface seen from v (unit, either side of the horizon):
// int <v, m>+ D(m) dm = (1 + Lambda(v)) v.z above the horizon, Lambda(-v) |v.z| below it. The
// normalisation of the visible-normal density from v.
template <class Dist>
double projected_area(const Dist& dist, const Vec3d& v) {
  const double lambda = dist.Lambda(v);  // the same for v and -v
  return v.z > 0.0 ? (1.0 + lambda) * v.z : lambda * -v.z;
}

// A normal (m.z > 0) with density <v, m>+ D(m) / projected_area(v), or nullopt (lost walk).
// Below the horizon, mirrored above it: <up, m> = <v, m> + 2 |v.z| m.z >= <v, m> for every upward
// m, so the normals visible from `up`, accepted with probability <v, m> / <up, m>, are those
// visible from v. A normal that rounding puts on the rim (v.m <= 0) is drawn again.
template <VisibleNormalSampler Dist>
std::optional<Vec3d> sample_visible_from(const Dist& dist, const Vec3d& v, std::mt19937_64& rng) {
  const bool below = v.z < 0.0;
  const Vec3d up{v.x, v.y, below ? -v.z : v.z};
  for (int k = 0; k < kMaxRejections; ++k) {
    const double u1 = uniform(rng), u2 = uniform(rng);
    const Vec3d m = dist.sample_visible(up, u1, u2);
    const double a = dot(v, m);
    if (!(a > 0.0)) continue;
    if (!below || uniform(rng) * dot(up, m) < a) return m;
  }
  return std::nullopt;
}

// Step (1): the next intersection from c along w, or nullopt when the ray escapes upward.
template <class Dist>
std::optional<double> next_height(const Dist& dist, const Vec3d& w, double c, std::mt19937_64& rng) {
  if (w.z > 0.0) {
    if (!(c < 1.0)) return std::nullopt;  // above the whole microsurface
    const double lambda = dist.Lambda(w);
    // Escape when 1 - U <= c^Lambda, compared in logs (c^Lambda underflows at grazing w).
    const double log_v = std::log(1.0 - uniform(rng));  // 1 - U in (0, 1]
    const double log_c = std::log(c);
    if (log_v <= lambda * log_c) return std::nullopt;
    // c' = c (1 - U)^(-1/Lambda) < 1 here, by the escape test.
    return std::exp(log_c - log_v / lambda);
  }
  if (w.z < 0.0) {
    const double lambda = dist.Lambda(w);  // Lambda(-w): Lambda depends on |w.z| only
    return c * std::pow(uniform_open(rng), 1.0 / (1.0 + lambda));
  }
  // In the plane (measure zero): meets the surface where it is, unless above all of it.
  if (!(c < 1.0)) return std::nullopt;
  return c;
}

// The density (1/sr) of the phase function at one bounce: the ray travelling along w in the
// current frame meets a facet visible from v = -w and leaves along o. Reflection: D_v(h) F /
// (4 v.h), h the half-vector; refraction: D_v(h) (1 - F) |o.h| eta_o^2 / (eta_v v.h +
// eta_o o.h)^2 (eqs. 14, 17 with the visible-normal density in place of D |m.n|).
template <class Dist>
double phase_density(const Dist& dist, const Vec3d& v, const Vec3d& o, const Media& media) {
  const double area = projected_area(dist, v);
  if (!(area > 0.0) || !std::isfinite(area)) return 0.0;
  if (o.z > 0.0) {
    const Vec3d sum = v + o;
    if (!(length_squared(sum) > 1e-300)) return 0.0;
    const Vec3d h = normalize(sum);
    const double vh = dot(v, h);
    if (!(h.z > 0.0) || !(vh > 0.0)) return 0.0;
    const double F = fresnel_dielectric(vh, media.here, media.there);
    return vh * dist.D(h) / area * F / (4.0 * vh);
  }
  const Vec3d sum = v * media.here + o * media.there;
  const double len2 = length_squared(sum);
  // Matched indices: the straight-through ray is a delta that no density holds.
  if (!(len2 > 1e-300)) return 0.0;
  Vec3d h = -normalize(sum);
  if (h.z < 0.0) h = -h;
  const double vh = dot(v, h), oh = dot(o, h);
  if (!(vh > 0.0) || !(oh < 0.0) || !(h.z > 0.0)) return 0.0;
  const double F = fresnel_dielectric(vh, media.here, media.there);
  if (!(F < 1.0)) return 0.0;
  return vh * dist.D(h) / area * (1.0 - F) * (-oh) * media.there * media.there / len2;
}

// Step (2) and (3): scatters at a facet visible from -w; false if the walk is lost.
template <VisibleNormalSampler Dist>
bool scatter(const Dist& dist, State& s, Media& media, std::mt19937_64& rng) {
  const Vec3d v = -s.w;
  const auto m = sample_visible_from(dist, v, rng);
  if (!m) return false;
  const double c = dot(v, *m);  // > 0 (sample_visible_from)
  const double F = fresnel_dielectric(c, media.here, media.there);
  if (uniform(rng) < F) {
    s.w = *m * (2.0 * c) - v;  // reflect (40)
    return true;
  }
  // Refract about m (40), written for c = v.m > 0 whichever side of the macro-surface v is on.
  const double eta = media.here / media.there;
  const double k = 1.0 + eta * eta * (c * c - 1.0);  // >= 0: F < 1 rules out total reflection
  const Vec3d wt = normalize(*m * (eta * c - std::sqrt(std::max(0.0, k))) - v * eta);
  // Across the interface: the mirrored frame (w -> -w, h -> -h).
  s.w = -wt;
  s.c = 1.0 - s.c;
  s.top = !s.top;
  std::swap(media.here, media.there);
  return true;
}

// Uniform direction in a cone (pdf 1 / Omega).
Vec3d direction_in_cone(const Frame& frame, double cos_a, std::mt19937_64& rng) {
  const double u1 = uniform(rng), u2 = uniform(rng);
  const double cos_t = 1.0 - u1 * (1.0 - cos_a);
  const double sin_t = std::sqrt(std::max(0.0, (1.0 - cos_t) * (1.0 + cos_t)));
  const double phi = 2.0 * kPi * u2;
  return frame.to_world({sin_t * std::cos(phi), sin_t * std::sin(phi), cos_t});
}

// A cosine-weighted direction on the upper (up = true) or lower hemisphere; pdf |d.z| / pi.
Vec3d cosine_direction(bool up, std::mt19937_64& rng) {
  const double u1 = uniform(rng), u2 = uniform(rng);
  const double r = std::sqrt(u1), phi = 2.0 * kPi * u2;
  const double z = std::sqrt(std::max(0.0, 1.0 - u1));
  return {r * std::cos(phi), r * std::sin(phi), up ? z : -z};
}

// Sums of a per-walk quantity x and x^2, for a mean and its standard error.
struct Moments {
  double sum = 0.0, sum2 = 0.0;
  void add(double x) {
    sum += x;
    sum2 += x * x;
  }
  McEstimate estimate(double n) const {
    const double mean = sum / n;
    const double var = n > 1.0 ? std::max(0.0, (sum2 - n * mean * mean) / (n - 1.0)) : 0.0;
    return {mean, std::sqrt(var / n)};
  }
};

struct ConeWork {
  DetectorCone cone;
  Frame frame{Vec3d{0, 0, 1}};
  double cos_a = 1.0, omega = 0.0;
  Moments exits, exits_single, exits_multiple;
  Moments nee, nee_single, nee_multiple;
  std::int64_t hits = 0;
  // Directions drawn for the current walk, and its next-event sums.
  Vec3d drawn{0, 0, 1};
  double walk_single = 0.0, walk_multiple = 0.0;
};

// Exits binned by polar angle: each bin lists the cones whose band [theta_axis - a,
// theta_axis + a] overlaps it, so an exit is tested against a few cones, not all.
class ConeBins {
 public:
  static constexpr int kBins = 360;
  explicit ConeBins(const std::vector<ConeWork>& cones) : bins_(kBins) {
    for (std::size_t k = 0; k < cones.size(); ++k) {
      const DetectorCone& c = cones[k].cone;
      if (!(c.half_angle > 0.0)) continue;
      const double theta = std::acos(std::clamp(c.axis.z, -1.0, 1.0));
      const int lo = bin(theta - c.half_angle), hi = bin(theta + c.half_angle);
      for (int b = lo; b <= hi; ++b) bins_[static_cast<std::size_t>(b)].push_back(k);
    }
  }
  const std::vector<std::size_t>& candidates(const Vec3d& w) const {
    return bins_[static_cast<std::size_t>(bin(std::acos(std::clamp(w.z, -1.0, 1.0))))];
  }

 private:
  static int bin(double theta) {
    const int b = static_cast<int>(std::floor(theta / kPi * kBins));
    return std::clamp(b, 0, kBins - 1);
  }
  std::vector<std::vector<std::size_t>> bins_;
};

template <VisibleNormalSampler Dist>
WalkResult run_walks(const Dist& dist, const Vec3d& wi_world, double eta_i, double eta_t,
                     const std::vector<DetectorCone>& cones, const WalkOptions& options,
                     std::mt19937_64& rng) {
  // Light from below: the walk runs mirrored through the plane z = 0 (the isotropic
  // microsurface and the uniform heights are symmetric), and so are the directions it reports.
  const bool mirrored = wi_world.z < 0.0;
  const auto to_walk = [&](const Vec3d& d) { return mirrored ? Vec3d{d.x, d.y, -d.z} : d; };
  const Vec3d wi = to_walk(wi_world);

  std::vector<ConeWork> work(cones.size());
  for (std::size_t k = 0; k < cones.size(); ++k) {
    ConeWork& cw = work[k];
    cw.cone = cones[k];
    cw.frame = Frame(cones[k].axis);
    cw.cos_a = std::cos(cones[k].half_angle);
    // 2 pi (1 - cos a) without the cancellation.
    const double s = std::sin(0.5 * cones[k].half_angle);
    cw.omega = 4.0 * kPi * s * s;
  }
  const ConeBins bins(work);

  WalkResult result;
  result.walks = options.walks;
  result.bounces.assign(2, 0);
  Moments R, T, R1, T1, R_nee, T_nee;
  double bounce_sum = 0.0;
  std::int64_t left = 0;

  for (std::int64_t n = 0; n < options.walks; ++n) {
    if (options.next_event)
      for (ConeWork& cw : work) {
        cw.drawn = cw.cone.half_angle > 0.0 ? direction_in_cone(cw.frame, cw.cos_a, rng)
                                            : cw.cone.axis;
        cw.walk_single = cw.walk_multiple = 0.0;
      }
    // Albedo directions (walk frame): the light's side, and across.
    Vec3d albedo_dir[2] = {Vec3d{0, 0, 1}, Vec3d{0, 0, -1}};
    double albedo_sum[2] = {0.0, 0.0};
    if (options.next_event) {
      albedo_dir[0] = cosine_direction(true, rng);
      albedo_dir[1] = cosine_direction(false, rng);
    }
    State s{-wi, 1.0, true};
    Media media{eta_i, eta_t};
    int bounces = 0;
    bool lost = false, escaped = false;
    while (!escaped) {
      const auto c = next_height(dist, s.w, s.c, rng);
      if (!c) {
        escaped = true;
        break;
      }
      s.c = *c;
      if (++bounces > options.max_bounces) {
        lost = true;
        break;
      }
      if (options.next_event) {
        // Next event toward each cone's direction d: the phase density into d, times the
        // masking of d from this height (in this frame if d lies on the ray's side, else in the
        // mirrored frame across the interface), over |d.n| (an estimate of f_s, not f_s |cos|).
        for (ConeWork& cw : work) {
          Vec3d d = to_walk(cw.drawn);
          if (!s.top) d = -d;
          const double p = phase_density(dist, -s.w, d, media);
          if (!(p > 0.0)) continue;
          const double escape = d.z > 0.0 ? std::pow(s.c, dist.Lambda(d))
                                          : std::pow(1.0 - s.c, dist.Lambda(d));
          const double x = p * escape / std::abs(cw.drawn.z);
          if (!std::isfinite(x)) continue;
          (bounces == 1 ? cw.walk_single : cw.walk_multiple) += x;
        }
        for (int side = 0; side < 2; ++side) {
          Vec3d d = albedo_dir[side];
          if (!s.top) d = -d;
          const double p = phase_density(dist, -s.w, d, media);
          if (!(p > 0.0)) continue;
          const double escape = d.z > 0.0 ? std::pow(s.c, dist.Lambda(d))
                                          : std::pow(1.0 - s.c, dist.Lambda(d));
          const double x = p * escape * kPi / std::abs(d.z);
          if (std::isfinite(x)) albedo_sum[side] += x;
        }
      }
      if (!scatter(dist, s, media, rng)) {
        lost = true;
        break;
      }
    }
    if (options.next_event) {
      R_nee.add(albedo_sum[0]);
      T_nee.add(albedo_sum[1]);
    }
    if (options.next_event)
      for (ConeWork& cw : work) {
        cw.nee.add(cw.walk_single + cw.walk_multiple);
        cw.nee_single.add(cw.walk_single);
        cw.nee_multiple.add(cw.walk_multiple);
      }
    if (lost) {
      ++result.lost;
      R.add(0.0);
      T.add(0.0);
      R1.add(0.0);
      T1.add(0.0);
      continue;
    }
    ++left;
    bounce_sum += bounces;
    if (static_cast<std::size_t>(bounces) >= result.bounces.size())
      result.bounces.resize(static_cast<std::size_t>(bounces) + 1, 0);
    ++result.bounces[static_cast<std::size_t>(bounces)];
    const bool reflected = s.top;
    R.add(reflected ? 1.0 : 0.0);
    T.add(reflected ? 0.0 : 1.0);
    R1.add(reflected && bounces == 1 ? 1.0 : 0.0);
    T1.add(!reflected && bounces == 1 ? 1.0 : 0.0);
    // The exit in the sample frame: the walk's frame of the medium it left into, undone.
    Vec3d exit = reflected ? s.w : -s.w;
    exit = to_walk(exit);
    for (std::size_t k : bins.candidates(exit)) {
      ConeWork& cw = work[k];
      if (dot(exit, cw.cone.axis) < cw.cos_a) continue;
      const double x = 1.0 / (cw.omega * std::abs(exit.z));
      if (!std::isfinite(x)) continue;
      ++cw.hits;
      // Only walks that land add a non-zero term; the others add 0 to both sums.
      cw.exits.add(x);
      (bounces == 1 ? cw.exits_single : cw.exits_multiple).add(x);
    }
  }

  const auto n = static_cast<double>(options.walks);
  result.R = R.estimate(n);
  result.T = T.estimate(n);
  result.R_single = R1.estimate(n);
  result.T_single = T1.estimate(n);
  result.R_next_event = R_nee.estimate(n);
  result.T_next_event = T_nee.estimate(n);
  result.mean_bounces = left > 0 ? bounce_sum / static_cast<double>(left) : 0.0;
  for (ConeWork& cw : work) {
    ConeEstimate e;
    e.cone = cw.cone;
    e.hits = cw.hits;
    e.exits = cw.exits.estimate(n);
    e.exits_single = cw.exits_single.estimate(n);
    e.exits_multiple = cw.exits_multiple.estimate(n);
    e.next_event = cw.nee.estimate(n);
    e.next_event_single = cw.nee_single.estimate(n);
    e.next_event_multiple = cw.nee_multiple.estimate(n);
    result.cones.push_back(e);
  }
  return result;
}

bool unit(const Vec3d& v) {
  const double len = length(v);
  return std::isfinite(len) && std::abs(len - 1.0) <= 1e-6;
}

}  // namespace

std::optional<std::string> WalkOptions::validate() const {
  if (walks < 1) return "walks must be >= 1";
  if (max_bounces < 1) return "max_bounces must be >= 1";
  return std::nullopt;
}

WalkResult random_walk(const Microfacet<double>& model, const Vec3d& wi, double eta_i,
                       double eta_t, const std::vector<DetectorCone>& cones,
                       const WalkOptions& options, std::mt19937_64& rng) {
  if (auto why = validate(model)) throw std::invalid_argument("random walk: " + *why);
  if (model.g1_form != G1Form::exact)
    throw std::invalid_argument(
        "random walk: the walk uses the exact Smith Lambda; the rational G1 form has no height "
        "distribution behind it (use the exact form)");
  if (auto why = validate_indices(eta_i, eta_t)) throw std::invalid_argument("random walk: " + *why);
  if (auto why = options.validate()) throw std::invalid_argument("random walk: " + *why);
  if (!unit(wi)) throw std::invalid_argument("random walk: wi must be a unit vector");
  if (!(wi.z != 0.0))
    throw std::invalid_argument("random walk: wi lies in the surface plane (theta_i = 90 deg)");
  for (std::size_t k = 0; k < cones.size(); ++k) {
    const DetectorCone& c = cones[k];
    if (!unit(c.axis))
      throw std::invalid_argument("random walk: cone " + std::to_string(k) +
                                  ": the axis must be a unit vector");
    if (!(c.half_angle >= 0.0 && c.half_angle < 0.5 * kPi))
      throw std::invalid_argument("random walk: cone " + std::to_string(k) +
                                  ": half_angle must be in [0, pi/2) radians");
  }
  return visit(model, [&](const auto& dist) {
    using Dist = std::decay_t<decltype(dist)>;
    WalkResult r;
    if constexpr (VisibleNormalSampler<Dist>) {
      r = run_walks(dist, wi, eta_i, eta_t, cones, options, rng);
      r.walked = Dist::kind;
      r.alpha_walked = dist.alpha;
    } else {
      // No visible-normal sampler (Phong): the equivalent Beckmann surface.
      const Beckmann<double> beckmann(dist.width());
      r = run_walks(beckmann, wi, eta_i, eta_t, cones, options, rng);
      r.walked = Distribution::beckmann;
      r.alpha_walked = beckmann.alpha;
    }
    return r;
  });
}

double bsdf_height_correlated(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wo,
                              double eta_i, double eta_t) {
  return visit(model,
               [&](const auto& dist) { return bsdf_height_correlated(dist, wi, wo, eta_i, eta_t); });
}

}  // namespace gonio::analysis
