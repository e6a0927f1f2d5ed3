// Measured-BSDF files out of a run (docs/file-formats.md): CSV, Zemax/OpticStudio tabular BSDF
// and pab-opto "Mountain" text. Writers and parsers are pure: text in, text out, no I/O, so the
// tests (and fuzzers) read every file back and compare it with the samples it came from.
// Angles are degrees, BSDF values 1/sr.
#pragma once

#include <cstdint>
#include <map>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace gonio::daemon {

// One stored sample as the API gives it (GET /v1/runs/{id}/samples), the fields a file needs.
struct ExportSample {
  double theta_i = 0, theta_o = 0, phi_o = 0;  // degrees; theta_o signed (docs/geometry.md)
  std::string side = "transmission";          // reflection | transmission
  double bsdf = 0, sigma = 0, cos_corrected = 0;  // 1/sr; cos_corrected = bsdf * cos(theta_o)
  std::uint32_t flags = 0;
  bool masked = false;
};

// What the standards want to travel with the data.
struct ExportMetadata {
  std::string run_id;
  std::string sample_name;
  std::string software_version;
  std::string lit_from = "air";                 // air | glass
  std::string btdf_convention = "incident";     // incident | transmitted (reduction.hpp)
  double wavelength_nm = 0;
  double detector_solid_angle_sr = 0;           // Omega_d of the detector aperture
  double sample_index = 0;                      // refractive index of the sample
  double sample_rotation_deg = 0;               // sample orientation (azimuth of its mounting)
  bool isotropic = true;
  bool operator==(const ExportMetadata&) const = default;
};

// Thrown by the parsers: names the line and what is wrong there.
struct ParseError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// ---- CSV ----
// '#' header lines (units, conventions, metadata as "# key: value"), a column-name line, then
// one row per sample: theta_i,theta_o,phi_o,side,bsdf,sigma,cos_corrected,flags,masked.
std::string write_csv(const ExportMetadata& metadata, const std::vector<ExportSample>& samples);
struct CsvFile {
  ExportMetadata metadata;
  std::vector<ExportSample> samples;
};
CsvFile parse_csv(std::string_view text);

// ---- Zemax tabular BSDF (.bsdf) ----
// One file for one side (the run's BTDF or BRDF), all incidences. Grid: azimuth 0 and 180 deg
// for an in-plane run (Symmetry PlaneSymmetrical), radial = |theta_o| on the union of the
// measured angles; a cell an incidence did not measure is interpolated linearly between its
// neighbours in theta_o, and 0 outside the incidence's measured range. Masked samples are skipped.
struct ZemaxTable {
  std::string symmetry = "PlaneSymmetrical";
  std::string scatter_type = "BTDF";  // BTDF | BRDF
  std::vector<double> incidences;     // AngleOfIncidence, degrees
  std::vector<double> azimuths;       // ScatterAzimuth, degrees
  std::vector<double> radials;        // ScatterRadial, degrees
  std::vector<double> tis;            // per incidence
  // values[incidence][azimuth][radial], 1/sr
  std::vector<std::vector<std::vector<double>>> values;
  std::map<std::string, std::string> comments;  // "# key: value" header lines
};
// Builds the table from the samples of `side` ("transmission" or "reflection"); throws
// std::invalid_argument when that side has no unmasked sample.
ZemaxTable zemax_table(const std::vector<ExportSample>& samples, const std::string& side);
// TIS of one incidence: int f cos(theta) dw over the table's hemisphere (equation in
// docs/file-formats.md): trapezoid in theta (radians) of f cos sin, trapezoid in azimuth over the
// table's azimuth range, doubled for PlaneSymmetrical (the table covers half the circle).
double zemax_tis(const ZemaxTable& table, std::size_t incidence);
std::string write_zemax(const ExportMetadata& metadata, const ZemaxTable& table);
ZemaxTable parse_zemax(std::string_view text);

// ---- pab-opto Mountain text ----
// One file per incidence (and side): '#' header with "#param intheta/inphi", "#format: theta phi
// BSDF", then "theta<TAB>phi<TAB>value" lines with theta = |theta_o| and phi the azimuth of wo
// (phi_o, +180 for negative theta_o).
struct PaboptoFile {
  double intheta = 0, inphi = 0;
  std::map<std::string, std::string> params;  // every "#param key value" line
  struct Point {
    double theta = 0, phi = 0, value = 0;
  };
  std::vector<Point> points;
};
// One file text per (side, incidence) present among the unmasked samples; key "<side>_<theta_i>".
std::map<std::string, std::string> write_pabopto(const ExportMetadata& metadata,
                                                 const std::vector<ExportSample>& samples);
PaboptoFile parse_pabopto(std::string_view text);

// The azimuth of wo in the usual polar convention: phi_o for theta_o >= 0, phi_o + 180 mod 360
// for negative theta_o (the other half of the plane).
double polar_azimuth(double theta_o, double phi_o);

}  // namespace gonio::daemon
