// Rig geometry (geometry.hpp has the equations; docs/geometry.md the figure and examples).
#include "gonio/analysis/geometry.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <cstdio>
#include <string>
#include <tuple>

namespace gonio::analysis {
namespace {

constexpr double kTwoPi = 2.0 * kPi;

// Right-handed rotation about +z by a, applied to v.
Vec3d rotate_z(const Vec3d& v, double a) {
  const double c = std::cos(a), s = std::sin(a);
  return {c * v.x - s * v.y, s * v.x + c * v.y, v.z};
}

// Wraps to (-pi, pi].
double wrap_pi(double a) {
  double r = std::remainder(a, kTwoPi);
  if (r <= -kPi) r += kTwoPi;
  return r;
}

std::string deg(double rad) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", rad_to_deg(rad));
  return buf;
}

std::string vec(const Vec3d& v) {
  char buf[96];
  std::snprintf(buf, sizeof buf, "(%.9g, %.9g, %.9g)", v.x, v.y, v.z);
  return buf;
}

// Every x + 2 pi k inside [min, max], ascending.
std::vector<double> wraps_inside(double x, const AxisLimits& lim) {
  std::vector<double> out;
  if (!(lim.min <= lim.max)) return out;
  const double base = wrap_pi(x);
  // The range of k covering [min, max]; +-1 guards against rounding at the ends.
  const auto k_lo = static_cast<long>(std::floor((lim.min - base) / kTwoPi)) - 1;
  const auto k_hi = static_cast<long>(std::ceil((lim.max - base) / kTwoPi)) + 1;
  for (long k = k_lo; k <= k_hi; ++k) {
    const double v = base + kTwoPi * static_cast<double>(k);
    if (lim.contains(v)) out.push_back(v);
  }
  return out;
}

double clamp_into(double x, const AxisLimits& lim) { return std::clamp(x, lim.min, lim.max); }

struct Base {
  double s, d, e, p;
};

double travel(Kinematics k, const AxisAngles& a, const AxisAngles& from) {
  double t = std::abs(a.sample - from.sample) + std::abs(a.detector - from.detector);
  if (k == Kinematics::out_of_plane)
    t += std::abs(a.detector_elevation - from.detector_elevation) +
         std::abs(a.sample_azimuth - from.sample_azimuth);
  return t;
}

// Appended piecewise: GCC 12 at -O3 warns falsely (-Wrestrict, bug 105329) on "..." + std::string.
std::string limits_text(const AxisLimits& l) {
  std::string text = "[";
  text.append(deg(l.min)).append(", ").append(deg(l.max)).append("] deg");
  return text;
}

}  // namespace

Directions directions_from_axes(Kinematics k, const AxisAngles& a) {
  const double s = a.sample, d = a.detector;
  if (k == Kinematics::in_plane)
    return {{-std::sin(s), 0.0, std::cos(s)}, {std::sin(d - s), 0.0, std::cos(d - s)}};
  const double e = a.detector_elevation, p = a.sample_azimuth;
  const Vec3d wi_h{-std::sin(s), 0.0, std::cos(s)};
  const Vec3d wo_h{std::cos(e) * std::sin(d - s), std::sin(e), std::cos(e) * std::cos(d - s)};
  return {rotate_z(wi_h, -p), rotate_z(wo_h, -p)};
}

