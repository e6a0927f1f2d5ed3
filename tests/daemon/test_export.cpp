// Export files read back by the test readers (tests/support/file_readers.hpp) and compared with the samples they came from;
// Zemax TIS against independent integrals (closed form, Simpson, the albedo integrator).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <numbers>

#include "file_readers.hpp"
#include "gonio/analysis/albedo.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/daemon/export.hpp"

namespace gd = gonio::daemon;
namespace ga = gonio::analysis;
namespace gt = gonio::test;

namespace {

constexpr double kDegree = std::numbers::pi / 180.0;

gd::ExportMetadata metadata() {
  gd::ExportMetadata m;
  m.run_id = "7";
  m.sample_name = "ground glass #2";
  m.software_version = "0.1.0";
  m.lit_from = "air";
  m.btdf_convention = "transmitted";
  m.wavelength_nm = 632.8;
  m.detector_solid_angle_sr = 2.39e-4;
  m.sample_index = 1.51;
  m.sample_rotation_deg = 15;
  m.isotropic = true;
  return m;
}

// An in-plane sweep like plans/paper.toml: incidences 0/30/60, theta_o -85..85, values from a
// made-up smooth lobe with awkward decimals, one masked point and some flags.
std::vector<gd::ExportSample> paper_like() {
  std::vector<gd::ExportSample> out;
  for (const double theta_i : {0.0, 30.0, 60.0}) {
    for (double theta_o = -85.0; theta_o <= 85.0; theta_o += 5.0) {
      gd::ExportSample s;
      s.theta_i = theta_i;
      s.theta_o = theta_o;
      s.bsdf = 0.1 + 3.0 * std::exp(-std::pow((theta_o - 0.6 * theta_i) / 17.3, 2));
      s.sigma = s.bsdf * 0.013;
      s.cos_corrected = s.bsdf * std::cos(theta_o * kDegree);
      s.flags = theta_o > 70 ? 4u : 0u;
      s.masked = theta_i == 60.0 && theta_o == -85.0;
      out.push_back(s);
    }
  }
  // A refined point at one incidence only: the Zemax grid gets a radial the others interpolate.
  gd::ExportSample extra = out[20];
  extra.theta_o = 12.5;
  extra.bsdf = 1.2345678901234567;
  out.push_back(extra);
  return out;
}

const gd::ExportSample* find(const std::vector<gd::ExportSample>& samples, double theta_i, double theta_o) {
  for (const auto& s : samples)
    if (s.theta_i == theta_i && s.theta_o == theta_o && !s.masked) return &s;
  return nullptr;
}

std::size_t index_of(const std::vector<double>& xs, double x) {
  for (std::size_t k = 0; k < xs.size(); ++k)
    if (xs[k] == x) return k;
  ADD_FAILURE() << x << " not in the table's grid";
  return 0;
}

}  // namespace

TEST(ExportCsv, RoundTripsEverySampleAndTheMetadata) {
  const auto samples = paper_like();
  const std::string text = gd::write_csv(metadata(), samples);
  EXPECT_NE(text.find("1/sr"), std::string::npos);
  EXPECT_NE(text.find("degrees"), std::string::npos);
  const gt::CsvFile back = gt::parse_csv(text);
  EXPECT_EQ(back.metadata, metadata());
  ASSERT_EQ(back.samples.size(), samples.size());
  for (std::size_t k = 0; k < samples.size(); ++k) {
    const auto &a = samples[k], &b = back.samples[k];
    EXPECT_EQ(a.theta_i, b.theta_i);
    EXPECT_EQ(a.theta_o, b.theta_o);
    EXPECT_EQ(a.phi_o, b.phi_o);
    EXPECT_EQ(a.side, b.side);
    EXPECT_EQ(a.bsdf, b.bsdf) << "row " << k;
    EXPECT_EQ(a.sigma, b.sigma);
    EXPECT_EQ(a.cos_corrected, b.cos_corrected);
    EXPECT_EQ(a.flags, b.flags);
    EXPECT_EQ(a.masked, b.masked);
  }
}

