// Rig geometry: known points by hand, forward/inverse round trips, refusals, limits.
#include "gonio/analysis/geometry.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <string>

namespace ga = gonio::analysis;
using ga::AxisAngles;
using ga::deg_to_rad;
using ga::Directions;
using ga::Kinematics;
using ga::Vec3d;

namespace {

constexpr double kTight = 1e-12;

void expect_vec_near(const Vec3d& a, const Vec3d& b, double tol, const std::string& what) {
  EXPECT_NEAR(a.x, b.x, tol) << what;
  EXPECT_NEAR(a.y, b.y, tol) << what;
  EXPECT_NEAR(a.z, b.z, tol) << what;
}

void expect_dirs_near(const Directions& a, const Directions& b, double tol, const std::string& what) {
  expect_vec_near(a.wi, b.wi, tol, what + " wi");
  expect_vec_near(a.wo, b.wo, tol, what + " wo");
}

// Equal modulo 2 pi.
bool same_angle(double a, double b, double tol = 1e-9) {
  return std::abs(std::remainder(a - b, 2.0 * ga::kPi)) < tol;
}

ga::RigLimits rig_file_limits() {
  // rigs/single-interface.toml soft limits.
  ga::RigLimits l;
  l.sample = {deg_to_rad(-185), deg_to_rad(185)};
  l.detector = {deg_to_rad(-270), deg_to_rad(270)};
  return l;
}

AxisAngles solve(Kinematics k, const Directions& d, const ga::InverseOptions& o = {}) {
  auto r = ga::axes_from_directions(k, d, o);
  if (auto* err = std::get_if<std::string>(&r)) {
    ADD_FAILURE() << "unexpected refusal: " << *err;
    return {};
  }
  return std::get<AxisAngles>(r);
}

std::string refusal(Kinematics k, const Directions& d, const ga::InverseOptions& o = {}) {
  auto r = ga::axes_from_directions(k, d, o);
  if (auto* err = std::get_if<std::string>(&r)) return *err;
  ADD_FAILURE() << "expected a refusal";
  return {};
}

ga::PointGeometry resolve(Kinematics k, const ga::MeasurementPoint& p, const ga::InverseOptions& o = {}) {
  auto r = ga::resolve_point(k, p, o);
  if (auto* err = std::get_if<std::string>(&r)) {
    ADD_FAILURE() << "unexpected refusal: " << *err;
    return {};
  }
  return std::get<ga::PointGeometry>(r);
}

}  // namespace

TEST(GeometryKnown, NormalIncidenceStraightThrough) {
  const auto d = ga::directions_from_axes(Kinematics::in_plane, {0.0, ga::kPi});
  expect_vec_near(d.wi, {0, 0, 1}, kTight, "wi");
  expect_vec_near(d.wo, {0, 0, -1}, kTight, "wo");

  ga::InverseOptions o{rig_file_limits(), AxisAngles{0, deg_to_rad(170)}, 1e-9};
  const auto g = resolve(Kinematics::in_plane, {0.0, ga::Medium::air, 0.0, ga::Lobe::transmission}, o);
  EXPECT_NEAR(g.axes.sample, 0.0, kTight);
  EXPECT_NEAR(g.axes.detector, ga::kPi, kTight);
  // Without a reference both arms (180 and -180) are returned.
  auto all = std::get<std::vector<AxisAngles>>(
      ga::all_axes_from_directions(Kinematics::in_plane, g.directions, {rig_file_limits(), {}, 1e-9}));
  ASSERT_EQ(all.size(), 2u);
  EXPECT_NEAR(std::abs(all[0].detector), ga::kPi, kTight);
  EXPECT_NEAR(all[0].detector, -all[1].detector, kTight);
}

TEST(GeometryKnown, SpecularReflectionAt30) {
  const double t = deg_to_rad(30);
  // Source on the -x side: sample +30, detector +60.
  auto g = resolve(Kinematics::in_plane, {t, ga::Medium::air, t, ga::Lobe::reflection});
  EXPECT_NEAR(g.axes.sample, deg_to_rad(30), kTight);
  EXPECT_NEAR(g.axes.detector, deg_to_rad(60), kTight);
  expect_vec_near(g.directions.wi, {-0.5, 0, std::sqrt(3.0) / 2}, kTight, "wi");
  expect_vec_near(g.directions.wo, {0.5, 0, std::sqrt(3.0) / 2}, kTight, "wo");
  // Mirror: sample -30, detector -60.
  g = resolve(Kinematics::in_plane, {-t, ga::Medium::air, -t, ga::Lobe::reflection});
  EXPECT_NEAR(g.axes.sample, deg_to_rad(-30), kTight);
  EXPECT_NEAR(g.axes.detector, deg_to_rad(-60), kTight);
  // The reflected ray leaves at 2 theta from the source: separation 60 deg.
  EXPECT_NEAR(ga::source_detector_separation(Kinematics::in_plane, g.axes), deg_to_rad(60), kTight);
}

