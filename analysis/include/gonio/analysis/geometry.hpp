// Rig geometry: the map between the rig's axis angles and the sample-frame directions (wi, wo),
// its inverse, the physical description of a measurement point, and the detector aperture.
// Pure functions; radians inside. docs/geometry.md has the figure and worked examples.
//
// Lab convention (rigs/single-interface.toml): the source is fixed. All in-plane angles turn about
// one vertical axis, in one sense, and are measured from the direction toward the source.
//   sample     (role sample_rotation): angle s of the sample normal n (+z of the sample frame, the
//              rough face) from the direction toward the source.
//   detector   (role detector_arm): angle d of the arm from the direction toward the source.
//   detector_elevation (out-of-plane rigs): the arm tilts the detector out of the plane of
//              incidence by e, toward +y of the sample frame (the vertical rotation axis).
//   sample_azimuth (out-of-plane rigs): the sample turns about its own normal by p (right-handed
//              about +z); directions are expressed in the sample's own (material) frame.
// Holder frame (p = 0): z = n, y = the vertical rotation axis, x = y cross z, in the plane of
// incidence. With R_z(a) the right-handed rotation about +z by a:
//   wi = R_z(-p) (-sin s, 0, cos s)
//   wo = R_z(-p) (cos e sin(d - s), sin e, cos e cos(d - s))
// In-plane (e = p = 0): wi = (-sin s, 0, cos s), wo = (sin(d - s), 0, cos(d - s)).
// |s| < 90 deg lights the rough face from the air side, |s| > 90 deg from the glass side (through
// the hemisphere); d = 180 deg is the straight-through beam (wo = -wi) for every s.
#pragma once

#include <numbers>
#include <optional>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

#include "gonio/analysis/vec3.hpp"

