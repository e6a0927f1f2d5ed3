#include "gonio/daemon/export.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <limits>
#include <numbers>
#include <set>
#include <sstream>

namespace gonio::daemon {
namespace {

// Shortest text that reads back to the same double, so a file round-trips exactly.
std::string number(double x) {
  char buffer[64];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, x);
  return std::string(buffer, result.ptr);
}

// "# key: value" metadata lines, shared by the CSV and Zemax headers.
void metadata_lines(std::ostream& out, const ExportMetadata& m) {
  out << "# run_id: " << m.run_id << "\n"
      << "# sample_name: " << m.sample_name << "\n"
      << "# software_version: gonio " << m.software_version << "\n"
      << "# lit_from: " << m.lit_from << "\n"
      << "# btdf_convention: " << m.btdf_convention << "\n"
      << "# wavelength_nm: " << number(m.wavelength_nm) << "\n"
      << "# detector_solid_angle_sr: " << number(m.detector_solid_angle_sr) << "\n"
      << "# sample_index: " << number(m.sample_index) << "\n"
      << "# sample_rotation_deg: " << number(m.sample_rotation_deg) << "\n"
      << "# isotropic: " << (m.isotropic ? "true" : "false") << "\n";
}

constexpr double kDegree = std::numbers::pi / 180.0;

// Planned angles come back through radians (29.999999999999996, -1.3e-14): round to 1e-9 deg
// so that one incidence is one group and one radial one grid line; -0 becomes 0.
double tidy(double degrees) {
  const double r = std::round(degrees * 1e9) / 1e9;
  return r == 0 ? 0.0 : r;
}

}  // namespace

double polar_azimuth(double theta_o, double phi_o) {
  double phi = theta_o < 0 ? phi_o + 180.0 : phi_o;
  phi = std::fmod(phi, 360.0);
  if (phi < 0) phi += 360.0;
  return phi;
}

// ---------------------------------------------------------------- CSV

static constexpr const char* kCsvColumns = "theta_i,theta_o,phi_o,side,bsdf,sigma,cos_corrected,flags,masked";

std::string write_csv(const ExportMetadata& metadata, const std::vector<ExportSample>& samples) {
  std::ostringstream out;
  out << "# gonio measured BSDF, CSV (docs/file-formats.md)\n"
      << "# units: angles in degrees; bsdf, sigma and cos_corrected in 1/sr\n"
      << "# theta_i: signed angle of the source from the lit side's normal\n"
      << "# theta_o: signed angle of the detector from the normal of its side (+ = forward)\n"
      << "# bsdf: f_s(wi, wo), radiometric; cos_corrected: bsdf * cos(theta_o); sigma: 1-sigma of bsdf\n"
      << "# btdf side convention: 'incident' = f(wi, wo) of the lit side; 'transmitted' = "
         "f(wo, wi) = f(wi, wo) (eta_i/eta_o)^2\n"
      << "# flags: bit mask of the stored sample's flags; masked: 1 if the geometry blocked the point\n";
  metadata_lines(out, metadata);
  out << kCsvColumns << "\n";
  for (const ExportSample& s : samples) {
    out << number(s.theta_i) << ',' << number(s.theta_o) << ',' << number(s.phi_o) << ',' << s.side
        << ',' << number(s.bsdf) << ',' << number(s.sigma) << ',' << number(s.cos_corrected) << ','
        << s.flags << ',' << (s.masked ? 1 : 0) << "\n";
  }
  return out.str();
}

// ---------------------------------------------------------------- Zemax