TEST(GeometryKnown, AirSideTransmissionForward) {
  // 30 deg from air, refracted forward to 19.3 deg in the glass: d = s + 180 - theta_o.
  const double ti = deg_to_rad(30), to = std::asin(std::sin(ti) / 1.51);
  const auto g = resolve(Kinematics::in_plane, {ti, ga::Medium::air, to, ga::Lobe::transmission},
                         {rig_file_limits(), AxisAngles{0, ga::kPi}, 1e-9});
  EXPECT_NEAR(g.axes.sample, ti, kTight);
  EXPECT_NEAR(g.axes.detector, ti + ga::kPi - to, kTight);
  expect_vec_near(g.directions.wo, {std::sin(to), 0, -std::cos(to)}, kTight, "wo");
}

TEST(GeometryKnown, GlassSide) {
  const auto lim = rig_file_limits();
  // Normal incidence from the glass side, straight through into the air: sample 180, detector 180.
  auto g = resolve(Kinematics::in_plane, {0.0, ga::Medium::glass, 0.0, ga::Lobe::transmission},
                   {lim, AxisAngles{deg_to_rad(170), deg_to_rad(170)}, 1e-9});
  EXPECT_NEAR(g.axes.sample, ga::kPi, kTight);
  EXPECT_NEAR(g.axes.detector, ga::kPi, kTight);
  expect_vec_near(g.directions.wi, {0, 0, -1}, kTight, "wi");
  expect_vec_near(g.directions.wo, {0, 0, 1}, kTight, "wo");

  // 20 deg from the glass side: sample = 180 - 20 = 160 deg; wi below the face, source at -x.
  g = resolve(Kinematics::in_plane, {deg_to_rad(20), ga::Medium::glass, deg_to_rad(31), ga::Lobe::transmission},
              {lim, {}, 1e-9});
  EXPECT_NEAR(g.axes.sample, deg_to_rad(160), kTight);
  expect_vec_near(g.directions.wi, {-std::sin(deg_to_rad(20)), 0, -std::cos(deg_to_rad(20))}, kTight, "wi");
  EXPECT_GT(g.directions.wo.z, 0.0);
  EXPECT_GT(g.directions.wo.x, 0.0);
  EXPECT_EQ(ga::lit_side(g.directions), ga::Medium::glass);
  EXPECT_EQ(ga::lobe_of(g.directions), ga::Lobe::transmission);

  // Specular reflection inside the glass at 30 deg: sample 150, detector 300 = -60 deg.
  g = resolve(Kinematics::in_plane, {deg_to_rad(30), ga::Medium::glass, deg_to_rad(30), ga::Lobe::reflection},
              {lim, {}, 1e-9});
  EXPECT_NEAR(g.axes.sample, deg_to_rad(150), kTight);
  EXPECT_NEAR(g.axes.detector, deg_to_rad(-60), kTight);
  EXPECT_EQ(ga::lobe_of(g.directions), ga::Lobe::reflection);
}

TEST(GeometryRoundTrip, InPlaneDenseGrid) {
  const auto lim = rig_file_limits();
  int checked = 0;
  for (double sd = -180; sd < 180; sd += 3.7) {
    for (double dd = -270; dd <= 270; dd += 4.3) {
      const AxisAngles a{deg_to_rad(sd), deg_to_rad(dd)};
      const auto d = ga::directions_from_axes(Kinematics::in_plane, a);
      auto r = ga::all_axes_from_directions(Kinematics::in_plane, d, {lim, a, 1e-9});
      ASSERT_TRUE(std::holds_alternative<std::vector<AxisAngles>>(r)) << std::get<std::string>(r);
      const auto& all = std::get<std::vector<AxisAngles>>(r);
      // Nearest to the pose itself is the pose itself.
      EXPECT_NEAR(all.front().sample, a.sample, 1e-12) << sd << " " << dd;
      EXPECT_NEAR(all.front().detector, a.detector, 1e-12) << sd << " " << dd;
      for (const auto& s : all) {
        EXPECT_TRUE(lim.sample.contains(s.sample));
        EXPECT_TRUE(lim.detector.contains(s.detector));
        expect_dirs_near(ga::directions_from_axes(Kinematics::in_plane, s), d, 1e-12, "in-plane");
      }
      ++checked;
    }
  }
  EXPECT_GT(checked, 10000);
}