std::variant<std::vector<AxisAngles>, std::string> all_axes_from_directions(
    Kinematics k, const Directions& dirs, const InverseOptions& options) {
  const double tol = options.tolerance;
  for (const auto& [v, name] : {std::pair{dirs.wi, "wi"}, std::pair{dirs.wo, "wo"}}) {
    const double len = length(v);
    if (!std::isfinite(len)) return std::string(name) + " " + vec(v) + " is not finite";
    if (std::abs(len - 1.0) > tol)
      return std::string(name) + " " + vec(v) + " is not a unit vector (length " +
             std::to_string(len) + "); normalize it first";
  }
  const Vec3d wi = normalize(dirs.wi), wo = normalize(dirs.wo);
  const RigLimits& lim = options.limits;
  for (const auto& [l, name] : {std::pair{lim.sample, "sample"}, std::pair{lim.detector, "detector"},
                                std::pair{lim.detector_elevation, "detector_elevation"},
                                std::pair{lim.sample_azimuth, "sample_azimuth"}})
    if (!std::isfinite(l.min) || !std::isfinite(l.max) || l.min > l.max)
      return std::string("limits of axis ") + name + " " + limits_text(l) +
             " are not a finite range with min <= max";
  std::vector<Base> bases;

  if (k == Kinematics::in_plane) {
    if (std::abs(wi.y) > tol || std::abs(wo.y) > tol) {
      // n . (wi x wo): zero when wi, wo and n share a plane.
      const double triple = wi.x * wo.y - wi.y * wo.x;
      // A plane through the normal is named by its azimuth modulo 180 deg, in [0, 180).
      double plane_phi = std::abs(wi.y) > tol ? std::atan2(wi.y, wi.x) : std::atan2(wo.y, wo.x);
      plane_phi = std::fmod(plane_phi + 2.0 * kPi, kPi);
      if (std::abs(triple) <= tol)
        return "wi " + vec(wi) + " and wo " + vec(wo) +
               " share a plane with the normal, but the plane at azimuth " + deg(plane_phi) +
               " deg (mod 180), not the sample's x-z plane: an in-plane rig has no sample_azimuth axis; use "
               "an out-of-plane rig, or align_to_plane_of_incidence for an isotropic sample";
      // Angle of wo out of the plane (n, wi): asin of wo's component along the plane normal.
      const Vec3d plane_n = cross(Vec3d{0, 0, 1}, sin2_theta(wi) > tol * tol ? wi : wo);
      const double out = length(plane_n) > 0 ? std::asin(std::clamp(
                                                   dot(wo, normalize(plane_n)), -1.0, 1.0))
                                             : 0.0;
      return "wi " + vec(wi) + ", wo " + vec(wo) +
             " and the normal are not coplanar (wo is " + deg(out) +
             " deg out of the plane of incidence): an in-plane rig cannot reach them";
    }
    const double s = std::atan2(-wi.x, wi.z);
    bases.push_back({s, s + std::atan2(wo.x, wo.z), 0.0, 0.0});
  } else {
    const double sin_t = std::hypot(wi.x, wi.y);
    std::vector<std::pair<double, double>> sp;  // (s, p)
    if (sin_t <= tol) {
      // wi along +-z: the azimuth does not change wi; take the one nearest the reference.
      const double p = clamp_into(options.near ? options.near->sample_azimuth : 0.0, lim.sample_azimuth);
      sp.emplace_back(wi.z > 0 ? 0.0 : kPi, p);
    } else {
      const double theta = std::atan2(sin_t, wi.z), phi = std::atan2(wi.y, wi.x);
      sp.emplace_back(theta, kPi - phi);
      sp.emplace_back(-theta, -phi);
    }
    for (const auto& [s, p] : sp) {
      const Vec3d wo_h = rotate_z(wo, p);
      const double cos_e = std::hypot(wo_h.x, wo_h.z);
      const double e = std::atan2(wo_h.y, cos_e);
      // Detector along +-y: d does not change wo; d - s = 0 is as good as any.
      const double delta = cos_e <= tol ? 0.0 : std::atan2(wo_h.x, wo_h.z);
      bases.push_back({s, s + delta, e, p});
      // The arm flipped over the top (e beyond 90 deg) reaches the same direction.
      bases.push_back({s, s + delta + kPi, kPi - e, p});
    }
  }

  std::vector<AxisAngles> out;
  std::string why;
  for (const Base& b : bases) {
    const auto ss = wraps_inside(b.s, lim.sample);
    const auto dd = wraps_inside(b.d, lim.detector);
    std::vector<double> ee{0.0}, pp{0.0};
    if (k == Kinematics::out_of_plane) {
      ee = wraps_inside(b.e, lim.detector_elevation);
      pp = wraps_inside(b.p, lim.sample_azimuth);
    }
    if (why.empty()) {
      if (ss.empty())
        why = "sample = " + deg(wrap_pi(b.s)) + " deg (+-360) is outside its limits " + limits_text(lim.sample);
      else if (dd.empty())
        why = "detector = " + deg(wrap_pi(b.d)) + " deg (+-360) is outside its limits " + limits_text(lim.detector);
      else if (ee.empty())
        why = "detector_elevation = " + deg(wrap_pi(b.e)) + " deg (+-360) is outside its limits " +
              limits_text(lim.detector_elevation);
      else if (pp.empty())
        why = "sample_azimuth = " + deg(wrap_pi(b.p)) + " deg (+-360) is outside its limits " +
              limits_text(lim.sample_azimuth);
    }
    for (double s : ss)
      for (double d : dd)
        for (double e : ee)
          for (double p : pp) out.push_back({s, d, e, p});
  }
  if (out.empty())
    return "wi " + vec(wi) + ", wo " + vec(wo) + " is unreachable inside the axis limits: " +
           (why.empty() ? std::string("no solution") : why);

  const AxisAngles from = options.near.value_or(AxisAngles{});
  std::sort(out.begin(), out.end(), [&](const AxisAngles& a, const AxisAngles& b) {
    const double ta = travel(k, a, from), tb = travel(k, b, from);
    if (ta != tb) return ta < tb;
    return std::tie(a.sample, a.detector, a.detector_elevation, a.sample_azimuth) <
           std::tie(b.sample, b.detector, b.detector_elevation, b.sample_azimuth);
  });
  // Distinct bases can land on one pose (e.g. flipped arm with e = 90 deg); keep one of each.
  const auto same = [](const AxisAngles& a, const AxisAngles& b) {
    constexpr double eps = 1e-12;
    return std::abs(a.sample - b.sample) < eps && std::abs(a.detector - b.detector) < eps &&
           std::abs(a.detector_elevation - b.detector_elevation) < eps &&
           std::abs(a.sample_azimuth - b.sample_azimuth) < eps;
  };
  std::vector<AxisAngles> unique;
  for (const auto& a : out)
    if (std::none_of(unique.begin(), unique.end(), [&](const AxisAngles& u) { return same(a, u); }))
      unique.push_back(a);
  return unique;
}