namespace {

// One incidence's in-plane profile: signed theta_o (degrees, from the normal of wo's side) ->
// f, sorted; lookups are linear between neighbours, exact on a measured angle, 0 outside.
struct Profile {
  std::vector<std::pair<double, double>> points;
  double at(double theta) const {
    const auto upper = std::lower_bound(points.begin(), points.end(),
                                        std::make_pair(theta, -std::numeric_limits<double>::infinity()));
    if (upper == points.end()) return 0;
    if (upper->first == theta) return upper->second;  // the first reading if repeated
    if (upper == points.begin()) return 0;
    const auto lower = upper - 1;
    const double t = (theta - lower->first) / (upper->first - lower->first);
    return lower->second + t * (upper->second - lower->second);
  }
  // g = f cos(theta_o) at the in-plane projected coordinate beta = sin(theta_o).
  double projected(double beta) const {
    if (!(std::abs(beta) < 1.0)) return 0;  // beyond the horizon
    const double theta = std::asin(beta);
    return at(theta / kDegree) * std::cos(theta);
  }
};

// The cell value under the projected-space assumption (export.hpp). Rows 0 and 180 are the
// plane of incidence itself and read the profile directly, so measured values stay exact.
double cell_value(const Profile& profile, double theta0, double radial, double azimuth) {
  if (azimuth == 0) return profile.at(tidy(theta0 - radial));
  if (azimuth == 180) return profile.at(tidy(theta0 + radial));
  const Direction w = zemax_direction(theta0, radial, azimuth);
  if (w.z <= 0) return 0;  // below the horizon of wo's side
  const double beta0 = std::sin(theta0 * kDegree);
  const double dx = w.x - beta0, dy = w.y, r = std::hypot(dx, dy);
  if (r == 0) return profile.at(theta0);
  // Azimuth of the offset from the direction toward the normal (-x): 0 .. pi.
  const double psi = std::acos(std::clamp(-dx / r, -1.0, 1.0));
  const double g = profile.projected(beta0 - r) * (1 - psi / std::numbers::pi) +
                   profile.projected(beta0 + r) * (psi / std::numbers::pi);
  return g / w.z;
}

std::string joined(const std::vector<double>& xs) {
  std::string out;
  for (std::size_t k = 0; k < xs.size(); ++k) out += (k ? "\t" : "") + number(xs[k]);
  return out;
}

}  // namespace

Direction zemax_direction(double theta0_deg, double radial_deg, double azimuth_deg) {
  const double t0 = theta0_deg * kDegree, rho = radial_deg * kDegree, psi = azimuth_deg * kDegree;
  const double c0 = std::cos(t0), s0 = std::sin(t0), cr = std::cos(rho), sr = std::sin(rho);
  // w0 cos(rho) + sin(rho) (cos(psi) t + sin(psi) y), t = (-cos t0, 0, sin t0) toward the normal.
  return {s0 * cr - sr * std::cos(psi) * c0, sr * std::sin(psi), c0 * cr + sr * std::cos(psi) * s0};
}

ZemaxTable zemax_table(const std::vector<ExportSample>& samples, const std::string& side,
                       const ExportMetadata& metadata, const ZemaxOptions& options) {
  const bool reflection = side == "reflection";
  if (!reflection && !(metadata.sample_index > 0))
    throw std::invalid_argument("a BTDF table needs the sample's refractive index (rig [sample] index) "
                                "to place the refracted direction");
  if (!(options.azimuth_step_deg > 0 && options.azimuth_step_deg <= 180))
    throw std::invalid_argument("azimuth_step_deg must be in (0, 180]");
  // Snell for the refracted direction: eta_i sin(theta_i) = eta_t sin(theta0).
  const double eta_ratio = metadata.lit_from == "glass" ? metadata.sample_index : 1.0 / metadata.sample_index;
  std::map<double, Profile> by_incidence;
  std::size_t out_of_plane = 0;
  for (const ExportSample& s : samples) {
    if (s.side != side || s.masked) continue;
    double theta_i = tidy(s.theta_i), theta_o = tidy(s.theta_o);
    const double phi = tidy(polar_azimuth(0.0, tidy(s.phi_o)));
    if (phi == 180) theta_o = -theta_o;  // the backward half written with a positive theta_o
    else if (phi != 0) {
      ++out_of_plane;
      continue;
    }
    if (theta_i < 0) theta_i = -theta_i, theta_o = -theta_o;  // the mirror image
    // A reading below the dark level (noise past the lobe) is no negative scatter: 0 in the table.
    by_incidence[theta_i].points.emplace_back(tidy(theta_o), std::max(s.bsdf, 0.0));
  }
  if (by_incidence.empty())
    throw std::invalid_argument("the run has no unmasked in-plane " + side + " sample to export");
  ZemaxTable table;
  table.scatter_type = reflection ? "BRDF" : "BTDF";
  table.symmetry = "PlaneSymmetrical";
  std::vector<double> skipped;
  std::vector<Profile> profiles;
  std::set<double> radials;
  for (auto& [theta_i, profile] : by_incidence) {
    const double sine = reflection ? std::sin(theta_i * kDegree) : eta_ratio * std::sin(theta_i * kDegree);
    if (sine >= 1.0) {
      skipped.push_back(theta_i);  // past the critical angle: no refracted direction to centre on
      continue;
    }
    auto& points = profile.points;
    std::stable_sort(points.begin(), points.end(), [](auto& a, auto& b) { return a.first < b.first; });
    // At normal incidence the planner measures one half of the plane only (the other is equal
    // by the symmetry of an isotropic sample): mirror it.
    if (theta_i == 0 && points.front().first >= 0) {
      const std::size_t n = points.size();
      for (std::size_t k = 0; k < n; ++k)
        if (points[k].first > 0) points.emplace_back(-points[k].first, points[k].second);
      std::stable_sort(points.begin(), points.end(), [](auto& a, auto& b) { return a.first < b.first; });
    }
    const double theta0 = tidy(std::asin(sine) / kDegree);
    for (const auto& [theta_o, value] : points) radials.insert(tidy(std::abs(theta_o - theta0)));
    table.incidences.push_back(theta0);
    table.source_incidences.push_back(theta_i);
    profiles.push_back(profile);
  }
  if (table.incidences.empty())
    throw std::invalid_argument("every " + side + " incidence is past the critical angle: no refracted direction");
  table.radials.assign(radials.begin(), radials.end());
  const auto rows = static_cast<std::size_t>(std::ceil(180.0 / options.azimuth_step_deg - 1e-9));
  for (std::size_t a = 0; a <= rows; ++a) table.azimuths.push_back(a == rows ? 180.0 : tidy(static_cast<double>(a) * options.azimuth_step_deg));
  for (std::size_t i = 0; i < table.incidences.size(); ++i) {
    std::vector<std::vector<double>> cells;
    for (const double azimuth : table.azimuths) {
      std::vector<double> row;
      for (const double radial : table.radials) row.push_back(cell_value(profiles[i], table.incidences[i], radial, azimuth));
      cells.push_back(std::move(row));
    }
    table.values.push_back(std::move(cells));
  }
  for (std::size_t i = 0; i < table.incidences.size(); ++i) table.tis.push_back(zemax_tis(table, i));
  table.comments["theta_i_deg"] = joined(table.source_incidences);
  if (!skipped.empty()) table.comments["skipped_incidence_deg"] = joined(skipped);
  if (out_of_plane) table.comments["out_of_plane_samples_left_out"] = std::to_string(out_of_plane);
  return table;
}