TEST(ExportCsv, BadRowsNameTheLine) {
  std::string text = gd::write_csv(metadata(), paper_like());
  text += "0,1,2,sideways,1,1,1,0,0\n";
  try {
    gt::parse_csv(text);
    FAIL() << "accepted a bad side";
  } catch (const gt::ParseError& e) {
    EXPECT_NE(std::string(e.what()).find("side must be"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("line "), std::string::npos) << e.what();
  }
  EXPECT_THROW(gt::parse_csv("theta_i,theta_o\n"), gt::ParseError);
  EXPECT_THROW(gt::parse_csv(""), gt::ParseError);
}

// The refracted angle of a source at theta_i from air into n = 1.51, degrees.
double refracted(double theta_i) { return std::asin(std::sin(theta_i * kDegree) / 1.51) / kDegree; }

// Where an in-plane sample sits in the table: (incidence, azimuth row, radial) indices.
struct Cell {
  std::size_t i, a, k;
};
Cell cell_of(const gd::ZemaxTable& t, double theta_i, double theta_o) {
  const std::size_t i = index_of(t.source_incidences, theta_i);
  const double theta0 = t.incidences[i];
  std::size_t k = 0;
  double best = 1e9;
  for (std::size_t j = 0; j < t.radials.size(); ++j)
    if (std::abs(t.radials[j] - std::abs(theta_o - theta0)) < best) best = std::abs(t.radials[j] - std::abs(theta_o - theta0)), k = j;
  EXPECT_LT(best, 1e-6) << "no radial for theta_o " << theta_o << " at theta_i " << theta_i;
  // Row 0 points from w0 toward the normal, i.e. toward smaller theta_o; row 180 the other way.
  return {i, theta_o <= theta0 ? 0 : t.azimuths.size() - 1, k};
}

TEST(ExportZemax, MeasuredCellsRoundTripAndTisMatchesTheFile) {
  const auto samples = paper_like();
  const gd::ZemaxTable table = gd::zemax_table(samples, "transmission", metadata());
  const std::string text = gd::write_zemax(metadata(), table);
  for (const char* key : {"Source\tMeasured", "Symmetry\tPlaneSymmetrical", "SpectralContent\tMonochrome",
                          "ScatterType\tBTDF", "SampleRotation\t1\n15\n", "AngleOfIncidence\t3",
                          "ScatterAzimuth\t37", "ScatterRadial", "\n\nMonochrome\nDataBegin\nTIS\t", "DataEnd",
                          "# out_of_plane: assumed"})
    EXPECT_NE(text.find(key), std::string::npos) << key;
  const gd::ZemaxTable back = gt::parse_zemax(text);
  EXPECT_EQ(back.comments.at("wavelength_nm"), "632.8");
  EXPECT_EQ(back.comments.at("btdf_convention"), "transmitted");
  ASSERT_EQ(back.source_incidences, (std::vector<double>{0, 30, 60}));
  // AngleOfIncidence is Zemax's "specular reflected or transmitted angle": the refracted one.
  ASSERT_EQ(back.incidences.size(), 3u);
  for (std::size_t i = 0; i < 3; ++i) EXPECT_NEAR(back.incidences[i], refracted(back.source_incidences[i]), 1e-8);
  ASSERT_EQ(back.azimuths.front(), 0.0);
  ASSERT_EQ(back.azimuths.back(), 180.0);
  // Every measured sample sits in its in-plane cell unchanged.
  std::size_t checked = 0;
  for (const auto& s : samples) {
    if (s.masked) continue;
    const Cell c = cell_of(back, s.theta_i, s.theta_o);
    EXPECT_EQ(back.values[c.i][c.a][c.k], s.bsdf) << s.theta_i << " " << s.theta_o;
    ++checked;
  }
  EXPECT_EQ(checked, samples.size() - 1);
  // A radial only another incidence measured: interpolated linearly in theta_o. At theta_i 30,
  // row 180, radial 5 (from normal incidence) is theta_o = theta0 + 5, between 20 and 25.
  {
    const std::size_t k = index_of(back.radials, 5);
    const double theta_o = back.incidences[1] + 5;
    const double lo = find(samples, 30, 20)->bsdf, hi = find(samples, 30, 25)->bsdf;
    EXPECT_NEAR(back.values[1].back()[k], lo + (theta_o - 20) / 5 * (hi - lo), 1e-12);
  }
  // The masked point (60, -85) is left out: no radial reaches it (|-85 - theta0| = 120 deg).
  EXPECT_LT(back.radials.back(), 120.0 - 1e-6);
  // The TIS written equals the TIS of the table read back, and no cell is negative.
  for (std::size_t i = 0; i < back.incidences.size(); ++i) {
    EXPECT_EQ(back.tis[i], gd::zemax_tis(back, i));
    for (const auto& row : back.values[i])
      for (const double v : row) EXPECT_GE(v, 0.0);
  }
}

TEST(ExportZemax, TisOfAConstantBsdfIsPiTimesTheValue) {
  // int_0^{pi/2} c cos sin dtheta * 2 pi = pi c, closed form; trapezoid at 0.5 deg: error ~1e-5.
  std::vector<gd::ExportSample> samples;
  for (double t = -90.0; t <= 90.0; t += 0.5) samples.push_back({0, t, 0, "reflection", 0.25, 0, 0, 0, false});
  const auto table = gd::zemax_table(samples, "reflection", metadata());
  EXPECT_EQ(table.scatter_type, "BRDF");
  EXPECT_NEAR(table.tis[0], std::numbers::pi * 0.25, 1e-4);
}

TEST(ExportZemax, TisAgreesWithSimpsonAndWithTheAlbedoOfGgx) {
  // GGX, normal incidence from air, sampled densely in the plane: the table is exactly
  // symmetric about the normal there, so its TIS must match the albedo integrator's T within
  // the discretisation.
  const ga::Microfacet<double> model{ga::Distribution::ggx, 0.394, ga::G1Form::exact};
  const double eta = 1.51;
  const ga::Vec3d wi{0, 0, 1};
  std::vector<gd::ExportSample> samples;
  const double step = 0.25;
  const int n = static_cast<int>(std::lround(90.0 / step));
  for (int k = -n; k <= n; ++k) {
    const double theta = k * step;
    const ga::Vec3d wo{std::sin(theta * kDegree), 0, -std::cos(theta * kDegree)};
    gd::ExportSample s;
    s.theta_o = theta;
    s.bsdf = ga::bsdf(model, wi, wo, 1.0, eta);
    samples.push_back(s);
  }
  const auto table = gd::zemax_table(samples, "transmission", metadata());
  // Independent: composite Simpson over [0, 90] deg of f cos sin on the +theta half, times 2 pi.
  double simpson = 0;
  for (int k = 0; k <= n; ++k) {
    const double t = k * step * kDegree;
    const double w = (k == 0 || k == n) ? 1 : (k % 2 ? 4 : 2);
    simpson += w * samples[static_cast<std::size_t>(n + k)].bsdf * std::cos(t) * std::sin(t);
  }
  simpson *= step * kDegree / 3.0 * 2.0 * std::numbers::pi;
  const ga::Albedo albedo = ga::albedo(model, wi, 1.0, eta, 1e-8);
  EXPECT_NEAR(simpson, albedo.T, 1e-5 * albedo.T);
  // The file's trapezoid TIS is O(h^2): 1.8e-4 relative low at 0.25 deg (measured), so 5e-4.
  EXPECT_NEAR(table.tis[0], simpson, 5e-4 * simpson);
  EXPECT_NEAR(table.tis[0], albedo.T, 5e-4 * albedo.T);
  RecordProperty("tis", std::to_string(table.tis[0]));
  RecordProperty("albedo_T", std::to_string(albedo.T));
}

TEST(ExportZemax, TisAtObliqueIncidenceAgreesWithTheModelsHemisphericalIntegral) {
  // The paper's incidences, GGX alpha 0.394, n 1.51, lit from air, sampled in the plane only
  // (0.5 deg steps, as a rig would): the table's TIS, with its stated out-of-plane assumption,
  // against the albedo integrator's T (the cosine-weighted integral of f_t over the whole
  // hemisphere, independent of any table). The tolerance is the assumption's error, measured:
  // +0.1% / -0.4% / -1.2% / +5.3% at 0 / 30 / 60 / 80 deg. (The old revolution of the in-plane
  // profile about the normal gave 0.946 / 3.85 / 5.40 / 4.69 on these samples; revolving it about
  // the refracted direction instead gives 1.04 / 1.46 / 2.40 at 30 / 60 / 80.)
  const ga::Microfacet<double> model{ga::Distribution::ggx, 0.394, ga::G1Form::exact};
  const double eta = 1.51;
  std::vector<gd::ExportSample> samples;
  const std::vector<double> incidences{0, 30, 60, 80};
  for (const double theta_i : incidences) {
    const ga::Vec3d wi{-std::sin(theta_i * kDegree), 0, std::cos(theta_i * kDegree)};
    for (int k = -179; k <= 179; ++k) {
      const double theta = 0.5 * k;
      const ga::Vec3d wo{std::sin(theta * kDegree), 0, -std::cos(theta * kDegree)};
      samples.push_back({theta_i, theta, 0, "transmission", ga::bsdf(model, wi, wo, 1.0, eta), 0, 0, 0, false});
    }
  }
  const auto table = gd::zemax_table(samples, "transmission", metadata());
  ASSERT_EQ(table.source_incidences, incidences);
  const std::vector<double> tolerance{0.002, 0.01, 0.02, 0.07};
  for (std::size_t i = 0; i < incidences.size(); ++i) {
    const double theta_i = incidences[i];
    const ga::Vec3d wi{-std::sin(theta_i * kDegree), 0, std::cos(theta_i * kDegree)};
    const double T = ga::albedo(model, wi, 1.0, eta, 1e-8).T;
    EXPECT_NEAR(table.tis[i], T, tolerance[i] * T) << "theta_i " << theta_i;
    EXPECT_LT(table.tis[i], 1.0);
    RecordProperty("tis_" + std::to_string(static_cast<int>(theta_i)), std::to_string(table.tis[i]));
    RecordProperty("T_" + std::to_string(static_cast<int>(theta_i)), std::to_string(T));
    std::printf("theta_i %2.0f: TIS %.5f, model T %.5f, relative %+.4f\n", theta_i, table.tis[i], T, table.tis[i] / T - 1);
  }
}

TEST(ExportZemax, NeedsTheIndexAndSkipsIncidencesPastTheCriticalAngle) {
  auto m = metadata();
  m.sample_index = 0;
  EXPECT_THROW(gd::zemax_table(paper_like(), "transmission", m), std::invalid_argument);
  // Lit from glass, 60 deg is past asin(1/1.51) = 41.5 deg: no refracted direction.
  m = metadata();
  m.lit_from = "glass";
  const auto table = gd::zemax_table(paper_like(), "transmission", m);
  EXPECT_EQ(table.source_incidences, (std::vector<double>{0, 30}));
  EXPECT_NEAR(table.incidences[1], std::asin(1.51 * std::sin(30 * kDegree)) / kDegree, 1e-8);
  EXPECT_EQ(table.comments.at("skipped_incidence_deg"), "60");
  EXPECT_NE(gd::write_zemax(m, table).find("# skipped_incidence_deg: 60"), std::string::npos);
}

TEST(ExportZemax, TruncatedOrInconsistentFilesAreRefused) {
  const auto text = gd::write_zemax(metadata(), gd::zemax_table(paper_like(), "transmission", metadata()));
  EXPECT_THROW(gt::parse_zemax(text.substr(0, text.size() / 2)), gt::ParseError);
  std::string wrong = text;
  wrong.replace(wrong.find("ScatterAzimuth\t37"), 17, "ScatterAzimuth\t38");
  EXPECT_THROW(gt::parse_zemax(wrong), gt::ParseError);
  EXPECT_THROW(gd::zemax_table(paper_like(), "reflection", metadata()), std::invalid_argument);
}

TEST(ExportPabopto, OneFilePerIncidenceRoundTrips) {
  const auto samples = paper_like();
  const auto files = gd::write_pabopto(metadata(), samples);
  ASSERT_EQ(files.size(), 3u);
  std::size_t points = 0;
  for (const auto& [name, text] : files) {
    const gt::PaboptoFile back = gt::parse_pabopto(text);
    EXPECT_EQ(name, "transmission_" + std::to_string(static_cast<int>(back.intheta)));
    EXPECT_EQ(back.params.at("wavelength_nm"), "632.8");
    EXPECT_EQ(back.inphi, 180.0);  // the source direction's azimuth: forward scatter is phi 0
    // The keys a pab-opto reader (Radiance pabopto2bsdf) scans for, spelled as it expects.
    EXPECT_NE(text.find("\n#intheta "), std::string::npos);
    EXPECT_NE(text.find("\n#inphi 180\n"), std::string::npos);
    EXPECT_NE(text.find("\n#format: theta phi BSDF\n"), std::string::npos);
    EXPECT_EQ(back.params.at("detector_solid_angle_sr"), "0.000239");
    EXPECT_EQ(back.params.at("sample_rotation_deg"), "15");
    for (const auto& p : back.points) {
      // Transmitted directions lie past 90 deg from the lit side's normal.
      EXPECT_GT(p.theta, 90.0);
      const double theta_o = (p.phi == 180.0 ? -1 : 1) * (180.0 - p.theta);
      const auto* s = find(samples, back.intheta, theta_o);
      ASSERT_NE(s, nullptr) << back.intheta << " " << theta_o;
      EXPECT_EQ(p.value, s->bsdf);
      ++points;
    }
  }
  EXPECT_EQ(points, samples.size() - 1);  // all but the masked one
  EXPECT_THROW(gt::parse_pabopto("#format: theta phi BSDF\n1 2 3\n"), gt::ParseError);
  EXPECT_THROW(gt::parse_pabopto("#param intheta 0\n1 2\n"), gt::ParseError);
}

TEST(ExportZemax, PlannerAngleNoiseAndTheHalfPlaneAtNormalIncidence) {
  // Angles as they come back from the API (through radians), and a normal-incidence sweep of the
  // forward half only (the planner drops the mirror half): one incidence per group, theta 0 in
  // both rows, and the TIS of the full sweep.
  std::vector<gd::ExportSample> full, half;
  for (int k = -18; k <= 18; ++k) {
    const double theta = k * 5.0 * (1 + 1e-16 * k);
    gd::ExportSample s{k % 2 ? 1e-15 : -1e-15, theta, 0, "transmission", 2.0 - 0.02 * std::abs(k), 0, 0, 0, false};
    full.push_back(s);
    if (k >= 0) half.push_back(s);
  }
  for (auto* run : {&full, &half}) {
    run->push_back({29.999999999999996, 10, 0, "transmission", 1, 0, 0, 0, false});
    run->push_back({30.000000000000004, 20, 0, "transmission", 1, 0, 0, 0, false});
  }
  const auto table_full = gd::zemax_table(full, "transmission", metadata());
  const auto table_half = gd::zemax_table(half, "transmission", metadata());
  ASSERT_EQ(table_full.source_incidences, (std::vector<double>{0, 30}));
  ASSERT_EQ(table_full.radials.size(), 19u + 2u);  // 0..90 step 5, and |10 - theta0|, |20 - theta0|
  EXPECT_NEAR(table_half.tis[0], table_full.tis[0], 1e-12);
  EXPECT_EQ(table_half.values[0].front(), table_half.values[0].back());
  EXPECT_EQ(gd::write_pabopto(metadata(), full).count("transmission_30"), 1u);
}