std::variant<AxisAngles, std::string> axes_from_directions(Kinematics k, const Directions& d,
                                                           const InverseOptions& options) {
  auto all = all_axes_from_directions(k, d, options);
  if (auto* err = std::get_if<std::string>(&all)) return std::move(*err);
  return std::get<std::vector<AxisAngles>>(all).front();
}

std::optional<std::string> validate(const MeasurementPoint& p) {
  const double half = kPi / 2;
  if (!std::isfinite(p.theta_i) || !std::isfinite(p.theta_o) || !std::isfinite(p.phi_o) ||
      !std::isfinite(p.sample_azimuth))
    return "measurement point has a non-finite angle";
  if (std::abs(p.theta_i) > half)
    return "theta_i = " + deg(p.theta_i) + " deg is outside [-90, 90] (measured from the lit side's normal)";
  if (std::abs(p.theta_o) > half)
    return "theta_o = " + deg(p.theta_o) + " deg is outside [-90, 90] (measured from the normal of wo's side)";
  return std::nullopt;
}

Directions directions_from_point(const MeasurementPoint& p) {
  assert(!validate(p));
  const double si = p.lit_from == Medium::air ? 1.0 : -1.0;
  const double so = p.lobe == Lobe::reflection ? si : -si;
  const Vec3d wi_h{-std::sin(p.theta_i), 0.0, si * std::cos(p.theta_i)};
  const double st = std::sin(p.theta_o);
  const Vec3d wo_h{st * std::cos(p.phi_o), st * std::sin(p.phi_o), so * std::cos(p.theta_o)};
  if (p.sample_azimuth == 0.0) return {wi_h, wo_h};
  return {rotate_z(wi_h, -p.sample_azimuth), rotate_z(wo_h, -p.sample_azimuth)};
}

MeasurementPoint point_from_directions(const Directions& d) {
  // Components this small count as zero: far below any encoder's resolution.
  constexpr double tiny = 1e-12;
  MeasurementPoint p;
  p.lit_from = d.wi.z >= 0 ? Medium::air : Medium::glass;
  const double si = p.lit_from == Medium::air ? 1.0 : -1.0;
  if (std::abs(d.wi.y) <= tiny) {
    p.sample_azimuth = 0.0;
    p.theta_i = std::atan2(-d.wi.x, si * d.wi.z);
  } else {
    p.sample_azimuth = wrap_pi(kPi - std::atan2(d.wi.y, d.wi.x));
    p.theta_i = std::atan2(std::hypot(d.wi.x, d.wi.y), si * d.wi.z);
  }
  const Vec3d wo_h = rotate_z(d.wo, p.sample_azimuth);
  const double so = wo_h.z * si > 0 ? si : (wo_h.z == 0 ? si : -si);
  p.lobe = so == si ? Lobe::reflection : Lobe::transmission;
  if (std::abs(wo_h.y) <= tiny) {
    p.phi_o = 0.0;
    p.theta_o = std::atan2(wo_h.x, so * wo_h.z);
  } else {
    p.phi_o = std::atan2(wo_h.y, wo_h.x);
    p.theta_o = std::atan2(std::hypot(wo_h.x, wo_h.y), so * wo_h.z);
  }
  return p;
}