double zemax_tis(const ZemaxTable& table, std::size_t incidence) {
  const auto& rows = table.values.at(incidence);
  const double theta0 = table.incidences.at(incidence);
  const std::size_t n = table.radials.size();
  // Per azimuth row: int f cos(theta_o) sin(rho) drho, trapezoid in radians.
  std::vector<double> polar(rows.size(), 0.0);
  for (std::size_t a = 0; a < rows.size(); ++a) {
    const auto integrand = [&](std::size_t k) {
      const Direction w = zemax_direction(theta0, table.radials[k], table.azimuths[a]);
      return rows[a][k] * std::max(w.z, 0.0) * std::sin(table.radials[k] * kDegree);
    };
    for (std::size_t k = 0; k + 1 < n; ++k)
      polar[a] += 0.5 * (integrand(k) + integrand(k + 1)) * (table.radials[k + 1] - table.radials[k]) * kDegree;
  }
  const auto& az = table.azimuths;
  if (az.size() == 1) return 2.0 * std::numbers::pi * polar[0];  // one row: symmetric about w0
  double sum = 0;
  if (table.symmetry == "PlaneSymmetrical") {
    // Trapezoid over [first, last] azimuth (0..180), doubled for the mirror half.
    for (std::size_t a = 0; a + 1 < az.size(); ++a)
      sum += 0.5 * (polar[a] + polar[a + 1]) * (az[a + 1] - az[a]) * kDegree;
    return 2.0 * sum;
  }
  // Full circle: periodic trapezoid, the last interval wrapping to the first azimuth + 360.
  for (std::size_t a = 0; a < az.size(); ++a) {
    const std::size_t b = (a + 1) % az.size();
    const double width = (a + 1 < az.size() ? az[b] - az[a] : az[b] + 360.0 - az[a]) * kDegree;
    sum += 0.5 * (polar[a] + polar[b]) * width;
  }
  return sum;
}