TEST(GeometryRoundTrip, OutOfPlaneDenseGrid) {
  ga::RigLimits lim;  // principal ranges, elevation +-180 so the flipped arm is a solution too
  int checked = 0;
  for (double sd = -170; sd <= 170; sd += 17.3)
    for (double dd = -175; dd <= 175; dd += 19.1)
      for (double ed = -80; ed <= 80; ed += 13.7)
        for (double pd = -170; pd <= 170; pd += 23.9) {
          const AxisAngles a{deg_to_rad(sd), deg_to_rad(dd), deg_to_rad(ed), deg_to_rad(pd)};
          const auto d = ga::directions_from_axes(Kinematics::out_of_plane, a);
          EXPECT_NEAR(length(d.wi), 1.0, 1e-14);
          EXPECT_NEAR(length(d.wo), 1.0, 1e-14);
          auto r = ga::all_axes_from_directions(Kinematics::out_of_plane, d, {lim, a, 1e-9});
          ASSERT_TRUE(std::holds_alternative<std::vector<AxisAngles>>(r)) << std::get<std::string>(r);
          const auto& all = std::get<std::vector<AxisAngles>>(r);
          const auto& f = all.front();
          EXPECT_TRUE(same_angle(f.sample, a.sample) && same_angle(f.detector, a.detector) &&
                      same_angle(f.detector_elevation, a.detector_elevation) &&
                      same_angle(f.sample_azimuth, a.sample_azimuth))
              << sd << " " << dd << " " << ed << " " << pd;
          // s -> -s with p -> p + pi, and the flipped arm: four poses per pair here.
          EXPECT_EQ(all.size(), 4u);
          for (const auto& s : all)
            expect_dirs_near(ga::directions_from_axes(Kinematics::out_of_plane, s), d, 1e-12, "out-of-plane");
          ++checked;
        }
  EXPECT_GT(checked, 5000);
}

TEST(GeometryRoundTrip, OutOfPlaneDegeneratePoses) {
  // wi along the normal: p is free; the inverse keeps p at the reference and still hits wo.
  for (double pd : {0.0, 40.0, -100.0}) {
    const AxisAngles a{0.0, deg_to_rad(150), deg_to_rad(20), deg_to_rad(pd)};
    const auto d = ga::directions_from_axes(Kinematics::out_of_plane, a);
    const auto s = solve(Kinematics::out_of_plane, d, {{}, a, 1e-9});
    EXPECT_NEAR(s.sample_azimuth, a.sample_azimuth, 1e-12);
    expect_dirs_near(ga::directions_from_axes(Kinematics::out_of_plane, s), d, 1e-12, "wi on the normal");
  }
  // Detector straight up (e = 90 deg): d is free.
  const AxisAngles up{deg_to_rad(30), deg_to_rad(77), ga::kPi / 2, deg_to_rad(10)};
  const auto d = ga::directions_from_axes(Kinematics::out_of_plane, up);
  const auto s = solve(Kinematics::out_of_plane, d);
  expect_dirs_near(ga::directions_from_axes(Kinematics::out_of_plane, s), d, 1e-12, "detector up");
}