std::variant<PointGeometry, std::string> resolve_point(Kinematics k, const MeasurementPoint& point,
                                                       const InverseOptions& options) {
  if (auto err = validate(point)) return std::move(*err);
  if (k == Kinematics::in_plane && point.sample_azimuth != 0.0)
    return "sample_azimuth = " + deg(point.sample_azimuth) +
           " deg asked of an in-plane rig (it has no sample_azimuth axis)";
  PointGeometry g;
  g.directions = directions_from_point(point);
  auto axes = axes_from_directions(k, g.directions, options);
  if (auto* err = std::get_if<std::string>(&axes)) {
    if (k == Kinematics::in_plane && std::abs(std::sin(point.phi_o) * std::sin(point.theta_o)) > options.tolerance)
      return "phi_o = " + deg(point.phi_o) +
             " deg asked of an in-plane rig (it measures the plane of incidence only, phi_o = 0 or 180)";
    return std::move(*err);
  }
  g.axes = std::get<AxisAngles>(axes);
  return g;
}

Medium lit_side(const Directions& d) { return d.wi.z > 0 ? Medium::air : Medium::glass; }
Lobe lobe_of(const Directions& d) {
  return d.wi.z * d.wo.z < 0 ? Lobe::transmission : Lobe::reflection;
}

Directions align_to_plane_of_incidence(const Directions& d) {
  const double r = std::hypot(d.wi.x, d.wi.y);
  // wi along the normal: any plane through it is a plane of incidence; align wo instead.
  const Vec3d& ref = r > 0 ? d.wi : d.wo;
  if (std::hypot(ref.x, ref.y) == 0) return d;
  const double phi = std::atan2(ref.y, ref.x);
  // wi goes to azimuth pi (x <= 0); when aligning by wo, wo goes to azimuth 0 (forward).
  const double turn = r > 0 ? kPi - phi : -phi;
  Directions out{rotate_z(d.wi, turn), rotate_z(d.wo, turn)};
  // The rotation leaves a rounding residue in y; it is zero by construction.
  if (r > 0) out.wi.y = 0.0;
  else out.wo.y = 0.0;
  return out;
}

double half_angle(double aperture_radius, double distance) { return std::atan2(aperture_radius, distance); }

double detector_solid_angle(double aperture_radius, double distance) {
  const double r = aperture_radius, L = distance;
  const double h = std::hypot(r, L);
  // 1 - cos beta = 1 - L / h = r^2 / (h (h + L)): no cancellation when r << L.
  return 2.0 * kPi * r * r / (h * (h + L));
}

double scatter_cos(const Directions& d) { return std::abs(d.wo.z); }

double source_detector_separation(Kinematics k, const AxisAngles& a) {
  const double e = k == Kinematics::in_plane ? 0.0 : a.detector_elevation;
  // Detector direction in the lab: (cos e cos d, cos e sin d, sin e); the source is +x.
  const double x = std::cos(e) * std::cos(a.detector);
  const double yz = std::hypot(std::cos(e) * std::sin(a.detector), std::sin(e));
  return std::atan2(yz, x);
}

std::optional<Medium> parse_medium(std::string_view name) {
  if (name == "air") return Medium::air;
  if (name == "glass") return Medium::glass;
  return std::nullopt;
}
std::optional<Lobe> parse_lobe(std::string_view name) {
  if (name == "reflection") return Lobe::reflection;
  if (name == "transmission") return Lobe::transmission;
  return std::nullopt;
}
std::string_view to_string(Medium m) { return m == Medium::air ? "air" : "glass"; }
std::string_view to_string(Lobe l) { return l == Lobe::reflection ? "reflection" : "transmission"; }
std::optional<Kinematics> parse_kinematics(std::string_view name) {
  if (name == "in-plane") return Kinematics::in_plane;
  if (name == "out-of-plane") return Kinematics::out_of_plane;
  return std::nullopt;
}

}  // namespace gonio::analysis