std::string write_zemax(const ExportMetadata& metadata, const ZemaxTable& table) {
  std::ostringstream out;
  out << "# gonio measured " << table.scatter_type << ", Zemax tabular BSDF (docs/file-formats.md)\n"
      << "# units: angles in degrees, BSDF in 1/sr\n"
      << "# AngleOfIncidence: angle theta0 of the " << (table.scatter_type == "BRDF" ? "specular" : "refracted")
      << " direction w0 from the normal of its side (Zemax's meaning); theta_i_deg: the source's incidence\n"
      << "# ScatterRadial: angle of wo from w0; ScatterAzimuth: about w0, 0 = from w0 toward the normal\n"
      << "# rows 0 and 180 deg: the plane of incidence as measured (interpolated linearly in theta_o "
         "between measured angles, 0 beyond the measured range)\n"
      << "# out_of_plane: assumed, not measured: f cos(theta_o) taken as a function of the projected "
         "offset beta - beta0, interpolated linearly in its azimuth between the two in-plane values "
         "at the same |beta - beta0| (Harvey projected-space assumption; exact at normal incidence)\n"
      << "# TIS: trapezoid of BSDF cos(theta_o) sin(radial) over the radial grid, trapezoid over "
         "azimuth 0..180, x2 (PlaneSymmetrical)\n";
  for (const auto& [key, value] : table.comments) {
    if (key == "theta_i_deg" || key == "skipped_incidence_deg" || key == "out_of_plane_samples_left_out")
      out << "# " << key << ": " << value << "\n";
  }
  metadata_lines(out, metadata);
  const auto list = [&out](const std::vector<double>& xs) {
    for (std::size_t k = 0; k < xs.size(); ++k) out << (k ? "\t" : "") << number(xs[k]);
    out << "\n";
  };
  out << "Source\tMeasured\n"
      << "Symmetry\t" << table.symmetry << "\n"
      << "SpectralContent\tMonochrome\n"
      << "ScatterType\t" << table.scatter_type << "\n"
      << "SampleRotation\t1\n"
      << number(metadata.sample_rotation_deg) << "\n"
      << "AngleOfIncidence\t" << table.incidences.size() << "\n";
  list(table.incidences);
  out << "ScatterAzimuth\t" << table.azimuths.size() << "\n";
  list(table.azimuths);
  out << "ScatterRadial\t" << table.radials.size() << "\n";
  list(table.radials);
  out << "\nMonochrome\nDataBegin\n";
  for (std::size_t i = 0; i < table.incidences.size(); ++i) {
    out << "TIS\t" << number(table.tis[i]) << "\n";
    for (const auto& row : table.values[i]) list(row);
  }
  out << "DataEnd\n";
  return out.str();
}

// ---------------------------------------------------------------- pab-opto

std::map<std::string, std::string> write_pabopto(const ExportMetadata& metadata,
                                                 const std::vector<ExportSample>& samples) {
  std::map<std::string, std::vector<const ExportSample*>> groups;
  for (const ExportSample& s : samples)
    if (!s.masked) groups[s.side + "_" + number(tidy(s.theta_i))].push_back(&s);
  std::map<std::string, std::string> files;
  for (const auto& [key, members] : groups) {
    const ExportSample& first = *members.front();
    std::ostringstream out;
    const bool transmission = first.side == "transmission";
    // Header keys as pab-opto's readers take them (Radiance pabopto2bsdf: "#intheta", "#inphi",
    // "#format: theta phi BSDF", "#sample_name"); our extra metadata rides on "#param" lines,
    // which those readers skip. Z is the lit side's normal; directions point away from the surface.
    out << "#datafile gonio measured " << (transmission ? "BTDF" : "BRDF")
        << " (pab-opto Mountain text, docs/file-formats.md)\n"
        << "#sample_name \"" << metadata.sample_name << "\"\n"
        << "#intheta " << number(std::abs(tidy(first.theta_i))) << "\n"
        // The source lies on the -x side for a positive theta_i (docs/geometry.md).
        << "#inphi " << (tidy(first.theta_i) < 0 ? "0" : "180") << "\n"
        << "#param side " << first.side << "\n"
        << "#param lit_from " << metadata.lit_from << "\n"
        << "#param btdf_convention " << metadata.btdf_convention << "\n"
        << "#param wavelength_nm " << number(metadata.wavelength_nm) << "\n"
        << "#param detector_solid_angle_sr " << number(metadata.detector_solid_angle_sr) << "\n"
        << "#param sample_rotation_deg " << number(metadata.sample_rotation_deg) << "\n"
        << "#param sample_index " << number(metadata.sample_index) << "\n"
        << "#param run_id " << metadata.run_id << "\n"
        << "#param software_version " << metadata.software_version << "\n"
        << "#format: theta phi BSDF\n";
    for (const ExportSample* s : members) {
      // theta from +Z over the whole sphere: a transmitted wo lies past 90 deg.
      const double theta = std::abs(tidy(s->theta_o));
      out << number(transmission ? tidy(180.0 - theta) : theta) << '\t'
          << number(tidy(polar_azimuth(tidy(s->theta_o), tidy(s->phi_o)))) << '\t' << number(s->bsdf) << "\n";
    }
    files[key] = out.str();
  }
  return files;
}

}  // namespace gonio::daemon