namespace gonio::analysis {

inline constexpr double kPi = std::numbers::pi;
inline constexpr double deg_to_rad(double deg) { return deg * (kPi / 180.0); }
inline constexpr double rad_to_deg(double rad) { return rad * (180.0 / kPi); }

struct AxisAngles {
  double sample = 0, detector = 0, detector_elevation = 0, sample_azimuth = 0;  // radians
};

enum class Kinematics { in_plane, out_of_plane };

struct Directions {
  Vec3d wi, wo;  // sample (material) frame, unit vectors; wi toward the source, wo toward the detector
};

// Forward map (equations above). In-plane kinematics ignore detector_elevation and sample_azimuth
// (the rig has no such axes); callers that set them get the in-plane directions.
Directions directions_from_axes(Kinematics k, const AxisAngles& a);

// Travel range of one axis, radians. The defaults are the principal range [-pi, pi].
struct AxisLimits {
  double min = -kPi, max = kPi;
  bool contains(double x) const { return x >= min && x <= max; }
};
struct RigLimits {
  AxisLimits sample, detector, detector_elevation, sample_azimuth;
};

struct InverseOptions {
  RigLimits limits;                // only solutions inside every axis's limits are returned
  std::optional<AxisAngles> near;  // order solutions by travel from here (default: from all zeros)
  double tolerance = 1e-9;         // slack on unit length and on "zero" out-of-plane components
};

// Every axis solution for a direction pair inside the limits (each angle's 2 pi wraps included),
// nearest first (sum of |angle - near| over the axes; ties broken by sample, then detector). An
// error says why the pair is unreachable: not unit vectors; in-plane rig with wi, wo and n not
// coplanar, or coplanar in a plane other than the sample's x-z plane (no azimuth axis); reachable
// only outside the limits (the message names the axis and the angle it would need).
// Degenerate poses: wi along +-z leaves p free (p = the value nearest `near`, else 0, inside its
// limits); a detector along +-y (cos e = 0) leaves d free (d = s + 0 chosen, then wrapped).
std::variant<std::vector<AxisAngles>, std::string> all_axes_from_directions(
    Kinematics k, const Directions& d, const InverseOptions& options = {});
// The first (nearest) of all_axes_from_directions.
std::variant<AxisAngles, std::string> axes_from_directions(Kinematics k, const Directions& d,
                                                           const InverseOptions& options = {});

// ---- A measurement point in physical terms ----
enum class Medium { air, glass };              // the side the light comes from (rig: lit_from)
enum class Lobe { reflection, transmission };  // the side wo lies on, relative to wi

// theta_i: signed angle of wi from the lit side's normal (+n for air, -n for glass), in
//          [-pi/2, pi/2]; positive theta_i puts the source on the -x side: wi.x = -sin theta_i.
// theta_o: signed angle of wo from the normal of the side wo lies on, in [-pi/2, pi/2];
//          positive = forward (+x: the specular and the refracted directions of a positive theta_i).
// phi_o:   azimuth of wo about the normal, from the forward half (+x) of the plane of incidence.
// sample_azimuth: p, the rotation of the sample about its normal (anisotropic samples).
// In the holder frame: wi = (-sin ti, 0, si cos ti), wo = (sin to cos phi, sin to sin phi, so cos to),
// si = +1 lit from air, -1 from glass; so = si for reflection, -si for transmission; then both
// rotated by R_z(-p) into the material frame. Examples: air, 0, transmission, 0 -> sample 0,
// detector 180; air, 30 deg, reflection, 30 deg -> sample 30, detector 60; glass, 0, transmission,
// 0 -> sample 180 (or -180), detector 180 (or -180); glass, theta_i -> sample = 180 deg - theta_i.
struct MeasurementPoint {
  double theta_i = 0;
  Medium lit_from = Medium::air;
  double theta_o = 0;
  Lobe lobe = Lobe::transmission;
  double phi_o = 0;
  double sample_azimuth = 0;
};

// Why a point is malformed (an angle out of its range, non-finite), or nullopt.
std::optional<std::string> validate(const MeasurementPoint& point);
// Forward map; the point must be valid (asserted).
Directions directions_from_point(const MeasurementPoint& point);
// The physical description of a direction pair (theta_o >= 0 with phi_o in (-pi, pi] when the
// pair is out of plane; signed theta_o with phi_o = 0 when it is in the plane of incidence).
// sample_azimuth is recovered from wi's azimuth (0 when wi is along +-z).
MeasurementPoint point_from_directions(const Directions& d);

struct PointGeometry {
  Directions directions;
  AxisAngles axes;
};
// Directions and the nearest axis solution for a point; errors as validate and axes_from_directions
// (an in-plane rig refuses a non-zero phi_o or sample_azimuth).
std::variant<PointGeometry, std::string> resolve_point(Kinematics k, const MeasurementPoint& point,
                                                       const InverseOptions& options = {});

// Which side is lit and which lobe a pair is: lit from air when wi.z > 0; reflection when
// wi.z wo.z > 0 (physics.md). A pair with wo.z == 0 counts as reflection (grazing; refused upstream).
Medium lit_side(const Directions& d);
Lobe lobe_of(const Directions& d);

// Rotates a pair about the normal so wi lies in the x-z plane with wi.x <= 0 (an isotropic
// sample's BSDF does not change): what an in-plane rig can measure for an out-of-plane request.
Directions align_to_plane_of_incidence(const Directions& d);

// ---- Aperture and angles ----
// Half-angle of the cone from the illuminated spot to a circular aperture: atan(r / L).
double half_angle(double aperture_radius, double distance);
// Exact solid angle of that cone cap, 2 pi (1 - cos beta), in sr; computed as
// 2 pi r^2 / (h (h + L)), h = sqrt(r^2 + L^2), free of cancellation for small r / L.
// (ASTM's area / L^2 = pi r^2 / L^2 is larger by about 3/4 (r / L)^2, relative.)
double detector_solid_angle(double aperture_radius, double distance);
// cos theta_s = |wo.n|, the scatter cosine of the reduction.
double scatter_cos(const Directions& d);
// Angle between the detector direction and the direction toward the source, in the lab: the
// detector shadows the beam when this is small (the rig file's detector_near_source zone).
// acos(cos e cos d), computed by atan2 for accuracy near 0.
double source_detector_separation(Kinematics k, const AxisAngles& a);

// Names used by the rig file: "air" | "glass", "reflection" | "transmission".
std::optional<Medium> parse_medium(std::string_view name);
std::optional<Lobe> parse_lobe(std::string_view name);
std::string_view to_string(Medium m);
std::string_view to_string(Lobe l);
std::optional<Kinematics> parse_kinematics(std::string_view name);  // "in-plane" | "out-of-plane"

}  // namespace gonio::analysis