TEST(GeometryRoundTrip, MeasurementPoints) {
  for (auto lit : {ga::Medium::air, ga::Medium::glass})
    for (auto lobe : {ga::Lobe::reflection, ga::Lobe::transmission})
      for (double ti = -89; ti <= 89; ti += 8.9)
        for (double to = -89; to <= 89; to += 7.7)
          for (double phi : {0.0, 35.0, -120.0})
            for (double p : {0.0, 50.0}) {
              ga::MeasurementPoint pt{deg_to_rad(ti), lit, deg_to_rad(to), lobe, deg_to_rad(phi), deg_to_rad(p)};
              ASSERT_FALSE(ga::validate(pt));
              const auto d = ga::directions_from_point(pt);
              EXPECT_EQ(ga::lit_side(d), lit);
              EXPECT_EQ(ga::lobe_of(d), lobe);
              EXPECT_NEAR(ga::scatter_cos(d), std::cos(deg_to_rad(to)), 1e-14);
              const auto back = ga::point_from_directions(d);
              EXPECT_EQ(back.lit_from, lit);
              EXPECT_EQ(back.lobe, lobe);
              expect_dirs_near(ga::directions_from_point(back), d, 1e-12, "point round trip");
              if (p == 0.0 && phi == 0.0) {
                // In the plane of incidence the signed angles come back as they were.
                EXPECT_NEAR(back.theta_i, pt.theta_i, 1e-12);
                EXPECT_NEAR(back.theta_o, pt.theta_o, 1e-12);
                EXPECT_EQ(back.sample_azimuth, 0.0);
                // And the in-plane rig reaches it, consistently with the out-of-plane one.
                const auto gi = resolve(Kinematics::in_plane, pt);
                const auto go = resolve(Kinematics::out_of_plane, pt, {{}, gi.axes, 1e-9});
                EXPECT_NEAR(gi.axes.sample, go.axes.sample, 1e-12);
                EXPECT_NEAR(gi.axes.detector, go.axes.detector, 1e-12);
                EXPECT_NEAR(go.axes.detector_elevation, 0.0, 1e-12);
              }
              const auto go = resolve(Kinematics::out_of_plane, pt);
              expect_dirs_near(ga::directions_from_axes(Kinematics::out_of_plane, go.axes), d, 1e-12,
                               "resolved point");
            }
}

TEST(GeometryLimits, ExampleRigReachesTheWholePlaneOfIncidence) {
  // With the rig file's soft limits every in-plane point, either side lit, either lobe, has a pose.
  const auto lim = rig_file_limits();
  for (auto lit : {ga::Medium::air, ga::Medium::glass})
    for (auto lobe : {ga::Lobe::reflection, ga::Lobe::transmission})
      for (double ti = -90; ti <= 90; ti += 0.5)
        for (double to = -90; to <= 90; to += 0.5) {
          const ga::MeasurementPoint p{deg_to_rad(ti), lit, deg_to_rad(to), lobe};
          const auto r = ga::resolve_point(Kinematics::in_plane, p, {lim, {}, 1e-9});
          ASSERT_TRUE(std::holds_alternative<ga::PointGeometry>(r)) << std::get<std::string>(r);
          const auto& g = std::get<ga::PointGeometry>(r);
          EXPECT_TRUE(lim.sample.contains(g.axes.sample));
          EXPECT_TRUE(lim.detector.contains(g.axes.detector));
        }
}

TEST(GeometryRefusal, InPlaneNotCoplanar) {
  const Directions d{{-0.5, 0, std::sqrt(0.75)}, ga::spherical_direction(deg_to_rad(30), deg_to_rad(20))};
  const auto msg = refusal(Kinematics::in_plane, d);
  EXPECT_NE(msg.find("not coplanar"), std::string::npos) << msg;
  EXPECT_NE(msg.find("in-plane rig"), std::string::npos) << msg;
  // The out-of-plane rig reaches it.
  const auto a = solve(Kinematics::out_of_plane, d);
  expect_dirs_near(ga::directions_from_axes(Kinematics::out_of_plane, a), d, 1e-12, "out-of-plane");
}

TEST(GeometryRefusal, InPlaneCoplanarButRotated) {
  const double phi = deg_to_rad(45);
  const Directions d{ga::spherical_direction(deg_to_rad(30), phi + ga::kPi),
                     ga::spherical_direction(deg_to_rad(30), phi)};
  const auto msg = refusal(Kinematics::in_plane, d);
  EXPECT_NE(msg.find("azimuth 45"), std::string::npos) << msg;
  EXPECT_NE(msg.find("sample_azimuth"), std::string::npos) << msg;
  // An isotropic sample: rotate the pair into the plane of incidence, then it is reachable.
  const auto aligned = ga::align_to_plane_of_incidence(d);
  EXPECT_NEAR(aligned.wi.z, d.wi.z, kTight);
  EXPECT_NEAR(aligned.wo.z, d.wo.z, kTight);
  EXPECT_NEAR(dot(aligned.wi, aligned.wo), dot(d.wi, d.wo), kTight);
  const auto a = solve(Kinematics::in_plane, aligned);
  EXPECT_NEAR(a.sample, deg_to_rad(30), 1e-12);
  EXPECT_NEAR(a.detector, deg_to_rad(60), 1e-12);
}

