// Measured-BSDF files out of a run (docs/file-formats.md): CSV, Zemax/OpticStudio tabular BSDF
// and pab-opto "Mountain" text. The writers are pure: samples in, text out, no I/O. The tests read
// every file back (tests/support/file_readers.hpp) and compare it with the samples it came from.
// Angles are degrees, BSDF values 1/sr.
#pragma once

#include <cstdint>
#include <map>
#include <stdexcept>
#include <string>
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

// ---- CSV ----
// '#' header lines (units, conventions, metadata as "# key: value"), a column-name line, then
// one row per sample: theta_i,theta_o,phi_o,side,bsdf,sigma,cos_corrected,flags,masked.
std::string write_csv(const ExportMetadata& metadata, const std::vector<ExportSample>& samples);

// ---- Zemax tabular BSDF (.bsdf) ----
// One file for one side (the run's BTDF or BRDF), all incidences, in the layout of Zemax's
// "Tabular BSDF data file format" (docs/file-formats.md): ScatterRadial and ScatterAzimuth are
// taken about the specular (BRDF) or refracted (BTDF) direction w0, radial 0 at w0, azimuth 0
// pointing from w0 toward the sample normal; AngleOfIncidence holds the angle theta0 of w0 (Zemax's
// meaning), the source's theta_i travels in the "# theta_i_deg:" comment. Symmetry
// PlaneSymmetrical: azimuth rows 0..180 deg, the other half is the mirror image.
// An in-plane sweep gives the rows 0 and 180 (cells = the measured values; a radial another
// incidence added is interpolated linearly in theta_o; 0 beyond the measured range). The rows in
// between are filled by a stated assumption, the projected-space (Harvey) one: f cos(theta_o) is
// a function of the projected offset beta - beta0 (beta = (wo.x, wo.y)), interpolated linearly in
// the azimuth of that offset between the two in-plane values at the same |beta - beta0|. At normal
// incidence this is the exact rotational symmetry of an isotropic sample; at oblique incidence it
// is an approximation (measured against the GGX albedo in tests/daemon/test_export.cpp).
// Masked and out-of-plane samples are left out (the CSV has them); readings below zero (noise
// around the dark level) are written as 0.
struct ZemaxTable {
  std::string symmetry = "PlaneSymmetrical";
  std::string scatter_type = "BTDF";     // BTDF | BRDF
  std::vector<double> incidences;        // AngleOfIncidence: theta0 of w0, degrees
  std::vector<double> source_incidences;  // theta_i of each (from "# theta_i_deg:"), degrees
  std::vector<double> azimuths;          // ScatterAzimuth about w0, degrees
  std::vector<double> radials;           // ScatterRadial: angle from w0, degrees
  std::vector<double> tis;               // per incidence
  // values[incidence][azimuth][radial], 1/sr
  std::vector<std::vector<std::vector<double>>> values;
  std::map<std::string, std::string> comments;  // "# key: value" header lines
};
struct ZemaxOptions {
  double azimuth_step_deg = 5;  // spacing of the azimuth rows between 0 and 180
};
// Builds the table from the samples of `side` ("transmission" or "reflection"). The refracted
// direction needs the indices: metadata.sample_index and metadata.lit_from (air: eta_i 1, eta_t
// n; glass: eta_i n, eta_t 1). Throws std::invalid_argument when that side has no unmasked
// in-plane sample, or when a BTDF is asked without a sample index. An incidence past the critical
// angle has no refracted direction: it is left out, and a "# skipped_incidence_deg:" comment says so.
ZemaxTable zemax_table(const std::vector<ExportSample>& samples, const std::string& side,
                       const ExportMetadata& metadata, const ZemaxOptions& options = {});
// The direction (x, y, z) of a table cell in the frame of its side (z along the normal of the
// side wo lies on, x forward in the plane of incidence): w0 = (sin theta0, 0, cos theta0) turned
// by the radial angle toward t = (-cos theta0, 0, sin theta0) rotated by the azimuth about w0.
struct Direction {
  double x = 0, y = 0, z = 0;
};
Direction zemax_direction(double theta0_deg, double radial_deg, double azimuth_deg);
// TIS of one incidence: int f cos(theta_o) dw over the hemisphere, from the table's cells:
// trapezoid in the radial angle (radians) of f max(cos theta_o, 0) sin(radial), trapezoid in
// azimuth, doubled for PlaneSymmetrical (the rows cover half the circle about w0).
double zemax_tis(const ZemaxTable& table, std::size_t incidence);
std::string write_zemax(const ExportMetadata& metadata, const ZemaxTable& table);

// ---- pab-opto Mountain text ----
// One file per incidence (and side), as Radiance's pabopto2bsdf reads them: '#' header with
// "#sample_name", "#intheta", "#inphi" (azimuth of the source direction: 180 for a positive
// theta_i), "#format: theta phi BSDF", our metadata on "#param key value" lines; then
// "theta<TAB>phi<TAB>value" lines, theta the polar angle of wo from the lit side's normal over the
// whole sphere (|theta_o| in reflection, 180 - |theta_o| in transmission) and phi its azimuth
// (phi_o, +180 for negative theta_o).
// One file text per (side, incidence) present among the unmasked samples; key "<side>_<theta_i>".
std::map<std::string, std::string> write_pabopto(const ExportMetadata& metadata,
                                                 const std::vector<ExportSample>& samples);

// The azimuth of wo in the usual polar convention: phi_o for theta_o >= 0, phi_o + 180 mod 360
// for negative theta_o (the other half of the plane).
double polar_azimuth(double theta_o, double phi_o);

}  // namespace gonio::daemon