TEST(GeometryRefusal, AzimuthAskedOfInPlaneRig) {
  ga::MeasurementPoint p{deg_to_rad(10), ga::Medium::air, deg_to_rad(10), ga::Lobe::reflection, 0.0,
                         deg_to_rad(30)};
  auto r = ga::resolve_point(Kinematics::in_plane, p);
  ASSERT_TRUE(std::holds_alternative<std::string>(r));
  EXPECT_NE(std::get<std::string>(r).find("sample_azimuth = 30 deg"), std::string::npos) << std::get<std::string>(r);
  p.sample_azimuth = 0;
  p.phi_o = deg_to_rad(40);
  r = ga::resolve_point(Kinematics::in_plane, p);
  ASSERT_TRUE(std::holds_alternative<std::string>(r));
  EXPECT_NE(std::get<std::string>(r).find("phi_o = 40 deg"), std::string::npos) << std::get<std::string>(r);
  // phi_o = 180 is the backward half of the plane: reachable.
  p.phi_o = ga::kPi;
  EXPECT_TRUE(std::holds_alternative<ga::PointGeometry>(ga::resolve_point(Kinematics::in_plane, p)));
}

TEST(GeometryRefusal, BadInputs) {
  EXPECT_NE(refusal(Kinematics::in_plane, {{0, 0, 2}, {0, 0, 1}}).find("not a unit vector"), std::string::npos);
  EXPECT_NE(refusal(Kinematics::out_of_plane, {{0, 0, 1}, {NAN, 0, 1}}).find("not finite"), std::string::npos);
  ga::MeasurementPoint p;
  p.theta_i = deg_to_rad(95);
  ASSERT_TRUE(ga::validate(p));
  EXPECT_NE(ga::validate(p)->find("theta_i = 95 deg"), std::string::npos);
  p.theta_i = 0;
  p.theta_o = deg_to_rad(-91);
  EXPECT_NE(ga::validate(p)->find("theta_o"), std::string::npos);
  auto r = ga::resolve_point(Kinematics::out_of_plane, p);
  EXPECT_TRUE(std::holds_alternative<std::string>(r));
  ga::InverseOptions o;
  o.limits.detector = {1.0, -1.0};
  const auto msg = refusal(Kinematics::in_plane, {{0, 0, 1}, {0, 0, -1}}, o);
  EXPECT_NE(msg.find("limits of axis detector"), std::string::npos) << msg;
}

TEST(GeometryLimits, PreferTheSolutionInside) {
  const auto lim = rig_file_limits();
  // s = 178 deg: reachable as 178 and as -182 inside +-185.
  const AxisAngles a{deg_to_rad(178), deg_to_rad(100)};
  const auto d = ga::directions_from_axes(Kinematics::in_plane, a);
  auto all = std::get<std::vector<AxisAngles>>(ga::all_axes_from_directions(Kinematics::in_plane, d, {lim, {}, 1e-9}));
  // sample {178, -182} x detector {100, -260}.
  ASSERT_EQ(all.size(), 4u);
  for (const auto& s : all) {
    EXPECT_TRUE(lim.sample.contains(s.sample));
    EXPECT_TRUE(lim.detector.contains(s.detector));
  }
  EXPECT_NEAR(all.front().sample, deg_to_rad(178), 1e-12);
  EXPECT_NEAR(all.front().detector, deg_to_rad(100), 1e-12);
  // Nearest to a reference at -180 / -250: the wrapped pose.
  auto s = solve(Kinematics::in_plane, d, {lim, AxisAngles{deg_to_rad(-180), deg_to_rad(-250)}, 1e-9});
  EXPECT_NEAR(s.sample, deg_to_rad(-182), 1e-12);
  EXPECT_NEAR(s.detector, deg_to_rad(-260), 1e-12);
  // Limits that exclude 178 leave only -182.
  auto narrow = lim;
  narrow.sample = {deg_to_rad(-185), 0.0};
  s = solve(Kinematics::in_plane, d, {narrow, {}, 1e-9});
  EXPECT_NEAR(s.sample, deg_to_rad(-182), 1e-12);
  // Limits that exclude both: refused, naming the axis and the angle.
  narrow.sample = {deg_to_rad(-90), deg_to_rad(90)};
  const auto msg = refusal(Kinematics::in_plane, d, {narrow, {}, 1e-9});
  EXPECT_NE(msg.find("sample = 178 deg"), std::string::npos) << msg;
  EXPECT_NE(msg.find("outside its limits [-90, 90] deg"), std::string::npos) << msg;
}

TEST(GeometryLimits, ElevationLimitsDropTheFlippedArm) {
  ga::RigLimits lim;
  lim.detector_elevation = {deg_to_rad(-45), deg_to_rad(45)};
  const AxisAngles a{deg_to_rad(20), deg_to_rad(140), deg_to_rad(15), deg_to_rad(30)};
  const auto d = ga::directions_from_axes(Kinematics::out_of_plane, a);
  auto all = std::get<std::vector<AxisAngles>>(ga::all_axes_from_directions(Kinematics::out_of_plane, d, {lim, {}, 1e-9}));
  ASSERT_EQ(all.size(), 2u);  // +-s branches; flipped arms (e = 165 deg) are outside
  for (const auto& s : all) EXPECT_TRUE(lim.detector_elevation.contains(s.detector_elevation));
  lim.detector_elevation = {deg_to_rad(-5), deg_to_rad(5)};
  const auto msg = refusal(Kinematics::out_of_plane, d, {lim, {}, 1e-9});
  EXPECT_NE(msg.find("detector_elevation"), std::string::npos) << msg;
}

TEST(GeometryAperture, SolidAngleAndHalfAngle) {
  // The example rig: 2 mm at 229 mm.
  EXPECT_NEAR(ga::rad_to_deg(ga::half_angle(2.0, 229.0)), 0.500387, 1e-6);
  for (double r : {1e-4, 0.01, 2.0, 50.0, 229.0, 1000.0}) {
    const long double L = 229.0L, rl = r;
    const long double exact = 2.0L * 3.14159265358979323846264338327950288L *
                              (1.0L - L / std::sqrt(L * L + rl * rl));
    const double got = ga::detector_solid_angle(r, 229.0);
    // long double reference loses digits to cancellation at small r; compare at its accuracy.
    EXPECT_NEAR(got, static_cast<double>(exact), 1e-15 + 1e-12 * static_cast<double>(exact)) << r;
    // Cone cap of the half-angle.
    const double beta = ga::half_angle(r, 229.0);
    EXPECT_NEAR(got, 4.0 * ga::kPi * std::sin(beta / 2) * std::sin(beta / 2), 1e-14 * got + 1e-300) << r;
  }
  // Small apertures approach area / distance^2 from below, by 3/4 (r/L)^2.
  const double om = ga::detector_solid_angle(2.0, 229.0), flat = ga::kPi * 4.0 / (229.0 * 229.0);
  EXPECT_LT(om, flat);
  EXPECT_NEAR(1.0 - om / flat, 0.75 * std::pow(2.0 / 229.0, 2), 1e-8);
  // A hemisphere: the aperture plane through the spot (L -> 0) subtends 2 pi.
  EXPECT_NEAR(ga::detector_solid_angle(1.0, 0.0), 2.0 * ga::kPi, 1e-15);
}

TEST(GeometryAperture, SourceDetectorSeparation) {
  EXPECT_NEAR(ga::source_detector_separation(Kinematics::in_plane, {0.3, 0.0}), 0.0, kTight);
  EXPECT_NEAR(ga::source_detector_separation(Kinematics::in_plane, {0.3, ga::kPi}), ga::kPi, kTight);
  EXPECT_NEAR(ga::source_detector_separation(Kinematics::in_plane, {0.0, deg_to_rad(-5)}), deg_to_rad(5), kTight);
  // Elevation alone separates the detector from the source by e.
  EXPECT_NEAR(ga::source_detector_separation(Kinematics::out_of_plane, {0.0, 0.0, deg_to_rad(7), 0.0}),
              deg_to_rad(7), kTight);
  // An in-plane rig ignores a stray elevation.
  EXPECT_NEAR(ga::source_detector_separation(Kinematics::in_plane, {0.0, 0.0, deg_to_rad(7), 0.0}), 0.0, kTight);
}

TEST(GeometryNames, ParseAndPrint) {
  EXPECT_EQ(ga::parse_medium("glass"), ga::Medium::glass);
  EXPECT_EQ(ga::parse_medium("water"), std::nullopt);
  EXPECT_EQ(ga::parse_lobe("reflection"), ga::Lobe::reflection);
  EXPECT_EQ(ga::to_string(ga::Lobe::transmission), "transmission");
  EXPECT_EQ(ga::parse_kinematics("out-of-plane"), Kinematics::out_of_plane);
  EXPECT_EQ(ga::parse_kinematics("in_plane"), std::nullopt);
}
